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
