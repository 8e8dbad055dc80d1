"""The lane kernel (``kernels_lanes``: LANES sequences side by side in the SIMD lanes) against the
scalar fused kernel, the log-space posterior of ``smooth`` and enumeration; its padding, its
failed-lane fallback, its thread independence, and the fits that use it."""

import numpy as np
import pytest

from contacthmm.engine import DenseTransitions, LaneLayout, em_stats, kernels_lanes
from contacthmm.engine.em_stats import em_statistics
from contacthmm.errors import ModelError

from tests.engine.test_fused_statistics import _assert_close, _emission, _numpy_log_lik, _reference
from tests.engine.test_messages_bruteforce import _brute, _random_log_stochastic

W = kernels_lanes.LANES
FIELDS = ("log_likelihood", "first_gamma", "counts", "gram", "weight")


def _problem(seed, lengths, K=3, Dy=2, R=3, per_sequence=False):
    rng = np.random.default_rng(seed)
    lengths = np.asarray(lengths, dtype=np.int64)
    S, T = len(lengths), int(lengths.sum())
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    X = rng.normal(size=(T, R))
    y = rng.normal(size=(T, Dy)) * 2.0
    log_pi = _random_log_stochastic(rng, (S, K))
    if per_sequence:                       # ARHMM-MassDep: one matrix per mass setting
        trans = DenseTransitions.per_sequence(_random_log_stochastic(rng, (3, K, K)), np.arange(S) % 3, lengths)
    else:
        trans = DenseTransitions.stationary(_random_log_stochastic(rng, (K, K)), lengths)
    return (log_pi, trans, y, X, A, Linv, const, lengths), Sigma


RAGGED = {
    "1": [17],
    "2": [5, 9],
    "W-1": list(range(3, 3 + W - 1)),
    "W": [12] * W,
    "W+1": [7] * W + [30],
    "mixed 1..50": list(np.random.default_rng(0).integers(1, 51, size=37)),
    "one long, many short": [400] + [3, 1, 4, 1, 5, 9, 2, 6, 5, 3, 5, 8, 9, 7],
}


@pytest.mark.parametrize("per_sequence", [False, True])
@pytest.mark.parametrize("case", list(RAGGED))
def test_lane_statistics_equal_the_scalar_kernel_and_the_posterior(case, per_sequence):
    args, Sigma = _problem(len(case), RAGGED[case], per_sequence=per_sequence)
    layout = LaneLayout.build(args[2], args[3], args[-1], force=True)
    assert layout.uses_lanes
    lanes = em_statistics(*args, layout=layout)
    scalar = em_statistics(*args)
    _assert_close(lanes, {f: getattr(scalar, f) for f in FIELDS})
    log_pi, trans, y, X, A, Linv, const, lengths = args
    _assert_close(lanes, _reference(log_pi, trans, y, X, A, Sigma, lengths, None, None))


@pytest.mark.parametrize("K", [1, 2, 4])
def test_lane_statistics_for_other_numbers_of_modes(K):
    args, Sigma = _problem(20 + K, [6, 1, 11, 3, 9, 2, 8, 8, 5, 13], K=K, Dy=1, R=2)
    lanes = em_statistics(*args, layout=LaneLayout.build(args[2], args[3], args[-1], force=True))
    log_pi, trans, y, X, A, Linv, const, lengths = args
    _assert_close(lanes, _reference(log_pi, trans, y, X, A, Sigma, lengths, None, None))


def test_lane_statistics_equal_enumeration():
    rng = np.random.default_rng(3)
    K, Dy, R, lengths = 2, 1, 2, [4, 5, 3]
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    T = sum(lengths)
    X, y = rng.normal(size=(T, R)), rng.normal(size=(T, Dy))
    log_pi = _random_log_stochastic(rng, (3, K))
    log_A = _random_log_stochastic(rng, (K, K))
    stats = em_statistics(log_pi, DenseTransitions.stationary(log_A, lengths), y, X, A, Linv, const, lengths,
                          layout=LaneLayout.build(y, X, lengths, force=True))
    log_lik = _numpy_log_lik(y, X, A, Sigma)
    counts, gram, weight = np.zeros((K, K)), np.zeros((K, R + Dy, R + Dy)), np.zeros(K)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for s in range(3):
        t0, t1 = offsets[s], offsets[s + 1]
        ll, gamma, xi, *_ = _brute(log_pi[s], np.broadcast_to(log_A, (t1 - t0 - 1, K, K)), log_lik[t0:t1])
        np.testing.assert_allclose(stats.log_likelihood[s], ll, rtol=1e-12)
        np.testing.assert_allclose(stats.first_gamma[s], gamma[0], rtol=1e-10)
        counts += xi.sum(0)
        Z = np.hstack([X[t0:t1], y[t0:t1]])
        gram += np.einsum("tk,ti,tj->kij", gamma, Z, Z)
        weight += gamma.sum(0)
    np.testing.assert_allclose(stats.counts[0], counts, rtol=1e-10)
    np.testing.assert_allclose(stats.gram, gram, rtol=1e-10)
    np.testing.assert_allclose(stats.weight, weight, rtol=1e-10)


def test_padding_contributes_exactly_zero():
    """A sequence's own results do not change by a bit when its lane is padded (it shares a block
    with longer sequences) or when the other lanes of its block are empty; the weights add up to
    the number of real steps."""
    (log_pi, trans, y, X, A, Linv, const, lengths), _ = _problem(7, [9, 40, 25, 33, 9, 60, 2, 50])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    together = em_statistics(log_pi, trans, y, X, A, Linv, const, lengths,
                             layout=LaneLayout.build(y, X, lengths, force=True))
    assert together.weight.sum() == pytest.approx(lengths.sum(), rel=1e-13)
    log_A = trans.log_A[0]
    for s in (0, 6):                       # padded by 51 and by 58 steps in the block above
        rows = slice(offsets[s], offsets[s + 1])
        one = [lengths[s]]
        alone = em_statistics(log_pi[s:s + 1], DenseTransitions.stationary(log_A, one), y[rows], X[rows], A, Linv,
                              const, one, layout=LaneLayout.build(y[rows], X[rows], one, force=True))
        assert alone.log_likelihood[0] == together.log_likelihood[s]
        np.testing.assert_array_equal(alone.first_gamma[0], together.first_gamma[s])
    # the counts are per sequence inside the kernel: check them on the kernel's own output
    args = (log_pi, np.exp(trans.log_A), np.zeros(len(lengths), dtype=np.int64), A, Linv, const)
    lay = LaneLayout.build(y, X, lengths, force=True)
    out = kernels_lanes.lanes_em_statistics_serial((0,) * 3, *args, lay.lane_sequence, lay.block_offsets, lay.z,
                                                   lay.lane_length)
    rows = slice(offsets[6], offsets[7])
    lay1 = LaneLayout.build(y[rows], X[rows], [2], force=True)
    out1 = kernels_lanes.lanes_em_statistics_serial((0,) * 3, log_pi[6:7], *args[1:2], np.zeros(1, dtype=np.int64),
                                                    *args[3:], lay1.lane_sequence, lay1.block_offsets, lay1.z,
                                                    lay1.lane_length)
    np.testing.assert_array_equal(out[2][6], out1[2][0])


def test_a_failing_lane_is_recomputed_in_log_space_and_its_neighbours_are_not():
    """Sequence 0 can only be in mode 0, whose density is ~1e-900 there: its lane fails, the
    healthy sequences in the same block do not, and the statistics are the log-space ones."""
    K, Dy, R, T = 2, 1, 1, 6
    A = np.zeros((K, Dy, R))
    Sigma = np.array([[[1e-2]], [[1.0]]])
    Linv = 1.0 / np.sqrt(Sigma)
    const = -np.log(np.sqrt(Sigma[:, 0, 0])) - 0.5 * np.log(2 * np.pi)
    n_seq = W + 1
    lengths = [T] * n_seq
    X = np.ones((n_seq * T, 1))
    y = np.random.default_rng(0).normal(size=(n_seq * T, 1))
    y[:T] = 6.5                            # mode 0: -0.5 * 6.5^2 / 1e-2 ~ -2100 nats per step
    with np.errstate(divide="ignore"):
        log_pi = np.log(np.array([[1.0, 0.0]] + [[0.5, 0.5]] * (n_seq - 1)))
        log_A = np.log([[1.0, 0.0], [0.3, 0.7]])
    lay = LaneLayout.build(y, X, lengths, force=True)
    failed = kernels_lanes.lanes_em_statistics_serial(
        (0, 0), log_pi, np.exp(log_A)[None], np.zeros(n_seq, dtype=np.int64), A, Linv, const, lay.lane_sequence,
        lay.block_offsets, lay.z, lay.lane_length)[-1]
    assert failed.tolist() == [True] + [False] * (n_seq - 1)
    trans = DenseTransitions.stationary(log_A, lengths)
    stats = em_statistics(log_pi, trans, y, X, A, Linv, const, lengths, layout=lay)
    assert np.all(np.isfinite(stats.gram)) and np.all(np.isfinite(stats.log_likelihood))
    _assert_close(stats, _reference(log_pi, trans, y, X, A, Sigma, lengths, None, None))


def test_nan_data_is_a_clear_error_on_the_lanes():
    args, _ = _problem(6, [3, 4, 5])
    y = args[2].copy()
    y[4] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        em_statistics(args[0], args[1], y, *args[3:], layout=LaneLayout.build(y, args[3], args[-1], force=True))


def test_one_and_two_threads_give_the_same_bits():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba was started with a single thread")
    rng = np.random.default_rng(4)
    lengths = rng.integers(1, 60, size=300)
    args, _ = _problem(4, lengths, per_sequence=True)
    log_pi, trans, y, X, A, Linv, const, lengths = args
    lay = LaneLayout.build(y, X, lengths, force=True)
    seq_matrix = np.arange(len(lengths)) % 3
    kargs = ((0,) * 3, log_pi, np.exp(trans.log_A), seq_matrix, A, Linv, const, lay.lane_sequence,
             lay.block_offsets, lay.z, lay.lane_length)
    old = numba.get_num_threads()
    try:
        runs = []
        for n in (1, 2):
            numba.set_num_threads(n)
            runs.append(kernels_lanes.lanes_em_statistics(*kargs))
    finally:
        numba.set_num_threads(old)
    runs.append(kernels_lanes.lanes_em_statistics_serial(*kargs))
    for a, b, c in zip(*runs):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_the_layout_is_used_when_it_pays():
    T = 4 * 2 * W
    y, X = np.zeros((T, 2)), np.ones((T, 1))
    assert not LaneLayout.build(y, X, [T]).uses_lanes                  # one sequence: W - 1 empty lanes
    assert LaneLayout.build(y, X, [4] * (2 * W)).uses_lanes            # no padding at all
    assert not LaneLayout.build(y, X, [4] * (2 * W), force=False).uses_lanes
    lay = LaneLayout.build(y, X, [4] * (2 * W))
    assert lay.z.nbytes == 3 * T * 8 and lay.lane_length.nbytes == lay.lane_sequence.size * 8  # one copy, no padding
    with pytest.raises(ModelError, match="lane layout"):
        args, _ = _problem(8, [4, 4])
        em_statistics(*args, layout=LaneLayout.build(args[2], args[3], [3, 5], force=True))


def _gaussian_data(seed=0, n_seq=24, n_steps=40):
    rng = np.random.default_rng(seed)
    mu = np.array([[0.0, 0.0], [3.0, -1.0], [-2.0, 2.5]])
    seqs = []
    for _ in range(n_seq):
        z = np.repeat(rng.integers(3, size=n_steps // 10), 10)
        seqs.append(mu[z] + 0.5 * rng.standard_normal((n_steps, 2)))
    return seqs


@pytest.fixture
def scalar_only(monkeypatch):
    """Fits in which every layout refuses the lanes (the scalar fused kernel)."""
    build = LaneLayout.build.__func__
    build_gaussian = LaneLayout.build_gaussian.__func__

    def no_lanes(cls, y, X, lengths, force=None):
        return build(cls, y, X, lengths, force=False)

    def no_gaussian_lanes(cls, obs, lengths, shift=None, scale=None, max_abs=np.inf, force=None):
        return build_gaussian(cls, obs, lengths, shift, scale, max_abs, force=False)

    def patch():
        monkeypatch.setattr(em_stats.LaneLayout, "build", classmethod(no_lanes))
        monkeypatch.setattr(em_stats.LaneLayout, "build_gaussian", classmethod(no_gaussian_lanes))

    return patch


@pytest.fixture
def lane_calls(monkeypatch):
    """How many times the lane kernel ran."""
    calls = []
    for name in ("lanes_em_statistics", "lanes_em_statistics_serial"):
        kernel = getattr(kernels_lanes, name)
        monkeypatch.setattr(kernels_lanes, name, lambda *a, _k=kernel: calls.append(1) or _k(*a))
    return calls


def _parameters_of(part):
    return np.concatenate([np.ravel(v) for v in vars(part).values() if isinstance(v, np.ndarray)])


def test_gaussian_hmm_fit_on_the_lanes_equals_the_scalar_fit(scalar_only, lane_calls):
    from contacthmm.lfd.hmm import GaussianHMM

    seqs = _gaussian_data()
    lanes = GaussianHMM(3, max_iter=15, tol=0.0, random_state=0).fit(seqs)
    # every E-step of the fit, and the statistics of the fitted model (log_likelihood_)
    assert len(lane_calls) == len(lanes.history_) + 1
    lanes.em_step(seqs)
    assert len(lane_calls) == len(lanes.history_) + 2
    assert np.all(np.diff(lanes.history_) >= -1e-9 * np.abs(lanes.history_[:-1]))   # EM is monotone
    scalar_only()
    n_lane_calls = len(lane_calls)
    scalar = GaussianHMM(3, max_iter=15, tol=0.0, random_state=0).fit(seqs)
    assert len(lane_calls) == n_lane_calls            # the reference fit is on the scalar kernel
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        np.testing.assert_allclose(getattr(lanes, name), getattr(scalar, name), rtol=1e-8, atol=1e-12, err_msg=name)
    # both reach the fixed point; with tol=0 a fit stops at the first exactly repeated objective,
    # which the kernels' different rounding may meet an iteration apart
    n = min(len(lanes.history_), len(scalar.history_))
    assert n >= 12
    np.testing.assert_allclose(lanes.history_[:n], scalar.history_[:n], rtol=1e-10)


@pytest.mark.parametrize("model", ["arhmm-massindep", "arhmm-massdep"])
def test_arhmm_fit_on_the_lanes_equals_the_scalar_fit(model, scalar_only, lane_calls):
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = push_dataset(0)
    assert len(data) >= W
    lanes = SwitchingModel(model, 3, init="kmeans", random_state=0, max_iter=8, tol=0.0).fit(data)
    # every E-step of the fit, and the statistics of the fitted model (log_likelihood_)
    assert len(lane_calls) == len(lanes.history_) + 1
    hist = np.asarray(lanes.history_)
    assert np.all(np.diff(hist) >= -1e-9 * np.abs(hist[:-1]))
    scalar_only()
    scalar = SwitchingModel(model, 3, init="kmeans", random_state=0, max_iter=8, tol=0.0).fit(data)
    np.testing.assert_allclose(lanes.history_, scalar.history_, rtol=1e-10)
    # 5e-8: Sigma_k holds the ridge prior's lambda A_k A_k^T / n_k, and so a trace of the direction
    # of A_k that these collinear regressors leave to rounding (see below)
    for a, b in zip(lanes.parts_[:2], scalar.parts_[:2]):
        np.testing.assert_allclose(_parameters_of(a), _parameters_of(b), rtol=5e-8, atol=1e-12)
    np.testing.assert_allclose(lanes.emission_.Sigma_, scalar.emission_.Sigma_, rtol=1e-8,
                               atol=1e-8 * np.abs(scalar.emission_.Sigma_).max())
    # the regressors of these pushes are collinear (cond(X^T X) ~ 1e18), so the ridge fixes A_k
    # along one direction only to ~1e-6 under any change of rounding; the regression itself,
    # A_k x_t on the data, is what the two fits must share
    X = lanes.design_.batch(data).regressors
    mean = [np.einsum("kij,tj->kti", m.emission_.A_, X) for m in (lanes, scalar)]
    np.testing.assert_allclose(mean[0], mean[1], rtol=1e-8, atol=1e-8 * np.abs(mean[1]).max())


def test_any_number_of_shares_gives_the_same_bits():
    """The chunks split into 1, 2, 3 or 7 shares (more shares than worker threads queue on the
    pool; more than chunks are capped) give identical statistics."""
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 40, size=200)
    args, _ = _problem(5, lengths)
    log_pi, trans, y, X, A, Linv, const, lengths = args
    lay = LaneLayout.build(y, X, lengths, force=True)
    kargs = ((0,) * 3, log_pi, np.exp(trans.log_A), np.zeros(len(lengths), dtype=np.int64), A, Linv, const,
             lay.lane_sequence, lay.block_offsets, lay.z, lay.lane_length)
    assert -(-lay.lane_sequence.shape[0] // kernels_lanes.BLOCKS_PER_CHUNK) >= 7
    runs = [kernels_lanes._run(*kargs, n) for n in (1, 2, 3, 7)]
    for run in runs[1:]:
        for a, b in zip(runs[0], run):
            np.testing.assert_array_equal(a, b)


def test_a_layout_with_another_number_of_lanes_is_refused():
    args, _ = _problem(9, [4, 5, 6])
    log_pi, trans, y, X, A, Linv, const, lengths = args
    lay = LaneLayout.build(y, X, lengths, force=True)
    with pytest.raises(ModelError, match="lanes per block"):
        kernels_lanes.lanes_em_statistics((0,) * 3, log_pi, np.exp(trans.log_A), np.zeros(3, dtype=np.int64), A, Linv,
                                          const, lay.lane_sequence[:, :4], lay.block_offsets, lay.z, lay.lane_length)
