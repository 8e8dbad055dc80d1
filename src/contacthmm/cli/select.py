"""``contacthmm select``: choose the number of modes by cross-validation (likelihood, mass or
prediction error), BIC or AIC."""

from __future__ import annotations

from contacthmm.cli._common import CLIError, count, float_list, load_data, prepare_output, quoted, seed_int
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_FOLDS, MAX_JOBS, MAX_MODES, MAX_RESTARTS, MAX_SAMPLES

MODELS = ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee")

#: The choices of --criterion (the same as ``contacthmm.selection.CRITERIA``, kept here so that
#: ``--help`` imports no numpy; a test checks they agree).
CRITERIA = ("loglik", "bic", "aic", "mass-rmse", "prediction-rmse")

#: How each criterion chooses, for the printed line before the choice.
RULES = {
    "loglik": "the smallest kappa within one standard error of the best held-out log-likelihood",
    "bic": "the lowest BIC",
    "aic": "the lowest AIC",
    "mass-rmse": "the smallest kappa within one standard error of the lowest held-out mass RMSE",
    "prediction-rmse": "the smallest kappa within one standard error of the lowest held-out prediction RMSE",
}

#: What ``select --out`` holds; an existing folder of only these names (an earlier run) is replaced.
OUTPUT_NAMES = ("selection.csv", "heldout_folds.csv", "selection.png")


def add_parser(sub, name):
    p = sub.add_parser(
        name, help="choose the number of modes kappa (held-out likelihood, mass or prediction error, BIC, AIC)",
        description="For every kappa: held-out log-likelihood per step by cross-validation over trajectories "
                    "(mean over the folds and its standard error), BIC and AIC of the fit on all trajectories "
                    "(BIC's n = observed trajectory-steps) and its fit time. Writes OUT/selection.csv "
                    "(kappa,heldout_loglik_per_step,heldout_se,bic,aic,seconds), OUT/heldout_folds.csv and "
                    "OUT/selection.png, prints the table and, as the last line, 'chosen kappa: K', chosen by "
                    "--criterion: loglik (default), the smallest kappa within one standard error of the best "
                    "held-out likelihood; mass-rmse / prediction-rmse, the smallest kappa within one standard "
                    "error of the lowest held-out mass / prediction RMSE (columns heldout_mass_rmse, "
                    "heldout_mass_rmse_se / heldout_prediction_rmse, heldout_prediction_rmse_se); bic / aic, "
                    "the lowest. A choice at the largest kappa tried (or the smallest, above 1) is warned "
                    "about. Results do not depend on --jobs.")
    p.add_argument("data", help="trajectories (CSV in the data format, or .npz)")
    p.add_argument("--model", required=True, choices=MODELS, help="which model")
    p.add_argument("--modes", default="1-7", help="kappas to compare: '1-7', '2,3,5' or '4' (default 1-7)")
    p.add_argument("--features", default=None,
                   help="transition features of the STARHMMs, e.g. 'box-hand,desired-hand,mass'")
    p.add_argument("--criterion", default="loglik", choices=CRITERIA,
                   help="what chooses kappa (default loglik; mass-rmse needs every trajectory's mass)")
    p.add_argument("--report", default=None, metavar="ERRORS",
                   help="held-out errors to compute as well, to compare: mass-rmse, prediction-rmse or both "
                        "comma-separated")
    p.add_argument("--masses", default=None,
                   help="candidate masses in kg of --criterion mass-rmse (default: each fold's training masses)")
    p.add_argument("--n-samples", type=count(MAX_SAMPLES, "samples"), default=None,
                   help="sampled predictions per held-out trajectory of --criterion prediction-rmse (default 20)")
    p.add_argument("--folds", type=count(MAX_FOLDS, "folds"), default=5, help="cross-validation folds, >= 2 (default 5)")
    p.add_argument("--group", default=None, metavar="meta:COL",
                   help="keep all trajectories with the same value of this meta column in one fold")
    p.add_argument("--jobs", type=count(MAX_JOBS, "worker processes"), default=1, help="worker processes (default 1: serial)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run the fits on a Dask scheduler")
    p.add_argument("--init", default="spectral", choices=("spectral", "kmeans", "random"),
                   help="initial mode assignments (default spectral)")
    p.add_argument("--emission-inputs", default="mass,actions",
                   help="emission regressors besides the constant (default mass,actions)")
    p.add_argument("--n-init", type=count(MAX_RESTARTS, "restarts"), default=1, help="EM restarts per fit (default 1)")
    p.add_argument("--max-iter", type=count(MAX_EM_ITERATIONS, "EM iterations"), default=100, help="EM iterations per restart (default 100)")
    p.add_argument("--trajectories", default=None, help="comma-separated ids to use (default: all)")
    p.add_argument("--seed", type=seed_int, default=0, help="run seed: folds and every fit (default 0)")
    p.add_argument("--out", required=True, help="output folder (created if missing; its parent must exist; an earlier run's folder is replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def parse_modes(text: str) -> list[int]:
    """'1-7' -> [1..7], '2,3,5' -> [2, 3, 5], '1-3,6' -> [1, 2, 3, 6]; a CLIError naming --modes otherwise.

    Every piece is checked before any list is made: a piece must be a number or LOW-HIGH with
    LOW <= HIGH, every number from 1 to :data:`~contacthmm.limits.MAX_MODES`; an empty piece
    ('1,,3', a trailing comma), a reversed range ('5-2') and a kappa given twice are refused.
    """
    shape = f"--modes takes kappas like '1-7', '2,3,5' or '1-3,6' (integers from 1 to {MAX_MODES:,})"
    pieces = []
    for part in (x.strip() for x in text.split(",")):
        if not part:
            raise CLIError(f"{shape}; {quoted(text)} has an empty piece (two commas, or one at an end)")
        lo, dash, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if dash else (int(part), int(part))
        except ValueError:
            raise CLIError(f"{shape}, got {quoted(part)} in {quoted(text)}") from None
        if not (1 <= a <= MAX_MODES and 1 <= b <= MAX_MODES):
            raise CLIError(f"{shape}: {quoted(part)} is outside 1 to {MAX_MODES:,} (the limit on modes)")
        if a > b:
            raise CLIError(f"{shape}: the range {quoted(part)} is reversed; write {b}-{a}")
        pieces.append((a, b))
    seen: set = set()
    for a, b in pieces:  # a repeat is found by the (MAX_MODES + 1)-th kappa at the latest
        for k in range(a, b + 1):
            if k in seen:
                raise CLIError(f"--modes gives kappa {k} twice in {quoted(text)}; give every kappa once")
            seen.add(k)
    return sorted(seen)


def run(args) -> int:
    ks = parse_modes(args.modes)
    if args.folds < 2:
        raise CLIError(f"--folds must be at least 2, got {args.folds}")
    if args.model.startswith("starhmm") and not args.features:
        raise CLIError(f"{args.model} needs --features, e.g. --features 'box-hand,desired-hand,mass'")
    if args.group is not None and not args.group.startswith("meta:"):
        raise CLIError(f"--group must name a meta column as meta:<name>, got {args.group!r}")
    report = [] if args.report is None else [r.strip() for r in args.report.split(",") if r.strip()]
    bad = [r for r in report if r not in ("mass-rmse", "prediction-rmse")]
    if bad or (args.report is not None and not report):
        raise CLIError(f"--report takes mass-rmse, prediction-rmse or both comma-separated, got {args.report!r}")
    computed = set(report) | {args.criterion}
    if args.masses is not None and "mass-rmse" not in computed:
        raise CLIError("--masses is the candidate masses of the held-out mass RMSE; add --criterion mass-rmse "
                       "(or --report mass-rmse) or leave --masses out")
    if args.n_samples is not None and "prediction-rmse" not in computed:
        raise CLIError("--n-samples is the sample count of the held-out prediction RMSE; add --criterion "
                       "prediction-rmse (or --report prediction-rmse) or leave --n-samples out")
    masses = None if args.masses is None else float_list(args.masses, "--masses", non_negative=True, distinct=True)
    out = prepare_output(args.out, inputs=[args.data], kind="folder", replaces=OUTPUT_NAMES)
    from contacthmm.cli.segment import select_ids

    data = select_ids(load_data(args.data), args.trajectories)
    from contacthmm.selection import DEFAULT_SELECTION_SAMPLES, select_modes

    inputs = tuple(i.strip() for i in args.emission_inputs.split(",") if i.strip())
    res = select_modes(data, args.model, ks, features=args.features, folds=args.folds, groups=args.group,
                       n_jobs=args.jobs, scheduler=args.scheduler, random_state=args.seed,
                       progress=not args.quiet, init=args.init, emission_inputs=inputs, n_init=args.n_init,
                       max_iter=args.max_iter, criterion=args.criterion, report=report, masses=masses,
                       n_samples=args.n_samples or DEFAULT_SELECTION_SAMPLES)
    fig = res.plot()
    from contacthmm.atomic import staged_folder
    from contacthmm.inference.segmentation_plot import save_figure

    with staged_folder(out, replaces=OUTPUT_NAMES) as tmp:  # the three files or none, never two runs mixed
        res.to_csv(tmp / OUTPUT_NAMES[0])
        res.folds_to_csv(tmp / OUTPUT_NAMES[1])
        save_figure(fig, tmp / OUTPUT_NAMES[2])
    table, folds_csv, png = (out / name for name in OUTPUT_NAMES)
    print(f"{args.model} on {len(data)} trajectories ({res.n_observations} steps), {args.folds}-fold CV"
          + (f" grouped by {args.group}" if args.group else "") + f"; wrote {table}, {folds_csv}, {png}")
    for line in res.table_lines():
        print(line)
    if report:
        from contacthmm.selection import choose_kappa

        others = [c for c in CRITERIA if c != args.criterion and (c not in ("mass-rmse", "prediction-rmse")
                                                                   or c in report)]
        print("other criteria would choose: " + ", ".join(f"{c} {choose_kappa(res, c)}" for c in others))
    print(f"criterion {args.criterion}: {RULES[args.criterion]}")
    print(f"chosen kappa: {res.chosen}")
    return 0
