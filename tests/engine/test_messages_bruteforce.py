"""The engine against brute-force enumeration of every mode path on tiny problems."""

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from contacthmm.engine import (
    DenseTransitions, EntryExitTransitions, forward, log_likelihood, pairwise_marginals, smooth, viterbi,
)


def _random_log_stochastic(rng, shape):
    p = rng.dirichlet(np.ones(shape[-1]), size=shape[:-1])
    return np.log(p)


def _brute(log_pi, log_A_steps, log_lik):
    """Enumerate all paths of one sequence; log_A_steps is (T-1, K, K)."""
    T, K = log_lik.shape
    paths = list(itertools.product(range(K), repeat=T))
    lp = []
    for z in paths:
        v = log_pi[z[0]] + log_lik[0, z[0]]
        for t in range(1, T):
            v += log_A_steps[t - 1, z[t - 1], z[t]] + log_lik[t, z[t]]
        lp.append(v)
    lp = np.array(lp)
    ll = logsumexp(lp)
    w = np.exp(lp - ll)
    gamma = np.zeros((T, K))
    xi = np.zeros((max(T - 1, 0), K, K))
    filt = np.zeros((T, K))
    for z, wz in zip(paths, w):
        for t in range(T):
            gamma[t, z[t]] += wz
        for t in range(T - 1):
            xi[t, z[t], z[t + 1]] += wz
    for t in range(T):
        # filter: marginalise paths of the first t+1 steps only
        sub = {}
        for z in itertools.product(range(K), repeat=t + 1):
            v = log_pi[z[0]] + log_lik[0, z[0]]
            for u in range(1, t + 1):
                v += log_A_steps[u - 1, z[u - 1], z[u]] + log_lik[u, z[u]]
            sub.setdefault(z[-1], []).append(v)
        tot = logsumexp([logsumexp(v) for v in sub.values()])
        for k, v in sub.items():
            filt[t, k] = np.exp(logsumexp(v) - tot)
    best = paths[int(np.argmax(lp))]
    return ll, gamma, xi, filt, np.array(best), lp.max()


def _problem(rng, K, lengths, kind):
    S = len(lengths)
    n_tr = sum(lengths) - S
    log_pi = _random_log_stochastic(rng, (S, K))
    log_lik = rng.normal(scale=2.0, size=(sum(lengths), K))
    if kind == "stationary":
        A = _random_log_stochastic(rng, (K, K))
        trans = DenseTransitions.stationary(A, lengths)
        steps = np.broadcast_to(A, (n_tr, K, K))
    elif kind == "per_sequence":
        As = _random_log_stochastic(rng, (S, K, K))
        trans = DenseTransitions.per_sequence(As, np.arange(S), lengths)
        steps = As[np.repeat(np.arange(S), np.array(lengths) - 1)]
    elif kind == "per_step":
        steps = _random_log_stochastic(rng, (n_tr, K, K))
        trans = DenseTransitions.per_step(steps)
    else:  # entry-exit
        e = rng.uniform(0.05, 0.95, size=(n_tr, K))
        init = np.exp(_random_log_stochastic(rng, (n_tr, K)))
        trans = EntryExitTransitions(np.log(e), np.log(init))
        steps = trans.dense().log_A
    return log_pi, trans, log_lik, steps


@pytest.mark.parametrize("kind", ["stationary", "per_sequence", "per_step", "entry_exit"])
@pytest.mark.parametrize("K", [1, 2, 3])
def test_engine_equals_enumeration(kind, K):
    rng = np.random.default_rng(K * 7 + len(kind))
    lengths = [1, 4, 6, 2]
    log_pi, trans, log_lik, steps = _problem(rng, K, lengths, kind)
    post = smooth(log_pi, trans, log_lik, lengths)
    log_filter, _ = forward(log_pi, trans, log_lik, lengths)
    xi_all = pairwise_marginals(log_pi, trans, log_lik, lengths)
    path, best = viterbi(log_pi, trans, log_lik, lengths)
    off = np.concatenate([[0], np.cumsum(lengths)])
    toff = off - np.arange(len(off))
    for s, T in enumerate(lengths):
        sl = slice(off[s], off[s + 1])
        tsl = slice(toff[s], toff[s + 1])
        ll, gamma, xi, filt, bpath, blp = _brute(log_pi[s], steps[tsl], log_lik[sl])
        np.testing.assert_allclose(post.log_likelihood[s], ll, rtol=1e-10)
        np.testing.assert_allclose(post.gamma[sl], gamma, atol=1e-10)
        np.testing.assert_allclose(np.exp(log_filter[sl]), filt, atol=1e-10)
        np.testing.assert_allclose(xi_all[tsl], xi, atol=1e-10)
        np.testing.assert_allclose(best[s], blp, rtol=1e-10)
        np.testing.assert_array_equal(path[sl], bpath)
    np.testing.assert_allclose(log_likelihood(log_pi, trans, log_lik, lengths), post.log_likelihood)
    if kind == "stationary":
        np.testing.assert_allclose(post.counts[0], xi_all.sum(0), atol=1e-10)


def test_entry_exit_statistics_equal_dense_split():
    """q_term / q_init from the O(K) path equal the split of the dense pairwise marginals:
    a switch i->j means eps=1; a stay i->i is eps=1 with odds e_i init_i : (1 - e_i)."""
    rng = np.random.default_rng(3)
    K, lengths = 3, [5, 6]
    log_pi, trans, log_lik, _ = _problem(rng, K, lengths, "entry_exit")
    post = smooth(log_pi, trans, log_lik, lengths)
    xi = pairwise_marginals(log_pi, trans, log_lik, lengths)
    e, init = np.exp(trans.log_e), np.exp(trans.log_init)
    frac = e * init / (1 - e + e * init)
    diag = np.einsum("tii->ti", xi)
    q_term = xi.sum(2) - diag + diag * frac
    q_init = xi.sum(1) - diag + diag * frac
    np.testing.assert_allclose(post.q_term, q_term, atol=1e-10)
    np.testing.assert_allclose(post.q_init, q_init, atol=1e-10)


def test_no_underflow_on_long_sequence():
    rng = np.random.default_rng(0)
    K, T = 3, 100_000
    A = np.log(np.full((K, K), 0.05) + np.eye(K) * 0.85)
    log_lik = rng.normal(scale=30.0, size=(T, K)) - 200.0
    post = smooth(np.log(np.full((1, K), 1 / K)), DenseTransitions.stationary(A, [T]), log_lik, [T])
    assert np.isfinite(post.log_likelihood).all()
    assert np.all(np.isfinite(post.gamma))
    np.testing.assert_allclose(post.gamma.sum(1), 1.0, atol=1e-9)
    # bounds: the best single path and the sum over all paths
    upper = log_lik.max(1).sum()
    lower = log_lik.max(1).sum() + T * np.log(0.05)
    assert lower <= post.log_likelihood[0] <= upper


def test_impossible_transitions_stay_finite():
    """-inf entries (zero probabilities) are handled without NaN."""
    K = 3
    with np.errstate(divide="ignore"):
        A = np.log(np.array([[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 1.0]]))
        pi = np.log(np.array([[1.0, 0.0, 0.0]]))
    log_lik = np.random.default_rng(1).normal(size=(8, K))
    post = smooth(pi, DenseTransitions.stationary(A, [8]), log_lik, [8])
    assert np.all(np.isfinite(post.gamma))
    path, _ = viterbi(pi, DenseTransitions.stationary(A, [8]), log_lik, [8])
    assert np.all(np.diff(path) >= 0)


@pytest.mark.parametrize("kind", ["dense", "entry_exit"])
def test_scaled_underflow_falls_back_to_log_space(kind):
    """The only reachable mode is 2000 nats less likely than an unreachable one: the scaled
    recursion underflows to 0 and the sequence is recomputed in log space, exactly."""
    K, T = 2, 5
    with np.errstate(divide="ignore"):
        log_pi = np.log(np.array([[1.0, 0.0], [0.5, 0.5]]))
        A = np.log(np.array([[1.0, 0.0], [0.5, 0.5]]))
    log_lik = np.zeros((2 * T, K))
    log_lik[:T, 0] = -2000.0  # sequence 0 must stay in mode 0, whose likelihood is tiny
    log_lik[T:] = np.random.default_rng(0).normal(size=(T, K))
    lengths = [T, T]
    if kind == "dense":
        trans = DenseTransitions.stationary(A, lengths)
        steps = np.broadcast_to(A, (2 * T - 2, K, K))
    else:
        with np.errstate(divide="ignore"):
            trans = EntryExitTransitions(np.log(np.tile([1e-300, 0.5], (2 * T - 2, 1))),
                                         np.log(np.tile([0.5, 0.5], (2 * T - 2, 1))))
        steps = trans.dense().log_A
    post = smooth(log_pi, trans, log_lik, lengths)
    assert np.all(np.isfinite(post.gamma)) and np.all(np.isfinite(post.log_likelihood))
    for s in range(2):
        ll, gamma, *_ = _brute(log_pi[s], steps[s * (T - 1):(s + 1) * (T - 1)], log_lik[s * T:(s + 1) * T])
        np.testing.assert_allclose(post.log_likelihood[s], ll, rtol=1e-12)
        np.testing.assert_allclose(post.gamma[s * T:(s + 1) * T], gamma, atol=1e-10)
    np.testing.assert_allclose(log_likelihood(log_pi, trans, log_lik, lengths), post.log_likelihood)


def test_parallel_and_serial_kernels_agree():
    from contacthmm.engine import kernels_scaled

    rng = np.random.default_rng(5)
    K, lengths = 3, [7, 1, 12, 4]
    log_pi, trans, log_lik, _ = _problem(rng, K, lengths, "per_sequence")
    off = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    args = (log_pi, np.exp(trans.log_A), trans.a_idx, log_lik, off, False, True)
    for a, b in zip(kernels_scaled.dense_smooth(*args), kernels_scaled.dense_smooth_serial(*args)):
        np.testing.assert_array_equal(a, b)
    log_pi, trans, log_lik, _ = _problem(rng, K, lengths, "entry_exit")
    args = (log_pi, trans.log_e, trans.stay(), trans.log_init, log_lik, off, True)
    for a, b in zip(kernels_scaled.ee_smooth(*args), kernels_scaled.ee_smooth_serial(*args)):
        np.testing.assert_array_equal(a, b)


def test_parallel_and_serial_emission_kernels_agree():
    from contacthmm.parts import _residual_kernels as kern

    rng = np.random.default_rng(6)
    T, K, Dy, R = 9000, 3, 2, 3  # several 4096-row chunks
    y, X = rng.normal(size=(T, Dy)), rng.normal(size=(T, R))
    A = rng.normal(size=(K, Dy, R))
    Linv = np.tril(rng.normal(size=(K, Dy, Dy))) + 3 * np.eye(Dy)
    const = rng.normal(size=K)
    np.testing.assert_array_equal(kern.residual_log_likelihoods(y, X, A, Linv, const),
                                  kern.residual_log_likelihoods_serial(y, X, A, Linv, const))
    W, Z = rng.random((T, K)), rng.normal(size=(T, R + Dy))
    np.testing.assert_array_equal(kern.weighted_gram(W, Z), kern.weighted_gram_serial(W, Z))
