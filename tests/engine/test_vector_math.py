"""The vectorisable exp / log of the compiled kernels against numpy, at their stated accuracy."""

import numpy as np
from numba import njit

from contacthmm.engine.vector_math import EXP_MAX, EXP_MIN, exp_fma, log_fma, vexp, vlog, vlog1p_unit


@njit
def _exp_fma_loop(x, out):
    for i in range(x.shape[0]):
        out[i] = exp_fma(x[i])


@njit
def _log_fma_loop(x, out):
    for i in range(x.shape[0]):
        out[i] = log_fma(x[i])


def _ulp_error(got, ref):
    return np.max(np.abs(got - ref) / np.spacing(np.abs(ref)))


def test_exp_is_within_two_ulp_over_its_range():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(EXP_MIN, EXP_MAX, 200_000), rng.uniform(-1, 1, 100_000),
                        [0.0, -0.0, EXP_MIN, EXP_MAX, np.log(2) / 2, -np.log(2) / 2, 1e-300]])
    out, scratch = np.empty_like(x), np.empty_like(x)
    vexp(x, out, scratch)
    assert _ulp_error(out, np.exp(x)) <= 2
    assert out[x == 0.0].tolist() == [1.0, 1.0]


def test_exp_fma_is_within_two_ulp_over_its_range_and_clamps_outside():
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(EXP_MIN, EXP_MAX, 200_000), rng.uniform(-1, 1, 100_000),
                        rng.uniform(-230, 0, 100_000),      # the lane kernel's shifted log-densities
                        [0.0, -0.0, EXP_MIN, EXP_MAX, np.log(2) / 2, -np.log(2) / 2, 1e-300]])
    out = np.empty_like(x)
    _exp_fma_loop(x, out)
    assert _ulp_error(out, np.exp(x)) <= 2
    assert out[x == 0.0].tolist() == [1.0, 1.0]
    outside = np.array([-1e4, -745.5, EXP_MIN - 0.5, EXP_MAX + 0.5])
    got = np.empty_like(outside)
    _exp_fma_loop(outside, got)
    np.testing.assert_allclose(got, np.exp([EXP_MIN, EXP_MIN, EXP_MIN, EXP_MAX]), rtol=4e-16)


def test_exp_clamps_outside_its_range():
    x = np.array([-1e4, -745.5, EXP_MIN - 0.5, EXP_MAX + 0.5])
    out = np.empty_like(x)
    vexp(x, out, np.empty_like(x))
    np.testing.assert_allclose(out, np.exp([EXP_MIN, EXP_MIN, EXP_MIN, EXP_MAX]), rtol=4e-16)
    assert np.all(out[:3] < 1e-307)


def test_log1p_on_the_unit_interval_has_absolute_error_below_2e16():
    rng = np.random.default_rng(1)
    e = np.concatenate([rng.uniform(0, 1, 200_000), 10.0 ** -rng.uniform(0, 300, 10_000),
                        [0.0, 1.0, np.sqrt(2) - 1, np.nextafter(np.sqrt(2) - 1, 0), 1e-300]])
    out = np.empty_like(e)
    vlog1p_unit(e, out)
    ref = np.log1p(e)
    assert np.max(np.abs(out - ref)) <= 2e-16
    # small arguments keep their relative precision (log1p(e) ~ e): 1 + e is never formed
    small = e < 1e-8
    assert np.max(np.abs(out[small] - ref[small]) / ref[small].clip(1e-320)) <= 4e-16


def test_log_is_within_two_ulp_for_normal_numbers():
    rng = np.random.default_rng(2)
    u = np.concatenate([np.exp(rng.uniform(-700, 700, 100_000)), rng.uniform(1, 3, 100_000),
                        [1.0, 2.0, np.sqrt(2), np.nextafter(1.0, 2), np.nextafter(1.0, 0), 2.2250738585072014e-308]])
    out, scratch = np.empty_like(u), np.empty_like(u)
    vlog(u, out, scratch)
    ref = np.log(u)
    nonzero = ref != 0
    assert _ulp_error(out[nonzero], ref[nonzero]) <= 2
    assert out[u == 1.0].tolist() == [0.0]


def test_log_fma_is_within_two_ulp_for_normal_numbers():
    rng = np.random.default_rng(3)
    tiny = np.finfo(np.float64).tiny
    u = np.concatenate([10.0 ** rng.uniform(-307, 308, 200_000), rng.uniform(0.5, 2.0, 100_000),
                        1.0 + rng.uniform(-1e-8, 1e-8, 10_000),
                        [1.0, 2.0, 0.5, np.sqrt(2), np.nextafter(np.sqrt(2), 2), tiny, np.finfo(np.float64).max]])
    out = np.empty_like(u)
    _log_fma_loop(u, out)
    ref = np.log(u)
    assert out[u == 1.0].tolist() == [0.0]
    big = np.abs(ref) > 1e-300
    assert _ulp_error(out[big], ref[big]) <= 2
