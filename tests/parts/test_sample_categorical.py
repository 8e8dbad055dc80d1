"""``parts.base.sample_categorical``: inverse-CDF draws, one uniform per row."""

import numpy as np

from contacthmm.parts.base import sample_categorical


def test_draws_are_the_inverse_cdf_of_the_row_at_its_uniform():
    rng = np.random.default_rng(0)
    for K in (1, 2, 3, 7):
        log_p = np.log(rng.dirichlet(np.ones(K), size=500)) + rng.normal(size=(500, 1))  # unnormalised rows
        if K > 1:
            log_p[::7, 0] = -np.inf  # impossible categories are never drawn
        got = sample_categorical(log_p, np.random.default_rng(5))
        u = np.random.default_rng(5).random(500)
        p = np.exp(log_p - log_p.max(axis=1, keepdims=True))
        cdf = np.cumsum(p, axis=1) / p.sum(axis=1, keepdims=True)
        # the number of CDF values below u (the smallest k with u <= F(k)), row by row
        want = np.array([min(int(np.searchsorted(c, v, side="left")), K - 1) for c, v in zip(cdf, u)])
        agree = got == want
        # a disagreement is only possible when u sits within rounding of a CDF step
        near = np.array([np.min(np.abs(c - v)) < 1e-12 for c, v in zip(cdf, u)])
        assert np.all(agree | near)
        assert not np.any(got[::7] == 0) or K == 1
        assert got.min() >= 0 and got.max() <= K - 1


def test_frequencies_follow_the_probabilities():
    p = np.array([0.2, 0.5, 0.3])
    got = sample_categorical(np.tile(np.log(p), (200_000, 1)), np.random.default_rng(1))
    np.testing.assert_allclose(np.bincount(got, minlength=3) / len(got), p, atol=0.005)
