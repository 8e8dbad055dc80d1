"""robomimic / robosuite / LIBERO HDF5 demonstration files, read with h5py.

The layout (robomimic's dataset structure)::

    data/                      attrs: total, env_args (JSON)
        demo_0/                attrs: num_samples (N), model_file, ...
            actions            (N, A)
            obs/<key>          (N, ...) observation before each action
            next_obs/<key>     (N, ...) observation after each action
            states, rewards, dones, ...   (N, ...)
    mask/<filter_key>          names of the demos in a split (e.g. train, valid)

A map field is a dataset path inside a demo, ``"obs/robot0_eef_pos[0]"``, ``"actions[2]"``.
An observation ``obs/<key>`` gives N + 1 samples: ``obs/<key>`` then the last row of
``next_obs/<key>``.  The trajectory has N + 1 samples when every state, command, meta and
mass field has them; when one does not (a field of ``actions``/``states``, or an observation
without ``next_obs``, as LIBERO files store them), it has N samples and the last action,
which leads to no recorded state, is dropped.  Demos are read in numeric order.

Times: robomimic stores no time stamps, but its environments step at a fixed control rate,
``env_kwargs.control_freq`` (Hz) of the ``data`` group's ``env_args``; sample t of a demo is then
at t / control_freq seconds.  ``[source] control_rate`` (Hz) gives the rate when the file does
not (or overrides it); without either the trajectories have no times.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from contacthmm.data.guard import check_size, guarded, integer
from contacthmm.errors import DataError
from contacthmm.io._deps import require
from contacthmm.io.assemble import assemble, source_path
from contacthmm.io.mapping import Field, describe, load_map, sanitize_name
from contacthmm.io.progress import closes_bars, progress_bar

__all__ = ["read_robomimic", "robomimic_demos"]

SOURCE_OPTIONS = {"filter_key": str, "demos": list, "control_rate": (int, float)}
_DEMO_RE = re.compile(r"^demo_([0-9]+)$")


@closes_bars
def read_robomimic(path, mapping, *, filter_key=None, demos=None, progress=False):
    """Read a robomimic-layout HDF5 file into trajectories.

    Parameters
    ----------
    path : str or path-like
        The ``.hdf5`` file.
    mapping : str, path-like or dict
        The import map; fields are dataset paths inside a demo (``"obs/<key>[i]"``,
        ``"actions[i]"``); ``"episode:<attr>"`` meta entries and ``[mass] episode`` read the
        demo group's attributes, or the ``data`` group's (``env_args``) when the demo lacks it.
        ``[source] filter_key`` and ``[source] demos`` select demos; ``[source] control_rate``
        (Hz) gives the control rate when ``env_args`` does not.
    filter_key : str, optional
        Read only the demos listed in ``mask/<filter_key>`` (e.g. ``"train"``).
    demos : sequence of str, optional
        Read only these demos (e.g. ``["demo_0", "demo_3"]``).
    progress : bool, default False
        Show a progress bar over the demos' fields on stderr (after a second).

    Returns
    -------
    TrajectorySet
        One trajectory per demo, id = the demo's name, in numeric order; times t / rate (s)
        when the control rate is known.

    Raises
    ------
    DataError
        A malformed file, or a map that does not fit it (file, field and fix named).
    """
    h5py = require("h5py", "robomimic HDF5 files")
    m, opts, filter_key, demos = _options(mapping, filter_key, demos)
    path = source_path(path)
    fh = _open(h5py, path)
    # whatever a damaged file makes h5py or numpy raise: one DataError naming the dataset
    with fh, guarded(path, "a robomimic HDF5 file (data/demo_<i>/actions, obs/<key>, ...)") as r:
        data, names = _demo_names(fh, path, filter_key, demos, r, h5py)
        cols = _Columns(str(path), m, data, names, r, h5py, progress)
        r.at("data (attribute env_args)", "JSON with env_kwargs.control_freq, a rate in Hz")
        cols.rate = _control_rate(m, opts, data, str(path), r)
        r.at(None)  # the datasets are read; what remains is the map's own checks
        return assemble(m, cols, cols.lengths, names)


def robomimic_demos(path, mapping, *, filter_key=None, demos=None) -> list[tuple[str, int]]:
    """The demos :func:`read_robomimic` would read (same arguments and selection), each with its
    number of actions N, without reading any of their data: ``[(name, N), ...]`` in numeric order."""
    h5py = require("h5py", "robomimic HDF5 files")
    _, _, filter_key, demos = _options(mapping, filter_key, demos)
    path = source_path(path)
    fh = _open(h5py, path)
    with fh, guarded(path, "a robomimic HDF5 file (data/demo_<i>/actions, obs/<key>, ...)") as r:
        data, names = _demo_names(fh, path, filter_key, demos, r, h5py)
        out = []
        for demo in names:
            node = data[demo]
            r.at(f"data/{demo}/actions", "a dataset with one row per action (N, ...)")
            actions = node["actions"] if isinstance(node, h5py.Group) and "actions" in node else None
            if not isinstance(actions, h5py.Dataset) or not actions.shape:
                raise DataError(f"{path}: data/{demo} has no 'actions' dataset; a demo needs its N actions")
            out.append((demo, int(actions.shape[0])))
        return out


def _open(h5py, path):
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DataError(f"{path}: not a readable HDF5 file ({exc})") from None


def _options(mapping, filter_key, demos):
    m = load_map(mapping)
    opts = m.check_source_options(SOURCE_OPTIONS, "robomimic")
    filter_key = opts.get("filter_key") if filter_key is None else filter_key
    if demos is None and "demos" in opts:
        demos = opts["demos"]
        if not all(isinstance(d, str) for d in demos):
            raise m.error("[source] demos", f"is {demos!r}", 'list demo names, e.g. demos = ["demo_0", "demo_3"]')
    for where, f in [(w, f) for w, f in m.fields()] + [(f"{s}.*", Field(x, x)) for s, xs in m.expand.items()
                                                       for x in xs]:
        if f.name.startswith("/"):  # "/data/demo_0/obs/x" would name one demo's dataset for every demo
            inside = re.sub(r"^/(data/[^/]*/)?", "", f.text)
            raise m.error(_Columns._label(where, f), f"{f.text!r} is an absolute HDF5 path, but a field is read "
                          "inside each demo", f"write the path inside the demo, {inside!r}")
    return m, opts, filter_key, demos


def _demo_names(fh, path, filter_key, demos, r, h5py):
    """The ``data`` group and the names of the selected demos, in numeric order."""
    if "data" not in fh or not isinstance(fh["data"], h5py.Group):
        raise DataError(f"{path}: no 'data' group; a robomimic file keeps its demos in data/demo_<i>")
    data = fh["data"]
    names = sorted((k for k in data if _DEMO_RE.match(k)), key=lambda k: int(_DEMO_RE.match(k)[1]))
    if filter_key is not None:
        mask = f"mask/{filter_key}"
        if mask not in fh:
            have = sorted(fh["mask"]) if "mask" in fh and isinstance(fh["mask"], h5py.Group) else []
            raise DataError(f"{path}: no filter key {filter_key!r} (no dataset {mask}); the file has {have}")
        r.at(mask, "a dataset of demo names (UTF-8 strings)")
        if not isinstance(fh[mask], h5py.Dataset) or fh[mask].dtype.kind not in "SUO":
            raise r.error(f"a {_kind(fh[mask])}")
        check_size(r, fh[mask].shape, fh[mask].dtype.itemsize or 8)
        listed = {_decode(v, r) for v in np.asarray(fh[mask][()]).ravel()}
        names = [n for n in names if n in listed]
    if demos is not None:
        wanted = [str(d) for d in demos]
        missing = [d for d in wanted if d not in data]
        if missing:
            raise DataError(f"{path}: no demo {missing[0]!r} in data/; the file has {len(names)} demos")
        names = [n for n in names if n in set(wanted)]
    if not names:
        raise DataError(f"{path}: no demos (data/demo_<i> groups) to read")
    return data, names


def _control_rate(m, opts, data, source: str, r) -> float | None:
    """The control rate (Hz): ``[source] control_rate``, else ``env_args``' ``control_freq``."""
    if "control_rate" in opts:
        rate = float(opts["control_rate"])
        if not (math.isfinite(rate) and rate > 0):
            raise m.error("[source] control_rate", f"is {opts['control_rate']!r}", "give the rate in Hz, a number > 0")
        return rate
    raw = data.attrs.get("env_args")
    try:
        freq = json.loads(_decode(raw, r))["env_kwargs"]["control_freq"]
    except (TypeError, ValueError, KeyError, DataError):  # no env_args, not JSON, or no control_freq: no times
        return None
    if isinstance(freq, bool) or not isinstance(freq, (int, float)) or not (math.isfinite(freq) and freq > 0):
        raise DataError(f"{source}: data/ env_args gives env_kwargs.control_freq = {freq!r}, not a rate in Hz; "
                        "give [source] control_rate in the map")
    return float(freq)


def _decode(v, r) -> str:
    if isinstance(v, bytes):
        try:
            return v.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise r.error(f"the name {v[:40]!r} is not UTF-8 ({exc.reason} at byte {exc.start})") from None
    return str(v)


def _kind(node) -> str:
    """What an HDF5 node is, for messages: 'group', '0-d dataset', '(N, 3) float64 dataset'."""
    if not hasattr(node, "dtype"):
        return "group"
    if node.shape is None:
        return "dataset without data (an empty dataspace)"
    return "0-d dataset" if node.shape == () else f"{node.shape} {node.dtype} dataset"


class _Columns:
    def __init__(self, source, m, data, names, r, h5py, progress=False):
        self.source = source
        self.data = data
        self.names = names
        self.r, self.h5py = r, h5py
        fields = [(w, f) for w, f in m.fields()]
        fields += [(f"{s}.*", Field(x, x)) for s, xs in m.expand.items() for x in xs]
        self.raw: dict[str, list[np.ndarray]] = {}
        self.n_actions = np.empty(len(names), dtype=np.int64)
        for i, demo in enumerate(names):
            g = data[demo]
            r.at(f"data/{demo}", "a group of the demo's datasets")
            if not isinstance(g, h5py.Group):
                raise r.error(f"a {_kind(g)}")
            if "actions" not in g:
                raise DataError(f"{source}: data/{demo} has no 'actions' dataset; a demo needs its N actions")
            self.n_actions[i] = self._dataset(demo, "actions").shape[0]
            r.at(f"data/{demo}", "an attribute num_samples that is an integer >= 0")
            n_attr = g.attrs.get("num_samples")
            if n_attr is not None:
                n_attr = integer(r, n_attr, "attribute num_samples")
            if n_attr is not None and int(n_attr) != self.n_actions[i]:
                raise DataError(f"{source}: data/{demo}: attribute num_samples = {int(n_attr)} but 'actions' has "
                                f"{self.n_actions[i]} rows; the file is damaged")
        sample_fields = set()
        self._bar = progress_bar(progress, len({f.name for _, f in fields}) * len(names), "reading demos", "dataset")
        for where, f in fields:
            self._load(f, where)
        for where, f in fields:
            # per-action fields (actions, integrated deltas) do not decide how many samples a demo has
            if not where.startswith("action.") and not f.integrate:
                sample_fields.add(f.name)
        rows = np.array([[a.shape[0] for a in self.raw[name]] for name in sorted(sample_fields)]
                        ).reshape(len(sample_fields), len(names))
        self.lengths = rows.min(axis=0) if rows.size else self.n_actions + 1

    def _dataset(self, demo, name):
        """data/<demo>/<name>, checked to be a dataset of at least one dimension within the size cap."""
        node = self.data[demo][name]
        self.r.at(f"data/{demo}/{name}", "a dataset with one row per sample (N, ...)")
        if not isinstance(node, self.h5py.Dataset) or node.shape == () or node.shape is None:
            raise self.r.error(f"a {_kind(node)}")
        check_size(self.r, node.shape, node.dtype.itemsize)
        return node

    @staticmethod
    def _label(where, f):
        return f"[{where[:-2]}] * = {f.name!r}" if where.endswith(".*") else describe(where, f)

    def _where(self, demo, name):
        return f"{self.source}: data/{demo}/{name}"

    def _load(self, f: Field, where: str):
        if f.name in self.raw:
            return
        arrays = []
        for demo in self.names:
            g = self.data[demo]
            if f.name not in g:
                have = sorted(f"obs/{k}" for k in g.get("obs", {})) + sorted(k for k in g if k not in ("obs", "next_obs"))
                raise DataError(f"{self.source}: {self._label(where, f)}: data/{demo} has no "
                                f"dataset {f.name!r}; it has {have}; fix the map")
            node = self._dataset(demo, f.name)
            n = g["actions"].shape[0]
            if len(node.shape) > 2:
                raise DataError(f"{self.source}: {f.name!r} has shape {node.shape[1:]} per sample (an image?); only "
                                "scalars and vectors can become columns; fix the map")
            arr = np.asarray(node[()])
            arr = arr.reshape(arr.shape[0], int(np.prod(arr.shape[1:])))  # (N, width), also for N = 0
            if arr.shape[0] != n:
                raise DataError(f"{self._where(demo, f.name)} has {arr.shape[0]} rows but the demo has {n} actions; "
                                "the file is damaged")
            if f.name.startswith("obs/"):
                nxt = "next_obs/" + f.name[4:]
                if nxt in g:
                    last = np.asarray(self._dataset(demo, nxt)[()])
                    if last.shape[0] != n or last.size != n * arr.shape[1]:
                        raise DataError(f"{self._where(demo, nxt)} has shape {last.shape}, not that of {f.name} "
                                        f"{arr.shape}; the file is damaged")
                    arr = np.concatenate([arr, last[-1:].reshape(-1, arr.shape[1])])
            if arrays and arr.shape[1] != arrays[0].shape[1]:
                raise DataError(f"{self._where(demo, f.name)} has {arr.shape[1]} values per sample but "
                                f"{arrays[0].shape[1]} in data/{self.names[0]}; {self._label(where, f)} needs the "
                                "same width in every demo (the file is damaged, or read the demos apart)")
            if f.index is not None and f.index >= arr.shape[1]:
                raise DataError(f"{self.source}: {self._label(where, f)}: index {f.index} is "
                                f"out of range, {f.name!r} has {arr.shape[1]} dimension(s) (0..{arr.shape[1] - 1}); "
                                "fix the index in the map")
            if f.index is None and arr.shape[1] > 1 and not where.endswith(".*"):
                raise DataError(f"{self.source}: {self._label(where, f)}: {f.name!r} has "
                                f"{arr.shape[1]} dimensions; name one as '{f.name}[i]', or list it under \"*\"")
            arrays.append(arr)
            self._bar.update(1)
        self.raw[f.name] = arrays

    rate: float | None = None

    def times(self) -> np.ndarray | None:
        if self.rate is None:
            return None
        return np.concatenate([np.arange(L) / self.rate for L in self.lengths])

    def values(self, f: Field, where: str) -> np.ndarray:
        parts = []
        for arr, L in zip(self.raw[f.name], self.lengths):
            col = arr[:L, 0 if f.index is None else f.index]
            if col.shape[0] < L:  # a per-action field when the demo has N + 1 samples: its last row is dropped
                col = np.concatenate([col, col[-1:]])
            parts.append(col)
        return np.concatenate(parts)

    def expand(self, name: str, where: str):
        width = self.raw[name][0].shape[1]
        base = sanitize_name(name.split("/", 1)[1] if name.startswith(("obs/", "next_obs/")) else name)
        return [(f"{base}_{i}", Field(f"{name}[{i}]", name, i)) for i in range(width)]

    def episode_values(self, key: str, where: str) -> list:
        out = []
        for demo in self.names:
            attrs = self.data[demo].attrs
            if key not in attrs:
                attrs = self.data.attrs  # a file-wide attribute (env_args, ...) holds for every demo
            if key not in attrs:
                raise DataError(f"{self.source}: {where}: data/{demo} has no attribute {key!r}; it has "
                                f"{sorted(self.data[demo].attrs)} (and data/ has {sorted(self.data.attrs)}); "
                                "fix the map")
            v = attrs[key]
            out.append(v.item() if isinstance(v, np.ndarray) and v.size == 1 else v)
        return out
