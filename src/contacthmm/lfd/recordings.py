"""Recorded tactile point clouds -> demonstration feature columns (``docs/demonstration-format.md``).

Two sources:

**A folder of recordings**, one sequence per file, sorted by file name::

    reference.npy          (H, W, 3) or (N, 3): the undeformed membrane, shared by all sequences
    <id>.npz               clouds (T, H, W, 3) or (T, N, 3)       [required]
                           poses (T, 4, 4) or (4, 4): world-from-camera   [optional, identity]
                           reference: overrides reference.npy for this sequence   [optional]
                           outputs (T, O) and output_names (O,): what was commanded   [optional]
    <id>.npy               clouds only; <id>.poses.npy holds its poses   [optional]

Every frame goes through :func:`~contacthmm.tactile.cloud_features.extract_features_batch`
(frame for frame equal to ``extract_features``); the inputs are the feature vector of ``spec``
(e.g. ``("c", "lambda", "e1")`` -> ``c_x ... e1_z``), and the meta columns ``in_contact``
(0/1) and ``n_deformed`` are added.

**The npz of a simulated LfD task** (``demonstrations.npz`` / ``rollouts.npz``,
``contacthmm lfd edge-following|mixed --out D``): the recorded inputs ``S`` with their names and
the commanded outputs ``A``; with ``spec``, the inputs are rebuilt from the stored world-frame
``centroid``, ``variances`` and ``e1`` instead (tokens ``c``, ``lambda``, ``e1``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contacthmm.data.demo_format import Demonstration, DemonstrationSet, load_demos_npz
from contacthmm.data.guard import guarded, read_npy, read_npz
from contacthmm.errors import DataError
from contacthmm.tactile.cloud_features import (
    DEFORMATION_THRESHOLD, MANIPULATION_SPEC, _spec_tokens, extract_features_batch, feature_names,
)

REFERENCE_FILE = "reference.npy"
POSES_SUFFIX = ".poses.npy"

#: Feature tokens that a task npz stores (its ``centroid``, ``variances`` and ``e1`` arrays).
TASK_FILE_TOKENS = ("c", "lambda", "e1")


def _load_npy(path: Path) -> np.ndarray:
    return _numeric(path, "the array", read_npy(path, "a numeric .npy array"))  # clouds, poses, reference


def _load_npz(path: Path) -> dict:
    return read_npz(path, "a .npz of numeric arrays")


_RECORDING = "a point-cloud recording (clouds (T, H, W, 3) or (T, N, 3), numbers)"


def _numeric(path: Path, key: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind not in "biuf":
        raise DataError(f"{path}: array {key!r} holds {arr.dtype} values, expected numbers")
    return arr


def _sequence(path: Path, sid: str, clouds, reference, poses, spec, threshold, outputs=None, output_names=()):
    if reference is None:
        raise DataError(f"{path}: no reference cloud: put the undeformed reading in {REFERENCE_FILE} of the "
                        "folder, or a 'reference' array in the file")
    try:
        series = extract_features_batch(clouds, reference, poses, threshold=threshold)
    except DataError as exc:
        raise DataError(f"{path}: {exc}") from None
    T = len(series)
    if T < 1:
        raise DataError(f"{path}: the recording has no frames")
    S = series.vector(spec)
    if outputs is None:
        A = np.zeros((T, 0))
    else:
        A = np.asarray(outputs, float)
        if A.ndim == 1:
            A = A[:, None]
        if A.shape != (T, len(output_names)):
            raise DataError(f"{path}: 'outputs' is {A.shape}, expected ({T}, {len(output_names)}) (one row per "
                            "frame, one column per output name)")
    meta = {"in_contact": series.in_contact.astype(int).astype(str), "n_deformed": series.n_deformed.astype(str)}
    try:
        return Demonstration(sid, S, A, feature_names(spec), tuple(output_names), meta)
    except DataError as exc:
        raise DataError(f"{path}: {exc}") from None


def featurize_folder(folder, spec=MANIPULATION_SPEC, *, threshold: float = DEFORMATION_THRESHOLD) -> DemonstrationSet:
    """Feature columns of every recording in ``folder`` (layout: module docstring).

    Returns
    -------
    DemonstrationSet
        One demonstration per recording, id = file name without extension.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder} is not a folder of recordings")
    _spec_tokens(spec)
    ref_path = folder / REFERENCE_FILE
    shared = _load_npy(ref_path) if ref_path.exists() else None
    files = sorted(p for p in folder.iterdir()
                   if p.suffix in (".npz", ".npy") and p.name != REFERENCE_FILE and not p.name.endswith(POSES_SUFFIX))
    if not files:
        raise DataError(f"{folder} holds no recordings (<id>.npz or <id>.npy point-cloud files)")
    demos = []
    for p in files:
        if p.suffix == ".npy":
            sid = p.stem
            pose_file = folder / f"{sid}{POSES_SUFFIX}"
            poses = _load_npy(pose_file) if pose_file.exists() else None
            with guarded(p, _RECORDING):  # arrays of the wrong kind or shape: one DataError
                demos.append(_sequence(p, sid, _load_npy(p), shared, poses, spec, threshold))
            continue
        a = _load_npz(p)
        if "clouds" not in a:
            raise DataError(f"{p}: array 'clouds' is missing (the readings, (T, H, W, 3) or (T, N, 3))")
        if ("outputs" in a) != ("output_names" in a):
            raise DataError(f"{p}: give 'outputs' and 'output_names' together")
        with guarded(p, _RECORDING):
            for key in ("clouds", "reference", "poses", "outputs"):
                if key in a:
                    _numeric(p, key, a[key])
            names = tuple(str(n) for n in a["output_names"].ravel()) if "output_names" in a else ()
            demos.append(_sequence(p, p.stem, a["clouds"], a.get("reference", shared), a.get("poses"), spec,
                                   threshold, a.get("outputs"), names))
    try:
        return DemonstrationSet(demos)
    except DataError as exc:
        raise DataError(f"{folder}: {exc}") from None


def featurize_task_file(path, spec=None) -> DemonstrationSet:
    """Demonstrations from a simulated task's ``demonstrations.npz`` / ``rollouts.npz``.

    Parameters
    ----------
    path : str or path
    spec : sequence of tokens from ``c``, ``lambda``, ``e1``, optional
        Rebuild the inputs from the stored features (default: the recorded ``S``).
    """
    demos = load_demos_npz(path)
    if spec is None:
        return demos
    tokens = _spec_tokens(spec)
    bad = [t for t in tokens if t not in TASK_FILE_TOKENS]
    if bad:
        raise DataError(f"{path}: a task file stores the features {TASK_FILE_TOKENS} only, not {bad}")
    a = _load_npz(Path(path))
    for key in ("centroid", "variances", "e1", "lengths"):
        if key not in a:
            raise DataError(f"{path}: array {key!r} is missing: this is not a file written by a simulated LfD task")
    with guarded(path, "a simulated LfD task's .npz (centroid, variances, e1: (T_total, 3) numbers)"):
        blocks = {"c": a["centroid"], "lambda": a["variances"], "e1": a["e1"]}
        for t in tokens:
            _numeric(path, {"c": "centroid", "lambda": "variances", "e1": "e1"}[t], blocks[t])
        S = np.concatenate([np.asarray(blocks[t], float) for t in tokens], axis=1)
        if S.shape[0] != sum(len(d) for d in demos):
            raise DataError(f"{path}: the stored features have {S.shape[0]} rows, the demonstrations "
                            f"{sum(len(d) for d in demos)}; the file is damaged")
        off = np.concatenate([[0], np.cumsum([len(d) for d in demos])])
        names = feature_names(tokens)
        return DemonstrationSet([Demonstration(d.id, S[off[m]:off[m + 1]], d.outputs, names, d.output_names,
                                               d.meta) for m, d in enumerate(demos)])


def featurize(source, spec=None, *, threshold: float = DEFORMATION_THRESHOLD) -> DemonstrationSet:
    """A folder of recordings (:func:`featurize_folder`, default spec ``c, lambda, e1``) or a task
    npz file (:func:`featurize_task_file`)."""
    p = Path(source)
    if p.is_dir():
        return featurize_folder(p, MANIPULATION_SPEC if spec is None else spec, threshold=threshold)
    if not p.exists():
        raise DataError(f"{p} does not exist (give a folder of recordings or a task's demonstrations.npz)")
    return featurize_task_file(p, spec)
