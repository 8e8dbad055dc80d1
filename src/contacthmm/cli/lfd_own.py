"""``contacthmm lfd fit|predict|info|segment|plot|featurize``: a tactile policy from your own demonstrations.

Demonstration files follow ``docs/demonstration-format.md`` (CSV, or ``.npz``, including the
``demonstrations.npz`` the simulated tasks write).  Each subcommand is a small pair
``_add_<name>(sub)`` / ``_run_<name>(args)``; ``add_subcommands`` registers them under
``contacthmm lfd``.
"""

from __future__ import annotations

from contacthmm.cli._common import CLIError, count, prepare_output, prepare_outputs, seed_int
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_MODES, MAX_REFERENCE_FRAMES, MAX_RESTARTS


def _names(text, what):
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise CLIError(f"{what} needs at least one column name")
    return names


def _load_demos(path):
    from pathlib import Path

    from contacthmm.data.demo_format import read_demos

    if not Path(path).exists():
        raise FileNotFoundError(2, "No such file", str(path))
    return read_demos(path)


def _load_policy(path):
    from contacthmm.lfd.policy_file import LfDPolicy

    return LfDPolicy.load(path)


def _select(demos, text):
    if not text:
        return demos
    return demos.select([i.strip() for i in text.split(",") if i.strip()])


# -- fit ----------------------------------------------------------------------------------
def _add_fit(sub):
    p = sub.add_parser("fit", help="fit an HMM/GMRa tactile policy on your demonstrations",
                       description="Fit the LfD paper's Gaussian HMM on the joint [inputs, outputs] of a demonstration "
                                   "file (CSV or .npz) by Baum-Welch and save it with the column names as POLICY.json.")
    p.add_argument("demos", help="demonstration file (CSV or .npz, docs/demonstration-format.md)")
    p.add_argument("--inputs", default=None, help="input column names, e.g. c_x,c_y (default: every input: column)")
    p.add_argument("--outputs", default=None, help="output column names (default: every output: column)")
    p.add_argument("--states", required=True, type=count(MAX_MODES, "states"), help="number of HMM states K")
    p.add_argument("--n-init", type=count(MAX_RESTARTS, "restarts"), default=1, help="Baum-Welch restarts, best kept (default 1)")
    p.add_argument("--max-iter", type=count(MAX_EM_ITERATIONS, "EM iterations"), default=100, help="EM iterations per restart (default 100)")
    p.add_argument("--seed", type=seed_int, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="policy file to write (JSON)")
    p.set_defaults(_run=_run_fit)


def _run_fit(args) -> int:
    prepare_output(args.out, inputs=[args.demos])
    from contacthmm.lfd.policy_file import LfDPolicy

    demos = _load_demos(args.demos)
    pol = LfDPolicy.fit(demos, _names(args.inputs, "--inputs"), _names(args.outputs, "--outputs"),
                        n_states=args.states, n_init=args.n_init, max_iter=args.max_iter, random_state=args.seed)
    pol.save(args.out)
    h = pol.hmm
    print(f"fitted a {args.states}-state Gaussian HMM on {len(demos)} demonstrations "
          f"({pol.training['samples']} samples; inputs {','.join(pol.input_names)}; outputs "
          f"{','.join(pol.output_names)}): log-likelihood {h.log_likelihood_:.3f}, {h.n_iter_} EM iterations, "
          f"converged: {h.converged_}; wrote {args.out}")
    return 0


# -- predict ------------------------------------------------------------------------------
def _add_predict(sub):
    p = sub.add_parser("predict", help="GMRa actions for every sequence of an input file",
                       description="Run the policy offline over every sequence (exactly reset() then step() for "
                                   "each row) and write a demonstration file with the inputs and the predicted "
                                   "outputs (meta columns carried).")
    p.add_argument("policy", help="policy file (JSON, from 'contacthmm lfd fit')")
    p.add_argument("inputs", help="demonstration file holding at least the policy's input columns")
    p.add_argument("--out", required=True, help="file to write (CSV, or .npz)")
    p.set_defaults(_run=_run_predict)


def _run_predict(args) -> int:
    prepare_output(args.out, inputs=[args.policy, args.inputs])
    from contacthmm.data.demo_format import write_demos

    pol = _load_policy(args.policy)
    pred = pol.predict(_load_demos(args.inputs))
    write_demos(pred, args.out)
    print(f"predicted {len(pol.output_names)} outputs for {len(pred)} sequences "
          f"({sum(len(d) for d in pred)} steps); wrote {args.out}")
    return 0


# -- info ---------------------------------------------------------------------------------
def _add_info(sub):
    p = sub.add_parser("info", help="print a policy: states in original units, most likely transitions",
                       description="Print a policy file: every state's mean +- sd per column in the data's units, "
                                   "its initial probability and its most likely next states.")
    p.add_argument("policy", help="policy file (JSON)")
    p.set_defaults(_run=_run_info)


def _run_info(args) -> int:
    print(_load_policy(args.policy).describe())
    return 0


# -- segment ------------------------------------------------------------------------------
def _add_segment(sub):
    p = sub.add_parser("segment", help="HMM states of every demonstration (table, phases, plot)",
                       description="Per sequence and step: the Viterbi state, the smoothed and the filtered "
                                   "posterior of every state (columns sequence,step,mode,posterior:<k>...,"
                                   "filtered:<k>..., + true_mode with meta:mode); states numbered as "
                                   "'contacthmm lfd info' numbers them. Phases are printed and, with --phases, "
                                   "written.")
    p.add_argument("policy", help="policy file (JSON)")
    p.add_argument("demos", help="demonstration file with the policy's input and output columns")
    p.add_argument("--out", required=True, help="per-step CSV to write")
    p.add_argument("--phases", default=None, help="also write the phases: sequence,phase,mode,start,end,steps")
    p.add_argument("--plot", default=None, help="PNG: inputs (solid) and outputs (dashed) over the Viterbi state, "
                                                "posterior band, true modes (first 6 sequences)")
    p.add_argument("--true-modes", default="mode", metavar="COL",
                   help="meta column with known labels, for the agreement (default: mode)")
    p.add_argument("--sequences", default=None, help="comma-separated ids (default: all)")
    p.add_argument("--quiet", action="store_true", help="do not print the phases")
    p.set_defaults(_run=_run_segment)


def _run_segment(args) -> int:
    outputs = prepare_outputs({"--out": args.out, "--phases": args.phases, "--plot": args.plot},
                              inputs=[args.policy, args.demos])
    pol = _load_policy(args.policy)
    demos = _select(_load_demos(args.demos), args.sequences)
    seg = pol.segment(demos, args.true_modes)
    fig = None
    if args.plot:
        from contacthmm.inference.segmentation_plot import plot_segmentation

        fig = plot_segmentation(seg, demos, title=f"HMM states (background) and posteriors (band), "
                                                  f"{seg.n_modes} states")
    from contacthmm.cli.segment import write_segmentation

    write_segmentation(seg, outputs, fig, id_column="sequence")
    lines = seg.summary_lines()
    body, tail = (lines[:-1], lines[-1:]) if seg.agreement is not None else (lines, [])
    if not args.quiet:
        print("phases, state[first step-last step]:")
        for line in body:
            print("  " + line)
    print(f"segmented {len(seg)} sequences, {seg.n_steps} steps; wrote {args.out}"
          + "".join(f", {f}" for f in (args.phases, args.plot) if f))
    for line in tail:
        print(line)
    return 0


# -- plot ---------------------------------------------------------------------------------
def _add_plot(sub):
    p = sub.add_parser("plot", help="the learnt states over the demonstrations (2-D ellipses / 3-D ellipsoids)",
                       description="Scatter the demonstrations in two or three of their columns, coloured by HMM "
                                   "state, with each state's confidence ellipse (2-D) or ellipsoid (3-D).")
    p.add_argument("policy", help="policy file (JSON)")
    p.add_argument("demos", help="demonstration file with the policy's input and output columns")
    p.add_argument("--dims", default=None,
                   help="two or three column names to plot (default: the first two inputs)")
    p.add_argument("--color-by", default="viterbi", choices=("viterbi", "posterior", "filter"),
                   help="state of each sample: Viterbi path, smoothed argmax, or GMRa filter on the inputs")
    p.add_argument("--units", default="original", choices=("original", "normalized"),
                   help="the data's units (default) or the model's [0, 1] units")
    p.add_argument("--out", required=True, help="PNG to write")
    p.set_defaults(_run=_run_plot)


def _run_plot(args) -> int:
    prepare_output(args.out, inputs=[args.policy, args.demos])
    pol = _load_policy(args.policy)
    names = list(pol.input_names + pol.output_names)
    dims = _names(args.dims, "--dims") or names[:2]
    if len(dims) not in (2, 3):
        raise CLIError(f"--dims takes two or three column names, got {len(dims)}")
    unknown = [d for d in dims if d not in names]
    if unknown:
        raise CLIError(f"--dims: {unknown[0]!r} is not a column of the policy; its columns are {', '.join(names)}")
    demos = _load_demos(args.demos)
    seqs = [d.columns(names) for d in demos]
    idx = [names.index(d) for d in dims]
    from contacthmm.lfd.plots import plot_states_2d, plot_states_3d

    plot = plot_states_2d if len(dims) == 2 else plot_states_3d
    plot(pol.hmm, seqs, idx, args.out, color_by=args.color_by, filter_dims=list(range(pol.n_inputs)),
         units=args.units, names=dims,
         title="HMM states over the demonstrations (Q{k+1} is state k of 'lfd info'), 95% confidence")
    print(f"plotted {len(pol.hmm.startprob_)} states over {len(demos)} demonstrations in {', '.join(dims)}; "
          f"wrote {args.out}")
    return 0


# -- featurize ----------------------------------------------------------------------------
def _add_featurize(sub):
    p = sub.add_parser("featurize", help="recorded point clouds (a folder, ROS bags, or a task's npz) -> a "
                                         "demonstration file",
                       description="Turn a folder of recorded point clouds (reference.npy + <id>.npz with clouds, "
                                   "optional poses and outputs, or <id>.npy), or ROS bags with a "
                                   "sensor_msgs/PointCloud2 topic (--cloud; one demonstration per bag, the sensor pose "
                                   "from /tf, outputs from other topics), into the tactile feature columns "
                                   "(extract_features), or convert the demonstrations.npz / rollouts.npz of a "
                                   "simulated task, into a demonstration file (CSV or .npz).")
    p.add_argument("source", nargs="+",
                   help="folder of recordings, a task's demonstrations.npz / rollouts.npz, or with --cloud one or "
                        "more ROS bags (.bag, ROS 2 bag folder, .mcap)")
    p.add_argument("--spec", default=None,
                   help="feature blocks, comma-separated from c,lambda,e1,e2,e3 (default: c,lambda,e1 for a "
                        "folder or bags; the recorded inputs for a task file)")
    p.add_argument("--threshold", type=float, default=None, help="deformation threshold in m (default 0.002)")
    bags = p.add_argument_group("ROS bags")
    bags.add_argument("--cloud", metavar="TOPIC", default=None,
                      help="the tactile sensor's sensor_msgs/PointCloud2 topic; makes SOURCE bags")
    bags.add_argument("--reference", metavar="REF.npy", default=None,
                      help="the undeformed cloud, (H, W, 3) or (N, 3), shared by every bag")
    bags.add_argument("--reference-frames", metavar="N", type=count(MAX_REFERENCE_FRAMES, "reference frames"), default=None,
                      help="instead of --reference: the mean of each bag's first N clouds")
    bags.add_argument("--pose", metavar="PARENT:SENSOR", default=None,
                      help="frames of /tf + /tf_static: the sensor frame's pose in PARENT (default: features in "
                           "the camera frame)")
    bags.add_argument("--output", metavar="NAME=FIELD", action="append", default=[],
                      help="a commanded output, e.g. vx=/cmd_vel.twist.linear.x (repeat for each output, in order)")
    bags.add_argument("--time", choices=("receive", "header"), default="receive",
                      help="receive times, or header stamps where a topic has them (default receive)")
    bags.add_argument("--hold", metavar="FIELD", action="append", default=[],
                      help="an output field or topic to hold rather than interpolate (repeatable)")
    bags.add_argument("--msg-path", metavar="DIR", default=None,
                      help="a folder of .msg/.idl definitions of custom types (<package>/msg/<Name>.msg)")
    p.add_argument("--out", required=True, help="demonstration file to write (CSV, or .npz)")
    p.set_defaults(_run=_run_featurize)


def _bag_options(args):
    pose = None
    if args.pose is not None:
        parent, sep, child = args.pose.rpartition(":")
        if not sep or not parent or not child:
            raise CLIError(f"--pose {args.pose}: give PARENT:SENSOR, e.g. --pose world:tactile_link")
        pose = (parent, child)
    outputs = {}
    for item in args.output:
        name, sep, field = item.partition("=")
        if not sep or not name.strip() or not field.strip():
            raise CLIError(f"--output {item}: give NAME=FIELD, e.g. --output vx=/cmd_vel.twist.linear.x")
        if name.strip() in outputs:
            raise CLIError(f"--output {item}: the output {name.strip()!r} is named twice")
        outputs[name.strip()] = field.strip()
    return pose, outputs


def _run_featurize(args) -> int:
    prepare_output(args.out, inputs=list(args.source))  # also refuses an output inside the recordings folder
    if args.threshold is not None and not args.threshold > 0:
        raise CLIError(f"--threshold must be a positive distance in m, got {args.threshold}")
    bag_only = [o for o, v in (("--reference", args.reference), ("--reference-frames", args.reference_frames),
                               ("--pose", args.pose), ("--output", args.output), ("--hold", args.hold),
                               ("--msg-path", args.msg_path)) if v]
    if args.cloud is None and (bag_only or len(args.source) > 1):
        raise CLIError(f"{bag_only[0] if bag_only else 'several sources'}: only for ROS bags, which need --cloud TOPIC")
    from contacthmm.data.demo_format import write_demos
    from contacthmm.tactile.cloud_features import DEFORMATION_THRESHOLD, MANIPULATION_SPEC

    spec = _names(args.spec, "--spec")
    threshold = DEFORMATION_THRESHOLD if args.threshold is None else args.threshold
    if args.cloud is not None:
        from contacthmm.lfd.bag_recordings import featurize_bags

        pose, outputs = _bag_options(args)
        demos = featurize_bags(args.source, args.cloud, reference=args.reference,
                               reference_frames=args.reference_frames, pose=pose, outputs=outputs, time=args.time,
                               hold=args.hold, spec=MANIPULATION_SPEC if spec is None else spec, threshold=threshold,
                               msg_path=args.msg_path, log=print)
    else:
        from contacthmm.lfd.recordings import featurize

        demos = featurize(args.source[0], spec, threshold=threshold)
    write_demos(demos, args.out)
    print(f"{len(demos)} sequences, {sum(len(d) for d in demos)} samples, inputs {','.join(demos.input_names)}"
          + (f", outputs {','.join(demos.output_names)}" if demos.output_names else ", no outputs")
          + f"; wrote {args.out}")
    return 0


SUBCOMMANDS = (_add_fit, _add_predict, _add_info, _add_segment, _add_plot, _add_featurize)


def add_subcommands(sub) -> None:
    """Register the own-demonstration subcommands on the ``contacthmm lfd`` subparsers."""
    for add in SUBCOMMANDS:
        add(sub)
