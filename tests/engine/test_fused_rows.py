"""The fused EM kernel generated from an emission's rows (log-density + statistics rows).

Against brute-force enumeration of every mode path on tiny models (the Student-t's rows, and a
Laplace residual defined here with a statistics row of its own), against the general
log-space path (fits of the Student-t to 1e-10), on 1 and 2 threads, and through the log-space
recomputation of a sequence whose scaled recursion underflows.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_t

from contacthmm.engine import dispatch, em_stats, generated, kernels_fused, kernels_lanes, messages
from contacthmm.engine.em_stats import EMStatistics, row_em_statistics
from contacthmm.engine.messages import DenseTransitions
from contacthmm.parts.emission_student_t import StudentTResidualEmission
from tests.engine.test_generated import LaplaceResidual, laplace_log_density
from tests.engine.test_messages_bruteforce import _brute, _random_log_stochastic


def laplace_abs_statistics(y, t, X, A, log_norm, inv_scale, gamma, G, scratch):
    """G[k, d, d] += gamma[k] |y_td - A_k[d] . x_t|: the weighted absolute deviations of a
    Laplace residual's scale M-step, on the diagonal of its accumulator (Q = Dy)."""
    for k in range(gamma.shape[0]):
        for d in range(y.shape[1]):
            m = 0.0
            for j in range(X.shape[1]):
                m += A[k, d, j] * X[t, j]
            G[k, d, d] += gamma[k] * abs(y[t, d] - m)


class LaplaceWithStatistics(LaplaceResidual):
    def row_parameters(self):
        return dict(super().row_parameters(), statistics=laplace_abs_statistics, statistics_size=self.A_.shape[1])

    def statistics(self, y, X, gamma):
        """The same sums in numpy."""
        resid = np.abs(y[:, None, :] - np.einsum("kir,tr->tki", self.A_, X))
        out = np.zeros((self.n_modes, y.shape[1], y.shape[1]))
        out[:, np.arange(y.shape[1]), np.arange(y.shape[1])] = np.einsum("tk,tkd->kd", gamma, resid)
        return out


def _student_t(rng, K, Dy, R, nu=(3.0, 7.5)):
    em = StudentTResidualEmission(K, Dy, R, dof=4.0)
    em.A_ = rng.normal(size=(K, Dy, R))
    M = rng.normal(size=(K, Dy, Dy))
    em.Sigma_ = M @ M.transpose(0, 2, 1) + 0.5 * np.eye(Dy)
    em.dof_ = np.array(nu[:K], dtype=float)
    return em


def _student_t_reference(em, y, X):
    """(log t (T, K), E[u] (T, K)) from scipy's multivariate t and the closed form of E[u]."""
    K, Dy = em.n_modes, em.n_targets
    log_lik = np.empty((len(y), K))
    scale = np.empty((len(y), K))
    for k in range(K):
        r = y - X @ em.A_[k].T
        log_lik[:, k] = np.atleast_1d(multivariate_t(np.zeros(Dy), em.Sigma_[k], df=em.dof_[k]).logpdf(r))
        d2 = np.einsum("ti,ij,tj->t", r, np.linalg.inv(em.Sigma_[k]), r)
        scale[:, k] = (em.dof_[k] + Dy) / (em.dof_[k] + d2)
    return log_lik, scale


def _enumerate(log_pi, log_A, log_lik, lengths):
    """Per-sequence brute force: log-likelihoods, first-step posteriors, counts, gamma (T, K)."""
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    K = log_A.shape[0]
    lls, firsts, counts, gammas = [], [], np.zeros((K, K)), []
    for s in range(len(lengths)):
        t0, t1 = offsets[s], offsets[s + 1]
        ll, gamma, xi, *_ = _brute(log_pi[s], np.broadcast_to(log_A, (t1 - t0 - 1, K, K)), log_lik[t0:t1])
        lls.append(ll)
        firsts.append(gamma[0])
        counts += xi.sum(0)
        gammas.append(gamma)
    return np.array(lls), np.array(firsts), counts, np.concatenate(gammas)


def _tiny(seed, Dy=2, R=2, lengths=(4, 3)):
    rng = np.random.default_rng(seed)
    K = 2
    T = int(np.sum(lengths))
    X = np.hstack([rng.normal(size=(T, R - 1)), np.ones((T, 1))])
    y = rng.standard_t(3.0, size=(T, Dy))
    return rng, K, X, y, np.asarray(lengths), _random_log_stochastic(rng, (len(lengths), K)), \
        _random_log_stochastic(rng, (K, K))


def test_the_student_t_fused_statistics_equal_enumeration():
    rng, K, X, y, lengths, log_pi, log_A = _tiny(0)
    em = _student_t(rng, K, y.shape[1], X.shape[1])
    stats = row_em_statistics(log_pi, DenseTransitions.stationary(log_A, lengths), em.row_parameters(), y, X, lengths)
    assert isinstance(stats, EMStatistics)
    log_lik, scale = _student_t_reference(em, y, X)
    ll, first, counts, gamma = _enumerate(log_pi, log_A, log_lik, lengths)
    Z = np.hstack([X, y])
    np.testing.assert_allclose(stats.log_likelihood, ll, rtol=1e-12)
    np.testing.assert_allclose(stats.first_gamma, first, rtol=1e-10)
    np.testing.assert_allclose(stats.counts[0], counts, rtol=1e-10)
    np.testing.assert_allclose(stats.gamma, gamma, rtol=1e-10, atol=1e-14)       # fit_dof: kept for nu
    np.testing.assert_allclose(stats.weight, gamma.sum(0), rtol=1e-10)
    np.testing.assert_allclose(stats.gram, np.einsum("tk,ti,tj->kij", gamma * scale, Z, Z), rtol=1e-10)
    em.fit_dof = False
    fixed = row_em_statistics(log_pi, DenseTransitions.stationary(log_A, lengths), em.row_parameters(), y, X, lengths)
    assert fixed.gamma is None
    np.testing.assert_array_equal(fixed.gram, stats.gram)


def test_a_users_statistics_row_runs_in_the_fused_kernel():
    rng, K, X, y, lengths, log_pi, log_A = _tiny(1, Dy=2, R=3, lengths=(4, 1, 3))
    part = LaplaceWithStatistics(rng.normal(size=(K, 2, 3)), rng.uniform(0.5, 2.0, size=(K, 2)))
    from contacthmm.parts.base import Batch

    log_lik = part.log_likelihoods(Batch(lengths=lengths, targets=y, regressors=X))
    stats = row_em_statistics(log_pi, DenseTransitions.stationary(log_A, lengths), part.row_parameters(), y, X,
                              lengths)
    ll, first, counts, gamma = _enumerate(log_pi, log_A, log_lik, lengths)
    np.testing.assert_allclose(stats.log_likelihood, ll, rtol=1e-12)
    np.testing.assert_allclose(stats.first_gamma, first, rtol=1e-10)
    np.testing.assert_allclose(stats.counts[0], counts, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(stats.gram, part.statistics(y, X, gamma), rtol=1e-10, atol=1e-14)
    assert stats.gamma is None


def test_an_underflowing_sequence_is_recomputed_in_log_space_by_the_rows():
    """Sequence 0 can only be in mode 0, whose (nearly Gaussian, nu = 1e6) density is ~1e-2000
    at every step: the scaled recursion underflows, and the log-space recursion with the same
    rows gives its statistics."""
    from contacthmm.parts.base import Batch

    rng = np.random.default_rng(2)
    K, T = 2, 5
    em = StudentTResidualEmission(K, 1, 1, dof=1e6)
    em.A_ = np.zeros((K, 1, 1))
    em.Sigma_ = np.array([[[1e-2]], [[1.0]]])
    X = np.ones((2 * T, 1))
    y = rng.normal(size=(2 * T, 1))
    y[:T] = 6.5                               # mode 0: about -0.5 * 6.5^2 / 1e-2 ~ -2100 nats per step
    with np.errstate(divide="ignore"):
        log_pi = np.log([[1.0, 0.0], [0.5, 0.5]])
        log_A = np.log([[1.0, 0.0], [0.3, 0.7]])
    lengths = np.array([T, T])
    row = em.row_parameters()
    trans = DenseTransitions.stationary(log_A, lengths)
    flagged = kernels_fused.row_em_statistics(row, False, log_pi, np.exp(log_A)[None], np.zeros(2, dtype=np.int64), y,
                                              X, np.array([0, T, 2 * T]))[5]
    assert flagged.tolist() == [True, False]
    stats = row_em_statistics(log_pi, trans, row, y, X, lengths)
    batch = Batch(lengths=lengths, targets=y, regressors=X)
    post = messages.smooth(log_pi, trans, em.log_likelihoods(batch), lengths)
    Z = np.hstack([X, y])
    np.testing.assert_allclose(stats.log_likelihood, post.log_likelihood, rtol=1e-12)
    np.testing.assert_allclose(stats.gamma, post.gamma, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(stats.gram, np.einsum("tk,ti,tj->kij", post.gamma * em.expected_scales(batch), Z, Z),
                               rtol=1e-10)
    np.testing.assert_allclose(stats.weight, post.gamma.sum(0), rtol=1e-12)
    np.testing.assert_allclose(stats.counts, post.counts, rtol=1e-10, atol=1e-12)


def test_the_row_kernel_gives_the_same_bits_on_one_and_more_threads():
    rng = np.random.default_rng(3)
    n_seq = 200
    lengths = rng.integers(1, 30, size=n_seq)
    T = int(lengths.sum())
    em = _student_t(rng, 2, 2, 3)
    X, y = rng.normal(size=(T, 3)), rng.standard_t(3.0, size=(T, 2))
    args = (_random_log_stochastic(rng, (n_seq, 2)), np.exp(_random_log_stochastic(rng, (2, 2, 2))),
            rng.integers(2, size=n_seq), y, X, np.concatenate([[0], np.cumsum(lengths)]))
    serial = kernels_fused.row_em_statistics(em.row_parameters(), False, *args, keep_gamma=True)
    threaded = kernels_fused.row_em_statistics(em.row_parameters(), True, *args, keep_gamma=True)
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a, b)


def test_the_fused_statistics_module_is_built_once_and_reused(tmp_path, monkeypatch):
    monkeypatch.setenv(generated.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(generated, "_BUILT", {})
    rows = (laplace_log_density, laplace_abs_statistics)
    first = generated.kernel(rows, 3, kernels_fused.FUSED_TEMPLATE)
    files = sorted((tmp_path / "cache" / "kernels").glob("contacthmm_kernel_*.py"))
    assert len(files) == 1
    text = files[0].read_text(encoding="utf-8")
    assert "def laplace_log_density" in text and "def laplace_abs_statistics" in text
    stamp = files[0].stat().st_mtime_ns
    monkeypatch.setattr(generated, "_BUILT", {})
    assert generated.kernel(rows, 3, kernels_fused.FUSED_TEMPLATE).py_func.__module__ == first.py_func.__module__
    assert files[0].stat().st_mtime_ns == stamp


# -- the Student-t in the switching models: the fused path against the general one ---------------
@pytest.fixture(scope="module")
def data():
    from tests.models._synthetic import dataset

    return dataset([0.5, 1.0, 1.5], 3, seed=11, n_steps=25)


def _fit(name, data, emission, general: bool, monkeypatch=None):
    from contacthmm import SwitchingModel

    if general:   # no emission row is complete enough for the fused kernel: the general path
        monkeypatch.setattr(dispatch, "FUSED_ROW_ENTRIES", dispatch.FUSED_ROW_ENTRIES | {"no-such-entry"})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return SwitchingModel(name, 3, emission=emission, max_iter=12, tol=0.0, random_state=0).fit(data)
    finally:
        if general:
            monkeypatch.undo()


@pytest.mark.parametrize("name, emission", [
    ("arhmm-massindep", StudentTResidualEmission()),
    ("arhmm-massdep", StudentTResidualEmission(tied_dof=False)),
    ("arhmm-massindep", StudentTResidualEmission(fit_dof=False, dof=5.0)),
])
@pytest.mark.parametrize("kernel", ["fused", "lanes"])
def test_the_student_t_fits_on_the_fused_path_as_on_the_general_one(data, name, emission, kernel, monkeypatch):
    """On the one-sequence fused kernel (the lane rows hidden from the engine) and on the lane
    kernel (the batch's layout pays: the lane kernel is chosen by itself)."""
    calls = []
    module, entry = (kernels_fused, "row_em_statistics") if kernel == "fused" else (kernels_lanes,
                                                                                   "row_lanes_em_statistics")
    real = getattr(module, entry)
    monkeypatch.setattr(module, entry, lambda *a, **k: calls.append(1) or real(*a, **k))
    if kernel == "fused":
        monkeypatch.setattr(em_stats, "LANE_ROW_ENTRIES", em_stats.LANE_ROW_ENTRIES | {"no-such-entry"})
    fused = _fit(name, data, emission, False)
    assert len(calls) >= fused.n_iter_          # every E-step of EM ran that kernel
    monkeypatch.undo()
    general = _fit(name, data, emission, True, monkeypatch)
    np.testing.assert_allclose(fused.history_, general.history_, rtol=1e-10)
    for attr in ("A_", "Sigma_", "dof_") if kernel == "fused" else ("Sigma_", "dof_"):
        a, b = getattr(fused.emission_, attr), getattr(general.emission_, attr)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max(), err_msg=attr)
    if kernel == "lanes":
        # the lane kernel's Gram sums are reassociated (vectorised) and these regressors nearly
        # collinear ([m, a, 1] with one mass per push): A_k is fixed along one direction only to
        # ~1e-7 under a change of rounding (as the Gaussian's, test_kernels_lanes); the regression
        # on the data, A_k x_t, is what the two fits share
        X = fused.design_.batch(data).regressors
        mean = [np.einsum("kij,tj->kti", m.emission_.A_, X) for m in (fused, general)]
        np.testing.assert_allclose(mean[0], mean[1], rtol=1e-10, atol=1e-10 * np.abs(mean[1]).max())
    for part in ("initial_", "transitions_"):
        for attr, value in vars(getattr(general, part)).items():
            if attr.endswith("_") and isinstance(value, np.ndarray) and value.dtype.kind == "f":
                np.testing.assert_allclose(getattr(getattr(fused, part), attr), value, rtol=1e-10, atol=1e-12,
                                           err_msg=f"{part}{attr}")


def test_the_kernels_a_student_t_gets(data):
    """Dense transitions: the generated fused kernel, and a lane layout for its lane form;
    entry-exit transitions: the generated STARHMM-EE kernel; softmax transitions: the general
    path (no layout for either)."""
    from contacthmm import SwitchingModel
    from contacthmm.engine.em_stats import EEStatistics

    for name, kind in [("arhmm-massindep", "dense"), ("starhmm-ee", "entry-exit"), ("starhmm-std", None)]:
        m = SwitchingModel(name, 2, features="box-hand, desired-hand, mass" if name.startswith("starhmm") else None,
                           emission="student-t", max_iter=1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m.fit(data)
        batch = m.batch(data)
        assert dispatch.fused_kind(m.parts_, batch) == kind
        assert (dispatch.lane_layout(m.parts_, batch) is not None) == (kind == "dense")
        got = dispatch.e_step(m.parts_, batch, "statistics")
        assert isinstance(got, {"dense": EMStatistics, "entry-exit": EEStatistics, None: messages.Posterior}[kind])
