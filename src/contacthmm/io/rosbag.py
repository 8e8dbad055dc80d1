"""ROS 1 (``.bag``) and ROS 2 (sqlite3 or MCAP bag folders, ``.mcap`` files) bags, read
without a ROS installation (``rosbags``; ``mcap`` + ``mcap-ros2-support`` for ``.mcap`` files).

A map field is ``"/topic.field.sub[selector]"`` (:mod:`contacthmm.io.ros_fields`): a
position ``[2]`` or a selection by value, ``"/tf.transforms[child_frame_id=hand].transform.
translation.x"``, ``"/joint_states.position[name=panda_joint1]"``.  A ``[frames]`` entry
``hand = { parent = "world", child = "hand_link" }`` composes the child's pose in the parent
along the ``/tf`` + ``/tf_static`` tree (:mod:`contacthmm.io.ros_frames`), read as
``"frame:hand.x"`` (``x y z qx qy qz qw``).  The clock samples' stamps (seconds since the
epoch of the bag's clock) are the trajectories' ``time`` column.

Topics recorded at different rates are put on one clock (:mod:`contacthmm.io.ros_clock`): the
samples are the message times of ``[source] clock`` (a topic, or a selection such as
``"/tf.transforms[child_frame_id=hand]"``); a sample is kept inside every field's span
(nothing is extrapolated) where held fields (``[source] hold``, integer, boolean and text
fields, latched topics) extend forward from their last message; floating-point fields are
interpolated linearly, held ones keep their last value.  Times are the receive times, or with
``[source] time = "header"`` (or per topic, ``time = { "/joint_states" = "header" }``) the
stamp of the nearest header on the field's path, topics without one staying on receive time.

Episodes: one bag per episode; ``[source] split = "/topic"`` starts one at every message of
that topic, ``split = "/topic.field"`` at every change of that (held) field, the last trial
running to the end; ``split_gap = seconds`` at every longer pause of the clock.  Ids are the
bag's name without ``.bag`` / ``.mcap``, with ``-000``, ``-001``, ... when split.

What the reader did is reported through ``log`` (the command line prints it): which topics
use header stamps, and for every bag how many clock samples were dropped and why.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contacthmm.data.guard import guarded
from contacthmm.errors import DataError
from contacthmm.io.assemble import assemble
from contacthmm.io.mapping import EXPAND_KEY, FRAME_COMPONENTS, FRAME_PREFIX, Field, MapError, describe, load_map, \
    sanitize_name
from contacthmm.io.progress import closes_bars, progress_bar
from contacthmm.io.resample import hold, interpolate
from contacthmm.io.ros_bags import bag_id, check_sources, load_msg_types, stream
from contacthmm.io.ros_clock import Series, Span, TimeRule, overlap
from contacthmm.io.ros_fields import Address, parse_address
from contacthmm.io.ros_frames import TF_TOPICS, TFTree, matrix_to_pose

__all__ = ["read_rosbag"]

SOURCE_OPTIONS = {"clock": str, "time": (str, dict), "split": str, "split_gap": (int, float), "hold": list}
_NS = 1e-9
#: Where an episode's column dict keeps the clock's times (no field is named "").
_TIME_KEY = ("", None)


@closes_bars
def read_rosbag(paths, mapping, *, msg_path=None, log=None, progress=False, names=None):
    """Read one or more ROS bags into trajectories.

    Parameters
    ----------
    paths : str, path-like or sequence of them
        ROS 1 ``.bag`` files, ROS 2 bag folders (sqlite3 or MCAP, with their
        ``metadata.yaml``) and/or ``.mcap`` files; each is one episode unless the map splits
        it.  A bag given twice is refused.
    mapping : str, path-like or dict
        The import map; fields are ``"/topic.field[selector]"`` or ``"frame:<name>.<x|y|z|qx|
        qy|qz|qw>"``.  ``[source]`` options: ``clock`` (topic or selection), ``time``
        (``"receive"``, ``"header"`` or a table of topics), ``split`` (topic or field),
        ``split_gap`` (seconds), ``hold`` (fields or topics to hold rather than interpolate).
    msg_path : str or path-like, optional
        A folder of ``.msg`` / ``.idl`` definitions (``<package>/msg/<Name>.msg``) of custom
        types, for bags that store none (ROS 2 sqlite3 bags).
    log : callable, optional
        Called with one line of text per note (the time sources, the samples dropped).
    progress : bool, default False
        Show a progress bar on stderr while a long bag is read (on a terminal only).
    names : sequence of str, optional
        The episode id of each bag before any split (default :func:`bag_episode_names`): a
        reader of some bags of a larger set passes the set's names, so ids do not depend on
        which bags are read together.

    Returns
    -------
    TrajectorySet
        Samples at the clock's message times (within the overlap); the bags' order.

    Raises
    ------
    DataError
        A bag that cannot be read, a topic, field, element or frame that is not there, an
        ambiguous field, an index out of range, a bag with nothing inside the overlap;
        :class:`~contacthmm.io.mapping.MapError` for a malformed map.
    """
    shown = paths if isinstance(paths, (str, Path)) else ", ".join(str(p) for p in paths)
    # a last net for what a damaged bag makes rosbags, mcap or numpy raise outside the guarded steps
    with guarded(shown, "ROS bags (ROS 1 .bag files, ROS 2 bag folders or .mcap files)"):
        return _read_rosbag(paths, mapping, msg_path, log, progress, names)


def _read_rosbag(paths, mapping, msg_path, log, progress, names=None):
    m = load_map(mapping)
    opts = m.check_source_options(SOURCE_OPTIONS, "ROS bag")
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = check_sources(paths)
    if m.mass_kind == "episode":
        raise m.error("[mass] episode", "bags have no episode attributes", "use [mass] feature or [mass] value")
    rule = TimeRule(opts.get("time", "receive"), lambda r, f: m.error("[source] time", r, f))
    held = opts.get("hold", [])
    if not all(isinstance(h, str) for h in held):
        raise m.error("[source] hold", f"is {held!r}, expected a list of field or topic names (strings)",
                      'list fields or topics, e.g. hold = ["/gripper.position"]')
    gap = opts.get("split_gap")
    if gap is not None and not gap > 0:
        raise m.error("[source] split_gap", f"is {gap}", "give the gap in seconds, a number > 0")
    extra_types = load_msg_types(msg_path) if msg_path is not None else None
    plan = _Plan(m, opts, set(held))
    say = log or (lambda line: None)

    episodes = []  # (id, {(field, index): column on the clock}, samples, bag name)
    names = bag_episode_names(paths) if names is None else list(names)
    if len(names) != len(paths):
        raise DataError(f"{len(names)} episode names for {len(paths)} bags; give one name per bag")
    cols = _BagColumns(m, ", ".join(str(p) for p in paths))
    time_lines = set()
    bar = progress_bar(progress, len(paths), "reading bags", "bag")
    for path, name in zip(paths, names):
        got = plan.read(path, rule, extra_types, progress)
        bar.update(1)
        line = rule.summary()
        if line not in time_lines:
            time_lines.add(line)
            say(line)
        bag_eps, note = plan.episodes(path, name, got, cols)
        say(note)
        episodes.extend(bag_eps)
    cols.episodes = episodes
    return assemble(m, cols, [e[2] for e in episodes], [e[0] for e in episodes])


class _Plan:
    """What the map reads from every bag: its fields, frames, clock and split."""

    def __init__(self, m, opts, held):
        self.m, self.held = m, held
        self.entries = [(describe(w, f), f) for w, f in m.fields()]
        self.expand = [(f"[{s}] {EXPAND_KEY} = {x!r}", x) for s, xs in m.expand.items() for x in xs]
        self.frames = {}  # (frame name) -> where, for frame: fields
        self.addresses = {}  # address text -> (Address, where)
        for where, f in self.entries:
            self._add(where, f.text)
        for where, x in self.expand:
            if x.startswith(FRAME_PREFIX):
                raise m.error(where, "a frame has no list of dimensions",
                              f"name its components ({', '.join(FRAME_COMPONENTS)})")
            self._add(where, x)
        topics = {a.topic for a, _ in self.addresses.values()} | ({TF_TOPICS[0]} if self.frames else set())
        self.topics = topics
        clock = opts.get("clock")
        if clock is None:
            if len(topics) > 1:
                self.clock = None
            else:
                clock = next(iter(topics))
        self.clock = None if clock is None else self._address(clock, "[source] clock")
        split = opts.get("split")
        self.split = None if split is None else self._address(split, "[source] split")

    def _address(self, text, where) -> Address:
        if "." not in text:
            if not text.startswith("/"):
                raise self.m.error(where, f"{text!r} is not a topic", 'write e.g. "/joint_states"')
            return Address(text, text, ())
        return parse_address(text, lambda r, f: self.m.error(where, r, f))

    def _add(self, where, text):
        if text.startswith(FRAME_PREFIX):
            name, dot, comp = text[len(FRAME_PREFIX):].partition(".")
            if name not in self.m.frames:
                known = ", ".join(sorted(self.m.frames)) or "none"
                raise self.m.error(where, f"frame {name!r} is not in [frames] (it has {known})",
                                   'add it, e.g. [frames] hand = { parent = "world", child = "hand_link" }')
            if comp not in FRAME_COMPONENTS:
                raise self.m.error(where, f"{comp!r} is not a pose component",
                                   f"use one of {', '.join(FRAME_COMPONENTS)}")
            self.frames.setdefault(name, where)
            return
        self.addresses.setdefault(text, (self._address(text, where), where))

    def _suggest_clock(self, info):
        state_topics = []
        for w, f in self.entries:
            if w.startswith("[state]") and not f.text.startswith(FRAME_PREFIX):
                state_topics.append(self.addresses[f.text][0].topic)
        state_topics += [self.addresses[x][0].topic for w, x in self.expand if w.startswith("[state]")]
        pool = sorted(set(state_topics) or self.topics)
        if self.frames and not state_topics:
            pool = sorted(set(pool) | {TF_TOPICS[0]})
        best = max(pool, key=lambda t: (info.counts.get(t, 0), t == pool[0]))
        rates = ", ".join(f"{t} {info.counts.get(t, 0)}" for t in sorted(self.topics))
        raise self.m.error("[source] clock", f"the map reads {len(self.topics)} topics ({rates} messages)",
                           f'name the topic whose times are the samples, e.g. clock = "{best}" (the fastest state '
                           "topic)")

    def read(self, path: Path, rule: TimeRule, extra_types, progress=False) -> dict:
        """Stream one bag: every series, the clock, the split, the /tf tree."""
        source = str(path)
        rule.used = {}
        series: dict[str, Series] = {}
        for text, (addr, where) in self.addresses.items():
            series[text] = Series(addr, where, source, rule.header(addr.topic),
                                  vector=any(x == text for _, x in self.expand))
        clock = self.clock
        clock_series = None
        split_series = None
        tree = TFTree(source, rule.header(TF_TOPICS[0])) if self.frames else None
        got = {"series": series, "tree": tree, "path": path}

        def handlers(info):
            if clock is None:
                self._suggest_clock(info)
            nonlocal clock_series, split_series
            self._check_publishers(path, info)
            clock_series = Series(clock, "[source] clock", source, rule.header(clock.topic), times_only=True)
            table: dict[str, list] = {}
            for s in series.values():
                table.setdefault(s.address.topic, []).append(s)
            table.setdefault(clock.topic, []).append(clock_series)
            if self.split is not None:
                split_series = Series(self.split, "[source] split", source, rule.header(self.split.topic),
                                      times_only=not self.split.path)
                table.setdefault(self.split.topic, []).append(split_series)
            if tree is not None:
                table.setdefault(TF_TOPICS[0], []).append(tree.handler(False))
                table.setdefault(TF_TOPICS[1], []).append(tree.handler(True))
            got["info"] = info
            return table

        wanted = set(self.topics) | ({clock.topic} if clock else set())
        if self.split is not None:
            wanted.add(self.split.topic)
        optional = set(TF_TOPICS) if self.frames else set()
        if self.frames:
            wanted |= set(TF_TOPICS)
        stream(path, wanted, handlers, typestore_types=extra_types, optional=optional - self._direct_topics(),
               progress=progress)
        got["clock"], got["split"] = clock_series, split_series
        for s in [*series.values(), clock_series] + ([split_series] if split_series is not None else []):
            if not len(s):
                what = "messages" if not s.address.path else "message with this field"
                raise DataError(f"{path}: {s.where}: {s.address.text!r}: the bag has no {what} "
                                f"(topic {s.address.topic}: {got['info'].counts.get(s.address.topic, 0)} "
                                "messages); record it, fix the selection or drop it from the map")
            rule.note(s.address.topic, rule.header(s.address.topic), s.stamped)
        if tree is not None:
            if not tree.edges:
                raise DataError(f"{path}: [frames]: the bag has no transform on /tf or /tf_static; record them")
            for topic, static in ((TF_TOPICS[0], False), (TF_TOPICS[1], True)):
                if topic in got["info"].types:
                    rule.note(topic, rule.header(topic) and not static, rule.header(topic) and not static)
        return got

    def _direct_topics(self) -> set:
        return {a.topic for a, _ in self.addresses.values()}

    def _check_publishers(self, path, info):
        if self.clock is not None and not self.clock.selects and info.publishers.get(self.clock.topic, 1) > 1:
            raise DataError(f"{path}: [source] clock: topic {self.clock.topic} has "
                            f"{info.publishers[self.clock.topic]} publishers, whose messages would all be samples; "
                            'select one by value, e.g. clock = "/tf.transforms[child_frame_id=hand]"')
        for text, (addr, where) in self.addresses.items():
            n = info.publishers.get(addr.topic, 1)
            if n > 1 and not addr.selects:
                raise DataError(f"{path}: {where}: {text!r} is ambiguous: topic {addr.topic} has {n} publishers, "
                                "whose messages would alternate; select the element by value (e.g. "
                                "transforms[child_frame_id=hand], position[name=joint1]) or record one publisher")

    def _is_held(self, addr: Address, latched: set, values) -> bool:
        return (values.dtype.kind in "biuUSb" or addr.text in self.held or addr.topic in self.held
                or _untouched(addr.text) in self.held or addr.topic in latched)

    def episodes(self, path: Path, name: str, got: dict, cols):
        """The bag's episodes on the clock, and the note of what was dropped."""
        m, info = self.m, got["info"]
        t_clock, _ = got["clock"].arrays()
        n_messages = t_clock.size
        t_clock = np.unique(t_clock)  # one sample per clock time
        arrays = {text: s.arrays() for text, s in got["series"].items()}
        spans = []
        for text, (addr, _) in self.addresses.items():
            t, v = arrays[text]
            spans.append(Span(addr.series_label, int(t[0]), int(t[-1]), self._is_held(addr, info.latched, v), t.size))
        tree = got["tree"]
        for fname, where in self.frames.items():
            parent, child = m.frames[fname]
            for label, a, b in tree.spans(parent, child, f"[frames] {fname}"):
                spans.append(Span(label, a, b, False, len(tree.samples[label.split("->")[-1]][0])))
        t0 = min([s.first for s in spans] + [int(t_clock[0])])
        clock_label = got["clock"].address.series_label if got["clock"].address.path else got["clock"].address.topic
        spans.append(Span(clock_label, int(t_clock[0]), int(t_clock[-1]), False, t_clock.size))
        labels = np.zeros(t_clock.size, dtype=np.int64)
        pre = np.ones(t_clock.size, dtype=bool)
        if self.split is not None:
            t_split, v_split = got["split"].arrays()
            if self.split.path:
                after = t_clock >= t_split[0]
                v = hold(t_split, v_split, t_clock)
                labels = np.concatenate([[0], np.cumsum(v[1:] != v[:-1])]) if v.size else labels
            else:
                after = t_clock >= t_split[0]
                labels = np.searchsorted(t_split, t_clock, side="right")
            pre = after
        keep, notes = overlap(str(path), clock_label, t_clock, spans, t0)
        if n_messages > t_clock.size:
            notes.append(f"{n_messages - t_clock.size} clock messages at a time another one already has")
        if got["tree"] is not None and got["tree"].unnamed:
            notes.append(f"{got['tree'].unnamed} /tf transforms with an empty frame name (as tf2 does)")
        n_split = int(np.sum(keep & ~pre))
        if n_split:
            notes.append(f"{n_split} before the first {self.split.text} message ({(t_split[0] - t0) * _NS:.3f} s)")
        keep &= pre
        t = t_clock[keep]
        labels = labels[keep]
        if t.size == 0:
            raise DataError(f"{path}: every sample of the clock {clock_label} lies before the first message of the "
                            f"split {self.split.text}; record the split marker from the start")
        gap = m.source.get("split_gap")
        if gap is not None:
            labels = labels * (t.size + 1) + np.concatenate([[0], np.cumsum(np.diff(t) * _NS > gap)])
        columns = {_TIME_KEY: t * _NS}  # the clock samples' stamps, in seconds
        for where, f in self.entries:
            columns[(f.name, f.index)] = self._column(f, arrays, tree, t, info)
        for where, x in self.expand:
            ts, v = arrays[x]
            addr = self.addresses[x][0]
            if v.ndim == 1:
                dims = [(sanitize_name(x), Field(x, x))]
                columns[(x, None)] = self._resample(addr, ts, v, t, info)
            else:
                dims = [(sanitize_name(f"{x}_{i}"), Field(f"{x}[{i}]", x, i)) for i in range(v.shape[1])]
                for i in range(v.shape[1]):
                    columns[(x, i)] = self._resample(addr, ts, v[:, i], t, info)
            if cols.expansions.setdefault(x, dims) != dims:
                raise DataError(f"{path}: {where}: the field has {len(dims)} values here but "
                                f"{len(cols.expansions[x])} in the bags before; name the dimensions one by one")
        cuts = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        bounds = np.concatenate([[0], cuts, [t.size]])
        many = self.split is not None or gap is not None
        eps = []
        for k in range(bounds.size - 1):
            a, b = int(bounds[k]), int(bounds[k + 1])
            eid = f"{name}-{k:03d}" if many else name
            eps.append((eid, {key: c[a:b] for key, c in columns.items()}, b - a, name))
        note = (f"{name}: {n_messages} samples of the clock {clock_label}, {t.size} kept"
                + (f" in {len(eps)} episodes" if many else "") + ("; dropped " + ", ".join(notes) if notes else ""))
        return eps, note

    def _column(self, f: Field, arrays, tree, t, info) -> np.ndarray:
        if f.text.startswith(FRAME_PREFIX):
            fname, _, comp = f.text[len(FRAME_PREFIX):].partition(".")
            parent, child = self.m.frames[fname]
            pose = matrix_to_pose(tree.pose(parent, child, t, f"[frames] {fname}"))
            return pose[:, FRAME_COMPONENTS.index(comp)]
        addr = self.addresses[f.text][0]
        ts, v = arrays[f.text]
        return self._resample(addr, ts, v, t, info)

    def _resample(self, addr, ts, v, t, info) -> np.ndarray:
        if self._is_held(addr, info.latched, v):
            return hold(ts, v, t)
        return interpolate((ts - ts[0]).astype(np.float64), v, (t - ts[0]).astype(np.float64))


def bag_episode_names(paths) -> list[str]:
    """The episode id of each bag (before any split): its name without ``.bag`` / ``.mcap``,
    numbered ``000_<name>``, ``001_<name>``, ... when two bags share a name."""
    names = [bag_id(Path(p)) for p in paths]
    if len(set(names)) != len(names):
        names = [f"{i:03d}_{n}" for i, n in enumerate(names)]
    return names


def _untouched(text: str) -> str:
    """A held entry may name the field without its trailing index (``/gripper.position``)."""
    return text.rsplit("[", 1)[0] if text.endswith("]") and text.rsplit("[", 1)[1][:-1].isdigit() else text


class _BagColumns:
    def __init__(self, m, source):
        self.m = m
        self.source = source
        self.expansions: dict[str, list] = {}
        self.episodes: list = []

    def values(self, f: Field, where: str) -> np.ndarray:
        return np.concatenate([cols[(f.name, f.index)] for _, cols, _, _ in self.episodes])

    def times(self) -> np.ndarray | None:
        # the clock is one sample per distinct time, so the stamps increase within an episode
        return np.concatenate([cols[_TIME_KEY] for _, cols, _, _ in self.episodes])

    def expand(self, name: str, where: str):
        return self.expansions[name]

    def episode_values(self, key: str, where: str) -> list:
        if key != "bag":
            raise MapError(f"{self.m.path}: {where}: bags have one episode attribute, 'bag' (the bag's name); "
                           "use \"episode:bag\" or a field")
        return [bag for _, _, _, bag in self.episodes]
