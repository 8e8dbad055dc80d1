"""``contacthmm demo``: the main job on built-in data, end to end in 2-3 s once the kernels are compiled.

Simulate the paper's pushing set (125 pushes), train a STARHMM-EE on 15 of them (fold 0 of the
paper's cross-validation), estimate the masses of the 25 held-out pushes and print the RMSE.
The first run after installing also compiles the numba kernels (about 20 s on two idle cores,
``benchmarks/bench_compile.py``); the command line says so when it starts compiling, and
``contacthmm warm`` compiles them ahead.
"""

from __future__ import annotations

from contacthmm.cli._common import count, positive_int, seed_int
from contacthmm.limits import MAX_MODES
from contacthmm.names import MODEL_NAMES as MODELS

PUSH_FEATURES = "box-hand, desired-hand, mass"


def add_parser(sub, name):
    p = sub.add_parser(name, help="simulate pushes, fit a STARHMM-EE, estimate held-out masses",
                       description="The main job on built-in data: simulate the pushing experiment, fit a "
                                   "model on 15 pushes, estimate the masses of 25 held-out pushes, print the RMSE.")
    p.add_argument("--model", default="starhmm-ee", choices=MODELS, help="model to fit (default starhmm-ee)")
    p.add_argument("--modes", type=count(MAX_MODES, "modes"), default=3, help="number of modes (default 3)")
    p.add_argument("--n-train", type=positive_int, default=15, help="training pushes (multiple of 5; default 15)")
    p.add_argument("--fold", type=int, default=0, choices=range(5), help="cross-validation fold 0-4 (default 0)")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the simulation, split and fit (default 0)")
    return p


def run(args) -> int:
    import time

    import numpy as np

    from contacthmm.inference.mass import estimate_mass
    from contacthmm.inference.prediction import predict, prediction_rmse
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import PUSH_MASSES, push_cv_splits, push_dataset

    t0 = time.perf_counter()
    data = push_dataset(seed=args.seed)
    train, test = push_cv_splits(data, n_train=args.n_train, seed=args.seed)[args.fold]
    print(f"simulated {len(data)} pushes (5 masses x 25 box positions); fold {args.fold}: "
          f"{len(train)} for training, {len(test)} held out")
    features = PUSH_FEATURES if args.model.startswith("starhmm") else None
    model = SwitchingModel(args.model, args.modes, features=features, random_state=args.seed).fit(train)
    print(f"fitted {args.model} with {args.modes} modes: {model.n_iter_} EM iterations, "
          f"log-likelihood {model.log_likelihood_:.1f}")
    est = estimate_mass(model, test, PUSH_MASSES)
    print("held-out mass estimates (kg):")
    for m in PUSH_MASSES:
        sel = np.isclose(est.mass_true, m)
        print(f"  true {m:.1f}: " + " ".join(f"{v:.2f}" for v in est.mass_map[sel]))
    rmse = prediction_rmse(predict(model, test, 50, random_state=args.seed), test)
    print(f"mass RMSE: {est.rmse:.3f} kg (the paper, real robot: STARHMM-EE 0.298, ARHMM-MassDep 0.479)")
    print(f"trajectory prediction RMSE (50 samples per push): {rmse:.4f} m")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0
