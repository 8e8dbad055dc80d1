"""GMR: the gmr package's published value, closed-form conditionals, far-away inputs, index splits."""

import numpy as np
import pytest

from contacthmm.errors import DataError, ModelError
from contacthmm.lfd import GaussianHMM, MinMaxScaler
from contacthmm.lfd.gmr import condition, gmr_predict, log_normalize, split_dims


def test_known_value_of_the_gmr_package():
    # AlexanderFabisch/gmr, test_gmm.py: priors (0.5, 0.5), means (0, 1) and (1, 2), identity
    # covariances; predicting dimension 1 at x = 0 gives 1.37754067
    means = np.array([[0.0, 1.0], [1.0, 2.0]])
    covs = np.array([np.eye(2), np.eye(2)])
    y = gmr_predict(np.array([[0.0]]), means, covs, [0], priors=[0.5, 0.5])
    assert y.shape == (1, 1)
    assert y[0, 0] == pytest.approx(1.37754067, abs=1e-8)
    # output dims default to the complement of the inputs
    assert np.array_equal(gmr_predict(np.array([[0.0]]), means, covs, [0], [1], priors=[0.5, 0.5]), y)
    # the same through a model's plain GMR
    m = GaussianHMM.from_params([0.5, 0.5], [[0.5, 0.5], [0.5, 0.5]], means, covs)
    assert m.gmr([0], priors=[0.5, 0.5]).predict([[0.0]])[0, 0] == pytest.approx(1.37754067, abs=1e-8)


def test_single_gaussian_conditional_moments_are_the_closed_form():
    rng = np.random.default_rng(0)
    G = rng.normal(size=(5, 7))
    S = G @ G.T / 7 + 0.1 * np.eye(5)
    mu = rng.normal(size=5)
    i, o = np.array([3, 0]), np.array([4, 1, 2])
    W = S[np.ix_(o, i)] @ np.linalg.inv(S[np.ix_(i, i)])
    C = S[np.ix_(o, o)] - W @ S[np.ix_(i, o)]
    X = rng.normal(size=(4, 2))
    mean, cov = gmr_predict(X, mu[None], S[None], i, o, return_covariance=True)
    np.testing.assert_allclose(mean, mu[o] + (X - mu[i]) @ W.T, atol=1e-12)
    np.testing.assert_allclose(cov, np.broadcast_to(C, (4, 3, 3)), atol=1e-12)
    cond = condition(mu[None], S[None], i, o)
    np.testing.assert_allclose(cond.regression[0], W, atol=1e-12)
    np.testing.assert_allclose(cond.covariances_out[0], C, atol=1e-12)


def test_mixture_covariance_is_the_law_of_total_covariance():
    rng = np.random.default_rng(1)
    means = rng.normal(size=(3, 3))
    covs = np.array([np.diag(rng.uniform(0.5, 2, 3)) for _ in range(3)])
    x = np.array([[0.3]])
    mean, cov = gmr_predict(x, means, covs, [0], priors=[0.2, 0.3, 0.5], return_covariance=True)
    # diagonal covariances: the outputs do not depend on x inside a component
    logw = np.log([0.2, 0.3, 0.5]) - 0.5 * (0.3 - means[:, 0]) ** 2 / covs[:, 0, 0] - 0.5 * np.log(covs[:, 0, 0])
    w = np.exp(logw - np.logaddexp.reduce(logw))
    m = w @ means[:, 1:]
    second = sum(w[k] * (covs[k][1:, 1:] + np.outer(means[k, 1:], means[k, 1:])) for k in range(3))
    np.testing.assert_allclose(mean[0], m, atol=1e-12)
    np.testing.assert_allclose(cov[0], second - np.outer(m, m), atol=1e-12)


@pytest.mark.parametrize("x", [1e6, -1e6])
def test_far_away_input_gives_the_nearest_state_and_no_nan(x):
    means = np.array([[0.0, 1.0], [1.0, -2.0]])
    covs = np.array([[[1.0, 0.5], [0.5, 1.0]], [[1.0, -0.3], [-0.3, 2.0]]])
    y = gmr_predict(np.array([[x]]), means, covs, [0], priors=[0.5, 0.5])
    near = 1 if x > 0 else 0
    slope = covs[near, 1, 0] / covs[near, 0, 0]
    assert np.all(np.isfinite(y))
    assert y[0, 0] == pytest.approx(means[near, 1] + slope * (x - means[near, 0]), rel=1e-12)
    lw = condition(means, covs, [0]).log_input_density(np.array([[x]]))
    w = np.exp(log_normalize(lw + np.log(0.5)))
    assert np.all(np.isfinite(w)) and w[0, near] == 1.0


def test_plain_gmr_in_original_units_undoes_the_normalisation():
    rng = np.random.default_rng(2)
    means = rng.uniform(size=(2, 3))
    covs = np.array([np.eye(3) * 0.01 + 0.005, np.eye(3) * 0.02])
    sc = MinMaxScaler(np.array([1.0, -2.0, 10.0]), np.array([3.0, 0.5, 100.0]))
    m = GaussianHMM.from_params([0.5, 0.5], [[0.9, 0.1], [0.2, 0.8]], means, covs, scaler=sc)
    reg = m.gmr([2, 0])
    X = rng.normal(size=(5, 2))
    Z = sc.transform(X, [2, 0])
    y, c = reg.predict(X, return_covariance=True)
    yz, cz = gmr_predict(Z, means, covs, [2, 0], priors=m.state_weights_, return_covariance=True)
    np.testing.assert_allclose(y, sc.inverse_transform(yz, [1]), rtol=1e-12)
    np.testing.assert_allclose(c, cz * 0.5 ** 2, rtol=1e-12)


def test_dimension_splits_are_validated():
    i, o = split_dims(5, [3, 1])
    assert i.tolist() == [3, 1] and o.tolist() == [0, 2, 4]
    for bad_in, bad_out, msg in [([5], None, "outside"), ([1, 1], None, "repeats"), ([0, 1], [1, 2], "overlap"),
                                 ([], None, "empty"), (range(5), None, "nothing is left"), ([0.5], None, "integer")]:
        with pytest.raises(ModelError, match=msg):
            split_dims(5, bad_in, bad_out)
    with pytest.raises(DataError, match="NaN"):
        gmr_predict(np.array([[np.nan]]), np.zeros((1, 2)), np.eye(2)[None], [0])
