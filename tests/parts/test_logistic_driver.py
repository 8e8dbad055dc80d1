"""The Newton driver of the STARHMM M-steps: a Python loop around compiled passes (on the engine's
threads) and a compiled per-group state machine, in place of one compiled ``newton_solve`` whose
passes ran on numba's OpenMP layer.

Checked here: every bit of the results (parameters, objectives before and after, steps, passes,
convergence) on far starts that backtrack, starts near the optimum where the step bound accepts
the step without a pass, a nearly separable fit, a damped Cholesky without penalty, and problems
of several chunks, pinned as sha256 digests (at the driver's change they were those of the former
compiled driver; see ``PINNED_DIGESTS``); 1 and 2 threads give
the same bits on a problem above ``PARALLEL_MIN_SAMPLES`` and the passes really run on two
threads there; the kernels module has no numba parallel loop left.
"""

import hashlib
import inspect
import threading

import numba
import numpy as np
import pytest

from contacthmm.parts import _logistic_kernels as kernels
from contacthmm.parts.logistic import fit_logistic, fit_softmax
from tests.parts.test_newton import _with_threads


def _design(rng, n, F, scale=1.0):
    return np.hstack([rng.normal(scale=scale, size=(n, F)), np.ones((n, 1))])


def _soft_targets(rng, G, n, K, zero_frac=0.2):
    Y = rng.dirichlet(np.ones(K), size=(G, n)) * rng.uniform(0.1, 1.0, size=(G, n, 1))
    Y[rng.uniform(size=(G, n)) < zero_frac] = 0.0
    return Y


def _digest(W, report):
    """sha256 of every output bit of a fit: W, f_start, f, and the steps, passes, convergence."""
    h = hashlib.sha256()
    for a in (W, report.f_start, report.f):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(np.array([report.n_iter, report.n_passes, int(report.converged)], np.int64).tobytes())
    return h.hexdigest()[:32]


def _small_problems():
    """name -> (fit, what it exercises): 300 samples, far starts (full steps overshoot, so the line
    search backtracks), starts 1e-2 from the optimum (the step bound proves the decrease: one
    pass), a separable switch from zero, and a rank-deficient design without penalty."""
    rng = np.random.default_rng(0)
    n, F, K = 300, 2, 3
    Phi = _design(rng, n, F, scale=3.0)
    Y = _soft_targets(rng, 2, n, K)
    W0 = rng.normal(scale=20.0, size=(2, K, F + 1))
    p, q = rng.uniform(size=(3, n)), rng.uniform(size=(3, n))
    w0 = rng.normal(scale=20.0, size=(3, F + 1))
    problems = {}
    for mi in (1, 3, 20):
        problems[f"far_softmax_m{mi}"] = lambda mi=mi: fit_softmax(Phi, Y, W0, 1e-2, max_iter=mi, full_output=True)
        problems[f"far_logistic_m{mi}"] = lambda mi=mi: fit_logistic(Phi, p, q, w0, 1e-2, max_iter=mi,
                                                                    full_output=True)
    Wo = fit_softmax(Phi, Y, np.zeros_like(W0), 1e-2)
    wo = fit_logistic(Phi, p, q, np.zeros_like(w0), 1e-2)
    Wn = Wo + 1e-2 * rng.normal(size=Wo.shape)
    wn = wo + 1e-2 * rng.normal(size=wo.shape)
    Wn2 = Wo + 1e-2 * rng.normal(size=Wo.shape)
    problems["near_softmax"] = lambda: fit_softmax(Phi, Y, Wn, 1e-2, max_iter=1, full_output=True)
    problems["near_logistic"] = lambda: fit_logistic(Phi, p, q, wn, 1e-2, max_iter=1, full_output=True)
    problems["near_softmax_exact"] = lambda: fit_softmax(Phi, Y, Wn2, 1e-2, full_output=True)
    rng = np.random.default_rng(7)
    Phi_s = _design(rng, 1500, 2)
    problems["separable"] = lambda: fit_logistic(Phi_s, np.ones(1500), np.zeros(1500), np.zeros(3), 1e-2, max_iter=50,
                                                 full_output=True)
    Phi0 = Phi_s[:200].copy()
    Phi0[:, 0] = 0.0
    Yd = _soft_targets(rng, 1, 200, 3)[0]
    Wd = rng.normal(size=(3, 3))
    problems["damped_softmax"] = lambda: fit_softmax(Phi0, Yd, Wd, 0.0, full_output=True)
    return problems


def _large_problems():
    """Several chunks, the last one partial, above PARALLEL_MIN_SAMPLES (the threaded passes)."""
    rng = np.random.default_rng(11)
    n = kernels.PARALLEL_MIN_SAMPLES + kernels.CHUNK // 2 + 17
    Phi = _design(rng, n, 3)
    Y = _soft_targets(rng, 3, n, 3, 0.1)
    P, Q = rng.uniform(size=(3, n)), rng.uniform(size=(3, n))
    W0, w0 = rng.normal(scale=3.0, size=(3, 3, 4)), rng.normal(scale=3.0, size=(3, 4))
    return {
        "large_softmax": lambda: fit_softmax(Phi, Y, W0, 1e-2, full_output=True),
        "large_logistic": lambda: fit_logistic(Phi, P, Q, w0, 1e-2, full_output=True),
        "large_softmax_m1": lambda: fit_softmax(Phi, Y, W0, 1e-2, max_iter=1, full_output=True),
    }


#: The driver on the problems above.  Recorded when the passes' exponentials and logarithms
#: moved to ``vector_math.exp_fma`` / ``log_fma``; before that change the same driver gave the
#: former compiled ``newton_solve``'s bits on every problem, and the change moved no step, pass
#: count or convergence flag, W by <= 1e-10 relative and f by <= 4e-12 (the damped problem's W
#: by 8e-5 along the direction its rank-deficient design leaves undetermined, f by 2e-16).
PINNED_DIGESTS = {
    "far_softmax_m1": "2e7611c801ada36ec0e7eec2961f1802",
    "far_logistic_m1": "ead75589baad0fbbd2e15c19ed1f48ae",
    "far_softmax_m3": "aac44139c84622bb4325bc99e3f9400a",
    "far_logistic_m3": "8c209e7632dfe64b54c682397da21fd8",
    "far_softmax_m20": "f3cc1594a93ac2e7aaf046836458a606",
    "far_logistic_m20": "1db831935ebffbe924555c9b179f8d60",
    "near_softmax": "344f7a61dcc06f2d3b3d1665a8717dba",
    "near_logistic": "325d9ced44de570aba8f516b6269d39d",
    "near_softmax_exact": "998ba116c0279e278b93f0a73e5a3e46",
    "separable": "1b888b0f806bd0116a5397c4a91ed2ac",
    "damped_softmax": "b6bb475014779eedfcfd4f91f89de4f4",
    "large_softmax": "ac9abbd9a4f6b338e6bfb8bef1d72e15",
    "large_logistic": "4ad278b863c48f49855ed98d842dd562",
    "large_softmax_m1": "114810edd909dcd682e33e1134bc981f",
}


def test_the_driver_gives_the_pinned_bits_on_small_problems():
    reports = {}
    for name, fit in _small_problems().items():
        W, report = fit()
        reports[name] = report
        assert _digest(W, report) == PINNED_DIGESTS[name], name
    # the problems exercise what they are meant to: backtracking (more passes than one per step),
    # steps accepted on the bound (one Newton step, one pass), the exact solve's convergence
    for name in ("far_softmax_m1", "far_logistic_m1", "far_softmax_m20", "far_logistic_m20"):
        assert reports[name].n_passes > 2 * reports[name].n_iter + 1, name
    for name in ("near_softmax", "near_logistic"):
        assert (reports[name].n_iter, reports[name].n_passes) == (1, 1), name
    for name in ("far_softmax_m20", "far_logistic_m20", "near_softmax_exact", "separable", "damped_softmax"):
        assert reports[name].converged, name
    assert reports["near_softmax_exact"].n_passes < reports["near_softmax_exact"].n_iter + 2   # a step on the bound


@pytest.mark.parametrize("n_threads", [1, 2])
def test_the_driver_gives_the_pinned_bits_above_the_parallel_threshold(n_threads):
    if n_threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("numba has fewer than 2 threads")
    for name, fit in _large_problems().items():
        W, report = _with_threads(n_threads, fit)
        assert _digest(W, report) == PINNED_DIGESTS[name], name


def test_one_and_two_threads_give_the_same_bits_and_the_passes_run_on_two_threads(monkeypatch):
    """The passes of a fit above PARALLEL_MIN_SAMPLES: chunk ranges on two threads at once with
    numba set to 2 threads, on one with 1; the fit, its objectives and its counts the same bits."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has fewer than 2 threads")
    compiled = kernels._chunk_range
    seen = []
    lock = threading.Lock()

    def recording(*args):
        with lock:
            seen.append((threading.get_ident(), args[-2], args[-1]))
        return compiled(*args)

    monkeypatch.setattr(kernels, "_chunk_range", recording)
    fit = _large_problems()["large_softmax"]
    results = {}
    for n_threads in (1, 2):
        seen.clear()
        results[n_threads] = _with_threads(n_threads, fit)
        n_passes = results[n_threads][1].n_passes
        nc = kernels.n_chunks(kernels.PARALLEL_MIN_SAMPLES + kernels.CHUNK // 2 + 17)
        assert len(seen) == n_threads * n_passes                   # one chunk range per thread and pass
        assert len({ident for ident, _, _ in seen}) == n_threads
        ranges = sorted({(lo, hi) for _, lo, hi in seen})
        assert ranges == ([(0, nc)] if n_threads == 1 else [(0, nc // 2), (nc // 2, nc)])
    (W1, r1), (W2, r2) = results[1], results[2]
    assert np.array_equal(W1, W2)
    assert np.array_equal(r1.f_start, r2.f_start) and np.array_equal(r1.f, r2.f)
    assert (r1.n_iter, r1.n_passes, r1.converged) == (r2.n_iter, r2.n_passes, r2.converged)


def test_small_problems_make_their_passes_on_the_calling_thread(monkeypatch):
    """Below PARALLEL_MIN_SAMPLES every pass is one compiled call over all chunks, on the caller."""
    compiled = kernels._chunk_range
    seen = []

    def recording(*args):
        seen.append((threading.get_ident(), args[-2], args[-1]))
        return compiled(*args)

    monkeypatch.setattr(kernels, "_chunk_range", recording)
    fit = _small_problems()["far_softmax_m3"]
    seen.clear()                     # the problems' own set-up fits
    W, report = fit()
    assert len(seen) == report.n_passes
    assert {s for s in seen} == {(threading.get_ident(), 0, 1)}


def test_no_numba_parallel_loop_is_left_in_the_kernels():
    """No OpenMP-backed loop: its workers would spin after every pass and cost compile time."""
    source = inspect.getsource(kernels)
    assert "prange" not in source and "parallel=True" not in source
