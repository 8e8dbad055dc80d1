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
from contacthmm.stream.executor import DaskMap, chunk_map, parse_dask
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


def test_dask_segment_equals_the_serial_streamed_segment(client, files, tmp_path):
    from contacthmm.stream.segment import segment_stream

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=3, random_state=0).fit(pushes(n=12))
    outputs = {}
    for name, dask in (("serial", None), ("dask", client)):
        (tmp_path / name).mkdir()
        with segment_stream(model, TrajectoryFiles(files), tmp_path / name / "modes.csv",
                            phases=tmp_path / name / "phases.csv", dask=dask) as got:
            outputs[name] = ((tmp_path / name / "modes.csv").read_bytes(),
                             (tmp_path / name / "phases.csv").read_bytes(), list(got.summary_lines()))
    assert outputs["dask"] == outputs["serial"]           # the workers' rows, written in the chunk order
    assert outputs["serial"][0].count(b"\n") == 1 + sum(t.n_steps for t in pushes(n=12))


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


def test_chunk_map_bounds_the_tasks_out_per_worker(client, files):
    # (a worker killed by an earlier test may still be on its way back)
    n_workers = len(client.scheduler_info()["workers"])
    assert n_workers >= 1
    assert chunk_map(TrajectoryFiles(files), client, in_flight_per_worker=2).max_in_flight == 2 * n_workers
    assert chunk_map(TrajectoryFiles(files), client).max_in_flight is None


def test_dask_spec():
    assert parse_dask("local:3") == ("local", 3)
    assert parse_dask("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    for bad in ("local:0", "local:x", "somewhere"):
        with pytest.raises(ContactHMMError):
            parse_dask(bad)


# -- GaussianHMM, the Student-t, the pre-pass and the initialisation on the workers ------------------
def test_gaussian_hmm_on_dask_equals_the_serial_fit(client, tmp_path):
    from contacthmm.data.demo_format import Demonstration, write_demos
    from contacthmm.lfd.hmm import GaussianHMM
    from contacthmm.stream.fit_gaussian import DemonstrationFiles, fit_stream_hmm

    rng = np.random.default_rng(0)
    paths = []
    for f in range(3):
        demos = []
        for i in range(4):
            t = np.arange(int(rng.integers(20, 40)))
            s = np.column_stack([np.sin(t / 5.0), np.cos(t / 7.0)]) + 0.05 * rng.standard_normal((len(t), 2))
            demos.append(Demonstration(f"d{f}{i}", s, 0.5 * s[:, :1] + 0.01 * rng.standard_normal((len(t), 1)),
                                       ("a", "b"), ("v",)))
        paths.append(write_demos(demos, tmp_path / f"demos-{f}.npz"))
    source = DemonstrationFiles(paths)
    kw = dict(n_states=3, max_iter=4, random_state=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream_hmm(GaussianHMM(**kw), source)
        on_dask = fit_stream_hmm(GaussianHMM(**kw), source, dask=client)
        held = []
        for dask in (None, client):     # a fixed part on the workers too
            m = GaussianHMM(**kw, fixed=("means",))
            m.means_ = serial.means_ + 0.01
            held.append(fit_stream_hmm(m, source, dask=dask))
    assert on_dask.history_ == serial.history_
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        np.testing.assert_array_equal(getattr(on_dask, name), getattr(serial, name), err_msg=name)
    assert on_dask.log_likelihood_ == serial.log_likelihood_
    assert held[1].history_ == held[0].history_
    np.testing.assert_array_equal(held[1].covariances_, held[0].covariances_)
    np.testing.assert_allclose(held[1].means_, serial.means_ + 0.01, rtol=1e-12)
    whole = [d for p in paths for d in source.read(source.descriptors()[paths.index(p)])]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        in_memory = GaussianHMM(**kw).fit(whole)
    assert on_dask.log_likelihood_ == pytest.approx(in_memory.log_likelihood_, rel=1e-8)


def test_student_t_on_dask_equals_the_serial_fit(client, files):
    from contacthmm.parts.emission_student_t import StudentTResidualEmission

    kw = dict(model="arhmm-massindep", n_modes=2, max_iter=1, random_state=0, emission=StudentTResidualEmission())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files))
        on_dask = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client)
    assert on_dask.history_ == serial.history_
    np.testing.assert_array_equal(on_dask.emission_.dof_, serial.emission_.dof_)
    np.testing.assert_array_equal(on_dask.emission_.Sigma_, serial.emission_.Sigma_)


def test_the_pre_pass_runs_on_the_workers(client, files):
    from contacthmm.models.design import Design
    from contacthmm.stream.prepass import FeatureMoments, LayoutCheck, MassSettings, prepass

    source = TrajectoryFiles(files)
    design = Design.from_trajectories(source.read(source.descriptors()[0])[:1], features="box-hand, desired-hand, mass")
    serial = prepass(source, LayoutCheck(), FeatureMoments(design), MassSettings())
    on_dask = prepass(source, LayoutCheck(), FeatureMoments(design), MassSettings(), chunks=DaskMap(source, client))
    assert on_dask[0] == serial[0]
    for a, b in zip(on_dask[1], serial[1]):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(on_dask[2], serial[2])


def _n_trajectories(chunk):
    return len(chunk)


def _first_id(chunk):
    return chunk[0].id


def test_two_maps_on_one_client_get_their_own_results(client, files):
    # the same round and chunk numbers, another fit: never the other map's results
    source = TrajectoryFiles(files)
    first, second = DaskMap(source, client), DaskMap(source, client)
    pending = first(_n_trajectories)
    assert next(pending) == 4                  # the first map's round is still open, its tasks held
    assert list(second(_first_id)) == ["p00", "p04", "p08"]
    assert list(pending) == [4, 4]


def test_the_client_reads_no_chunk(client, files, monkeypatch):
    # reading a chunk in this process fails; the workers (their own TrajectoryFiles class) read them all
    kw = dict(model="starhmm-ee", n_modes=2, max_iter=1, random_state=0, features="box-hand, desired-hand")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files))
        monkeypatch.setattr(TrajectoryFiles, "read", lambda self, d: pytest.fail("the client read a chunk"))
        on_dask = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client)
    assert on_dask.history_ == serial.history_


def test_a_bad_chunk_found_by_the_workers_pre_pass_is_named(client, files, tmp_path):
    for k in range(3):
        (tmp_path / f"part-{k}.npz").write_bytes((files / f"part-{k}.npz").read_bytes())
    save_npz(pushes(n=12)[4:8], tmp_path / "part-3.npz")     # ids already in part-1
    with pytest.raises(DataError, match=r"chunk 3 \(from trajectory 'p04'\): trajectory id 'p04' is already in "
                                         r"chunk 1"):
        fit_stream(SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=1), TrajectoryFiles(tmp_path),
                   dask=client)


def test_the_initialisation_subsample_is_gathered_from_the_workers(client, files, monkeypatch):
    from contacthmm.fitting import initialization

    data = TrajectoryFiles(files)
    bound = sum(t.n_steps for chunk in data for t in chunk) // 3
    monkeypatch.setattr(initialization.init_sequences, "__defaults__", (bound,))
    kw = dict(model="arhmm-massindep", n_modes=2, max_iter=2, random_state=7, init="kmeans")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole = SwitchingModel(**kw).fit([t for chunk in data for t in chunk])
        on_dask = fit_stream(SwitchingModel(**kw), data, dask=client)
    assert len(on_dask.history_) == len(whole.history_)
    np.testing.assert_allclose(on_dask.history_, whole.history_, rtol=1e-8)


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
        assert got.history_ == serial.history_ and got.log_likelihood_ == serial.log_likelihood_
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


# -- worker failures ---------------------------------------------------------------------------
def _e_step_dies_once(marker, chunk, parts, design):
    # the first E-step task to run kills its worker process (a machine lost mid-iteration)
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return chunk_e_step(chunk, parts, design)


def _e_step_always_dies(chunk, parts, design):
    os._exit(1)


def test_a_fit_whose_worker_dies_mid_iteration_equals_the_serial_fit(client, files, tmp_path, monkeypatch):
    import functools

    from contacthmm.stream import fit as stream_fit

    kw = dict(model="arhmm-massindep", n_modes=2, max_iter=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files))
        monkeypatch.setattr(stream_fit, "chunk_e_step", functools.partial(_e_step_dies_once, str(tmp_path / "died")))
        on_dask = fit_stream(SwitchingModel(**kw), TrajectoryFiles(files), dask=client)
    assert (tmp_path / "died").exists()           # a worker did die, and its chunk was run again
    assert on_dask.history_ == serial.history_
    np.testing.assert_array_equal(on_dask.emission_.A_, serial.emission_.A_)


def test_a_chunk_that_kills_every_worker_is_one_error_naming_it(client, files, tmp_path, monkeypatch, capsys):
    from contacthmm.cli.main import main
    from contacthmm.stream import fit as stream_fit

    monkeypatch.setattr(stream_fit, "chunk_e_step", _e_step_always_dies)
    # Dask gives a chunk up after its first death here, not its fourth (the other worker lives on)
    monkeypatch.setattr(client.cluster.scheduler, "allowed_failures", 0)
    out = tmp_path / "model.json"
    rc = main(["fit", str(files), "--format", "npz", "--stream", "--dask", client.scheduler.address, "--model",
               "arhmm-massindep", "--modes", "2", "--max-iter", "2", "--seed", "0", "--quiet", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("contacthmm fit: error: chunk 0 (")
    assert "part-0.npz" in err and "killed every Dask worker" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
