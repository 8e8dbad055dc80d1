"""Trajectory sets as compressed ``.npz`` files: ``save_npz`` and ``load_npz``, lossless.

Written with ``np.savez_compressed`` and read with ``np.load(..., allow_pickle=False)``: no
object arrays, no pickle; strings are numpy unicode arrays.  The samples of all trajectories
are concatenated along the first axis; ``lengths`` splits them again.  Keys (T trajectories,
R = sum of their N+1 samples, D states, C commands, A actions, M meta columns):

==================  ==========  ============================================================
key                 dtype       shape / meaning
==================  ==========  ============================================================
``format``          unicode     () ``"contacthmm-trajectories"``
``version``         int64       () :data:`NPZ_VERSION`
``ids``             unicode     (T,)
``lengths``         int64       (T,) samples N+1 of each trajectory (>= 2)
``masses``          float64     (T,) NaN where unknown
``state_names``     unicode     (D,)
``command_names``   unicode     (C,)
``action_names``    unicode     (A,)
``meta_names``      unicode     (M,)
``states``          float64     (R, D)
``commands``        float64     (R, C)
``actions``         float64     (R - T, A) (the N actions of each trajectory)
``meta``            unicode     (R, M)
``meta_present``    bool        (T, M) whether trajectory t has meta column m
``times``           float64     (R,) sample times in seconds, NaN in trajectories without
``has_times``       bool        (T,) whether trajectory t has times
==================  ==========  ============================================================

Version 1 files (written before the ``time`` column existed) have neither ``times`` nor
``has_times``; they are read as trajectories without times.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.data.guard import guarded, read_npz
from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError

__all__ = ["NPZ_FORMAT", "NPZ_VERSION", "save_npz", "load_npz"]

#: Value of the ``format`` key of a trajectory ``.npz`` file.
NPZ_FORMAT = "contacthmm-trajectories"
#: Version of the key layout written by :func:`save_npz`.
NPZ_VERSION = 2
#: Every version :func:`load_npz` reads (1: without times).
READ_VERSIONS = (1, 2)

# key -> (dtype kind, number of dimensions)
_KEYS = {
    "format": ("U", 0), "version": ("iu", 0), "ids": ("U", 1), "lengths": ("iu", 1), "masses": ("f", 1),
    "state_names": ("U", 1), "command_names": ("U", 1), "action_names": ("U", 1), "meta_names": ("U", 1),
    "states": ("f", 2), "commands": ("f", 2), "actions": ("f", 2), "meta": ("U", 2), "meta_present": ("b", 2),
}
#: The keys version 2 adds.
_TIME_KEYS = {"times": ("f", 1), "has_times": ("b", 1)}


def _strings(values) -> np.ndarray:
    """A 1-D numpy unicode array (never object); '<U1' when empty."""
    values = list(values)
    return np.array(values, dtype=str) if values else np.zeros(0, dtype="<U1")


def save_npz(trajectories: TrajectorySet | Iterable[Trajectory], path: str | os.PathLike) -> Path:
    """Save trajectories to a compressed ``.npz`` file, all-or-nothing and lossless.

    Parameters
    ----------
    trajectories : TrajectorySet or iterable of Trajectory
        At least one trajectory, all with the same state/command/action names (meta columns
        may differ between trajectories).
    path : str or path-like
        The file, written exactly at this name (no ``.npz`` is appended); its folder must exist.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    DataError
        For an empty set, a string numpy cannot store exactly (one ending in the NUL
        character), or an unwritable path; nothing is written.
    """
    name = str(path)
    tset = trajectories if isinstance(trajectories, TrajectorySet) else TrajectorySet(trajectories)
    if len(tset) == 0:
        raise DataError(f"refusing to write {name}: there are no trajectories (a file needs at least one)")
    meta_names = tset.meta_names
    lengths = np.array([len(t) for t in tset], dtype=np.int64)
    rows = int(lengths.sum())
    meta = np.full((rows, len(meta_names)), "", dtype=object)  # filled, then converted to unicode
    present = np.zeros((len(tset), len(meta_names)), dtype=bool)
    start = 0
    for i, t in enumerate(tset):
        for m, key in enumerate(meta_names):
            if key in t.meta:
                meta[start:start + len(t), m] = t.meta[key]
                present[i, m] = True
        start += len(t)
    arrays = dict(
        format=np.array(NPZ_FORMAT), version=np.array(NPZ_VERSION, dtype=np.int64),
        ids=_strings(tset.ids), lengths=lengths, masses=tset.masses,
        state_names=_strings(tset.state_names), command_names=_strings(tset.command_names),
        action_names=_strings(tset.action_names), meta_names=_strings(meta_names),
        states=np.concatenate([t.states for t in tset]),
        commands=np.concatenate([t.commands for t in tset]),
        actions=np.concatenate([t.actions for t in tset]),
        meta=meta.astype(str) if meta.size else np.zeros(meta.shape, dtype="<U1"), meta_present=present,
        times=np.concatenate([np.full(len(t), np.nan) if t.times is None else t.times for t in tset]),
        has_times=np.array([t.times is not None for t in tset], dtype=bool),
    )
    # numpy unicode arrays drop trailing NULs (meta values are numpy strings already, ids are not):
    # refuse rather than lose them silently
    bad = [i for i in tset.ids if i.endswith("\x00")]
    if bad:
        raise DataError(f"refusing to write {name}: trajectory id {bad[0]!r} ends with the NUL character, "
                        "which an .npz file cannot store exactly; rename the trajectory")
    with atomic_open(path, "wb") as fh:  # an OSError becomes an OutputError naming ``path``
        np.savez_compressed(fh, **arrays)
    return Path(path)


def load_npz(path: str | os.PathLike) -> TrajectorySet:
    """Load trajectories saved by :func:`save_npz`.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    TrajectorySet
        Bitwise equal to the set that was saved.

    Raises
    ------
    DataError
        When the file is missing, is not an ``.npz`` file, is not a contacthmm trajectory file
        (``format`` key), has an unsupported ``version``, misses keys, or has arrays of the wrong
        dtype or shape; the message names the file and the problem.
    """
    name = str(path)
    if _check_zip(path, name) == _NPY_MAGIC:
        raise DataError(f"{name} holds a single array, not a contacthmm trajectory file; write it with "
                        "contacthmm.data.save_npz")
    # every member checked before it is read, any damage (zlib, CRC, header) one DataError
    z = read_npz(path, "a trajectory .npz file (written by contacthmm.data.save_npz)")
    files = set(z)
    if "format" not in files or z["format"].dtype.kind != "U" or z["format"].shape != () \
            or str(z["format"]) != NPZ_FORMAT:
        found = repr(str(z["format"])[:80]) if "format" in files else "no 'format' key"
        raise DataError(f"{name} is not a contacthmm trajectory file (format {NPZ_FORMAT!r} expected, "
                        f"found {found}); write it with contacthmm.data.save_npz")
    version = z["version"] if "version" in files else None
    if version is None or version.dtype.kind not in "iu" or version.shape != () \
            or int(version) not in READ_VERSIONS:
        found = "no 'version' key" if version is None else f"version {version!r}"
        raise DataError(f"{name}: unsupported trajectory file version ({found}; this contacthmm reads "
                        f"versions {', '.join(map(str, READ_VERSIONS))}); write it again with this "
                        "version's save_npz")
    keys = dict(_KEYS, **(_TIME_KEYS if int(version) >= 2 else {}))
    missing = sorted(set(keys) - files)
    if missing:
        raise DataError(f"{name}: trajectory file lacks the keys {missing}; the file is damaged or "
                        "was not written by save_npz")
    extra = sorted(files - set(keys))
    if extra:  # an array added after writing would be dropped without a word: say so instead
        raise DataError(f"{name}: trajectory file holds arrays save_npz does not write, {extra[:5]}; they would "
                        "not be read: write the data again with contacthmm.data.save_npz (extra columns as meta)")
    a = {key: z[key] for key in keys}
    with guarded(name, "a trajectory .npz file"):
        return _from_arrays(a, name)


#: The first bytes of every zip archive, hence of every ``.npz`` file, and of a single ``.npy`` array.
_ZIP_MAGIC = b"PK\x03\x04"
_NPY_MAGIC = b"\x93NUM"


def _check_zip(path, name: str) -> bytes | None:
    """A file that is not a zip archive is named for what it looks like (numpy would suggest pickle);
    returns the file's first bytes, None when it cannot be opened."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_ZIP_MAGIC))
    except OSError:
        return None  # missing or unreadable: the reader reports it in its own words
    if head not in (_ZIP_MAGIC, _NPY_MAGIC):
        looks = "a text file (a CSV file? name it .csv)" if head.isascii() and head.strip() else "not a zip archive"
        raise DataError(f"cannot read {name}: not a trajectory .npz file (a zip archive written by save_npz); "
                        f"this is {looks}")
    return head


def _from_arrays(a: dict, name: str) -> TrajectorySet:
    for key, (kinds, ndim) in dict(_KEYS, **_TIME_KEYS).items():
        if key not in a:
            continue
        if a[key].dtype.kind not in kinds or a[key].ndim != ndim:
            raise DataError(f"{name}: key {key!r} has dtype {a[key].dtype} and {a[key].ndim} dimensions, "
                            f"expected kind {kinds!r} with {ndim}; the file is damaged")
    T = a["ids"].shape[0]
    lengths = a["lengths"].astype(np.int64)
    D, C, A, M = (a[k].shape[0] for k in ("state_names", "command_names", "action_names", "meta_names"))
    if lengths.shape != (T,) or np.any(lengths < 2) or a["masses"].shape != (T,):
        raise DataError(f"{name}: 'lengths' and 'masses' must have one entry per trajectory ({T}), "
                        "lengths >= 2; the file is damaged")
    R = int(lengths.sum())
    expected = {"states": (R, D), "commands": (R, C), "actions": (R - T, A), "meta": (R, M), "meta_present": (T, M)}
    if "times" in a:
        expected |= {"times": (R,), "has_times": (T,)}
    for key, shape in expected.items():
        if a[key].shape != shape:
            raise DataError(f"{name}: key {key!r} has shape {a[key].shape}, expected {shape} from the lengths "
                            "and names; the file is damaged")
    names = {k: tuple(a[k].tolist()) for k in ("state_names", "command_names", "action_names", "meta_names")}
    trajs = []
    start = act = 0
    for i in range(T):
        n1 = int(lengths[i])
        mass = float(a["masses"][i])
        meta = {m: a["meta"][start:start + n1, j] for j, m in enumerate(names["meta_names"])
                if a["meta_present"][i, j]}
        try:
            trajs.append(Trajectory(
                id=str(a["ids"][i]), states=a["states"][start:start + n1], state_names=names["state_names"],
                actions=a["actions"][act:act + n1 - 1], action_names=names["action_names"],
                commands=a["commands"][start:start + n1], command_names=names["command_names"],
                mass=None if np.isnan(mass) else mass, meta=meta,
                times=a["times"][start:start + n1] if "times" in a and a["has_times"][i] else None,
            ))
        except DataError as exc:
            raise DataError(f"{name}: trajectory {i}: {exc}") from None
        start += n1
        act += n1 - 1
    try:
        return TrajectorySet(trajs)
    except DataError as exc:
        raise DataError(f"{name}: {exc}") from None
