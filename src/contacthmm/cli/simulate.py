"""``contacthmm simulate push|lift``: write a simulated data set of the ARHMM paper as CSV."""

from __future__ import annotations

import argparse


from contacthmm.cli._common import count, positive_int as _positive_int
from contacthmm.limits import MAX_REPETITIONS
from contacthmm.cli._common import seed_int as _seed


def add_parser(subparsers, name: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        name,
        help="simulate the pushing or lifting data set of the ARHMM paper (CSV)",
        description=(
            "Simulate the ARHMM paper's pushing (Section IV-A: 5 masses x 25 start positions = 125 "
            "trajectories) or lifting data set (Section IV-C: 5 masses x 4 support heights x 3 "
            "repetitions = 60, plus 20 with --mass10) with quasi-static physics and realistic noise, "
            "and write it in the trajectory CSV format. The true mode of every sample is in meta:mode. "
            "--engine mujoco simulates the same protocol on the MuJoCo physics engine (needs "
            "pip install 'contacthmm[mujoco]'; the data are cached, see CONTACTHMM_CACHE_DIR)."
        ),
    )
    p.add_argument("task", choices=("push", "lift"), help="which experiment")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file to write (its folder must exist)")
    p.add_argument("--seed", type=_seed, default=0, metavar="S", help="random seed (default 0): same seed, same data")
    p.add_argument("--mass10", action="store_true",
                   help="lift only: add the 'Mass10' trajectories (each mass + 0.103 kg, one per height: 20 more)")
    p.add_argument("--n-per-mass", type=_positive_int, default=None, metavar="N",
                   help="push only: simulate only the first N of the 25 start positions for every mass (both engines: "
                        "the same trajectories as the first N of the full set)")
    p.add_argument("--repetitions", type=count(MAX_REPETITIONS, "repetitions"), default=None, metavar="R",
                   help="lift only: repetitions per mass and height (default 3)")
    p.add_argument("--engine", choices=("analytic", "mujoco"), default="analytic",
                   help="analytic: the quasi-static closed forms (default); mujoco: the MuJoCo physics engine")
    p.add_argument("--noiseless", action="store_true",
                   help="no noise: the closed-form physics exactly (analytic); with --engine mujoco: MuJoCo's "
                        "physics at the nominal friction with exact placement, execution and measurements")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="also write a PNG of a few trajectories")
    return p


def run(args) -> int:
    from contacthmm import sim
    from contacthmm.atomic import staged_files
    from contacthmm.cli._common import CLIError, prepare_output
    from contacthmm.data.csv_format import write_csv

    prepare_output(args.out)
    if args.plot:
        prepare_output(args.plot, inputs=[args.out], option="--plot")
    engine = sim
    if args.engine == "mujoco":
        from contacthmm.sim import mujoco as engine

        engine.require_mujoco()  # before any work: one line saying how to install it

    if args.task == "push":
        if args.mass10:
            raise CLIError("--mass10 is for 'simulate lift' (the Mass10 extension of the lifting experiment)")
        if args.repetitions is not None:
            raise CLIError("--repetitions is for 'simulate lift'; pushing has one trajectory per mass and position")
        positions = sim.PUSH_POSITIONS
        if args.n_per_mass is not None:
            if args.n_per_mass > len(positions):
                raise CLIError(f"--n-per-mass {args.n_per_mass}: the paper has {len(positions)} start positions per mass")
            positions = positions[: args.n_per_mass]
        noise = sim.PushNoise.none() if args.noiseless else None
        data = engine.push_dataset(args.seed, positions=positions, noise=noise)
    else:
        if args.n_per_mass is not None:
            raise CLIError("--n-per-mass is for 'simulate push'; for lifting use --repetitions")
        reps = sim.LIFT_REPETITIONS if args.repetitions is None else args.repetitions
        noise = sim.LiftNoise.none() if args.noiseless else None
        data = engine.lift_dataset(args.seed, mass10=args.mass10, repetitions=reps, noise=noise)
    if args.plot:  # both files or neither
        with staged_files(args.out, args.plot) as (csv_tmp, png_tmp):
            write_csv(data, csv_tmp)
            sim.plot_dataset(data, png_tmp)
    else:
        write_csv(data, args.out)
    extra = f" and {args.plot}" if args.plot else ""
    print(f"wrote {len(data)} {args.task} trajectories to {args.out}{extra}")
    return 0
