"""The STARHMM M-step solver: Newton's method on the penalised logistic and softmax objectives.

Checked here: the compiled Hessians against finite differences of the compiled gradients and
against the equations in numpy; the optimum against an independent scipy solve of the numpy
objectives; monotone iterates and never a worse result than the start; bit-identical results
with 1 and 2 numba threads (and serial and parallel chunk loops); EM monotone on STARHMM fits.
"""

import numba
import numpy as np
import pytest
from scipy.optimize import minimize

from contacthmm import SwitchingModel
from contacthmm.parts import _logistic_kernels as kernels
from contacthmm.parts.logistic import (
    fit_logistic, fit_softmax, logistic_hessian, logistic_objective, softmax_hessian, softmax_objective,
)
from contacthmm.sim import push_dataset

FD_STEP = 1e-6


def _design(rng, n, F, scale=1.0):
    return np.hstack([rng.normal(scale=scale, size=(n, F)), np.ones((n, 1))])


def _jacobian_fd(grad, x):
    """Central differences of a gradient function: the Hessian, (x.size, x.size)."""
    J = np.zeros((x.size, x.size))
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = FD_STEP
        J[:, i] = (grad(x + d) - grad(x - d)) / (2 * FD_STEP)
    return J


def _block_diag(blocks):
    G, D, _ = blocks.shape
    out = np.zeros((G * D, G * D))
    for g in range(G):
        out[g * D:(g + 1) * D, g * D:(g + 1) * D] = blocks[g]
    return out


# -- numpy references of the objectives (independent of the kernels) ----------------------
def _softmax_ref(W, Phi, Y, l2):
    """f, gradient and Hessian blocks of one softmax group: W (K, F1), Y (n, K)."""
    Z = Phi @ W.T
    log_p = Z - np.logaddexp.reduce(Z, axis=1, keepdims=True)
    P = np.exp(log_p)
    ysum = Y.sum(1)
    f = -np.sum(Y * log_p) + 0.5 * l2 * np.sum(W ** 2)
    g = (P * ysum[:, None] - Y).T @ Phi + l2 * W
    K, F1 = W.shape
    C = ysum[:, None, None] * (np.einsum("nk,kl->nkl", P, np.eye(K)) - P[:, :, None] * P[:, None, :])
    H = np.einsum("nkl,na,nb->kalb", C, Phi, Phi).reshape(K * F1, K * F1) + l2 * np.eye(K * F1)
    return f, g.ravel(), H


def _logistic_ref(w, Phi, p, q, l2):
    z = Phi @ w
    f = np.sum(p * np.logaddexp(0, -z) + q * np.logaddexp(0, z)) + 0.5 * l2 * w @ w
    s = 0.5 * (1 + np.tanh(z / 2))
    g = (q * s - p * (1 - s)) @ Phi + l2 * w
    H = (Phi * ((p + q) * s * (1 - s))[:, None]).T @ Phi + l2 * np.eye(len(w))
    return f, g, H


def _reference_optimum(ref, x0, *args):
    """The minimiser by scipy's trust-region Newton on the numpy objective, then three plain
    Newton steps in numpy (scipy stops where f stops changing, which for the softmax's
    direction of curvature l2 alone leaves the parameters ~1e-6 off; the gradient still shows it)."""
    res = minimize(lambda x: ref(x, *args)[0], x0, jac=lambda x: ref(x, *args)[1], hess=lambda x: ref(x, *args)[2],
                   method="trust-exact", options={"gtol": 1e-11, "maxiter": 1000})
    x = res.x
    for _ in range(3):
        _, g, H = ref(x, *args)
        x = x - np.linalg.solve(H, g)
    assert np.linalg.norm(ref(x, *args)[1]) < 1e-10
    return x


def _soft_targets(rng, G, n, K, zero_frac=0.2):
    Y = rng.dirichlet(np.ones(K), size=(G, n)) * rng.uniform(0.1, 1.0, size=(G, n, 1))
    Y[rng.uniform(size=(G, n)) < zero_frac] = 0.0      # samples a group does not see at all
    return Y


# -- Hessians -----------------------------------------------------------------------------
@pytest.mark.parametrize("K", [2, 3, 4])
def test_softmax_hessian_equals_finite_differences_and_the_equation(K):
    rng = np.random.default_rng(K)
    G, n, F = 3, 150, 2
    Phi = _design(rng, n, F)
    Y = _soft_targets(rng, G, n, K)
    W = rng.normal(scale=1.5, size=(G, K, F + 1))
    H = softmax_hessian(W.ravel(), Phi, Y, 0.3)
    assert H.shape == (G, K * (F + 1), K * (F + 1))
    fd = _jacobian_fd(lambda x: softmax_objective(x, Phi, Y, 0.3)[1], W.ravel())
    np.testing.assert_allclose(_block_diag(H), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    for g in range(G):
        f_ref, g_ref, H_ref = _softmax_ref(W[g], Phi, Y[g], 0.3)
        np.testing.assert_allclose(H[g], H_ref, rtol=1e-11, atol=1e-11 * np.abs(H_ref).max())
        np.testing.assert_allclose(H[g], H[g].T, rtol=0, atol=0)
        assert np.linalg.eigvalsh(H[g]).min() >= 0.3 - 1e-9     # PD thanks to the penalty


@pytest.mark.parametrize("n", [1, 63, 64, 65, 1000])
def test_logistic_hessian_equals_finite_differences_and_the_equation(n):
    """Sample counts around the block size (padding lanes add nothing), saturated logits too."""
    rng = np.random.default_rng(n)
    G, F = 3, 3
    Phi = _design(rng, n, F)
    P, Q = rng.uniform(size=(G, n)), rng.uniform(size=(G, n))
    P[:, ::3] = 0.0
    Q[:, ::3] = 0.0           # zero weights
    w = rng.normal(scale=2.0, size=(G, F + 1))
    w[2] *= 40.0              # |z| in the hundreds: s (1 - s) underflows gracefully
    H = logistic_hessian(w.ravel(), Phi, P, Q, 0.3)
    fd = _jacobian_fd(lambda x: logistic_objective(x, Phi, P, Q, 0.3)[1], w.ravel())
    np.testing.assert_allclose(_block_diag(H), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    for g in range(G):
        f_ref, g_ref, H_ref = _logistic_ref(w[g], Phi, P[g], Q[g], 0.3)
        np.testing.assert_allclose(H[g], H_ref, rtol=1e-11, atol=1e-11 * np.abs(H_ref).max())


# -- the optimum ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed, separation", [(0, 1.0), (1, 1.0), (2, 8.0), (3, 30.0)])
def test_newton_reaches_the_reference_optimum(seed, separation):
    """Random soft-target problems, the last ones nearly separable (logits of 30-100 at the
    true weights, so only the L2 penalty bounds the fitted ones)."""
    rng = np.random.default_rng(seed)
    n, F, K, G, l2 = 400, 2, 3, 2, 1e-2
    Phi = _design(rng, n, F)
    W_true = rng.normal(scale=separation, size=(G, K, F + 1))
    Z = np.einsum("gkf,nf->gnk", W_true, Phi)
    P = np.exp(Z - np.logaddexp.reduce(Z, axis=2, keepdims=True))
    Y = P * rng.uniform(0.2, 1.0, size=(G, n, 1))
    W0 = rng.normal(size=W_true.shape)
    W, report = fit_softmax(Phi, Y, W0, l2, full_output=True)
    assert report.converged and report.n_iter <= 50
    for g in range(G):
        ref = _reference_optimum(lambda x, *a: _softmax_ref(x.reshape(K, F + 1), *a), W0[g].ravel(), Phi, Y[g], l2)
        np.testing.assert_allclose(W[g].ravel(), ref, rtol=0, atol=1e-7)
        assert _softmax_ref(W[g], Phi, Y[g], l2)[0] <= _softmax_ref(ref.reshape(K, F + 1), Phi, Y[g], l2)[0] + 1e-9

    w_true = rng.normal(scale=separation, size=(G, F + 1))
    s = 1 / (1 + np.exp(-(w_true @ Phi.T)))
    weight = rng.uniform(0.2, 1.0, size=(G, n))
    p, q = weight * s, weight * (1 - s)
    w0 = np.zeros((G, F + 1))
    w, report = fit_logistic(Phi, p, q, w0, l2, full_output=True)
    assert report.converged
    for g in range(G):
        ref = _reference_optimum(_logistic_ref, w0[g], Phi, p[g], q[g], l2)
        np.testing.assert_allclose(w[g], ref, rtol=0, atol=1e-7)


def test_perfectly_separable_weights_stop_at_the_penalty():
    """A mode that never ends: the termination logistic grows until the L2 penalty stops it;
    Newton gets there (from zero) within the initialisation's step cap."""
    from contacthmm.parts.logistic import NEWTON_MAX_ITER_INIT

    rng = np.random.default_rng(7)
    n = 1500
    Phi = _design(rng, n, 2)
    p, q = np.ones(n), np.zeros(n)
    w, report = fit_logistic(Phi, p, q, np.zeros(3), 1e-2, max_iter=NEWTON_MAX_ITER_INIT, full_output=True)
    assert report.converged
    ref = _reference_optimum(_logistic_ref, np.zeros(3), Phi, p, q, 1e-2)
    np.testing.assert_allclose(w, ref, rtol=0, atol=1e-7)
    assert w[-1] > 5.0                      # large but finite: the penalty's optimum
    assert np.linalg.norm(_logistic_ref(w, Phi, p, q, 1e-2)[1]) < 1e-8


def test_groups_without_weights_go_to_zero_in_one_step():
    """A group whose weights are all zero has the penalty alone: its optimum 0 (to rounding)."""
    rng = np.random.default_rng(8)
    Phi = _design(rng, 200, 2)
    Y = _soft_targets(rng, 2, 200, 3)
    Y[1] = 0.0
    W, report = fit_softmax(Phi, Y, rng.normal(size=(2, 3, 3)), 1e-2, full_output=True)
    assert np.abs(W[1]).max() < 1e-15 and report.converged


# -- monotone, never worse than the start ----------------------------------------------------
def _iterates(fit, max_steps, *args):
    return [fit(*args, max_iter=k) for k in range(max_steps + 1)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_newton_iterates_never_increase_the_objective(seed):
    """The k-th Newton iterate (max_iter = k) from a far start, for k = 0, 1, 2, ...: the
    objective never increases, and max_iter = 0 returns the start itself."""
    rng = np.random.default_rng(seed)
    n, F, K = 300, 2, 3
    Phi = _design(rng, n, F, scale=3.0)
    Y = _soft_targets(rng, 2, n, K)
    W0 = rng.normal(scale=20.0, size=(2, K, F + 1))     # far: the full steps overshoot
    Ws = _iterates(lambda *a, max_iter: fit_softmax(*a, max_iter=max_iter), 12, Phi, Y, W0, 1e-2)
    f = [softmax_objective(W.ravel(), Phi, Y, 1e-2)[0] for W in Ws]
    assert np.array_equal(Ws[0], W0)
    assert all(b <= a for a, b in zip(f, f[1:])) and f[-1] < f[0]
    p, q = rng.uniform(size=(3, n)), rng.uniform(size=(3, n))
    w0 = rng.normal(scale=20.0, size=(3, F + 1))
    ws = _iterates(lambda *a, max_iter: fit_logistic(*a, max_iter=max_iter), 12, Phi, p, q, w0, 1e-2)
    f = [logistic_objective(w.ravel(), Phi, p, q, 1e-2)[0] for w in ws]
    assert all(b <= a for a, b in zip(f, f[1:])) and f[-1] < f[0]


def test_the_result_is_never_worse_than_the_start():
    """From the optimum itself, and without any penalty on a rank-deficient design (a zero
    column, so the Hessian is singular and the Cholesky is damped): never a larger f."""
    rng = np.random.default_rng(9)
    n = 200
    Phi = _design(rng, n, 2)
    Y = _soft_targets(rng, 1, n, 3)[0]
    W = fit_softmax(Phi, Y, np.zeros((3, 3)), 1e-2)
    W_again, report = fit_softmax(Phi, Y, W, 1e-2, full_output=True)
    assert report.n_passes <= 2 and np.all(report.f <= report.f_start)
    np.testing.assert_allclose(W_again, W, rtol=0, atol=1e-9)
    Phi0 = Phi.copy()
    Phi0[:, 0] = 0.0
    W0 = rng.normal(size=(3, 3))
    W1, report = fit_softmax(Phi0, Y, W0, 0.0, full_output=True)
    assert np.all(np.isfinite(W1)) and np.all(report.f <= report.f_start)
    assert softmax_objective(W1.ravel(), Phi0, Y, 0.0)[0] < softmax_objective(W0.ravel(), Phi0, Y, 0.0)[0]
    p, q = rng.uniform(size=n), rng.uniform(size=n)
    w0 = rng.normal(size=3)
    w1 = fit_logistic(Phi0, p, q, w0, 0.0)
    assert logistic_objective(w1, Phi0, p, q, 0.0)[0] < logistic_objective(w0, Phi0, p, q, 0.0)[0]


# -- threads ----------------------------------------------------------------------------------
def _with_threads(n_threads, fn):
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(n_threads)
        return fn()
    finally:
        numba.set_num_threads(old)


def test_passes_and_fits_are_bit_identical_with_one_and_two_threads():
    """Above the parallel threshold (several chunks, the last one partial): the same bits with
    1 and 2 numba threads, and from the serial chunk loop."""
    rng = np.random.default_rng(11)
    n = kernels.PARALLEL_MIN_SAMPLES + kernels.CHUNK // 2 + 17
    G, K, F = 3, 3, 3
    PhiT = np.ascontiguousarray(_design(rng, n, F).T)
    Yt = np.ascontiguousarray(_soft_targets(rng, G, n, K, 0.1).transpose(0, 2, 1))
    P, Q = rng.uniform(size=(G, n)), rng.uniform(size=(G, n))
    W = rng.normal(size=(G, K, F + 1))
    w = rng.normal(size=(G, F + 1))
    active = np.ones(G, dtype=np.bool_)

    def run():
        soft = kernels.softmax_pass(W, active, PhiT, Yt, 1e-2, kernels.HESSIAN)
        logi = kernels.logistic_pass(w, active, PhiT, P, Q, 1e-2, kernels.HESSIAN)
        from contacthmm.parts.logistic import fit_logistic_T, fit_softmax_T

        return soft + logi + (fit_softmax_T(PhiT, Yt, np.zeros_like(W)), fit_logistic_T(PhiT, P, Q, np.zeros_like(w)))

    one, two = _with_threads(1, run), _with_threads(2, run)
    assert len(one) == 8
    for a, b in zip(one, two):
        assert np.array_equal(a, b)
    # the serial loop over the same chunks gives the same partial sums
    nc = kernels.n_chunks(n)
    outs = []
    for parallel_min in (n + 1, 0):          # the serial loop, then the prange one
        f_out, g_out, h_out = np.zeros((nc, G)), np.zeros((nc, G, F + 1)), np.zeros((nc, G, (F + 1) * (F + 2) // 2))
        kernels._chunk_sums(kernels.LOGISTIC, w, active, PhiT, P, Q, np.zeros((0, 0, 0)), kernels.HESSIAN, f_out,
                            g_out, h_out, np.zeros((0, 0)), np.zeros((0, 0, 0, 0)), np.zeros((0, 0, 0, 0)), parallel_min)
        outs.append((f_out, g_out, h_out))
    for a, b in zip(*outs):
        assert np.array_equal(a, b)


# -- EM --------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["starhmm-std", "starhmm-ee"])
@pytest.mark.parametrize("seed", [0, 1])
def test_em_is_monotone_on_starhmm_fits(model, seed):
    data = push_dataset(seed, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.25, 0.45), n_steps=60)
    m = SwitchingModel(model, 3, features="box-hand, desired-hand, mass", random_state=seed, max_iter=40,
                       tol=1e-9).fit(data)
    h = np.asarray(m.history_)
    assert len(h) > 5
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h[1:]))


def test_starhmm_ee_fit_above_the_parallel_threshold_is_bit_identical_with_one_and_two_threads():
    """A whole EM fit whose M-steps run the parallel passes (more than PARALLEL_MIN_SAMPLES
    transitions): the same parameters and history, bit for bit."""
    data = push_dataset(0, n_steps=150)
    data = [t for t in data] * 3
    assert sum(t.n_steps for t in data) > kernels.PARALLEL_MIN_SAMPLES + len(data)

    def fit():
        m = SwitchingModel("starhmm-ee", 3, features="box-hand, desired-hand, mass", init="kmeans",
                           random_state=0, max_iter=3, tol=0.0).fit(data)
        return m.transitions_.theta_term_, m.transitions_.theta_init_, np.asarray(m.history_)

    one, two = _with_threads(1, fit), _with_threads(2, fit)
    for a, b in zip(one, two):
        assert np.array_equal(a, b)


# -- the step bound and the generalised-EM M-step ------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_step_bound_is_an_upper_bound_on_the_newton_step_and_tight_near_the_optimum(seed):
    """f(x + d) - f(x) <= step_bound for the Newton step d at near and far points (numpy
    objectives); near the optimum the bound is close to the quadratic model's -lambda^2 / 2, so
    it proves the decrease, and far away it does not (then the step is tested by a pass)."""
    from contacthmm.parts.logistic import column_absmax

    rng = np.random.default_rng(seed)
    n, F, K, l2 = 300, 2, 3, 1e-2
    Phi = _design(rng, n, F, scale=1.5)
    absmax = column_absmax(Phi.T)
    p, q = rng.uniform(size=n), rng.uniform(size=n)
    Y = _soft_targets(rng, 1, n, K)[0]
    w_opt = _reference_optimum(_logistic_ref, np.zeros(F + 1), Phi, p, q, l2)
    W_opt = _reference_optimum(lambda x, *a: _softmax_ref(x.reshape(K, F + 1), *a), np.zeros(K * (F + 1)), Phi, Y, l2)
    proved = 0
    for scale in (1e-3, 1e-2, 0.1, 1.0, 5.0):
        for kind, x_opt, ref, args in ((kernels.LOGISTIC, w_opt, _logistic_ref, (Phi, p, q, l2)),
                                       (kernels.SOFTMAX, W_opt, lambda x, *a: _softmax_ref(x.reshape(K, F + 1), *a),
                                        (Phi, Y, l2))):
            x = x_opt + scale * rng.normal(size=x_opt.shape)
            f0, g, H = ref(x, *args)
            d = -np.linalg.solve(H, g)
            lam2 = float(-g @ d)
            bound = kernels.step_bound(kind, d, lam2, l2, absmax, K)
            change = ref(x + d, *args)[0] - f0
            assert change <= bound + 1e-10 * abs(f0)
            assert bound >= -lam2 * (1 + 1e-12)           # never more than the linear decrease
            if scale <= 1e-2:
                assert bound <= -0.45 * lam2               # ~ -lambda^2/2: the decrease is proved
            proved += bound <= -1e-4 * lam2
    assert proved >= 4


def test_one_newton_step_from_near_the_optimum_needs_one_pass():
    """The generalised-EM M-step (max_iter=1) near the optimum: the bound proves the decrease, so
    the only pass is the one at the start; the result decreases f and is the Newton step."""
    rng = np.random.default_rng(12)
    n, F, l2 = 500, 3, 1e-2
    Phi = _design(rng, n, F)
    P, Q = rng.uniform(size=(3, n)), rng.uniform(size=(3, n))
    w_opt = fit_logistic(Phi, P, Q, np.zeros((3, F + 1)), l2)
    w0 = w_opt + 1e-2 * rng.normal(size=w_opt.shape)
    w1, report = fit_logistic(Phi, P, Q, w0, l2, max_iter=1, full_output=True)
    assert report.n_passes == 1 and report.n_iter == 1
    for g in range(3):
        f0, grad, H = _logistic_ref(w0[g], Phi, P[g], Q[g], l2)
        np.testing.assert_allclose(w1[g], w0[g] - np.linalg.solve(H, grad), rtol=1e-10, atol=1e-12)
        assert _logistic_ref(w1[g], Phi, P[g], Q[g], l2)[0] < f0
    assert np.all(report.f < report.f_start)


@pytest.mark.parametrize("model", ["starhmm-std", "starhmm-ee"])
def test_the_one_step_m_step_is_the_exact_m_step_to_second_order_near_the_fixed_point(model):
    """After 100 EM iterations of one-step M-steps, from the last E-step: the one Newton step and
    the exact M-step (solved to its optimum) differ by O(|exact step|^2), so EM with either stops
    at the same fixed points (where the exact step is zero, the one-step M-step does not move).
    STARHMM-STD has converged on these data (both steps ~0); STARHMM-EE still moves (~1e-2)."""
    from contacthmm.parts.logistic import NEWTON_MAX_ITER

    data = push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.25, 0.45), n_steps=60)
    m = SwitchingModel(model, 3, features="box-hand, desired-hand, mass", random_state=0, max_iter=100,
                       tol=0.0).fit(data)
    batch = m.batch(data)
    part = m.transitions_
    post = m._e_step(m.parts_, batch)
    exact, one = type(part).from_dict(part.to_dict()), type(part).from_dict(part.to_dict())
    if model == "starhmm-ee":
        stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
        exact._fit_rows(batch, stay, post.q_term, post.q_init, post.first_gamma, NEWTON_MAX_ITER)
        one._fit_rows(batch, stay, post.q_term, post.q_init, post.first_gamma, 1)

        def theta(p):
            return np.concatenate([p.theta_term_.ravel(), p.theta_init_.ravel()])
    else:
        exact._fit(batch, post.counts, NEWTON_MAX_ITER)
        one._fit(batch, post.counts, 1)

        def theta(p):
            return p.theta_.ravel()
    step = np.abs(theta(exact) - theta(part)).max()
    error = np.abs(theta(one) - theta(exact)).max()
    assert error <= 3.0 * step ** 2 + 1e-9
    if model == "starhmm-ee":
        assert 1e-3 < step < 0.1 and error < 0.05 * step   # not a vacuous comparison
    # and the M-step EM ran is the one-step one
    mstep = type(part).from_dict(part.to_dict())
    mstep.m_step(batch, post)
    np.testing.assert_array_equal(theta(mstep), theta(one))
