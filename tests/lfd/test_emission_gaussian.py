"""The Gaussian emission part: densities, M-step, sampling, files."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from contacthmm.errors import ModelError, ModelFileError
from contacthmm.parts.base import Batch
from contacthmm.parts.emission_gaussian import REG_COVAR, GaussianEmission


def _part(rng, K=3, D=4):
    e = GaussianEmission(K, D)
    e.means_ = rng.normal(size=(K, D))
    G = rng.normal(size=(K, D, D + 2))
    e.covariances_ = G @ np.swapaxes(G, 1, 2) / (D + 2) + 0.1 * np.eye(D)
    return e


def test_log_likelihoods_equal_scipy():
    rng = np.random.default_rng(0)
    e = _part(rng)
    X = rng.normal(size=(30, 4))
    ll = e.log_likelihoods(Batch(lengths=np.array([30]), obs=X))
    ref = np.stack([multivariate_normal(e.means_[k], e.covariances_[k]).logpdf(X) for k in range(3)], 1)
    np.testing.assert_allclose(ll, ref, rtol=1e-12)
    m = e.marginal([2, 0])
    ref2 = multivariate_normal(e.means_[1, [2, 0]], e.covariances_[1][np.ix_([2, 0], [2, 0])]).logpdf(X[:, [2, 0]])
    np.testing.assert_allclose(m.log_likelihoods(Batch(lengths=np.array([30]), obs=X[:, [2, 0]]))[:, 1], ref2)


def test_m_step_weighted_moments_and_untouched_empty_state():
    rng = np.random.default_rng(1)
    e = _part(rng, K=2, D=2)
    before = (e.means_[1].copy(), e.covariances_[1].copy())
    X = rng.normal(size=(10, 2))
    w = rng.uniform(size=10)
    gamma = np.column_stack([w, np.zeros(10)])
    # m_step reads only the smoothed marginals of the posterior
    e.m_step(Batch(lengths=np.array([10]), obs=X), SimpleNamespace(gamma=gamma))
    mu = w @ X / w.sum()
    np.testing.assert_allclose(e.means_[0], mu)
    np.testing.assert_allclose(e.covariances_[0], (X - mu).T @ ((X - mu) * w[:, None]) / w.sum() + REG_COVAR * np.eye(2))
    np.testing.assert_array_equal(e.means_[1], before[0])
    np.testing.assert_array_equal(e.covariances_[1], before[1])


def test_sample_moments():
    rng = np.random.default_rng(2)
    e = _part(rng, K=2, D=3)
    Y = e.sample(np.ones(20000, dtype=int), np.random.default_rng(0))
    np.testing.assert_allclose(Y.mean(0), e.means_[1], atol=0.03)
    np.testing.assert_allclose(np.cov(Y.T), e.covariances_[1], atol=0.05)


def test_dict_round_trip_and_bad_covariance():
    rng = np.random.default_rng(3)
    e = _part(rng)
    back = GaussianEmission.from_dict(e.to_dict())
    np.testing.assert_array_equal(back.covariances_, e.covariances_)
    d = e.to_dict()
    d["covariances"][0] = (-np.eye(4)).tolist()
    with pytest.raises(ModelFileError, match="positive definite"):
        GaussianEmission.from_dict(d)
    e.covariances_[1] = np.zeros((4, 4))
    with pytest.raises(ModelError, match="state 1 is not positive definite"):
        e.log_likelihoods(Batch(lengths=np.array([1]), obs=np.zeros((1, 4))))
