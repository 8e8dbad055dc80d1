"""``contacthmm lfd``: run a simulated learning-from-demonstration task of the LfD paper end to end
(``lfd edge-following|mixed``), or learn a policy from your own demonstrations (``lfd fit|predict|info|
segment|plot|featurize``, in :mod:`contacthmm.cli.lfd_own`)."""

from __future__ import annotations

from contacthmm.cli._common import seed_int

TASKS = ("edge-following", "mixed")

TASK_HELP = {"edge-following": "6 straight-pipe demonstrations, execution on a bent tube",
             "mixed": "push capsules through a corridor into a bin / turn a prism parallel to the table edge"}


def add_parser(sub, name):
    from contacthmm.cli import lfd_own

    lfd = sub.add_parser(name, help="tactile LfD: the paper's simulated tasks, or a policy from your own demonstrations",
                         description="Tactile learning from demonstration (the LfD paper): 'lfd edge-following' and "
                                     "'lfd mixed' run the simulated tasks end to end; 'lfd fit', 'predict', 'info', "
                                     "'segment', 'plot' and 'featurize' work on your own demonstration files.")
    tasks = lfd.add_subparsers(dest="lfd_command", metavar="SUBCOMMAND", parser_class=type(lfd))
    tasks.required = True
    for task in TASKS:
        _add_task_parser(tasks, task)
    lfd_own.add_subcommands(tasks)
    return lfd


def _add_task_parser(sub, name):
    p = sub.add_parser(
        name, help=f"simulated task: {TASK_HELP[name]}",
        description="Run one of the LfD paper's two tactile learning-from-demonstration tasks in simulation "
                    "(a soft tactile palm on a kinematic end effector, scripted demonstrations, a Gaussian HMM and "
                    "the GMRa policy) and write the demonstrations, the model (JSON), the rollouts, success.csv, "
                    "the figures (PNG) and REPORT.md into --out.")
    p.set_defaults(task=name, _run=run)
    p.add_argument("--out", required=True,
                   help="output folder, written as a whole at the end (its parent must exist; an earlier run's "
                        "folder is replaced)")
    p.add_argument("--seed", type=seed_int, default=0, help="run seed: scenes, sensor noise, HMM initialisation (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    _add_sign_options(p)
    return p


def _add_sign_options(p):
    """The task commands' options on the principal vectors' signs and the unseen tubes."""
    p.add_argument("--paper-signs", action="store_true",
                   help="sign the principal vectors by the paper's rule (largest element positive) in every reading, "
                        "replicating the paper exactly; default: continuous signs (the paper's rule for the first "
                        "readings of a contact, then the sign agreeing with the previous reading; see "
                        "docs/lfd-generalisation.md)")
    p.add_argument("--shapes", action="store_true",
                   help="edge-following only: also run the teacher and the learned policy on the unseen tubes "
                        "(bends of +-60 and +-90 degrees, an S-curve, a hump, a 3-D curve, a 0.75-inch tube) and "
                        "write shapes.csv, a REPORT.md section and fig_shapes_*.png")


def _sign_kwargs(args) -> dict:
    """Keyword arguments of the task runners from the sign options (CLIError on a bad combination)."""
    from contacthmm.cli._common import CLIError

    kwargs = {"signs": "paper" if args.paper_signs else "continuous"}
    if args.shapes:
        if args.task != "edge-following":
            raise CLIError(f"--shapes runs the edge-following policy on unseen tubes; it does not apply to "
                           f"{args.task!r} (drop --shapes or run 'contacthmm lfd edge-following --shapes')")
        kwargs["shapes"] = True
    return kwargs


def run(args) -> int:
    import time

    from contacthmm.cli._common import prepare_output
    from contacthmm.lfd_tasks.tasks import OUTPUT_NAMES, run_edge_following, run_mixed, save_result

    kwargs = _sign_kwargs(args)

    out = prepare_output(args.out, kind="folder", replaces=OUTPUT_NAMES)
    runner = run_edge_following if args.task == "edge-following" else run_mixed
    t0 = time.perf_counter()
    result = runner(args.seed, progress=not args.quiet, **kwargs)
    files = save_result(result, out)
    wall = time.perf_counter() - t0
    if not args.quiet:
        print(f"contacthmm lfd {args.task} --seed {args.seed} (signs: {result.signs}): wrote {len(files)} files "
              f"into {out}")
        for r in result.success_rows():
            print(f"  {r['episodes']:<34s} {r['kind']:<8s} {r['successes']}/{r['total']}"
                  + (f"   (LfD paper: {r['paper']})" if r["paper"] else ""))
        for row in result.shape_rows():
            print(f"  unseen tube {row['shape']:<22s} policy {'success' if row['policy_success'] else 'failed':<8s}"
                  f" (teacher {'success' if row['teacher_success'] else 'failed'})")
    print(f"wall time {wall:.1f} s")
    return 0
