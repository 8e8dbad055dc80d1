"""``contacthmm predict``: sample predicted trajectories from s_1, the mass and the actions."""

from __future__ import annotations

from contacthmm.cli._common import check_out_folder, load_data, load_switching_model, positive_int


def add_parser(sub, name):
    p = sub.add_parser(name, help="predict trajectories by sampling (paper Section III-E)",
                       description="Sample predicted trajectories of every trajectory from its first state, "
                                   "mass and actions; print the prediction RMSE.")
    p.add_argument("model", help="model file (JSON)")
    p.add_argument("data", help="trajectories (CSV or .npz) giving s_1, mass and actions")
    p.add_argument("--samples", type=positive_int, default=50, help="samples per trajectory (default 50)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", default=None, help="CSV of the predicted trajectories (data format, meta:sample)")
    return p


def run(args) -> int:
    import numpy as np

    from contacthmm.data.csv_format import write_csv
    from contacthmm.inference.prediction import predict, prediction_rmse

    check_out_folder(args.out)
    model = load_switching_model(args.model)
    data = load_data(args.data)
    preds = predict(model, list(data), args.samples, random_state=args.seed)
    rmse = prediction_rmse(preds, list(data))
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
