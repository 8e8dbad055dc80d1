"""Chunk-summed E-step statistics: the same for 1, 3 and 7 chunks, and equal to the whole batch's."""

import warnings

import numpy as np
import pytest

from contacthmm.engine import em_stats, messages
from contacthmm.lfd.hmm import GaussianHMM
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream.statistics import gaussian_hmm_statistics, switching_statistics
from tests.stream._data import CHUNK_COUNTS, pushes, split

RTOL = 1e-12


def close(a, b):
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=0)


def close_gram(a, b):
    # an off-diagonal entry is judged against its natural size sqrt(G_ii G_jj) (Cauchy-Schwarz),
    # which a sum of terms of both signs can fall far below
    d = np.sqrt(np.einsum("kii->ki", b))
    scale = d[:, :, None] * d[:, None, :]
    assert np.all(np.abs(a - b) <= RTOL * scale), np.max(np.abs(a - b) / scale)


@pytest.fixture(scope="module")
def data():
    return pushes()


def fitted(model, data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SwitchingModel(model=model, n_modes=3, max_iter=3, random_state=0, **kw).fit(data)


def whole_batch(m, data):
    """The statistics an in-memory fit's E-step computes on the whole batch (the model's own path)."""
    batch = m.design_.batch(data)
    parts = (m.initial_, m.transitions_, m.emission_)
    layout = None
    if m.model.startswith("arhmm"):
        layout = em_stats.LaneLayout.build(*m.emission_.density_arrays(batch)[:2], batch.lengths)
    return batch, SwitchingModel._e_step(parts, batch, statistics_only=True, layout=layout)


@pytest.mark.parametrize("model", ["arhmm-massindep", "arhmm-massdep"])
def test_arhmm_statistics_do_not_depend_on_the_chunks(data, model):
    m = fitted(model, data)
    _, want = whole_batch(m, data)
    assert isinstance(want, em_stats.EMStatistics)
    parts = (m.initial_, m.transitions_, m.emission_)
    runs = {n: switching_statistics(parts, m.design_, split(data, n)) for n in CHUNK_COUNTS}
    for n, got in runs.items():
        assert got.n_chunks == n
        np.testing.assert_array_equal(got.lengths, want.lengths)
        close(got.log_likelihood, want.log_likelihood)
        close(got.first_gamma, want.first_gamma)
        close(got.counts, want.counts)
        close(got.weight, want.weight)
        close_gram(got.gram, want.gram)
        assert got.total_log_likelihood == pytest.approx(want.total_log_likelihood, rel=RTOL)
    # the same kernel on every sequence whichever chunk holds it (scalar kernel: no lanes to share)
    scalar = [switching_statistics(parts, m.design_, split(data, n), lanes=False) for n in CHUNK_COUNTS]
    for s in scalar[1:]:
        np.testing.assert_array_equal(s.log_likelihood, scalar[0].log_likelihood)
        np.testing.assert_array_equal(s.first_gamma, scalar[0].first_gamma)


def test_massdep_counts_keep_their_slots_when_a_chunk_misses_a_mass(data):
    m = fitted("arhmm-massdep", data)
    heavy_last = type(data)(sorted(data, key=lambda t: t.mass))  # the first chunks see light masses only
    _, want = whole_batch(m, heavy_last)
    got = switching_statistics((m.initial_, m.transitions_, m.emission_), m.design_, split(heavy_last, 7))
    assert got.counts.shape == want.counts.shape == (3, 3, 3)
    close(got.counts, want.counts)


def test_starhmm_ee_statistics_and_per_chunk_weights(data):
    m = fitted("starhmm-ee", data, features="box-hand, desired-hand, mass")
    _, want = whole_batch(m, data)
    assert isinstance(want, em_stats.EEStatistics)
    want = type(want)(**{k: np.copy(v) for k, v in want.__dict__.items()})  # its arrays are reused by the next call
    parts = (m.initial_, m.transitions_, m.emission_)
    for n in CHUNK_COUNTS:
        per_chunk = []

        def keep(i, batch, s, per_chunk=per_chunk):
            per_chunk.append((i, s.lengths.size, s.stay_T.copy(), s.term_T.copy(), s.init_T.copy()))

        got = switching_statistics(parts, m.design_, split(data, n), on_chunk=keep)
        assert [p[0] for p in per_chunk] == list(range(n))
        close(got.log_likelihood, want.log_likelihood)
        close(got.first_gamma, want.first_gamma)
        close(got.weight, want.weight)
        close_gram(got.gram, want.gram)
        assert got.counts is None
        # the per-transition weights, chunk after chunk, are the whole batch's columns
        close(np.hstack([p[2] for p in per_chunk]), want.stay_T)
        close(np.hstack([p[3] for p in per_chunk]), want.term_T)
        trans = np.hstack([p[4][:, :p[4].shape[1] - p[1]] for p in per_chunk])
        first = np.hstack([p[4][:, p[4].shape[1] - p[1]:] for p in per_chunk])
        close(np.hstack([trans, first]), want.init_T)


def test_starhmm_std_falls_back_to_the_posterior(data):
    m = fitted("starhmm-std", data, features="box-hand, desired-hand, mass")
    batch = m.design_.batch(data)
    parts = (m.initial_, m.transitions_, m.emission_)
    want = messages.smooth(m.initial_.log_initial(batch), m.transitions_.log_transitions(batch),
                           m.emission_.log_likelihoods(batch), batch.lengths)
    gammas = []
    got = switching_statistics(parts, m.design_, split(data, 3), on_chunk=lambda i, b, s: gammas.append(s.gamma))
    close(got.log_likelihood, want.log_likelihood)
    close(np.concatenate(gammas), want.gamma)
    close(got.weight, want.gamma.sum(axis=0))
    assert got.gram is None


@pytest.mark.parametrize("n_chunks", CHUNK_COUNTS)
def test_gaussian_hmm_statistics(n_chunks):
    rng = np.random.default_rng(5)
    demos = [np.cumsum(rng.normal(size=(int(n), 3)), axis=0) for n in rng.integers(20, 80, size=40)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hmm = GaussianHMM(n_states=3, max_iter=3, random_state=0).fit(demos)
    from contacthmm.parts.base import Batch

    lengths = np.array([len(d) for d in demos])
    batch = Batch(lengths=lengths, obs=hmm.scaler_.transform(np.concatenate(demos)))
    want = GaussianHMM._e_step(hmm._parts, batch, statistics_only=True,
                               layout=em_stats.LaneLayout.build_gaussian(batch.obs, lengths))
    chunks = [demos[int(c[0]):int(c[-1]) + 1] for c in np.array_split(np.arange(len(demos)), n_chunks)]
    got = gaussian_hmm_statistics(hmm._parts, hmm.scaler_, chunks)
    close(got.log_likelihood, want.log_likelihood)
    close(got.first_gamma, want.first_gamma)
    close(got.counts, want.counts)
    close(got.weight, want.weight)
    close_gram(got.gram, want.gram)
