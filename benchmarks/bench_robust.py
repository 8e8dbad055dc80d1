"""Robustness to sensor spikes: the pushing mass RMSE of STARHMM-EE with the Gaussian and with the
Student-t residual emission, on clean simulated pushes and on pushes with spikes.

Protocol (the replication's, ``contacthmm.replicate``): the paper's 125 simulated pushes
(``replicate.run_cell.dataset("push", seed, engine)``, from the analytic and from the MuJoCo
simulator), its five-fold cross-validation with 15 training pushes per fold
(``replicate.run_cell.fold_split``), STARHMM-EE with 3 modes, features ``box-hand, desired-hand,
mass``, emission inputs [m, a, 1], spectral initialisation, at most 100 EM iterations; the mass
of every test push is the MAP among the five training masses (``estimate_mass``), and the RMSE
is pooled over the 125 test pushes of the five folds (and over the spike draws).  Three
emissions: the Gaussian residual, the Student-t residual with one nu shared by the modes (the
default, ``emission="student-t"``; keys ``student_t_tied``) and with one nu per mode
(``tied_dof=False``; keys ``student_t``).

Spike model: every state row s_t of every push, training and test, carries a spike with
probability ``--rate`` (2 %); a spiked row gets, on each modelled state column (the hand and
the box positions), an offset of random sign and a magnitude uniform in [``--low``, ``--high``]
(2 to 5 cm; the noise of a step is about 1.5 mm).  Draw r (of ``--draws``, pooled in the
spiky RMSE) of the spikes of push i comes from ``numpy.random.default_rng([--spike-seed, r, i])``
(i its index in the data set), so every fold sees the same spiky push.

Run:  python benchmarks/bench_robust.py [--folds N] [--draws N] [--engines analytic,mujoco] [--json]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

def _student_t_per_mode():
    from contacthmm.parts.emission_student_t import StudentTResidualEmission

    return StudentTResidualEmission(tied_dof=False)


#: Emissions compared: (figure key, what ``SwitchingModel(emission=...)`` is given: a kind, or a
#: function of no arguments making a template part).
EMISSIONS = (("gaussian", "residual-gaussian"), ("student_t", _student_t_per_mode), ("student_t_tied", "student-t"))
ENGINES = ("analytic", "mujoco")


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


def run_engine(engine: str, args) -> dict:
    """The figures of one simulator's pushes, their keys prefixed by its name."""
    from contacthmm import SwitchingModel
    from contacthmm.inference.mass import estimate_mass
    from contacthmm.replicate.grid import FEATURES
    from contacthmm.replicate.run_cell import dataset, fold_split

    data = dataset("push", args.seed, engine)
    # draw r of the spikes of push i: default_rng([spike_seed, r, i])
    spiky = [{t.id: spiked(t, np.random.default_rng([args.spike_seed, r, i]), args.rate, args.low, args.high)
              for i, t in enumerate(data)} for r in range(args.draws)]
    n_spiked = sum(int(np.any(d[t.id].states != t.states, axis=1).sum()) for d in spiky for t in data)
    n_rows = args.draws * sum(len(t.states) for t in data)

    sq = {(e, c): [] for e, _ in EMISSIONS for c in ("clean", "spiky")}
    nus, tied_nus, seconds, n_fits = [], [], {e: 0.0 for e, _ in EMISSIONS}, 0
    for fold in range(args.folds):
        train, test, _ = fold_split("push", 15, fold, args.seed, engine)
        candidates = sorted({t.mass for t in train})
        sets = [("clean", list(train), list(test))] + [("spiky", [d[t.id] for t in train], [d[t.id] for t in test])
                                                       for d in spiky]
        for cond, tr, te in sets:
            n_fits += 1
            for key, kind in EMISSIONS:
                emission = kind if isinstance(kind, str) else kind()
                model = SwitchingModel("starhmm-ee", 3, features=FEATURES["push"], emission=emission, init="spectral",
                                       max_iter=100, random_state=fold)
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="EM stopped at max_iter")
                    model.fit(tr)
                seconds[key] += time.perf_counter() - t0
                est = estimate_mass(model, te, candidates)
                sq[key, cond] += list((est.mass_map - est.mass_true) ** 2)
                if key == "student_t" and cond == "spiky":
                    nus += list(model.emission_.dof_)
                if key == "student_t_tied" and cond == "spiky":
                    tied_nus.append(model.emission_.dof_[0])
                print(f"{engine} fold {fold} {cond:5s} {key:14s} mass RMSE {est.rmse:.3f} kg", file=sys.stderr)

    rmse = {k: float(np.sqrt(np.mean(v))) for k, v in sq.items()}
    figures = {f"mass_rmse_kg_{e}_{c}": round(rmse[e, c], 3) for e, _ in EMISSIONS for c in ("clean", "spiky")}
    for e, _ in EMISSIONS[1:]:
        figures[f"{e}_spiky_over_gaussian_clean"] = round(rmse[e, "spiky"] / rmse["gaussian", "clean"], 2)
    figures["gaussian_spiky_over_gaussian_clean"] = round(rmse["gaussian", "spiky"] / rmse["gaussian", "clean"], 2)
    figures["student_t_dof_min_spiky"] = round(float(np.min(nus)), 2)
    figures["student_t_dof_median_spiky"] = round(float(np.median(nus)), 2)
    figures["student_t_tied_dof_median_spiky"] = round(float(np.median(tied_nus)), 2)
    figures["spiked_row_percent"] = round(100.0 * n_spiked / n_rows, 2)
    figures["folds"] = args.folds
    figures["test_pushes"] = len(sq["gaussian", "clean"])
    figures["spike_draws"] = args.draws
    for key, _ in EMISSIONS:
        figures[f"fit_seconds_{key}_per_fit"] = round(seconds[key] / n_fits, 2)
    return {f"{engine}_{k}": v for k, v in figures.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, default=5, help="folds of the five-fold cross-validation to run (1-5)")
    ap.add_argument("--seed", type=int, default=0, help="the data set's and the split's seed (the replication's)")
    ap.add_argument("--rate", type=float, default=0.02, help="share of state rows carrying a spike")
    ap.add_argument("--low", type=float, default=0.02, help="smallest spike magnitude (m)")
    ap.add_argument("--high", type=float, default=0.05, help="largest spike magnitude (m)")
    ap.add_argument("--spike-seed", type=int, default=2026, help="seed of the spikes")
    ap.add_argument("--draws", type=int, default=3, help="independent draws of the spikes (pooled)")
    ap.add_argument("--engines", default=",".join(ENGINES),
                    help="the simulators of the pushes, comma-separated (analytic, mujoco: the mujoco extra)")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_robust.json")
    args = ap.parse_args(argv)

    figures = {}
    for engine in args.engines.split(","):
        figures.update(run_engine(engine, args))
    rows = [(k, f"{v:g}") for k, v in figures.items()]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    if args.json:
        from _results import write_results

        write_results(__file__, figures, argv)


if __name__ == "__main__":
    main()
