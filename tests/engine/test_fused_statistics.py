"""The fused EM kernel (densities + scaled forward-backward + sufficient statistics in one pass)
against the posterior of ``smooth`` with densities from numpy, and against enumeration."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from contacthmm.engine import DenseTransitions, smooth
from contacthmm.engine import kernels_fused
from contacthmm.engine.em_stats import em_statistics

from tests.engine.test_messages_bruteforce import _brute, _random_log_stochastic


def _emission(rng, K, Dy, R):
    A = rng.normal(size=(K, Dy, R))
    M = rng.normal(size=(K, Dy, Dy))
    Sigma = M @ M.transpose(0, 2, 1) + 0.5 * np.eye(Dy)
    L = np.linalg.cholesky(Sigma)
    const = -np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1) - 0.5 * Dy * np.log(2 * np.pi)
    return A, Sigma, np.linalg.inv(L), const


def _numpy_log_lik(y, X, A, Sigma):
    return np.column_stack([multivariate_normal(np.zeros(y.shape[1]), Sigma[k]).logpdf(y - X @ A[k].T).reshape(len(y))
                            for k in range(len(A))])


def _reference(log_pi, trans, y, X, A, Sigma, lengths, slot_of_sequence, n_slots):
    """Statistics from smooth()'s per-step posterior, summed in numpy."""
    post = smooth(log_pi, trans, _numpy_log_lik(y, X, A, Sigma), lengths)
    Z = np.hstack([X, y])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return dict(log_likelihood=post.log_likelihood, first_gamma=post.gamma[offsets[:-1]], counts=post.counts,
                gram=np.einsum("tk,ti,tj->kij", post.gamma, Z, Z), weight=post.gamma.sum(0))


def _assert_close(stats, ref, rtol=1e-10):
    for name, value in ref.items():
        got = getattr(stats, name)
        np.testing.assert_allclose(got, value, rtol=rtol, atol=rtol * np.abs(value).max(), err_msg=name)


@pytest.mark.parametrize("kind", ["stationary", "per_sequence"])
@pytest.mark.parametrize("K", [1, 2, 3])
def test_fused_statistics_equal_the_posterior_statistics(kind, K):
    rng = np.random.default_rng(10 * K + (kind == "stationary"))
    lengths = [7, 1, 12, 3, 40]
    S, T, Dy, R = len(lengths), sum(lengths), 2, 3
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    X = rng.normal(size=(T, R))
    y = rng.normal(size=(T, Dy)) * 2.0
    log_pi = _random_log_stochastic(rng, (S, K))
    if kind == "stationary":
        trans = DenseTransitions.stationary(_random_log_stochastic(rng, (K, K)), lengths)
    else:
        trans = DenseTransitions.per_sequence(_random_log_stochastic(rng, (2, K, K)), np.arange(S) % 2, lengths)
    stats = em_statistics(log_pi, trans, y, X, A, Linv, const, lengths)
    _assert_close(stats, _reference(log_pi, trans, y, X, A, Sigma, lengths, None, None))


def test_fused_statistics_equal_enumeration():
    rng = np.random.default_rng(3)
    K, Dy, R, lengths = 2, 1, 2, [4, 5]
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    T = sum(lengths)
    X, y = rng.normal(size=(T, R)), rng.normal(size=(T, Dy))
    log_pi = _random_log_stochastic(rng, (2, K))
    log_A = _random_log_stochastic(rng, (K, K))
    stats = em_statistics(log_pi, DenseTransitions.stationary(log_A, lengths), y, X, A, Linv, const, lengths)
    log_lik = _numpy_log_lik(y, X, A, Sigma)
    counts, gram = np.zeros((K, K)), np.zeros((K, R + Dy, R + Dy))
    for s, (t0, t1) in enumerate([(0, 4), (4, 9)]):
        ll, gamma, xi, *_ = _brute(log_pi[s], np.broadcast_to(log_A, (t1 - t0 - 1, K, K)), log_lik[t0:t1])
        np.testing.assert_allclose(stats.log_likelihood[s], ll, rtol=1e-12)
        np.testing.assert_allclose(stats.first_gamma[s], gamma[0], rtol=1e-10)
        counts += xi.sum(0)
        Z = np.hstack([X[t0:t1], y[t0:t1]])
        gram += np.einsum("tk,ti,tj->kij", gamma, Z, Z)
    np.testing.assert_allclose(stats.counts[0], counts, rtol=1e-10)
    np.testing.assert_allclose(stats.gram, gram, rtol=1e-10)


def test_underflowing_sequence_is_recomputed_in_log_space():
    """Sequence 0 can only be in mode 0, whose density is ~1e-900 there: the scaled recursion
    underflows, the sequence is flagged and its statistics come from the log-space kernels."""
    T = 6
    A = np.array([[[0.0]], [[0.0]]])
    Sigma = np.array([[[1e-2]], [[1.0]]])
    L = np.sqrt(Sigma)
    Linv = 1.0 / L
    const = -np.log(L[:, 0, 0]) - 0.5 * np.log(2 * np.pi)
    X = np.ones((2 * T, 1))
    y = np.random.default_rng(0).normal(size=(2 * T, 1))
    y[:T] = 6.5                               # mode 0: -0.5 * 6.5^2 / 1e-2 ~ -2100 nats per step
    with np.errstate(divide="ignore"):
        log_pi = np.log([[1.0, 0.0], [0.5, 0.5]])
        log_A = np.log([[1.0, 0.0], [0.3, 0.7]])
    lengths = [T, T]
    args = (log_pi, np.exp(log_A)[None], np.zeros(2, dtype=np.int64), y, X, A, Linv, const,
            np.array([0, T, 2 * T]))
    assert kernels_fused.fused_em_statistics_serial(*args)[-1].tolist() == [True, False]
    trans = DenseTransitions.stationary(log_A, lengths)
    stats = em_statistics(log_pi, trans, y, X, A, Linv, const, lengths)
    assert np.all(np.isfinite(stats.gram)) and np.all(np.isfinite(stats.log_likelihood))
    _assert_close(stats, _reference(log_pi, trans, y, X, A, Sigma, lengths, None, None))


def test_parallel_and_serial_fused_kernels_are_bit_identical():
    rng = np.random.default_rng(4)
    K, Dy, R = 3, 2, 3
    lengths = rng.integers(1, 60, size=300)
    T = int(lengths.sum())
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    args = (_random_log_stochastic(rng, (len(lengths), K)), np.exp(_random_log_stochastic(rng, (2, K, K))),
            rng.integers(2, size=len(lengths)), rng.normal(size=(T, Dy)), rng.normal(size=(T, R)), A, Linv, const,
            np.concatenate([[0], np.cumsum(lengths)]))
    for a, b in zip(kernels_fused.fused_em_statistics(*args), kernels_fused.fused_em_statistics_serial(*args)):
        np.testing.assert_array_equal(a, b)


def test_per_step_transitions_are_not_fused():
    rng = np.random.default_rng(5)
    lengths = [3, 4]
    A, Sigma, Linv, const = _emission(rng, 2, 1, 1)
    trans = DenseTransitions.per_step(_random_log_stochastic(rng, (5, 2, 2)))
    assert em_statistics(np.log(np.full((2, 2), 0.5)), trans, np.zeros((7, 1)), np.ones((7, 1)), A, Linv, const,
                         lengths) is None


def test_nan_data_is_a_clear_error():
    from contacthmm.errors import ModelError

    rng = np.random.default_rng(6)
    A, Sigma, Linv, const = _emission(rng, 2, 1, 1)
    y = rng.normal(size=(7, 1))
    y[4] = np.nan
    trans = DenseTransitions.stationary(np.log(np.full((2, 2), 0.5)), [3, 4])
    with pytest.raises(ModelError, match="NaN"):
        em_statistics(np.log(np.full((2, 2), 0.5)), trans, y, np.ones((7, 1)), A, Linv, const, [3, 4])
