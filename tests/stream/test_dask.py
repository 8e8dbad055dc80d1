"""Streamed EM on a Dask LocalCluster of 2 workers that read their chunks themselves: the serial
streamed fit's numbers, and a chunk that cannot be read is one error, never a partial sum."""

import os
import warnings

import numpy as np
import pytest

from contacthmm.data.npz_format import save_npz
from contacthmm.errors import ContactHMMError, DataError
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream import TrajectoryFiles
from contacthmm.stream.executor import DaskMap, parse_dask
from contacthmm.stream.fit import chunk_e_step, fit_stream
from tests.stream._data import pushes

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"NUMBA_NUM_THREADS": "1"}) as cluster, \
            distributed.Client(cluster, set_as_default=False) as c:
        yield c


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("chunks")
    data = pushes(n=12)
    for k, a in enumerate(range(0, 12, 4)):
        save_npz(data[a:a + 4], folder / f"part-{k}.npz")
    return folder


def test_dask_fit_equals_the_serial_streamed_fit(client, files):
    kw = dict(model="starhmm-ee", n_modes=2, max_iter=2, random_state=0, features="box-hand, desired-hand")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files))
        on_dask = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client)
    assert on_dask.history_ == serial.history_          # the same sums in the same order: the same bits
    for a, b in zip(on_dask.parts_, serial.parts_):
        for key, value in vars(b).items():
            if key.endswith("_"):
                np.testing.assert_array_equal(getattr(a, key), value, err_msg=key)
    assert on_dask.log_likelihood_ == serial.log_likelihood_


def test_a_chunk_that_fails_on_a_worker_is_one_error(client, files, tmp_path):
    for k in range(3):
        (tmp_path / f"part-{k}.npz").write_bytes((files / f"part-{k}.npz").read_bytes())
    source = TrajectoryFiles(tmp_path)
    m = SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=1, random_state=0).fit(source.read(
        source.descriptors()[0]))
    chunks = DaskMap(source, client)
    (tmp_path / "part-1.npz").unlink()            # gone after the plan: the worker cannot read it
    got = []
    with pytest.raises(DataError, match="part-1.npz"):
        for stats in chunks(chunk_e_step, m.parts_, m.design_):
            got.append(stats)
    assert len(got) == 1                          # chunk 0 only: nothing is summed past the failure


def _dies_once(chunk, marker, parts, design):
    # the first task to run kills its worker process (as a machine lost mid-iteration)
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return chunk_e_step(chunk, parts, design)


def test_a_worker_lost_mid_iteration_is_retried(client, files, tmp_path):
    source = TrajectoryFiles(files)
    m = SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=1, random_state=0).fit(
        source.read(source.descriptors()[0]))
    want = [chunk_e_step(c, m.parts_, m.design_) for c in source]
    marker = str(tmp_path / "died")
    got = list(DaskMap(source, client)(_dies_once, marker, m.parts_, m.design_))
    assert os.path.exists(marker)                 # a worker did die
    assert len(got) == len(want)
    for g, w in zip(got, want):                   # the lost chunk was run again: every chunk, in order
        np.testing.assert_array_equal(g.log_likelihood, w.log_likelihood)
        np.testing.assert_array_equal(g.gram, w.gram)


def test_dask_spec():
    assert parse_dask("local:3") == ("local", 3)
    assert parse_dask("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    for bad in ("local:0", "local:x", "somewhere"):
        with pytest.raises(ContactHMMError):
            parse_dask(bad)


def _local_caches():
    from contacthmm.stream import cache

    return sorted(cache._LOCAL)


def test_dask_with_the_chunk_cache_equals_the_serial_fit(client, files, tmp_path):
    from contacthmm.stream.cache import open_cache

    kw = dict(model="arhmm-massindep", n_modes=2, max_iter=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), cache=False)
        own = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client)   # each worker its own folder
        shared = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client, cache=tmp_path / "shared")
    for got in (own, shared):
        assert got.history_ == serial.history_ and got.log_likelihood_ == serial.log_likelihood_, ("own" if got is own else "shared", got.history_[:2], serial.history_[:2], own.history_[:2], shared.history_[:2])
        for a, b in zip(got.parts_, serial.parts_):
            for key, value in vars(b).items():
                if key.endswith("_"):
                    np.testing.assert_array_equal(getattr(a, key), value, err_msg=key)
    assert all(v == [] for v in client.run(_local_caches).values())   # the workers' folders are removed
    assert len(list((tmp_path / "shared").iterdir())) == 6            # batch and lanes of 3 chunks, kept
    # every chunk goes to the same worker pass after pass, the chunks spread over the workers
    # (one of them may be a replacement still starting, after the test of a lost worker)
    chunks = DaskMap(TrajectoryFiles(files), client, cache=open_cache(tmp_path / "shared", TrajectoryFiles(files)))
    placement = chunks._workers()
    workers = sorted(client.scheduler_info()["workers"])
    assert chunks._workers() == placement == [workers[i % len(workers)] for i in range(3)]


def _tag(chunk, tag):
    return tag


def test_two_maps_on_one_client_keep_their_own_tasks(client, files):
    # two fits on one client: the second's tasks are never answered by the first's results
    first = DaskMap(TrajectoryFiles(files), client)(_tag, "first")
    assert next(first) == "first"                 # the first map's other tasks are still held
    assert list(DaskMap(TrajectoryFiles(files), client)(_tag, "second")) == ["second"] * 3
    assert list(first) == ["first"] * 2
