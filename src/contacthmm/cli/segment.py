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
                    "mass) is segmented at its MAP mass among --masses, which is printed.")
    p.add_argument("model", help="model file (JSON, from 'contacthmm fit')")
    p.add_argument("data", help="trajectories (CSV in the data format, or .npz)")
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
    p.add_argument("--quiet", action="store_true", help="do not print the phases (the agreement still is)")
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
    shown = [f"{t.id} {m:.3g} kg" for t, m, e in zip(data, masses, estimated) if e]
    print(f"no mass in {len(shown)} trajectories: segmented at the MAP mass among --masses: "
          + ", ".join(shown[:10]) + (f", ... {len(shown) - 10} more" if len(shown) > 10 else ""))
    return masses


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
    data = select_ids(load_data(args.data), args.trajectories)
    masses = segment_masses(model, data, cands)
    seg = model.segment(data, mass=masses)
    fig = None
    if args.plot:
        from contacthmm.inference.segmentation_plot import plot_segmentation

        # the trajectories asked for, else one per mass
        fig = plot_segmentation(seg, data, indices=range(len(data)) if args.trajectories else None)
    write_segmentation(seg, outputs, fig)
    lines = seg.summary_lines()
    body, tail = (lines[:-1], lines[-1:]) if seg.agreement is not None else (lines, [])
    if not args.quiet:
        print("contact phases, mode[first step-last step]:")
        for line in body:
            print("  " + line)
    shares = ", ".join(f"mode {k} {s:.1%}" for k, s in enumerate(seg.mode_shares()))
    print(f"segmented {len(seg)} trajectories, {seg.n_steps} steps ({shares}); wrote {args.out}"
          + "".join(f", {f}" for f in (args.phases, args.plot) if f))
    for line in tail:
        print(line)
    return 0
