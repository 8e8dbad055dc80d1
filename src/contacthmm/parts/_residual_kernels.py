"""numba kernel of the residual linear-Gaussian emission (private to ``emission_residual``)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_CHUNK = 4096


@njit(cache=True, parallel=True)
def residual_log_likelihoods(y, X, A, Linv, const):
    """log N(y_t | A_k x_t, Sigma_k) for every row t and mode k, (T, K).

    ``Linv[k]`` is the inverse of the lower Cholesky factor of Sigma_k and
    ``const[k] = -log det(L_k) - Dy/2 log(2 pi)``.
    """
    T, Dy = y.shape
    K, _, R = A.shape
    out = np.empty((T, K))
    n_chunks = (T + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        r = np.empty(Dy)
        for t in range(c * _CHUNK, min(T, (c + 1) * _CHUNK)):
            for k in range(K):
                for i in range(Dy):
                    v = y[t, i]
                    for j in range(R):
                        v -= A[k, i, j] * X[t, j]
                    r[i] = v
                q = 0.0
                for i in range(Dy):
                    z = 0.0
                    for j in range(i + 1):
                        z += Linv[k, i, j] * r[j]
                    q += z * z
                out[t, k] = const[k] - 0.5 * q
    return out


@njit(cache=True, parallel=True)
def weighted_gram(W, Z):
    """G[k] = sum_t W[t, k] z_t z_t^T for every mode k, (K, P, P), in one pass over the data."""
    T, P = Z.shape
    K = W.shape[1]
    n_chunks = (T + _CHUNK - 1) // _CHUNK
    part = np.zeros((n_chunks, K, P, P))
    for c in prange(n_chunks):
        g = part[c]
        for t in range(c * _CHUNK, min(T, (c + 1) * _CHUNK)):
            for i in range(P):
                zi = Z[t, i]
                for j in range(i + 1):
                    zz = zi * Z[t, j]
                    for k in range(K):
                        g[k, i, j] += W[t, k] * zz
    G = part.sum(axis=0)
    for k in range(K):
        for i in range(P):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G
