"""ROS recordings made by the real writers, for the bag tests.

``rosbags``' writers for ROS 1 bags and ROS 2 bag folders (sqlite3, MCAP), and the official
``mcap`` + ``mcap-ros2-support`` writer for a bare ``.mcap`` file.  A recording is described
as ``{topic: (msgtype, [(receive_ns, fields dict), ...])}`` (optionally a third element: the
list of offered QoS profiles, one per publisher); ``fields`` is the message as nested dicts
and lists, the form ``mcap_ros2`` takes, turned into ``rosbags`` message objects here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MS = 1_000_000
NS = 1_000_000_000


def stamp(ns: int) -> dict:
    return {"sec": int(ns) // NS, "nanosec": int(ns) % NS}


def header(ns: int, frame: str = "") -> dict:
    return {"stamp": stamp(ns), "frame_id": frame}


def transform(parent: str, child: str, ns: int, xyz, quat=(0.0, 0.0, 0.0, 1.0)) -> dict:
    return {"header": header(ns, parent), "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", map(float, xyz))),
                          "rotation": dict(zip(("x", "y", "z", "w"), map(float, quat)))}}


def joint_state(ns: int, names, positions) -> dict:
    return {"header": header(ns), "name": list(names), "position": [float(p) for p in positions],
            "velocity": [], "effort": []}


def qos(durability: str = "VOLATILE", n: int = 1):
    """n offered QoS profiles (one per publisher) of the given durability."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    t = QosTime(0, 0)
    return [Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability[durability], t, t,
                QosLiveliness.AUTOMATIC, t, False)] * n


def _store(ros: int):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # rosbags' Noetic store leaves tf2_msgs out
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def _build(ts, msgtype: str, value, ros: int):
    """A rosbags message object of ``msgtype`` from nested dicts."""
    cls = ts.types[msgtype]
    fields = ts.fielddefs[msgtype][1]
    kwargs = {}
    for name, desc in fields:
        v = value[name] if name in value else None
        kwargs[name] = _field(ts, desc, v, ros)
    return cls(**kwargs)


_NUMPY = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8, "int16": np.int16,
          "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64}


def _field(ts, desc, v, ros):
    from rosbags.typesys.base import Nodetype

    kind, detail = desc
    if kind == Nodetype.BASE:
        typ = detail[0]
        if v is None:
            return "" if typ == "string" else (False if typ == "bool" else 0)
        return v
    if kind == Nodetype.NAME:
        name = detail
        if name in ("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration") and ros == 1:
            v = v or {"sec": 0, "nanosec": 0}
            return ts.types[name](sec=v["sec"], nanosec=v["nanosec"])
        return _build(ts, name, v or {}, ros)
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        sub = detail[0]
        items = [] if v is None else v
        if sub[0] == Nodetype.BASE and sub[1][0] in _NUMPY:
            if isinstance(items, (bytes, bytearray)):
                return np.frombuffer(items, dtype=np.uint8).copy()
            return np.asarray(items, dtype=_NUMPY[sub[1][0]])
        return [_field(ts, sub, x, ros) for x in items]
    raise TypeError(f"unsupported field {desc}")


def write_ros2(path, recording, *, storage="sqlite3", custom_types=None, humble=False) -> Path:
    """A ROS 2 bag folder written by ``rosbags.rosbag2.Writer``; ``humble``: without the message
    definitions, as Humble's sqlite3 storage writes it (its schema has no definitions table; here
    the rows rosbags wrote are deleted, which is what the reader then sees)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = _store(2)
    if custom_types:
        ts.register(custom_types)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        for topic, (msgtype, msgs, *rest) in recording.items():
            conn = w.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=rest[0] if rest else ())
            for t, value in msgs:
                w.write(conn, int(t), ts.serialize_cdr(_build(ts, msgtype, value, 2), msgtype))
    if humble:
        import sqlite3

        for db in Path(path).glob("*.db3"):
            with sqlite3.connect(db) as con:
                con.execute("DELETE FROM message_definitions")
    return Path(path)


def write_ros1(path, recording, *, latched=()) -> Path:
    """A ROS 1 bag written by ``rosbags.rosbag1.Writer``; a topic of ``latched`` is recorded latched;
    a recording entry with a third element n (an int) has n publishers, written round robin."""
    from rosbags.rosbag1 import Writer

    ts = _store(1)
    with Writer(Path(path)) as w:
        for topic, (msgtype, msgs, *rest) in recording.items():
            n = rest[0] if rest else 1
            conns = [w.add_connection(topic, msgtype, typestore=ts, callerid=f"/node{i}",
                                      latching=1 if topic in latched else 0) for i in range(n)]
            for k, (t, value) in enumerate(msgs):
                w.write(conns[k % n], int(t), ts.serialize_ros1(_build(ts, msgtype, value, 1), msgtype))
    return Path(path)


def write_mcap(path, recording) -> Path:
    """A bare ``.mcap`` file written by ``mcap`` + ``mcap-ros2-support`` (messages in time order)."""
    from mcap_ros2.writer import Writer

    ts = _store(2)
    rows = []
    with open(path, "wb") as fh:
        w = Writer(fh)
        schemas = {}
        for topic, (msgtype, msgs, *_) in recording.items():
            if msgtype not in schemas:
                schemas[msgtype] = w.register_msgdef(msgtype, ts.generate_msgdef(msgtype, ros_version=2)[0])
            rows += [(int(t), topic, msgtype, value) for t, value in msgs]
        for t, topic, msgtype, value in sorted(rows, key=lambda r: r[0]):
            w.write_message(topic, schemas[msgtype], _plain(value), log_time=t, publish_time=t)
        w.finish()
    return Path(path)


def _plain(value):
    """Nested dicts with numpy arrays as lists (or bytes), as mcap_ros2 encodes them."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    return value
