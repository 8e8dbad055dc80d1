"""The report's verdicts follow from the numbers (synthetic results with known verdicts)."""

from contacthmm.replicate.report import (
    headline_ee_level, headline_lift_exact, headline_push_mass, headline_shares, headline_std_best,
)


def _row(model, kappa, metric, value, fold, task="push", experiment="kappa", n_train=15):
    return dict(task=task, experiment=experiment, model=model, kappa=kappa, n_train=n_train, fold=fold,
                emission_mass=True, metric=metric, value=value, horizon=None)


def _mass_rows(massdep, ee):
    return ([_row("arhmm-massdep", 3, "mass_rmse", v, f) for f, v in enumerate(massdep)]
            + [_row("starhmm-ee", 3, "mass_rmse", v, f) for f, v in enumerate(ee)])


def test_push_mass_ordering_and_magnitude():
    h = headline_push_mass(_mass_rows([0.45, 0.50, 0.48], [0.30, 0.28, 0.31]), 3, 15)
    assert h.verdict == "agrees, similar magnitude"
    assert "beyond 2 SE" in h.sentence
    h = headline_push_mass(_mass_rows([0.10, 0.12, 0.11], [0.20, 0.22, 0.21]), 3, 15)
    assert h.verdict.startswith("differs")
    h = headline_push_mass(_mass_rows([0.20, 0.21, 0.22], [0.10, 0.11, 0.12]), 3, 15)
    assert h.verdict == "agrees, different magnitude" and "friction_trial_sd" in h.sentence
    assert headline_push_mass([], 3, 15).verdict == "not run"


def test_lift_exactness():
    rows = []
    for m in ("starhmm-std", "starhmm-ee"):
        for k in (2, 3):
            for f in range(4):
                rows += [_row(m, k, "mass_exact_fraction", 1.0, f, task="lift"),
                         _row(m, k, "mass_rmse", 0.0, f, task="lift")]
    assert headline_lift_exact(rows).verdict == "agrees"
    rows[0]["value"] = 14 / 15
    assert headline_lift_exact(rows).verdict == "differs"


def _sweep(model, means, metric="prediction_rmse", spread=0.001):
    return [_row(model, k, metric, m + d, f) for k, m in means.items() for f, d in enumerate((-spread, 0, spread))]


def test_std_best_kappa():
    means = {1: 0.10, 2: 0.06, 3: 0.03, 4: 0.05, 5: 0.07}
    rows = _sweep("starhmm-std", means) + _sweep("starhmm-std", means, "mass_rmse")
    h = headline_std_best(rows)
    assert h.verdict == "agrees" and "as the paper reports" in h.sentence
    # kappa 2 clearly best and more modes keep improving: neither part holds
    means = {1: 0.10, 2: 0.01, 3: 0.05, 4: 0.04, 5: 0.03}
    rows = _sweep("starhmm-std", means) + _sweep("starhmm-std", means, "mass_rmse")
    assert headline_std_best(rows).verdict == "differs"
    # kappa 3 not the lowest but within 2 SE of it (wide spread between folds)
    means = {1: 0.10, 2: 0.06, 3: 0.031, 4: 0.03, 5: 0.07}
    rows = _sweep("starhmm-std", means, spread=0.01) + _sweep("starhmm-std", means, "mass_rmse", spread=0.01)
    h = headline_std_best(rows)
    assert h.verdict == "partly" and "within 2 SE" in h.sentence


def test_ee_level():
    level = {k: 0.05 for k in range(3, 8)}
    rows = _sweep("starhmm-ee", level) + _sweep("starhmm-ee", level, "mass_rmse")
    assert headline_ee_level(rows).verdict == "agrees"
    rising = {k: 0.05 + 0.02 * (k - 3) for k in range(3, 8)}
    rows = _sweep("starhmm-ee", rising) + _sweep("starhmm-ee", level, "mass_rmse")
    assert headline_ee_level(rows).verdict == "partly"


def test_mode_shares_against_85_5_percent():
    def rows_for(top):
        out = []
        for f in range(3):
            shares = [top / 3] * 3 + [(1 - top) / 4] * 4
            out += [_row("starhmm-ee", 7, f"mode_share_rank{r + 1}", s, f) for r, s in enumerate(shares)]
        return out

    assert headline_shares(rows_for(0.86)).verdict == "agrees"
    assert headline_shares(rows_for(0.60)).verdict == "differs"
