"""The paper's cross-validation splits: sizes, balance, disjointness, shared positions."""

from collections import Counter

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.sim import lift_cv_splits, lift_dataset, push_cv_splits, push_dataset


@pytest.fixture(scope="module")
def push():
    return push_dataset(0)


@pytest.fixture(scope="module")
def lift10():
    return lift_dataset(0, mass10=True)


def _positions(ts):
    return [int(t.meta_value("position_index")) for t in ts]


@pytest.mark.parametrize("n_train", [5, 15, 50, 100])
def test_push_splits(push, n_train):
    folds = push_cv_splits(push, n_train=n_train, seed=1)
    assert len(folds) == 5
    tested = []
    for f, (train, test) in enumerate(folds):
        assert len(test) == 25 and len(train) == n_train
        assert not set(train.ids) & set(test.ids)
        assert Counter(train.masses) == {m: n_train // 5 for m in push.mass_settings()}
        assert Counter(test.masses) == {m: 5 for m in push.mass_settings()}
        # test: positions f, f+5, ..., 10 cm apart, the same for every mass
        for m in push.mass_settings():
            tp = _positions(test.where(mass=m))
            assert tp == [f, f + 5, f + 10, f + 15, f + 20]
            starts = [float(t.meta_value("box_start")) for t in test.where(mass=m)]
            np.testing.assert_allclose(np.diff(starts), 0.10)
        # training: the same start positions across masses, none of the test ones
        per_mass = [sorted(_positions(train.where(mass=m))) for m in push.mass_settings()]
        assert all(p == per_mass[0] for p in per_mass)
        assert not set(per_mass[0]) & set(_positions(test))
        tested += test.ids
    assert sorted(tested) == sorted(push.ids)  # every trajectory is tested exactly once


def test_push_splits_deterministic_and_seeded(push):
    a = push_cv_splits(push, seed=3)
    b = push_cv_splits(push, seed=3)
    c = push_cv_splits(push, seed=4)
    assert [tr.ids for tr, _ in a] == [tr.ids for tr, _ in b]
    assert [tr.ids for tr, _ in a] != [tr.ids for tr, _ in c]


@pytest.mark.parametrize("bad", [0, 7, 105, 2.5])
def test_push_splits_bad_n_train(push, bad):
    with pytest.raises(DataError, match="n_train"):
        push_cv_splits(push, n_train=bad)


def test_push_splits_need_full_grid(push):
    with pytest.raises(DataError, match="position_index"):
        push_cv_splits(push.filter(lambda t: t.id != "push-m1.1-p07"))
    lift = lift_dataset(0)
    with pytest.raises(DataError, match="meta:position_index"):
        push_cv_splits(lift)


@pytest.mark.parametrize("test_mass10", [False, True])
def test_lift_splits(lift10, test_mass10):
    folds = lift_cv_splits(lift10, n_train=15, seed=2, test_mass10=test_mass10)
    assert len(folds) == 4
    heights = []
    for train, test in folds:
        hs = {t.meta_value("height") for t in test}
        assert len(hs) == 1
        heights += hs
        assert len(test) == (20 if test_mass10 else 15)
        assert len(train) == 15
        assert not set(train.ids) & set(test.ids)
        assert all(t.meta_value("mass10") == "0" for t in train)
        assert not hs & {t.meta_value("height") for t in train}
        assert Counter(t.meta_value("mass_index") for t in train) == {str(i): 3 for i in range(5)}
    assert sorted(float(h) for h in heights) == [0.0, 0.035, 0.06, 0.095]


def test_lift_splits_sizes_and_errors(lift10):
    base = lift_dataset(0)
    folds = lift_cv_splits(base, n_train=45)
    assert all(len(tr) == 45 and len(te) == 15 for tr, te in folds)
    with pytest.raises(DataError, match="n_train"):
        lift_cv_splits(base, n_train=50)
    with pytest.raises(DataError, match="n_train"):
        lift_cv_splits(base, n_train=14)
    with pytest.raises(DataError, match="mass10"):
        lift_cv_splits(base, test_mass10=True)
    a = lift_cv_splits(lift10, seed=5)
    b = lift_cv_splits(lift10, seed=5)
    assert [tr.ids for tr, _ in a] == [tr.ids for tr, _ in b]
