"""Serial, joblib and Dask runs of a tiny grid give identical results, cell for cell."""

import sys

import pytest

from contacthmm.replicate.grid import GridSpec, RunSettings, build_cells
from contacthmm.replicate.runners import DistributedMissing, run_dask, run_joblib, run_serial

TINY = GridSpec(models=("arhmm-massdep", "starhmm-ee"), push_kappas=(1, 2), push_sizes=(5,), push_kappa=2,
                push_n_train=5, lift_kappas=(1, 2), lift_n_train=5, push_folds=1, lift_folds=1, n_samples=3)
SETTINGS = RunSettings(seed=11, n_samples=3, init="kmeans", max_iter=15)


@pytest.fixture(scope="module")
def cells():
    return build_cells(TINY)


@pytest.fixture(scope="module")
def serial(cells):
    return run_serial(cells, SETTINGS)


def _table(results):
    return {r.key: r.rows for r in results}


def test_tiny_grid_has_every_task_and_experiment(cells, serial):
    assert {c.task for c in cells} == {"push", "lift"}
    assert [r.key for r in serial] == [c.key for c in cells]
    exps = {(row["task"], row["experiment"]) for r in serial for row in r.rows}
    assert exps == {("push", "kappa"), ("push", "n_train"), ("push", "horizon"), ("push", "kappa_no_mass"),
                    ("lift", "kappa"), ("lift", "kappa_mass10")}


def test_serial_is_deterministic_and_order_free(cells, serial):
    part = list(reversed(cells[:5]))
    again = run_serial(part, SETTINGS)
    assert _table(again) == {k: v for k, v in _table(serial).items() if k in {c.key for c in part}}


def test_joblib_equals_serial(cells, serial):
    par = run_joblib(cells, SETTINGS, 2)
    assert [r.key for r in par] == [c.key for c in cells]
    assert _table(par) == _table(serial)


def test_dask_equals_serial(cells, serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        res = run_dask(cells, SETTINGS, cluster.scheduler_address)
    assert [r.key for r in res] == [c.key for c in cells]
    assert _table(res) == _table(serial)


def test_missing_distributed_is_one_clear_error(monkeypatch, cells):
    monkeypatch.setitem(sys.modules, "distributed", None)  # makes `import distributed` fail
    with pytest.raises(DistributedMissing, match=r"pip install 'contacthmm\[distributed\]' \(from a clone of the "
                                                 r"repository: pip install '\.\[distributed\]'\)"):
        run_dask(cells, SETTINGS, "tcp://127.0.0.1:1")
