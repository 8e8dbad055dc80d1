"""Opening ROS bags and streaming their messages, one at a time.

Sources: ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or MCAP storage, with their
``metadata.yaml``) through ``rosbags``; a single ``.mcap`` file (as ``ros2 bag record`` or the
``mcap`` writers leave it, without a folder) through the ``mcap`` and ``mcap-ros2-support``
packages.  Messages are deserialised one at a time and handed to the caller's handlers, never
kept, so the memory of a read does not grow with the number of messages beyond what the
handlers keep (a few numbers per message).

Every failure of the third-party readers becomes one :class:`~contacthmm.errors.DataError`
naming the bag and what to do: an incomplete MCAP (the recording was cut off) says how to
repair it, a type the bag does not define says to give its definitions (``msg_path``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from contacthmm.data.guard import guarded
from contacthmm.errors import DataError
from contacthmm.io._deps import require

__all__ = ["BagTopics", "bag_id", "check_sources", "load_msg_types", "stream"]

_MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Messages read before a progress bar is shown on a terminal (shorter reads stay quiet).
PROGRESS_MIN_MESSAGES = 20_000


@dataclass
class BagTopics:
    """What a bag says about its topics before any message is read.

    Attributes
    ----------
    types : dict topic -> message type (``"sensor_msgs/msg/JointState"``)
    counts : dict topic -> number of messages
    publishers : dict topic -> number of publishers (connections, or offered QoS profiles)
    latched : set of topics recorded latched (ROS 1 ``latching``, ROS 2 transient-local durability)
    """

    types: dict
    counts: dict
    publishers: dict
    latched: set


def bag_id(path: Path) -> str:
    """The episode id of a bag: its name without ``.bag`` / ``.mcap``."""
    name = path.name
    for suffix in (".bag", ".mcap"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def check_sources(paths) -> list[Path]:
    """The bag paths, each existing and none given twice (also through another spelling)."""
    out, seen = [], {}
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise DataError(f"cannot read {path}: no such file or folder")
        real = path.resolve()
        if real in seen:
            raise DataError(f"{path}: the same bag is given twice (also as {seen[real]}); give each bag once")
        seen[real] = path
        out.append(path)
    if not out:
        raise DataError("no bag given; pass one bag per episode")
    return out


def load_msg_types(folder) -> dict:
    """Message definitions from every ``.msg`` and ``.idl`` file under ``folder``.

    A ``.msg`` file's type is named by its place, ``<package>/msg/<Name>.msg`` ->
    ``<package>/msg/<Name>``; an ``.idl`` file names its types itself.

    Returns
    -------
    dict
        Type name -> definition, for ``rosbags``' ``Typestore.register``.
    """
    require("rosbags", "ROS bags")
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"--msg-path {folder}: not a folder; give the folder holding <package>/msg/<Name>.msg files")
    types: dict = {}
    files = sorted(folder.rglob("*.msg")) + sorted(folder.rglob("*.idl"))
    if not files:
        raise DataError(f"--msg-path {folder}: no .msg or .idl file in it; give the folder holding "
                        "<package>/msg/<Name>.msg files")
    for f in files:
        with guarded(f, "a ROS message definition (.msg or .idl text, UTF-8)", "its text") as r:
            text = f.read_bytes().decode("utf-8")
            if "\x00" in text:
                raise r.error("a NUL byte (a binary file)", "the text of a message definition")
            r.at("its definitions", "ROS .msg / .idl syntax")
            if f.suffix == ".msg":
                rel = f.relative_to(folder).parts
                if len(rel) < 3 or rel[-2] != "msg":
                    raise DataError(f"{f}: a .msg file must lie at <package>/msg/<Name>.msg under --msg-path "
                                    f"{folder} (its type is named by its place)")
                types.update(get_types_from_msg(text, f"{rel[-3]}/msg/{f.stem}"))
            else:
                types.update(get_types_from_idl(text))
    return types


def _incomplete(path: Path, mcap_file: Path) -> DataError:
    folder = path if path.is_dir() else None
    fix = (f"repair it with `mcap recover {mcap_file} -o {mcap_file.stem}-recovered.mcap`"
           + (f" and give the repaired file, or `ros2 bag reindex {folder}` for the folder" if folder
              else " and give the repaired file"))
    return DataError(f"{path}: the MCAP file {mcap_file.name} is incomplete (it has no end: the recording was cut "
                     f"off before it was closed); {fix}")


def _mcap_files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(path.glob("*.mcap"))


def _check_complete(path: Path) -> None:
    for f in _mcap_files(path):
        with open(f, "rb") as fh:
            head = fh.read(8)
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(size - 8, 0))
            tail = fh.read(8)
        if head != _MCAP_MAGIC:
            raise DataError(f"{path}: {f.name} is not an MCAP file (its first bytes are not the MCAP magic); give "
                            "a ROS 1 .bag file, a ROS 2 bag folder or an .mcap file")
        if size < 16 or tail != _MCAP_MAGIC:
            raise _incomplete(path, f)


def _progress(total: int, label: str):
    """A tqdm bar on stderr for a long read on a terminal; None otherwise."""
    if total < PROGRESS_MIN_MESSAGES or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="msg", file=sys.stderr, leave=False, mininterval=0.5)


def stream(path: Path, topics, handlers, *, typestore_types=None, optional=(), progress=True) -> BagTopics:
    """Read the messages of ``topics`` in time order and give each to its handlers.

    Parameters
    ----------
    path : Path
        A ROS 1 ``.bag``, a ROS 2 bag folder, or an ``.mcap`` file.
    topics : set of str
        Topics to read; every one must be in the bag unless listed in ``optional``.
    handlers : callable
        ``handlers(topics_info)`` is called once with the :class:`BagTopics` before any message
        and returns ``{topic: [callable(msg, receive_ns), ...]}``.
    typestore_types : dict, optional
        Extra message definitions (:func:`load_msg_types`) for bags that store none.
    optional : set of str
        Topics that may be absent (``/tf_static``).

    Returns
    -------
    BagTopics
    """
    if path.suffix == ".mcap" and path.is_file():
        return _stream_mcap(path, topics, handlers, optional, progress)
    return _stream_rosbags(path, topics, handlers, typestore_types, optional, progress)


def _missing(path, topics, have, optional):
    missing = sorted(set(topics) - set(have) - set(optional))
    if missing:
        raise DataError(f"{path}: no topic {missing[0]} in the bag; it has {sorted(have)}; fix the map")


def _stream_rosbags(path, topics, handlers, extra_types, optional, progress) -> BagTopics:
    require("rosbags", "ROS bags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            if any(path.glob("*.mcap")) or any(path.glob("*.db3")):
                raise DataError(f"{path}: the bag folder has no metadata.yaml (the recording was cut off before "
                                f"it was closed); rebuild it with `ros2 bag reindex {path}`")
            raise DataError(f"{path}: not a ROS 2 bag folder (no metadata.yaml); give a ROS 1 .bag file, a ROS 2 "
                            "bag folder or an .mcap file")
        _check_complete(path)
    typestore = get_typestore(Stores.LATEST)
    if extra_types:
        try:
            typestore.register(extra_types)
        except Exception as exc:  # a definition clashing with a standard one
            raise DataError(f"--msg-path: the definitions cannot be registered ({type(exc).__name__}: {exc})") from None
    bar = None
    try:
        with AnyReader([path], default_typestore=typestore) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            info = _rosbags_topics(reader.connections)
            _missing(path, topics, info.types, optional)
            known = reader.typestore.fielddefs
            for c in conns:
                if c.msgtype not in known:
                    raise DataError(f"{path}: topic {c.topic} has the type {c.msgtype}, which the bag does not "
                                    "define (sqlite3 bags store no definitions); give the folder of its .msg/.idl "
                                    "files with --msg-path DIR (Python: msg_path=DIR)")
            table = handlers(info)
            bar = _progress(sum(info.counts.get(t, 0) for t in topics), bag_id(path)) if progress else None
            # an empty selection would make rosbags read every topic
            for conn, stamp, raw in reader.messages(connections=conns) if conns else ():
                with guarded(path, "a ROS bag", f"topic {conn.topic}, the message received at {stamp} ns",
                             f"a valid {conn.msgtype} message"):
                    msg = reader.deserialize(raw, conn.msgtype)
                    for h in table.get(conn.topic, ()):
                        h(msg, stamp)
                if bar is not None:
                    bar.update()
    except DataError:
        raise
    except Exception as exc:  # rosbags raises its own error types per storage; keep the reason
        text = str(exc)
        if "magic" in text.lower() or "footer" in text.lower():
            files = _mcap_files(path) if path.is_dir() else []
            if files:
                raise _incomplete(path, files[0]) from None
        raise DataError(f"{path}: cannot read the bag ({type(exc).__name__}: {exc}); give a ROS 1 .bag file, a "
                        "ROS 2 bag folder with its metadata.yaml, or an .mcap file") from None
    finally:
        if bar is not None:
            bar.close()
    return info


def _rosbags_topics(connections) -> BagTopics:
    types, counts, pubs, latched = {}, {}, {}, set()
    for c in connections:
        if c.topic in types and types[c.topic] != c.msgtype:
            types[c.topic] = f"{types[c.topic]} and {c.msgtype}"
        types.setdefault(c.topic, c.msgtype)
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount or 0)
        ext = c.ext
        qos = getattr(ext, "offered_qos_profiles", None)
        if qos is not None:  # ROS 2: one offered QoS profile per publisher
            pubs[c.topic] = pubs.get(c.topic, 0) + max(len(qos), 1)
            if any(getattr(q.durability, "name", "") == "TRANSIENT_LOCAL" for q in qos):
                latched.add(c.topic)
        else:  # ROS 1: one connection per publisher
            pubs[c.topic] = pubs.get(c.topic, 0) + 1
            if getattr(ext, "latching", 0):
                latched.add(c.topic)
    return BagTopics(types, counts, pubs, latched)


def _stream_mcap(path, topics, handlers, optional, progress) -> BagTopics:
    require("mcap", "MCAP files")
    require("mcap_ros2", "MCAP files")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    _check_complete(path)
    bar = None
    try:
        with guarded(path, "an .mcap file (a ROS 2 recording, CDR)", "its summary") as r, open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None:
                raise DataError(f"{path}: the MCAP file has no summary section (its index of topics); rewrite it "
                                f"with one: `mcap recover {path} -o {path.stem}-indexed.mcap`")
            info = _mcap_topics(summary)
            _missing(path, topics, info.types, optional)
            table = handlers(info)
            bar = _progress(sum(info.counts.get(t, 0) for t in topics), bag_id(path)) if progress else None
            wanted = [t for t in topics if t in info.types]
            factory, decoders = DecoderFactory(), {}
            r.at("its messages")
            for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True) if wanted else ():
                # decoded here, not by the reader, so that a message that does not decode is named
                r.at(f"topic {channel.topic}, the message logged at {message.log_time} ns",
                     f"a {schema.name if schema else '?'} message in {channel.message_encoding or '?'}")
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                    if decoders[channel.id] is None:
                        raise r.error(f"the message encoding {channel.message_encoding!r} (schema encoding "
                                      f"{schema.encoding if schema else None!r})", "cdr with ros2msg schemas")
                decoded = decoders[channel.id](message.data)
                r.at(f"topic {channel.topic}, the message logged at {message.log_time} ns",
                     f"a valid {schema.name} message")
                for h in table.get(channel.topic, ()):
                    h(decoded, message.log_time)
                if bar is not None:
                    bar.update()
            r.at(None)
    finally:
        if bar is not None:
            bar.close()
    return info


def _mcap_topics(summary) -> BagTopics:
    types, counts, pubs, latched = {}, {}, {}, set()
    stats = summary.statistics.channel_message_counts if summary.statistics else {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        types.setdefault(ch.topic, schema.name if schema else "?")
        counts[ch.topic] = counts.get(ch.topic, 0) + int(stats.get(cid, 0))
        qos = ch.metadata.get("offered_qos_profiles", "")
        n = qos.count("durability")
        pubs[ch.topic] = pubs.get(ch.topic, 0) + max(n, 1)
        if "transient_local" in qos or "durability: 1\n" in qos + "\n":
            latched.add(ch.topic)
    return BagTopics(types, counts, pubs, latched)
