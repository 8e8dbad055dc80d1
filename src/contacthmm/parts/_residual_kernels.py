"""numba kernels of the residual linear-Gaussian emission (private to ``emission_residual``).

The rows are cut into chunks of ``_CHUNK`` rows.  Each kernel is one compiled function over a
range of chunks that releases the GIL (``nogil``); the threaded variant runs contiguous ranges
on ``numba.get_num_threads()`` Python threads (:func:`contacthmm.engine.threads.split_over_threads`),
the serial one the whole range on the calling thread.  No OpenMP (``prange``) thread is started:
libgomp's workers keep spinning after a parallel loop and took a core from the engine's next
threaded kernel.  The log-likelihood writes disjoint rows; the Gram matrix is summed per chunk and
the chunk sums added in chunk order, so both give the same bits on any number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.threads import split_over_threads
from contacthmm.parts.rows_gaussian import residual_log_density_lane

_CHUNK = 4096

#: Batches with fewer rows than this run on one thread.
PARALLEL_MIN_ROWS = 20_000


def _n_chunks(n_rows: int) -> int:
    return (int(n_rows) + _CHUNK - 1) // _CHUNK


#: Rows per block of the log-likelihood kernel: a block's [x, y] is copied column-major (one
#: row per variable) so that the residual-Gaussian row runs over its steps in vectorised loops;
#: 256 steps of data and scratch stay in the L1 cache (2.2x faster than a loop over the rows,
#: one step at a time, on the ARHMM's Dy = 2, R = 3, K = 3).
_BLOCK = 256


@njit(cache=True)
def _loglik_chunk(c, y, X, A, Linv, const, out):
    T, Dy = y.shape
    K, _, R = A.shape
    z = np.empty((R + Dy, _BLOCK))
    r = np.empty((Dy, _BLOCK))
    wv = np.empty(_BLOCK)
    lb = np.empty((K, _BLOCK))
    for t0 in range(c * _CHUNK, min(T, (c + 1) * _CHUNK), _BLOCK):
        m = min(_BLOCK, T - t0)
        for u in range(m):
            for j in range(R):
                z[j, u] = X[t0 + u, j]
            for i in range(Dy):
                z[R + i, u] = y[t0 + u, i]
        for k in range(K):
            residual_log_density_lane(z, R, 0, m, A, Linv, const, k, r, wv, lb[k])
        for u in range(m):
            for k in range(K):
                out[t0 + u, k] = lb[k, u]


@njit(cache=True, nogil=True)
def residual_log_likelihoods_range(c0, c1, y, X, A, Linv, const, out):
    """The rows of chunks c0 .. c1-1 of ``residual_log_likelihoods``, into ``out`` (T, K)."""
    for c in range(c0, c1):
        _loglik_chunk(c, y, X, A, Linv, const, out)


def _log_likelihoods(threads, y, X, A, Linv, const):
    out = np.empty((y.shape[0], A.shape[0]))
    split_over_threads(lambda c0, c1: residual_log_likelihoods_range(c0, c1, y, X, A, Linv, const, out),
                 _n_chunks(y.shape[0]), threads)
    return out


def residual_log_likelihoods(y, X, A, Linv, const):
    """log N(y_t | A_k x_t, Sigma_k) for every row t and mode k, (T, K), the chunks split over
    ``numba.get_num_threads()`` threads.

    ``y`` (T, Dy), ``X`` (T, R), ``A`` (K, Dy, R); ``Linv[k]`` (Dy, Dy) is the inverse of the
    lower Cholesky factor of Sigma_k and ``const[k] = -log det(L_k) - Dy/2 log(2 pi)``.
    """
    return _log_likelihoods(True, y, X, A, Linv, const)


def residual_log_likelihoods_serial(y, X, A, Linv, const):
    """``residual_log_likelihoods`` on the calling thread (small batches); the same numbers."""
    return _log_likelihoods(False, y, X, A, Linv, const)


@njit(cache=True)
def _gram_chunk(c, W, Z, g):
    T, P = Z.shape
    K = W.shape[1]
    for t in range(c * _CHUNK, min(T, (c + 1) * _CHUNK)):
        for i in range(P):
            zi = Z[t, i]
            for j in range(i + 1):
                zz = zi * Z[t, j]
                for k in range(K):
                    g[k, i, j] += W[t, k] * zz


@njit(cache=True)
def _symmetrized(part):
    """The chunk sums ``part`` (n_chunks, K, P, P) (lower triangles) added in chunk order, with
    the upper triangle filled in: (K, P, P).  Written out rather than ``part.sum(axis=0)`` (the
    same additions in the same order), which takes numba seconds to compile."""
    n_chunks, K, P, _ = part.shape
    G = np.zeros((K, P, P))
    for c in range(n_chunks):
        for k in range(K):
            for i in range(P):
                for j in range(i + 1):
                    G[k, i, j] += part[c, k, i, j]
    for k in range(K):
        for i in range(P):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G


@njit(cache=True, nogil=True)
def weighted_gram_range(c0, c1, W, Z, part):
    """The lower triangles of chunks c0 .. c1-1 of ``weighted_gram``, chunk c into ``part[c]``
    (n_chunks, K, P, P), zeroed before."""
    for c in range(c0, c1):
        _gram_chunk(c, W, Z, part[c])


def _weighted_gram(threads, W, Z):
    n_chunks = _n_chunks(Z.shape[0])
    part = np.zeros((n_chunks, W.shape[1], Z.shape[1], Z.shape[1]))
    split_over_threads(lambda c0, c1: weighted_gram_range(c0, c1, W, Z, part), n_chunks, threads)
    return _symmetrized(part)


def weighted_gram(W, Z):
    """G[k] = sum_t W[t, k] z_t z_t^T for every mode k, (K, P, P), from ``W`` (T, K) and the rows
    z_t of ``Z`` (T, P): one pass, the chunks split over ``numba.get_num_threads()`` threads, the
    chunk sums added in chunk order."""
    return _weighted_gram(True, W, Z)


def weighted_gram_serial(W, Z):
    """``weighted_gram`` on the calling thread (small batches); the same numbers."""
    return _weighted_gram(False, W, Z)


@njit(cache=True)
def label_gram_with_ones(labels, Y, K):
    """G[k] = sum_{t: labels[t] = k} [1, y_t][1, y_t]^T, (K, 1 + D, 1 + D): the statistics of
    hard labels without a (T, K) one-hot matrix or a copy of the data."""
    T, D = Y.shape
    G = np.zeros((K, D + 1, D + 1))
    for t in range(T):
        g = G[labels[t]]
        g[0, 0] += 1.0
        for i in range(D):
            yi = Y[t, i]
            g[i + 1, 0] += yi
            for j in range(i + 1):
                g[i + 1, j + 1] += yi * Y[t, j]
    for k in range(K):
        for i in range(D + 1):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G
