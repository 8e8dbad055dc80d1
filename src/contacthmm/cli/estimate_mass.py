"""``contacthmm estimate-mass``: MAP (or continuous) mass of every trajectory."""

from __future__ import annotations

from contacthmm.cli._common import float_list, load_data, load_switching_model, prepare_output


def add_parser(sub, name):
    p = sub.add_parser(name, help="estimate the mass of every trajectory",
                       description="MAP mass among candidates (uniform prior; ties averaged), or the "
                                   "maximum-likelihood mass over an interval with --continuous (a warning "
                                   "says how many estimates sit on an end of the interval).")
    p.add_argument("model", help="model file (JSON)")
    p.add_argument("data", help="trajectories (CSV or .npz); a known mass is used only for the RMSE")
    p.add_argument("--masses", default=None, help="candidate masses in kg, e.g. 0.1,0.6,1.1,1.6,2.1")
    p.add_argument("--continuous", default=None, metavar="LOW,HIGH",
                   help="search the mass over this interval instead of candidates (STARHMMs, MassIndep)")
    p.add_argument("--trajectories", default=None, help="comma-separated ids to estimate (default: all)")
    p.add_argument("--out", default=None, help="CSV to write: trajectory,mass_true,mass_map,logpost:<m>...")
    from contacthmm.cli.fit import add_stream_arguments

    add_stream_arguments(p)
    return p


def chunk_estimates(chunk, model, cands, bounds):
    """The rows of one chunk of trajectories (here, or on a Dask worker): header, rows, the
    estimates, the true masses, the trajectories without a finite result, the at-bound warnings."""
    import warnings

    import numpy as np

    from contacthmm.inference.mass import MassAtBoundWarning, estimate_mass, estimate_mass_continuous

    data = list(chunk)
    truth = np.array([np.nan if t.mass is None else t.mass for t in data], dtype=float)
    messages = []
    if bounds is not None:
        with warnings.catch_warnings(record=True) as at_bounds:
            warnings.simplefilter("always", MassAtBoundWarning)
            est = estimate_mass_continuous(model, data, bounds)
        messages = [str(w.message) for w in at_bounds]
        header = ["trajectory", "mass_true", "mass_map"]
        rows = [[t.id, "" if np.isnan(m) else repr(float(m)), repr(float(e))] for t, m, e in zip(data, truth, est)]
    else:
        res = estimate_mass(model, data, cands)
        est = res.mass_map
        header = ["trajectory", "mass_true", "mass_map"] + [f"logpost:{c:.15g}" for c in cands]
        rows = [[t.id, "" if np.isnan(m) else repr(float(m)), repr(float(e))] + [repr(float(v)) for v in lp]
                for t, m, e, lp in zip(data, truth, est, res.log_posterior)]
    bad = [t.id for t, e in zip(data, np.asarray(est, float)) if not np.isfinite(e)]
    if bounds is None:
        bad += [t.id for t, lp in zip(data, res.log_posterior) if np.any(np.isnan(lp)) and t.id not in bad]
    return header, rows, np.asarray(est, float), truth, bad, messages


def run(args) -> int:
    import warnings

    import numpy as np

    from contacthmm.atomic import atomic_open
    from contacthmm.cli._common import CLIError
    from contacthmm.inference.mass import MassAtBoundWarning, estimate_mass, estimate_mass_continuous, mass_rmse

    if (args.masses is None) == (args.continuous is None):
        raise CLIError("give exactly one of --masses M1,M2,... or --continuous LOW,HIGH")
    if args.out is not None:
        prepare_output(args.out, inputs=[args.model, args.data])
    cands = None if args.masses is None else float_list(args.masses, "--masses", non_negative=True, distinct=True)
    bounds = None if args.continuous is None else float_list(args.continuous, "--continuous")
    if bounds is not None and (len(bounds) != 2 or not 0 <= bounds[0] < bounds[1]):
        raise CLIError(f"--continuous takes two numbers LOW,HIGH with 0 <= LOW < HIGH, got {args.continuous!r}")
    model = load_switching_model(args.model)
    if args.continuous is not None and model.known_masses() is not None:
        raise CLIError(f"{model.model} knows only its training masses: use --masses")
    from contacthmm.cli.fit import open_stream_source

    source = open_stream_source(args)
    if args.stream:
        return _run_streamed(args, model, source, cands, bounds)
    if source is not None:
        from contacthmm.data.csv_format import check_model_range
        from contacthmm.data.trajectory import TrajectorySet

        whole = TrajectorySet([t for chunk in source for t in chunk])
        check_model_range(whole, str(args.data))
    from contacthmm.cli.segment import select_ids

    data = select_ids(load_data(args.data) if source is None else whole, args.trajectories)
    truth = data.masses
    if args.continuous is not None:
        with warnings.catch_warnings(record=True) as at_bounds:  # said after the checks below: an error stays alone
            warnings.simplefilter("always", MassAtBoundWarning)
            est = estimate_mass_continuous(model, list(data), bounds)
        header = ["trajectory", "mass_true", "mass_map"]
        rows = [[t.id, "" if np.isnan(m) else repr(float(m)), repr(float(e))] for t, m, e in zip(data, truth, est)]
    else:
        res = estimate_mass(model, list(data), cands)
        est = res.mass_map
        header = ["trajectory", "mass_true", "mass_map"] + [f"logpost:{c:.15g}" for c in cands]
        rows = [[t.id, "" if np.isnan(m) else repr(float(m)), repr(float(e))] + [repr(float(v)) for v in lp]
                for t, m, e, lp in zip(data, truth, est, res.log_posterior)]
    bad = [t.id for t, e in zip(data, np.asarray(est, float)) if not np.isfinite(e)]
    if args.continuous is None:
        bad += [t.id for t, lp in zip(data, res.log_posterior) if np.any(np.isnan(lp)) and t.id not in bad]
    if bad:
        raise CLIError(f"the model gives no finite likelihood for trajectory {bad[0]!r}"
                       f"{f' and {len(bad) - 1} more' if len(bad) > 1 else ''}: its values are outside what "
                       "the model can represent (check the data's units); nothing was written")
    for w in at_bounds if args.continuous is not None else []:
        warnings.warn(w.message, w.category)  # one stderr line each, in the command line's format
    if args.out:
        with atomic_open(args.out, "w", encoding="utf-8", newline="") as fh:
            fh.write(",".join(header) + "\n")
            for r in rows:
                fh.write(",".join(r) + "\n")
    else:
        for r in rows[:20]:
            print(f"{r[0]}: estimated {float(r[2]):.3f} kg" + (f" (true {float(r[1]):.3f})" if r[1] else ""))
        if len(rows) > 20:
            print(f"... {len(rows) - 20} more (use --out to write them all)")
    if np.any(np.isfinite(truth)):
        print(f"mass RMSE over {int(np.isfinite(truth).sum())} trajectories: {mass_rmse(est, truth):.4f} kg")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _run_streamed(args, model, source, cands, bounds) -> int:
    """``estimate-mass --stream``: the rows written chunk by chunk (all or nothing), here or on Dask."""
    import warnings

    import numpy as np

    from contacthmm.atomic import atomic_open
    from contacthmm.cli._common import CLIError
    from contacthmm.stream.executor import chunk_map

    if args.trajectories:
        raise CLIError("--trajectories is not streamed: import the trajectories you want, or run without --stream")
    chunks = chunk_map(source, args.dask)
    shown, n_rows, squared, n_true = [], 0, 0.0, 0
    messages = []

    def rows_of_chunks(fh):
        nonlocal n_rows, squared, n_true
        for index, (header, rows, est, truth, bad, said) in enumerate(chunks(chunk_estimates, model, cands, bounds)):
            if bad:
                raise CLIError(f"the model gives no finite likelihood for trajectory {bad[0]!r}"
                               f"{f' and {len(bad) - 1} more' if len(bad) > 1 else ''} (chunk {index}): its values "
                               "are outside what the model can represent (check the data's units); nothing was "
                               "written")
            if fh is not None:
                if index == 0:
                    fh.write(",".join(header) + "\n")
                for r in rows:
                    fh.write(",".join(r) + "\n")
            shown.extend(rows[: max(0, 20 - len(shown))])
            n_rows += len(rows)
            known = np.isfinite(truth)
            squared += float(np.sum((est[known] - truth[known]) ** 2))
            n_true += int(known.sum())
            messages.extend(said)

    try:
        if args.out:
            with atomic_open(args.out, "w", encoding="utf-8", newline="") as fh:
                rows_of_chunks(fh)
        else:
            rows_of_chunks(None)
    finally:
        chunks.close()
    for m in messages:
        from contacthmm.inference.mass import MassAtBoundWarning

        warnings.warn(MassAtBoundWarning(m))
    if not args.out:
        for r in shown:
            print(f"{r[0]}: estimated {float(r[2]):.3f} kg" + (f" (true {float(r[1]):.3f})" if r[1] else ""))
        if n_rows > len(shown):
            print(f"... {n_rows - len(shown)} more (use --out to write them all)")
    if n_true:
        print(f"mass RMSE over {n_true} trajectories: {np.sqrt(squared / n_true):.4f} kg")
    if args.out:
        print(f"wrote {args.out}")
    return 0
