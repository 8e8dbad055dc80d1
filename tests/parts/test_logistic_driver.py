"""The Newton driver of the STARHMM M-steps: a Python loop around compiled passes (on the engine's
threads) and a compiled per-group state machine, in place of one compiled ``newton_solve`` whose
passes ran on numba's OpenMP layer.

Checked here, against the mathematics and not against recorded bits: on far starts that
backtrack, starts near the optimum where the step bound accepts the step without a pass, a nearly
separable fit, a damped Cholesky without penalty, and problems of several chunks, the objectives
the driver reports are those of a plain numpy implementation, a fit never ends above its start,
and an exact solve has a vanishing gradient and is the minimiser scipy.optimize finds on the
numpy objective; 1 and 2 threads give the same bits on a problem above ``PARALLEL_MIN_SAMPLES``
and the passes really run on two threads there; the kernels module has no numba parallel loop
left.
"""

import inspect
import threading

import numba
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import logsumexp

from contacthmm.parts import _logistic_kernels as kernels
from contacthmm.parts.logistic import fit_logistic, fit_softmax
from tests.parts.test_newton import _with_threads


def _design(rng, n, F, scale=1.0):
    return np.hstack([rng.normal(scale=scale, size=(n, F)), np.ones((n, 1))])


def _soft_targets(rng, G, n, K, zero_frac=0.2):
    Y = rng.dirichlet(np.ones(K), size=(G, n)) * rng.uniform(0.1, 1.0, size=(G, n, 1))
    Y[rng.uniform(size=(G, n)) < zero_frac] = 0.0
    return Y


class Problem:
    """One fit of the driver and what a plain-numpy reference needs to check it."""

    def __init__(self, kind, Phi, targets, start, l2, max_iter=None):
        self.kind, self.Phi, self.targets, self.start, self.l2, self.max_iter = kind, Phi, targets, start, l2, max_iter

    def __call__(self):
        kw = {} if self.max_iter is None else {"max_iter": self.max_iter}
        if self.kind == "softmax":
            return fit_softmax(self.Phi, self.targets, self.start, self.l2, full_output=True, **kw)
        p, q = self.targets
        return fit_logistic(self.Phi, p, q, self.start, self.l2, full_output=True, **kw)

    def objective(self, W):
        """Per group, f and its gradient, written out in numpy (independent of the kernels)."""
        if self.kind == "softmax":
            return softmax_reference(W, self.Phi, self.targets, self.l2)
        return logistic_reference(W, self.Phi, *self.targets, self.l2)

    @property
    def n_samples(self):
        return self.Phi.shape[0]


def softmax_reference(W, Phi, Y, l2):
    """f_g = -sum_n sum_k Y_gnk log softmax_k(W_g phi_n) + l2/2 ||W_g||^2 and df/dW_g, per group."""
    W3, Y3 = (W[None], Y[None]) if W.ndim == 2 else (W, Y)
    Z = np.einsum("gkj,nj->gnk", W3, Phi)
    logP = Z - logsumexp(Z, axis=2, keepdims=True)
    f = -np.einsum("gnk,gnk->g", Y3, logP) + 0.5 * l2 * np.einsum("gkj,gkj->g", W3, W3)
    R = Y3.sum(axis=2, keepdims=True) * np.exp(logP) - Y3
    g = np.einsum("gnk,nj->gkj", R, Phi) + l2 * W3
    return f, g.reshape(W.shape)


def logistic_reference(w, Phi, p, q, l2):
    """f_g = -sum_n [p log sigmoid(z) + q log sigmoid(-z)] + l2/2 ||w_g||^2 and df/dw_g, per group."""
    w2, p2, q2 = (w[None], p[None], q[None]) if w.ndim == 1 else (w, p, q)
    z = w2 @ Phi.T
    f = p2 * np.logaddexp(0.0, -z) + q2 * np.logaddexp(0.0, z)
    f = f.sum(axis=1) + 0.5 * l2 * np.einsum("gj,gj->g", w2, w2)
    s = 0.5 * (1.0 + np.tanh(0.5 * z))   # sigmoid without overflow
    g = (q2 * s - p2 * (1.0 - s)) @ Phi + l2 * w2
    return f, g.reshape(w.shape)


_SCIPY = {}


def scipy_minimum(name, problem):
    """The minimiser by scipy's L-BFGS-B on the numpy objective and gradient, from zero (the
    objective is convex: one minimum, whichever the start), computed once per problem."""
    if name not in _SCIPY:
        shape = problem.start.shape

        def fun(x):
            f, g = problem.objective(x.reshape(shape))
            return float(f.sum()), g.ravel()

        res = minimize(fun, np.zeros(problem.start.size), jac=True, method="L-BFGS-B",
                       options={"maxiter": 20_000, "ftol": 1e-15, "gtol": 1e-10, "maxcor": 30})
        _SCIPY[name] = res.x.reshape(shape)
    return _SCIPY[name]


def _small_problems():
    """name -> Problem: 300 samples, far starts (full steps overshoot, so the line search
    backtracks), starts 1e-2 from the optimum (the step bound proves the decrease: one pass), a
    separable switch from zero, and a rank-deficient design without penalty."""
    rng = np.random.default_rng(0)
    n, F, K = 300, 2, 3
    Phi = _design(rng, n, F, scale=3.0)
    Y = _soft_targets(rng, 2, n, K)
    W0 = rng.normal(scale=20.0, size=(2, K, F + 1))
    p, q = rng.uniform(size=(3, n)), rng.uniform(size=(3, n))
    w0 = rng.normal(scale=20.0, size=(3, F + 1))
    problems = {}
    for mi in (1, 3, 20):
        problems[f"far_softmax_m{mi}"] = Problem("softmax", Phi, Y, W0, 1e-2, mi)
        problems[f"far_logistic_m{mi}"] = Problem("logistic", Phi, (p, q), w0, 1e-2, mi)
    Wo = fit_softmax(Phi, Y, np.zeros_like(W0), 1e-2)
    wo = fit_logistic(Phi, p, q, np.zeros_like(w0), 1e-2)
    problems["near_softmax"] = Problem("softmax", Phi, Y, Wo + 1e-2 * rng.normal(size=Wo.shape), 1e-2, 1)
    problems["near_logistic"] = Problem("logistic", Phi, (p, q), wo + 1e-2 * rng.normal(size=wo.shape), 1e-2, 1)
    problems["near_softmax_exact"] = Problem("softmax", Phi, Y, Wo + 1e-2 * rng.normal(size=Wo.shape), 1e-2)
    rng = np.random.default_rng(7)
    Phi_s = _design(rng, 1500, 2)
    problems["separable"] = Problem("logistic", Phi_s, (np.ones(1500), np.zeros(1500)), np.zeros(3), 1e-2, 50)
    Phi0 = Phi_s[:200].copy()
    Phi0[:, 0] = 0.0
    problems["damped_softmax"] = Problem("softmax", Phi0, _soft_targets(rng, 1, 200, 3)[0], rng.normal(size=(3, 3)),
                                         0.0)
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
        "large_softmax": Problem("softmax", Phi, Y, W0, 1e-2),
        "large_logistic": Problem("logistic", Phi, (P, Q), w0, 1e-2),
        "large_softmax_m1": Problem("softmax", Phi, Y, W0, 1e-2, 1),
    }


#: The exact solves (no step cap reached): Newton stops at lambda^2 / 2 < NEWTON_TOL per sample
#: and then takes one more step, so the gradient is at rounding level.
CONVERGED = ("far_softmax_m20", "far_logistic_m20", "near_softmax_exact", "separable", "damped_softmax",
             "large_softmax", "large_logistic")

#: |gradient| at a converged solve, per sample: the decrement test leaves ~1e-9 per sample of
#: objective, the last step squares what remains.
GRADIENT_ATOL_PER_SAMPLE = 1e-9

#: f at the driver's solution may be above scipy's minimum by this, relative (rounding: Newton's
#: solution is the lower of the two or equal); the parameters may differ by this, relative to
#: the largest or 1 (scipy's L-BFGS-B stops with parameter errors of ~1e-7).
F_RTOL = 1e-12
W_TOL = 1e-5

#: report.f is the value at the solution, or an upper bound of it (a last step accepted on the
#: step bound); it is computed in the kernels' order of summation, within this of numpy's.
SUM_RTOL = 1e-12


def _check(name, problem, W, report):
    """The driver's result states the mathematics: its objectives are the numpy objective's, it
    never ends above the start, and an exact solve satisfies the optimality conditions and is
    scipy's minimiser."""
    f_start, _ = problem.objective(problem.start)
    f_end, g_end = problem.objective(W)
    np.testing.assert_allclose(report.f_start, f_start, rtol=SUM_RTOL, err_msg=name)
    assert np.all(f_end <= report.f + SUM_RTOL * np.abs(f_end)), name
    assert np.all(report.f <= report.f_start), name
    assert np.all(np.isfinite(W)), name
    if name not in CONVERGED:
        return
    assert report.converged, name
    assert np.abs(g_end).max() <= GRADIENT_ATOL_PER_SAMPLE * problem.n_samples, (name, np.abs(g_end).max())
    W_ref = scipy_minimum(name, problem)
    f_ref = float(problem.objective(W_ref)[0].sum())
    assert float(f_end.sum()) <= f_ref + F_RTOL * abs(f_ref), (name, float(f_end.sum()) - f_ref)
    if problem.l2 > 0:   # a unique minimiser (the penalty makes f strictly convex)
        np.testing.assert_allclose(W, W_ref, rtol=0, atol=W_TOL * max(1.0, np.abs(W_ref).max()), err_msg=name)


def test_the_driver_minimises_the_objective_on_small_problems():
    reports = {}
    for name, problem in _small_problems().items():
        W, report = problem()
        reports[name] = report
        _check(name, problem, W, report)
    # the problems exercise what they are meant to: backtracking (more passes than one per step),
    # steps accepted on the bound (one Newton step, one pass), the exact solve's convergence
    for name in ("far_softmax_m1", "far_logistic_m1", "far_softmax_m20", "far_logistic_m20"):
        assert reports[name].n_passes > 2 * reports[name].n_iter + 1, name
    for name in ("near_softmax", "near_logistic"):
        assert (reports[name].n_iter, reports[name].n_passes) == (1, 1), name
    assert reports["near_softmax_exact"].n_passes < reports["near_softmax_exact"].n_iter + 2   # a step on the bound
    # one step from far away already decreases f by the Armijo amount or more: f strictly lower
    for name in ("far_softmax_m1", "far_logistic_m1"):
        assert np.all(reports[name].f < reports[name].f_start), name


@pytest.mark.parametrize("n_threads", [1, 2])
def test_the_driver_minimises_the_objective_above_the_parallel_threshold(n_threads):
    if n_threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("numba has fewer than 2 threads")
    for name, problem in _large_problems().items():
        W, report = _with_threads(n_threads, problem)
        _check(name, problem, W, report)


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
