"""``contacthmm predict``: sample predicted trajectories from s_1, the mass and the actions."""

from __future__ import annotations

from contacthmm.cli._common import count, load_data, load_switching_model, prepare_output, seed_int
from contacthmm.limits import MAX_SAMPLES, check_memory

#: Bytes per value written with --out: the Trajectory copy (8) and the CSV text of up to 25
#: characters held twice (the text and its UTF-8 encoding).
BYTES_PER_WRITTEN_VALUE = 8 + 2 * 25


def add_parser(sub, name):
    p = sub.add_parser(name, help="predict trajectories by sampling (paper Section III-E)",
                       description="Sample predicted trajectories of every trajectory from its first state, "
                                   "mass and actions; print the prediction RMSE.")
    p.add_argument("model", help="model file (JSON)")
    p.add_argument("data", help="trajectories (CSV or .npz) giving s_1, mass and actions")
    p.add_argument("--samples", type=count(MAX_SAMPLES, "samples"), default=50, help="samples per trajectory (default 50)")
    p.add_argument("--seed", type=seed_int, default=0, help="random seed, 0 to 2**63 - 1 (default 0)")
    p.add_argument("--out", default=None, help="CSV of the predicted trajectories (data format, meta:sample)")
    return p


def memory_estimate(data, n_samples: int, writing: bool) -> int:
    """Bytes ``predict`` needs for ``n_samples`` per trajectory of ``data`` (a rough upper estimate):
    the sampling's (:data:`~contacthmm.inference.prediction.BYTES_PER_SAMPLED_VALUE` per value)
    and, with ``--out``, the written table's."""
    from contacthmm.inference.prediction import BYTES_PER_SAMPLED_VALUE, sampled_values

    per_value = BYTES_PER_SAMPLED_VALUE + (BYTES_PER_WRITTEN_VALUE + 8 * len(data[0].meta) if writing else 0)
    return sampled_values(data, n_samples) * per_value


def run(args) -> int:
    import numpy as np

    from contacthmm.cli._common import CLIError
    from contacthmm.data.csv_format import write_csv
    from contacthmm.inference.prediction import predict, prediction_rmse

    if args.out is not None:
        prepare_output(args.out, inputs=[args.model, args.data])
    model = load_switching_model(args.model)
    data = load_data(args.data)
    check_memory(memory_estimate(data, args.samples, args.out is not None),
                 f"--samples {args.samples} for {len(data)} trajectories", "use fewer samples or trajectories",
                 error=CLIError)
    preds = predict(model, list(data), args.samples, random_state=args.seed)
    rmse = prediction_rmse(preds, list(data))
    if not np.isfinite(rmse) or not all(np.all(np.isfinite(p.states)) for p in preds):
        raise CLIError("the predicted trajectories are not finite: the data's values are outside what the model "
                       "can represent (check the units and the mass); nothing was written")
    if args.out:
        out = []
        for t, p in zip(data, preds):
            for k in range(p.states.shape[0]):
                modes = np.append(p.modes[k], p.modes[k][-1]).astype(str)
                meta = dict(t.meta, source=np.full(len(t), t.id), sample=np.full(len(t), str(k)), mode=modes)
                out.append(t.replace(id=f"{t.id}-sample{k:03d}", states=p.states[k], commands=p.commands, meta=meta))
        write_csv(out, args.out)
    print(f"prediction RMSE over {len(data)} trajectories x {args.samples} samples "
          f"({', '.join(model.design_.state_names)}): {rmse:.4f}")
    if args.out:
        print(f"wrote {args.out}")
    return 0
