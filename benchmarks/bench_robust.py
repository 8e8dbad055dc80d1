"""Robustness to sensor spikes: the pushing mass RMSE of STARHMM-EE with the Gaussian and with the
Student-t residual emission, on clean simulated pushes and on pushes with spikes.

Protocol (the replication's, ``contacthmm.replicate``): the paper's 125 simulated pushes
(``push_dataset(seed)``), its five-fold cross-validation with 15 training pushes per fold
(``replicate.run_cell.fold_split``), STARHMM-EE with 3 modes, features ``box-hand, desired-hand,
mass``, emission inputs [m, a, 1], spectral initialisation, at most 100 EM iterations; the mass
of every test push is the MAP among the five training masses (``estimate_mass``), and the RMSE
is pooled over the 125 test pushes of the five folds.

Spike model: every state row s_t of every push, training and test, carries a spike with
probability ``--rate`` (2 %); a spiked row gets, on each modelled state column (the hand and
the box positions), an offset of random sign and a magnitude uniform in [``--low``, ``--high``]
(2 to 5 cm; the noise of a step is about 1.5 mm).  The spikes of push i come from
``numpy.random.default_rng([--spike-seed, i])`` (i its index in the data set), so every fold
sees the same spiky push.

Run:  python benchmarks/bench_robust.py [--folds N] [--json]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

#: Emissions compared: (figure key, the kind given to ``SwitchingModel(emission=...)``).
EMISSIONS = (("gaussian", "residual-gaussian"), ("student_t", "student-t"))


def spiked(traj, rng, rate: float, low: float, high: float):
    """A copy of the trajectory with spikes on its state rows (module docstring)."""
    from contacthmm.data.trajectory import Trajectory

    states = traj.states.copy()
    hit = rng.random(len(states)) < rate
    offsets = rng.uniform(low, high, size=states.shape) * rng.choice([-1.0, 1.0], size=states.shape)
    states[hit] += offsets[hit]
    return Trajectory(id=traj.id, states=states, state_names=traj.state_names, actions=traj.actions,
                      action_names=traj.action_names, commands=traj.commands, command_names=traj.command_names,
                      mass=traj.mass, meta=traj.meta)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, default=5, help="folds of the five-fold cross-validation to run (1-5)")
    ap.add_argument("--seed", type=int, default=0, help="the data set's and the split's seed (the replication's)")
    ap.add_argument("--rate", type=float, default=0.02, help="share of state rows carrying a spike")
    ap.add_argument("--low", type=float, default=0.02, help="smallest spike magnitude (m)")
    ap.add_argument("--high", type=float, default=0.05, help="largest spike magnitude (m)")
    ap.add_argument("--spike-seed", type=int, default=2026, help="seed of the spikes")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_robust.json")
    args = ap.parse_args(argv)

    from contacthmm import SwitchingModel
    from contacthmm.inference.mass import estimate_mass
    from contacthmm.replicate.grid import FEATURES
    from contacthmm.replicate.run_cell import dataset, fold_split

    data = dataset("push", args.seed)
    spiky = {t.id: spiked(t, np.random.default_rng([args.spike_seed, i]), args.rate, args.low, args.high)
             for i, t in enumerate(data)}
    n_spiked = sum(int(np.any(spiky[t.id].states != t.states, axis=1).sum()) for t in data)
    n_rows = sum(len(t.states) for t in data)

    sq = {(e, c): [] for e, _ in EMISSIONS for c in ("clean", "spiky")}
    nus, seconds = [], {e: 0.0 for e, _ in EMISSIONS}
    for fold in range(args.folds):
        train, test, _ = fold_split("push", 15, fold, args.seed)
        candidates = sorted({t.mass for t in train})
        for cond in ("clean", "spiky"):
            tr = list(train) if cond == "clean" else [spiky[t.id] for t in train]
            te = list(test) if cond == "clean" else [spiky[t.id] for t in test]
            for key, kind in EMISSIONS:
                model = SwitchingModel("starhmm-ee", 3, features=FEATURES["push"], emission=kind, init="spectral",
                                       max_iter=100, random_state=fold)
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="EM stopped at max_iter")
                    model.fit(tr)
                seconds[key] += time.perf_counter() - t0
                est = estimate_mass(model, te, candidates)
                sq[key, cond] += list((est.mass_map - est.mass_true) ** 2)
                if kind == "student-t" and cond == "spiky":
                    nus += list(model.emission_.dof_)
                print(f"fold {fold} {cond:5s} {key:9s} mass RMSE {est.rmse:.3f} kg", file=sys.stderr)

    rmse = {k: float(np.sqrt(np.mean(v))) for k, v in sq.items()}
    figures = {f"mass_rmse_kg_{e}_{c}": round(rmse[e, c], 3) for e, _ in EMISSIONS for c in ("clean", "spiky")}
    figures["student_t_spiky_over_gaussian_clean"] = round(rmse["student_t", "spiky"] / rmse["gaussian", "clean"], 2)
    figures["gaussian_spiky_over_gaussian_clean"] = round(rmse["gaussian", "spiky"] / rmse["gaussian", "clean"], 2)
    figures["student_t_dof_min_spiky"] = round(float(np.min(nus)), 2)
    figures["student_t_dof_median_spiky"] = round(float(np.median(nus)), 2)
    figures["spiked_row_percent"] = round(100.0 * n_spiked / n_rows, 2)
    figures["folds"] = args.folds
    figures["test_pushes"] = len(sq["gaussian", "clean"])
    for key, _ in EMISSIONS:
        figures[f"fit_seconds_{key}_per_fit"] = round(seconds[key] / (2 * args.folds), 2)

    rows = [(k, f"{v:g}") for k, v in figures.items()]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    if args.json:
        from _results import write_results

        write_results(__file__, figures, argv)


if __name__ == "__main__":
    main()
