"""The entry-exit transition terms of STARHMM-EE, written once: the rows every kernel compiles in.

With the design column phi (F + 1: the standardised features and a 1) of a transition and
the paper's sign (Kroemer & Peters 2017, Table I):

    z_i = theta_term_i . phi,   e_i = p(eps = 1 | rho = i, phi) = sigmoid(-z_i),   1 - e_i = sigmoid(z_i)
    u_j = theta_init_j . phi,   init_j = p(rho' = j | eps = 1, phi) = softmax_j(u)

    log e_i = min(-z_i, 0) - log(1 + exp(-|z_i|)),  log(1 - e_i) = min(z_i, 0) - log(1 + exp(-|z_i|))
    log init_j = u_j - max(u) - log sum_l exp(u_l - max(u))

(no log(1 - p), no overflow for any finite z).  The transition matrix is never formed:
A = diag(1 - e) + e init^T.  Three forms of the same terms:

* :func:`entry_exit_log_row` -- the log terms at one column (the online filter step);
* :func:`entry_exit_log_terms` -- the log terms at every column of a design matrix, in blocks
  of ``LANES`` columns with vectorised exponentials and logarithms (``exp_fma`` / ``log_fma``
  inside the loops, the functions the fused kernels and the Newton passes compile anyway) (the posterior, Viterbi, the
  log-space fallback of EM);
* :func:`entry_exit_probabilities` -- e, 1 - e and init themselves at a range of columns (the
  fused EM kernel, whose scaled recursion needs no logarithm, and sampling, which then compiles
  nothing the fit did not).

The scalar rows are compiled with ``inline="always"`` (numba copies them into each caller);
the two block forms are ordinary compiled functions, called once per block or sequence.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.vector_math import EXP_MIN, exp_fma, row_max, vlog1p_unit
from contacthmm.parts._logistic_kernels import _OPTS, LANES, _load_block, lane_log_softmax

#: numba's inlining of the rows into their kernels.
INLINE = "always"
#: Largest double: a logit above it in magnitude is not finite.
HUGE = float(np.finfo(np.float64).max)


@njit(cache=True, inline=INLINE)
def log_sigmoid_pair(z):
    """(log sigmoid(-z), log sigmoid(z)) = (log e, log(1 - e)) of a termination logit z."""
    soft = np.log1p(np.exp(-abs(z)))
    return min(-z, 0.0) - soft, min(z, 0.0) - soft


@njit(cache=True, inline=INLINE)
def log_softmax_row(z, out):
    """out = log softmax(z) = z - max(z) - log sum exp(z - max(z)), (K,)."""
    m = z[0]
    for k in range(1, z.shape[0]):
        if z[k] > m:
            m = z[k]
    acc = 0.0
    for k in range(z.shape[0]):
        acc += np.exp(z[k] - m)
    lse = m + np.log(acc)
    for k in range(z.shape[0]):
        out[k] = z[k] - lse


@njit(cache=True, inline=INLINE)
def entry_exit_log_row(theta_term, theta_init, phi, u, log_e, log_stay, log_init):
    """log e, log(1 - e), log init (each (K,)) at one design column ``phi`` (F + 1,);
    ``u`` (K,) is scratch (the initiation logits)."""
    K, F1 = theta_term.shape
    for k in range(K):
        acc = 0.0
        for f in range(F1):
            acc += theta_term[k, f] * phi[f]
        log_e[k], log_stay[k] = log_sigmoid_pair(acc)
        acc = 0.0
        for f in range(F1):
            acc += theta_init[k, f] * phi[f]
        u[k] = acc
    log_softmax_row(u, log_init)


@njit(**_OPTS)
def entry_exit_log_terms(PhiT, theta_term, theta_init):
    """(log e, log(1 - e), log init), each (n, K), at the columns of the design matrix ``PhiT``
    (F1, n).

    z_i = theta_term[i] . phi:  log e_i = log sigmoid(-z_i), log(1 - e_i) = log sigmoid(z_i)
    (both min(+-z, 0) - log(1 + exp(-|z|))); log init = log softmax(theta_init phi).
    """
    F1, n = PhiT.shape
    K = theta_term.shape[0]
    B = LANES
    log_e = np.empty((n, K))
    log_stay = np.empty((n, K))
    log_init = np.empty((n, K))
    ph = np.empty((F1, B))
    z = np.empty(B)
    e = np.empty(B)
    soft = np.empty(B)
    u = np.empty(K * B)             # class k's logits in [k B, (k + 1) B), as in _softmax_range
    eu = np.empty(K * B)
    zmax = np.empty(B)
    s = np.empty(B)
    log_s = np.empty(B)
    for b0 in range(0, n, B):
        m = min(B, n - b0)
        _load_block(PhiT, b0, m, ph)
        for k in range(K):
            for i in range(B):
                z[i] = 0.0
                u[k * B + i] = 0.0
            for j in range(F1):
                wt = theta_term[k, j]
                wi = theta_init[k, j]
                for i in range(B):
                    z[i] += wt * ph[j, i]
                    u[k * B + i] += wi * ph[j, i]
            for i in range(B):
                e[i] = exp_fma(-abs(z[i]))
            vlog1p_unit(e, soft)
            for i in range(m):
                log_e[b0 + i, k] = min(-z[i], 0.0) - soft[i]
                log_stay[b0 + i, k] = min(z[i], 0.0) - soft[i]
        lane_log_softmax(u, K, B, zmax, eu, s, log_s)
        for k in range(K):
            for i in range(m):
                log_init[b0 + i, k] = u[k * B + i] - log_s[i]
    return log_e, log_stay, log_init


@njit(cache=True)
def entry_exit_probabilities(PhiT, theta_term, theta_init, r0, m, zt, zi, ex, sc, e, st, ini):
    """e, 1 - e and init (probabilities) at the m design columns r0 .. r0+m-1 of ``PhiT``
    (F1, n) into e/st/ini[k*m + u]; returns how many of the logits theta . phi are not finite
    (then a design column holds a NaN or an infinity, as every such entry makes its logits NaN
    or infinite whatever theta is).

    With a = exp(-|z|): e = a / (1 + a) for z >= 0, 1 / (1 + a) otherwise, and 1 - e the other
    one, so both keep full relative precision.  ``zt``, ``zi``, ``ex`` (K m) and ``sc`` (>= m)
    are scratch; every loop runs over the columns, innermost (they vectorise)."""
    F1 = PhiT.shape[0]
    K = theta_term.shape[0]
    # (views from each row's start, indexed by loop counters: a computed index k * m + i would
    # need numba's negative-index check per element, and the loops would not vectorise)
    for k in range(K):
        ztk = zt[k * m:(k + 1) * m]
        zik = zi[k * m:(k + 1) * m]
        for i in range(m):
            ztk[i] = 0.0
            zik[i] = 0.0
        for j in range(F1):
            wt = theta_term[k, j]
            wi = theta_init[k, j]
            pj = PhiT[j, r0:r0 + m]
            for i in range(m):
                p = pj[i]
                ztk[i] += wt * p
                zik[i] += wi * p
    n = K * m
    # an integer count: a reduction LLVM vectorises without reordering any float sum
    nonfinite = 0
    for i in range(n):
        nonfinite += 0 if abs(zt[i]) <= HUGE else 1
        nonfinite += 0 if abs(zi[i]) <= HUGE else 1
    if nonfinite > 0:
        return nonfinite
    # termination: a = exp(-|z|); below EXP_MIN exp_fma clamps while the exact value underflows
    # (or nearly): 0 there, as np.exp gives
    # (two loops: LLVM left the single one scalar, 2.7x slower)
    for i in range(n):
        z = zt[i]
        v = min(z, -z)
        a = exp_fma(v)
        ex[i] = a if v > EXP_MIN else 0.0
    for i in range(n):
        a = ex[i]
        inv = 1.0 / (1.0 + a)
        pos = zt[i] >= 0.0
        e[i] = (a if pos else 1.0) * inv
        st[i] = (1.0 if pos else a) * inv
    # initiation softmax, shifted by its maximum
    mx = sc[:m]
    row_max(zi, K, m, mx)
    for k in range(K):
        zik = zi[k * m:(k + 1) * m]
        exk = ex[k * m:(k + 1) * m]
        for i in range(m):
            v = zik[i] - mx[i]
            exk[i] = exp_fma(v) if v > EXP_MIN else 0.0
    tot = sc[:m]
    for i in range(m):
        tot[i] = 0.0
    for k in range(K):
        exk = ex[k * m:(k + 1) * m]
        for i in range(m):
            tot[i] += exk[i]
    for i in range(m):
        tot[i] = 1.0 / tot[i]
    for k in range(K):
        exk = ex[k * m:(k + 1) * m]
        inik = ini[k * m:(k + 1) * m]
        for i in range(m):
            inik[i] = exk[i] * tot[i]
    return 0
