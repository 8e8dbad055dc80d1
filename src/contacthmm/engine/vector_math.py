"""Branch-free exp and log over short arrays, written so that LLVM vectorises them (SIMD).

numba has no vector math library here (no SVML): ``math.exp`` inside a numba loop is a scalar
libm call of ~10 ns, while numpy's own SIMD ``exp`` is ~1 ns per value.  The kernels that
evaluate the STARHMM M-step objectives therefore work on blocks of values with these functions,
whose loops contain only arithmetic, ``min``/``max`` and integer bit operations: LLVM turns them
into AVX2/AVX-512 code (``fastmath`` is limited to "no NaN / no inf / no signed zero", *not*
reassociation or contraction, so the error-compensating steps below are kept as written).

Accuracy (measured against numpy on 1e6 random arguments in ``tests/engine/test_vector_math.py``):

* :func:`vexp`: relative error <= 2 ulp for x in [EXP_MIN, EXP_MAX]; arguments below ``EXP_MIN``
  return exp(EXP_MIN) ~ 3.3e-308 instead of a subnormal or zero (an absolute error below 1e-307:
  harmless where the result is added to a number of order one, which is the only use here),
  arguments above ``EXP_MAX`` return exp(EXP_MAX).
* :func:`vlog1p_unit`: log(1 + e) for e in [0, 1], absolute error <= 2e-16.
* :func:`vlog`: log(u) for normal u > 0, relative error <= 2 ulp.
* :func:`exp_fma`: exp of one number (for use inside a loop, which LLVM then vectorises): the
  same method and range as :func:`vexp`, the polynomial evaluated with fused multiply-adds and
  the scale 2^k built in the same step (no scratch array, no second pass): relative error
  <= 2 ulp (1 ulp measured).
* :func:`log_fma`: log of one normal number > 0, for the inside of a loop: the method of
  :func:`vlog` with the exponent and mantissa split by bitcasts in the same step (no scratch
  array, no second pass): relative error <= 2 ulp.

Method: exp by Cody-Waite reduction x = k ln 2 + r, |r| <= ln2 / 2, a degree-13 Taylor
polynomial (truncation 4e-18 relative) and 2^k built from its exponent bits; log by
log(m) = 2 atanh((m - 1) / (m + 1)) with m in [sqrt(1/2), sqrt(2)] (|s| <= 0.1716, series to
s^23, truncation 6e-19).
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: ln 2 split so that k * LN2_HI is exact for |k| < 2^11 (Cody-Waite reduction)
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
LOG2E = 1.4426950408889634
#: 1.5 * 2^52: adding it rounds a float to an integer held in the low mantissa bits
SHIFTER = 6755399441055744.0
SHIFTER_BITS = int(np.float64(SHIFTER).view(np.int64))
#: argument range of :func:`vexp` (2^k stays a normal number)
EXP_MIN = -708.0
EXP_MAX = 709.0
SQRT2 = 1.4142135623730951
SQRT2_MINUS_1 = SQRT2 - 1.0
LN2 = 0.6931471805599453
EXPONENT_MASK = 0x7FF0000000000000
MANTISSA_MASK = 0x000FFFFFFFFFFFFF
ONE_BITS = 0x3FF0000000000000

_FASTMATH = {"nnan", "ninf", "nsz"}


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def vexp(x, out, scratch):
    """out[i] = exp(x[i]) for every i; ``scratch`` is a float array of the same length."""
    n = x.shape[0]
    for i in range(n):
        v = min(max(x[i], EXP_MIN), EXP_MAX)
        t = v * LOG2E + SHIFTER
        k = t - SHIFTER
        r = (v - k * LN2_HI) - k * LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        out[i] = p * r + 1.0
        scratch[i] = t
    bits = scratch.view(np.int64)
    for i in range(n):
        bits[i] = (bits[i] - SHIFTER_BITS + 1023) << 52
    for i in range(n):
        out[i] *= scratch[i]


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")
def _atanh_series(s):
    # 2 atanh(s) = 2 (s + s^3/3 + ... + s^23/23) for |s| <= 0.1716
    s2 = s * s
    p = 1.0 / 23.0
    p = p * s2 + 1.0 / 21.0
    p = p * s2 + 1.0 / 19.0
    p = p * s2 + 1.0 / 17.0
    p = p * s2 + 1.0 / 15.0
    p = p * s2 + 1.0 / 13.0
    p = p * s2 + 1.0 / 11.0
    p = p * s2 + 1.0 / 9.0
    p = p * s2 + 1.0 / 7.0
    p = p * s2 + 1.0 / 5.0
    p = p * s2 + 1.0 / 3.0
    return 2.0 * (s + s * s2 * p)


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def vlog1p_unit(e, out):
    """out[i] = log(1 + e[i]) for e[i] in [0, 1]."""
    for i in range(e.shape[0]):
        v = e[i]
        # 1 + e = 2 m with m in [sqrt(1/2), 1] when e is big, else m = 1 + e; s = (m - 1)/(m + 1)
        # written without forming 1 + e, so that small e keep their relative precision; the
        # branch is a 0/1 weight so that the loop stays branch-free
        big = 1.0 if v > SQRT2_MINUS_1 else 0.0
        s = (v - big) / (v + 2.0 + big)
        out[i] = _atanh_series(s) + big * LN2


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def vlog(u, out, scratch):
    """out[i] = log(u[i]) for normal u[i] > 0; ``scratch`` is a float array of the same length."""
    n = u.shape[0]
    ubits = u.view(np.int64)
    mbits = scratch.view(np.int64)
    for i in range(n):
        b = ubits[i]
        mbits[i] = (b & MANTISSA_MASK) | ONE_BITS        # m in [1, 2)
        out[i] = float(((b & EXPONENT_MASK) >> 52) - 1023)  # E
    for i in range(n):
        m = scratch[i]
        big = m > SQRT2
        m = 0.5 * m if big else m
        E = out[i] + (1.0 if big else 0.0)
        s = (m - 1.0) / (m + 1.0)                           # m - 1 is exact (Sterbenz)
        out[i] = (E * LN2_HI + _atanh_series(s)) + E * LN2_LO


@intrinsic
def _float_bits(typingctx, x):
    """The bits of a float64 as an int64 (an LLVM bitcast: no memory round trip, vectorisable)."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def _bits_float(typingctx, i):
    """The float64 whose bits are the int64 ``i`` (an LLVM bitcast)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def exp_fma(x):
    """exp(x) for one float, clamped to [EXP_MIN, EXP_MAX] as :func:`vexp`.

    Written for the inside of a loop (numba inlines it and LLVM vectorises the loop): Cody-Waite
    reduction x = k ln 2 + r, |r| <= ln 2 / 2, the degree-13 Taylor polynomial of :func:`vexp` by
    Horner's rule with fused multiply-adds ("contract" only, so the reduction's compensation is
    kept), and 2^k from the exponent bits by a bitcast.
    """
    v = min(max(x, EXP_MIN), EXP_MAX)
    t = v * LOG2E + SHIFTER
    k = t - SHIFTER
    r = (v - k * LN2_HI) - k * LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return p * _bits_float((_float_bits(t) - SHIFTER_BITS + 1023) << 52)


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def log_fma(u):
    """log(u) for one normal float u > 0 (for the inside of a loop, which LLVM then vectorises).

    u = 2^E m with m in [sqrt(1/2), sqrt(2)) from the bits of u, then, as :func:`vlog`,
    log u = E ln 2 + 2 atanh((m - 1) / (m + 1)), ln 2 in two parts; the series by Horner's rule
    with fused multiply-adds.
    """
    b = _float_bits(u)
    m = _bits_float((b & MANTISSA_MASK) | ONE_BITS)             # m in [1, 2)
    E = float(((b & EXPONENT_MASK) >> 52) - 1023)
    big = m > SQRT2
    m = 0.5 * m if big else m
    E = E + (1.0 if big else 0.0)
    s = (m - 1.0) / (m + 1.0)                                   # m - 1 is exact (Sterbenz)
    s2 = s * s
    p = 1.0 / 23.0
    p = p * s2 + 1.0 / 21.0
    p = p * s2 + 1.0 / 19.0
    p = p * s2 + 1.0 / 17.0
    p = p * s2 + 1.0 / 15.0
    p = p * s2 + 1.0 / 13.0
    p = p * s2 + 1.0 / 11.0
    p = p * s2 + 1.0 / 9.0
    p = p * s2 + 1.0 / 7.0
    p = p * s2 + 1.0 / 5.0
    p = p * s2 + 1.0 / 3.0
    return (E * LN2_HI + 2.0 * (s + s * s2 * p)) + E * LN2_LO


@njit(cache=True)
def row_max(v, K, n, out):
    """out[u] = max_k v[k * n + u] for u < n: the column maxima of K rows of n packed row-major
    in ``v`` (a loop over u innermost, vectorised)."""
    for u in range(n):
        out[u] = v[u]
    for k in range(1, K):
        vk = v[k * n:(k + 1) * n]
        for u in range(n):
            out[u] = max(out[u], vk[u])

