"""STARHMM-STD and STARHMM-EE parts + the engine against brute-force enumeration of all paths.

The brute force evaluates the seed's equations (Section III-C) directly from the parameters,
independently of the parts' code: softmax rows theta_ij . phi_t+1 for STD; for EE every joint
path of modes *and* termination variables, with p(eps=1 | i) = (1 + exp(theta_i . phi))^-1.
"""

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from contacthmm.engine import messages
from contacthmm.parts.base import Batch
from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions
from contacthmm.parts.transitions_softmax import SoftmaxInitial, SoftmaxTransitions

LENGTHS = [1, 4, 6, 3]


def _batch(rng, F):
    n = sum(LENGTHS)
    feats = rng.normal(size=(n, F)) * [3.0, 0.2][:F] + [1.0, -0.5][:F]
    return Batch(lengths=np.array(LENGTHS), features=feats)


def _phi(part, x):
    return np.append((x - part.feature_mean_) / part.feature_scale_, 1.0)


def _softmax(v):
    v = np.exp(v - v.max())
    return v / v.sum()


def _std_model(rng, K, F):
    batch = _batch(rng, F)
    labels = rng.integers(K, size=sum(LENGTHS))
    init, trans = SoftmaxInitial(K, F), SoftmaxTransitions(K, F)
    init.initialize(batch, labels)
    trans.initialize(batch, labels)
    init.theta_ = rng.normal(scale=1.5, size=init.theta_.shape)
    trans.theta_ = rng.normal(scale=1.5, size=trans.theta_.shape)
    return batch, init, trans


def _ee_model(rng, K, F):
    batch = _batch(rng, F)
    labels = rng.integers(K, size=sum(LENGTHS))
    trans = EntryExitTransitions(K, F)
    init = EntryExitInitial(trans)
    init.initialize(batch, labels)
    trans.initialize(batch, labels)
    trans.theta_term_ = rng.normal(scale=1.5, size=trans.theta_term_.shape)
    trans.theta_init_ = rng.normal(scale=1.5, size=trans.theta_init_.shape)
    return batch, init, trans


def _enumerate_std(init, trans, x, log_lik):
    """All mode paths of one sequence under STARHMM-STD; x (T, F) raw features."""
    T, K = log_lik.shape
    p1 = _softmax(init.theta_ @ _phi(init, x[0]))
    A = [np.array([_softmax(trans.theta_[i] @ _phi(trans, x[t + 1])) for i in range(K)]) for t in range(T - 1)]
    paths, lp = [], []
    for z in itertools.product(range(K), repeat=T):
        v = np.log(p1[z[0]]) + log_lik[0, z[0]]
        for t in range(1, T):
            v += np.log(A[t - 1][z[t - 1], z[t]]) + log_lik[t, z[t]]
        paths.append(z)
        lp.append(v)
    return _summaries(paths, np.array(lp), T, K) + (None, None)


def _enumerate_ee(trans, x, log_lik):
    """All joint (mode, termination) paths of one sequence under STARHMM-EE."""
    T, K = log_lik.shape
    init_at = [_softmax(trans.theta_init_ @ _phi(trans, x[t])) for t in range(T)]
    # the seed's sign convention: p(eps = 1 | i, phi) = 1 / (1 + exp(theta_i . phi))
    e_at = [np.array([1.0 / (1.0 + np.exp(trans.theta_term_[i] @ _phi(trans, x[t]))) for i in range(K)])
            for t in range(T)]
    rho_lp = {}
    q_term = np.zeros((T - 1, K))
    q_init = np.zeros((T - 1, K))
    joint = []
    for z in itertools.product(range(K), repeat=T):
        for eps in itertools.product((0, 1), repeat=T - 1):
            v = np.log(init_at[0][z[0]]) + log_lik[0, z[0]]
            ok = True
            for t in range(1, T):
                e = e_at[t][z[t - 1]]
                if eps[t - 1] == 0:
                    if z[t] != z[t - 1]:
                        ok = False
                        break
                    v += np.log(1.0 - e)
                else:
                    v += np.log(e) + np.log(init_at[t][z[t]])
                v += log_lik[t, z[t]]
            if ok:
                joint.append((z, eps, v))
                rho_lp.setdefault(z, []).append(v)
    ll = logsumexp([v for _, _, v in joint])
    for z, eps, v in joint:
        w = np.exp(v - ll)
        for t in range(T - 1):
            if eps[t]:
                q_term[t, z[t]] += w
                q_init[t, z[t + 1]] += w
    paths = list(rho_lp)
    lp = np.array([logsumexp(rho_lp[z]) for z in paths])
    return _summaries(paths, lp, T, K) + (q_term, q_init)


def _summaries(paths, lp, T, K):
    ll = logsumexp(lp)
    w = np.exp(lp - ll)
    gamma = np.zeros((T, K))
    xi = np.zeros((T - 1, K, K))
    for z, wz in zip(paths, w):
        gamma[np.arange(T), z] += wz
        for t in range(T - 1):
            xi[t, z[t], z[t + 1]] += wz
    best = int(np.argmax(lp))
    return ll, gamma, xi, np.array(paths[best]), lp[best]


@pytest.mark.parametrize("model", ["std", "ee"])
@pytest.mark.parametrize("K,F", [(1, 1), (2, 2), (3, 1), (3, 2)])
def test_parts_and_engine_equal_enumeration(model, K, F):
    rng = np.random.default_rng(100 * K + 10 * F + (model == "ee"))
    batch, init, trans = (_std_model if model == "std" else _ee_model)(rng, K, F)
    log_lik = rng.normal(scale=1.5, size=(sum(LENGTHS), K))
    log_pi = init.log_initial(batch)
    tr = trans.log_transitions(batch)
    post = messages.smooth(log_pi, tr, log_lik, batch.lengths)
    xi_all = messages.pairwise_marginals(log_pi, tr, log_lik, batch.lengths)
    path, best = messages.viterbi(log_pi, tr, log_lik, batch.lengths)
    off = batch.offsets
    toff = off - np.arange(len(off))
    for s in range(batch.n_sequences):
        sl, tsl = slice(off[s], off[s + 1]), slice(toff[s], toff[s + 1])
        x = batch.features[sl]
        if model == "std":
            ll, gamma, xi, bpath, blp, _, _ = _enumerate_std(init, trans, x, log_lik[sl])
        else:
            ll, gamma, xi, bpath, blp, q_term, q_init = _enumerate_ee(trans, x, log_lik[sl])
            np.testing.assert_allclose(post.q_term[tsl], q_term, atol=1e-10)
            np.testing.assert_allclose(post.q_init[tsl], q_init, atol=1e-10)
        np.testing.assert_allclose(post.log_likelihood[s], ll, rtol=1e-10)
        np.testing.assert_allclose(post.gamma[sl], gamma, atol=1e-10)
        np.testing.assert_allclose(xi_all[tsl], xi, atol=1e-10)
        if model == "std":  # per-step counts are the pairwise marginals
            np.testing.assert_allclose(post.counts[tsl], xi, atol=1e-10)
        np.testing.assert_allclose(best[s], blp, rtol=1e-10)
        np.testing.assert_array_equal(path[sl], bpath)


@pytest.mark.parametrize("K", [2, 3])
def test_entry_exit_rank_one_path_equals_dense(K):
    """The O(K) entry-exit recursion equals the same model written as (T-1, K, K) matrices."""
    rng = np.random.default_rng(K)
    batch, init, trans = _ee_model(rng, K, 2)
    log_lik = rng.normal(scale=1.5, size=(sum(LENGTHS), K))
    log_pi = init.log_initial(batch)
    ee = trans.log_transitions(batch)
    dense_log_A = trans.log_matrix(batch.features[batch.next_rows])
    np.testing.assert_allclose(np.exp(dense_log_A).sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(dense_log_A, ee.dense().log_A, atol=1e-12)
    dense = messages.DenseTransitions.per_step(dense_log_A)
    p_ee = messages.smooth(log_pi, ee, log_lik, batch.lengths)
    p_dense = messages.smooth(log_pi, dense, log_lik, batch.lengths)
    np.testing.assert_allclose(p_ee.log_likelihood, p_dense.log_likelihood, rtol=1e-12)
    np.testing.assert_allclose(p_ee.gamma, p_dense.gamma, atol=1e-12)
    f_ee, _ = messages.forward(log_pi, ee, log_lik, batch.lengths)
    f_dense, _ = messages.forward(log_pi, dense, log_lik, batch.lengths)
    np.testing.assert_allclose(np.exp(f_ee), np.exp(f_dense), atol=1e-12)
    # the first mode is the initiation softmax at phi_1 (p(rho_1 | phi_1, eps_0 = 1))
    first = batch.features[batch.first_rows]
    np.testing.assert_allclose(init.log_initial(batch), trans.log_initiation_at(first), atol=0)


def test_softmax_log_matrix_matches_messages():
    rng = np.random.default_rng(5)
    batch, init, trans = _std_model(rng, 3, 2)
    tr = trans.log_transitions(batch)
    np.testing.assert_allclose(trans.log_matrix(batch.features[batch.next_rows]), tr.log_A, atol=0)
    np.testing.assert_allclose(np.exp(tr.log_A).sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(init.log_initial_at(batch.features[batch.first_rows]), init.log_initial(batch))


def test_entry_exit_log_probabilities_stay_finite_when_saturated():
    """log e and log(1 - e) come from log-sigmoids: no -inf or NaN even at |theta . phi| ~ 1e3."""
    rng = np.random.default_rng(9)
    batch, init, trans = _ee_model(rng, 3, 2)
    trans.theta_term_ *= 1e3
    tr = trans.log_transitions(batch)
    assert np.all(np.isfinite(tr.log_e)) and np.all(np.isfinite(tr.log_stay))
    np.testing.assert_allclose(np.logaddexp(tr.log_e, tr.log_stay), 0.0, atol=1e-12)
    # the values: with z = theta_i . phi (the paper's sign), log e = -log(1 + e^z), log(1 - e) = -log(1 + e^-z)
    z = np.array([[trans.theta_term_[i] @ _phi(trans, batch.features[r]) for i in range(3)]
                  for r in batch.next_rows])
    assert np.abs(z).max() > 100
    # atol: a saturated log(1 - e) may come out as a subnormal instead of -0.0 (compiled log1p)
    np.testing.assert_allclose(tr.log_e, -np.logaddexp(0.0, z), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(tr.log_stay, -np.logaddexp(0.0, -z), rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("model", ["std", "ee"])
def test_parts_round_trip_through_json(model):
    import json

    from contacthmm.errors import ModelFileError

    rng = np.random.default_rng(11)
    batch, init, trans = (_std_model if model == "std" else _ee_model)(rng, 3, 2)
    t2 = type(trans).from_dict(json.loads(json.dumps(trans.to_dict())))
    if model == "std":
        i2 = SoftmaxInitial.from_dict(json.loads(json.dumps(init.to_dict())))
    else:
        assert init.to_dict() == {"kind": "shared-initiation"}
        i2 = EntryExitInitial.from_transitions(t2)
        with pytest.raises(ModelFileError):
            EntryExitInitial.from_dict(init.to_dict())
    np.testing.assert_array_equal(i2.log_initial(batch), init.log_initial(batch))
    x = batch.features[batch.next_rows]
    np.testing.assert_array_equal(t2.log_matrix(x), trans.log_matrix(x))
    assert t2.describe() == trans.describe() and i2.describe() == init.describe()
    bad = trans.to_dict()
    bad.pop("n_modes")
    with pytest.raises(ModelFileError):
        type(trans).from_dict(bad)
    bad = trans.to_dict()
    bad["feature_scale"] = [1.0]
    with pytest.raises(ModelFileError):
        type(trans).from_dict(bad)


@pytest.mark.parametrize("model", ["std", "ee"])
def test_sequences_without_transitions(model):
    """Single-step sequences only: no transition rows; the parts still work."""
    rng = np.random.default_rng(12)
    batch = Batch(lengths=np.ones(6, dtype=np.int64), features=rng.normal(size=(6, 2)))
    K = 2
    if model == "std":
        init, trans = SoftmaxInitial(K, 2), SoftmaxTransitions(K, 2)
    else:
        trans = EntryExitTransitions(K, 2)
        init = EntryExitInitial(trans)
    labels = np.array([0, 1, 0, 1, 1, 1])
    init.initialize(batch, labels)
    trans.initialize(batch, labels)
    log_lik = rng.normal(size=(6, K))
    tr = trans.log_transitions(batch)
    assert (tr.log_A if model == "std" else tr.log_e).shape[0] == 0
    post = messages.smooth(init.log_initial(batch), tr, log_lik, batch.lengths)
    # one step per sequence: the posterior is the normalised prior times the likelihood
    v = init.log_initial(batch) + log_lik
    np.testing.assert_allclose(post.first_gamma, np.exp(v - logsumexp(v, axis=1, keepdims=True)), rtol=1e-12)
    np.testing.assert_allclose(post.log_likelihood, logsumexp(v, axis=1), rtol=1e-12)
    q_before = np.sum(post.first_gamma * init.log_initial(batch))
    init.m_step(batch, post)
    trans.m_step(batch, post)
    log_p = init.log_initial(batch)
    assert np.all(np.isfinite(log_p))
    np.testing.assert_allclose(logsumexp(log_p, axis=1), 0.0, atol=1e-12)
    # the first-mode fit (in either part) raised the expected log-probability of the first modes
    assert np.sum(post.first_gamma * log_p) > q_before
