"""Choosing kappa: folds, the one-SE rule, serial == joblib, criteria equal to their definitions."""

import numpy as np
import pytest

from contacthmm.errors import ContactHMMError
from contacthmm.models.switching import SwitchingModel
from contacthmm.replicate.grid import stable_seed
from contacthmm.selection import make_folds, one_se_choice, select_modes

from tests.models._synthetic import dataset

FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def data():
    return dataset((0.5, 1.0, 1.5), 3, seed=5, n_steps=25)


@pytest.fixture(scope="module")
def serial(data):
    return select_modes(data, "starhmm-ee", [1, 2, 3], features=FEATURES, folds=3, random_state=4, max_iter=25)


def test_one_se_rule_closed_form():
    assert one_se_choice([1, 2, 3, 4], [1.0, 2.0, 2.9, 3.0], [0.1, 0.1, 0.2, 0.05]) == 4
    assert one_se_choice([1, 2, 3, 4], [1.0, 2.0, 2.9, 3.0], [0.1, 0.1, 0.2, 0.2]) == 3
    assert one_se_choice([1, 2, 3, 4], [1.0, 2.0, 2.9, 3.0], [0.1, 0.1, 0.2, 1.5]) == 2
    assert one_se_choice([2, 5], [4.0, 1.0], [0.0, 9.0]) == 2


def test_folds_partition_and_keep_groups_together():
    rng = np.random.default_rng(0)
    groups = [f"g{i % 4}" for i in range(13)]
    folds = make_folds(groups, 3, rng)
    allidx = np.sort(np.concatenate(folds))
    np.testing.assert_array_equal(allidx, np.arange(13))
    for f in folds:
        assert f.size > 0
        for g in {groups[i] for i in f}:
            assert all(groups[i] != g for other in folds if other is not f for i in other)
    with pytest.raises(ContactHMMError, match="at least 5"):
        make_folds(groups, 5, rng)


def test_criteria_are_their_definitions(data, serial):
    res = serial
    assert list(res.kappas) == [1, 2, 3]
    n = sum(t.n_steps for t in data)
    assert res.n_observations == n
    for i, k in enumerate(res.kappas):
        # the full fit is reproducible from its cell seed
        m = SwitchingModel("starhmm-ee", int(k), features=FEATURES, max_iter=25,
                           random_state=stable_seed(4, f"select/starhmm-ee/kappa{k}/full")).fit(data)
        assert res.log_likelihood[i] == pytest.approx(m.score(data), rel=1e-9)
        assert res.n_parameters[i] == m.n_parameters()
        assert res.bic[i] == pytest.approx(m.bic(data), rel=1e-9)
        assert res.aic[i] == pytest.approx(m.aic(data), rel=1e-9)
        assert res.heldout[i] == pytest.approx(res.heldout_folds[i].mean())
        assert res.heldout_se[i] == pytest.approx(res.heldout_folds[i].std(ddof=1) / np.sqrt(3))
    # three true modes: the held-out likelihood rises up to 3 and the rule picks 3
    assert res.heldout[2] > res.heldout[1] > res.heldout[0]
    assert res.chosen == 3
    assert res.bic[2] < res.bic[0]


def test_heldout_fold_is_a_fit_on_the_other_folds(data, serial):
    folds = make_folds([t.id for t in data], 3, np.random.default_rng(stable_seed(4, "select/folds")))
    held = set(folds[1].tolist())
    train = [t for i, t in enumerate(data) if i not in held]
    test = [data[i] for i in sorted(held)]
    m = SwitchingModel("starhmm-ee", 2, features=FEATURES, max_iter=25,
                       random_state=stable_seed(4, "select/starhmm-ee/kappa2/fold1")).fit(train)
    assert serial.heldout_folds[1, 1] == pytest.approx(m.score(test) / sum(t.n_steps for t in test), rel=1e-9)


def test_joblib_equals_serial(data, serial):
    par = select_modes(data, "starhmm-ee", [1, 2, 3], features=FEATURES, folds=3, random_state=4, max_iter=25,
                       n_jobs=2)
    np.testing.assert_array_equal(par.heldout_folds, serial.heldout_folds)
    np.testing.assert_array_equal(par.bic, serial.bic)
    assert par.chosen == serial.chosen


def test_grouped_folds_and_bad_arguments(data):
    res = select_modes(data, "arhmm-massindep", [1, 2], folds=3, groups=None,
                       random_state=0, max_iter=5)
    assert res.heldout_folds.shape == (2, 3)
    grouped = [t.replace(meta={**t.meta, "obj": np.full(len(t), t.id.split("-")[0])}) for t in data]
    res = select_modes(grouped, "arhmm-massindep", [1, 2], folds=3, groups="meta:obj", random_state=0, max_iter=5)
    assert sorted(res.fold_sizes) == [3, 3, 3]  # one mass per fold
    with pytest.raises(ContactHMMError, match="at least 4"):
        select_modes(grouped, "arhmm-massindep", [1], folds=4, groups="meta:obj")
    with pytest.raises(ContactHMMError, match="folds"):
        select_modes(data, "arhmm-massindep", [1], folds=1)
    with pytest.raises(ContactHMMError, match="modes"):
        select_modes(data, "arhmm-massindep", [0, 1])


def test_table_csv_and_plot(serial, tmp_path):
    import csv

    serial.to_csv(tmp_path / "s.csv")
    rows = list(csv.DictReader((tmp_path / "s.csv").open()))
    assert list(rows[0]) == ["kappa", "heldout_loglik_per_step", "heldout_se", "bic", "aic", "seconds"]
    assert [float(r["bic"]) for r in rows] == list(serial.bic)
    fig = serial.plot()
    left, right = fig.axes
    eb = left.containers[0]
    x, y = eb.lines[0].get_data()
    np.testing.assert_array_equal(x, serial.kappas)
    np.testing.assert_array_equal(y, serial.heldout)
    # the error bar of each kappa spans mean +- SE
    seg = eb.lines[2][0].get_segments()
    np.testing.assert_allclose([s[1, 1] - s[0, 1] for s in seg], 2 * serial.heldout_se)
    assert [ln.get_label() for ln in right.lines] == ["BIC", "AIC"]
    np.testing.assert_array_equal(right.lines[0].get_ydata(), serial.bic)
    assert any(ln.get_xdata()[0] == serial.chosen for ln in left.lines if ln.get_linestyle() == ":")


def test_dask_equals_serial(data):
    distributed = pytest.importorskip("distributed")
    kw = dict(folds=3, random_state=1, max_iter=5)
    serial = select_modes(data, "arhmm-massindep", [1, 2], **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as c:
        par = select_modes(data, "arhmm-massindep", [1, 2], scheduler=c.scheduler_address, **kw)
    np.testing.assert_array_equal(par.heldout_folds, serial.heldout_folds)
    np.testing.assert_array_equal(par.aic, serial.aic)


# --- choosing by the task's error: held-out mass and prediction RMSE ----------------------------------------------

def test_heldout_errors_are_their_definitions(data):
    """Each fold's mass and prediction RMSE are estimate_mass / predict on a fit of the other folds."""
    from contacthmm.inference.mass import estimate_mass
    from contacthmm.inference.prediction import predict, prediction_rmse

    res = select_modes(data, "starhmm-ee", [2, 3], features=FEATURES, folds=3, random_state=4, max_iter=25,
                       criterion="mass-rmse", report=["prediction-rmse"], n_samples=4)
    folds = make_folds([t.id for t in data], 3, np.random.default_rng(stable_seed(4, "select/folds")))
    held = set(folds[2].tolist())
    train = [t for i, t in enumerate(data) if i not in held]
    test = [data[i] for i in sorted(held)]
    m = SwitchingModel("starhmm-ee", 3, features=FEATURES, max_iter=25,
                       random_state=stable_seed(4, "select/starhmm-ee/kappa3/fold2")).fit(train)
    mean, se, per_fold = res.heldout_errors["mass-rmse"]
    assert per_fold[1, 2] == estimate_mass(m, test, sorted({t.mass for t in train})).rmse
    preds = predict(m, test, 4, random_state=stable_seed(4, "select/starhmm-ee/kappa3/fold2/predict"))
    assert res.heldout_errors["prediction-rmse"][2][1, 2] == prediction_rmse(preds, test)
    for name in ("mass-rmse", "prediction-rmse"):
        mean, se, per_fold = res.heldout_errors[name]
        np.testing.assert_allclose(mean, per_fold.mean(axis=1))
        np.testing.assert_allclose(se, per_fold.std(axis=1, ddof=1) / np.sqrt(3))
    # the likelihood columns do not depend on which errors are computed
    plain = select_modes(data, "starhmm-ee", [2, 3], features=FEATURES, folds=3, random_state=4, max_iter=25)
    np.testing.assert_array_equal(plain.heldout_folds, res.heldout_folds)
    assert plain.heldout_errors == {}


def test_rmse_rules_closed_form():
    from contacthmm.selection import SelectionResult, choose_kappa

    ks = np.array([1, 2, 3, 4])
    folds = np.array([[0.9, 1.1], [0.5, 0.7], [0.3, 0.5], [0.2, 0.5]])  # means 1.0, 0.6, 0.4, 0.35
    mean, se = folds.mean(axis=1), folds.std(axis=1, ddof=1) / np.sqrt(2)  # se of kappa 4: 0.15
    res = SelectionResult(kappas=ks, heldout=np.array([1.0, 2.0, 3.0, 2.5]), heldout_se=np.full(4, 0.1),
                          heldout_folds=np.zeros((4, 2)), bic=np.array([5.0, 3.0, 4.0, 6.0]),
                          aic=np.array([5.0, 4.0, 1.0, 2.0]), seconds=np.zeros(4), log_likelihood=np.zeros(4),
                          n_parameters=np.ones(4, int), n_observations=10, chosen=0,
                          heldout_errors={"mass-rmse": (mean, se, folds)})
    assert choose_kappa(res, "mass-rmse") == 3      # 0.4 <= 0.35 + 0.15; 0.6 is not
    assert choose_kappa(res, "loglik") == 3
    assert choose_kappa(res, "bic") == 2 and choose_kappa(res, "aic") == 3
    with pytest.raises(ContactHMMError, match="prediction-rmse was not computed"):
        choose_kappa(res, "prediction-rmse")
    # a mean equal to best + SE in exact arithmetic is within it, whatever the rounding of the sums
    a = np.sqrt(0.25 / 5)
    tied = np.array([[a, a, 0.0], [0.0, 0.0, a]])
    assert one_se_choice([3, 7], -tied.mean(axis=1), tied.std(axis=1, ddof=1) / np.sqrt(3)) == 3


def test_edge_warning(data):
    from contacthmm.selection import KappaAtEdgeWarning, edge_message

    assert edge_message([1, 2, 3], 2, "loglik") is None
    assert edge_message([1, 2, 3], 1, "loglik") is None            # one mode: nothing below it
    assert edge_message([4], 4, "loglik") is None                 # a single kappa is no range
    assert "smallest kappa tried (2-4)" in edge_message([2, 3, 4], 2, "bic")
    top = edge_message([1, 2, 3], 3, "loglik")
    assert "largest kappa tried (1-3)" in top and "widen the range (e.g. kappas 1-5)" in top and "mass-rmse" in top
    assert "fit the noise" not in edge_message([1, 2, 3], 3, "mass-rmse")
    with pytest.warns(KappaAtEdgeWarning, match="largest kappa tried"):
        res = select_modes(data, "arhmm-massindep", [1, 2], folds=3, random_state=0, max_iter=5, criterion="bic")
    assert res.chosen == 2


def test_criterion_arguments_are_checked(data):
    with pytest.raises(ContactHMMError, match="criterion must be one of"):
        select_modes(data, "arhmm-massindep", [1], folds=2, criterion="likelihood")
    with pytest.raises(ContactHMMError, match="report takes"):
        select_modes(data, "arhmm-massindep", [1], folds=2, report=["bic"])
    with pytest.raises(ContactHMMError, match="masses must be distinct"):
        select_modes(data, "arhmm-massindep", [1], folds=2, criterion="mass-rmse", masses=[0.5, 0.5])
    no_mass = [t.replace(mass=None) for t in data]
    with pytest.raises(ContactHMMError, match="needs the true mass of every trajectory"):
        select_modes(no_mass, "arhmm-massindep", [1], folds=2, criterion="mass-rmse")


@pytest.fixture(scope="module")
def pushes():
    """The paper's setting on a smaller scale: 15 simulated pushes (5 masses x 3 start positions),
    3 folds, so that every fit learns from 10 pushes (the paper: 15)."""
    import warnings

    from contacthmm.sim import push_dataset

    data = push_dataset(seed=0, positions=(0.05, 0.25, 0.45))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the edge warning of loglik and a max_iter stop are expected here
        return select_modes(data, "starhmm-ee", [1, 2, 3, 5, 7], features=FEATURES, folds=3, random_state=0,
                            max_iter=50, criterion="mass-rmse", report=["prediction-rmse"])


def test_task_errors_choose_three_modes_on_the_pushes(pushes):
    """Three physical phases (approach, load, slide): the task's errors choose 3 modes, while the
    held-out likelihood and BIC/AIC keep improving with modes that fit the noise."""
    from contacthmm.selection import choose_kappa

    picks = {c: choose_kappa(pushes, c) for c in ("loglik", "bic", "aic", "mass-rmse", "prediction-rmse")}
    assert picks["mass-rmse"] == 3 and pushes.chosen == 3
    assert picks["prediction-rmse"] == 3
    assert picks["bic"] == 7 and picks["aic"] == 7          # the largest offered
    assert picks["loglik"] > 3
    assert np.all(np.diff(pushes.heldout) > 0)              # rising all the way to kappa 7
    pred = pushes.heldout_errors["prediction-rmse"][0]
    assert np.argmin(pred) == 2                             # the lowest prediction error at kappa 3
    mass = pushes.heldout_errors["mass-rmse"][0]
    assert mass[2] < 0.5 * mass[1]                          # the third mode halves the mass error


def test_rmse_columns_csv_and_plot(pushes, tmp_path):
    import csv

    pushes.to_csv(tmp_path / "s.csv")
    rows = list(csv.DictReader((tmp_path / "s.csv").open()))
    assert list(rows[0]) == ["kappa", "heldout_loglik_per_step", "heldout_se", "bic", "aic", "seconds",
                             "heldout_mass_rmse", "heldout_mass_rmse_se", "heldout_prediction_rmse",
                             "heldout_prediction_rmse_se"]
    mean, se, per_fold = pushes.heldout_errors["mass-rmse"]
    assert [float(r["heldout_mass_rmse"]) for r in rows] == list(mean)
    assert [float(r["heldout_mass_rmse_se"]) for r in rows] == list(se)
    pushes.folds_to_csv(tmp_path / "f.csv")
    frows = list(csv.DictReader((tmp_path / "f.csv").open()))
    assert len(frows) == 5 * 3
    assert [float(r["heldout_prediction_rmse"]) for r in frows] == pushes.heldout_errors["prediction-rmse"][2].ravel().tolist()
    fig = pushes.plot()
    assert len(fig.axes) == 4
    mass_ax = fig.axes[2]
    np.testing.assert_array_equal(mass_ax.containers[0].lines[0].get_ydata(), mean)
    # the chosen kappa is marked on the axes of the criterion
    chosen = [ln for ax in fig.axes for ln in ax.lines if ln.get_linestyle() == ":"]
    assert len(chosen) == 1 and chosen[0] in mass_ax.lines and chosen[0].get_xdata()[0] == 3


def test_task_errors_do_not_depend_on_the_workers(data):
    kw = dict(folds=3, random_state=2, max_iter=5, criterion="prediction-rmse", report=["mass-rmse"], n_samples=3)
    serial = select_modes(data, "arhmm-massindep", [1, 2], **kw)
    par = select_modes(data, "arhmm-massindep", [1, 2], n_jobs=2, **kw)
    for name in ("mass-rmse", "prediction-rmse"):
        np.testing.assert_array_equal(par.heldout_errors[name][2], serial.heldout_errors[name][2])
    assert par.chosen == serial.chosen


def test_a_numpy_random_state_gives_the_run_seed_drawn_from_it(data):
    """scikit-learn's convention: a RandomState is accepted, and stands for the seed drawn from it."""
    from contacthmm.random_state import SEED_MAX

    seed = int(np.random.default_rng(np.random.RandomState(9).randint(0, SEED_MAX, dtype=np.int64)).integers(SEED_MAX))
    by_state = select_modes(data, "arhmm-massindep", [1, 2], folds=3, random_state=np.random.RandomState(9), max_iter=5)
    by_seed = select_modes(data, "arhmm-massindep", [1, 2], folds=3, random_state=seed, max_iter=5)
    np.testing.assert_array_equal(by_state.heldout_folds, by_seed.heldout_folds)
    with pytest.raises(ContactHMMError, match="random_state"):
        select_modes(data, "arhmm-massindep", [1], folds=3, random_state=np.random.default_rng(0))
