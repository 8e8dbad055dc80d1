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

and the same two as *lane rows*, spliced into the lane kernel's template
(:mod:`contacthmm.engine.kernels_lanes`: ``LANES`` sequences side by side, the flat steps
x = u * LANES + l of a block in the columns of a lane-major copy z of [x, y]):

* :func:`residual_gaussian_lane_row` -- the log-densities of m consecutive flat steps of a mode;
* :func:`residual_gram_lane_statistics` -- the Gram sums of a whole block given its posteriors
  (:func:`contacthmm.parts.rows_lanes.weighted_gram_lanes` with the weights gamma);

and the statistics row in the *block* form that STARHMM-EE's fused kernel takes
(:mod:`contacthmm.engine.kernels_fused_ee`): the n steps of one sequence are copied into a block
Z (R + Dy, >= n), rows [x; y], one column per step; the kernel runs the lane log-density row
over its columns (column 0 on, m = n steps: the same function as for the lanes) and

    block_statistics(Z, R, n, p_1, ..., p_n, gamma, G, res, wv, tmp)
        G[k] += sum_u gamma[k * n + u] S(z_u), lower triangles, gamma (K n,) packed mode-major,
        which the row may overwrite; ``res`` (Dy, >= n), ``wv`` and ``tmp`` (>= n) scratch,

with K a run-time number (the lane statistics row has K a compile-time constant, for which
the lane kernel is compiled once per K; the STARHMM-EE kernel is compiled once for all K):

* :func:`residual_gram_block_statistics` -- the Gram sums of a sequence, over
  :func:`weighted_gram_block`.

A row that declares ``"lane_log_density"`` and ``"block_statistics"`` runs STARHMM-EE on them
instead of calling its per-step rows once per step and mode.

This module imports only numpy, scipy, numba and :mod:`~contacthmm.parts.rows_lanes`, so that
the engine's kernels can stand on it.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.linalg.lapack import dtrtri

from contacthmm.errors import ModelError
from contacthmm.parts.rows_lanes import weighted_gram_lanes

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


def residual_gaussian_lane_row(z, R, c0, m, A, Linv, const, k, r, wv, out):
    """out[x] = log N(y_x | A_k x_x, Sigma_k) for the m flat steps x < m from column c0 of the
    lane-major block z (R + Dy, .) (the lane row of :func:`residual_log_density_lane`); ``r``
    (Dy, >= m) and ``wv`` (>= m) are scratch."""
    residual_log_density_lane(z, R, c0, m, A, Linv, const, k, r, wv, out)


def residual_gram_lane_statistics(modes, z, R, base, nw, A, Linv, const, gamma, work, r, wv, sums, gram_c):
    """gram_c[k] += sum_x gamma[k, x] z_x z_x^T (lower triangle) over the flat steps x < nw of a
    block from column ``base`` of z, for every mode k (K = len(modes)): the lane statistics row
    of the Gram sums of z = [x, y] (``work`` (K, >= nw), ``r``, ``wv`` scratch the Gaussian does
    not need; ``sums`` K scratch numbers)."""
    weighted_gram_lanes(modes, gamma, z, base, nw, sums, gram_c)


def residual_gram_block_statistics(Z, R, n, A, Linv, const, gamma, G, res, wv, tmp):
    """G[k] += sum_u gamma[k * n + u] z_u z_u^T, lower triangles, over the n columns of the block
    Z (the block form of :func:`residual_gram_statistics`, module docstring)."""
    weighted_gram_block(gamma, Z, n, G)


def gaussian_row_parameters(A, Linv, const) -> dict:
    """The residual-Gaussian row of a part (its ``row_parameters()``): ``"A"`` (K, Dy, R),
    ``"Linv"`` (K, Dy, Dy), ``"const"`` (K,) for the engine's hand-written Gaussian kernels, and
    the lane rows :func:`residual_gaussian_lane_row` and :func:`residual_gram_lane_statistics`
    with their ``"parameters"`` (A, Linv, const), ``"n_modes"`` K and ``"statistics_size"``
    R + Dy (the Gram sums of z = [x, y])."""
    return {"row": "residual-gaussian", "A": A, "Linv": Linv, "const": const,
            "lane_log_density": residual_gaussian_lane_row, "lane_statistics": residual_gram_lane_statistics,
            "statistics_size": A.shape[1] + A.shape[2], "n_modes": A.shape[0], "parameters": (A, Linv, const)}
