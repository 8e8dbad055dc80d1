"""GMRa (eq. 17-18) by hand, the control-loop policy against its batch form, far-away inputs."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal, norm

from contacthmm.errors import DataError
from contacthmm.lfd import GaussianHMM, MinMaxScaler


def _two_state():
    pi = np.array([0.7, 0.3])
    A = np.array([[0.8, 0.2], [0.4, 0.6]])
    mu = np.array([[0.0, 1.0], [2.0, -1.0]])       # [S, A]
    cov = np.array([[[1.0, 0.6], [0.6, 2.0]], [[0.5, -0.2], [-0.2, 0.3]]])
    return pi, A, mu, cov


def test_gmra_weights_and_actions_equal_eq_17_18_by_hand():
    pi, A, mu, cov = _two_state()
    policy = GaussianHMM.from_params(pi, A, mu, cov).policy([0])
    S = [0.3, 1.4, 2.5, -0.2]
    h = None
    for t, s in enumerate(S):
        b = np.array([norm.pdf(s, mu[k, 0], np.sqrt(cov[k, 0, 0])) for k in range(2)])
        # eq. 18 at t = 1, eq. 17 afterwards
        num = pi * b if t == 0 else b * (h @ A)
        h = num / num.sum()
        a_hat = sum(h[k] * (mu[k, 1] + cov[k, 1, 0] / cov[k, 0, 0] * (s - mu[k, 0])) for k in range(2))
        got = policy.step([s])
        np.testing.assert_allclose(policy.weights_, h, rtol=1e-12)
        np.testing.assert_allclose(got, [a_hat], rtol=1e-12)
    assert policy.n_steps_ == len(S)
    policy.reset()
    assert policy.n_steps_ == 0
    np.testing.assert_allclose(policy.weights_, pi)


def test_predict_equals_reset_plus_step_loop_exactly():
    rng = np.random.default_rng(0)
    K, D = 4, 7
    G = rng.normal(size=(K, D, D + 3))
    cov = G @ np.swapaxes(G, 1, 2) / (D + 3) + 0.05 * np.eye(D)
    sc = MinMaxScaler(rng.normal(size=D), rng.uniform(0.5, 3, D))
    m = GaussianHMM.from_params(rng.dirichlet(np.ones(K)), rng.dirichlet(np.ones(K), size=K), rng.uniform(size=(K, D)),
                                cov, scaler=sc)
    policy = m.policy([6, 0, 2, 3])
    S = sc.inverse_transform(rng.uniform(-0.2, 1.2, size=(50, D)))[:, [6, 0, 2, 3]]
    batch, w = policy.predict(S, return_weights=True)
    policy.reset()
    loop = []
    for s in S:
        loop.append(policy.step(s))
        assert np.array_equal(policy.weights_, w[len(loop) - 1])
    assert np.array_equal(batch, np.array(loop))
    assert batch.shape == (50, 3) and policy.output_dims.tolist() == [1, 4, 5]
    # the policy's weights are the model's forward variable on the input dims (engine path)
    h = m.filter_proba([S], dims=[6, 0, 2, 3])[0]
    np.testing.assert_allclose(w, h, atol=1e-12)
    # and the same from full observations
    full = np.zeros((50, D))
    full[:, [6, 0, 2, 3]] = S
    np.testing.assert_allclose(m.filter_proba([full], dims=[6, 0, 2, 3])[0], h, atol=1e-15)


def test_policy_in_original_units_is_the_normalised_policy_mapped():
    pi, A, mu, cov = _two_state()
    mu = mu * 0.1 + 0.5
    cov = cov * 0.01
    sc = MinMaxScaler(np.array([-3.0, 100.0]), np.array([0.25, 40.0]))
    p_orig = GaussianHMM.from_params(pi, A, mu, cov, scaler=sc).policy([0])
    p_norm = GaussianHMM.from_params(pi, A, mu, cov).policy([0])
    for s in [-2.9, -2.85, -2.7]:
        a = p_orig.step([s])
        an = p_norm.step([(s + 3.0) / 0.25])
        np.testing.assert_allclose(a, an * 40.0 + 100.0, rtol=1e-12)


def test_far_off_input_gives_finite_weights_and_the_nearest_state_regression():
    pi, A, mu, cov = _two_state()
    # equal input variances: the state of highest log density far away is the nearest mean
    cov[1, 0, 0] = 1.0
    for x, near in [(1e6, 1), (-1e6, 0)]:
        policy = GaussianHMM.from_params(pi, A, mu, cov).policy([0])
        policy.step([0.1])
        a = policy.step([x])
        w = policy.weights_
        assert np.all(np.isfinite(w)) and np.all(np.isfinite(policy.log_h_))
        assert w[near] == 1.0 and w.sum() == 1.0
        expect = mu[near, 1] + cov[near, 1, 0] / cov[near, 0, 0] * (x - mu[near, 0])
        assert a[0] == pytest.approx(expect, rel=1e-12)
        # and back near the states the filter recovers
        a = policy.step([0.0])
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(policy.weights_))


def test_far_off_input_with_several_input_dims():
    D = 5
    cov = np.array([np.eye(D) * 0.5 + 0.1, np.eye(D)])
    mu = np.array([np.zeros(D), np.ones(D)])
    m = GaussianHMM.from_params([0.5, 0.5], [[0.9, 0.1], [0.1, 0.9]], mu, cov)
    policy = m.policy([0, 1, 2])
    policy.reset()
    a = policy.step(np.full(3, 1e6))
    assert np.all(np.isfinite(a)) and policy.weights_[1] == 1.0
    ref = m.gmr([0, 1, 2]).predict(np.full((1, 3), 1e6))
    np.testing.assert_allclose(a, ref[0], rtol=1e-9)


def test_bad_inputs_raise_and_leave_the_state_unchanged():
    pi, A, mu, cov = _two_state()
    policy = GaussianHMM.from_params(pi, A, mu, cov).policy([0])
    policy.step([0.5])
    before = policy.log_h_.copy()
    with pytest.raises(DataError, match="NaN"):
        policy.step([np.nan])
    with pytest.raises(DataError, match="expects 1 input"):
        policy.step([0.1, 0.2])
    np.testing.assert_array_equal(policy.log_h_, before)
    assert policy.n_steps_ == 1
    with pytest.raises(DataError, match="row 2"):
        policy.predict(np.array([[0.0], [1.0], [np.inf]]))
    assert policy.n_steps_ == 2


def test_gmra_uses_the_sequence_plain_gmr_does_not():
    # two states with the same input density: only the transition history tells them apart
    pi = np.array([1.0, 0.0])
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    mu = np.array([[0.0, -1.0], [0.0, 1.0]])
    cov = np.array([np.eye(2), np.eye(2)])
    m = GaussianHMM.from_params(pi, A, mu, cov)
    out = m.policy([0]).predict(np.zeros((3, 1)))
    np.testing.assert_allclose(out, -1.0)
    plain = m.gmr([0], priors=[0.5, 0.5]).predict(np.zeros((1, 1)))
    np.testing.assert_allclose(plain, 0.0, atol=1e-15)
    # the joint density matches scipy at the same parameters
    ll = m.score([np.array([[0.2, -0.7]])])
    assert ll == pytest.approx(multivariate_normal(mu[0], cov[0]).logpdf([0.2, -0.7]))
