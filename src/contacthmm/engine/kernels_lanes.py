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
from numba import njit, prange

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


@njit(cache=True)
def fill_layout(y, X, offsets, lane_sequence, block_offsets, z, mask):
    """Copy every sequence into its lane: ``z[block_offsets[b] + u, :, l] = [x_t, y_t]`` and
    ``mask[...] = 1`` for step u of the sequence ``lane_sequence[b, l]`` (``z`` and ``mask``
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
                for j in range(R):
                    z[r0 + u, j, lane] = X[t0 + u, j]
                for i in range(Dy):
                    z[r0 + u, R + i, lane] = y[t0 + u, i]
                mask[r0 + u, lane] = 1.0


@njit(cache=True, error_model="numpy")
def _emissions(t0, n, z, Aem, Linv, const, B3, mx, r, q, w):
    """B3[u, k, l] = log b_u(k) - mx[u, l] with mx[u, l] = max_k log b_u(k) of lane l."""
    K, Dy, R = Aem.shape
    W = LANES
    for u in range(n):
        t = t0 + u
        for lane in range(W):
            mx[u, lane] = -np.inf
        for k in range(K):
            for i in range(Dy):
                for lane in range(W):
                    r[i, lane] = z[t, R + i, lane]
                for j in range(R):
                    a = Aem[k, i, j]
                    for lane in range(W):
                        r[i, lane] -= a * z[t, j, lane]
            for lane in range(W):
                q[lane] = 0.0
            for i in range(Dy):
                for lane in range(W):
                    w[lane] = 0.0
                for j in range(i + 1):
                    c = Linv[k, i, j]
                    for lane in range(W):
                        w[lane] += c * r[j, lane]
                for lane in range(W):
                    q[lane] += w[lane] * w[lane]
            ck = const[k]
            for lane in range(W):
                v = ck - 0.5 * q[lane]
                B3[u, k, lane] = v
                m = mx[u, lane]
                mx[u, lane] = v if v > m else m
        for k in range(K):
            for lane in range(W):
                B3[u, k, lane] -= mx[u, lane]


@njit(cache=True, error_model="numpy")
def _block(b, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
           Bflat, B3, Tflat, alpha, cs, csflat, logflat, mx, r, q, w, Ab, pib, keep, tot, inv, fail, ll,
           beta_a, beta_b, bb, gam, zz, gb, cb, wb, fb,
           log_lik, first, counts, gram_c, weight_c, failed):
    K = log_pi.shape[1]
    P = z.shape[1]
    W = LANES
    t0 = block_offsets[b]
    n = block_offsets[b + 1] - t0
    # per-lane model: initial probabilities and the transition matrix of each lane's sequence
    for lane in range(W):
        s = lane_sequence[b, lane]
        s = 0 if s < 0 else s
        Am = A[seq_matrix[s]]
        for i in range(K):
            pib[i, lane] = np.exp(log_pi[s, i])
            for j in range(K):
                Ab[i, j, lane] = Am[i, j]
        fail[lane] = 0.0
        ll[lane] = 0.0
    # 1. emission densities, shifted by their per-step maximum, exponentiated in one pass
    _emissions(t0, n, z, Aem, Linv, const, B3, mx, r, q, w)
    nkw = n * K * W
    vexp(Bflat[:nkw], Bflat[:nkw], Tflat[:nkw])
    # 2. scaled forward recursion; a padded (or failed) step keeps alpha and has c = 1
    for u in range(n):
        t = t0 + u
        for lane in range(W):
            tot[lane] = 0.0
        if u == 0:
            for k in range(K):
                for lane in range(W):
                    v = pib[k, lane] * B3[0, k, lane]
                    gam[k, lane] = v
                    tot[lane] += v
        else:
            for j in range(K):
                for lane in range(W):
                    gam[j, lane] = 0.0
                for i in range(K):
                    for lane in range(W):
                        gam[j, lane] += alpha[u - 1, i, lane] * Ab[i, j, lane]
                for lane in range(W):
                    v = gam[j, lane] * B3[u, j, lane]
                    gam[j, lane] = v
                    tot[lane] += v
        for lane in range(W):
            m = mask[t, lane]
            c = tot[lane]
            mxl = mx[u, lane]
            good = (c >= SCALE_FLOOR) & (c <= _FLOAT_MAX) & (mxl >= -_FLOAT_MAX) & (mxl <= _FLOAT_MAX)
            real = m > 0.0
            k_ = real & good
            fail[lane] = 1.0 if (real & (not good)) else fail[lane]
            keep[lane] = 1.0 if k_ else 0.0
            cc = c if k_ else 1.0
            cs[u, lane] = cc
            inv[lane] = 1.0 / cc
            ll[lane] += mxl if k_ else 0.0
        for k in range(K):
            for lane in range(W):
                v = gam[k, lane] * inv[lane]
                prev = alpha[u - 1, k, lane] if u > 0 else 1.0
                alpha[u, k, lane] = v if keep[lane] > 0.0 else prev
    nw = n * W
    vlog(csflat[:nw], logflat[:nw], Tflat[:nw])
    for u in range(n):
        for lane in range(W):
            ll[lane] += logflat[u * W + lane]
    # 3. scaled backward recursion fused with the statistics of each step, into block
    #    accumulators of every lane
    for x in range(gb.shape[0]):
        gb[x] = 0.0
    for x in range(cb.shape[0]):
        cb[x] = 0.0
    for x in range(wb.shape[0]):
        wb[x] = 0.0
    beta = beta_a
    nxt = beta_b
    for k in range(K):
        for lane in range(W):
            beta[k, lane] = 1.0
    for u in range(n - 1, -1, -1):
        t = t0 + u
        if u < n - 1:
            beta, nxt = nxt, beta           # nxt: beta_u+1
            for lane in range(W):
                inv[lane] = 1.0 / cs[u + 1, lane]
                keep[lane] = mask[t + 1, lane]
            for j in range(K):
                for lane in range(W):
                    bb[j, lane] = B3[u + 1, j, lane] * nxt[j, lane]
            for i in range(K):
                for lane in range(W):
                    tot[lane] = 0.0
                for j in range(K):
                    for lane in range(W):
                        tot[lane] += Ab[i, j, lane] * bb[j, lane]
                for lane in range(W):
                    v = tot[lane] * inv[lane]
                    real = keep[lane] > 0.0
                    fail[lane] = 1.0 if (real & (not (v <= BACKWARD_CEILING))) else fail[lane]
                    beta[i, lane] = v if real else 1.0
            # expected transition counts of u -> u + 1 (zero where step u + 1 is padding)
            for i in range(K):
                for lane in range(W):
                    gam[i, lane] = alpha[u, i, lane] * inv[lane] * keep[lane]
                for j in range(K):
                    o = (i * K + j) * W
                    for lane in range(W):
                        cb[o + lane] += gam[i, lane] * Ab[i, j, lane] * bb[j, lane]
        # gamma_u, weighted by the mask of step u
        for lane in range(W):
            tot[lane] = 0.0
        for k in range(K):
            for lane in range(W):
                v = alpha[u, k, lane] * beta[k, lane]
                gam[k, lane] = v
                tot[lane] += v
        for lane in range(W):
            inv[lane] = mask[t, lane] / tot[lane]
        for k in range(K):
            for lane in range(W):
                v = gam[k, lane] * inv[lane]
                gam[k, lane] = v
                wb[k * W + lane] += v
        if u == 0:
            for k in range(K):
                for lane in range(W):
                    fb[k, lane] = gam[k, lane]
        for i in range(P):
            for j in range(i + 1):
                for lane in range(W):
                    zz[lane] = z[t, i, lane] * z[t, j, lane]
                for k in range(K):
                    o = ((k * P + i) * P + j) * W
                    for lane in range(W):
                        gb[o + lane] += gam[k, lane] * zz[lane]
    # 4. the block's lanes into the per-sequence outputs and the chunk's sums, in lane order
    for lane in range(W):
        s = lane_sequence[b, lane]
        if s < 0:
            continue
        if fail[lane] > 0.0:
            failed[s] = True
            continue
        log_lik[s] = ll[lane]
        for k in range(K):
            first[s, k] = fb[k, lane]
            weight_c[k] += wb[k * W + lane]
            for j in range(K):
                counts[s, k, j] = cb[(k * K + j) * W + lane]
            for i in range(P):
                for j in range(i + 1):
                    gram_c[k, i, j] += gb[((k * P + i) * P + j) * W + lane]


@njit(cache=True, error_model="numpy")
def _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
           log_lik, first, counts, gram, weight, failed):
    K = log_pi.shape[1]
    Dy = Aem.shape[1]
    P = z.shape[1]
    W = LANES
    n_blocks = lane_sequence.shape[0]
    longest = 1
    for b in range(c, n_blocks, n_chunks):
        longest = max(longest, block_offsets[b + 1] - block_offsets[b])
    # scratch of the chunk, reused by its blocks
    Bflat = np.empty(longest * K * W)
    B3 = Bflat.reshape((longest, K, W))
    Tflat = np.empty(longest * K * W)
    alpha = np.empty((longest, K, W))
    csflat = np.empty(longest * W)
    cs = csflat.reshape((longest, W))
    logflat = np.empty(longest * W)
    mx = np.empty((longest, W))
    r = np.empty((Dy, W))
    q = np.empty(W)
    w = np.empty(W)
    Ab = np.empty((K, K, W))
    pib = np.empty((K, W))
    keep = np.empty(W)
    tot = np.empty(W)
    inv = np.empty(W)
    fail = np.empty(W)
    ll = np.empty(W)
    beta_a = np.empty((K, W))
    beta_b = np.empty((K, W))
    bb = np.empty((K, W))
    gam = np.empty((K, W))
    zz = np.empty(W)
    gb = np.empty(K * P * P * W)
    cb = np.empty(K * K * W)
    wb = np.empty(K * W)
    fb = np.zeros((K, W))
    for b in range(c, n_blocks, n_chunks):
        _block(b, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               Bflat, B3, Tflat, alpha, cs, csflat, logflat, mx, r, q, w, Ab, pib, keep, tot, inv, fail, ll,
               beta_a, beta_b, bb, gam, zz, gb, cb, wb, fb,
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
        log_pi.shape[0], lane_sequence.shape[0], log_pi.shape[1], z.shape[1])
    for c in prange(n_chunks):
        _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               log_lik, first, counts, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, first, counts, G, w, failed


@njit(cache=True)
def lanes_em_statistics_serial(log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask):
    """``lanes_em_statistics`` on one thread (small batches); the same numbers."""
    n_chunks, log_lik, first, counts, gram, weight, failed = _outputs(
        log_pi.shape[0], lane_sequence.shape[0], log_pi.shape[1], z.shape[1])
    for c in range(n_chunks):
        _chunk(c, n_chunks, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, mask,
               log_lik, first, counts, gram, weight, failed)
    G, w = _reduced(gram, weight)
    return log_lik, first, counts, G, w, failed
