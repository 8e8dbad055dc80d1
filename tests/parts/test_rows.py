"""The parts' compiled rows (``parts/rows_gaussian.py``, ``parts/rows_entry_exit.py``) against
closed forms, and each form of a row against the others; the parts' ``row_parameters``."""

import numpy as np
import pytest
from numba import njit
from scipy.stats import multivariate_normal

from contacthmm.errors import ModelError
from contacthmm.parts import rows_entry_exit as ee
from contacthmm.parts import rows_gaussian as rg


def _spd(rng, K, D):
    G = rng.normal(size=(K, D, D + 2))
    return G @ np.swapaxes(G, 1, 2) / (D + 2) + 0.1 * np.eye(D)


@njit
def _step_rows(y, X, A, Linv, const):
    T, K = y.shape[0], A.shape[0]
    out = np.empty((T, K))
    r = np.empty(y.shape[1])
    for t in range(T):
        for k in range(K):
            out[t, k] = rg.residual_log_density(y, t, X, t, A, Linv, const, k, r)
    return out


@njit
def _lane_rows(z, R, A, Linv, const):
    K, m = A.shape[0], z.shape[1]
    out = np.empty((K, m))
    r = np.empty((A.shape[1], m))
    wv = np.empty(m)
    for k in range(K):
        rg.residual_log_density_lane(z, R, 0, m, A, Linv, const, k, r, wv, out[k])
    return out


@njit
def _whitened(Linv, const, k, r):
    return rg.whitened_log_density(Linv, const, k, r)


def test_inverse_cholesky_and_the_constant_are_the_closed_forms():
    rng = np.random.default_rng(0)
    cov = _spd(rng, 3, 4)
    Linv, const = rg.density_factors(cov)
    for k in range(3):
        np.testing.assert_allclose(Linv[k] @ cov[k] @ Linv[k].T, np.eye(4), atol=1e-12)
        assert np.all(np.triu(Linv[k], 1) == 0.0)
        np.testing.assert_allclose(const[k], -0.5 * np.linalg.slogdet(2 * np.pi * cov[k])[1], rtol=1e-13)
    # the constant reads the diagonal only: the upper (transposed) factor gives the same
    np.testing.assert_array_equal(rg.log_normalizer(np.swapaxes(Linv, 1, 2)), const)


def test_a_covariance_that_is_not_positive_definite_is_named():
    cov = np.stack([np.eye(2), np.array([[1.0, 2.0], [2.0, 1.0]])])
    with pytest.raises(ModelError, match="mode 1 is not positive definite; refit"):
        rg.inverse_cholesky(cov, "mode", remedy="refit")


def test_the_step_and_lane_rows_equal_scipy_and_each_other():
    rng = np.random.default_rng(1)
    K, Dy, R, T = 3, 3, 2, 37
    cov = _spd(rng, K, Dy)
    A = rng.normal(size=(K, Dy, R))
    y, X = rng.normal(size=(T, Dy)), rng.normal(size=(T, R))
    Linv, const = rg.density_factors(cov)
    step = _step_rows(y, X, A, Linv, const)
    ref = np.stack([multivariate_normal(np.zeros(Dy), cov[k]).logpdf(y - X @ A[k].T) for k in range(K)], axis=1)
    np.testing.assert_allclose(step, ref, rtol=1e-12)
    lane = _lane_rows(np.ascontiguousarray(np.hstack([X, y]).T), R, A, Linv, const)
    np.testing.assert_allclose(lane.T, step, rtol=1e-13)
    r = y[5] - A[2] @ X[5]
    np.testing.assert_allclose(_whitened(Linv, const, 2, r), step[5, 2], rtol=1e-13)


@njit
def _log_rows(theta_term, theta_init, PhiT):
    F1, n = PhiT.shape
    K = theta_term.shape[0]
    log_e, log_stay, log_init = np.empty((n, K)), np.empty((n, K)), np.empty((n, K))
    u = np.empty(K)
    phi = np.empty(F1)
    for t in range(n):
        for f in range(F1):
            phi[f] = PhiT[f, t]
        ee.entry_exit_log_row(theta_term, theta_init, phi, u, log_e[t], log_stay[t], log_init[t])
    return log_e, log_stay, log_init


def _probabilities(PhiT, theta_term, theta_init):
    K, n = theta_term.shape[0], PhiT.shape[1]
    e, st, ini = np.empty(K * n), np.empty(K * n), np.empty(K * n)
    zt, zi, ex, sc = np.empty(K * n), np.empty(K * n), np.empty(K * n), np.empty(2 * K * n)
    bad = ee.entry_exit_probabilities(PhiT, theta_term, theta_init, 0, n, zt, zi, ex, sc, e, st, ini)
    return bad, e.reshape(K, n).T, st.reshape(K, n).T, ini.reshape(K, n).T


def test_the_entry_exit_forms_equal_the_equations_and_each_other():
    rng = np.random.default_rng(2)
    K, F1, n = 3, 4, 75                      # more than one block of LANES columns, the last partial
    PhiT = np.ascontiguousarray(np.vstack([rng.normal(size=(F1 - 1, n)), np.ones((1, n))]))
    theta_term = rng.normal(scale=60.0, size=(K, F1))     # logits in the hundreds
    theta_init = rng.normal(scale=3.0, size=(K, F1))
    z, u = (theta_term @ PhiT).T, (theta_init @ PhiT).T
    ref = (-np.logaddexp(0, z), -np.logaddexp(0, -z), u - np.logaddexp.reduce(u, axis=1, keepdims=True))
    for form in (ee.entry_exit_log_terms(PhiT, theta_term, theta_init), _log_rows(theta_term, theta_init, PhiT)):
        for got, want in zip(form, ref):
            np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    bad, e, st, ini = _probabilities(PhiT, theta_term, theta_init)
    assert bad == 0
    # exp of a log near -300 carries the log's rounding, 300 x 1e-16 relative
    for got, log_want in zip((e, st, ini), ref):
        np.testing.assert_allclose(got, np.exp(log_want), rtol=1e-12, atol=1e-300)
    PhiT[1, 7] = np.nan
    assert _probabilities(PhiT, theta_term, theta_init)[0] > 0


def test_every_registry_part_gives_the_parameters_of_its_row():
    from contacthmm.parts.emission_gaussian import GaussianEmission
    from contacthmm.parts.emission_residual import ResidualGaussianEmission

    rng = np.random.default_rng(3)
    res = ResidualGaussianEmission(2, 2, 3)
    res.A_, res.Sigma_ = rng.normal(size=(2, 2, 3)), _spd(rng, 2, 2)
    p = res.row_parameters()
    Linv, const = rg.density_factors(res.Sigma_)
    assert p["row"] == "residual-gaussian"
    np.testing.assert_array_equal(p["A"], res.A_)
    np.testing.assert_array_equal(p["Linv"], Linv)
    np.testing.assert_array_equal(p["const"], const)
    g = GaussianEmission(2, 3)
    g.means_, g.covariances_ = rng.normal(size=(2, 3)), _spd(rng, 2, 3)
    q = g.row_parameters()
    obs = rng.normal(size=(6, 3))
    np.testing.assert_allclose(_step_rows(obs, np.ones((6, 1)), q["A"], q["Linv"], q["const"]),
                               np.stack([multivariate_normal(g.means_[k], g.covariances_[k]).logpdf(obs)
                                         for k in range(2)], axis=1), rtol=1e-12)
