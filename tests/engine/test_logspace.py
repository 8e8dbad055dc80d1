"""The shared log-space helpers against scipy, including rows of -inf."""

import numpy as np
from scipy.special import logsumexp as scipy_lse

from contacthmm.logspace import log_softmax, logsumexp


def test_logsumexp_equals_scipy_and_handles_minus_inf():
    rng = np.random.default_rng(0)
    a = rng.normal(scale=300, size=(4, 5))
    a[1, 2] = -np.inf
    np.testing.assert_allclose(logsumexp(a, axis=1), scipy_lse(a, axis=1), rtol=1e-14)
    np.testing.assert_allclose(logsumexp(a, axis=0, keepdims=True), scipy_lse(a, axis=0, keepdims=True), rtol=1e-14)
    with np.errstate(divide="ignore"):
        row = np.log(np.zeros((1, 3)))
    assert logsumexp(row, axis=1)[0] == -np.inf


def test_log_softmax_normalises():
    z = np.array([[1000.0, 0.0, -1000.0], [1.0, 2.0, 3.0]])
    np.testing.assert_allclose(np.exp(log_softmax(z)).sum(axis=1), 1.0)
    np.testing.assert_allclose(log_softmax(z), z - scipy_lse(z, axis=1, keepdims=True), atol=1e-12)
