"""Compile the numba kernels ahead of their first use: :func:`warm`, ``contacthmm warm``.

The kernels are compiled the first time a process needs them and cached on disk (numba's
``cache=True`` beside the package or in ``NUMBA_CACHE_DIR``; the kernels generated from the
parts' rows in :func:`contacthmm.engine.generated.cache_folder`), so only the first run on a
machine waits for them: about 10-30 s per kind of model on two cores
(``benchmarks/bench_compile.py``).  Where that first run must not pay for it -- a Docker image
built once and started many times, Dask workers that would each compile the same kernels at
the same time, a robot computer that should be ready when the experiment starts -- warm the
caches once beforehand.

A model's warm-up runs, on small simulated data, what its users run: fits whose batches take
each kind of E-step kernel the model has (many sequences of even length on the lane kernel,
uneven ones on the one-sequence kernel), scoring, prediction sampling, MAP and continuous mass
estimation, segmentation, the online mode filter and mass estimator (the switching models);
fitting, scoring, decoding and the GMRa policy (``"gaussianhmm"``).  Kernels that depend on the
number of modes (the lane kernel is compiled for each) are compiled for every one of
``n_modes`` (above 8 modes the kernels are the same for every number).  What a warm-up cannot
foresee still compiles on first use: a user's own part (its generated kernels), a number of
modes up to 8 not warmed, and the log-space recomputation of a sequence whose scaled recursion
underflows.

The models' warm-ups run in separate processes when ``n_jobs > 1`` (numba compiles under one
lock per process): on a machine with a core per model the wait is that of the slowest model.
"""

from __future__ import annotations

import numbers
import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence

from contacthmm.errors import ModelError
from contacthmm.names import EMISSION_KINDS, WARM_TARGETS

#: The STARHMMs' transition features in the warm-up fits (the demo's; the kernels do not depend
#: on which features a design has, only on their number being at least one).
_FEATURES = "box-hand, desired-hand, mass"

#: Masses and start positions of the warm-up pushes (15 pushes, as the demo's training set).
_MASSES = (0.1, 1.1, 2.1)
_POSITIONS = (0.05, 0.15, 0.25, 0.35, 0.45)


def warm(targets: Iterable[str] | None = None, *, n_modes: Sequence[int] = (3,), emission: str = EMISSION_KINDS[0],
         n_jobs: int | None = None, progress: Callable[[str, float], None] | None = None) -> dict[str, float]:
    """Compile (or load from the caches) the kernels ``targets`` use, so that later processes on
    this machine load them instead of compiling (module docstring).

    Parameters
    ----------
    targets : iterable of str, optional
        Model names (``"arhmm-massindep"``, ``"arhmm-massdep"``, ``"starhmm-std"``,
        ``"starhmm-ee"``) and ``"gaussianhmm"``; default all of them (:data:`WARM_TARGETS`).
    n_modes : sequence of int
        The numbers of modes (states) the kernels are compiled for, each from 1 to 8 (default 3):
        the lane kernel is compiled for each number up to 8; above 8 the kernels are the same for
        every number of modes, and warming any one compiles them.
    emission : str
        The switching models' emission (``"residual-gaussian"``, the default, or
        ``"student-t"``; ignored by ``"gaussianhmm"``).
    n_jobs : int, optional
        Processes that warm targets side by side (default: one per target, at most one per core).
        1 runs them one after the other in this process.
    progress : callable (target, seconds), optional
        Called as each target is done, with the seconds it took.

    Returns
    -------
    dict
        Seconds per target, in the order of ``targets``.
    """
    names = _check_targets(targets)
    modes = _check_modes(n_modes)
    if emission not in EMISSION_KINDS:
        raise ModelError(f"unknown emission {emission!r}: choose one of {', '.join(EMISSION_KINDS)}")
    try:
        jobs = default_jobs(len(names)) if n_jobs is None else int(n_jobs)
    except (TypeError, ValueError):
        jobs = 0
    if jobs < 1:
        raise ModelError(f"n_jobs must be at least 1, got {n_jobs!r}")
    seconds: dict[str, float] = {}
    if jobs == 1:
        for name in names:
            seconds[name] = _warm_one(name, modes, emission)
            if progress is not None:
                progress(name, seconds[name])
        return {name: seconds[name] for name in names}
    # the call's own loky processes (as the MuJoCo data sets'), shut down at its end; stopped at
    # once on an error or an interrupt (a compile cut short leaves no cache entry: numba and the
    # generated kernels' writer both put a file in place only once it is whole)
    from concurrent.futures import as_completed

    from joblib.externals.loky import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=min(jobs, len(names)))
    try:
        futures = {pool.submit(_warm_one, name, modes, emission): name for name in names}
        for future in as_completed(futures):
            name = futures[future]
            seconds[name] = future.result()
            if progress is not None:
                progress(name, seconds[name])
    except BaseException:
        pool.shutdown(wait=True, kill_workers=True)
        raise
    pool.shutdown(wait=True)
    return {name: seconds[name] for name in names}


def default_jobs(n_targets: int) -> int:
    """Processes :func:`warm` runs by default: one per target, at most one per core."""
    return max(1, min(int(n_targets), os.cpu_count() or 1))


def _check_targets(targets) -> tuple[str, ...]:
    if targets is None:
        return WARM_TARGETS
    names = tuple(dict.fromkeys(str(t) for t in ([targets] if isinstance(targets, str) else targets)))
    unknown = [t for t in names if t not in WARM_TARGETS]
    if unknown or not names:
        what = f"unknown model {unknown[0]!r}" if unknown else "no model to warm"
        raise ModelError(f"{what}: choose among {', '.join(WARM_TARGETS)}")
    return names


def _check_modes(n_modes) -> tuple[int, ...]:
    from contacthmm.engine.kernels_lanes import MAX_STATES

    values = [n_modes] if isinstance(n_modes, numbers.Integral) else n_modes
    try:
        values = list(values)
    except TypeError:
        values = []
    if not values or any(not isinstance(k, numbers.Integral) or isinstance(k, bool) or not 1 <= k <= MAX_STATES
                         for k in values):
        raise ModelError(f"n_modes must be numbers of modes from 1 to {MAX_STATES}, got {n_modes!r} (the kernels "
                         f"of more modes are the same for every number: warming any one compiles them)")
    return tuple(dict.fromkeys(int(k) for k in values))


def _warm_one(name: str, modes: tuple[int, ...], emission: str) -> float:
    """Run ``name``'s warm-up for every number of modes; the seconds it took."""
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # two-iteration fits stop at max_iter on purpose
        for K in modes:
            if name == "gaussianhmm":
                _gaussian_hmm_workload(K)
            else:
                _switching_workload(name, K, emission)
    return time.perf_counter() - start


def _switching_workload(name: str, K: int, emission: str) -> None:
    from contacthmm.data.trajectory import TrajectorySet
    from contacthmm.inference.mass import OnlineMassEstimator, estimate_mass, estimate_mass_continuous
    from contacthmm.inference.mode_filter import OnlineModeFilter
    from contacthmm.inference.prediction import predict
    from contacthmm.inference.segmentation import segment_trajectories
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    even = push_dataset(0, masses=_MASSES, positions=_POSITIONS)
    # one long push beside short ones: more padding than steps in a block of lanes, so the batch
    # runs the one-sequence kernel
    short = push_dataset(1, masses=_MASSES, positions=_POSITIONS, n_steps=12)
    uneven = TrajectorySet([even[0], *(t.replace(id=f"short-{i}") for i, t in enumerate(short))])
    features = _FEATURES if name.startswith("starhmm") else None
    for data in (even, uneven):
        model = SwitchingModel(name, K, emission=emission, features=features, random_state=0,
                               max_iter=2).fit(data)
        model.score(data)
    test = even[:2]
    predict(model, test, 2, random_state=0)
    estimate_mass(model, test, _MASSES)
    if name != "arhmm-massdep":   # (one transition matrix per training mass: no mass between them)
        estimate_mass_continuous(model, test[:1], (_MASSES[0], _MASSES[-1]), grid_points=3)
    segment_trajectories(model, test)
    OnlineModeFilter(model, mass=_MASSES[0] if model.design_.uses_mass else None)   # compiles at construction
    OnlineMassEstimator(model, _MASSES)


def _gaussian_hmm_workload(K: int) -> None:
    import numpy as np

    from contacthmm.lfd.hmm import GaussianHMM

    rng = np.random.default_rng(0)
    D = 3

    def demos(lengths):
        return [rng.normal(size=(n, D)) + 3.0 * (rng.integers(K, size=(n, 1)) - 1) for n in lengths]

    for X in (demos([30] * 20), demos([200] + [10] * 7)):
        hmm = GaussianHMM(K, max_iter=2, random_state=0).fit(X)
        hmm.score(X)
        hmm.predict(X[0])
    policy = hmm.policy(input_dims=range(D - 1))
    policy.reset()
    policy.step(np.zeros(D - 1))
