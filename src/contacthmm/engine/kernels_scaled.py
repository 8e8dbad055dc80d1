"""Fast fused E-step kernels (private; used by ``contacthmm.engine.messages.smooth``).

Inputs and outputs are in log space; inside a step the recursion runs on normalised
probabilities with the emission log-likelihoods shifted by their per-step maximum
(b~_t(k) = exp(log b_t(k) - max_k log b_t(k)), so the most likely mode has b~ = 1), the scheme
of dynamax's ``hmm_filter``.  That costs K exponentials per step instead of K^2 log-sum-exps.
The per-step log normaliser log c_t + max_k log b_t(k) is exact, so the log-likelihood is the
same as the pure log-space recursion's.

A sequence whose scaled recursion underflows (every reachable mode has a relative likelihood
below the smallest double) or whose backward messages overflow is flagged in ``failed``; the
caller recomputes it with the pure log-space kernels of ``kernels.py``.  No NaN reaches the
caller either way.

Each kernel comes in a parallel (over sequences) and a serial version: below
``PARALLEL_MIN_STEPS`` steps the serial one runs.  On an idle 2-core machine the parallel
kernel is still about 2x faster there (a fraction of a millisecond either way), but when the
cores are busy (joblib workers, other jobs) a thread pool was seen 10-100x slower than
one thread; small batches take the predictable path (``benchmarks/bench_engine.py`` prints
both).

Both versions run one compiled function, over a range of sequences, that releases the GIL
(``nogil``): the serial one calls it once on the calling thread, the parallel one calls it on
contiguous ranges from ``numba.get_num_threads()`` threads
(:func:`contacthmm.engine.threads.split_over_threads`).  A
``prange`` twin would compile the whole kernel a second time (a parallel function links and
optimises every function it calls anew, and types its loop index differently), which made the
first run after installing several seconds longer for each kernel; the ranges write disjoint
rows, so the results do not depend on the number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.threads import split_over_threads

#: Batches with fewer steps than this run on one thread.
PARALLEL_MIN_STEPS = 20_000


@njit(cache=True)
def _shifted_emissions(log_lik, t, B, u):
    """B[u] = exp(log_lik[t] - max); returns the max (-inf or inf: the row is unusable)."""
    mx = -np.inf
    for k in range(log_lik.shape[1]):
        if log_lik[t, k] > mx:
            mx = log_lik[t, k]
    if np.isfinite(mx):
        for k in range(log_lik.shape[1]):
            B[u, k] = np.exp(log_lik[t, k] - mx)
    return mx


@njit(cache=True)
def _normalize_step(alpha, t, tot, mx, cs, u, log_c):
    """Normalise alpha[t] by its sum ``tot``; record the scaled and the log normaliser.
    False when the sum under- or overflowed (the sequence needs the log-space path)."""
    if not (tot > 0.0) or not np.isfinite(tot):
        return False
    inv = 1.0 / tot
    for k in range(alpha.shape[1]):
        alpha[t, k] *= inv
    cs[u] = tot
    log_c[t] = np.log(tot) + mx
    return True


@njit(cache=True)
def _dense_sequence(s, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward,
                    alpha, gamma, log_c, counts, failed):
    """The fused E-step of sequence s (writes into the output arrays)."""
    K = log_lik.shape[1]
    t0 = offsets[s]
    t1 = offsets[s + 1]
    tr0 = t0 - s
    n = t1 - t0
    B = np.empty((n, K))
    cs = np.empty(n)
    beta = np.empty((n, K))
    ok = True
    # forward
    for u in range(n):
        t = t0 + u
        mx = _shifted_emissions(log_lik, t, B, u)
        if not np.isfinite(mx):
            ok = False
            break
        tot = 0.0
        if u == 0:
            for k in range(K):
                v = np.exp(log_pi[s, k]) * B[u, k]
                alpha[t, k] = v
                tot += v
        else:
            Am = A[a_idx[tr0 + u - 1]]
            for j in range(K):
                acc = 0.0
                for i in range(K):
                    acc += alpha[t - 1, i] * Am[i, j]
                v = acc * B[u, j]
                alpha[t, j] = v
                tot += v
        if not _normalize_step(alpha, t, tot, mx, cs, u, log_c):
            ok = False
            break
    if not ok:
        failed[s] = True
        return
    if not do_backward:
        return
    # backward, marginals, pairwise
    for k in range(K):
        beta[n - 1, k] = 1.0
    for u in range(n - 2, -1, -1):
        r = tr0 + u
        Am = A[a_idx[r]]
        inv = 1.0 / cs[u + 1]
        for i in range(K):
            acc = 0.0
            for j in range(K):
                acc += Am[i, j] * B[u + 1, j] * beta[u + 1, j]
            beta[u, i] = acc * inv
            if not np.isfinite(beta[u, i]):
                ok = False
    if not ok:
        failed[s] = True
        return
    for u in range(n):
        t = t0 + u
        tot = 0.0
        for k in range(K):
            g = alpha[t, k] * beta[u, k]
            gamma[t, k] = g
            tot += g
        for k in range(K):
            gamma[t, k] /= tot
    for u in range(n - 1):
        t = t0 + u
        r = tr0 + u
        Am = A[a_idx[r]]
        inv = 1.0 / cs[u + 1]
        o = r if per_step_counts else t0 - tr0  # == s, typed like r
        for i in range(K):
            ai = alpha[t, i] * inv
            for j in range(K):
                counts[o, i, j] += ai * Am[i, j] * B[u + 1, j] * beta[u + 1, j]


def _dense_outputs(n_seq, T, K, per_step_counts):
    n_tr = T - n_seq
    counts = np.zeros((n_tr if per_step_counts else n_seq, K, K))
    return np.zeros((T, K)), np.zeros((T, K)), np.zeros(T), counts, np.zeros(n_seq, dtype=np.bool_)


@njit(cache=True, nogil=True)
def dense_smooth_range(s0, s1, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward,
                       alpha, gamma, log_c, counts, failed):
    """The fused dense E-step of the sequences s0 .. s1-1, into the output arrays."""
    for s in range(s0, s1):
        _dense_sequence(s, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward,
                        alpha, gamma, log_c, counts, failed)


def _dense(threads, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward):
    n_seq = offsets.shape[0] - 1
    alpha, gamma, log_c, counts, failed = _dense_outputs(n_seq, log_lik.shape[0], log_lik.shape[1], per_step_counts)

    def task(s0, s1):
        dense_smooth_range(s0, s1, log_pi, A, a_idx, log_lik, offsets, bool(per_step_counts), bool(do_backward),
                           alpha, gamma, log_c, counts, failed)

    split_over_threads(task, n_seq, threads)
    return alpha, log_c, gamma, counts, failed


def dense_smooth(log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward):
    """Forward, backward, marginals and pairwise counts for dense transitions, the sequences
    split over ``numba.get_num_threads()`` threads.

    ``A`` holds the transition matrices as probabilities (M, K, K).  With ``do_backward``
    false only the forward pass runs (``gamma`` and ``counts`` stay zero).  Returns
    ``(filtered (T,K), log_c (T,), gamma (T,K), counts, failed (S,))`` where ``counts`` is
    (n_transitions, K, K) if ``per_step_counts`` else (S, K, K) (summed per sequence).
    """
    return _dense(True, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward)


def dense_smooth_serial(log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward):
    """``dense_smooth`` on the calling thread (small batches, see the module docstring)."""
    return _dense(False, log_pi, A, a_idx, log_lik, offsets, per_step_counts, do_backward)


@njit(cache=True)
def _ee_sequence(s, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward,
                 alpha, gamma, log_c, q_term, q_init, failed):
    """The fused entry-exit E-step of sequence s (writes into the output arrays)."""
    K = log_lik.shape[1]
    t0 = offsets[s]
    t1 = offsets[s + 1]
    tr0 = t0 - s
    n = t1 - t0
    B = np.empty((n, K))
    cs = np.empty(n)
    beta = np.empty((n, K))
    e = np.empty((max(n - 1, 1), K))
    st = np.empty((max(n - 1, 1), K))
    ini = np.empty((max(n - 1, 1), K))
    ok = True
    for u in range(n):
        t = t0 + u
        mx = _shifted_emissions(log_lik, t, B, u)
        if not np.isfinite(mx):
            ok = False
            break
        tot = 0.0
        if u == 0:
            for k in range(K):
                v = np.exp(log_pi[s, k]) * B[u, k]
                alpha[t, k] = v
                tot += v
        else:
            r = tr0 + u - 1
            leave = 0.0
            for k in range(K):
                e[u - 1, k] = np.exp(log_e[r, k])
                st[u - 1, k] = np.exp(log_stay[r, k])
                ini[u - 1, k] = np.exp(log_init[r, k])
                leave += alpha[t - 1, k] * e[u - 1, k]
            for j in range(K):
                v = (alpha[t - 1, j] * st[u - 1, j] + ini[u - 1, j] * leave) * B[u, j]
                alpha[t, j] = v
                tot += v
        if not _normalize_step(alpha, t, tot, mx, cs, u, log_c):
            ok = False
            break
    if not ok:
        failed[s] = True
        return
    if not do_backward:
        return
    for k in range(K):
        beta[n - 1, k] = 1.0
    for u in range(n - 2, -1, -1):
        inv = 1.0 / cs[u + 1]
        enter = 0.0
        for j in range(K):
            enter += ini[u, j] * B[u + 1, j] * beta[u + 1, j]
        leave = 0.0
        for i in range(K):
            leave += alpha[t0 + u, i] * e[u, i]
        r = tr0 + u
        for i in range(K):
            beta[u, i] = (st[u, i] * B[u + 1, i] * beta[u + 1, i] + e[u, i] * enter) * inv
            if not np.isfinite(beta[u, i]):
                ok = False
            q_term[r, i] = alpha[t0 + u, i] * e[u, i] * enter * inv
        for j in range(K):
            q_init[r, j] = leave * ini[u, j] * B[u + 1, j] * beta[u + 1, j] * inv
    if not ok:
        failed[s] = True
        return
    for u in range(n):
        t = t0 + u
        tot = 0.0
        for k in range(K):
            g = alpha[t, k] * beta[u, k]
            gamma[t, k] = g
            tot += g
        for k in range(K):
            gamma[t, k] /= tot


def _ee_outputs(n_seq, T, K):
    n_tr = T - n_seq
    return (np.zeros((T, K)), np.zeros((T, K)), np.zeros(T), np.zeros((n_tr, K)), np.zeros((n_tr, K)),
            np.zeros(n_seq, dtype=np.bool_))


@njit(cache=True, nogil=True)
def ee_smooth_range(s0, s1, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward,
                    alpha, gamma, log_c, q_term, q_init, failed):
    """The fused entry-exit E-step of the sequences s0 .. s1-1, into the output arrays."""
    for s in range(s0, s1):
        _ee_sequence(s, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward,
                     alpha, gamma, log_c, q_term, q_init, failed)


def _ee(threads, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward):
    n_seq = offsets.shape[0] - 1
    alpha, gamma, log_c, q_term, q_init, failed = _ee_outputs(n_seq, log_lik.shape[0], log_lik.shape[1])

    def task(s0, s1):
        ee_smooth_range(s0, s1, log_pi, log_e, log_stay, log_init, log_lik, offsets, bool(do_backward),
                        alpha, gamma, log_c, q_term, q_init, failed)

    split_over_threads(task, n_seq, threads)
    return alpha, log_c, gamma, q_term, q_init, failed


def ee_smooth(log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward):
    """Forward, backward, marginals and termination statistics for entry-exit transitions, the
    sequences split over ``numba.get_num_threads()`` threads.

    Returns ``(filtered (T,K), log_c (T,), gamma (T,K), q_term (n_tr,K), q_init (n_tr,K),
    failed (S,))`` with q_term[r, i] = p(rho_t=i, eps_t=1 | data) and
    q_init[r, j] = p(eps_t=1, rho_t+1=j | data).
    """
    return _ee(True, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward)


def ee_smooth_serial(log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward):
    """``ee_smooth`` on the calling thread (small batches)."""
    return _ee(False, log_pi, log_e, log_stay, log_init, log_lik, offsets, do_backward)
