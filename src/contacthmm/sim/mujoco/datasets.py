"""The paper's two data sets on MuJoCo: every trial in parallel (joblib processes), cached on disk."""

from __future__ import annotations

import numbers
import os
from dataclasses import asdict
from typing import Iterable

from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import DataError
from contacthmm.sim._common import as_rng, check_number, check_seed, check_steps, lift_trials
from contacthmm.sim.lift import LIFT_HEIGHTS, LIFT_MASSES, LIFT_N_STEPS, LIFT_REPETITIONS, MASS10_OFFSET
from contacthmm.sim.mujoco._deps import mujoco_version
from contacthmm.sim.mujoco.cache import cache_path, load_cached, store_cached
from contacthmm.sim.mujoco.lift import check_lift_noise, simulate_lift
from contacthmm.sim.mujoco.push import MUJOCO_PUSH_NOISE, check_push_noise, simulate_push
from contacthmm.sim.mujoco.scenes import SCENE_VERSION, LiftScene, PushScene
from contacthmm.sim.noise import MU_STATIC, LiftNoise, PushNoise
from contacthmm.sim.push import PUSH_MASSES, PUSH_N_STEPS, PUSH_POSITIONS

__all__ = ["push_dataset", "lift_dataset"]


def _jobs(jobs, n_tasks: int) -> int:
    if jobs is None:
        jobs = os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
        raise DataError(f"jobs must be a whole number >= 1 (worker processes), got {jobs!r}")
    return max(1, min(int(jobs), n_tasks))


def _call(fn, task: dict):
    return fn(**task)


def _run_all(fn, tasks: list, jobs: int) -> list:
    """fn(**task) for every task, in order; on ``jobs`` loky processes when jobs > 1.

    The processes are this call's own, shut down at its end: joblib's shared (reusable) workers
    would carry on to other work, such as a replication's fits, and loky restarts a worker
    whose memory grows 300 MB beyond what it held after its first task (a MuJoCo trial, little)
    with a warning about a memory leak, which the fits that follow then trigger.
    """
    if jobs == 1:
        return [fn(**t) for t in tasks]
    from joblib.externals.loky import ProcessPoolExecutor

    chunk = max(1, len(tasks) // (4 * jobs))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_call, [fn] * len(tasks), tasks, chunksize=chunk))


def _cached(task: str, params: dict, cache, build):
    if cache is False:
        return build()
    if not (cache is True or cache is None or isinstance(cache, (str, os.PathLike))):
        raise DataError(f"cache must be True, False or a folder, got {cache!r}")
    path = cache_path(task, {**params, "mujoco": mujoco_version(), "scene_version": SCENE_VERSION},
                      None if cache is True or cache is None else cache)
    data = load_cached(path)
    if data is None:
        data = build()
        store_cached(data, path)
    return data


def push_dataset(seed: int = 0, *, masses: Iterable[float] = PUSH_MASSES, positions: Iterable[float] = PUSH_POSITIONS,
                 scene: PushScene = PushScene(), mu: float = MU_STATIC, n_steps: int = PUSH_N_STEPS,
                 noise: PushNoise | None = None, jobs: int | None = None, cache=True,
                 **noise_overrides) -> TrajectorySet:
    """The ARHMM paper's pushing data set simulated on MuJoCo: every mass at every start position.

    Parameters
    ----------
    seed : int, default 0
        Trajectory (i_mass, i_position) draws its noise from ``default_rng([seed, 1, i_mass,
        i_position])``, as the analytic :func:`contacthmm.sim.push_dataset`, so the first few
        positions give the same trajectories as the full set.
    masses : sequence of float, default (0.1, 0.6, 1.1, 1.6, 2.1)
    positions : sequence of float, default 0.05, 0.07, ..., 0.53 (25 positions)
    scene : PushScene
    mu : float, default 0.274
        Nominal friction coefficient.
    n_steps : int, default 120
        Actions per trajectory.
    noise : PushNoise, optional
        Base noise parameters, default :data:`MUJOCO_PUSH_NOISE`; ``PushNoise.none()`` for none.
    jobs : int, optional
        Worker processes (default: the number of CPUs; 1 simulates in this process).  The result
        does not depend on it.
    cache : bool or path, default True
        True: load the data set from the cache folder or simulate and store it there
        (:mod:`contacthmm.sim.mujoco.cache`); a path: that cache folder; False: always simulate.
    **noise_overrides
        Fields of :class:`PushNoise` to replace, e.g. ``friction_trial_sd=0.05``.

    Returns
    -------
    TrajectorySet
        len(masses) * len(positions) trajectories ordered by mass then position, ids
        ``push-m{mass:g}-p{i:02d}``, with the analytic set's columns and meta (``box_start``,
        ``position_index``, ``mass_index``, ``friction``, ``mode``) plus ``engine`` and ``mujoco``.
    """
    seed = check_seed(seed)
    masses = [check_number(m, "mass", low=0.0, strict=True) for m in masses]
    positions = [check_number(p, "position", low=0.0) for p in positions]
    if not masses or not positions:
        raise DataError("push_dataset needs at least one mass and one start position")
    if not isinstance(scene, PushScene):
        raise DataError(f"scene must be a PushScene, got {type(scene).__name__}")
    n = check_steps(n_steps)
    noise = check_push_noise((MUJOCO_PUSH_NOISE if noise is None else noise).with_overrides(**noise_overrides))
    mu = check_number(mu, "mu", low=0.0, strict=True)
    tasks = [dict(mass=m, box_start=p, scene=scene, mu=mu, n_steps=n, noise=noise, rng=as_rng([seed, 1, mi, pi]),
                  id=f"push-m{m:g}-p{pi:02d}", meta={"position_index": str(pi), "mass_index": str(mi)})
             for mi, m in enumerate(masses) for pi, p in enumerate(positions)]
    params = dict(seed=seed, masses=masses, positions=positions, scene=asdict(scene), mu=mu, n_steps=n,
                  noise=asdict(noise))
    return _cached("push", params, cache, lambda: TrajectorySet(_run_all(simulate_push, tasks, _jobs(jobs, len(tasks)))))


def lift_dataset(seed: int = 0, *, mass10: bool = False, masses: Iterable[float] = LIFT_MASSES,
                 heights: Iterable[float] = LIFT_HEIGHTS, repetitions: int = LIFT_REPETITIONS,
                 mass10_offset: float = MASS10_OFFSET, scene: LiftScene = LiftScene(), n_steps: int = LIFT_N_STEPS,
                 noise: LiftNoise | None = None, jobs: int | None = None, cache=True,
                 **noise_overrides) -> TrajectorySet:
    """The ARHMM paper's lifting data set simulated on MuJoCo: every mass at every height, repeated.

    Parameters
    ----------
    seed : int, default 0
        Seeds as the analytic :func:`contacthmm.sim.lift_dataset`: trajectory (i_height, i_mass,
        repetition) from ``default_rng([seed, 0, i_height, i_mass, repetition])``, a Mass10 one
        from ``default_rng([seed, 1, i_height, i_mass, 0])``.
    mass10 : bool, default False
        Add, for each height, one trajectory at each mass + ``mass10_offset`` (20 more).
    masses, heights, repetitions, mass10_offset
        Settings; default the paper's 5 masses, 4 heights and 3 repetitions (60 trajectories).
    scene : LiftScene
    n_steps : int, default 30
    noise : LiftNoise, optional
        Base noise parameters, default ``LiftNoise()``; ``LiftNoise.none()`` for none.
    jobs, cache
        As :func:`push_dataset`.
    **noise_overrides
        Fields of :class:`LiftNoise` to replace.

    Returns
    -------
    TrajectorySet
        In the analytic set's order, ids and meta (``height``, ``mass_index``, ``repetition``,
        ``mass10``, ``mode``) plus ``engine`` and ``mujoco``.
    """
    seed = check_seed(seed)
    masses = [check_number(m, "mass", low=0.0, strict=True) for m in masses]
    heights = [check_number(h, "height", low=0.0) for h in heights]
    reps = check_steps(repetitions, "repetitions")
    mass10_offset = check_number(mass10_offset, "mass10_offset", low=0.0, strict=True)
    if not masses or not heights:
        raise DataError("lift_dataset needs at least one mass and one height")
    if not isinstance(scene, LiftScene):
        raise DataError(f"scene must be a LiftScene, got {type(scene).__name__}")
    n = check_steps(n_steps)
    noise = check_lift_noise((LiftNoise() if noise is None else noise).with_overrides(**noise_overrides))
    tasks = [dict(mass=m, height=h, scene=scene, n_steps=n, noise=noise, rng=as_rng([seed, x, hi, mi, r]), id=tid,
                  meta=meta)
             for hi, h, m, mi, r, x, tid, meta in lift_trials(heights, masses, reps, mass10, mass10_offset)]
    params = dict(seed=seed, mass10=bool(mass10), masses=masses, heights=heights, repetitions=reps,
                  mass10_offset=mass10_offset, scene=asdict(scene), n_steps=n, noise=asdict(noise))
    return _cached("lift", params, cache, lambda: TrajectorySet(_run_all(simulate_lift, tasks, _jobs(jobs, len(tasks)))))
