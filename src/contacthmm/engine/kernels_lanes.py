"""The fused EM kernel with ``LANES`` sequences side by side in the SIMD lanes (private; used by
``contacthmm.engine.messages.em_statistics`` through a ``messages.LaneLayout``).

The same statistics as ``kernels_fused.fused_em_statistics`` -- log-likelihood, first-step
posteriors and expected transition counts per sequence, the posterior-weighted Gram matrices
G_k = sum_t gamma_t(k) z_t z_t^T of z_t = [x_t, y_t] and the weights n_k = sum_t gamma_t(k) --
computed for a *block* of ``LANES`` sequences at once: every innermost loop runs over the lanes
with a constant trip count, so LLVM turns it into packed AVX-512 (one register of 8 float64) or
AVX2 (two registers) instructions. The model sizes K, Dy, R stay runtime values (the lane loop
alone carries the vectorisation).

Layout (made once per fit by ``messages.LaneLayout``): the sequences sorted by length (stable)
and grouped ``LANES`` at a time into blocks; block b occupies the rows
``block_offsets[b]:block_offsets[b + 1]`` (its longest sequence) of the lane-major copy
``z[row, p, lane]`` of [x, y], and ``mask[row, lane]`` is 1 on a real step and 0 on padding.

Padding rule (branch-free, so the results of a lane are exactly those of its unpadded
recursion): on a padded step the lane keeps alpha unchanged, its scale is c = 1 (log c = 0),
beta = 1, and every statistic of the step is multiplied by the 0/1 mask (padded data are zeros,
so the products are finite and the added terms exactly 0).

Failure: a lane whose step normaliser falls below ``SCALE_FLOOR`` (or is not finite), whose
best emission log-density is not finite, or whose backward message exceeds
``BACKWARD_CEILING`` sets ``failed[s]`` and adds nothing; the caller recomputes it in log space.

Determinism: each lane keeps its own block accumulators; at the end of a block they are added
lane by lane (in lane order) into the partial sums of its chunk (``BLOCKS_PER_CHUNK`` blocks,
a fixed set for a given layout), and the chunks are added in order after the parallel loop:
the same bits on any number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import carray, njit, prange, types
from numba.extending import intrinsic

from contacthmm.engine.vector_math import vexp, vlog

#: Sequences per block: the SIMD width. 8 float64 fill one AVX-512 register (two AVX2 ones);
#: measured against 4 on the development machine (AVX-512): 8 was faster by 1.3-1.5x on both
#: benchmark models, and on AVX2 the loop is simply unrolled over two registers.
LANES = 8
#: Blocks per chunk (one task of the parallel loop, one set of scratch buffers and one partial
#: sum of the statistics); chunk c holds the blocks c, c + n_chunks, ... so that, with the
#: blocks sorted by length, every chunk gets a similar share of short and long blocks.
BLOCKS_PER_CHUNK = 4
#: A step normaliser c_t below this fails the lane (the exact log-space fallback recomputes
#: it). The shifted densities come from ``vexp``, which returns exp(-708) ~ 3.3e-308 instead of
#: a smaller number or 0; next to c_t >= 1e-280 that substitution is below 1e-27 relative.
SCALE_FLOOR = 1e-280
#: A backward message above this (or NaN) fails the lane (the scalar kernel flags inf).
BACKWARD_CEILING = 1e300
_FLOAT_MAX = np.finfo(np.float64).max
#: Contraction to fused multiply-adds only: no "no NaN / no inf" assumption, since the failure
#: checks compare against NaN and inf.
_FASTMATH = {"contract"}
#: The block sums (Gram matrices, weights) also reassociate, so that they vectorise; the order
#: is fixed by the compiled code, the same on every thread.
_FASTMATH_SUM = {"contract", "reassoc", "nsz"}


@njit(cache=True)
def fill_layout(y, X, offsets, lane_sequence, block_offsets, z, mask):
    """Copy every sequence into its lane: ``z[:, (block_offsets[b] + u) * LANES + l] = [x_t, y_t]``
    and ``mask[...] = 1`` for step u of the sequence ``lane_sequence[b, l]`` (``z`` and ``mask``
    arrive zeroed)."""
    R = X.shape[1]
    Dy = y.shape[1]
    n_blocks, W = lane_sequence.shape
    for b in range(n_blocks):
        r0 = block_offsets[b]
        for lane in range(W):
            s = lane_sequence[b, lane]
            if s < 0:
                continue
            t0 = offsets[s]
            for u in range(offsets[s + 1] - t0):
                x = (r0 + u) * W + lane
                for j in range(R):
                    z[j, x] = X[t0 + u, j]
                for i in range(Dy):
                    z[R + i, x] = y[t0 + u, i]
                mask[x] = 1.0


@intrinsic
def _stack_doubles(typingctx, n):
    """A pointer to ``n`` float64 on the stack of the calling function (an LLVM alloca).

    LLVM knows that such a buffer aliases no array argument or heap array, so the lane loops
    that use it need no run-time overlap checks before their vector code."""
    sig = types.CPointer(types.float64)(types.intp)

    def codegen(context, builder, signature, args):
        return builder.alloca(context.get_value_type(types.float64), size=args[0])

    return sig, codegen


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH_SUM)
def _dot(a, b, n):
    """sum_x a[x] b[x] over x < n, vectorised (a fixed summation order for a given CPU)."""
    acc = 0.0
    for x in range(n):
        acc += a[x] * b[x]
    return acc


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH_SUM)
def _total(a, n):
    """sum_x a[x] over x < n, vectorised (a fixed summation order for a given CPU)."""
    acc = 0.0
    for x in range(n):
        acc += a[x]
    return acc


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _emissions(base, nw, z, Aem, Linv, const, B, mxb, r, q, wv):
    """B[k, x] = log b(k) - mxb[x] with mxb[x] = max_k log b(k), for the flat steps x < nw of a
    block (x = u * LANES + lane): long loops over all the block's steps and lanes."""
    K, Dy, R = Aem.shape
    for x in range(nw):
        mxb[x] = -np.inf
    for k in range(K):
        for i in range(Dy):
            zi = z[R + i]
            ri = r[i]
            for x in range(nw):
                ri[x] = zi[base + x]
            for j in range(R):
                a = Aem[k, i, j]
                zj = z[j]
                for x in range(nw):
                    ri[x] -= a * zj[base + x]
        for x in range(nw):
            q[x] = 0.0
        for i in range(Dy):
            c = Linv[k, i, 0]
            r0 = r[0]
            for x in range(nw):
                wv[x] = c * r0[x]
            for j in range(1, i + 1):
                c = Linv[k, i, j]
                rj = r[j]
                for x in range(nw):
                    wv[x] += c * rj[x]
            for x in range(nw):
                q[x] += wv[x] * wv[x]
        ck = const[k]
        Bk = B[k]
        for x in range(nw):
            v = ck - 0.5 * q[x]
            Bk[x] = v
            m = mxb[x]
            mxb[x] = v if v > m else m
    for k in range(K):
        Bk = B[k]
        for x in range(nw):
            Bk[x] -= mxb[x]


# The per-step lane loops below keep their small buffers on the stack (``_stack_doubles``):
# with W a run-time value they stay loops, which LLVM vectorises (with W a compile-time 8
# they would be unrolled into scalar code, numba running no SLP vectoriser).
@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _block(b, K, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
           B, T, alpha, gamma, cs, logc, mxb, r, q, wv,
           log_lik, first, counts, gram_c, weight_c, failed):
    P = z.shape[0]
    W = lane_sequence.shape[1]             # LANES, as a run-time value: see above
    t0 = block_offsets[b]
    n = block_offsets[b + 1] - t0
    base = t0 * W
    nw = n * W
    Ab = carray(_stack_doubles(K * K * W), (K * K, W))
    pib = carray(_stack_doubles(K * W), (K, W))
    gam = carray(_stack_doubles(K * W), (K, W))
    prev = carray(_stack_doubles(K * W), (K, W))
    beta = carray(_stack_doubles(K * W), (K, W))
    bb = carray(_stack_doubles(K * W), (K, W))
    cb = carray(_stack_doubles(K * K * W), (K * K, W))
    one = carray(_stack_doubles(6 * W), (6, W))
    tot, inv, keep, fail, ll, ccs = one[0], one[1], one[2], one[3], one[4], one[5]
    # per-lane model: initial probabilities and the transition matrix of each lane's sequence
    for lane in range(W):
        s = lane_sequence[b, lane]
        s = 0 if s < 0 else s
        Am = A[seq_matrix[s]]
        for i in range(K):
            pib[i, lane] = np.exp(log_pi[s, i])
            for j in range(K):
                Ab[i * K + j, lane] = Am[i, j]
                cb[i * K + j, lane] = 0.0
        fail[lane] = 0.0
        ll[lane] = 0.0
    # 1. emission densities of every step of the block, shifted and exponentiated
    _emissions(base, nw, z, Aem, Linv, const, B, mxb, r, q, wv)
    for k in range(K):
        vexp(B[k, :nw], B[k, :nw], T[:nw])
    # 2. scaled forward recursion; a padded (or failed) step keeps alpha and has c = 1
    for u in range(n):
        o = u * W
        for lane in range(W):
            tot[lane] = 0.0
        if u == 0:
            for k in range(K):
                for lane in range(W):
                    v = pib[k, lane] * B[k, lane]
                    gam[k, lane] = v
                    tot[lane] += v
                    prev[k, lane] = 1.0
        else:
            for j in range(K):
                for lane in range(W):
                    gam[j, lane] = 0.0
                for i in range(K):
                    for lane in range(W):
                        gam[j, lane] += prev[i, lane] * Ab[i * K + j, lane]
                for lane in range(W):
                    v = gam[j, lane] * B[j, o + lane]
                    gam[j, lane] = v
                    tot[lane] += v
        for lane in range(W):
            c = tot[lane]
            mxl = mxb[o + lane]
            good = (c >= SCALE_FLOOR) & (c <= _FLOAT_MAX) & (mxl >= -_FLOAT_MAX) & (mxl <= _FLOAT_MAX)
            real = mask[base + o + lane] > 0.0
            k_ = real & good
            fail[lane] = 1.0 if (real & (not good)) else fail[lane]
            keep[lane] = 1.0 if k_ else 0.0
            cc = c if k_ else 1.0
            ccs[lane] = cc
            inv[lane] = 1.0 / cc
            ll[lane] += mxl if k_ else 0.0
        for lane in range(W):
            cs[o + lane] = ccs[lane]
        for k in range(K):
            for lane in range(W):
                v = gam[k, lane] * inv[lane]
                a = v if keep[lane] > 0.0 else prev[k, lane]
                prev[k, lane] = a
                alpha[k, o + lane] = a
    vlog(cs[:nw], logc[:nw], T[:nw])
    for u in range(n):
        o = u * W
        for lane in range(W):
            ll[lane] += logc[o + lane]
    # 3. scaled backward recursion, the posteriors gamma of every step (weighted by the mask)
    #    and the expected transition counts of every lane
    for k in range(K):
        for lane in range(W):
            beta[k, lane] = 1.0
    for u in range(n - 1, -1, -1):
        o = u * W
        if u < n - 1:
            o1 = o + W
            for lane in range(W):
                inv[lane] = 1.0 / cs[o1 + lane]
                keep[lane] = mask[base + o1 + lane]
            for j in range(K):
                for lane in range(W):
                    bb[j, lane] = B[j, o1 + lane] * beta[j, lane]          # beta_u+1 here
            for i in range(K):
                for lane in range(W):
                    tot[lane] = 0.0
                for j in range(K):
                    for lane in range(W):
                        tot[lane] += Ab[i * K + j, lane] * bb[j, lane]
                for lane in range(W):
                    v = tot[lane] * inv[lane]
                    real = keep[lane] > 0.0
                    fail[lane] = 1.0 if (real & (not (v <= BACKWARD_CEILING))) else fail[lane]
                    beta[i, lane] = v if real else 1.0
            # expected transition counts of u -> u + 1 (zero where step u + 1 is padding)
            for i in range(K):
                for lane in range(W):
                    gam[i, lane] = alpha[i, o + lane] * inv[lane] * keep[lane]
                for j in range(K):
                    for lane in range(W):
                        cb[i * K + j, lane] += gam[i, lane] * Ab[i * K + j, lane] * bb[j, lane]
        for lane in range(W):
            tot[lane] = 0.0
        for k in range(K):
            for lane in range(W):
                v = alpha[k, o + lane] * beta[k, lane]
                gam[k, lane] = v
                tot[lane] += v
        for lane in range(W):
            inv[lane] = mask[base + o + lane] / tot[lane]
        for k in range(K):
            for lane in range(W):
                gamma[k, o + lane] = gam[k, lane] * inv[lane]
    # 4. a failed lane adds nothing; the others' per-sequence results, in lane order
    any_failed = False
    for lane in range(W):
        s = lane_sequence[b, lane]
        if s < 0:
            continue
        if fail[lane] > 0.0:
            failed[s] = True
            any_failed = True
            continue
        log_lik[s] = ll[lane]
        for k in range(K):
            first[s, k] = gamma[k, lane]
            for j in range(K):
                counts[s, k, j] = cb[k * K + j, lane]
    if any_failed:
        for k in range(K):
            for u in range(n):
                for lane in range(W):
                    if fail[lane] > 0.0:
                        gamma[k, u * W + lane] = 0.0
    # 5. the block's Gram matrices and weights, added into the chunk's sums
    for k in range(K):
        gk = gamma[k]
        weight_c[k] += _total(gk, nw)
        for i in range(P):
            for x in range(nw):
                q[x] = gk[x] * z[i, base + x]
            for j in range(i + 1):
                gram_c[k, i, j] += _dot(q, z[j, base:], nw)


@njit(cache=True, error_model="numpy")
def _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
           log_lik, first, counts, gram, weight, failed):
    K, Dy, R = Aem.shape
    W = lane_sequence.shape[1]
    n_blocks = lane_sequence.shape[0]
    longest = 1
    for b in range(c, n_blocks, n_chunks):
        longest = max(longest, block_offsets[b + 1] - block_offsets[b])
    # heap scratch of the chunk, reused by its blocks
    m = longest * W
    B = np.empty((K, m))
    T = np.empty(m)
    alpha = np.empty((K, m))
    gamma = np.empty((K, m))
    cs = np.empty(m)
    logc = np.empty(m)
    mxb = np.empty(m)
    r = np.empty((Dy, m))
    q = np.empty(m)
    wv = np.empty(m)
    for b in range(c, n_blocks, n_chunks):
        _block(b, K, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               B, T, alpha, gamma, cs, logc, mxb, r, q, wv,
               log_lik, first, counts, gram[c], weight[c], failed)


@njit(cache=True)
def _outputs(n_seq, n_blocks, K, P):
    n_chunks = max(1, (n_blocks + BLOCKS_PER_CHUNK - 1) // BLOCKS_PER_CHUNK)
    log_lik = np.zeros(n_seq)
    first = np.zeros((n_seq, K))
    counts = np.zeros((n_seq, K, K))
    gram = np.zeros((n_chunks, K, P, P))
    weight = np.zeros((n_chunks, K))
    failed = np.zeros(n_seq, dtype=np.bool_)
    return n_chunks, log_lik, first, counts, gram, weight, failed


@njit(cache=True)
def _reduced(gram, weight):
    G = np.zeros(gram.shape[1:])
    w = np.zeros(weight.shape[1])
    for c in range(gram.shape[0]):          # chunks in order: thread-count independent
        G += gram[c]
        w += weight[c]
    K, P, _ = G.shape
    for k in range(K):
        for i in range(P):
            for j in range(i):
                G[k, j, i] = G[k, i, j]
    return G, w


@njit(cache=True, parallel=True)
def lanes_em_statistics(log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask):
    """EM statistics of every sequence, ``LANES`` sequences per block, parallel over chunks.

    Parameters
    ----------
    log_pi : (S, K)        log initial probabilities (original sequence order)
    A : (M, K, K)          transition matrices (probabilities); sequence s uses A[seq_matrix[s]]
    Aem : (K, Dy, R), Linv : (K, Dy, Dy) (inverse lower Cholesky factors), const : (K,)
    lane_sequence : (n_blocks, LANES) sequence of each lane (-1: an empty lane)
    block_offsets : (n_blocks + 1,) first row of each block in ``z`` / ``mask``
    z : (rows, R + Dy, LANES) lane-major [x, y]; mask : (rows, LANES) 1 on real steps

    Returns
    -------
    log_lik (S,), first (S, K), counts (S, K, K), gram (K, P, P), weight (K,), failed (S,): as
    ``kernels_fused.fused_em_statistics``; failed sequences contribute nothing.
    """
    n_chunks, log_lik, first, counts, gram, weight, failed = _outputs(
        log_pi.shape[0], lane_sequence.shape[0], log_pi.shape[1], z.shape[0])
    for c in prange(n_chunks):
        _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               log_lik, first, counts, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, first, counts, G, w, failed


@njit(cache=True)
def lanes_em_statistics_serial(log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask):
    """``lanes_em_statistics`` on one thread (small batches); the same numbers."""
    n_chunks, log_lik, first, counts, gram, weight, failed = _outputs(
        log_pi.shape[0], lane_sequence.shape[0], log_pi.shape[1], z.shape[0])
    for c in range(n_chunks):
        _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               log_lik, first, counts, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, first, counts, G, w, failed
