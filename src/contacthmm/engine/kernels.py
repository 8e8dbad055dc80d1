"""numba kernels of the message-passing engine (private; use ``contacthmm.engine.messages``).

All recursions run on log probabilities over many sequences at once. Sequences of different
lengths are concatenated along time: sequence ``s`` covers rows ``offsets[s]:offsets[s+1]`` of
the per-step arrays, and its ``T_s - 1`` transitions are rows ``toffsets[s]:toffsets[s+1]`` of
the per-transition arrays (``toffsets[s] = offsets[s] - s``).

Dense kernels take a stack of log transition matrices ``log_A`` (M, K, K) and, for every
transition row, the index of its matrix (``a_idx``): M = 1 for a stationary chain, one matrix
per sequence for mass-dependent chains, one per step for state-dependent ones.  Entry-exit
kernels take per-step log termination ``log_e``/``log_stay`` (= log(1 - e)) and log initiation
``log_init``, all (n_transitions, K), and cost O(K) per step.

Each recursion is one compiled function over a range of sequences that releases the GIL
(``nogil``, the ``*_range`` functions); its Python wrapper allocates the outputs and runs
contiguous ranges on ``numba.get_num_threads()`` Python threads
(:func:`contacthmm.engine.threads.split_over_threads`), or the whole batch on the calling thread
below ``kernels_scaled.PARALLEL_MIN_STEPS`` steps (a thread hand-off costs more than a small
batch).  No OpenMP (``prange``) thread is started: libgomp's workers keep spinning after a
parallel loop and take a core from the engine's next threaded kernel, and a ``prange`` kernel
is a second compiled copy of the loop.  Every sequence writes only its own rows, so any split
gives the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.kernels_scaled import PARALLEL_MIN_STEPS
from contacthmm.engine.threads import split_over_threads

NEG_INF = -np.inf


def _over_sequences(task, offsets) -> None:
    """``task(s0, s1)`` over every sequence: split over the threads for a batch of at least
    ``PARALLEL_MIN_STEPS`` steps and two sequences, else on the calling thread."""
    n_seq = offsets.shape[0] - 1
    split_over_threads(task, n_seq, int(offsets[-1]) >= PARALLEL_MIN_STEPS and n_seq > 1)


@njit(cache=True, inline="always")
def _lse2(a, b):
    if a == NEG_INF:
        return b
    if b == NEG_INF:
        return a
    if a > b:
        return a + np.log1p(np.exp(b - a))
    return b + np.log1p(np.exp(a - b))


@njit(cache=True)
def _lse_vec(v):
    m = NEG_INF
    for i in range(v.shape[0]):
        if v[i] > m:
            m = v[i]
    if m == NEG_INF:
        return NEG_INF
    s = 0.0
    for i in range(v.shape[0]):
        s += np.exp(v[i] - m)
    return m + np.log(s)


# --------------------------------------------------------------------------------------
# dense transitions
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def dense_forward_range(s0, s1, log_pi, log_A, a_idx, log_lik, offsets, log_alpha, log_c):
    """The sequences s0 .. s1-1 of ``dense_forward``, into its outputs (log_alpha, log_c)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        tmp = np.empty(K)
        for k in range(K):
            tmp[k] = log_pi[s, k] + log_lik[t0, k]
        c = _lse_vec(tmp)
        log_c[t0] = c
        for k in range(K):
            log_alpha[t0, k] = tmp[k] - c
        for t in range(t0 + 1, t1):
            A = log_A[a_idx[tr0 + t - 1 - t0]]
            for j in range(K):
                acc = NEG_INF
                for i in range(K):
                    acc = _lse2(acc, log_alpha[t - 1, i] + A[i, j])
                tmp[j] = acc + log_lik[t, j]
            c = _lse_vec(tmp)
            log_c[t] = c
            for k in range(K):
                log_alpha[t, k] = tmp[k] - c


def dense_forward(log_pi, log_A, a_idx, log_lik, offsets):
    """Normalised log forward messages.

    Returns ``log_alpha`` (T_total, K) with ``log_alpha[t] = log p(rho_t | x_1..t)`` (the
    filter) and ``log_c`` (T_total,) with ``log_c[t] = log p(x_t | x_1..t-1)``; the sequence
    log-likelihood is the sum of ``log_c`` over its rows.
    """
    T, K = log_lik.shape
    log_alpha = np.empty((T, K))
    log_c = np.empty(T)

    def task(s0, s1):
        dense_forward_range(s0, s1, log_pi, log_A, a_idx, log_lik, offsets, log_alpha, log_c)

    _over_sequences(task, offsets)
    return log_alpha, log_c


@njit(cache=True, nogil=True)
def dense_backward_range(s0, s1, log_A, a_idx, log_lik, log_c, offsets, log_beta):
    """The sequences s0 .. s1-1 of ``dense_backward``, into its outputs (log_beta)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        tmp = np.empty(K)
        for k in range(K):
            log_beta[t1 - 1, k] = 0.0
        for t in range(t1 - 2, t0 - 1, -1):
            A = log_A[a_idx[tr0 + t - t0]]
            for j in range(K):
                tmp[j] = log_lik[t + 1, j] + log_beta[t + 1, j]
            for i in range(K):
                acc = NEG_INF
                for j in range(K):
                    acc = _lse2(acc, A[i, j] + tmp[j])
                log_beta[t, i] = acc - log_c[t + 1]


def dense_backward(log_A, a_idx, log_lik, log_c, offsets):
    """Log backward messages scaled by the forward normalisers ``log_c``.

    ``log_beta[t] = log p(x_t+1..T | rho_t) - sum_{u>t} log_c[u]``, so that
    ``log_alpha + log_beta`` is the log smoothed marginal.
    """
    log_beta = np.empty(log_lik.shape)

    def task(s0, s1):
        dense_backward_range(s0, s1, log_A, a_idx, log_lik, log_c, offsets, log_beta)

    _over_sequences(task, offsets)
    return log_beta


@njit(cache=True)
def dense_pairwise(log_A, a_idx, log_lik, log_alpha, log_beta, log_c, offsets, xi_idx, n_slots):
    """Expected transition counts: ``out[xi_idx[r]] += p(rho_t=i, rho_t+1=j | data)``.

    With ``xi_idx = a_idx`` this sums counts per transition matrix; with
    ``xi_idx = arange(n_transitions)`` it returns every step's pairwise marginal.
    """
    n_seq = offsets.shape[0] - 1
    K = log_lik.shape[1]
    out = np.zeros((n_slots, K, K))
    for s in range(n_seq):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        for t in range(t0, t1 - 1):
            r = tr0 + t - t0
            A = log_A[a_idx[r]]
            o = xi_idx[r]
            for i in range(K):
                ai = log_alpha[t, i]
                if ai == NEG_INF:
                    continue
                for j in range(K):
                    v = ai + A[i, j] + log_lik[t + 1, j] + log_beta[t + 1, j] - log_c[t + 1]
                    if v > NEG_INF:
                        out[o, i, j] += np.exp(v)
    return out


@njit(cache=True, nogil=True)
def dense_viterbi_range(s0, s1, log_pi, log_A, a_idx, log_lik, offsets, path, best):
    """The sequences s0 .. s1-1 of ``dense_viterbi``, into its outputs (path, best)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        n = t1 - t0
        delta = np.empty((n, K))
        back = np.zeros((n, K), dtype=np.int64)
        for k in range(K):
            delta[0, k] = log_pi[s, k] + log_lik[t0, k]
        for u in range(1, n):
            A = log_A[a_idx[tr0 + u - 1]]
            for j in range(K):
                m = NEG_INF
                arg = 0
                for i in range(K):
                    v = delta[u - 1, i] + A[i, j]
                    if v > m:
                        m = v
                        arg = i
                delta[u, j] = m + log_lik[t0 + u, j]
                back[u, j] = arg
        m = NEG_INF
        arg = 0
        for k in range(K):
            if delta[n - 1, k] > m:
                m = delta[n - 1, k]
                arg = k
        best[s] = m
        path[t1 - 1] = arg
        for u in range(n - 1, 0, -1):
            arg = back[u, arg]
            path[t0 + u - 1] = arg


def dense_viterbi(log_pi, log_A, a_idx, log_lik, offsets):
    """Most probable mode path of every sequence and its joint log probability."""
    path = np.empty(log_lik.shape[0], dtype=np.int64)
    best = np.empty(offsets.shape[0] - 1)

    def task(s0, s1):
        dense_viterbi_range(s0, s1, log_pi, log_A, a_idx, log_lik, offsets, path, best)

    _over_sequences(task, offsets)
    return path, best


# --------------------------------------------------------------------------------------
# entry-exit transitions: A_t = diag(1 - e_t) + e_t init_t^T, O(K) per step
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def ee_forward_range(s0, s1, log_pi, log_e, log_stay, log_init, log_lik, offsets, log_alpha, log_c):
    """The sequences s0 .. s1-1 of ``ee_forward``, into its outputs (log_alpha, log_c)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        tmp = np.empty(K)
        for k in range(K):
            tmp[k] = log_pi[s, k] + log_lik[t0, k]
        c = _lse_vec(tmp)
        log_c[t0] = c
        for k in range(K):
            log_alpha[t0, k] = tmp[k] - c
        for t in range(t0 + 1, t1):
            r = tr0 + t - 1 - t0
            leave = NEG_INF
            for i in range(K):
                leave = _lse2(leave, log_alpha[t - 1, i] + log_e[r, i])
            for j in range(K):
                tmp[j] = _lse2(log_alpha[t - 1, j] + log_stay[r, j], leave + log_init[r, j]) + log_lik[t, j]
            c = _lse_vec(tmp)
            log_c[t] = c
            for k in range(K):
                log_alpha[t, k] = tmp[k] - c


def ee_forward(log_pi, log_e, log_stay, log_init, log_lik, offsets):
    """Normalised log forward messages for entry-exit transitions (see ``dense_forward``).

    alpha_t+1(j) = b_j(x_t+1) [alpha_t(j) (1 - e_t(j)) + init_t(j) sum_i alpha_t(i) e_t(i)]
    """
    T, K = log_lik.shape
    log_alpha = np.empty((T, K))
    log_c = np.empty(T)

    def task(s0, s1):
        ee_forward_range(s0, s1, log_pi, log_e, log_stay, log_init, log_lik, offsets, log_alpha, log_c)

    _over_sequences(task, offsets)
    return log_alpha, log_c


@njit(cache=True, nogil=True)
def ee_backward_range(s0, s1, log_e, log_stay, log_init, log_lik, log_c, offsets, log_beta):
    """The sequences s0 .. s1-1 of ``ee_backward``, into its outputs (log_beta)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        tmp = np.empty(K)
        for k in range(K):
            log_beta[t1 - 1, k] = 0.0
        for t in range(t1 - 2, t0 - 1, -1):
            r = tr0 + t - t0
            enter = NEG_INF
            for j in range(K):
                tmp[j] = log_lik[t + 1, j] + log_beta[t + 1, j]
                enter = _lse2(enter, log_init[r, j] + tmp[j])
            for i in range(K):
                log_beta[t, i] = _lse2(log_stay[r, i] + tmp[i], log_e[r, i] + enter) - log_c[t + 1]


def ee_backward(log_e, log_stay, log_init, log_lik, log_c, offsets):
    """Scaled log backward messages for entry-exit transitions.

    beta_t(i) = (1 - e_t(i)) b_i beta_t+1(i) + e_t(i) sum_j init_t(j) b_j beta_t+1(j)
    """
    log_beta = np.empty(log_lik.shape)

    def task(s0, s1):
        ee_backward_range(s0, s1, log_e, log_stay, log_init, log_lik, log_c, offsets, log_beta)

    _over_sequences(task, offsets)
    return log_beta


@njit(cache=True, nogil=True)
def ee_termination_stats_range(s0, s1, log_e, log_stay, log_init, log_lik, log_alpha, log_beta, log_c, offsets,
                               q_term, q_init):
    """The sequences s0 .. s1-1 of ``ee_termination_stats``, into its outputs (q_term, q_init)."""
    K = log_lik.shape[1]
    for s in range(s0, s1):
        t0 = offsets[s]
        t1 = offsets[s + 1]
        tr0 = t0 - s
        tmp = np.empty(K)
        for t in range(t0, t1 - 1):
            r = tr0 + t - t0
            enter = NEG_INF
            for j in range(K):
                tmp[j] = log_lik[t + 1, j] + log_beta[t + 1, j] - log_c[t + 1]
                enter = _lse2(enter, log_init[r, j] + tmp[j])
            leave = NEG_INF
            for i in range(K):
                v = log_alpha[t, i] + log_e[r, i]
                leave = _lse2(leave, v)
                if v + enter > NEG_INF:
                    q_term[r, i] = np.exp(v + enter)
            for j in range(K):
                v = leave + log_init[r, j] + tmp[j]
                if v > NEG_INF:
                    q_init[r, j] = np.exp(v)


def ee_termination_stats(log_e, log_stay, log_init, log_lik, log_alpha, log_beta, log_c, offsets):
    """Posterior of the termination variable, O(K) per step.

    Returns, per transition row r (from step t to t+1),
    ``q_term[r, i] = p(rho_t = i, eps_t = 1 | data)`` and
    ``q_init[r, j] = p(eps_t = 1, rho_t+1 = j | data)``.
    """
    T, K = log_lik.shape
    n_tr = T - (offsets.shape[0] - 1)
    q_term = np.zeros((n_tr, K))
    q_init = np.zeros((n_tr, K))

    def task(s0, s1):
        ee_termination_stats_range(s0, s1, log_e, log_stay, log_init, log_lik, log_alpha, log_beta, log_c, offsets,
                                   q_term, q_init)

    _over_sequences(task, offsets)
    return q_term, q_init


