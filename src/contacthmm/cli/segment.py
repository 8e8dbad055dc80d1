"""``contacthmm segment``: the contact modes a fitted switching model sees in trajectories."""

from __future__ import annotations

from contacthmm.cli._common import CLIError, float_list, load_data, load_switching_model, prepare_outputs


def add_parser(sub, name):
    p = sub.add_parser(
        name, help="segment trajectories into contact modes with a fitted model (table, phases, plot)",
        description="Write, per trajectory and step, the Viterbi mode, the smoothed posterior of every mode and "
                    "the filtered (online) posterior: columns trajectory,step,mode,posterior:<k>...,"
                    "filtered:<k>... (+ true_mode with meta:mode in the data). Modes are numbered as "
                    "'contacthmm info' numbers them; step t is the step from row t to row t+1. The contact "
                    "phases (runs of one mode, first and last step) are printed, one line per trajectory, and "
                    "written with --phases. With meta:mode the agreement with the true modes after the best "
                    "matching (Hungarian) is printed last. A trajectory without a mass (for a model that uses the "
                    "mass) is segmented at its MAP mass among --masses, which is printed. With --format and --stream a data set "
                    "larger than memory is segmented chunk by chunk into the same files.")
    p.add_argument("model", help="model file (JSON, from 'contacthmm fit')")
    p.add_argument("data", help="trajectories (CSV in the data format, or .npz); with --format, a data set of that "
                                "format (a folder of trajectory files, a LeRobot folder, a robomimic file, a bag)")
    p.add_argument("--out", required=True, help="per-step CSV to write (MODES.csv)")
    p.add_argument("--phases", default=None, help="also write the phases as CSV: trajectory,phase,mode,start,end,"
                                                  "steps (+ matched_label with true modes)")
    p.add_argument("--plot", default=None, help="PNG: traces over the Viterbi mode, posterior band, true modes "
                                                "(x in seconds when the data has times, else steps)")
    p.add_argument("--masses", default=None,
                   help="candidate masses in kg, e.g. 0.1,0.6,1.1: a trajectory without a mass is segmented at its "
                        "MAP mass among them (the model needs a mass; data with masses keep their own)")
    p.add_argument("--trajectories", default=None,
                   help="comma-separated ids to segment and plot (default: all are segmented and the plot shows "
                        "one per mass, at most 6)")
    p.add_argument("--quiet", action="store_true", help="do not print the phases (the agreement still is); no "
                                                        "progress bar")
    from contacthmm.cli.fit import add_stream_arguments

    add_stream_arguments(p)   # with --stream the tables are written chunk by chunk; --plot as without
    return p


def select_ids(data, text):
    """The trajectories named by a comma-separated ``--trajectories`` (all when None)."""
    if not text:
        return data
    return data.select([i.strip() for i in text.split(",") if i.strip()])


def segment_masses(model, data, candidates):
    """The mass to segment every trajectory at (None: their own), printing the estimated ones."""
    missing = [t.id for t in data if t.mass is None]
    if not missing or not model.design_.uses_mass:
        return None
    if candidates is None:
        raise CLIError(f"trajectory {missing[0]!r}{f' and {len(missing) - 1} more' if len(missing) > 1 else ''} "
                       "have no mass, and this model uses the mass: give candidate masses with --masses "
                       "M1,M2,... (each is segmented at its MAP mass among them)")
    from contacthmm.inference.mass import plug_in_masses

    masses, estimated = plug_in_masses(model, data, candidates)
    print_estimated([(t.id, m) for t, m, e in zip(data, masses, estimated) if e][:10], int(estimated.sum()))
    return masses


def print_estimated(shown, n: int) -> None:
    """The line naming the trajectories segmented at their MAP mass: ``shown`` the first ten
    (id, mass) of the ``n``."""
    names = [f"{sid} {m:.3g} kg" for sid, m in shown[:10]]
    print(f"no mass in {n} trajectories: segmented at the MAP mass among --masses: "
          + ", ".join(names) + (f", ... {n - 10} more" if n > 10 else ""))


def write_segmentation(seg, outputs: dict, fig, id_column: str = "trajectory") -> None:
    """The table, the phases and the plot that were asked for: all of them or none (staged)."""
    from contacthmm.atomic import staged_files

    with staged_files(*outputs.values()) as tmps:
        tmp = dict(zip(outputs, tmps))
        seg.to_csv(tmp["--out"], id_column=id_column)
        if "--phases" in tmp:
            seg.phases_to_csv(tmp["--phases"], id_column=id_column)
        if "--plot" in tmp:
            from contacthmm.inference.segmentation_plot import save_figure

            save_figure(fig, tmp["--plot"])


def run(args) -> int:
    outputs = prepare_outputs({"--out": args.out, "--phases": args.phases, "--plot": args.plot},
                              inputs=[args.model, args.data])
    cands = None if args.masses is None else float_list(args.masses, "--masses", non_negative=True, distinct=True)
    model = load_switching_model(args.model)
    from contacthmm.cli.fit import open_stream_source

    source = open_stream_source(args)
    if args.stream:
        return _run_streamed(args, model, source, cands)
    if source is None:
        data = load_data(args.data)
    else:
        from contacthmm.data.csv_format import check_model_range
        from contacthmm.data.trajectory import TrajectorySet

        data = TrajectorySet([t for chunk in source for t in chunk])
        check_model_range(data, str(args.data))
    data = select_ids(data, args.trajectories)
    masses = segment_masses(model, data, cands)
    seg = model.segment(data, mass=masses)
    fig = None
    if args.plot:
        from contacthmm.inference.segmentation_plot import plot_segmentation

        # the trajectories asked for, else one per mass
        fig = plot_segmentation(seg, data, indices=range(len(data)) if args.trajectories else None)
    write_segmentation(seg, outputs, fig)
    print_summary(args, seg, seg.summary_lines())
    return 0


def print_summary(args, seg, lines) -> None:
    """What ``segment`` prints after writing: the phases (unless --quiet), the counts, the agreement."""
    if not args.quiet:
        print("contact phases, mode[first step-last step]:")
    last = None
    for line in lines:   # one behind: with true modes the last line is the agreement, printed after the counts
        if last is not None and not args.quiet:
            print("  " + last)
        last = line
    tail = [last] if last is not None and seg.agreement is not None else []
    if last is not None and not tail and not args.quiet:
        print("  " + last)
    shares = ", ".join(f"mode {k} {s:.1%}" for k, s in enumerate(seg.mode_shares()))
    print(f"segmented {len(seg)} trajectories, {seg.n_steps} steps ({shares}); wrote {args.out}"
          + "".join(f", {f}" for f in (args.phases, args.plot) if f))
    for line in tail:
        print(line)


def _run_streamed(args, model, source, cands) -> int:
    """``segment --stream``: the tables written chunk by chunk (all of them or none), here or on Dask."""
    from contacthmm.stream.segment import segment_stream

    if args.trajectories:
        raise CLIError("--trajectories is not streamed: import the trajectories you want, or segment without "
                       "--stream")
    with segment_stream(model, source, args.out, phases=args.phases, plot=args.plot, candidates=cands,
                        lines=not args.quiet, dask=args.dask, chunk_progress=not args.quiet) as seg:
        if seg.n_estimated:
            print_estimated(seg.estimated, seg.n_estimated)
        print_summary(args, seg, seg.summary_lines())
    return 0
