"""ROS 1 (``.bag``) and ROS 2 (sqlite3 or MCAP storage) bags, read with the pure-Python
``rosbags`` package (no ROS installation).

A map field is ``"/topic.field.sub[index]"``: the topic, then the message's attributes
separated by dots, each optionally indexed (``"/tf.transforms[0].transform.translation.x"``,
``"/joint_states.position[2]"``).  Topics recorded at different rates are put on one clock
by the rule of :mod:`contacthmm.io.resample`: the clock is the message times of the topic
named by ``[source] clock`` (needed when the map reads more than one topic), clock times
outside the overlap of all topics read are dropped, floating-point fields are interpolated
linearly, integer, boolean and text fields (and the fields listed in ``[source] hold``) hold
their last value.  The clock's stamps (seconds since the epoch of the bag's clock) are the
trajectories' ``time`` column.  Times are the bag's receive times, or the messages' ``header.stamp`` with
``[source] time = "header"``.

Episodes: one bag per episode by default; ``[source] split = "/topic"`` starts a new
episode at every message of that topic (clock times before its first message are dropped),
``[source] split = "/topic.field"`` makes each run of equal values of that (held) field one
episode, and ``[source] split_gap = seconds`` starts a new episode wherever the clock has a
gap longer than that.  Episode ids are the bag's name, with ``-000``, ``-001``, ... when a bag
is split.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from contacthmm.errors import ContactHMMWarning, DataError
from contacthmm.io._deps import require
from contacthmm.io.assemble import assemble, source_path
from contacthmm.io.mapping import EXPAND_KEY, Field, MapError, describe, load_map, sanitize_name
from contacthmm.io.progress import closes_bars, progress_bar
from contacthmm.io.resample import hold, interpolate, overlap_mask

__all__ = ["read_rosbag"]

SOURCE_OPTIONS = {"clock": str, "time": str, "split": str, "split_gap": (int, float), "hold": list}
_SEGMENT_RE = re.compile(r"^(?P<attr>[A-Za-z_][A-Za-z0-9_]*)(?P<idx>(?:\[[0-9]+\])*)$")
_NS = 1e-9
#: Where an episode's column dict keeps the clock's times (no field is named "").
_TIME_KEY = ("", None)


@closes_bars
def read_rosbag(paths, mapping, *, progress=False):
    """Read one or more ROS bags into trajectories.

    Parameters
    ----------
    paths : str, path-like or sequence of them
        ROS 1 ``.bag`` files and/or ROS 2 bag folders (sqlite3 or MCAP, with their
        ``metadata.yaml``); each bag is one episode unless the map splits it.
    mapping : str, path-like or dict
        The import map; fields are ``"/topic.field[index]"``.  ``[source]`` options:
        ``clock`` (topic), ``time`` (``"receive"`` or ``"header"``), ``split`` (topic or
        field), ``split_gap`` (seconds), ``hold`` (fields to hold rather than interpolate).
    progress : bool, default False
        Show a progress bar over the bags on stderr (after a second).

    Returns
    -------
    TrajectorySet
        Samples at the clock topic's message times (within the overlap); the bags' order.

    Raises
    ------
    DataError
        A bag that cannot be read, a topic or field that is not there, an index out of range,
        a bag with nothing inside the overlap; :class:`~contacthmm.io.mapping.MapError` for
        a malformed map.
    """
    require("rosbags", "ROS bags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    m = load_map(mapping)
    opts = m.check_source_options(SOURCE_OPTIONS, "ROS bag")
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [source_path(p) for p in paths]
    if not paths:
        raise DataError("no bag given; pass one bag per episode")
    if m.mass_kind == "episode":
        raise m.error("[mass] episode", "bags have no episode attributes", "use [mass] feature or [mass] value")
    time_mode = opts.get("time", "receive")
    if time_mode not in ("receive", "header"):
        raise m.error("[source] time", f"is {time_mode!r}", 'use "receive" (the bag\'s times) or "header"')
    held = set(opts.get("hold", []))
    if not all(isinstance(h, str) for h in held):
        raise m.error("[source] hold", f"is {opts['hold']!r}", 'list fields, e.g. hold = ["/gripper.position"]')

    fields = {f.text: (w, f) for w, f in m.fields()}
    expand = [(s, x) for s, xs in m.expand.items() for x in xs]
    topics = {_parse(m, w, f.name)[0] for w, f in fields.values()} | {_parse(m, f"{s}.*", x)[0] for s, x in expand}
    clock = opts.get("clock")
    if clock is None:
        if len(topics) > 1:
            raise m.error("[source] clock", f"the map reads {len(topics)} topics ({', '.join(sorted(topics))})",
                          'name the topic whose times are the samples, e.g. clock = "' + sorted(topics)[0] + '"')
        clock = next(iter(topics))
    split = opts.get("split")
    split_topic = None if split is None else split.split(".", 1)[0]
    if split is not None and "." in split:
        _parse(m, "[source] split", split)
    gap = opts.get("split_gap")
    if gap is not None and not gap > 0:
        raise m.error("[source] split_gap", f"is {gap}", "give the gap in seconds, a number > 0")
    wanted = topics | {clock} | ({split_topic} if split_topic else set())
    typestore = get_typestore(Stores.LATEST)

    episodes = []  # (id, {(field, index): column on the clock}, samples, bag name)
    names = bag_episode_names(paths)
    cols = _BagColumns(m, ", ".join(str(p) for p in paths))
    bar = progress_bar(progress, len(paths), "reading bags", "bag")
    for path, name in zip(paths, names):
        msgs = _read(AnyReader, typestore, path, wanted, time_mode)
        bar.update(1)
        bag = _Bag(m, path, msgs, held)
        for s, x in expand:
            dims = bag.expand(x, f"[{s}] {EXPAND_KEY} = {x!r}")
            if cols.expansions.setdefault(x, dims) != dims:
                raise DataError(f"{path}: [{s}] {EXPAND_KEY} = {x!r}: the field has {len(dims)} values here but "
                                f"{len(cols.expansions[x])} in the bags before; name the dimensions one by one")
        every = [(describe(w, f), f) for w, f in fields.values()]
        every += [(f"[{s}] {EXPAND_KEY} = {x!r}", f) for s, x in expand for _, f in cols.expansions[x]]
        t_clock = msgs[clock][0]
        spans = [(msgs[t][0][0], msgs[t][0][-1]) for t in topics]
        keep = overlap_mask(t_clock, spans)
        labels = np.zeros(t_clock.size, dtype=np.int64)
        if split is not None:
            t_split = msgs[split_topic][0]
            if "." in split:
                keep &= overlap_mask(t_clock, [(t_split[0], t_split[-1])])
                v = hold(t_split, bag.series(split, "[source] split"), t_clock)
                labels = np.concatenate([[0], np.cumsum(v[1:] != v[:-1])])
            else:
                keep &= t_clock >= t_split[0]
                labels = np.searchsorted(t_split, t_clock, side="right")
        t = t_clock[keep]
        labels = labels[keep]
        if t.size == 0:
            raise DataError(f"{path}: no message of the clock topic {clock} lies inside the time span all the "
                            f"topics read cover ({', '.join(sorted(topics))}); record them together or read "
                            "fewer topics")
        if gap is not None:
            labels = labels * (t.size + 1) + np.concatenate([[0], np.cumsum(np.diff(t) * _NS > gap)])
        columns = {_TIME_KEY: t * _NS}  # the clock samples' stamps, in seconds
        for where, f in every:
            series = bag.series(f.name, where, f.index)
            columns[(f.name, f.index)] = bag.resample(f, series, t)
        cuts = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        bounds = np.concatenate([[0], cuts, [t.size]])
        many = split is not None or gap is not None
        for k in range(bounds.size - 1):
            a, b = int(bounds[k]), int(bounds[k + 1])
            eid = f"{name}-{k:03d}" if many else name
            episodes.append((eid, {key: c[a:b] for key, c in columns.items()}, b - a, name))
    cols.episodes = episodes
    return assemble(m, cols, [e[2] for e in episodes], [e[0] for e in episodes])


def bag_episode_names(paths) -> list[str]:
    """The episode id of each bag (before any split): its name without ``.bag``, numbered
    ``000_<name>``, ``001_<name>``, ... when two bags share a name."""
    names = [p.name[:-4] if p.suffix == ".bag" else p.name for p in paths]
    if len(set(names)) != len(names):
        names = [f"{i:03d}_{n}" for i, n in enumerate(names)]
    return names


def _parse(m, where: str, name: str):
    """("/topic", [(attribute, [indices]), ...]) of a field name."""
    topic, dot, rest = name.partition(".")
    if not topic.startswith("/") or not dot or not rest:
        raise m.error(where, f"{name!r} is not a bag field", 'write "/topic.field", e.g. "/joint_states.position[0]"')
    path = []
    for seg in rest.split("."):
        match = _SEGMENT_RE.match(seg)
        if not match:
            raise m.error(where, f"{seg!r} in {name!r} is not a message field", 'write "/topic.field.sub[index]"')
        path.append((match["attr"], [int(i) for i in re.findall(r"[0-9]+", match["idx"])]))
    return topic, path


def _read(AnyReader, typestore, path: Path, wanted: set, time_mode: str) -> dict:
    """topic -> (times in ns (n,), messages), sorted by time."""
    out = {t: ([], []) for t in wanted}
    try:
        with AnyReader([path], default_typestore=typestore) as reader:
            have = set(reader.topics)
            missing = sorted(wanted - have)
            if missing:
                raise DataError(f"{path}: no topic {missing[0]} in the bag; it has {sorted(have)}; fix the map")
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, stamp, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                if time_mode == "header":
                    h = getattr(msg, "header", None)
                    if h is None:
                        raise DataError(f"{path}: topic {conn.topic} ({conn.msgtype}) has no header; use "
                                        "[source] time = \"receive\"")
                    stamp = int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)
                out[conn.topic][0].append(stamp)
                out[conn.topic][1].append(msg)
    except DataError:
        raise
    except Exception as exc:  # rosbags raises its own error types per storage; keep the reason
        raise DataError(f"{path}: cannot read the bag ({type(exc).__name__}: {exc}); give a ROS 1 .bag file or a "
                        "ROS 2 bag folder with its metadata.yaml") from None
    result = {}
    for topic, (times, msgs) in out.items():
        if not times:
            raise DataError(f"{path}: topic {topic} has no messages; record it or drop it from the map")
        times = np.asarray(times, dtype=np.int64)
        order = np.argsort(times, kind="stable")
        result[topic] = (times[order], [msgs[i] for i in order])
    return result


class _Bag:
    def __init__(self, m, path, msgs, held):
        self.m, self.path, self.msgs, self.held = m, path, msgs, held
        self.t0 = min(t[0] for t, _ in msgs.values())

    def _value(self, msg, path, where, name):
        v = msg
        for attr, idxs in path:
            if not hasattr(v, attr):
                have = sorted(getattr(v, "__dataclass_fields__", {}) or (a for a in dir(v) if not a.startswith("_")))
                have = [a for a in have if not a.startswith("_")]
                raise DataError(f"{self.path}: {where}: {name!r}: the message has no field {attr!r}; it has {have}; "
                                "fix the map")
            v = getattr(v, attr)
            for i in idxs:
                if i >= len(v):
                    raise DataError(f"{self.path}: {where}: {name!r}: index {i} is out of range for {attr!r} "
                                    f"(length {len(v)}); fix the index in the map")
                v = v[i]
        return v

    def series(self, name: str, where: str, index: int | None = None) -> np.ndarray:
        """The field's value in every message of its topic, (n,)."""
        topic, path = _parse(self.m, where, name)
        msgs = self.msgs[topic][1]
        if index is not None:
            path = path[:-1] + [(path[-1][0], path[-1][1] + [index])]
        vals = [self._value(msg, path, where, name) for msg in msgs]
        try:
            arr = np.asarray(vals)
        except ValueError:
            arr = np.asarray(vals, dtype=object)
        if arr.ndim != 1:
            raise DataError(f"{self.path}: {where}: {name!r} is an array of {arr.shape[1:] or 'varying'} values per "
                            f"message; name one element as '{name}[i]', or list it under \"*\"")
        if arr.dtype.kind == "O":
            raise DataError(f"{self.path}: {where}: {name!r} is a {type(vals[0]).__name__}, not a number or text; "
                            "name one of its fields")
        return arr

    def resample(self, f: Field, series: np.ndarray, t: np.ndarray) -> np.ndarray:
        topic, _ = _parse(self.m, "", f.name)
        t_src = self.msgs[topic][0]
        rel = lambda x: (x - self.t0).astype(np.float64)  # noqa: E731  (ns since the bag's first message)
        discrete = series.dtype.kind in "biuUS" or f.name in self.held or f.text in self.held
        if discrete:
            return hold(t_src, series, t)
        return interpolate(rel(t_src), series, rel(t))

    def expand(self, name: str, where: str):
        topic, path = _parse(self.m, where, name)
        first = self._value(self.msgs[topic][1][0], path, where, name)
        try:
            width = len(first)
        except TypeError:
            return [(sanitize_name(name), Field(name, name))]
        return [(sanitize_name(f"{name}_{i}"), Field(f"{name}[{i}]", name, i)) for i in range(width)]


class _BagColumns:
    def __init__(self, m, source):
        self.m = m
        self.source = source
        self.expansions: dict[str, list] = {}
        self.episodes: list = []

    def values(self, f: Field, where: str) -> np.ndarray:
        return np.concatenate([cols[(f.name, f.index)] for _, cols, _, _ in self.episodes])

    def times(self) -> np.ndarray | None:
        per_episode = [cols[_TIME_KEY] for _, cols, _, _ in self.episodes]
        repeated = [eid for (eid, _, _, _), t in zip(self.episodes, per_episode) if np.any(np.diff(t) <= 0)]
        if repeated:
            # a clock with repeated stamps (e.g. simulated time ticking slower than the topic)
            # still gives samples, but no time column
            warnings.warn(ContactHMMWarning(
                f"{self.source}: the clock topic has repeated time stamps in episode {repeated[0]!r}; the "
                "trajectories get no time column (choose a clock topic whose stamps increase)"), stacklevel=4)
            return None
        return np.concatenate(per_episode)

    def expand(self, name: str, where: str):
        return self.expansions[name]

    def episode_values(self, key: str, where: str) -> list:
        if key != "bag":
            raise MapError(f"{self.m.path}: {where}: bags have one episode attribute, 'bag' (the bag's name); "
                           "use \"episode:bag\" or a field")
        return [bag for _, _, _, bag in self.episodes]
