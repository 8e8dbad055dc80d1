"""What every emission's *lane rows* share: a stack buffer and the weighted Gram sums over lanes.

The lane kernel (:mod:`contacthmm.engine.kernels_lanes`) runs ``LANES`` sequences side by side:
step u of lane l of a block is the flat step x = u * LANES + l, and an emission's lane rows work
on long runs of such flat steps (a lane-major block ``z`` (R + Dy, .) of [x, y], one column per
flat step, zeros on padding).  Their common piece is the posterior-weighted Gram sum

    G_k += sum_x w[k, x] z_x z_x^T    (lower triangle), for every mode k,

with w[k, x] = gamma_x(k) for the Gaussian residual and gamma_x(k) E[u_x | y_x, k] for the
Student-t residual (:func:`weighted_gram_lanes`), the lane analogue of
:func:`contacthmm.parts.rows_gaussian.weighted_gram_step`.

This module imports only numpy and numba, so that the parts' rows and the engine's kernels can
both stand on it.
"""

from __future__ import annotations

from numba import carray, njit, types
from numba.extending import intrinsic

#: The sums reassociate, so that they vectorise; the order is fixed by the compiled code, the
#: same on every thread (contraction to fused multiply-adds too).
FASTMATH_SUM = {"contract", "reassoc", "nsz"}


@intrinsic
def stack_doubles(typingctx, n):
    """A pointer to ``n`` float64 on the stack of the calling function (an LLVM alloca).

    LLVM knows that such a buffer aliases no array argument or heap array, so the lane loops
    that use it need no run-time overlap checks before their vector code."""
    sig = types.CPointer(types.float64)(types.intp)

    def codegen(context, builder, signature, args):
        return builder.alloca(context.get_value_type(types.float64), size=args[0])

    return sig, codegen


@njit(cache=True, error_model="numpy", fastmath=FASTMATH_SUM)
def _pair_sums(modes, w, zi, zj, nw, out):
    """out[k] = sum_x w[k, x] zi[x] zj[x] for every mode k (K = len(modes), a compile-time
    constant) in one pass over the flat steps x < nw, the K sums in registers."""
    K = len(modes)
    acc = carray(stack_doubles(K), (K,))
    for k in range(K):
        acc[k] = 0.0
    for x in range(nw):
        zz = zi[x] * zj[x]
        for k in range(K):
            acc[k] += w[k, x] * zz
    for k in range(K):
        out[k] = acc[k]


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def weighted_gram_lanes(modes, w, z, base, nw, sums, gram_c):
    """gram_c[k, i, j] += sum_x w[k, x] z[i, base + x] z[j, base + x] (j <= i) over the flat steps
    x < nw of a block, for every mode k (K = len(modes)); ``w`` (K, >= nw), ``sums`` K scratch
    numbers, ``gram_c`` (K, P, P) with P = z.shape[0].  The summation order is fixed by the
    compiled code, the same on every thread.

    One pass per pair (i, j) for all K modes at once: 5 loads per step for K = 3 where a pass
    per mode and pair took 2 per mode (1.6x faster in the ARHMM benchmark)."""
    K = len(modes)
    P = z.shape[0]
    for i in range(P):
        zi = z[i, base:base + nw]
        for j in range(i + 1):
            _pair_sums(modes, w, zi, z[j, base:base + nw], nw, sums)
            for k in range(K):
                gram_c[k, i, j] += sums[k]
