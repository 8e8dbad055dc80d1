"""The fused EM kernel of STARHMM-EE: entry-exit terms, emission densities, scaled
forward-backward and every M-step's weights in one pass per sequence (private; used by
``contacthmm.engine.messages.ee_em_statistics``).

Transitions are entry-exit, A_t = diag(1 - e_t) + e_t init_t^T, with the terms evaluated here
at the design column phi_t+1 of each transition (``PhiT`` (F+1, n_transitions)):

    z_i = theta_term_i . phi,  e_i = sigmoid(-z_i),  1 - e_i = sigmoid(z_i)
    init_j = softmax_j(theta_init_j . phi)

(with a = exp(-|z|): e = a / (1 + a) for z >= 0, 1 / (1 + a) otherwise, and 1 - e the other
one, so both keep full relative precision; the probabilities are all the scaled recursion needs,
no logarithm is taken).  The emission is the linear-Gaussian residual of
``kernels_fused`` (log b_t(k) = const_k - 1/2 ||L_k^-1 (y_t - A_k x_t)||^2).  Per sequence:

1. the K densities of every step, shifted by their per-step maximum, and the entry-exit terms
   of every transition, exponentials computed in blocks with the vectorisable
   :func:`contacthmm.engine.vector_math.vexp` (an argument below ``EXP_MIN`` gives 0, as the
   exact exponential nearly does: a step left with no usable mode then fails, see below);
2. the scaled forward recursion, O(K) per step:
   alpha_t+1(j) = [alpha_t(j) (1 - e_t(j)) + init_t(j) sum_i alpha_t(i) e_t(i)] b~_t+1(j) / c_t+1;
3. the scaled backward recursion, with the transition weights written as it goes, in the
   layout of ``EntryExitTransitions.fit_weights`` (K rows, one column per transition):

       stay_T[i, t] = p(rho_t = i, eps_t = 0 | data) = alpha_t(i) (1 - e_t(i)) b~_t+1(i) beta_t+1(i) / c_t+1
       term_T[i, t] = p(rho_t = i, eps_t = 1 | data) = alpha_t(i) e_t(i) E_t / c_t+1
       init_T[j, t] = p(eps_t = 1, rho_t+1 = j | data) = L_t init_t(j) b~_t+1(j) beta_t+1(j) / c_t+1

   with E_t = sum_j init_t(j) b~_t+1(j) beta_t+1(j) and L_t = sum_i alpha_t(i) e_t(i);
4. gamma_t, used at once: the first-step posteriors (also written to the last S columns of
   ``init_T``, the initiation targets of the first mode), and the Gram statistics
   G_k += gamma_t(k) z_t z_t^T of z_t = [x_t, y_t], n_k += gamma_t(k).

A sequence whose scaled recursion under- or overflows is flagged in ``failed`` and adds nothing
to the Gram statistics (its columns of the weights may hold partial values): the caller
recomputes it in log space and overwrites them.  As in ``kernels_fused``, sums are kept per
chunk of ``SEQUENCES_PER_CHUNK`` sequences and added in chunk order, so the result is the same
for any number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from contacthmm.engine.kernels_fused import SEQUENCES_PER_CHUNK, _emission_row
from contacthmm.engine.vector_math import EXP_MIN, vexp, vlog

#: Transitions whose entry-exit terms are computed together (the length of the vectorised
#: blocks; a multiple of the SIMD width).
BLOCK = 128

#: Smallest normal double: a step normaliser c_t below it is treated as an underflow (the
#: sequence goes to the log-space path), which keeps vlog's argument normal.
TINY = float(np.finfo(np.float64).tiny)


@njit(cache=True)
def _transition_terms(PhiT, theta_term, theta_init, r0, m, zt, zi, ex, sc, e, st, ini):
    """e, 1 - e and init of the m transitions r0 .. r0+m-1 into e/st/ini[u*K + k] (u < m)."""
    F1 = PhiT.shape[0]
    K = theta_term.shape[0]
    for k in range(K):
        for i in range(m):
            zt[k * m + i] = 0.0
            zi[k * m + i] = 0.0
        for j in range(F1):
            wt = theta_term[k, j]
            wi = theta_init[k, j]
            for i in range(m):
                p = PhiT[j, r0 + i]
                zt[k * m + i] += wt * p
                zi[k * m + i] += wi * p
    n = K * m
    # termination: a = exp(-|z|)
    for i in range(n):
        sc[i] = -abs(zt[i])
    vexp(sc[:n], ex[:n], sc[n:2 * n])
    for k in range(K):
        for i in range(m):
            # below EXP_MIN vexp clamps; the exact value underflows (or nearly): 0, as np.exp
            a = ex[k * m + i] if sc[k * m + i] > EXP_MIN else 0.0
            inv = 1.0 / (1.0 + a)
            z = zt[k * m + i]
            e[i * K + k] = (a if z >= 0.0 else 1.0) * inv
            st[i * K + k] = (1.0 if z >= 0.0 else a) * inv
    # initiation softmax, shifted by its maximum
    for i in range(m):
        mx = zi[i]
        for k in range(1, K):
            mx = max(mx, zi[k * m + i])
        for k in range(K):
            zi[k * m + i] -= mx
    vexp(zi[:n], ex[:n], sc[:n])
    for i in range(m):
        tot = 0.0
        for k in range(K):
            if zi[k * m + i] > EXP_MIN:
                tot += ex[k * m + i]
        inv = 1.0 / tot
        for k in range(K):
            ini[i * K + k] = ex[k * m + i] * inv if zi[k * m + i] > EXP_MIN else 0.0


@njit(cache=True)
def _ee_sequence(s, log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                 alpha, beta, B, mxs, cs, lcs, e, st, ini, zt, zi, ex, sc, r, lb, zrow, g, w,
                 log_lik, stay_T, term_T, init_T, first, failed):
    K = log_pi.shape[1]
    Dy = y.shape[1]
    R = X.shape[1]
    P = R + Dy
    n_tr = stay_T.shape[1]
    t0 = offsets[s]
    n = offsets[s + 1] - t0
    tr0 = t0 - s
    # 1. densities (shifted by the per-step maximum) and the entry-exit terms
    for u in range(n):
        mx = _emission_row(y, X, t0 + u, Aem, Linv, const, r, lb)
        if not np.isfinite(mx):
            failed[s] = True
            return
        mxs[u] = mx
        for k in range(K):
            B[u * K + k] = max(lb[k] - mx, EXP_MIN)
    vexp(B[:n * K], ex[:n * K], sc[:n * K])
    for i in range(n * K):
        # vexp clamps at EXP_MIN; a density that far below the step's best is 0 (as np.exp
        # gives), so that a step with no usable mode fails instead of being mis-scaled
        B[i] = ex[i] if B[i] > EXP_MIN else 0.0
    for b0 in range(0, n - 1, BLOCK):
        m = min(BLOCK, n - 1 - b0)
        _transition_terms(PhiT, theta_term, theta_init, tr0 + b0, m, zt, zi, ex, sc,
                          e[b0 * K:], st[b0 * K:], ini[b0 * K:])
    # 2. forward (scaled)
    tot = 0.0
    for k in range(K):
        v = np.exp(log_pi[s, k]) * B[k]
        alpha[k] = v
        tot += v
    if not (tot >= TINY) or not np.isfinite(tot):
        failed[s] = True
        return
    inv = 1.0 / tot
    for k in range(K):
        alpha[k] *= inv
    cs[0] = tot
    for u in range(1, n):
        a0 = (u - 1) * K
        a1 = u * K
        leave = 0.0
        for k in range(K):
            leave += alpha[a0 + k] * e[a0 + k]
        tot = 0.0
        for j in range(K):
            v = (alpha[a0 + j] * st[a0 + j] + ini[a0 + j] * leave) * B[a1 + j]
            alpha[a1 + j] = v
            tot += v
        if not (tot >= TINY) or not np.isfinite(tot):
            failed[s] = True
            return
        inv = 1.0 / tot
        for k in range(K):
            alpha[a1 + k] *= inv
        cs[u] = tot
    # 3. backward (scaled), with the transition weights of the M-step
    for k in range(K):
        beta[(n - 1) * K + k] = 1.0
    for u in range(n - 2, -1, -1):
        a0 = u * K
        a1 = (u + 1) * K
        inv = 1.0 / cs[u + 1]
        enter = 0.0
        leave = 0.0
        for k in range(K):
            enter += ini[a0 + k] * B[a1 + k] * beta[a1 + k]
            leave += alpha[a0 + k] * e[a0 + k]
        enter *= inv
        leave *= inv
        c = tr0 + u
        for i in range(K):
            bb = B[a1 + i] * beta[a1 + i]
            v = st[a0 + i] * bb * inv + e[a0 + i] * enter
            if not np.isfinite(v):
                failed[s] = True
                return
            beta[a0 + i] = v
            stay_T[i, c] = alpha[a0 + i] * st[a0 + i] * bb * inv
            term_T[i, c] = alpha[a0 + i] * e[a0 + i] * enter
            init_T[i, c] = leave * ini[a0 + i] * bb
    # 4. the sequence succeeded: log-likelihood, gamma, first-step posteriors, Gram statistics
    vlog(cs[:n], lcs[:n], sc[:n])
    ll = 0.0
    for u in range(n):
        ll += lcs[u] + mxs[u]
    log_lik[s] = ll
    for u in range(n):
        t = t0 + u
        a0 = u * K
        tot = 0.0
        for k in range(K):
            v = alpha[a0 + k] * beta[a0 + k]
            lb[k] = v
            tot += v
        inv = 1.0 / tot
        for k in range(K):
            lb[k] *= inv                          # gamma_t(k)
            w[k] += lb[k]
        if u == 0:
            for k in range(K):
                first[s, k] = lb[k]
                init_T[k, n_tr + s] = lb[k]
        for i in range(R):
            zrow[i] = X[t, i]
        for i in range(Dy):
            zrow[R + i] = y[t, i]
        for i in range(P):
            zi_ = zrow[i]
            for j in range(i + 1):
                zz = zi_ * zrow[j]
                for k in range(K):
                    g[k, i, j] += lb[k] * zz


@njit(cache=True)
def _ee_chunk(c, log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
              log_lik, stay_T, term_T, init_T, first, gram, weight, failed):
    n_seq, K = log_pi.shape
    s0 = c * SEQUENCES_PER_CHUNK
    s1 = min(n_seq, s0 + SEQUENCES_PER_CHUNK)
    longest = 1
    for s in range(s0, s1):
        longest = max(longest, offsets[s + 1] - offsets[s])
    Dy = y.shape[1]
    P = X.shape[1] + Dy
    nk = longest * K
    # scratch of the chunk, reused by its sequences (flat (step, mode) layout)
    alpha = np.empty(nk)
    beta = np.empty(nk)
    B = np.empty(nk)
    e = np.empty(nk)
    st = np.empty(nk)
    ini = np.empty(nk)
    mxs = np.empty(longest)
    cs = np.empty(longest)
    lcs = np.empty(longest)
    nb = max(nk, BLOCK * K)
    zt = np.empty(BLOCK * K)
    zi = np.empty(BLOCK * K)
    ex = np.empty(nb)
    sc = np.empty(2 * nb)
    r = np.empty(Dy)
    lb = np.empty(K)
    zrow = np.empty(P)
    for s in range(s0, s1):
        _ee_sequence(s, log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                     alpha, beta, B, mxs, cs, lcs, e, st, ini, zt, zi, ex, sc, r, lb, zrow, gram[c], weight[c],
                     log_lik, stay_T, term_T, init_T, first, failed)


@njit(cache=True)
def _ee_outputs(n_seq, n_tr, K, P):
    n_chunks = (n_seq + SEQUENCES_PER_CHUNK - 1) // SEQUENCES_PER_CHUNK
    return (n_chunks, np.zeros(n_seq), np.zeros((K, n_tr)), np.zeros((K, n_tr)), np.zeros((K, n_tr + n_seq)),
            np.zeros((n_seq, K)), np.zeros((n_chunks, K, P, P)), np.zeros((n_chunks, K)),
            np.zeros(n_seq, dtype=np.bool_))


@njit(cache=True)
def _reduced(gram, weight):
    G = gram.sum(axis=0)                         # chunks in order: thread-count independent
    K, P, _ = G.shape
    for k in range(K):
        for i in range(P):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G, weight.sum(axis=0)


@njit(cache=True, parallel=True)
def ee_em_statistics(log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets):
    """EM statistics of STARHMM-EE for every sequence, parallel over chunks of sequences.

    Parameters
    ----------
    log_pi : (S, K)          log first-mode probabilities
    PhiT : (F+1, n_tr)       design columns phi_t+1 of every transition, in order
    theta_term, theta_init : (K, F+1)
    y : (T, Dy), X : (T, R)  targets and regressors of every step
    Aem : (K, Dy, R), Linv : (K, Dy, Dy) (inverse lower Cholesky factors), const : (K,)
    offsets : (S + 1,)

    Returns
    -------
    log_lik (S,), stay_T (K, n_tr), term_T (K, n_tr), init_T (K, n_tr + S), first (S, K),
    gram (K, P, P), weight (K,), failed (S,) -- see the module docstring.
    """
    n_seq, K = log_pi.shape
    n_chunks, log_lik, stay_T, term_T, init_T, first, gram, weight, failed = _ee_outputs(
        n_seq, PhiT.shape[1], K, X.shape[1] + y.shape[1])
    for c in prange(n_chunks):
        _ee_chunk(c, log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                  log_lik, stay_T, term_T, init_T, first, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, stay_T, term_T, init_T, first, G, w, failed


@njit(cache=True)
def ee_em_statistics_serial(log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets):
    """``ee_em_statistics`` on one thread (small batches); the same numbers."""
    n_seq, K = log_pi.shape
    n_chunks, log_lik, stay_T, term_T, init_T, first, gram, weight, failed = _ee_outputs(
        n_seq, PhiT.shape[1], K, X.shape[1] + y.shape[1])
    for c in range(n_chunks):
        _ee_chunk(c, log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                  log_lik, stay_T, term_T, init_T, first, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, stay_T, term_T, init_T, first, G, w, failed
