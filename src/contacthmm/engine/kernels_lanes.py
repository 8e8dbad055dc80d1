"""The fused EM kernel with ``LANES`` sequences side by side in the SIMD lanes (private; used by
``contacthmm.engine.em_stats.em_statistics`` through a ``em_stats.LaneLayout``).

The same statistics as ``kernels_fused.fused_em_statistics`` -- log-likelihood, first-step
posteriors and expected transition counts per sequence, the posterior-weighted Gram matrices
G_k = sum_t gamma_t(k) z_t z_t^T of z_t = [x_t, y_t] and the weights n_k = sum_t gamma_t(k) --
computed for a *block* of ``LANES`` sequences at once, so that one packed AVX-512 / AVX2
instruction advances several recursions:

* the emission densities (whitened residuals) and the Gram sums run as long loops over all the
  (step, lane) pairs of a block (Dy, R, P runtime values);
* the scaled forward and backward recursions run a few loops over the lanes per step, the loops
  over the K modes unrolled inside them: K is the length of the tuple ``modes``, a compile-time
  constant (the kernel, ``_share``, is compiled once per K <= ``MAX_STATES``).

Threads: ``_share`` releases the GIL and computes chunks until none is left, each taken from a
shared counter (``engine.claim``); the calling thread and ``numba.get_num_threads() - 1``
worker threads (a pool made on first use) run it at once.  So a thread that starts late (the
hand-off to a sleeping worker takes ~0.1 ms) or is slowed by another process on its core takes
fewer chunks instead of keeping the others waiting.

Layout (made once per fit by ``em_stats.LaneLayout``): the sequences sorted by length (stable)
and grouped ``LANES`` at a time into blocks; block b holds the steps
``block_offsets[b]:block_offsets[b + 1]`` (as many as its longest sequence), and step u of lane
l is column ``(block_offsets[b] + u) * LANES + l`` of the lane-major copy ``z`` (R + Dy, .) of
[x, y]; ``lane_length[b, l]`` is the length of that lane's sequence (0 for an empty lane), so a
step u is real below it and padding from it on (no per-step mask is stored).

Padding rule (branch-free, so the results of a lane are exactly those of its unpadded
recursion): on a padded step the lane keeps alpha unchanged, its scale is c = 1 (log c = 0),
beta = 1, and every statistic of the step is multiplied by a 0/1 weight (padded data are zeros,
so the products are finite and the added terms exactly 0).

Failure: a lane whose step normaliser falls below ``SCALE_FLOOR`` (or is not finite), whose
best emission log-density is not finite, or whose backward message exceeds
``BACKWARD_CEILING`` sets ``failed[s]`` and adds nothing; the caller recomputes it in log space.

Determinism: the per-sequence results of a lane depend on that lane alone; a block's Gram
sums are taken in an order fixed by the compiled code and added into the partial sums of its
chunk (``BLOCKS_PER_CHUNK`` blocks, a fixed set for a given layout), and the chunks are added
in order after all the shares are done: the same bits on any number of threads.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

from contacthmm.engine.claim import claim, new_counter
from contacthmm.engine.kernels_fused import reduce_chunks
from contacthmm.engine.threads import run_shares
from contacthmm.engine.vector_math import exp_fma, log_fma
from contacthmm.errors import ModelError
from contacthmm.parts.rows_gaussian import residual_log_density_lane

#: Sequences per block. 8 float64 fill one AVX-512 register (two AVX2 ones). Measured on the
#: development machine (AVX-512, where LLVM chooses 256-bit vectors) on both benchmark models,
#: 4, 8 and 16 lanes ran within 10 % of each other; 8 pads less than 16 and leaves the kernel
#: room for 512-bit vectors. (The kernel's per-lane state has rows of LANES numbers: a layout must
#: have exactly LANES lanes, ``lane_sequence.shape[1]``.)
LANES = 8
#: Largest number of modes the lane kernel is compiled for (once per K, its loops over modes
#: unrolled); a model with more modes runs on the scalar fused kernel.
MAX_STATES = 8
#: Blocks per chunk (one task of the parallel loop, one set of scratch buffers and one partial
#: sum of the statistics); chunk c holds the blocks c, c + n_chunks, ... so that, with the
#: blocks sorted by length, every chunk gets a similar share of short and long blocks.
BLOCKS_PER_CHUNK = 4
#: Flat (step, lane) pairs per tile of the emission densities: 32 steps of 8
#: lanes, so that a tile's data (R + Dy rows) and scratch (~2 K + Dy + 3 rows) stay in the L1
#: cache through the tens of passes over it (a whole block of 120 steps is 5x larger than L1).
TILE = 256
#: A step normaliser c_t below this fails the lane (the exact log-space fallback recomputes
#: it). The shifted densities come from ``exp_fma``, which returns exp(-708) ~ 3.3e-308 instead of
#: a smaller number or 0; next to c_t >= 1e-280 that substitution is below 1e-27 relative.
SCALE_FLOOR = 1e-280
#: Shifted densities b~, transition probabilities, normalised forward messages and backward
#: messages below this are set to 0: their share of any sum of the recursion is below 1e-100
#: relative, and products of three such factors stay normal numbers (a subnormal one costs the
#: x86 CPU ~100 cycles; in the ARHMM benchmark 0.1 % of the forward messages were subnormal and
#: the kernel 1.3x slower). Should a flush leave a step without probability, the lane fails and
#: is recomputed in log space.
NEGLIGIBLE = 1e-100
FLUSH_BELOW = np.log(NEGLIGIBLE)
#: A backward message above this (or NaN) fails the lane (the scalar kernel flags inf).
BACKWARD_CEILING = 1e300
_FLOAT_MAX = np.finfo(np.float64).max
#: Contraction to fused multiply-adds only: no "no NaN / no inf" assumption, since the failure
#: checks compare against NaN and inf.
_FASTMATH = {"contract"}
#: The block sums (Gram matrices, weights) also reassociate, so that they vectorise; the order
#: is fixed by the compiled code, the same on every thread.
_FASTMATH_SUM = {"contract", "reassoc", "nsz"}


@njit(cache=True, nogil=True)
def fill_layout(y, X, offsets, lane_sequence, block_offsets, z, lane_length, lo, hi):
    """Copy every sequence of the blocks ``lo:hi`` into its lane:
    ``z[:, (block_offsets[b] + u) * LANES + l] = [x_t, y_t]`` for step u of the sequence
    ``lane_sequence[b, l]``, whose length goes to ``lane_length[b, l]``; the padding columns get
    zeros (``z`` and ``lane_length`` may arrive uninitialised). One writer per block: the blocks
    can be filled by several threads at once."""
    R = X.shape[1]
    Dy = y.shape[1]
    W = lane_sequence.shape[1]
    start = np.zeros(W, dtype=np.int64)
    for b in range(lo, hi):
        r0 = block_offsets[b]
        for lane in range(W):
            s = lane_sequence[b, lane]
            start[lane] = offsets[s] if s >= 0 else 0
            lane_length[b, lane] = offsets[s + 1] - offsets[s] if s >= 0 else 0
        # step by step across the lanes: contiguous writes, one read stream per lane
        for u in range(block_offsets[b + 1] - r0):
            x0 = (r0 + u) * W
            for lane in range(W):
                real = u < lane_length[b, lane]
                t = start[lane] + u if real else 0
                for j in range(R):
                    z[j, x0 + lane] = X[t, j] if real else 0.0
                for i in range(Dy):
                    z[R + i, x0 + lane] = y[t, i] if real else 0.0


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
def _total(a, n):
    """sum_x a[x] over x < n, vectorised (a fixed summation order for a given CPU)."""
    acc = 0.0
    for x in range(n):
        acc += a[x]
    return acc


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _densities(base, nw, z, Aem, Linv, const, E, mx, Lt, r, wv):
    """E[k, x] = exp(log b(k) - mx[x]) with mx[x] = max_k log b(k), 0 where that is below
    ``FLUSH_BELOW``, for the flat steps x < nw of a block (x = u * LANES + lane).

    Long loops over the block's steps and lanes, ``TILE`` of them at a time (the residual-Gaussian
    row of ``parts.rows_gaussian`` over a tile), so that the data of a tile and its scratch
    (``Lt`` (K, TILE), ``r`` (Dy, TILE), ``wv``) stay in the L1 cache through all the passes
    over it (each element's arithmetic is the same as over the whole block at once)."""
    K, Dy, R = Aem.shape
    for x0 in range(0, nw, TILE):
        m = min(TILE, nw - x0)
        b0 = base + x0
        mxb = mx[x0:x0 + m]
        for x in range(m):
            mxb[x] = -np.inf
        for k in range(K):
            Lk = Lt[k]
            residual_log_density_lane(z, R, b0, m, Aem, Linv, const, k, r, wv, Lk)
            for x in range(m):
                v = Lk[x]
                mm = mxb[x]
                mxb[x] = v if v > mm else mm
        for k in range(K):
            _shifted_exp(Lt[k], mxb, E[k, x0:x0 + m], m)


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _logs(c, out, n):
    """out[x] = log(c[x]) for x < n (normal c[x] > 0), one vectorised loop."""
    for x in range(n):
        out[x] = log_fma(c[x])


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _shifted_exp(L, mx, E, m):
    """E[x] = exp(L[x] - mx[x]), 0 where that is below ``FLUSH_BELOW``, x < m: one vectorised
    loop (``exp_fma``; three passes of ``vexp`` and two more took 1.4x as long in the kernel)."""
    for x in range(m):
        v = L[x] - mx[x]
        e = exp_fma(v)
        E[x] = e if v >= FLUSH_BELOW else 0.0


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH_SUM)
def _pair_sums(modes, gamma, zi, zj, nw, out):
    """out[k] = sum_x gamma[k, x] zi[x] zj[x] for every mode k (K = len(modes), a compile-time
    constant) in one pass over the flat steps x < nw, the K sums in registers."""
    K = len(modes)
    acc = carray(_stack_doubles(K), (K,))
    for k in range(K):
        acc[k] = 0.0
    for x in range(nw):
        zz = zi[x] * zj[x]
        for k in range(K):
            acc[k] += gamma[k, x] * zz
    for k in range(K):
        out[k] = acc[k]


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def _gram_sums(modes, gamma, z, base, nw, sums, gram_c, weight_c):
    """gram_c[k, i, j] += sum_x gamma[k, x] z[i, base + x] z[j, base + x] (j <= i) and
    weight_c[k] += sum_x gamma[k, x] over the flat steps x < nw of a block; the summation order
    is fixed by the compiled code, the same on every thread (``sums`` holds K numbers).

    One pass per pair (i, j) for all K modes at once: 5 loads per step for K = 3 where a pass
    per mode and pair took 2 per mode (1.6x faster in the ARHMM benchmark)."""
    K = len(modes)
    P = z.shape[0]
    for k in range(K):
        weight_c[k] += _total(gamma[k], nw)
    for i in range(P):
        zi = z[i, base:base + nw]
        for j in range(i + 1):
            _pair_sums(modes, gamma, zi, z[j, base:base + nw], nw, sums)
            for k in range(K):
                gram_c[k, i, j] += sums[k]


# The recursions run one loop over the lanes per step, the loops over the K modes inside it
# unrolled (K = len(modes) of a tuple, a compile-time constant), so that LLVM
# vectorises the lane loop; W is left a run-time value, else LLVM would unroll the lane loop
# into scalar code (numba runs no SLP vectoriser). Each lane loop stores to one heap array at
# most (a few run-time overlap checks); the rest of the per-lane state is on the stack.
# The whole K-specific code is this one function (not a function per block called from it): LLVM
# optimises a called function's code again in each caller, and numba's own inlining copies its IR
# in Python, both a large part of the compile time per K.
@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def _share(next_chunk, modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z,
           lane_length, log_lik, first, counts, gram, weight, failed):
    """Chunks taken from the counter ``next_chunk`` until none is left (one thread's part; the GIL
    is released). Chunk c holds the blocks c, c + n_chunks, ...; it has its own scratch and
    partial sums gram[c], weight[c], so which thread computes it does not matter."""
    K = len(modes)                         # a compile-time constant: see above
    Dy = Aem.shape[1]
    W = lane_sequence.shape[1]             # LANES, as a run-time value: see above
    n_blocks = lane_sequence.shape[0]
    n_chunks = gram.shape[0]
    # per-lane state on the stack (allocated once, here, outside the loops), rows of the
    # compile-time length LANES (= W): LLVM then knows that the rows lie LANES numbers apart and
    # vectorises the lane loops without run-time overlap checks between them (with a run-time row
    # length it gave the backward loop up: scalar code)
    Ab = carray(_stack_doubles(K * K * LANES), (K * K, LANES))
    prev = carray(_stack_doubles(K * LANES), (K, LANES))
    beta = carray(_stack_doubles(K * LANES), (K, LANES))
    cb = carray(_stack_doubles(K * K * LANES), (K * K, LANES))
    one = carray(_stack_doubles(2 * LANES), (2, LANES))
    step = carray(_stack_doubles(2 * LANES), (2, LANES))
    while True:
        c = claim(next_chunk)
        if c >= n_chunks:
            break
        longest = 1
        for b in range(c, n_blocks, n_chunks):
            longest = max(longest, block_offsets[b + 1] - block_offsets[b])
        # heap scratch of the chunk, reused by its blocks
        m = longest * W
        E = np.empty((K, m))
        mx = np.empty(m)
        alpha = np.empty((K + 1, m))
        gamma = np.empty((K, m))
        logc = np.empty(m)
        Lt = np.empty((K, TILE))
        r = np.empty((Dy, TILE))
        wv = np.empty(TILE)
        for b in range(c, n_blocks, n_chunks):
            t0 = block_offsets[b]
            n = block_offsets[b + 1] - t0
            base = t0 * W
            nw = n * W
            fail, ll = one[0], one[1]
            cs = alpha[K]
            # per-lane model: the transition matrix and initial probabilities of each lane's sequence
            for lane in range(W):
                s = lane_sequence[b, lane]
                s = 0 if s < 0 else s
                Am = A[seq_matrix[s]]
                for i in range(K):
                    prev[i, lane] = np.exp(log_pi[s, i])
                    for j in range(K):
                        v = Am[i, j]
                        Ab[i * K + j, lane] = v if v >= NEGLIGIBLE else 0.0
                        cb[i * K + j, lane] = 0.0
                fail[lane] = 0.0
                ll[lane] = 0.0
            # 1. emission densities of every step of the block, shifted and exponentiated
            _densities(base, nw, z, Aem, Linv, const, E, mx, Lt, r, wv)
            # (step, lane) views of the flat buffers: the lane loops index them with loop counters only,
            # which LLVM knows to be non-negative (a computed index would need numba's wrap-around
            # select per element and turn the loads into gathers)
            longest = E.shape[1] // W
            E3 = E.reshape((K, longest, W))
            A3 = alpha.reshape((K + 1, longest, W))
            G3 = gamma.reshape((K, longest, W))
            mx2 = mx.reshape((longest, W))
            c2 = alpha[K].reshape((longest, W))    # the step normalisers c_t, a row of alpha
            lc2 = logc.reshape((longest, W))
            # a step u of a lane is real (weight 1) below the lane's length, padding (weight 0) from it on
            lane_len = lane_length[b]
            # 2. scaled forward recursion; a padded (or failed) step keeps alpha and has c = 1
            #    (three lane loops per step, as in the backward pass below: one loop held too many values
            #    at once, and its spills made the step 1.35x slower)
            for u in range(n):
                for lane in range(W):
                    tot = 0.0
                    for j in range(K):
                        if u == 0:
                            acc = prev[j, lane]                       # pi
                        else:
                            acc = 0.0
                            for i in range(K):
                                acc += prev[i, lane] * Ab[i * K + j, lane]
                        v = acc * E3[j, u, lane]
                        A3[j, u, lane] = v
                        tot += v
                    step[0, lane] = tot
                for lane in range(W):
                    tot = step[0, lane]
                    mxl = mx2[u, lane]
                    good = (tot >= SCALE_FLOOR) & (tot <= _FLOAT_MAX) & (mxl >= -_FLOAT_MAX) & (mxl <= _FLOAT_MAX)
                    real = u < lane_len[lane]
                    k_ = real & good
                    fail[lane] = 1.0 if (real & (not good)) else fail[lane]
                    cc = tot if k_ else 1.0
                    c2[u, lane] = cc
                    ll[lane] += mxl if k_ else 0.0
                    step[0, lane] = 1.0 / cc
                    step[1, lane] = 1.0 if k_ else 0.0
                for lane in range(W):
                    inv = step[0, lane]
                    k_ = step[1, lane] > 0.0
                    for k in range(K):
                        a = A3[k, u, lane] * inv if k_ else (prev[k, lane] if u > 0 else 1.0)
                        a = a if a >= NEGLIGIBLE else 0.0
                        prev[k, lane] = a
                        A3[k, u, lane] = a
            _logs(cs, logc, nw)
            for u in range(n):
                for lane in range(W):
                    ll[lane] += lc2[u, lane]
            # 3. scaled backward recursion, the posteriors gamma of every step (weighted 0 on padding)
            #    and the expected transition counts of every lane
            u = n - 1
            for lane in range(W):
                tot = 0.0
                for k in range(K):
                    beta[k, lane] = 1.0
                    tot += A3[k, u, lane]
                sc = (1.0 if u < lane_len[lane] else 0.0) / tot
                for k in range(K):
                    G3[k, u, lane] = A3[k, u, lane] * sc
            # five lane loops per step rather than one: each is small enough for LLVM to unroll its
            # loops over the modes completely and vectorise it (the single loop stayed scalar code)
            for u in range(n - 2, -1, -1):
                for lane in range(W):
                    inv = 1.0 / c2[u + 1, lane]
                    m1 = 1.0 if u + 1 < lane_len[lane] else 0.0
                    step[0, lane] = inv
                    step[1, lane] = m1
                    for j in range(K):
                        beta[j, lane] *= E3[j, u + 1, lane]           # b~_u+1 beta_u+1
                for lane in range(W):
                    inv = step[0, lane]
                    m1 = step[1, lane]
                    for i in range(K):
                        ai = A3[i, u, lane] * inv * m1
                        for j in range(K):
                            cb[i * K + j, lane] += ai * Ab[i * K + j, lane] * beta[j, lane]
                for lane in range(W):
                    inv = step[0, lane]
                    for i in range(K):
                        acc = 0.0
                        for j in range(K):
                            acc += Ab[i * K + j, lane] * beta[j, lane]
                        prev[i, lane] = acc * inv
                for lane in range(W):
                    real = u + 1 < lane_len[lane]
                    bad = False
                    tot = 0.0
                    for k in range(K):
                        v = prev[k, lane]
                        bad = bad | (not (v <= BACKWARD_CEILING))
                        v = (v if v >= NEGLIGIBLE else 0.0) if real else 1.0
                        beta[k, lane] = v
                        tot += A3[k, u, lane] * v
                    fail[lane] = 1.0 if (real & bad) else fail[lane]
                    step[0, lane] = (1.0 if u < lane_len[lane] else 0.0) / tot
                for lane in range(W):
                    sc = step[0, lane]
                    for k in range(K):
                        G3[k, u, lane] = A3[k, u, lane] * beta[k, lane] * sc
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
            _gram_sums(modes, gamma, z, base, nw, step[0], gram[c], weight[c])     # step: free here


def lanes_em_statistics(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length):
    """EM statistics of every sequence, ``LANES`` sequences per block, on ``n_threads`` threads.

    The compiled part (``_share``, with the GIL released) is compiled once for each number of
    modes K (``K <= MAX_STATES``): the loops over modes are unrolled inside the vectorised lane
    loops.  The threads are Python threads, each taking chunks until none is left: one compiled
    kernel per K serves any number of threads (a numba ``prange`` kernel would be a second,
    separately compiled one per K), and idle workers sleep instead of spinning.

    Parameters
    ----------
    modes : tuple of K zeros  its length, a compile-time constant, is the number of modes K
    log_pi : (S, K)        log initial probabilities (original sequence order)
    A : (M, K, K)          transition matrices (probabilities); sequence s uses A[seq_matrix[s]]
    Aem : (K, Dy, R), Linv : (K, Dy, Dy) (inverse lower Cholesky factors), const : (K,)
    lane_sequence : (n_blocks, LANES) sequence of each lane (-1: an empty lane)
    block_offsets : (n_blocks + 1,) first step row of each block
    z : (R + Dy, rows x LANES) lane-major [x, y]; lane_length : (n_blocks, LANES) float, the
    length of each lane's sequence (0: an empty lane); its steps from there on are padding

    Returns
    -------
    log_lik (S,), first (S, K), counts (S, K, K), gram (K, P, P), weight (K,), failed (S,): as
    ``kernels_fused.fused_em_statistics``; failed sequences contribute nothing.  The numbers do
    not depend on the number of threads (``numba.get_num_threads()``).
    """
    return _run(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length,
                numba.get_num_threads())


def lanes_em_statistics_serial(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z,
                               lane_length):
    """``lanes_em_statistics`` on one thread (small batches); the same numbers."""
    return _run(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length, 1)


def _run(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length, n_threads):
    if lane_sequence.ndim != 2 or lane_sequence.shape[1] != LANES:
        raise ModelError(f"a lane layout has {LANES} lanes per block, got lane_sequence of shape {lane_sequence.shape}")
    K, P, n_seq = len(modes), z.shape[0], log_pi.shape[0]
    n_chunks = max(1, -(-lane_sequence.shape[0] // BLOCKS_PER_CHUNK))
    log_lik = np.zeros(n_seq)
    first = np.zeros((n_seq, K))
    counts = np.zeros((n_seq, K, K))
    gram = np.zeros((n_chunks, K, P, P))
    weight = np.zeros((n_chunks, K))
    failed = np.zeros(n_seq, dtype=np.bool_)
    args = (modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length,
            log_lik, first, counts, gram, weight, failed)
    n_shares = max(1, min(n_chunks, int(n_threads)))
    # each chunk's sums and each sequence's rows have one writer: the thread that claims the chunk
    next_chunk = new_counter()
    run_shares(lambda share: _share(next_chunk, *args), n_shares)
    G, w = reduce_chunks(gram, weight)
    return log_lik, first, counts, G, w, failed

