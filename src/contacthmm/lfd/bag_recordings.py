"""Tactile recordings in ROS bags -> demonstration feature columns (``docs/demonstration-format.md``).

A lab's soft tactile sensor (a depth camera inside a membrane) publishes
``sensor_msgs/PointCloud2`` readings; the sensor's pose is on ``/tf`` and what was commanded
on other topics.  :func:`featurize_bags` reads one demonstration per bag (ROS 1 ``.bag``,
ROS 2 bag folder or ``.mcap`` file), streamed, one cloud at a time:

* the samples are the cloud messages' times (receive times, or header stamps with
  ``time="header"``), kept where every other series has values (the clock rules of
  :mod:`contacthmm.io.rosbag`; what is dropped is reported through ``log``);
* each cloud is decoded from its declared layout (:mod:`contacthmm.io.ros_clouds`; organised
  or not, NaN points are missing returns) and compared with the undeformed reference: a file,
  or the mean of each bag's first ``reference_frames`` clouds (NaN where a point has no return
  in any of them);
* the features are those of :func:`~contacthmm.tactile.cloud_features.extract_features`
  (the paper's sign rule) with the sensor's pose ``pose = (parent, child)`` composed along
  ``/tf`` + ``/tf_static`` at the cloud's time (identity when not given: camera-frame
  features);
* ``outputs`` name the commanded values, ``{name: "/topic.field[selector]"}``, interpolated
  (floating point) or held (``hold``, integer fields, latched topics) at the cloud times.

The demonstration's meta columns are ``in_contact`` (0/1) and ``n_deformed``, as for a folder
of recordings (:mod:`contacthmm.lfd.recordings`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from contacthmm.data.demo_format import Demonstration, DemonstrationSet
from contacthmm.data.guard import guarded, read_npy
from contacthmm.errors import DataError
from contacthmm.tactile.cloud_features import (
    BATCH_CHUNK_FRAMES, DEFORMATION_THRESHOLD, MANIPULATION_SPEC, TactileFeatureSeries, _sign_rule, _spec_tokens,
    extract_features_batch, feature_names,
)

__all__ = ["featurize_bags"]


def featurize_bags(paths, cloud_topic: str, *, reference=None, reference_frames: int | None = None, pose=None,
                   outputs=None, time="receive", hold=(), spec=MANIPULATION_SPEC,
                   threshold: float = DEFORMATION_THRESHOLD, msg_path=None, log=None) -> DemonstrationSet:
    """One demonstration per bag from its PointCloud2 topic (rules: module docstring).

    Parameters
    ----------
    paths : str, path-like or sequence of them
        ROS 1 ``.bag`` files, ROS 2 bag folders and/or ``.mcap`` files.
    cloud_topic : str
        The ``sensor_msgs/PointCloud2`` topic of the tactile sensor.
    reference : str, path-like or array_like, shape (H, W, 3) or (N, 3), optional
        The undeformed reading (a ``.npy`` file or an array), shared by every bag.
    reference_frames : int, optional
        Instead of ``reference``: the mean of each bag's first ``reference_frames`` clouds.
    pose : (str, str), optional
        (parent, child) frames: the sensor's (camera's) pose in the world frame of the features.
    outputs : dict str -> str, optional
        Output name -> field address on another topic (what was commanded).
    time : "receive", "header" or dict topic -> "receive" | "header"
    hold : sequence of str
        Output fields or topics to hold rather than interpolate.
    spec : sequence of str
        Feature blocks (``c``, ``lambda``, ``e1``, ``e2``, ``e3``), default ``c, lambda, e1``.
    threshold : float
        Deformation threshold (m).
    msg_path : path-like, optional
        A folder of ``.msg`` / ``.idl`` definitions for custom types.
    log : callable, optional
        Called with one line per note (time sources, samples dropped).

    Returns
    -------
    DemonstrationSet
        Inputs ``S`` (T, d) = the feature vector of ``spec``; outputs ``A`` (T, O) in the order
        of ``outputs``; id = the bag's name.
    """
    shown = paths if isinstance(paths, (str, Path)) else ", ".join(str(p) for p in paths)
    # a last net for what a damaged bag makes rosbags, mcap or numpy raise outside the guarded steps
    with guarded(shown, "ROS bags with a sensor_msgs/PointCloud2 topic"):
        return _featurize_bags(paths, cloud_topic, reference, reference_frames, pose, outputs, time, hold, spec,
                               threshold, msg_path, log)


def _featurize_bags(paths, cloud_topic, reference, reference_frames, pose, outputs, time, hold, spec, threshold,
                    msg_path, log):
    from contacthmm.io.mapping import MapError
    from contacthmm.io.ros_bags import bag_id, check_sources, load_msg_types
    from contacthmm.io.ros_clock import TimeRule
    from contacthmm.io.ros_fields import parse_address

    tokens = _spec_tokens(spec)
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = check_sources(paths)
    if not isinstance(cloud_topic, str) or not cloud_topic.startswith("/") or "." in cloud_topic:
        raise DataError(f"the cloud topic must be a topic name such as '/tactile/points', got {cloud_topic!r}")
    if (reference is None) == (reference_frames is None):
        raise DataError("give the undeformed reference either as a file or array (reference=) or as the number of "
                        "first clouds of each bag to average (reference_frames=), not both or neither")
    if reference_frames is not None and (isinstance(reference_frames, bool) or not isinstance(reference_frames, int)
                                         or reference_frames < 1):
        raise DataError(f"reference_frames must be a whole number >= 1 (clouds averaged), got {reference_frames!r}")
    shared = None if reference is None else _reference(reference)
    if pose is not None and (len(pose) != 2 or not all(isinstance(f, str) and f.strip("/") for f in pose)):
        raise DataError(f"pose must be (parent frame, sensor frame), got {pose!r}")
    outputs = dict(outputs or {})
    addresses = {}
    for name, text in outputs.items():
        where = f"output {name}"
        if not isinstance(text, str):
            raise DataError(f"{where}: the field must be a string such as '/cmd.twist.linear.x', got {text!r}")
        addresses[name] = parse_address(text, lambda r, f, w=where: MapError(f"{w}: {r}; {f}"))
    rule = TimeRule(time, lambda r, f: DataError(f"time {r}; {f}"))
    extra = load_msg_types(msg_path) if msg_path is not None else None
    say = log or (lambda line: None)
    demos, lines = [], set()
    names = [bag_id(p) for p in paths]
    if len(set(names)) != len(names):
        names = [f"{i:03d}_{n}" for i, n in enumerate(names)]
    for path, name in zip(paths, names):
        d, notes = _one_bag(path, name, cloud_topic, shared, reference_frames, pose, addresses, rule, set(hold),
                            tokens, threshold, extra)
        line = rule.summary()
        if line not in lines:
            lines.add(line)
            say(line)
        say(notes)
        demos.append(d)
    try:
        return DemonstrationSet(demos)
    except DataError as exc:
        raise DataError(f"{', '.join(str(p) for p in paths)}: {exc}") from None


def _reference(reference) -> np.ndarray:
    what = "the undeformed cloud: a numeric .npy array (H, W, 3) or (N, 3)"
    if isinstance(reference, (str, Path)):
        ref = read_npy(reference, what)
        with guarded(reference, what, "its values", "numbers") as r:
            if ref.dtype.kind not in "biuf":
                raise r.error(f"{ref.dtype} values")
            ref = ref.astype(np.float64)
    else:
        ref = np.asarray(reference, dtype=np.float64)
    name = f"{reference}: " if isinstance(reference, (str, Path)) else ""
    if ref.ndim not in (2, 3) or ref.shape[-1] != 3 or ref.size == 0:
        raise DataError(f"{name}the reference cloud must be (H, W, 3) or (N, 3), got {ref.shape}")
    if np.isinf(ref).any():
        raise DataError(f"{name}the reference cloud has infinite coordinates; mark missing returns with NaN instead")
    return ref


class _Clouds:
    """Featurises the clouds of one bag as they stream past (camera frame), keeping ~20 numbers each."""

    def __init__(self, where, reference, n_first, use_header, threshold):
        self.where, self.ref, self.n_first = where, reference, n_first
        self.use_header, self.threshold = use_header, threshold
        self.times, self.pending, self.parts = [], [], []
        self.stamped = False
        self.shape = None

    def __call__(self, msg, receive_ns):
        from contacthmm.io.ros_clouds import cloud_points
        from contacthmm.io.ros_fields import _stamp

        pts = cloud_points(msg, self.where)
        if self.shape is None:
            self.shape = pts.shape
        elif pts.shape != self.shape:
            raise DataError(f"{self.where}: cloud {len(self.times)} has {pts.shape[:-1]} points but the first had "
                            f"{self.shape[:-1]}; the features compare every point with the reference point of the "
                            "same index, so the cloud must keep its size (record the organised cloud)")
        stamp = _stamp(msg) if self.use_header else None
        self.stamped |= stamp is not None
        self.times.append(receive_ns if stamp is None else stamp)
        self.pending.append(pts)
        if self.ref is None and len(self.pending) == self.n_first:
            with warnings.catch_warnings():  # a point without a return in every frame: NaN is the answer
                warnings.simplefilter("ignore", RuntimeWarning)
                self.ref = np.nanmean(np.stack(self.pending), axis=0)
        if self.ref is not None and len(self.pending) >= BATCH_CHUNK_FRAMES:
            self._flush()

    def _flush(self):
        if not self.pending:
            return
        if self.ref.shape != self.pending[0].shape:
            raise DataError(f"{self.where}: the clouds have {self.pending[0].shape[:-1]} points but the reference "
                            f"has {self.ref.shape[:-1]}; they must match point for point")
        try:
            self.parts.append(extract_features_batch(np.stack(self.pending), self.ref, threshold=self.threshold))
        except DataError as exc:
            raise DataError(f"{self.where}: {exc}") from None
        self.pending = []

    def finish(self) -> TactileFeatureSeries:
        if self.ref is None:
            raise DataError(f"{self.where}: the bag has {len(self.times)} clouds, fewer than the {self.n_first} "
                            "asked for the reference; give fewer reference frames or a reference file")
        self._flush()
        fields = ("centroid", "variances", "axes", "n_deformed", "in_contact")
        return TactileFeatureSeries(*(np.concatenate([getattr(p, f) for p in self.parts]) for f in fields))


def _one_bag(path, name, cloud_topic, shared, n_first, pose, addresses, rule, held, tokens, threshold, extra):
    from contacthmm.io.resample import hold as hold_values, interpolate
    from contacthmm.io.ros_bags import stream
    from contacthmm.io.ros_clock import Series, Span, overlap
    from contacthmm.io.ros_frames import TF_TOPICS, TFTree

    source = str(path)
    rule.used = {}
    clouds = _Clouds(f"{path}: {cloud_topic}", shared, n_first, rule.header(cloud_topic), threshold)
    series = {n: Series(a, f"output {n} = {a.text!r}", source, rule.header(a.topic)) for n, a in addresses.items()}
    tree = TFTree(source, rule.header(TF_TOPICS[0])) if pose is not None else None
    got = {}

    def handlers(info):
        got["info"] = info
        types = info.types.get(cloud_topic, "")
        if types and "PointCloud2" not in types:
            raise DataError(f"{path}: topic {cloud_topic} has the type {types}, not sensor_msgs/PointCloud2; name the "
                            "tactile sensor's cloud topic")
        for n, a in addresses.items():
            if info.publishers.get(a.topic, 1) > 1 and not a.selects:
                raise DataError(f"{path}: output {n} = {a.text!r} is ambiguous: topic {a.topic} has "
                                f"{info.publishers[a.topic]} publishers; select the element by value or record one")
        table = {cloud_topic: [clouds]}
        for s in series.values():
            table.setdefault(s.address.topic, []).append(s)
        if tree is not None:
            table.setdefault(TF_TOPICS[0], []).append(tree.handler(False))
            table.setdefault(TF_TOPICS[1], []).append(tree.handler(True))
        return table

    topics = {cloud_topic} | {a.topic for a in addresses.values()} | (set(TF_TOPICS) if pose is not None else set())
    optional = (set(TF_TOPICS) - {a.topic for a in addresses.values()}) if pose is not None else set()
    stream(path, topics, handlers, typestore_types=extra, optional=optional)
    info = got["info"]
    if not clouds.times:
        raise DataError(f"{path}: topic {cloud_topic} has no messages; record the tactile sensor")
    feats = clouds.finish()
    rule.note(cloud_topic, rule.header(cloud_topic), clouds.stamped)
    t_all = np.asarray(clouds.times, dtype=np.int64)
    order = np.argsort(t_all, kind="stable")
    t_sorted = t_all[order]
    first = np.ones(t_sorted.size, dtype=bool)
    first[1:] = t_sorted[1:] != t_sorted[:-1]  # two clouds at one time: the first received
    order, t_clock = order[first], t_sorted[first]
    spans = [Span(cloud_topic, int(t_clock[0]), int(t_clock[-1]), False, t_clock.size)]
    arrays = {}
    for n, s in series.items():
        if not len(s):
            raise DataError(f"{path}: {s.where}: the bag has no message with this field (topic {s.address.topic}: "
                            f"{info.counts.get(s.address.topic, 0)} messages); record it or fix the selection")
        rule.note(s.address.topic, rule.header(s.address.topic), s.stamped)
        ts, v = s.arrays()
        if v.dtype.kind not in "biuf":
            raise DataError(f"{path}: {s.where}: the field holds {v.dtype} values, not numbers; name a numeric field")
        is_held = (v.dtype.kind in "biu" or s.address.text in held or s.address.topic in held
                   or s.address.topic in info.latched)
        arrays[n] = (ts, v, is_held)
        spans.append(Span(s.address.series_label, int(ts[0]), int(ts[-1]), is_held, ts.size))
    if tree is not None:
        if not tree.edges:
            raise DataError(f"{path}: pose {pose}: the bag has no transform on /tf or /tf_static; record them")
        rule.note(TF_TOPICS[0], rule.header(TF_TOPICS[0]), rule.header(TF_TOPICS[0]))
        for label, a, b in tree.spans(pose[0], pose[1], "pose"):
            spans.append(Span(label, a, b, False, len(tree.samples[label.split("->")[-1]][0])))
    t0 = min(s.first for s in spans)
    keep, notes = overlap(source, cloud_topic, t_clock, spans, t0)
    idx, t = order[keep], t_clock[keep]
    if pose is None:
        centroid, axes = feats.centroid[idx], feats.axes[idx]
    else:
        T = tree.pose(pose[0], pose[1], t, "pose")
        R = T[:, :3, :3]
        # the same operations as extract_features with the pose (its camera-frame axes are
        # already sign-ruled; the rule is applied again in the world frame)
        centroid = np.einsum("tij,tj->ti", R, feats.centroid[idx]) + T[:, :3, 3]
        axes = _sign_rule(np.matmul(R, feats.axes[idx]))
    world = TactileFeatureSeries(centroid, feats.variances[idx], axes, feats.n_deformed[idx], feats.in_contact[idx])
    S = world.vector(tokens)
    A = np.zeros((t.size, len(arrays)))
    for j, (n, (ts, v, is_held)) in enumerate(arrays.items()):
        if is_held:
            A[:, j] = hold_values(ts, v, t)
        else:
            A[:, j] = interpolate((ts - ts[0]).astype(np.float64), v, (t - ts[0]).astype(np.float64))
    meta = {"in_contact": world.in_contact.astype(int).astype(str), "n_deformed": world.n_deformed.astype(str)}
    note = (f"{name}: {len(clouds.times)} clouds on {cloud_topic}, {t.size} kept"
            + ("; dropped " + ", ".join(notes) if notes else "")
            + (f"; {len(clouds.times) - t_clock.size} at a time already taken" if len(clouds.times) > t_clock.size
               else ""))
    try:
        return Demonstration(name, S, A, feature_names(tokens), tuple(arrays), meta), note
    except DataError as exc:
        raise DataError(f"{path}: {exc}") from None
