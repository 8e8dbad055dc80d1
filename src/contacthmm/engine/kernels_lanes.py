"""The fused EM kernel with ``LANES`` sequences side by side in the SIMD lanes (private; used by
``contacthmm.engine.em_stats`` through a ``em_stats.LaneLayout``).

The same statistics as the fused kernel of ``kernels_fused`` -- log-likelihood, first-step
posteriors and expected transition counts per sequence, the weights n_k = sum_t gamma_t(k) and
the emission's sufficient statistics -- computed for a *block* of ``LANES`` sequences at once,
so that one packed AVX-512 / AVX2 instruction advances several recursions:

* the emission densities and the statistics run as long loops over all the (step, lane) pairs
  of a block (Dy, R, P runtime values);
* the scaled forward and backward recursions run a few loops over the lanes per step, the loops
  over the K modes unrolled inside them: K is the length of the tuple ``modes``, a compile-time
  constant (the kernel is compiled once per K <= ``MAX_STATES``).

The kernel is a template (:data:`LANES_TEMPLATE`, built by :mod:`contacthmm.engine.generated`)
into which an emission's two *lane rows* are spliced, the entries ``"lane_log_density"`` and
``"lane_statistics"`` of its ``row_parameters()``:

* ``lane_log_density(z, R, c0, m, p_1, ..., p_n, k, r, wv, out)``: out[x] = log b_k at the m
  flat steps x < m from column c0 of the lane-major block z (R + Dy, .) of [x, y] (``r`` (Dy,
  TILE) and ``wv`` (TILE,) scratch; m <= ``TILE``);
* ``lane_statistics(modes, z, R, base, nw, p_1, ..., p_n, gamma, work, r, wv, sums, G)``: adds
  the statistics of the nw flat steps of a block from column ``base``, given their posteriors
  gamma (K, >= nw) (0 on padding and on a failed lane), into the lower triangles of G (K, Q, Q)
  (``work`` (K, >= nw), ``r``, ``wv`` and ``sums`` (K,) scratch).

The linear-Gaussian emission (the ARHMMs' residual; with x = [1] the Gaussian of ``GaussianHMM``)
is one instance, :func:`lanes_em_statistics`, with the lane rows of
:mod:`contacthmm.parts.rows_gaussian` (the Gram sums G_k += gamma_t(k) z_t z_t^T); any other
emission whose row declares its lane rows runs :func:`row_lanes_em_statistics` (the Student-t
residual, with the scale-weighted Gram sums of :mod:`contacthmm.parts.emission_student_t`).

Threads: the kernel releases the GIL and computes chunks until none is left, each taken from a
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

Determinism: the per-sequence results of a lane depend on that lane alone; a block's sums are
taken in an order fixed by the compiled code and added into the partial sums of its chunk
(``BLOCKS_PER_CHUNK`` blocks, a fixed set for a given layout), and the chunks are added in
order after all the shares are done: the same bits on any number of threads.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from contacthmm.engine import generated
from contacthmm.engine.claim import new_counter
from contacthmm.engine.kernels_fused import reduce_chunks
from contacthmm.engine.threads import run_shares
from contacthmm.engine.vector_math import exp_fma, log_fma
from contacthmm.errors import ModelError
from contacthmm.parts.rows_gaussian import residual_gaussian_lane_row, residual_gram_lane_statistics
from contacthmm.parts.rows_lanes import FASTMATH_SUM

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
_FASTMATH_SUM = FASTMATH_SUM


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


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH_SUM)
def _total(a, n):
    """sum_x a[x] over x < n, vectorised (a fixed summation order for a given CPU)."""
    acc = 0.0
    for x in range(n):
        acc += a[x]
    return acc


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


#: The lane kernel around an emission's lane rows (module docstring): ``{row}`` its lane log-density
#: row, ``{stats}`` its lane statistics row.
LANES_TEMPLATE = generated.Template("lanes_share", '''
@njit(cache={cache}, error_model="numpy", fastmath=_FASTMATH)
def _densities(base, nw, z, R, {params}E, mx, Lt, r, wv):
    """E[k, x] = exp(log b(k) - mx[x]) with mx[x] = max_k log b(k), 0 where that is below
    ``FLUSH_BELOW``, for the flat steps x < nw of a block (x = u * LANES + lane).

    Long loops over the block's steps and lanes, ``TILE`` of them at a time (the emission's lane
    log-density row over a tile), so that the data of a tile and its scratch
    (``Lt`` (K, TILE), ``r`` (Dy, TILE), ``wv``) stay in the L1 cache through all the passes
    over it (each element's arithmetic is the same as over the whole block at once)."""
    K = E.shape[0]
    for x0 in range(0, nw, TILE):
        m = min(TILE, nw - x0)
        b0 = base + x0
        mxb = mx[x0:x0 + m]
        for x in range(m):
            mxb[x] = -np.inf
        for k in range(K):
            Lk = Lt[k]
            {row}(z, R, b0, m, {params}k, r, wv, Lk)
            for x in range(m):
                v = Lk[x]
                mm = mxb[x]
                mxb[x] = v if v > mm else mm
        for k in range(K):
            _shifted_exp(Lt[k], mxb, E[k, x0:x0 + m], m)


# The recursions run one loop over the lanes per step, the loops over the K modes inside it
# unrolled (K = len(modes) of a tuple, a compile-time constant), so that LLVM
# vectorises the lane loop; W is left a run-time value, else LLVM would unroll the lane loop
# into scalar code (numba runs no SLP vectoriser). Each lane loop stores to one heap array at
# most (a few run-time overlap checks); the rest of the per-lane state is on the stack.
# The whole K-specific code is this one function (not a function per block called from it): LLVM
# optimises a called function's code again in each caller, and numba's own inlining copies its IR
# in Python, both a large part of the compile time per K.
@njit(cache={cache}, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def lanes_share(next_chunk, modes, log_pi, A, seq_matrix, R, {params}lane_sequence, block_offsets, z, lane_length,
                offsets, log_lik, first, counts, gram, weight, failed, gamma_out):
    """Chunks taken from the counter ``next_chunk`` until none is left (one thread's part; the GIL
    is released). Chunk c holds the blocks c, c + n_chunks, ...; it has its own scratch and
    partial sums gram[c], weight[c], so which thread computes it does not matter.  ``gamma_out``
    (T, K) gets the per-step posteriors of the sequences (rows from ``offsets``) unless it has
    no rows."""
    K = len(modes)                         # a compile-time constant: see above
    Dy = z.shape[0] - R
    keep = gamma_out.shape[0] > 0
    W = lane_sequence.shape[1]             # LANES, as a run-time value: see above
    n_blocks = lane_sequence.shape[0]
    n_chunks = gram.shape[0]
    # per-lane state on the stack (allocated once, here, outside the loops), rows of the
    # compile-time length LANES (= W): LLVM then knows that the rows lie LANES numbers apart and
    # vectorises the lane loops without run-time overlap checks between them (with a run-time row
    # length it gave the backward loop up: scalar code)
    Ab = carray(stack_doubles(K * K * LANES), (K * K, LANES))
    prev = carray(stack_doubles(K * LANES), (K, LANES))
    beta = carray(stack_doubles(K * LANES), (K, LANES))
    cb = carray(stack_doubles(K * K * LANES), (K * K, LANES))
    one = carray(stack_doubles(2 * LANES), (2, LANES))
    step = carray(stack_doubles(2 * LANES), (2, LANES))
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
            _densities(base, nw, z, R, {params}E, mx, Lt, r, wv)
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
            if keep:
                for lane in range(W):
                    s = lane_sequence[b, lane]
                    if s >= 0 and fail[lane] == 0.0:
                        t0s = offsets[s]
                        for u in range(offsets[s + 1] - t0s):
                            for k in range(K):
                                gamma_out[t0s + u, k] = gamma[k, u * W + lane]
            # 5. the block's weights and the emission's statistics (its lane statistics row, which
            #    may use E as scratch: the densities are not needed any more), added into the chunk's sums
            wc = weight[c]
            for k in range(K):
                wc[k] += _total(gamma[k], nw)
            {stats}(modes, z, R, base, nw, {params}gamma, E, r, wv, step[0], gram[c])     # step: free here
''', imports=(
    "from numba import carray\n"
    "from contacthmm.engine.claim import claim\n"
    "from contacthmm.engine.kernels_lanes import (BACKWARD_CEILING, LANES, NEGLIGIBLE, SCALE_FLOOR, TILE, _FASTMATH,\n"
    "                                             _FLOAT_MAX, _logs, _shifted_exp, _total)\n"
    "from contacthmm.parts.rows_lanes import stack_doubles\n"))


#: The lane rows of the linear-Gaussian emission (:mod:`contacthmm.parts.rows_gaussian`).
GAUSSIAN_LANE_ROWS = (residual_gaussian_lane_row, residual_gram_lane_statistics)


def lane_kernel(rows, n_parameters: int):
    """The compiled lane kernel of the lane rows ``rows`` (log-density, statistics) with
    ``n_parameters`` parameters (:data:`LANES_TEMPLATE`), built once per process."""
    return generated.kernel(tuple(rows), n_parameters, LANES_TEMPLATE)


def lanes_em_statistics(modes, log_pi, A, seq_matrix, Aem, Linv, const, lane_sequence, block_offsets, z, lane_length):
    """EM statistics of every sequence with the linear-Gaussian emission, ``LANES`` sequences per
    block, on ``numba.get_num_threads()`` threads: the template's instance with the lane rows of
    :mod:`contacthmm.parts.rows_gaussian`.

    The compiled kernel (with the GIL released) is compiled once for each number of modes K
    (``K <= MAX_STATES``): the loops over modes are unrolled inside the vectorised lane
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
    return _run_rows(GAUSSIAN_LANE_ROWS, (Aem, Linv, const), z.shape[0], modes, log_pi, A, seq_matrix, Aem.shape[2],
                     lane_sequence, block_offsets, z, lane_length, None, n_threads)[:6]


def row_lanes_em_statistics(row: dict, threads: bool, log_pi, A, seq_matrix, R: int, lane_sequence, block_offsets, z,
                            lane_length, offsets=None):
    """EM statistics of every sequence by the lane kernel generated from an emission's lane rows
    (``row["lane_log_density"]``, ``row["lane_statistics"]``, ``row["statistics_size"]`` Q,
    ``row["parameters"]``, ``row["n_modes"]`` K <= ``MAX_STATES``).

    Parameters
    ----------
    row : dict
        The emission's ``row_parameters()``.
    threads : bool
        Run on ``numba.get_num_threads()`` threads (large batches), else on the calling one.
    log_pi : (S, K), A : (M, K, K) probabilities, seq_matrix : (S,) ints
    R : int
        The leading rows of ``z`` that hold the regressors x.
    lane_sequence, block_offsets, z, lane_length
        The lane layout (``em_stats.LaneLayout``).
    offsets : (S + 1,) ints, optional
        With them the per-step posteriors gamma (T, K) are kept (in the sequences' order).

    Returns
    -------
    log_lik (S,), first (S, K), counts (S, K, K), G (K, Q, Q) the statistics (symmetric), weight
    (K,), failed (S,), gamma (T, K) or None -- the failed sequences contribute nothing.
    """
    params = generated.row_arguments(row)
    rows = (row["lane_log_density"], row["lane_statistics"])
    return _run_rows(rows, params, int(row["statistics_size"]), (0,) * int(row["n_modes"]), log_pi, A, seq_matrix,
                     int(R), lane_sequence, block_offsets, z, lane_length, offsets,
                     numba.get_num_threads() if threads else 1)


def _run_rows(rows, params, Q, modes, log_pi, A, seq_matrix, R, lane_sequence, block_offsets, z, lane_length, offsets,
              n_threads):
    if lane_sequence.ndim != 2 or lane_sequence.shape[1] != LANES:
        raise ModelError(f"a lane layout has {LANES} lanes per block, got lane_sequence of shape {lane_sequence.shape}")
    K, n_seq = len(modes), log_pi.shape[0]
    if K > MAX_STATES:
        raise ModelError(f"the lane kernel is compiled for at most {MAX_STATES} modes, got {K}: use the fused kernel")
    n_chunks = max(1, -(-lane_sequence.shape[0] // BLOCKS_PER_CHUNK))
    log_lik = np.zeros(n_seq)
    first = np.zeros((n_seq, K))
    counts = np.zeros((n_seq, K, K))
    gram = np.zeros((n_chunks, K, Q, Q))
    weight = np.zeros((n_chunks, K))
    failed = np.zeros(n_seq, dtype=np.bool_)
    keep = offsets is not None
    offsets = np.ascontiguousarray(offsets if keep else np.zeros(1), dtype=np.int64)
    gamma = np.zeros((int(offsets[-1]) if keep else 0, K))
    kernel = lane_kernel(rows, len(params))
    args = (modes, log_pi, A, seq_matrix, int(R), *params, lane_sequence, block_offsets, z, lane_length, offsets,
            log_lik, first, counts, gram, weight, failed, gamma)
    n_shares = max(1, min(n_chunks, int(n_threads)))
    # each chunk's sums and each sequence's rows have one writer: the thread that claims the chunk
    next_chunk = new_counter()
    run_shares(lambda share: kernel(next_chunk, *args), n_shares)
    G, w = reduce_chunks(gram, weight)
    return log_lik, first, counts, G, w, failed, (gamma if keep else None)
