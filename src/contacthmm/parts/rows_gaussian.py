"""The (residual) Gaussian log-density, written once: the rows every kernel compiles in.

For mode k with mean A_k x (a regression on x; the plain Gaussian N(o | mu_k, Sigma_k) is
the case x = [1], A_k = mu_k) and covariance Sigma_k = L_k L_k^T (L_k lower triangular):

    log N(y | A_k x, Sigma_k) = c_k - 1/2 ||W_k (y - A_k x)||^2,
    W_k = L_k^-1 (lower triangular),    c_k = sum_i log (W_k)_ii - D/2 log(2 pi)

One convention for the factor: ``Linv`` is the stack of the lower triangular W_k, only its
lower triangle is read.  The upper-triangular "precision Cholesky" P_k = W_k^T of
scikit-learn's convention (``emission_gaussian.precision_cholesky``) has the same diagonal, so
:func:`log_normalizer` serves both; a kernel that is given P converts it to ``Linv`` once,
where its parameters are prepared, never per step.

The compiled rows (numba, ``inline="always"``: numba copies their code into each calling
kernel, which is then optimised as one function -- vectorised, with the caller's fast-math
flags -- so a row adds no call and no array view per step; the measured cost is in the
engine's docs, "How kernels use the parts' rows"):

* :func:`whitened_log_density` -- c_k - 1/2 ||W_k r||^2 of a residual r (D,);
* :func:`residual_log_density` -- the residual r = y_t - A_k x_t of one step formed first;
* :func:`residual_log_density_lane` -- the same for m consecutive steps of a column-major
  block (a "lane" of steps), loops over the steps innermost so that they vectorise.

and, as plain Python that the engine splices into the kernels it generates from a template
(:mod:`contacthmm.engine.generated`; the fused EM kernel of :mod:`contacthmm.engine.kernels_fused`):

* :func:`residual_gaussian_row` -- the log-density row of step t;
* :func:`residual_gram_statistics` -- the M-step's sufficient statistics of step t given its
  posterior: the Gram sums G_k += gamma_t(k) z_t z_t^T of z_t = [x_t, y_t];
* :func:`residual_gaussian_block_row` and :func:`residual_gram_block_statistics` -- the same two
  rows in the *block* form that STARHMM-EE's fused kernel takes (:mod:`contacthmm.engine.kernels_fused_ee`):
  over the n steps of one sequence copied into a block Z (R + Dy, >= n), rows [x; y], one column
  per step, with the loops over the steps innermost so that they vectorise:

      block_log_density(Z, R, n, p_1, ..., p_n, k, res, wv, out)
          out[u] = log b_k(z_u) for u < n; ``res`` (Dy, >= n) and ``wv`` (>= n) are scratch;
      block_statistics(Z, R, n, p_1, ..., p_n, gamma, G, res, wv, tmp)
          G[k] += sum_u gamma[k * n + u] S(z_u), lower triangles, gamma (K n,) packed
          mode-major, which the row may overwrite; ``res`` (Dy, >= n), ``wv`` and ``tmp``
          (>= n) are scratch.

  A row may declare them besides its per-step rows (``"block_log_density"``,
  ``"block_statistics"``); the kernel then runs them instead of calling the per-step rows
  once per step and mode.

This module imports only numpy, scipy and numba, so that the engine's kernels can stand on it.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.linalg.lapack import dtrtri

from contacthmm.errors import ModelError

LOG_2PI = float(np.log(2.0 * np.pi))

#: numba's inlining of the rows into their kernels (see the module docstring).
INLINE = "always"


def inverse_cholesky(covariances: np.ndarray, what: str = "state", error=ModelError,
                     remedy: str = "increase the covariance regularisation") -> np.ndarray:
    """W_k = L_k^-1 (lower triangular, exact zeros above the diagonal) of every covariance
    Sigma_k = L_k L_k^T of a stack (K, D, D).

    Raises
    ------
    ModelError (or ``error``)
        If a covariance is not symmetric positive definite (the message names ``what`` and the
        ``remedy``).
    """
    covariances = np.asarray(covariances, float)
    out = np.empty_like(covariances)
    for k in range(covariances.shape[0]):
        try:
            L = np.linalg.cholesky(covariances[k])
        except np.linalg.LinAlgError:
            raise error(
                f"the covariance of {what} {k} is not positive definite; {remedy} or check for "
                "duplicated or constant dimensions"
            ) from None
        # L^-1 by LAPACK's triangular inverse: exact zeros above the diagonal, no pivoting
        # (scipy's solve_triangular costs milliseconds per call on small matrices)
        Li, info = dtrtri(L, lower=1)
        if info != 0:
            raise error(f"the covariance of {what} {k} is singular; {remedy}")
        out[k] = np.tril(Li)
    return out


def log_normalizer(inverse_factor: np.ndarray) -> np.ndarray:
    """c_k = -D/2 log(2 pi) - 1/2 log|Sigma_k| = -D/2 log(2 pi) + sum_i log (W_k)_ii of every
    mode, (K,), from the inverse Cholesky factors (K, D, D): ``Linv`` or its transpose (the
    diagonal is the same)."""
    D = inverse_factor.shape[-1]
    return -0.5 * D * LOG_2PI + np.sum(np.log(np.diagonal(inverse_factor, axis1=1, axis2=2)), axis=1)


def density_factors(covariances: np.ndarray, what: str = "state", error=ModelError,
                    remedy: str = "increase the covariance regularisation"):
    """(Linv (K, D, D), const (K,)) of the rows: :func:`inverse_cholesky` and :func:`log_normalizer`."""
    Linv = inverse_cholesky(covariances, what, error, remedy)
    return np.ascontiguousarray(Linv), log_normalizer(Linv)


@njit(cache=True, inline=INLINE)
def whitened_log_density(Linv, const, k, r):
    """c_k - 1/2 ||W_k r||^2 for a residual r (D,): log N(r | 0, Sigma_k).

    ``Linv`` (K, D, D) lower triangular (only the lower triangle is read), ``const`` (K,)."""
    q = 0.0
    for i in range(r.shape[0]):
        z = 0.0
        for j in range(i + 1):
            z += Linv[k, i, j] * r[j]
        q += z * z
    return const[k] - 0.5 * q


@njit(cache=True, inline=INLINE)
def residual_log_density(y, ty, X, tx, A, Linv, const, k, r):
    """log N(y[ty] | A_k X[tx], Sigma_k) of one step: y (., Dy), X (., R), A (K, Dy, R);
    the residual y[ty] - A_k X[tx] is left in the scratch r (Dy,)."""
    Dy = A.shape[1]
    R = A.shape[2]
    for i in range(Dy):
        v = y[ty, i]
        for j in range(R):
            v -= A[k, i, j] * X[tx, j]
        r[i] = v
    return whitened_log_density(Linv, const, k, r)


@njit(cache=True, inline=INLINE)
def residual_log_density_lane(z, R, c0, m, A, Linv, const, k, r, wv, out):
    """out[x] = log N(z[R:, c0 + x] | A_k z[:R, c0 + x], Sigma_k) for the m steps x < m of a
    column-major block z (R + Dy, .): rows [x, y], one column per step.

    ``r`` (Dy, >= m) and ``wv`` (>= m) are scratch; every loop over the steps is innermost
    and reads views from the block's first step, indexed by the loop counter (no computed
    index: LLVM vectorises them)."""
    Dy = A.shape[1]
    for i in range(Dy):
        zi = z[R + i, c0:c0 + m]
        ri = r[i]
        for x in range(m):
            ri[x] = zi[x]
        for j in range(R):
            a = A[k, i, j]
            zj = z[j, c0:c0 + m]
            for x in range(m):
                ri[x] -= a * zj[x]
    for x in range(m):
        out[x] = 0.0
    for i in range(Dy):
        c = Linv[k, i, 0]
        r0 = r[0]
        for x in range(m):
            wv[x] = c * r0[x]
        for j in range(1, i + 1):
            c = Linv[k, i, j]
            rj = r[j]
            for x in range(m):
                wv[x] += c * rj[x]
        for x in range(m):
            out[x] += wv[x] * wv[x]
    ck = const[k]
    for x in range(m):
        out[x] = ck - 0.5 * out[x]


def residual_gaussian_row(y, t, X, A, Linv, const, k, r):
    """log N(y_t | A_k x_t, Sigma_k) of step t (the row of :func:`residual_log_density`)."""
    return residual_log_density(y, t, X, t, A, Linv, const, k, r)


@njit(cache=True, inline=INLINE)
def weighted_gram_step(y, t, X, w, G, z):
    """G[k] += w[k] z_t z_t^T, lower triangle, for every mode k: z_t = [x_t, y_t] (written to
    the scratch z, at least R + Dy long; ``w`` (K,) must not overlap its first R + Dy entries),
    G (K, R + Dy, R + Dy).  The step's term of every emission's weighted least squares."""
    R = X.shape[1]
    Dy = y.shape[1]
    P = R + Dy
    K = w.shape[0]
    for i in range(R):
        z[i] = X[t, i]
    for i in range(Dy):
        z[R + i] = y[t, i]
    for i in range(P):
        zi = z[i]
        for j in range(i + 1):
            zz = zi * z[j]
            for k in range(K):
                G[k, i, j] += w[k] * zz


def residual_gram_statistics(y, t, X, A, Linv, const, gamma, G, z):
    """G[k] += gamma[k] z_t z_t^T, lower triangle, for every mode k: z_t = [x_t, y_t] (written
    to the scratch z, at least R + Dy long), gamma (K,) the posterior of step t, G (K, R + Dy,
    R + Dy); the weighted least squares of the M-step solve from these sums."""
    weighted_gram_step(y, t, X, gamma, G, z)


#: The Gram sums of :func:`weighted_gram_block` may be reassociated (so that LLVM vectorises them).
GRAM_FASTMATH = {"reassoc", "contract", "nnan", "ninf", "nsz"}


@njit(cache=True, fastmath=GRAM_FASTMATH)
def weighted_gram_block(gam, Z, n, G):
    """G[k, i, j] += sum_u gam[k * n + u] Z[i, u] Z[j, u] (j <= i) for the n columns of a block
    Z (P, >= n) and every mode k of G (K, P, P).  A compiled function of its own, not inlined: it
    keeps its fast-math flags inside any kernel that calls it."""
    K, P = G.shape[0], G.shape[1]
    for k in range(K):
        gk = gam[k * n:(k + 1) * n]
        for i in range(P):
            zi = Z[i, :n]
            for j in range(i + 1):
                zj = Z[j, :n]
                acc = 0.0
                for u in range(n):
                    acc += gk[u] * zi[u] * zj[u]
                G[k, i, j] += acc


def residual_gaussian_block_row(Z, R, n, A, Linv, const, k, res, wv, out):
    """out[u] = log N(y_u | A_k x_u, Sigma_k) for the n columns z_u = [x_u; y_u] of the block Z
    (the block form of :func:`residual_gaussian_row`, module docstring)."""
    residual_log_density_lane(Z, R, 0, n, A, Linv, const, k, res, wv, out)


def residual_gram_block_statistics(Z, R, n, A, Linv, const, gamma, G, res, wv, tmp):
    """G[k] += sum_u gamma[k * n + u] z_u z_u^T, lower triangles, over the n columns of the block
    Z (the block form of :func:`residual_gram_statistics`, module docstring)."""
    weighted_gram_block(gamma, Z, n, G)
