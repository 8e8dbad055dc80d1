"""One fused EM kernel per chunk of sequences: emission densities, scaled forward-backward and
the sufficient statistics of every M-step, without (T, K) arrays (private; used by
``contacthmm.engine.em_stats``).

The kernel is a template (:data:`FUSED_TEMPLATE`) into which an emission's two rows are
spliced (:mod:`contacthmm.engine.generated`): its log-density row
``log_density(y, t, X, p_1, ..., p_n, k, r)`` and its statistics row
``statistics(y, t, X, p_1, ..., p_n, gamma, G, scratch)``, which adds step t's sufficient
statistics given the posterior gamma_t (K,) into the lower triangles of the part's
accumulator G (K, Q, Q).  For dense transitions (one matrix per sequence: stationary or per
mass setting) each sequence is processed once:

1. log b_t(k) from the log-density row, shifted by its per-step maximum and exponentiated
   (K exponentials per step), as in ``kernels_scaled``;
2. the scaled forward recursion alpha_t = (alpha_t-1 A) * b~_t / c_t and the scaled backward
   recursion beta_t = A (b~_t+1 * beta_t+1) / c_t+1, in scratch buffers of the chunk;
3. gamma_t = alpha_t * beta_t (normalised) is used at once and not stored (unless asked for):
   the weights n_k += gamma_t(k), the first-step posteriors, the statistics row, and the
   expected transition counts sum_t alpha_t(i) A_ij b~_t+1(j) beta_t+1(j) / c_t+1 of the
   sequence.

The linear-Gaussian emission y_t | rho_t = k ~ N(A_k x_t, Sigma_k) (the ARHMMs' residual; with
x_t = [1] the full-covariance Gaussian of ``GaussianHMM``) is one instance:
:func:`fused_em_statistics` runs the template with the rows of
:mod:`contacthmm.parts.rows_gaussian` (the Gram sums G_k += gamma_t(k) z_t z_t^T of
z_t = [x_t, y_t]); any other emission whose row declares both functions runs
:func:`row_em_statistics`.

A sequence whose scaled recursion under- or overflows is flagged in ``failed`` and adds
nothing: the caller recomputes it in log space.  Statistics are summed per chunk of
``SEQUENCES_PER_CHUNK`` consecutive sequences and the chunks added in order afterwards, so the
result is the same for any number of threads.

The kernel is one compiled function over a range of chunks that releases the GIL (``nogil``):
the threaded entry points run contiguous ranges of chunks on ``numba.get_num_threads()`` Python
threads (:func:`contacthmm.engine.threads.split_over_threads`), the serial ones the whole range
on the calling thread.  No OpenMP (``prange``) thread is started (libgomp's workers keep
spinning after a parallel loop and take a core from the engine's next threaded kernel), and one
compiled copy serves both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine import generated
from contacthmm.engine.threads import split_over_threads
from contacthmm.parts.rows_gaussian import residual_gaussian_row, residual_gram_statistics, residual_log_density

#: Consecutive sequences per chunk (one task of a thread, one set of scratch buffers and one
#: partial sum of the statistics).
SEQUENCES_PER_CHUNK = 32

#: The fused kernel: ``{row}`` the emission's log-density row, ``{stats}`` its statistics row.
#: ``gamma_out`` is (T, K) to keep the per-step posteriors (a part whose M-step needs them
#: besides its statistics), else (0, K).
FUSED_TEMPLATE = generated.Template("fused_em_statistics_range", '''
@njit(cache={cache}, nogil=True)
def _fused_sequence(s, log_pi, A, seq_matrix, y, X, {params}offsets, alpha, beta, B, cs, r, lb, scratch, g,
                    log_lik, first, counts, weight, failed, gamma_out):
    K = log_pi.shape[1]
    t0 = offsets[s]
    n = offsets[s + 1] - t0
    Am = A[seq_matrix[s]]
    ll = 0.0
    # forward (scaled)
    for u in range(n):
        t = t0 + u
        mx = -np.inf
        for k in range(K):
            v = {row}(y, t, X, {params}k, r)
            lb[k] = v
            if v > mx:
                mx = v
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
    keep = gamma_out.shape[0] > 0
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
        if keep:
            for k in range(K):
                gamma_out[t, k] = lb[k]
        {stats}(y, t, X, {params}lb, g, scratch)
    for u in range(n - 1):
        inv = 1.0 / cs[u + 1]
        for i in range(K):
            ai = alpha[u, i] * inv
            for j in range(K):
                counts[s, i, j] += ai * Am[i, j] * B[u + 1, j] * beta[u + 1, j]


@njit(cache={cache}, nogil=True)
def fused_em_statistics_range(c0, c1, log_pi, A, seq_matrix, y, X, {params}offsets,
                              log_lik, first, counts, gram, weight, failed, gamma_out):
    """The chunks c0 .. c1-1 of the fused kernel, into its per-sequence outputs and the
    per-chunk sums ``gram`` (n_chunks, K, Q, Q) and ``weight`` (n_chunks, K)."""
    n_seq, K = log_pi.shape
    Dy = y.shape[1]
    for c in range(c0, c1):
        s0 = c * SEQUENCES_PER_CHUNK
        s1 = min(n_seq, s0 + SEQUENCES_PER_CHUNK)
        longest = 1
        for s in range(s0, s1):
            longest = max(longest, offsets[s + 1] - offsets[s])
        # scratch of the chunk, reused by its sequences
        alpha = np.empty((longest, K))
        beta = np.empty((longest, K))
        B = np.empty((longest, K))
        cs = np.empty(longest)
        r = np.empty(Dy)
        lb = np.empty(K)
        scratch = np.empty(X.shape[1] + Dy + K)
        g = gram[c]
        for s in range(s0, s1):
            _fused_sequence(s, log_pi, A, seq_matrix, y, X, {params}offsets, alpha, beta, B, cs, r, lb, scratch, g,
                            log_lik, first, counts, weight[c], failed, gamma_out)
''', imports="from contacthmm.engine.kernels_fused import SEQUENCES_PER_CHUNK\n")

#: The statistics row over given posteriors (the sequences the fused kernel flagged, whose
#: posteriors come from the log-space recursion).
STATISTICS_TEMPLATE = generated.Template("posterior_statistics", '''
@njit(cache={cache}, nogil=True)
def posterior_statistics(y, X, {params}gamma, G):
    """G += the statistics row {stats} of every step t given gamma[t] (lower triangles)."""
    scratch = np.empty(X.shape[1] + y.shape[1] + gamma.shape[1])
    for t in range(y.shape[0]):
        {stats}(y, t, X, {params}gamma[t], G, scratch)
''')


@njit(cache=True)
def _chunk_outputs(n_seq, K, Q):
    n_chunks = (n_seq + SEQUENCES_PER_CHUNK - 1) // SEQUENCES_PER_CHUNK
    log_lik = np.zeros(n_seq)
    first = np.zeros((n_seq, K))
    counts = np.zeros((n_seq, K, K))
    gram = np.zeros((n_chunks, K, Q, Q))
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


def symmetric_from_lower(G: np.ndarray) -> np.ndarray:
    """The stack of symmetric matrices (K, Q, Q) whose lower triangles are those of ``G``."""
    lower = np.tril(G)
    return lower + np.tril(G, -1).transpose(0, 2, 1)


def _rows_of(row: dict) -> tuple:
    return row["log_density"], row["statistics"]


def _run(rows, params, Q, threads, log_pi, A, seq_matrix, y, X, offsets, keep_gamma=False):
    n_chunks, log_lik, first, counts, gram, weight, failed = _chunk_outputs(log_pi.shape[0], log_pi.shape[1], Q)
    gamma = np.zeros((len(y) if keep_gamma else 0, log_pi.shape[1]))
    kernel = generated.kernel(rows, len(params), FUSED_TEMPLATE)

    def task(c0, c1):
        kernel(c0, c1, log_pi, A, seq_matrix, y, X, *params, offsets, log_lik, first, counts, gram, weight, failed,
               gamma)

    split_over_threads(task, n_chunks, threads)
    G, w = reduce_chunks(gram, weight)
    return log_lik, first, counts, G, w, failed, (gamma if keep_gamma else None)


def row_em_statistics(row: dict, threads: bool, log_pi, A, seq_matrix, y, X, offsets, keep_gamma: bool = False):
    """EM statistics of every sequence by the fused kernel generated from an emission's row
    (``"log_density"``, ``"statistics"``, ``"statistics_size"`` Q and ``"parameters"``).

    Parameters
    ----------
    row : dict
        The emission's ``row_parameters()``.
    threads : bool
        Split the chunks of sequences over ``numba.get_num_threads()`` threads (large batches).
    log_pi : (S, K), A : (M, K, K) probabilities, seq_matrix : (S,) ints, y : (T, Dy), X : (T, R),
    offsets : (S + 1,)
    keep_gamma : bool
        Also return the per-step posteriors gamma (T, K).

    Returns
    -------
    log_lik (S,), first (S, K), counts (S, K, K), G (K, Q, Q) the statistics (symmetric), weight
    (K,) sum_t gamma_t(k), failed (S,), gamma (T, K) or None -- the failed sequences
    contribute nothing to any of them.
    """
    return _run(_rows_of(row), generated.row_arguments(row), int(row["statistics_size"]), threads, log_pi, A,
                seq_matrix, y, X, offsets, keep_gamma)


def posterior_statistics(row: dict, y, X, gamma) -> np.ndarray:
    """The row's statistics (K, Q, Q), symmetric, of steps y (T, Dy), X (T, R) given their
    posteriors gamma (T, K) (the log-space recomputation of flagged sequences)."""
    params = generated.row_arguments(row)
    G = np.zeros((gamma.shape[1], int(row["statistics_size"]), int(row["statistics_size"])))
    generated.kernel(_rows_of(row), len(params), STATISTICS_TEMPLATE)(
        np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(X, dtype=float), *params,
        np.ascontiguousarray(gamma, dtype=float), G)
    return symmetric_from_lower(G)


def gaussian_row(Aem, Linv, const) -> dict:
    """The rows of the linear-Gaussian emission (:mod:`contacthmm.parts.rows_gaussian`) as the
    template takes them: the Gram statistics of z = [x, y], Q = R + Dy."""
    return {"row": "residual-gaussian", "log_density": residual_gaussian_row, "statistics": residual_gram_statistics,
            "statistics_size": Aem.shape[1] + Aem.shape[2], "n_modes": Aem.shape[0], "parameters": (Aem, Linv, const)}


_GAUSSIAN_ROWS = (residual_gaussian_row, residual_gram_statistics)


def _gaussian(threads, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    return _run(_GAUSSIAN_ROWS, (Aem, Linv, const), X.shape[1] + y.shape[1], threads, log_pi, A, seq_matrix, y, X,
                offsets)[:6]


def fused_em_statistics(log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    """EM statistics of every sequence with the linear-Gaussian emission (the template's
    instance with the rows of :mod:`contacthmm.parts.rows_gaussian`), the chunks of sequences
    split over ``numba.get_num_threads()`` threads.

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
    return _gaussian(True, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets)


def fused_em_statistics_serial(log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets):
    """``fused_em_statistics`` on the calling thread (small batches); the same numbers."""
    return _gaussian(False, log_pi, A, seq_matrix, y, X, Aem, Linv, const, offsets)


@njit(cache=True)
def emission_log_likelihoods(y, X, Aem, Linv, const):
    """log b_t(k) of every row, (T, K), by the residual-Gaussian row: the exact-fallback rows of
    failed sequences."""
    T = y.shape[0]
    K = Aem.shape[0]
    out = np.empty((T, K))
    r = np.empty(y.shape[1])
    for t in range(T):
        for k in range(K):
            out[t, k] = residual_log_density(y, t, X, t, Aem, Linv, const, k, r)
    return out
