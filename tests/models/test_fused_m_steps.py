"""M-steps from the fused kernel's Gram statistics equal the M-steps from the per-step posterior."""

import copy

import numpy as np
import pytest

from contacthmm.engine import em_stats, messages
from contacthmm.parts.base import Batch
from contacthmm.parts.emission_gaussian import GaussianEmission
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.initial import CategoricalInitial
from contacthmm.parts.transitions_stationary import StationaryTransitions

LENGTHS = np.array([30, 1, 55, 12])


def _both_m_steps(emission, batch, K):
    rng = np.random.default_rng(1)
    initial, trans = CategoricalInitial(K), StationaryTransitions(K)
    labels = rng.integers(K, size=int(LENGTHS.sum()))
    for p in (initial, trans, emission):
        p.initialize(batch, labels)
    log_pi, tr = initial.log_initial(batch), trans.log_transitions(batch)
    post = messages.smooth(log_pi, tr, emission.log_likelihoods(batch), batch.lengths)
    stats = em_stats.em_statistics(log_pi, tr, *emission.density_arrays(batch), batch.lengths)
    np.testing.assert_allclose(stats.log_likelihood, post.log_likelihood, rtol=1e-12)
    parts_a = copy.deepcopy((initial, trans, emission))
    parts_b = copy.deepcopy((initial, trans, emission))
    for p in parts_a:
        p.m_step(batch, post)
    for p in parts_b:
        p.m_step(batch, stats)
    return parts_a, parts_b


@pytest.mark.parametrize("K", [2, 3])
def test_residual_m_step_from_gram_statistics(K):
    rng = np.random.default_rng(K)
    T = int(LENGTHS.sum())
    batch = Batch(lengths=LENGTHS, targets=rng.normal(size=(T, 2)) * 0.01,
                  regressors=np.column_stack([rng.normal(size=(T, 2)), np.ones(T)]))
    a, b = _both_m_steps(ResidualGaussianEmission(K, 2, 3), batch, K)
    np.testing.assert_allclose(b[2].A_, a[2].A_, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b[2].Sigma_, a[2].Sigma_, rtol=1e-10)
    np.testing.assert_allclose(b[1].log_T_, a[1].log_T_, rtol=1e-10)
    np.testing.assert_allclose(b[0].log_pi_, a[0].log_pi_, rtol=1e-10)


@pytest.mark.parametrize("K", [2, 3])
def test_gaussian_m_step_from_gram_statistics(K):
    rng = np.random.default_rng(10 + K)
    T = int(LENGTHS.sum())
    batch = Batch(lengths=LENGTHS, obs=rng.normal(size=(T, 3)) * [1.0, 0.1, 2.0] + [0.5, -1.0, 0.0])
    a, b = _both_m_steps(GaussianEmission(K, 3), batch, K)
    np.testing.assert_allclose(b[2].means_, a[2].means_, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b[2].covariances_, a[2].covariances_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b[1].log_T_, a[1].log_T_, rtol=1e-10)


def test_gaussian_initialisation_from_labels_equals_the_weighted_fit():
    """Means and covariances of the points carrying each label, computed from label Gram
    statistics, against the centred weighted formulas on a one-hot matrix."""
    rng = np.random.default_rng(7)
    obs = rng.normal(size=(200, 3)) * [1.0, 0.1, 2.0] + [0.5, -1.0, 0.0]
    labels = rng.integers(3, size=200)
    labels[labels == 2] = 1                    # an empty state keeps its default parameters
    batch = Batch(lengths=np.array([200]), obs=obs)
    part = GaussianEmission(3, 3)
    part.initialize(batch, labels)
    ref = GaussianEmission(3, 3)
    ref._fit_weighted(obs, np.eye(3)[labels])
    np.testing.assert_allclose(part.means_, ref.means_, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(part.covariances_, ref.covariances_, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(part.covariances_[2], np.eye(3))


def test_emission_m_step_is_the_exact_constrained_maximiser():
    """The residual emission's M-step maximises sum_t w_t log N(y_t | A x_t, Sigma) + log_prior over
    A and over the Sigma whose eigenvalues are all >= COVARIANCE_FLOOR_STD^2: no perturbation
    inside the constraint does better, and a direction with less residual variance than the floor
    gets exactly the floor (a covariance floor added instead made EM decrease on a lifting fit)."""
    from scipy.stats import multivariate_normal

    from contacthmm.parts.emission_residual import ResidualGaussianEmission

    rng = np.random.default_rng(3)
    T, R, Dy = 400, 3, 2
    X = rng.normal(size=(T, R))
    A_true = rng.normal(size=(Dy, R))
    # second target direction nearly noiseless: below the floor (1e-5)
    y = X @ A_true.T + rng.normal(size=(T, Dy)) * np.array([1e-2, 1e-7])
    w = rng.uniform(0.2, 1.0, size=T)
    Z = np.hstack([X, y])
    G = np.einsum("t,ti,tj->ij", w, Z, Z)[None]
    # the ridge prior's lambda A A^T / n_k alone is ~1e-8 here: the floor binds with a tiny ridge
    for ridge, binds in ((1e-12, True), (1e-6, False)):
        em = ResidualGaussianEmission(1, Dy, R, ridge=ridge)
        em._fit_gram(G, np.array([w.sum()]))
        floor = em.covariance_floor_std ** 2
        smallest = np.linalg.eigvalsh(em.Sigma_[0]).min()
        assert smallest == pytest.approx(floor, rel=1e-9) if binds else smallest > 10 * floor

        def objective(A, S, em=em):
            r = y - X @ A.T
            ll = np.sum(w * multivariate_normal(np.zeros(Dy), S).logpdf(r))
            return ll - 0.5 * em.ridge * np.einsum("ir,ij,jr->", A, np.linalg.inv(S), A)

        A0, S0 = em.A_[0].copy(), em.Sigma_[0].copy()
        best = objective(A0, S0)
        tried = 0
        for _ in range(300):
            dA = rng.normal(size=A0.shape) * 10.0 ** rng.uniform(-9, -5)
            E = rng.normal(size=(Dy, Dy)) * 10.0 ** rng.uniform(-13, -9)
            S = S0 + (E + E.T) / 2
            if np.linalg.eigvalsh(S).min() < floor:
                continue
            tried += 1
            assert objective(A0 + dA, S) <= best + 1e-12 * abs(best)
        assert tried > 50
