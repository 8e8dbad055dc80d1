"""Time the MuJoCo data sets, and measure what the paper's models do with them.

Generation: the ARHMM paper's 125 pushes (5 masses x 25 start positions x 120 steps at 2 cm/s,
60 s of simulated time each) and 80 lifts (5 masses x 4 heights x 3 repetitions + Mass10), in
parallel over trials on ``--jobs`` processes, without the disk cache (wall seconds, which depend
on how busy the cores are), and the same in one process (its CPU seconds).  Target: well under
a minute on 2 cores.

Models: a STARHMM-EE (kappa 3 pushing, 2 lifting) fitted on 15 trajectories per fold of the
paper's cross-validations (pushing 3 start positions x 5 masses, 5 folds; lifting 15 of the 60
standard lifts, 4 folds), the test masses estimated by MAP among the training masses.  Targets:
pushing mass RMSE <= 0.20 kg; >= 95 % of the lifting masses exact.

    python benchmarks/bench_mujoco.py [--jobs 2] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from contacthmm.inference.mass import estimate_mass
from contacthmm.models.switching import SwitchingModel
from contacthmm.replicate.grid import FEATURES
from contacthmm.sim import lift_cv_splits, push_cv_splits
from contacthmm.sim.mujoco import lift_dataset, mujoco_version, push_dataset

TARGET_S = 60.0
TARGET_PUSH_RMSE = 0.20
TARGET_LIFT_EXACT = 0.95


def mass_errors(task: str, data, seed: int) -> np.ndarray:
    """Estimated minus true mass of every test trajectory over the folds (STARHMM-EE)."""
    folds = push_cv_splits(data, 15, seed) if task == "push" else lift_cv_splits(data, 15, seed)
    errors = []
    for f, (train, test) in enumerate(folds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = SwitchingModel("starhmm-ee", 3 if task == "push" else 2, features=FEATURES[task],
                                   emission_inputs=("mass", "actions"), random_state=f).fit(train)
        est = estimate_mass(model, list(test), sorted({t.mass for t in train}))
        errors.append(est.mass_map - est.mass_true)
    return np.concatenate(errors)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_mujoco.json")
    args = ap.parse_args(argv)
    lift_dataset(args.seed, heights=(0.0,), masses=(0.2,), repetitions=1, jobs=1, cache=False)  # warm-up
    t0 = time.perf_counter()
    pushes = push_dataset(args.seed, jobs=args.jobs, cache=False)
    t1 = time.perf_counter()
    lifts = lift_dataset(args.seed, mass10=True, jobs=args.jobs, cache=False)
    t2 = time.perf_counter()
    # CPU seconds of the same work in this one process: what the generation costs whatever the load
    c0 = time.process_time()
    push_dataset(args.seed, jobs=1, cache=False)
    lift_dataset(args.seed, mass10=True, jobs=1, cache=False)
    cpu = time.process_time() - c0
    push_err = mass_errors("push", pushes, args.seed)
    standard = lifts.filter(lambda t: t.meta_value("mass10") == "0")
    lift_err = mass_errors("lift", standard, args.seed)
    figures = {
        "push_125_s": t1 - t0, "lift_80_s": t2 - t1, "generate_125_pushes_80_lifts_s": t2 - t0,
        "jobs": args.jobs, "generate_125_pushes_80_lifts_serial_cpu_s": cpu,
        "push_mass_rmse_kg": float(np.sqrt(np.mean(push_err ** 2))),
        "push_mass_exact_percent": 100 * float(np.mean(np.abs(push_err) <= 1e-9)),
        "lift_mass_exact_percent": 100 * float(np.mean(np.abs(lift_err) <= 1e-9)),
    }
    print(f"MuJoCo {mujoco_version()}, {args.jobs} processes")
    for key, value in figures.items():
        print(f"{key:<34} {value:10.3f}")
    # the generation target is for free cores: the serial CPU seconds shared by the processes (the
    # wall time on a machine busy with other work says more about the other work)
    ok = (cpu / args.jobs < TARGET_S and figures["push_mass_rmse_kg"] <= TARGET_PUSH_RMSE
          and figures["lift_mass_exact_percent"] >= 100 * TARGET_LIFT_EXACT)
    print(f"targets: generation (serial CPU s / jobs) < {TARGET_S:.0f} s, pushing mass RMSE <= {TARGET_PUSH_RMSE} kg, lifting >= "
          f"{100 * TARGET_LIFT_EXACT:.0f} % exact -> {'OK' if ok else 'MISSED'}")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=4)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
