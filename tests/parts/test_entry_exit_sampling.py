"""STARHMM-EE's next-mode draws: formed from the probabilities e, 1 - e and init of the fused
kernel's row, they are the draws of the log-space row of diag(1 - e) + e init^T (the part's
``log_matrix``) from the same uniforms; features with a NaN take that log-space row itself."""

import numpy as np
import pytest

from contacthmm.parts.base import sample_next_modes
from contacthmm.parts.transitions_entry_exit import EntryExitTransitions

K, F = 4, 3


def _part(seed: int, scale: float) -> EntryExitTransitions:
    rng = np.random.default_rng(seed)
    part = EntryExitTransitions(K, F)
    part.theta_term_ = scale * rng.normal(size=(K, F + 1))
    part.theta_init_ = scale * rng.normal(size=(K, F + 1))
    part.feature_mean_, part.feature_scale_ = rng.normal(size=F), rng.uniform(0.5, 2.0, size=F)
    return part


@pytest.mark.parametrize("scale", [0.5, 3.0, 40.0])   # 40: rows with probabilities below 1e-300
def test_draws_are_those_of_the_log_space_row(scale):
    part = _part(1, scale)
    rng = np.random.default_rng(2)
    n = 3000
    features = rng.normal(size=(n, F))
    modes = rng.integers(K, size=n)
    drawn = part.sample(modes, features, None, np.random.default_rng(7))
    expected = sample_next_modes(part.log_matrix(features), modes, np.random.default_rng(7))
    np.testing.assert_array_equal(drawn, expected)
    # and the row they come from is the matrix's row: rows sum to one, the stay term on the diagonal
    A = np.exp(part.log_matrix(features[:5]))
    np.testing.assert_allclose(A.sum(axis=2), 1.0, rtol=1e-12)


def test_frequencies_follow_the_row():
    part = _part(3, 1.0)
    n = 40_000
    features = np.repeat(np.random.default_rng(4).normal(size=(1, F)), n, axis=0)
    for prev in range(K):
        z = part.sample(np.full(n, prev), features, None, np.random.default_rng(prev))
        p = np.exp(part.log_matrix(features[:1])[0, prev])
        np.testing.assert_allclose(np.bincount(z, minlength=K) / n, p, atol=4 * np.sqrt(0.25 / n))


def test_features_with_a_nan_take_the_log_space_row():
    part = _part(5, 1.0)
    features = np.random.default_rng(6).normal(size=(50, F))
    features[10, 1] = np.nan
    modes = np.zeros(50, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        drawn = part.sample(modes, features, None, np.random.default_rng(8))
        expected = sample_next_modes(part.log_matrix(features), modes, np.random.default_rng(8))
    np.testing.assert_array_equal(drawn, expected)
