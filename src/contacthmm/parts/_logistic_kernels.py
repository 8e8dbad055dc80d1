"""numba kernels of the STARHMM transition parts (private to ``logistic`` and the STARHMM parts).

The Newton passes of the two M-step objectives (value, gradient and Hessian in one pass over
the samples, no temporaries; or the value alone for the line search), the Newton loop over
them (:func:`newton_solve`; its rules and constants are documented in
:mod:`contacthmm.parts.logistic`); the entry-exit log terms are in
:mod:`contacthmm.parts.rows_entry_exit`.  The formulas are the ones
documented in :mod:`contacthmm.parts.logistic` and
:mod:`contacthmm.parts.transitions_entry_exit`.

Layout: samples are processed in blocks of ``LANES`` with the design matrix transposed
(``PhiT`` (F+1, n), one contiguous row per feature) and the exponentials and logarithms of a
whole block computed by the vectorisable functions of :mod:`contacthmm.engine.vector_math`;
sums are kept per lane, so every loop over a block is elementwise (SIMD).  The last, partial
block is padded with zero weights, which add exactly nothing.

Threads: the samples are cut into fixed chunks of ``CHUNK`` samples (a multiple of
``LANES``), whatever the number of threads; each chunk sums its lanes into its own slot, and
the chunk sums are added in chunk order.  The result therefore depends on the data only, not on
the thread count, and a serial run (below ``PARALLEL_MIN_SAMPLES``) gives the same bits.  The
chunks are shared out on the engine's Python threads (:mod:`contacthmm.engine.threads`, the
pass releases the GIL), not on numba's OpenMP layer: OpenMP's workers keep spinning after a pass
returns and take a core from the E-step that runs next on the engine's threads.  Because a
compiled function cannot start Python threads, the Newton loop is a short Python loop around
the passes (:func:`newton_solve`), each turn of which is one compiled call holding the whole
per-group state machine (:func:`_newton_advance`).

The Hessians are stored packed: the logistic one as its upper triangle over the F+1 design
columns (``NH = (F+1)(F+2)/2`` entries, pair index ``ab`` of ``_pairs``), the softmax one as
its K(K-1)/2 off-diagonal (F+1) x (F+1) blocks (k, l), k < l, each symmetric and packed the same
way; the diagonal blocks are minus the sums of the off-diagonal ones in their block row (because
sum_k P_k = 1), which halves the work of the softmax Hessian.

Compile time (a cold numba cache compiles this on the first STARHMM fit): each objective's
pass is one function, the loop over its chunks and the chunk body together
(:func:`_logistic_range`, :func:`_softmax_range`: numba optimises and emits a compiled callee
again inside each caller, so a separate chunk function cost its compile time twice), compiled
once (the level of a pass is never a literal), with its own reduction, so that a model compiles
only the objectives it fits (STARHMM-STD no logistic); the pair index of the packed Hessians
is made in Python (:func:`_pairs`); the Newton state machine calls its Cholesky direction and
step bound as compiled functions (numba's ``inline="always"`` typed them again inside it);
no parallel loop of numba's (each one is compiled into a second copy of everything it calls),
and no reshape or slice assignment is compiled (each pulls in numba's error-message formatting).
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from contacthmm.engine.threads import split_over_threads
from contacthmm.engine.vector_math import exp_fma, log_fma, vlog1p_unit

#: Samples per block (a multiple of the SIMD width, small enough that the per-lane accumulators
#: of a Hessian, 15 KB for K = 3 and F+1 = 4, stay in L1 beside the block of samples).
LANES = 64

#: Samples per chunk: the unit of work of one thread, fixed so that the summation order (and so
#: every bit of the result) does not depend on the number of threads.
CHUNK = 128 * LANES  # 8,192

#: Below this many samples the passes run on one thread: a parallel launch costs ~10-50 us,
#: more than a pass over a few thousand samples.
PARALLEL_MIN_SAMPLES = 4 * CHUNK  # 32,768

#: Which objective a pass (and :func:`newton_solve`) computes.
LOGISTIC, SOFTMAX = 0, 1

#: What a pass computes: the value only (line search), value and gradient, or all three.
VALUE, GRADIENT, HESSIAN = 0, 1, 2

_OPTS = dict(cache=True, fastmath={"nnan", "ninf", "nsz", "contract"}, error_model="numpy")


@njit(inline="always")
def lane_log_softmax(u, K, B, umax, eu, s, log_s):
    """The log normalisers of B softmaxes over K classes at once, one per SIMD lane: ``u`` (K B)
    holds class k's logits in [k B, (k + 1) B).  Shifts u by each lane's largest logit (so no
    exp overflows), then eu = exp(u), s = sum_k eu and log_s = log s (all (B,) but eu); after
    the call u - log_s is the log softmax and eu / s the probabilities."""
    for i in range(B):
        umax[i] = u[i]
        s[i] = 0.0
    for k in range(1, K):
        for i in range(B):
            umax[i] = max(umax[i], u[k * B + i])
    for k in range(K):
        for i in range(B):
            u[k * B + i] -= umax[i]
    for x in range(K * B):
        eu[x] = exp_fma(u[x])
    for k in range(K):
        for i in range(B):
            s[i] += eu[k * B + i]
    for i in range(B):
        log_s[i] = log_fma(s[i])


@njit(**_OPTS)
def _load_block(PhiT, b0, m, ph):
    # ph[j, i] = PhiT[j, b0 + i] for the m samples of the block, zero in the padding lanes
    F1 = PhiT.shape[0]
    for j in range(F1):
        for i in range(m):
            ph[j, i] = PhiT[j, b0 + i]
        for i in range(m, LANES):
            ph[j, i] = 0.0


@njit(**_OPTS)
def _load_weights(src, b0, m, dst):
    for i in range(m):
        dst[i] = src[b0 + i]
    for i in range(m, LANES):
        dst[i] = 0.0


@functools.lru_cache(maxsize=None)
def _pairs(F1):
    """(ia, ib): the upper triangle a <= b of an (F1, F1) matrix, row by row, int64 (NH,) each
    (made here in Python and passed to the kernels: one compiled function fewer)."""
    ia, ib = np.triu_indices(int(F1))
    ia, ib = ia.astype(np.int64), ib.astype(np.int64)
    ia.flags.writeable = ib.flags.writeable = False    # shared by every call (cached)
    return ia, ib


@njit(**_OPTS)
def _products(ph, ia, ib, pp):
    # pp[ab, i] = phi_a phi_b of every lane
    for ab in range(ia.shape[0]):
        a = ia[ab]
        b = ib[ab]
        for i in range(LANES):
            pp[ab, i] = ph[a, i] * ph[b, i]


@njit(cache=True)
def n_chunks(n):
    """Number of fixed chunks of ``n`` samples (at least one)."""
    return max(1, (n + CHUNK - 1) // CHUNK)


# --------------------------------------------------------------------------------------
# binary logistic
# --------------------------------------------------------------------------------------
@njit(nogil=True, **_OPTS)
def _logistic_range(W, active, PhiT, P, Q, level, f_out, g_out, h_out, lo, hi, ia, ib):
    """The lane sums of the logistic objective (see :func:`logistic_pass`) of chunks ``lo`` to
    ``hi - 1``, chunk c into slot c; ``ia``, ``ib`` the pair index of the packed Hessian
    (:func:`_pairs`).  ``nogil``, so that the engine's threads run ranges of chunks at the same
    time (:func:`_chunk_sums`).

    The loop over the chunks and the chunk body are one function: a compiled callee is
    optimised and turned into machine code again inside its caller, which doubled the compile
    time of the body."""
    G, n = P.shape
    F1 = PhiT.shape[0]
    NH = ia.shape[0]
    B = LANES
    ph = np.empty((F1, B))
    pp = np.empty((NH, B))
    p = np.empty(B)
    q = np.empty(B)
    z = np.empty(B)
    e = np.empty(B)
    soft = np.empty(B)
    facc = np.empty((G, B))
    gacc = np.empty((G, F1, B))
    hacc = np.empty((G, NH, B))
    r = np.empty(B)
    h = np.empty(B)
    for c in range(lo, hi):
        facc[:] = 0.0
        gacc[:] = 0.0
        hacc[:] = 0.0
        for b0 in range(c * CHUNK, min(n, (c + 1) * CHUNK), B):
            m = min(B, n - b0)
            _load_block(PhiT, b0, m, ph)
            if level >= HESSIAN:
                _products(ph, ia, ib, pp)
            for g in range(G):
                if not active[g]:
                    continue
                _load_weights(P[g], b0, m, p)
                _load_weights(Q[g], b0, m, q)
                for i in range(B):
                    z[i] = 0.0
                for j in range(F1):
                    w = W[g, j]
                    for i in range(B):
                        z[i] += w * ph[j, i]
                for i in range(B):
                    e[i] = exp_fma(-abs(z[i]))  # (one loop; vexp took three passes and a scratch array)
                vlog1p_unit(e, soft)          # log(1 + exp(-|z|))
                for i in range(B):
                    zi = z[i]
                    # log sigmoid(+-z) = min(+-z, 0) - log(1 + exp(-|z|))
                    facc[g, i] += p[i] * (min(zi, 0.0) - soft[i]) + q[i] * (min(-zi, 0.0) - soft[i])
                if level >= GRADIENT:
                    for i in range(B):
                        # sigmoid(z) and sigmoid(z)(1 - sigmoid(z)) = e / (1 + e)^2 without overflow
                        inv = 1.0 / (1.0 + e[i])
                        sig = (1.0 if z[i] >= 0.0 else e[i]) * inv
                        r[i] = q[i] * sig - p[i] * (1.0 - sig)
                        h[i] = (p[i] + q[i]) * e[i] * inv * inv
                    for j in range(F1):
                        for i in range(B):
                            gacc[g, j, i] += r[i] * ph[j, i]
                if level >= HESSIAN:
                    for ab in range(NH):
                        for i in range(B):
                            hacc[g, ab, i] += h[i] * pp[ab, i]
        for g in range(G):
            v = 0.0
            for i in range(B):
                v -= facc[g, i]
            f_out[c, g] = v
            for j in range(F1):
                v = 0.0
                for i in range(B):
                    v += gacc[g, j, i]
                g_out[c, g, j] = v
            for ab in range(NH):
                v = 0.0
                for i in range(B):
                    v += hacc[g, ab, i]
                h_out[c, g, ab] = v


def _logistic_reduce(W, l2, f_out, g_out, h_out):
    """(f (G,), grad (G, F1), H (G, F1, F1)) of the logistic objective at ``W`` from the chunk
    sums of a pass (:func:`_logistic_reduce_kernel`)."""
    return _logistic_reduce_kernel(W, l2, f_out, g_out, h_out, *_pairs(g_out.shape[2]))


@njit(cache=True)
def _logistic_reduce_kernel(W, l2, f_out, g_out, h_out, ia, ib):
    # chunk sums in chunk order, the penalty, and the packed Hessian unpacked
    nc, G, F1 = g_out.shape
    f = np.zeros(G)
    grad = np.zeros((G, F1))
    H = np.zeros((G, F1, F1))
    for c in range(nc):
        for g in range(G):
            f[g] += f_out[c, g]
            for j in range(F1):
                grad[g, j] += g_out[c, g, j]
            for ab in range(ia.shape[0]):
                H[g, ia[ab], ib[ab]] += h_out[c, g, ab]
    for g in range(G):
        pen = 0.0
        for j in range(F1):
            pen += W[g, j] * W[g, j]
            grad[g, j] += l2 * W[g, j]
            H[g, j, j] += l2
            for k in range(j):
                H[g, j, k] = H[g, k, j]
        f[g] += 0.5 * l2 * pen
    return f, grad, H


def logistic_pass(W, active, PhiT, P, Q, l2, level):
    """Per group g, f_g(w_g) = -sum_n [P_gn log sigmoid(z_gn) + Q_gn log sigmoid(-z_gn)] + l2/2 ||w_g||^2
    with z_gn = w_g . phi_n, its gradient sum_n [Q sigmoid(z) - P sigmoid(-z)] phi_n + l2 w_g and its
    Hessian sum_n (P + Q) sigmoid(z) sigmoid(-z) phi_n phi_n^T + l2 I.

    ``W`` (G, F1), ``active`` (G,) bool (inactive groups are skipped: their outputs are the
    penalty alone), ``PhiT`` (F1, n), ``P``, ``Q`` (G, n), all C-contiguous float64; ``level``
    one of ``VALUE``, ``GRADIENT``, ``HESSIAN`` (what is not asked for is returned as zeros).

    Returns f (G,), grad (G, F1), H (G, F1, F1).  (A Python function around the compiled chunk
    loop and reduction; :func:`newton_solve` calls them directly.)
    """
    G, n = P.shape
    F1 = PhiT.shape[0]
    nc = max(1, -(-n // CHUNK))
    f_out = np.zeros((nc, G))
    g_out = np.zeros((nc, G, F1))
    h_out = np.zeros((nc, G, F1 * (F1 + 1) // 2))
    unused = np.zeros((0, 0, 0))
    _chunk_sums(LOGISTIC, W, active, PhiT, P, Q, unused, int(level), f_out, g_out, h_out, np.zeros((0, 0)),
                np.zeros((0, 0, 0, 0)), np.zeros((0, 0, 0, 0)), PARALLEL_MIN_SAMPLES)
    return _logistic_reduce(W, float(l2), f_out, g_out, h_out)


# --------------------------------------------------------------------------------------
# softmax
# --------------------------------------------------------------------------------------
@njit(nogil=True, **_OPTS)
def _softmax_range(W, active, PhiT, Yt, level, f_out, g_out, h_out, lo, hi, ia, ib):
    """The lane sums of the softmax objective (see :func:`softmax_pass`; W (G, K F1)) of chunks
    ``lo`` to ``hi - 1``, chunk c into slot c, as :func:`_logistic_range`."""
    G, K, n = Yt.shape
    F1 = PhiT.shape[0]
    NH = ia.shape[0]
    NB = K * (K - 1) // 2
    B = LANES
    ph = np.empty((F1, B))
    pp = np.empty((NH, B))
    y = np.empty((K, B))
    # the logits and exponentials of the K classes, class k in [k B, (k + 1) B): one flat array
    # each, so that one loop covers them (and no reshape is compiled)
    z = np.empty(K * B)
    e = np.empty(K * B)
    zmax = np.empty(B)
    s = np.empty(B)
    inv_s = np.empty(B)
    log_s = np.empty(B)
    ysum = np.empty(B)
    cw = np.empty(B)
    facc = np.empty(B)
    gacc = np.empty((K, F1, B))
    hacc = np.empty((max(NB, 1), NH, B))
    for c in range(lo, hi):
        c0 = c * CHUNK
        c1 = min(n, (c + 1) * CHUNK)
        for g in range(G):
            if not active[g]:
                continue
            facc[:] = 0.0
            gacc[:] = 0.0
            hacc[:] = 0.0
            for b0 in range(c0, c1, B):
                m = min(B, n - b0)
                _load_block(PhiT, b0, m, ph)
                if level >= HESSIAN:
                    _products(ph, ia, ib, pp)
                for k in range(K):
                    _load_weights(Yt[g, k], b0, m, y[k])
                    for i in range(B):
                        z[k * B + i] = 0.0
                    for j in range(F1):
                        w = W[g, k * F1 + j]
                        for i in range(B):
                            z[k * B + i] += w * ph[j, i]
                lane_log_softmax(z, K, B, zmax, e, s, log_s)
                for i in range(B):
                    ysum[i] = 0.0
                for k in range(K):
                    for i in range(B):
                        ysum[i] += y[k, i]
                for k in range(K):
                    for i in range(B):
                        facc[i] += y[k, i] * (z[k * B + i] - log_s[i])
                if level < GRADIENT:
                    continue
                for i in range(B):
                    inv_s[i] = 1.0 / s[i]
                for k in range(K):
                    for i in range(B):
                        e[k * B + i] *= inv_s[i]          # now the probabilities P_k
                for k in range(K):
                    for i in range(B):
                        cw[i] = e[k * B + i] * ysum[i] - y[k, i]
                    for j in range(F1):
                        for i in range(B):
                            gacc[k, j, i] += cw[i] * ph[j, i]
                if level < HESSIAN:
                    continue
                # off-diagonal blocks only: -ysum P_k P_l phi phi^T, k < l (the diagonal blocks follow
                # from sum_k P_k = 1, see _softmax_reduce)
                kl = 0
                for k in range(K):
                    for l in range(k + 1, K):
                        for i in range(B):
                            cw[i] = -ysum[i] * e[k * B + i] * e[l * B + i]
                        for ab in range(NH):
                            for i in range(B):
                                hacc[kl, ab, i] += cw[i] * pp[ab, i]
                        kl += 1
            v = 0.0
            for i in range(B):
                v -= facc[i]
            f_out[c, g] = v
            for k in range(K):
                for j in range(F1):
                    v = 0.0
                    for i in range(B):
                        v += gacc[k, j, i]
                    g_out[c, g, k, j] = v
            for kl in range(NB):
                for ab in range(NH):
                    v = 0.0
                    for i in range(B):
                        v += hacc[kl, ab, i]
                    h_out[c, g, kl, ab] = v


def _softmax_reduce(W, l2, f_out, g_out, h_out):
    """(f (G,), grad (G, K F1), H (G, K F1, K F1)) of the softmax objective at ``W`` (G, K F1)
    from the chunk sums of a pass (:func:`_softmax_reduce_kernel`)."""
    return _softmax_reduce_kernel(W, l2, f_out, g_out, h_out, *_pairs(g_out.shape[3]))


@njit(cache=True)
def _softmax_reduce_kernel(W, l2, f_out, g_out, h_out, ia, ib):
    nc, G, K, F1 = g_out.shape
    D = K * F1
    f = np.zeros(G)
    grad = np.zeros((G, K * F1))
    H = np.zeros((G, D, D))
    for c in range(nc):
        for g in range(G):
            f[g] += f_out[c, g]
            for k in range(K):
                for j in range(F1):
                    grad[g, k * F1 + j] += g_out[c, g, k, j]
            # the off-diagonal blocks (k, l), k < l, and the diagonal ones from them:
            # ysum P_k (1 - P_k) = ysum P_k sum_{l != k} P_l, so H_kk = -sum_{l != k} H_kl
            kl = 0
            for k in range(K):
                for l in range(k + 1, K):
                    for ab in range(ia.shape[0]):
                        v = h_out[c, g, kl, ab]
                        a = ia[ab]
                        b = ib[ab]
                        H[g, k * F1 + a, l * F1 + b] += v
                        H[g, k * F1 + a, k * F1 + b] -= v
                        H[g, l * F1 + a, l * F1 + b] -= v
                        if a != b:
                            H[g, k * F1 + b, l * F1 + a] += v
                    kl += 1
    for g in range(G):
        pen = 0.0
        for k in range(K):
            for j in range(F1):
                pen += W[g, k * F1 + j] * W[g, k * F1 + j]
                grad[g, k * F1 + j] += l2 * W[g, k * F1 + j]
        f[g] += 0.5 * l2 * pen
        for u in range(D):
            H[g, u, u] += l2
            for v in range(u):
                H[g, u, v] = H[g, v, u]
    return f, grad, H


def softmax_pass(W, active, PhiT, Yt, l2, level):
    """Per group g, f_g(W_g) = -sum_n,k Y[g,k,n] log softmax_k(W_g phi_n) + l2/2 ||W_g||^2, its
    gradient df/dW_gk = sum_n (P_gnk Ysum_gn - Y_gkn) phi_n + l2 W_gk and its Hessian
    sum_n Ysum_gn (diag(P_gn) - P_gn P_gn^T) (x) phi_n phi_n^T + l2 I, with P_gn = softmax(W_g phi_n),
    Ysum_gn = sum_k Y[g,k,n] and the parameters ordered (k, j) -> k (F+1) + j.

    ``W`` (G, K, F1), ``active`` (G,) bool, ``PhiT`` (F1, n), ``Yt`` (G, K, n), all C-contiguous
    float64; ``level`` as in :func:`logistic_pass`.  (A Python function: the compiled chunk loop
    and reduction take W as (G, K F1), the layout of :func:`newton_solve`.)

    Returns f (G,), grad (G, K, F1), H (G, K F1, K F1).
    """
    G, K, n = Yt.shape
    F1 = PhiT.shape[0]
    nc = max(1, -(-n // CHUNK))
    f_out = np.zeros((nc, G))
    g_out = np.zeros((nc, G, K, F1))
    h_out = np.zeros((nc, G, max(K * (K - 1) // 2, 1), F1 * (F1 + 1) // 2))
    W2 = np.ascontiguousarray(np.reshape(W, (G, K * F1)), dtype=np.float64)
    _chunk_sums(SOFTMAX, W2, active, PhiT, np.zeros((0, 0)), np.zeros((0, 0)), Yt, int(level), np.zeros((0, 0)),
                np.zeros((0, 0, 0)), np.zeros((0, 0, 0)), f_out, g_out, h_out, PARALLEL_MIN_SAMPLES)
    f, grad, H = _softmax_reduce(W2, float(l2), f_out, g_out, h_out)
    return f, grad.reshape((G, K, F1)), H


# --------------------------------------------------------------------------------------
# the chunk loops, one per objective
# --------------------------------------------------------------------------------------
def _chunk_range(kind, W, active, PhiT, P, Q, Yt, level, lf_out, lg_out, lh_out, sf_out, sg_out, sh_out, lo, hi):
    """The lane sums of chunks ``lo`` to ``hi - 1`` of the logistic (``kind`` ``LOGISTIC``, into
    ``lf_out``, ``lg_out``, ``lh_out``) or the softmax objective (into ``sf_out``, ``sg_out``,
    ``sh_out``).

    One compiled loop per objective, chosen here in Python: a model compiles only the objectives
    it fits (STARHMM-STD fits softmaxes alone), and the two chunk bodies are not optimised again
    together inside one caller.
    """
    if kind == LOGISTIC:
        _logistic_range(W, active, PhiT, P, Q, level, lf_out, lg_out, lh_out, lo, hi, *_pairs(PhiT.shape[0]))
    else:
        _softmax_range(W, active, PhiT, Yt, level, sf_out, sg_out, sh_out, lo, hi, *_pairs(PhiT.shape[0]))


def _chunk_sums(kind, W, active, PhiT, P, Q, Yt, level, lf_out, lg_out, lh_out, sf_out, sg_out, sh_out,
                parallel_min):
    """Every chunk's lane sums (:func:`_chunk_range` over all chunks): on the calling thread below
    ``parallel_min`` samples, else split into contiguous ranges of chunks over the engine's
    threads (:func:`contacthmm.engine.threads.split_over_threads`).  Every chunk writes its own
    slot, so the sums are the same bits either way and on any number of threads.
    """
    n = PhiT.shape[1]
    nc = max(1, -(-n // CHUNK))
    args = (kind, W, active, PhiT, P, Q, Yt, level, lf_out, lg_out, lh_out, sf_out, sg_out, sh_out)
    split_over_threads(lambda lo, hi: _chunk_range(*args, lo, hi), nc, n >= parallel_min)


# --------------------------------------------------------------------------------------
# the Newton direction and the step bound
# --------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _direction(grad, H, jitter, d, L, u):
    """d = -H^-1 grad and the squared Newton decrement lambda^2 = grad . H^-1 grad of one group
    (``grad`` (D,), ``H`` (D, D); ``d`` (D,) is written, ``L`` (D, D) and ``u`` (D,) are scratch),
    by a Cholesky factorisation; returns lambda^2.

    A block that is not numerically positive definite (only possible with l2 = 0) is damped:
    H + mu I with mu = jitter x (its largest diagonal entry), then 10 mu, 100 mu, ... until the
    factorisation succeeds (a Levenberg step, still a descent direction).  Written out here
    because numba cannot catch numpy's LinAlgError, and the blocks are at most (K F1)^2.
    A block that never factorises (non-finite entries) gives d = 0, lambda^2 = 0.
    """
    D = grad.shape[0]
    for i in range(D):
        d[i] = 0.0
    scale = 0.0
    for i in range(D):
        scale = max(scale, abs(H[i, i]))
    mu = 0.0
    ok = False
    for attempt in range(40):
        ok = True
        for j in range(D):
            v = H[j, j] + mu
            for k in range(j):
                v -= L[j, k] * L[j, k]
            if not (v > 0.0) or not np.isfinite(v):
                ok = False
                break
            L[j, j] = np.sqrt(v)
            for i in range(j + 1, D):
                v = H[i, j]
                for k in range(j):
                    v -= L[i, k] * L[j, k]
                L[i, j] = v / L[j, j]
        if ok:
            break
        mu = jitter * scale if mu == 0.0 else 10.0 * mu
        if not (mu > 0.0) or not np.isfinite(mu):
            break
    if not ok:
        return 0.0
    # L u = -grad, L^T d = u;  lambda^2 = |u|^2
    s2 = 0.0
    for i in range(D):
        v = -grad[i]
        for k in range(i):
            v -= L[i, k] * u[k]
        u[i] = v / L[i, i]
        s2 += u[i] * u[i]
    for i in range(D - 1, -1, -1):
        v = u[i]
        for k in range(i + 1, D):
            v -= L[k, i] * d[k]
        d[i] = v / L[i, i]
    return s2


@njit(cache=True, error_model="numpy")
def step_bound(kind, d, lam2, l2, absmax, K):
    """An upper bound on f(x + d) - f(x) for the Newton step d of one group, from the pass at x
    alone (no pass at x + d): the self-concordance bound of :mod:`contacthmm.parts.logistic`,

        f(x + d) - f(x) <= -lambda^2 + (lambda^2 - l2 |d|^2) psi(r) / r^2 + l2/2 |d|^2,
        psi(r) = exp(r) - 1 - r,

    with r >= the largest change of a logit along d: sum_j |d_j| absmax_j (logistic), or the
    largest sum_j |d_kj - d_lj| absmax_j over pairs of classes k, l (softmax, ``K`` classes,
    d ordered (k, j)); ``absmax`` (F1,) the largest |phi_j| of each design column.  Non-finite
    input gives +inf (no bound).
    """
    F1 = absmax.shape[0]
    dd = 0.0
    for i in range(d.shape[0]):
        dd += d[i] * d[i]
    r = 0.0
    if kind == LOGISTIC:
        for j in range(F1):
            r += abs(d[j]) * absmax[j]
    else:
        for k in range(K):
            for l in range(k + 1, K):
                v = 0.0
                for j in range(F1):
                    v += abs(d[k * F1 + j] - d[l * F1 + j]) * absmax[j]
                r = max(r, v)
    if not (np.isfinite(r) and np.isfinite(lam2) and np.isfinite(dd)):
        return np.inf
    # psi(r) / r^2 = 1/2 + r/6 + r^2/24 + ...: the series where expm1 would cancel
    if r < PSI_SERIES_BELOW:
        psi_r2 = 0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r / 120.0))
    else:
        psi_r2 = (np.expm1(r) - r) / (r * r)
    curvature = max(lam2 - l2 * dd, 0.0)        # d^T H_data d (H = H_data + l2 I)
    return -lam2 + curvature * psi_r2 + 0.5 * l2 * dd


#: Below this r the bound's psi(r) / r^2 is summed as its series (truncation below 1e-17).
PSI_SERIES_BELOW = 1e-3


# --------------------------------------------------------------------------------------
# Newton's method over the groups (the method and its constants: contacthmm.parts.logistic)
# --------------------------------------------------------------------------------------
#: What a group waits for in :func:`newton_solve`: a pass at its current point (its gradient
#: and Hessian), a pass at a trial point x + t d (the line search), nothing more.
_REFRESH, _TRIAL, _IDLE = 0, 1, 2


@njit(cache=True, error_model="numpy")
def _copy_row(k, src, dst):
    # dst[k] = src[k], written out: a slice assignment compiles numba's shape-mismatch error
    # message machinery (seconds of compile time for nothing)
    for j in range(src.shape[1]):
        dst[k, j] = src[k, j]


@njit(cache=True, error_model="numpy")
def _take_derivatives(k, ge, He, g, H):
    # g[k] = ge[k], H[k] = He[k] (see _copy_row)
    D = g.shape[1]
    for i in range(D):
        g[k, i] = ge[k, i]
        for j in range(D):
            H[k, i, j] = He[k, i, j]


def newton_solve(kind, X0, PhiT, P, Q, Yt, l2, max_iter, threshold, step_tol, armijo, shrink, max_backtracks,
                 rounding, jitter, absmax):
    """Newton's method on G separable objectives, each step accepted on the self-concordance
    bound or by a line search (see :func:`contacthmm.parts.logistic.newton_minimize` for the
    rules and the constants).

    ``kind`` ``LOGISTIC`` (``P``, ``Q`` (G, n); ``Yt`` unused) or ``SOFTMAX`` (``Yt`` (G, K, n);
    ``P``, ``Q`` unused); ``X0`` (G, D) C-contiguous start (not written); ``threshold`` the
    stopping bound on lambda^2 / 2 (tol x n); ``absmax`` (F1,) the largest |phi_j| of every
    design column (for :func:`step_bound`).  Returns X (G, D), f_start (G,), f (G,) (the value at
    X, or its upper bound where the last step was accepted on the bound), steps (the most Newton
    steps of a group), passes, converged (G,).

    Every group has its own state (``_REFRESH``, ``_TRIAL``, ``_IDLE``); one pass serves all groups
    that wait for one, at the level the most demanding of them needs.  A short Python loop:
    a pass over the data (:func:`_chunk_sums`, on the engine's threads when the data are large),
    then :func:`_newton_advance` (compiled) consumes its chunk sums and says what the next pass
    computes.  The state lives in the arrays below, so nothing but the loop itself runs in Python
    (a few microseconds per pass).
    """
    G, D = X0.shape
    F1, n = PhiT.shape
    K = Yt.shape[1] if kind == SOFTMAX else 1
    nc = max(1, -(-n // CHUNK))
    NH = F1 * (F1 + 1) // 2
    # the chunk sums of both objectives (the one not minimised gets empty arrays)
    lf_out = np.zeros((nc if kind == LOGISTIC else 0, G))
    lg_out = np.zeros((nc if kind == LOGISTIC else 0, G, F1))
    lh_out = np.zeros((nc if kind == LOGISTIC else 0, G, NH))
    sf_out = np.zeros((nc if kind == SOFTMAX else 0, G))
    sg_out = np.zeros((nc if kind == SOFTMAX else 0, G, K, F1))
    sh_out = np.zeros((nc if kind == SOFTMAX else 0, G, max(K * (K - 1) // 2, 1), NH))
    X = np.array(X0, dtype=np.float64, order="C")
    Xe = X.copy()                        # the points of the next pass
    f = np.zeros(G)
    f_start = np.zeros(G)
    g = np.zeros((G, D))
    H = np.zeros((G, D, D))
    d = np.zeros((G, D))
    lam2 = np.zeros(G)
    t = np.ones(G)
    shrinks = np.zeros(G, np.int64)
    steps = np.zeros(G, np.int64)
    state = np.full(G, _REFRESH, np.int64)
    flags = np.zeros((_N_FLAGS, G), np.bool_)
    mask = np.zeros(G, np.bool_)         # the groups of the next pass
    sums = (lf_out, lg_out, lh_out, sf_out, sg_out, sh_out)
    rules = (float(l2), int(max_iter), float(threshold), float(step_tol), float(armijo), float(shrink),
             int(max_backtracks), float(rounding), float(jitter), absmax, K)
    group_state = (X, Xe, f, f_start, g, H, d, lam2, t, shrinks, steps, state, flags, mask)
    kind = int(kind)
    # the chunk sums reduced by the objective's own compiled function (so that a model compiles
    # only the objectives it fits); nothing to reduce before the first pass
    reduce = _logistic_reduce if kind == LOGISTIC else _softmax_reduce
    kind_sums = sums[:3] if kind == LOGISTIC else sums[3:]
    passes = 0
    level = _newton_advance(kind, False, False, *group_state, np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0, 0)),
                            *rules)
    while level >= 0:
        _chunk_sums(kind, Xe, mask, PhiT, P, Q, Yt, level, *sums, PARALLEL_MIN_SAMPLES)
        passes += 1
        level = _newton_advance(kind, True, passes == 1, *group_state, *reduce(Xe, rules[0], *kind_sums), *rules)
    return X, f_start, f, int(steps.max()) if G else 0, passes, flags[_CONVERGED].copy()


#: Rows of the per-group flags of :func:`_newton_advance`: the trial point's gradient and Hessian
#: are wanted; the trial is the one of the last step after the stopping test; converged; a new
#: direction is due (scratch of one call).
_DERIVS, _LAST, _CONVERGED, _NEED, _N_FLAGS = 0, 1, 2, 3, 4


@njit(cache=True, error_model="numpy")
def _newton_advance(kind, update, first, X, Xe, f, f_start, g, H, d, lam2, t, shrinks, steps, state, flags, mask,
                    fe, ge, He, l2, max_iter, threshold, step_tol, armijo, shrink, max_backtracks, rounding, jitter,
                    absmax, K):
    """One turn of :func:`newton_solve`'s loop: with ``update``, take the values ``fe`` (G,),
    gradients ``ge`` (G, D) and Hessians ``He`` (G, D, D) of the pass just made (its chunk sums
    reduced by :func:`_logistic_reduce` or :func:`_softmax_reduce`) at the points ``Xe`` of the
    groups in ``mask`` (``first``: the pass at the start),
    move every such group on (accept, backtrack or stop; new Newton directions, taken on the step
    bound without a pass where it proves the decrease); then write the next pass's points ``Xe``
    and groups ``mask``.  Returns the level of the next pass, or -1 when every group is idle.

    The group state is held in the arrays (written in place): ``X``, ``Xe``, ``g``, ``d`` (G, D),
    ``H`` (G, D, D), ``f``, ``f_start``, ``lam2``, ``t`` (G,), ``shrinks``, ``steps``, ``state``
    (G,) int64, ``flags`` (``_N_FLAGS``, G) bool.
    """
    G, D = X.shape
    derivs = flags[_DERIVS]
    last = flags[_LAST]
    converged = flags[_CONVERGED]
    if update:
        need = flags[_NEED]              # a new direction is due (scratch: a row of the flags, so
        for k in range(G):               # that no bool array is allocated here)
            need[k] = False
        for k in range(G):
            if not mask[k]:
                continue
            if state[k] == _REFRESH:
                f[k] = fe[k]
                _take_derivatives(k, ge, He, g, H)
                if first:
                    f_start[k] = fe[k]
                need[k] = True
            elif last[k]:
                # the last step after the stopping test: kept if f does not increase
                if fe[k] <= f[k]:
                    _copy_row(k, Xe, X)
                    f[k] = fe[k]
                converged[k] = True
                state[k] = _IDLE
            elif fe[k] <= f[k] - armijo * t[k] * lam2[k]:
                _copy_row(k, Xe, X)
                f[k] = fe[k]
                if derivs[k]:
                    _take_derivatives(k, ge, He, g, H)
                    need[k] = True
                elif steps[k] < max_iter:
                    state[k] = _REFRESH      # accepted after backtracking: gradient and Hessian there
                    derivs[k] = False
                else:
                    state[k] = _IDLE
            else:
                # backtracking, on values alone; a decrease below the rounding of f cannot be
                # tested: stop there, as when the shrinks run out (no sufficient decrease along d)
                t[k] *= shrink
                shrinks[k] += 1
                derivs[k] = False
                if shrinks[k] > max_backtracks or t[k] * lam2[k] <= rounding * abs(f[k]):
                    state[k] = _IDLE
                else:
                    for j in range(D):
                        Xe[k, j] = X[k, j] + t[k] * d[k, j]
        L = np.empty((D, D))
        u = np.empty(D)
        for k in range(G):
            if not need[k]:
                continue
            lam2[k] = _direction(g[k], H[k], jitter, d[k], L, u)
            t[k] = 1.0
            shrinks[k] = 0
            last[k] = False
            dmax = 0.0
            for j in range(D):
                dmax = max(dmax, abs(d[k, j]))
            below_rounding = lam2[k] <= rounding * abs(f[k])
            stop = (0.5 * lam2[k] <= threshold and dmax <= step_tol) or below_rounding
            if not stop and steps[k] >= max_iter:
                state[k] = _IDLE             # the step cap
                continue
            if not stop:
                steps[k] += 1
            bound = step_bound(kind, d[k], lam2[k], l2, absmax, K)
            if bound <= -armijo * lam2[k] or (stop and below_rounding and f_start[k] - f[k] > rounding * abs(f[k])):
                # the bound proves a sufficient decrease (or, after the stopping test, the change
                # is below the rounding of f and f is below its start by more): no pass needed
                for j in range(D):
                    X[k, j] += d[k, j]
                f[k] += min(bound, 0.0)
                if stop:
                    converged[k] = True
                    state[k] = _IDLE
                elif steps[k] < max_iter:
                    state[k] = _REFRESH
                    for j in range(D):
                        Xe[k, j] = X[k, j]
                else:
                    state[k] = _IDLE
            else:
                state[k] = _TRIAL
                last[k] = stop
                derivs[k] = not stop and steps[k] < max_iter
                for j in range(D):
                    Xe[k, j] = X[k, j] + d[k, j]
    # the next pass: every group that waits for one, at the level the most demanding one needs
    n_mask = 0
    level = VALUE
    for k in range(G):
        mask[k] = state[k] != _IDLE
        if mask[k]:
            n_mask += 1
            if state[k] == _REFRESH or derivs[k]:
                level = HESSIAN
    return level if n_mask > 0 else -1
