"""``contacthmm fit``: fit a switching model to trajectories and save it as JSON."""

from __future__ import annotations

from contacthmm.cli._common import count, load_data, non_negative_float, prepare_output, seed_int
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_MODES, MAX_RESTARTS
from contacthmm.names import COVARIANCE_TYPES, EMISSION_KINDS, INIT_METHODS, MODEL_NAMES as MODELS


def add_parser(sub, name):
    p = sub.add_parser(name, help="fit a model (EM) to trajectories and save it",
                       description="Fit one of the four switching models by EM and save it as JSON.")
    p.add_argument("data", help="trajectories (CSV in the data format, or .npz)")
    p.add_argument("--model", required=True, choices=MODELS, help="which model")
    p.add_argument("--modes", required=True, type=count(MAX_MODES, "modes"), help="number of modes kappa")
    p.add_argument("--out", required=True, help="model file to write (JSON)")
    p.add_argument("--features", default=None,
                   help="transition features of the STARHMMs, e.g. 'box-hand,desired-hand,mass'")
    p.add_argument("--init", default="spectral", choices=INIT_METHODS,
                   help="initial mode assignments (default: spectral, the paper's)")
    p.add_argument("--emission-inputs", default="mass,actions",
                   help="emission regressors besides the constant: any of mass,actions,state (default mass,actions)")
    p.add_argument("--emission", default=EMISSION_KINDS[0], choices=EMISSION_KINDS, metavar="KIND",
                   help=f"the emission part: {', '.join(EMISSION_KINDS)} (default {EMISSION_KINDS[0]}, the "
                        "paper's residual N(s_t+1 - s_t | A_k x_t, Sigma_k))")
    p.add_argument("--covariance-type", default="full", choices=COVARIANCE_TYPES,
                   help="structure of the residual covariance of every mode: full (the paper's), diag, spherical "
                        "(one variance per mode) or tied (one matrix shared by the modes); default full")
    p.add_argument("--n-init", type=count(MAX_RESTARTS, "restarts"), default=1, help="EM restarts, best kept (default 1)")
    p.add_argument("--max-iter", type=count(MAX_EM_ITERATIONS, "EM iterations"), default=100, help="EM iterations per restart (default 100)")
    p.add_argument("--tol", type=non_negative_float, default=1e-5,
                   help="relative objective change for convergence (default 1e-5)")
    p.add_argument("--seed", type=seed_int, default=0, help="random seed, 0 to 2**63 - 1 (default 0)")
    p.add_argument("--trajectories", default=None, help="comma-separated ids to train on (default: all)")
    p.add_argument("--verbose", action="store_true", help="print the objective of every EM iteration")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def check_features(data, inputs, features) -> None:
    """Refuse transition features that are not finite and representable on this data, before fitting."""
    import numpy as np

    from contacthmm.cli._common import CLIError
    from contacthmm.data.csv_format import MAX_ABS_VALUE
    from contacthmm.models.design import Design

    if not features:
        return
    design = Design.from_trajectories(list(data), inputs, features)
    phi = design.batch(list(data)).features
    with np.errstate(all="ignore"):
        bad = ~np.isfinite(phi) | (np.abs(phi) > MAX_ABS_VALUE)
    if np.any(bad):
        j = int(np.flatnonzero(bad.any(axis=0))[0])
        raise CLIError(f"--features: {design.feature_names[j]!r} takes values outside the representable range "
                       f"(finite, |x| <= {MAX_ABS_VALUE:g}) on this data; rescale the expression")


def run(args) -> int:
    import time

    from contacthmm.cli._common import CLIError
    from contacthmm.models.model_file import save_model
    from contacthmm.models.registry import PRESETS
    from contacthmm.models.switching import SwitchingModel

    prepare_output(args.out, inputs=[args.data])
    data = load_data(args.data)
    if args.trajectories:
        data = data.select([i.strip() for i in args.trajectories.split(",") if i.strip()])
    inputs = tuple(i.strip() for i in args.emission_inputs.split(",") if i.strip())
    if args.model.startswith("starhmm") and not args.features:
        raise CLIError(f"{args.model} needs --features, e.g. --features 'box-hand,desired-hand,mass'")
    # the preset's own emission is left to the preset (its file then is a preset's, as always)
    emission = None if args.emission == PRESETS[args.model]["emission"] else args.emission
    model = SwitchingModel(args.model, args.modes, emission=emission, features=args.features, emission_inputs=inputs,
                           init=args.init,
                           covariance_type=args.covariance_type, n_init=args.n_init, max_iter=args.max_iter,
                           tol=args.tol, random_state=args.seed,
                           verbose=args.verbose, progress=not (args.quiet or args.verbose))
    check_features(data, inputs, args.features)
    t0 = time.perf_counter()
    model.fit(data)
    save_model(model, args.out)
    print(f"fitted {args.model} ({args.emission} emission) with {args.modes} modes on {len(data)} trajectories in "
          f"{time.perf_counter() - t0:.2f} s: log-likelihood {model.log_likelihood_:.3f}, "
          f"{model.n_iter_} EM iterations, converged: {model.converged_}; wrote {args.out}")
    return 0
