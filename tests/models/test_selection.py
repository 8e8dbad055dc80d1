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


def test_a_numpy_random_state_gives_the_run_seed_drawn_from_it(data):
    """scikit-learn's convention: a RandomState is accepted, and stands for the seed drawn from it."""
    from contacthmm.random_state import SEED_MAX

    seed = int(np.random.default_rng(np.random.RandomState(9).randint(0, SEED_MAX, dtype=np.int64)).integers(SEED_MAX))
    by_state = select_modes(data, "arhmm-massindep", [1, 2], folds=3, random_state=np.random.RandomState(9), max_iter=5)
    by_seed = select_modes(data, "arhmm-massindep", [1, 2], folds=3, random_state=seed, max_iter=5)
    np.testing.assert_array_equal(by_state.heldout_folds, by_seed.heldout_folds)
    with pytest.raises(ContactHMMError, match="random_state"):
        select_modes(data, "arhmm-massindep", [1], folds=3, random_state=np.random.default_rng(0))
