"""Time one step of the online filters: OnlineMassEstimator and OnlineModeFilter.

Every model of the ARHMM paper, fitted on the simulated pushing set
(``contacthmm.sim.push_dataset(seed)``, every sixth push, a few EM iterations: the cost of a
step does not depend on how well the model fits), stepped through held-out pushes.  The mass
estimator tracks the five masses of the paper (0.1 ... 2.1 kg); the mode filter the known mass.
"compiled" is the default path (one numba call per step for all candidates), "general" the
path through the parts' contract that any part supports.  Every model also with the Student-t
emission (``emission="student-t"``), whose compiled step is generated from its row function
(keys ``student-t_<model>_...``).  Target for STARHMM-EE with 5 candidates: < 20 us per step,
with either emission.

    python benchmarks/bench_online.py [--steps 50000] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from contacthmm import OnlineMassEstimator, OnlineModeFilter, SwitchingModel
from contacthmm.fitting.em import ConvergenceWarning
from contacthmm.sim import push_dataset


CANDIDATES = (0.1, 0.6, 1.1, 1.6, 2.1)
MODELS = ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee")
EMISSIONS = ("residual-gaussian", "student-t")
TARGET_US = 20.0


def per_step_us(filt, stream, n_steps: int) -> float:
    """Per-step time in us: the best, over runs of one whole trajectory each (``n_steps`` steps in
    all), of the run's mean step time.  Short runs and the minimum, as ``timeit`` does, so that
    other jobs on a shared machine inflate the figure as little as possible."""
    best, done = np.inf, 0
    while done < n_steps:
        for traj in stream:
            filt.reset(traj.states[0], traj.commands[0])
            states, actions = list(traj.states[1:]), list(traj.actions)
            t0 = time.perf_counter()
            for s, a in zip(states, actions):
                filt.step(s, a)
            best = min(best, (time.perf_counter() - t0) / len(actions) * 1e6)
            done += len(actions)
            if done >= n_steps:
                break
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000, help="filter steps per measurement (a tenth for the "
                    "general path)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_online.json")
    args = ap.parse_args(argv)
    data = list(push_dataset(seed=args.seed))
    train, stream = data[::6], data[3::12]
    figures = {}
    print(f"{'emission':<18} {'model':<16} {'filter':<22} {'path':<9} {'us/step':>8}")
    for emission in EMISSIONS:
        prefix = "" if emission == "residual-gaussian" else f"{emission}_"
        for name in MODELS:
            feats = "box-hand, desired-hand, mass" if name.startswith("starhmm") else None
            with warnings.catch_warnings():  # a few iterations on purpose: a step costs the same
                warnings.simplefilter("ignore", ConvergenceWarning)
                model = SwitchingModel(name, 3, features=feats, emission=emission, max_iter=3,
                                       random_state=args.seed).fit(train)
            for compiled in (True, False):
                path = "compiled" if compiled else "general"
                n = args.steps if compiled else max(args.steps // 10, 1)
                rows = [("OnlineMassEstimator", f"mass_{len(CANDIDATES)}_candidates",
                         OnlineMassEstimator(model, CANDIDATES, compiled=compiled)),
                        ("OnlineModeFilter", "mode", OnlineModeFilter(model, mass=1.1, compiled=compiled))]
                for label, key, filt in rows:
                    us = per_step_us(filt, stream, n)
                    figures[f"{prefix}{name}_{key}_{path}_us_per_step"] = round(us, 3)
                    print(f"{emission:<18} {name:<16} {label:<22} {path:<9} {us:8.2f}")
    ok = True
    for prefix in ("", "student-t_"):
        ee = figures[f"{prefix}starhmm-ee_mass_5_candidates_compiled_us_per_step"]
        ok = ok and ee < TARGET_US
        print(f"STARHMM-EE {prefix or 'residual-gaussian_'}mass step, 5 candidates: {ee:.2f} us "
              f"(target < {TARGET_US:.0f} us) -> {'OK' if ee < TARGET_US else 'TOO SLOW'}")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
