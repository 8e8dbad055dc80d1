"""The lane layout of a plain Gaussian's data in one compiled pass (private; used by
``contacthmm.engine.em_stats.LaneLayout.build_gaussian``).

The plain Gaussian is the engine's linear-Gaussian emission with the regressor x_t = [1] and
A_k = mu_k; its lane-major copy z = [1, y_t] (see ``kernels_lanes``) is written here straight
from the observations, one C-contiguous float64 (T_s, D) block per sequence found by its
address -- rows of one (T_total, D) array, or the caller's own separate arrays, which are then
never concatenated.  The column of ones is never materialised, the optional affine map
(y - shift) / scale (a min-max normalisation) is applied on the way, the padded steps are
zeroed as they are passed (so ``z`` may arrive uninitialised: no separate zeroing pass), and
every value read is checked (finite, |y| <= a bound) in the same pass.
"""

from __future__ import annotations

from numba import carray, njit, types
from numba.extending import intrinsic


@intrinsic
def _doubles_at(typingctx, address):
    """The float64 pointer at the integer ``address`` (of an array the caller keeps alive)."""
    sig = types.CPointer(types.float64)(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


@njit(cache=True, nogil=True)
def fill_gaussian_layout(base_address, span, starts, lengths, D, shift, scale, max_abs, lane_sequence, block_offsets,
                         z, lane_length, lo, hi):
    """Fill the blocks ``lo:hi`` of ``z`` (1 + D, rows x LANES) and ``lane_length`` (n_blocks, LANES)
    (one writer per block, so threads can fill disjoint ranges; the GIL is released).

    Sequence s is the C-contiguous float64 (lengths[s], D) block starting ``starts[s]`` numbers
    after the address ``base_address``, inside the ``span`` numbers from there (the caller keeps
    that memory alive).  ``z[0, c] = 1`` and ``z[1 + i, c] = (y[u, i] - shift[i]) / scale[i]``
    for the column ``c = (block_offsets[b] + u) * LANES + lane`` of step u of the sequence
    ``lane_sequence[b, lane]``; 0 in every padded column.  Returns False, as soon as it meets one,
    when a value is not finite or its magnitude exceeds ``max_abs`` (the caller then names it),
    else True.
    """
    flat = carray(_doubles_at(base_address), (span,))
    affine = False
    for i in range(D):
        affine = affine or shift[i] != 0.0 or scale[i] != 1.0
    # the identity map is skipped: (y - 0) / 1 = y bit for bit, and the divisions cost most of the pass
    if affine:
        return _fill(flat, starts, lengths, D, shift, scale, max_abs, lane_sequence, block_offsets, z, lane_length,
                     lo, hi, True)
    return _fill(flat, starts, lengths, D, shift, scale, max_abs, lane_sequence, block_offsets, z, lane_length, lo, hi,
                 False)


@njit(cache=True, inline="always")
def _fill(flat, starts, lengths, D, shift, scale, max_abs, lane_sequence, block_offsets, z, lane_length, lo, hi,
          affine):
    W = lane_sequence.shape[1]
    for b in range(lo, hi):
        r0 = block_offsets[b]
        n = block_offsets[b + 1] - r0
        # lane by lane: one contiguous read stream, writes LANES apart into the block's columns
        # (a block of 120 steps is ~30 KB: it stays in the L1 cache while its lanes are filled);
        # the values are checked without a branch per value and the lane rejected at its end
        for lane in range(W):
            s = lane_sequence[b, lane]
            t0 = starts[s] if s >= 0 else 0
            m = lengths[s] if s >= 0 else 0
            lane_length[b, lane] = m
            bad = False
            for u in range(m):
                c = (r0 + u) * W + lane
                t = t0 + u * D
                z[0, c] = 1.0
                for i in range(D):
                    v = flat[t + i]
                    bad = bad | (not abs(v) <= max_abs)          # NaN fails too
                    z[1 + i, c] = (v - shift[i]) / scale[i] if affine else v
            if bad:
                return False
            for u in range(m, n):
                c = (r0 + u) * W + lane
                for j in range(D + 1):
                    z[j, c] = 0.0
    return True
