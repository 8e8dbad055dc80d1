"""One fused EM kernel per chunk of sequences: emission densities, scaled forward-backward and
the sufficient statistics of every M-step, without (T, K) arrays (private; used by
``contacthmm.engine.em_stats.em_statistics``).

For dense transitions (one matrix per sequence: stationary or per mass setting) and the
linear-Gaussian emission y_t | rho_t = k ~ N(A_k x_t, Sigma_k) (the ARHMMs' residual; with
x_t = [1] it is the full-covariance Gaussian of ``GaussianHMM``), each sequence is processed
once:

1. log b_t(k) = const_k - 1/2 ||L_k^-1 (y_t - A_k x_t)||^2, shifted by its per-step maximum
   and exponentiated (K exponentials per step), as in ``kernels_scaled``;
2. the scaled forward recursion alpha_t = (alpha_t-1 A) * b~_t / c_t and the scaled backward
   recursion beta_t = A (b~_t+1 * beta_t+1) / c_t+1, in scratch buffers of the chunk;
3. gamma_t = alpha_t * beta_t (normalised) is used at once and not stored: it is added into
   the posterior-weighted Gram matrices G_k += gamma_t(k) z_t z_t^T of z_t = [x_t, y_t]
   and the weights n_k += gamma_t(k) (the whole sufficient statistics of the Gaussian
   M-steps), the first-step posteriors and the expected transition counts
   sum_t alpha_t(i) A_ij b~_t+1(j) beta_t+1(j) / c_t+1 of the sequence.

A sequence whose scaled recursion under- or overflows is flagged in ``failed`` and adds
nothing: the caller recomputes it in log space.  Statistics are summed per chunk of
``SEQUENCES_PER_CHUNK`` consecutive sequences and the chunks added in order afterwards, so the
result is the same for any number of threads.

The kernel is one compiled function over a range of chunks that releases the GIL (``nogil``):
``fused_em_statistics`` runs contiguous ranges of chunks on ``numba.get_num_threads()`` Python
threads (:func:`contacthmm.engine.threads.split_over_threads`), ``fused_em_statistics_serial``
the whole range on the calling thread.  No OpenMP (``prange``) thread is started (libgomp's
workers keep spinning after a parallel loop and take a core from the engine's next threaded
kernel), and one compiled copy serves both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.threads import split_over_threads
from contacthmm.parts.rows_gaussian import residual_log_density

#: Consecutive sequences per chunk (one task of a thread, one set of scratch buffers and one
#: partial sum of the statistics).
SEQUENCES_PER_CHUNK = 32


@njit(cache=True)
def _emission_row(y, X, t, Aem, Linv, const, r, lb):
    """lb[k] = log N(y_t | A_k x_t, L_k L_k^T) for every k (the residual-Gaussian row,
    ``parts.rows_gaussian``); returns max_k lb[k]."""
    K = Aem.shape[0]
    mx = -np.inf
    for k in range(K):
        v = residual_log_density(y, t, X, t, Aem, Linv, const, k, r)
        lb[k] = v
        if v > mx:
            mx = v
    return mx


@njit(cache=True)
def _fused_sequence(s, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                    alpha, beta, B, cs, r, lb, zrow, g,
                    log_lik, first, counts, weight, failed):
    K = log_pi.shape[1]
    Dy = y.shape[1]
    R = X.shape[1]
    P = R + Dy
    t0 = offsets[s]
    n = offsets[s + 1] - t0
    Am = A[seq_matrix[s]]
    ll = 0.0
    # forward (scaled)
    for u in range(n):
        t = t0 + u
        mx = _emission_row(y, X, t, Aem, Linv, const, r, lb)
        if not np.isfinite(mx):
            failed[s] = True
            return
        for k in range(K):
            B[u, k] = np.exp(lb[k] - mx)
        tot = 0.0
        if u == 0:
            for k in range(K):
                v = np.exp(log_pi[s, k]) * B[0, k]
                alpha[0, k] = v
                tot += v
        else:
            for j in range(K):
                acc = 0.0
                for i in range(K):
                    acc += alpha[u - 1, i] * Am[i, j]
                v = acc * B[u, j]
                alpha[u, j] = v
                tot += v
        if not (tot > 0.0) or not np.isfinite(tot):
            failed[s] = True
            return
        inv = 1.0 / tot
        for k in range(K):
            alpha[u, k] *= inv
        cs[u] = tot
        ll += np.log(tot) + mx
    # backward (scaled)
    for k in range(K):
        beta[n - 1, k] = 1.0
    for u in range(n - 2, -1, -1):
        inv = 1.0 / cs[u + 1]
        for i in range(K):
            acc = 0.0
            for j in range(K):
                acc += Am[i, j] * B[u + 1, j] * beta[u + 1, j]
            v = acc * inv
            if not np.isfinite(v):
                failed[s] = True
                return
            beta[u, i] = v
    # statistics: the sequence succeeded, nothing below can fail
    log_lik[s] = ll
    for u in range(n):
        t = t0 + u
        tot = 0.0
        for k in range(K):
            v = alpha[u, k] * beta[u, k]
            lb[k] = v
            tot += v
        for k in range(K):
            lb[k] /= tot                         # gamma_t(k)
            weight[k] += lb[k]
        if u == 0:
            for k in range(K):
                first[s, k] = lb[k]
        for i in range(R):
            zrow[i] = X[t, i]
        for i in range(Dy):
            zrow[R + i] = y[t, i]
        for i in range(P):
            zi = zrow[i]
            for j in range(i + 1):
                zz = zi * zrow[j]
                for k in range(K):
                    g[k, i, j] += lb[k] * zz
    for u in range(n - 1):
        inv = 1.0 / cs[u + 1]
        for i in range(K):
            ai = alpha[u, i] * inv
            for j in range(K):
                counts[s, i, j] += ai * Am[i, j] * B[u + 1, j] * beta[u + 1, j]


@njit(cache=True)
def _fused_chunk(c, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                 log_lik, first, counts, gram, weight, failed):
    n_seq, K = log_pi.shape
    s0 = c * SEQUENCES_PER_CHUNK
    s1 = min(n_seq, s0 + SEQUENCES_PER_CHUNK)
    longest = 1
    for s in range(s0, s1):
        longest = max(longest, offsets[s + 1] - offsets[s])
    Dy = y.shape[1]
    P = X.shape[1] + Dy
    # scratch of the chunk, reused by its sequences
    alpha = np.empty((longest, K))
    beta = np.empty((longest, K))
    B = np.empty((longest, K))
    cs = np.empty(longest)
    r = np.empty(Dy)
    lb = np.empty(K)
    zrow = np.empty(P)
    g = gram[c]
    for s in range(s0, s1):
        _fused_sequence(s, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                        alpha, beta, B, cs, r, lb, zrow, g,
                        log_lik, first, counts, weight[c], failed)


@njit(cache=True)
def _chunk_outputs(n_seq, K, P):
    n_chunks = (n_seq + SEQUENCES_PER_CHUNK - 1) // SEQUENCES_PER_CHUNK
    log_lik = np.zeros(n_seq)
    first = np.zeros((n_seq, K))
    counts = np.zeros((n_seq, K, K))
    gram = np.zeros((n_chunks, K, P, P))
    weight = np.zeros((n_chunks, K))
    failed = np.zeros(n_seq, dtype=np.bool_)
    return n_chunks, log_lik, first, counts, gram, weight, failed


@njit(cache=True)
def reduce_chunks(gram, weight):
    """The per-chunk sums gram (n_chunks, K, P, P) (lower triangles) and weight (n_chunks, K)
    added in chunk order, whatever thread computed which chunk (so the sums are the same bits for
    any number of threads); returns the symmetric G (K, P, P) and w (K,)."""
    n_chunks, K, P, _ = gram.shape
    G = np.zeros((K, P, P))
    w = np.zeros(K)
    for c in range(n_chunks):
        for k in range(K):
            w[k] += weight[c, k]
            for i in range(P):
                for j in range(i + 1):
                    G[k, i, j] += gram[c, k, i, j]
    for k in range(K):
        for i in range(P):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G, w


@njit(cache=True, nogil=True)
def fused_em_statistics_range(c0, c1, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                              log_lik, first, counts, gram, weight, failed):
    """The chunks c0 .. c1-1 of ``fused_em_statistics``, into its per-sequence outputs and the
    per-chunk sums ``gram`` (n_chunks, K, P, P) and ``weight`` (n_chunks, K)."""
    for c in range(c0, c1):
        _fused_chunk(c, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                     log_lik, first, counts, gram, weight, failed)


def _fused(threads, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    n_chunks, log_lik, first, counts, gram, weight, failed = _chunk_outputs(
        log_pi.shape[0], log_pi.shape[1], X.shape[1] + y.shape[1])

    def task(c0, c1):
        fused_em_statistics_range(c0, c1, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets,
                                  log_lik, first, counts, gram, weight, failed)

    split_over_threads(task, n_chunks, threads)
    G, w = reduce_chunks(gram, weight)
    return log_lik, first, counts, G, w, failed


def fused_em_statistics(log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    """EM statistics of every sequence, the chunks of sequences split over
    ``numba.get_num_threads()`` threads.

    Parameters
    ----------
    log_pi : (S, K)        log initial probabilities
    A : (M, K, K)          transition matrices (probabilities); sequence s uses A[seq_matrix[s]]
    y : (T, Dy), X : (T, R) targets and regressors of every step
    Aem : (K, Dy, R), Linv : (K, Dy, Dy) (inverse lower Cholesky factors), const : (K,)
    offsets : (S + 1,)

    Returns
    -------
    log_lik (S,), first (S, K) p(rho_1 | data), counts (S, K, K) expected transition counts per
    sequence, gram (K, P, P) sum_t gamma_t(k) z_t z_t^T with z = [x, y], weight (K,)
    sum_t gamma_t(k), failed (S,) -- the failed sequences contribute nothing to any of them.
    """
    return _fused(True, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets)


def fused_em_statistics_serial(log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    """``fused_em_statistics`` on the calling thread (small batches); the same numbers."""
    return _fused(False, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets)


@njit(cache=True)
def emission_log_likelihoods(y, X, Aem, Linv, const):
    """log b_t(k) of every row, (T, K): the exact-fallback rows of failed sequences."""
    T = y.shape[0]
    K = Aem.shape[0]
    out = np.empty((T, K))
    r = np.empty(y.shape[1])
    lb = np.empty(K)
    for t in range(T):
        _emission_row(y, X, t, Aem, Linv, const, r, lb)
        for k in range(K):
            out[t, k] = lb[k]
    return out
