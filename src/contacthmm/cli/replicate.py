"""``contacthmm replicate``: re-run the ARHMM paper's Section IV on the simulated data."""

from __future__ import annotations

from contacthmm.cli._common import count, prepare_output, seed_int
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_JOBS
from contacthmm.names import INIT_METHODS


def add_parser(sub, name):
    p = sub.add_parser(
        name, help="re-run every experiment of the paper's Section IV and report",
        description="Re-run the ARHMM paper's evaluation (pushing Fig. 3-5, lifting Fig. 6) on the built-in "
                    "simulated data with all four models; write results.csv, the figures and REPORT.md.")
    p.add_argument("task", choices=("push", "lift", "all"), help="which experiments")
    p.add_argument("--out", required=True, help="output folder (created if missing; its parent must exist)")
    p.add_argument("--quick", action="store_true",
                   help="reduced grid (2 folds, kappa {1,3}, sizes {5,15}, lifting kappa {1,2}, 10 samples)")
    p.add_argument("--jobs", type=count(MAX_JOBS, "worker processes"), default=None,
                   help="local worker processes (default: the number of CPUs; 1 = serial)")
    p.add_argument("--seed", type=seed_int, default=0, help="run seed: data sets, splits, cells (default 0)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the cells on a Dask distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--init", default="spectral", choices=INIT_METHODS,
                   help="EM initialisation (default: spectral, the paper's)")
    p.add_argument("--max-iter", type=count(MAX_EM_ITERATIONS, "EM iterations"), default=100, help="EM iterations per fit (default 100)")
    p.add_argument("--engine", choices=("analytic", "mujoco"), default="analytic",
                   help="simulator of the data: analytic (default) or mujoco (the MuJoCo physics engine; the same "
                        "cells are also fitted on the analytic data and the report shows both beside the paper)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return p


def run(args) -> int:
    import os
    import time

    from contacthmm.replicate import OUTPUT_NAMES, replicate

    prepare_output(args.out, kind="folder", replaces=OUTPUT_NAMES)
    if args.engine == "mujoco":
        from contacthmm.sim.mujoco import require_mujoco

        require_mujoco()  # before any work: one line saying how to install it

    tasks = ("push", "lift") if args.task == "all" else (args.task,)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    command = f"contacthmm replicate {args.task} --out {args.out}" + (" --quick" if args.quick else "") + \
        f" --jobs {jobs} --seed {args.seed}" + (f" --scheduler {args.scheduler}" if args.scheduler else "") + \
        (f" --init {args.init}" if args.init != "spectral" else "") + \
        (f" --max-iter {args.max_iter}" if args.max_iter != 100 else "") + \
        (f" --engine {args.engine}" if args.engine != "analytic" else "")
    t0 = time.perf_counter()
    res = replicate(tasks, args.out, quick=args.quick, jobs=jobs, seed=args.seed, scheduler=args.scheduler,
                    progress=not args.quiet, init=args.init, max_iter=args.max_iter,
                    command=command, engine=args.engine)
    wall = time.perf_counter() - t0
    if not args.quiet:
        print(f"replicated {args.task}: {len(res.cells)} fit cells, {len(res.rows)} result rows; wrote "
              f"{', '.join(p.name for p in res.files)} into {args.out}")
    print(f"wall time {wall:.1f} s ({wall / 60:.1f} min)")
    return 0
