"""Streamed Baum-Welch of GaussianHMM equals the in-memory fit (same data, same seed)."""

import warnings

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.fitting import initialization
from contacthmm.lfd.hmm import GaussianHMM
from contacthmm.stream.fit_gaussian import fit_stream_hmm
from tests.stream._data import CHUNK_COUNTS

RTOL = 1e-8


@pytest.fixture(scope="module")
def demos():
    # three regimes of a 2-D walk, switching by a known HMM, in demonstrations of unequal lengths
    hmm = GaussianHMM.from_params(np.array([0.6, 0.3, 0.1]),
                                  np.array([[0.9, 0.08, 0.02], [0.05, 0.9, 0.05], [0.02, 0.08, 0.9]]),
                                  np.array([[0.0, 0.0], [2.0, 1.0], [4.0, -1.0]]),
                                  np.array([np.eye(2) * s for s in (0.2, 0.3, 0.1)]))
    rng = np.random.default_rng(1)
    return [hmm.sample(int(n), random_state=int(rng.integers(1 << 30)))[0] for n in rng.integers(30, 90, size=30)]


def chunked(demos, n):
    return [demos[int(c[0]):int(c[-1]) + 1] for c in np.array_split(np.arange(len(demos)), n)]


def fit_both(demos, n_chunks, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = GaussianHMM(**kw).fit(demos)
        got = fit_stream_hmm(GaussianHMM(**kw), chunked(demos, n_chunks))
    return got, want


def assert_same(got, want):
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        a, b = getattr(got, name), getattr(want, name)
        assert np.linalg.norm(a - b) <= RTOL * np.linalg.norm(b), name
    assert got.log_likelihood_ == pytest.approx(want.log_likelihood_, rel=RTOL)
    np.testing.assert_allclose(got.history_, want.history_, rtol=RTOL)
    np.testing.assert_allclose(got.state_weights_, want.state_weights_, rtol=RTOL)
    np.testing.assert_array_equal(got.scaler_.data_min_, want.scaler_.data_min_)
    np.testing.assert_array_equal(got.scaler_.scale_, want.scaler_.scale_)
    assert (got.n_iter_, got.converged_) == (want.n_iter_, want.converged_)


@pytest.mark.parametrize("n_chunks", CHUNK_COUNTS)
def test_streamed_gaussian_hmm_equals_in_memory(demos, n_chunks):
    got, want = fit_both(demos, n_chunks, n_states=3, max_iter=40, random_state=3)
    assert_same(got, want)


@pytest.mark.parametrize("kw", [{"normalize": False, "covariance_type": "diag"},
                                {"covariance_type": "spherical"}])
def test_covariance_types_and_units_stream_too(demos, kw):
    got, want = fit_both(demos, 3, n_states=3, max_iter=10, random_state=0, **kw)
    assert_same(got, want)


def test_above_the_bound_the_same_subsample(demos, monkeypatch):
    bound = sum(len(d) for d in demos) // 3
    monkeypatch.setattr(initialization.init_sequences, "__defaults__", (bound,))
    got, want = fit_both(demos, 7, n_states=3, max_iter=10, random_state=6)
    assert_same(got, want)


def test_refusals(demos):
    bad = [demos[0].copy()]
    bad[0][3, 1] = np.nan
    with pytest.raises(DataError, match="chunk 1: a demonstration holds NaN"):
        fit_stream_hmm(GaussianHMM(n_states=2), [demos[1:3], bad])


def _given(model, demos):
    """``model`` with values set for every parameter (an in-memory fit on a few demonstrations)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = GaussianHMM(n_states=3, max_iter=3, random_state=9).fit(demos[:6])
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        setattr(model, name, getattr(ref, name))
    return model


@pytest.mark.parametrize("fixed", [("means",), ("covariances",), ("transmat", "startprob"), ("emission",)])
def test_fixed_parameters_stream_as_in_memory(demos, fixed):
    kw = dict(n_states=3, max_iter=8, tol=1e-12, random_state=2, fixed=fixed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = _given(GaussianHMM(**kw), demos).fit(demos)
        got = fit_stream_hmm(_given(GaussianHMM(**kw), demos), chunked(demos, 3))
    assert_same(got, want)
    held = {"emission": ("means", "covariances")}.get(fixed[0], fixed)
    for name in held:   # what was fixed is the value given, in both
        np.testing.assert_allclose(getattr(got, name + "_"), getattr(_given(GaussianHMM(n_states=3), demos),
                                                                     name + "_"), rtol=1e-12)


def test_warm_start_streams_as_in_memory(demos):
    kw = dict(n_states=3, max_iter=6, tol=1e-12, random_state=5, warm_start=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = _given(GaussianHMM(**kw), demos).fit(demos)
        got = fit_stream_hmm(_given(GaussianHMM(**kw), demos), chunked(demos, 7))
        cold = GaussianHMM(**{**kw, "warm_start": False}).fit(demos)
    assert_same(got, want)
    assert len(got.fit_reports_) == 1                      # every parameter started from its value: one run
    assert not np.allclose(got.history_[0], cold.history_[0])   # it did start from them, not from k-means
    # a warm start continues from the fitted model: a second streamed fit starts where the first ended
    ended = got.log_likelihood_
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit_stream_hmm(got, chunked(demos, 3))
    assert got.history_[0] == pytest.approx(ended, rel=1e-10)


def test_set_values_are_overwritten_with_the_in_memory_warning(demos):
    from contacthmm.errors import ParameterResetWarning

    with pytest.warns(ParameterResetWarning, match="means_"):
        fit_stream_hmm(_given(GaussianHMM(n_states=3, max_iter=1, random_state=0), demos), chunked(demos, 2))


def test_demonstration_files_and_chunks_stream_as_in_memory(demos, tmp_path):
    from contacthmm.data.demo_format import Demonstration, write_demos
    from contacthmm.stream.fit_gaussian import DemonstrationChunks, DemonstrationFiles

    paths = []
    for k, chunk in enumerate(chunked(demos, 3)):   # CSV and npz files, each demonstration [input, output]
        files = [Demonstration(f"c{k}d{i}", d[:, :1], d[:, 1:], ("x",), ("v",)) for i, d in enumerate(chunk)]
        paths.append(write_demos(files, tmp_path / f"part-{k}.{'csv' if k % 2 else 'npz'}"))
    kw = dict(n_states=3, max_iter=10, random_state=3)
    got, want = fit_both(demos, 3, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from_files = fit_stream_hmm(GaussianHMM(**kw), DemonstrationFiles(paths))
        from_chunks = fit_stream_hmm(GaussianHMM(**kw), DemonstrationChunks(chunked(demos, 3)))
    assert_same(from_files, want)
    assert from_chunks.history_ == got.history_
    with pytest.raises(DataError, match="no demonstrations"):
        DemonstrationChunks([])
