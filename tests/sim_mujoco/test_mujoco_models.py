"""The paper's models on MuJoCo data: lifting masses estimated exactly; the replication end to end."""

import csv

import numpy as np

from contacthmm.inference.mass import estimate_mass
from contacthmm.models.switching import SwitchingModel
from contacthmm.replicate import GridSpec, replicate
from contacthmm.replicate.grid import FEATURES
from contacthmm.sim import lift_cv_splits
from contacthmm.sim.mujoco import lift_dataset


def test_starhmm_ee_on_15_lifts_estimates_the_other_masses_exactly(tmp_path):
    data = lift_dataset(0, cache=tmp_path)  # the 60 standard lifts
    exact = []
    for fold, (train, test) in enumerate(lift_cv_splits(data, n_train=15, seed=0)):
        model = SwitchingModel("starhmm-ee", 2, features=FEATURES["lift"], emission_inputs=("mass", "actions"),
                               random_state=fold).fit(train)
        est = estimate_mass(model, list(test), sorted({t.mass for t in train}))
        exact += list(np.abs(est.mass_map - est.mass_true) <= 1e-9)
    assert len(exact) == 60 and np.mean(exact) >= 0.95


def test_replicate_on_mujoco_writes_the_report_beside_the_analytic(tmp_path):
    spec = GridSpec(tasks=("lift",), models=("arhmm-massdep", "starhmm-ee"), lift_kappas=(2,), lift_folds=1,
                    n_samples=2)
    out = tmp_path / "rep"
    res = replicate(("lift",), out, jobs=2, spec=spec, engine="mujoco", data_cache=tmp_path / "cache")
    assert {p.name for p in res.files} == {"results.csv", "results-analytic.csv", "timings.csv", "fig6_lift.png",
                                           "REPORT.md"}
    assert len(list((tmp_path / "cache" / "mujoco").iterdir())) == 1  # simulated once, loaded by the workers
    report = (out / "REPORT.md").read_text()
    assert "MuJoCo engine" in report and "| claim | paper | analytic | MuJoCo | verdict |" in report

    def rows(name):
        with open(out / name, newline="") as fh:
            return {(r["model"], r["experiment"], r["metric"]): float(r["value"]) for r in csv.DictReader(fh)}

    mj, an = rows("results.csv"), rows("results-analytic.csv")
    assert mj.keys() == an.keys()
    key = ("starhmm-ee", "kappa", "prediction_rmse")
    assert mj[key] != an[key]  # the same cells on different data
    assert mj[("starhmm-ee", "kappa", "mass_exact_fraction")] == 1.0
