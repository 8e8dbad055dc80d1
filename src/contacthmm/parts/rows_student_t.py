"""The Student-t residual log-density, written once: the rows of the Student-t emission's kernels.

For mode k with location A_k x, scale matrix Sigma_k = L_k L_k^T and degrees of freedom nu_k,
with D the dimension of y and delta^2 the squared Mahalanobis distance of the residual,

    log t_nu_k(y | A_k x, Sigma_k) = c_k + g(nu_k) - (nu_k + D)/2 log(1 + delta^2 / nu_k),
    delta^2 = ||W_k (y - A_k x)||^2,    W_k = L_k^-1,
    g(nu)   = lgamma((nu + D)/2) - lgamma(nu/2) - D/2 log(nu/2),

where c_k = sum_i log (W_k)_ii - D/2 log(2 pi) is the Gaussian normaliser of
:mod:`contacthmm.parts.rows_gaussian` (this module reuses it and that module's whitened
quadratic form instead of writing either again).  As nu -> inf, g(nu) -> 0 and the last term
-> -delta^2 / 2: the Gaussian log-density.  The density is the scale mixture

    t_nu(y | mu, Sigma) = int N(y | mu, Sigma / u) Gamma(u | nu/2, rate nu/2) du,

whose latent scale u has the posterior mean (the E-step's weight, Liu & Rubin 1995)

    E[u | y] = (nu + D) / (nu + delta^2).

The compiled rows (numba, ``inline="always"`` as in :mod:`~contacthmm.parts.rows_gaussian`):

* :func:`residual_mahalanobis` -- delta^2 of one step (the residual left in a scratch);
* :func:`student_t_log_density` -- the log-density from delta^2;
* :func:`scale_weight` -- E[u | y] from delta^2;
* :func:`student_t_row` -- the part's row function (plain Python: the engine splices its source
  into the kernels it generates, :mod:`contacthmm.engine.generated`), the log-density of one
  step from the three above;
* :func:`student_t_gram_statistics` -- the part's statistics row: the scale-weighted Gram sums
  G_k += gamma_t(k) E[u_t | y_t, k] z_t z_t^T of z_t = [x_t, y_t] (the M-step's weighted least
  squares solve from them);
* :func:`student_t_lane_row` and :func:`student_t_gram_lane_statistics` -- the same two as lane
  rows (the lane kernel's template, :mod:`contacthmm.engine.kernels_lanes`: m consecutive flat
  steps of a lane-major block z of [x, y]; the scale-weighted Gram sums of a whole block, over
  :func:`contacthmm.parts.rows_lanes.weighted_gram_lanes`); STARHMM-EE's fused kernel runs the
  lane row over the columns of one sequence's block;
* :func:`student_t_block_statistics` -- the statistics row in the block form of STARHMM-EE's
  fused kernel (:mod:`contacthmm.parts.rows_gaussian` defines it).

This module imports only numpy, scipy, numba and the Gaussian and lane rows.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.special import betaln, gammaln

from contacthmm.parts.rows_gaussian import (
    INLINE,
    log_normalizer,
    residual_log_density,
    residual_log_density_lane,
    weighted_gram_block,
    weighted_gram_step,
)
from contacthmm.parts.rows_lanes import weighted_gram_lanes


@njit(cache=True, inline=INLINE)
def residual_mahalanobis(y, ty, X, tx, A, Linv, zero, k, r):
    """delta^2 = ||W_k (y[ty] - A_k X[tx])||^2 of one step, the residual left in the scratch r
    (Dy,): the Gaussian row evaluated with a zero normaliser ``zero`` (K,) is -delta^2 / 2."""
    return -2.0 * residual_log_density(y, ty, X, tx, A, Linv, zero, k, r)


@njit(cache=True, inline=INLINE)
def student_t_log_density(delta2, nu, log_const, D):
    """log t_nu(y | A_k x, Sigma_k) from delta^2, with ``log_const`` = c_k + g(nu_k)
    (:func:`student_t_log_normalizer`) and D the dimension of y."""
    return log_const - 0.5 * (nu + D) * np.log1p(delta2 / nu)


@njit(cache=True, inline=INLINE)
def scale_weight(delta2, nu, D):
    """E[u | y] = (nu + D) / (nu + delta^2): the posterior mean of the latent scale."""
    return (nu + D) / (nu + delta2)


def student_t_row(y, t, X, A, Linv, nu, log_const, zero, k, r):
    """log t_nu_k(y_t | A_k x_t, Sigma_k) of step t: y (T, Dy), X (T, R), A (K, Dy, R), Linv
    (K, Dy, Dy), nu (K,), log_const (K,) = c_k + g(nu_k), zero (K,) zeros, r a (Dy,) scratch."""
    d2 = residual_mahalanobis(y, t, X, t, A, Linv, zero, k, r)
    return student_t_log_density(d2, nu[k], log_const[k], y.shape[1])


def student_t_gram_statistics(y, t, X, A, Linv, nu, log_const, zero, gamma, G, scratch):
    """G[k] += gamma[k] E[u_t | y_t, k] z_t z_t^T, lower triangle, for every mode k: z_t =
    [x_t, y_t], gamma (K,) the posterior of step t, G (K, R + Dy, R + Dy), ``scratch`` at least
    R + Dy + K long (the residual, then z_t, and the K weights after them)."""
    R = X.shape[1]
    Dy = y.shape[1]
    P = R + Dy
    K = gamma.shape[0]
    r = scratch[:Dy]
    for k in range(K):
        d2 = residual_mahalanobis(y, t, X, t, A, Linv, zero, k, r)
        scratch[P + k] = gamma[k] * scale_weight(d2, nu[k], Dy)
    weighted_gram_step(y, t, X, scratch[P:P + K], G, scratch)


def student_t_lane_row(z, R, c0, m, A, Linv, nu, log_const, zero, k, r, wv, out):
    """out[x] = log t_nu_k(y_x | A_k x_x, Sigma_k) for the m flat steps x < m from column c0 of
    the lane-major block z (R + Dy, .): the Gaussian lane row with a zero normaliser gives
    -delta^2 / 2, then the log-density of :func:`student_t_log_density`; ``r`` (Dy, >= m) and
    ``wv`` (>= m) are scratch."""
    residual_log_density_lane(z, R, c0, m, A, Linv, zero, k, r, wv, out)
    D = A.shape[1]
    for x in range(m):
        out[x] = student_t_log_density(-2.0 * out[x], nu[k], log_const[k], D)


def student_t_gram_lane_statistics(modes, z, R, base, nw, A, Linv, nu, log_const, zero, gamma, work, r, wv, sums,
                                   gram_c):
    """gram_c[k] += sum_x gamma[k, x] E[u_x | y_x, k] z_x z_x^T (lower triangle) over the flat
    steps x < nw of a block from column ``base`` of z, for every mode k (K = len(modes)).

    The weights go to ``work`` (K, >= nw), a tile of r.shape[1] steps at a time (the scratch
    ``r`` (Dy, tile), ``wv`` (tile,) of the lane row), then one weighted Gram pass; on padding
    gamma is 0 (and z = 0, so delta^2 = 0 and the weight finite): nothing is added."""
    K = len(modes)
    D = A.shape[1]
    tile = r.shape[1]
    for x0 in range(0, nw, tile):
        m = min(tile, nw - x0)
        for k in range(K):
            wk = work[k, x0:x0 + m]
            gk = gamma[k, x0:x0 + m]
            residual_log_density_lane(z, R, base + x0, m, A, Linv, zero, k, r, wv, wk)   # -delta^2 / 2
            for x in range(m):
                wk[x] = gk[x] * scale_weight(-2.0 * wk[x], nu[k], D)
    weighted_gram_lanes(modes, work, z, base, nw, sums, gram_c)


def student_t_block_statistics(Z, R, n, A, Linv, nu, log_const, zero, gamma, G, res, wv, tmp):
    """G[k] += sum_u gamma[k * n + u] E[u_u | y_u, k] z_u z_u^T, lower triangles, over the n columns
    of the block Z (the block form of :func:`student_t_gram_statistics`); gamma is overwritten
    by the scale-weighted posteriors."""
    D = A.shape[1]
    for k in range(A.shape[0]):
        residual_log_density_lane(Z, R, 0, n, A, Linv, zero, k, res, wv, tmp)   # -delta^2 / 2
        gk = gamma[k * n:(k + 1) * n]
        for u in range(n):
            gk[u] *= scale_weight(-2.0 * tmp[u], nu[k], D)
    weighted_gram_block(gamma, Z, n, G)


def dof_log_term(nu, D):
    """g(nu) = lgamma((nu + D)/2) - lgamma(nu/2) - D/2 log(nu/2), elementwise.

    The difference of log-gammas is computed as lgamma(D/2) - log B(nu/2, D/2), which stays
    accurate for large nu, where each log-gamma is large and their difference small."""
    nu = np.asarray(nu, dtype=float)
    return gammaln(0.5 * D) - betaln(0.5 * nu, 0.5 * D) - 0.5 * D * np.log(0.5 * nu)


def student_t_log_normalizer(inverse_factor: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """c_k + g(nu_k) of every mode, (K,), from the inverse Cholesky factors (K, D, D) and the
    degrees of freedom (K,)."""
    D = inverse_factor.shape[-1]
    return log_normalizer(inverse_factor) + dof_log_term(nu, D)
