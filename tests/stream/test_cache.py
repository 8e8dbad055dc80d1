"""The chunk cache of a streamed fit: the same fit with and without it, entries reused by a later
fit of the same source and design and by no other, its temporary folder removed whatever happens."""

import warnings

import numpy as np
import pytest

from contacthmm.data.npz_format import save_npz
from contacthmm.errors import OutputError
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream import TrajectoryFiles
from contacthmm.stream import cache as chunk_cache
from contacthmm.stream.fit import fit_stream
from tests.stream._data import pushes, split
from tests.stream.test_fit import assert_same_fit, params

EE = dict(model="starhmm-ee", n_modes=3, max_iter=4, tol=1e-10, random_state=4, features="box-hand, desired-hand, mass")
AR = dict(model="arhmm-massindep", n_modes=3, max_iter=4, tol=1e-10, random_state=4)


@pytest.fixture(scope="module")
def data():
    return pushes()


class CountingFiles(TrajectoryFiles):
    """Trajectory files that count the chunks read from disk."""

    reads = 0

    def _read(self, d):
        type(self).reads += 1
        return super()._read(d)


@pytest.fixture()
def files(tmp_path, data):
    folder = tmp_path / "runs"
    folder.mkdir()
    for k, c in enumerate(np.array_split(np.arange(len(data)), 3)):
        save_npz(data[int(c[0]):int(c[-1]) + 1], folder / f"part-{k}.npz")
    CountingFiles.reads = 0
    return folder


@pytest.fixture()
def own_tmp(tmp_path, monkeypatch):
    """tempfile's folder for the test alone, to see what the fit leaves there."""
    import tempfile

    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def fit(source, cache, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_stream(SwitchingModel(**kw), source, cache=cache)


def assert_identical(a, b):
    pa, pb = params(a), params(b)
    for key in pb:
        np.testing.assert_array_equal(pa[key], pb[key], err_msg=key)
    assert a.history_ == b.history_ and a.log_likelihood_ == b.log_likelihood_


@pytest.mark.parametrize("kw", [AR, EE], ids=["arhmm-massindep", "starhmm-ee"])
def test_cache_on_equals_cache_off_equals_in_memory(data, kw, own_tmp):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = SwitchingModel(**kw).fit(data)
    on, off = fit(split(data, 3), None, **kw), fit(split(data, 3), False, **kw)
    assert want.n_iter_ >= 3
    assert_identical(on, off)               # the mapped arrays are the built ones, bit for bit
    assert_same_fit(on, want, data)
    assert list(own_tmp.iterdir()) == []    # the temporary folder is gone


def test_later_passes_map_the_cache_instead_of_reading(files, own_tmp):
    off = fit(CountingFiles(files), False, **EE)
    reads_off, CountingFiles.reads = CountingFiles.reads, 0
    on = fit(CountingFiles(files), "auto", **EE)
    # the pre-pass, the first chunk read once for the design and the pre-pass; the
    # initialisation's sequences, every E-step and Newton pass come from the cache
    assert CountingFiles.reads == 3 < reads_off
    assert_identical(on, off)


def test_a_kept_cache_is_reused_by_a_later_fit(files, tmp_path, monkeypatch):
    keep = tmp_path / "cache"
    first = fit(CountingFiles(files), keep, **AR)
    entries = sorted(p.name for p in keep.iterdir())
    assert len(entries) == 6 and all(e.startswith("chunk-") for e in entries)   # batch + lanes per chunk
    stored = []
    monkeypatch.setattr(chunk_cache.ChunkCache, "store", lambda self, name, arrays: stored.append(name))
    CountingFiles.reads = 0
    again = fit(CountingFiles(files), keep, **AR)
    assert stored == []                                       # every entry found, none built again
    assert CountingFiles.reads == 1                           # the first chunk, for the design: no pre-pass
    assert sorted(p.name for p in keep.iterdir()) == entries
    assert_identical(again, first)


def test_a_changed_design_or_file_is_a_new_entry(files, tmp_path, data):
    keep = tmp_path / "cache"
    fit(CountingFiles(files), keep, **AR)
    before = {p.name for p in keep.iterdir()}
    fit(CountingFiles(files), keep, **dict(AR, emission_inputs=("actions",)))   # other regressors
    after = {p.name for p in keep.iterdir()}
    assert before < after and len(after - before) == 6
    # the same design on a file changed on disk: other digests, the old entries not read
    save_npz(data[:3], files / "part-0.npz")
    names = {p.name for p in keep.iterdir()}
    source = CountingFiles(files)
    model = fit(source, keep, **AR)
    assert len({p.name for p in keep.iterdir()} - names) == 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert_identical(model, fit(CountingFiles(files), False, **AR))


def test_the_temporary_folder_goes_also_when_the_fit_fails(files, own_tmp, monkeypatch):
    import contacthmm.fitting.driver as driver

    seen = []

    def interrupted(problem, *args, **kwargs):
        seen.extend(own_tmp.glob("contacthmm-cache-*/chunk-*"))   # filled by the pre-pass
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, "fit_em", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fit(CountingFiles(files), None, **AR)
    assert len(seen) == 6
    assert list(own_tmp.iterdir()) == []


def test_data_given_in_python_are_not_kept(data, tmp_path):
    keep = tmp_path / "cache"
    fit(split(data, 3), keep, **AR)
    assert keep.is_dir() and list(keep.iterdir()) == []       # the per-fit subfolder is removed


def test_an_unwritable_cache_folder_is_refused_up_front(files, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(OutputError, match="chunk cache's folder"):
        fit(CountingFiles(files), blocker / "cache", **AR)
    assert CountingFiles.reads == 0 or CountingFiles.reads == 1   # at most the first chunk, for the design


def test_not_enough_free_disk_is_refused_up_front(tmp_path):
    with pytest.raises(OutputError, match="more than the"):
        chunk_cache.check_folder(tmp_path, estimate_bytes=10**18)


def test_bytes_per_step_bounds_the_entries(files, tmp_path):
    keep = tmp_path / "cache"
    m = fit(CountingFiles(files), keep, **AR)
    used = sum(f.stat().st_size for f in keep.rglob("*.npy"))
    steps = int(sum(t.n_steps for c in TrajectoryFiles(files) for t in c))
    per_step = chunk_cache.bytes_per_step(m.design_, lanes=True)
    # the per-step arrays are the bulk (headers and per-sequence values aside)
    assert 0.5 * per_step * steps < used < per_step * steps + 12 * 4096


def test_cli_cache_flags(files, tmp_path, capsys):
    from contacthmm.cli.main import main

    out = tmp_path / "model.json"
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    base = ["fit", str(files), "--format", "npz", "--stream", "--model", "arhmm-massindep", "--modes", "2", "--max-iter", "2", "--quiet",
            "--out", str(out)]
    assert main(base + ["--cache-dir", str(blocker / "cache")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("contacthmm fit: error: cannot write") and "chunk cache" in err[0]
    assert not out.exists()
    assert main(base + ["--cache-dir", str(files / "cache")]) == 2
    assert "inside (or holds) the data" in capsys.readouterr().err
    assert main(base + ["--no-cache", "--cache-dir", str(tmp_path / "c")]) == 2
    capsys.readouterr()
    assert main(base + ["--cache-dir", str(tmp_path / "c")]) == 0
    assert out.exists() and len(list((tmp_path / "c").iterdir())) == 6
    assert main(base + ["--no-cache"]) == 0
    assert not (files / "cache").exists()


def test_the_initialisations_sequences_from_the_cache_are_design_batch_of_them(data, tmp_path):
    from contacthmm.data.sample_rate import sample_rate
    from contacthmm.data.trajectory import TrajectorySet
    from contacthmm.models.design import Design

    # one trajectory without times: its steps count for no sample rate
    trajs = TrajectorySet([t.replace(times=None) if k == 4 else t for k, t in enumerate(data)])
    source = split(trajs, 3)
    design = Design.from_trajectories(trajs, features="box-hand, desired-hand, mass")
    store = chunk_cache.open_cache(tmp_path / "c", source)
    sizes = np.array([len(c) for c in source])
    for chosen in (None, np.array([1, 4, 5, 6, 13, 20])):
        got, rate = chunk_cache.cached_sequences(store, source, design, chosen, sizes)
        picked = trajs if chosen is None else TrajectorySet([trajs[int(i)] for i in chosen])
        want = design.batch(picked)
        for key in ("lengths", "targets", "regressors", "features", "mass"):
            np.testing.assert_array_equal(getattr(got, key), getattr(want, key), err_msg=key)
        assert got.ids == want.ids and rate == sample_rate(picked)
    _, rate = chunk_cache.cached_sequences(store, source, design, np.array([4]), sizes)
    assert rate is None
