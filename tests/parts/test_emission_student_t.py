"""The Student-t residual emission on its own: its density against scipy's, the E-step's scale
weights against numerical integration, EM recovering known parameters, the Gaussian limit,
sampling moments, files, pickles and refused degrees of freedom."""

import json
import pickle

import numpy as np
import pytest
from scipy import integrate, stats

from contacthmm.errors import ModelError, ModelFileError
from contacthmm.parts.base import Batch, one_hot
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.emission_student_t import DOF_MAX, DOF_MIN, StudentTResidualEmission, fit_dof


def _random_part(K, Dy, R, rng, nus=(2.5, 7.0, 30.0), covariance_type="full", **kw):
    kw.setdefault("tied_dof", False)   # a nu per mode: the nus below differ
    part = StudentTResidualEmission(K, Dy, R, covariance_type=covariance_type, **kw)
    part.A_ = rng.normal(size=(K, Dy, R))
    M = rng.normal(size=(K, Dy, Dy))
    part.Sigma_ = M @ M.transpose(0, 2, 1) + 0.5 * np.eye(Dy)
    part.dof_ = np.array(nus[:K], dtype=float)
    return part


def _batch(y, X):
    return Batch(lengths=np.array([len(y)]), targets=y, regressors=X)


def _sampled(A, Sigma, nu, T, rng, modes=None):
    """T steps of y = A_k x + L_k eps / sqrt(u), u ~ Gamma(nu_k/2, rate nu_k/2), by numpy's own
    gamma sampler (independent of the part's sampler); x = [x1, x2, 1]."""
    K, Dy, R = A.shape
    modes = np.zeros(T, dtype=np.int64) if modes is None else modes
    X = np.column_stack([rng.normal(size=(T, R - 1)), np.ones(T)])
    u = rng.gamma(nu[modes] / 2.0, 2.0 / nu[modes])
    L = np.linalg.cholesky(Sigma)[modes]
    eps = np.einsum("tij,tj->ti", L, rng.standard_normal((T, Dy)))
    y = np.einsum("tij,tj->ti", A[modes], X) + eps / np.sqrt(u)[:, None]
    return y, X


@pytest.mark.parametrize("Dy", [1, 2, 3])
def test_log_density_is_scipys_multivariate_t(Dy):
    rng = np.random.default_rng(Dy)
    K, R, T = 3, 3, 40
    part = _random_part(K, Dy, R, rng)
    X = rng.normal(size=(T, R))
    y = 3.0 * rng.normal(size=(T, Dy))
    got = part.log_likelihoods(_batch(y, X))
    want = np.array([[stats.multivariate_t.logpdf(y[t], loc=part.A_[k] @ X[t], shape=part.Sigma_[k], df=part.dof_[k])
                      for k in range(K)] for t in range(T)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_threaded_and_serial_kernels_agree():
    # 25,000 rows: above PARALLEL_MIN_ROWS, the chunks run on the engine's threads
    rng = np.random.default_rng(5)
    part = _random_part(3, 2, 3, rng)
    y, X = rng.normal(size=(25_000, 2)), rng.normal(size=(25_000, 3))
    full = part.log_likelihoods(_batch(y, X))
    head = part.log_likelihoods(_batch(y[:1000], X[:1000]))
    np.testing.assert_array_equal(full[:1000], head)


def test_expected_scale_is_the_posterior_mean_of_u():
    rng = np.random.default_rng(1)
    part = _random_part(2, 2, 3, rng)
    X = rng.normal(size=(3, 3))
    y = 2.0 * rng.normal(size=(3, 2))
    got = part.expected_scales(_batch(y, X))
    for t in range(3):
        for k in range(2):
            nu, mu, S = part.dof_[k], part.A_[k] @ X[t], part.Sigma_[k]
            d2 = float((y[t] - mu) @ np.linalg.solve(S, y[t] - mu))
            assert got[t, k] == pytest.approx((nu + 2) / (nu + d2), rel=1e-12)
            # E[u | y] of the scale mixture, by quadrature of N(y | mu, S / u) Gamma(u | nu/2, nu/2)
            def joint(u, power):
                return (u ** power * stats.multivariate_normal.pdf(y[t], mu, S / u)
                        * stats.gamma.pdf(u, nu / 2, scale=2 / nu))
            num = integrate.quad(joint, 0, np.inf, args=(1,), epsabs=0, epsrel=1e-11, limit=200)[0]
            den = integrate.quad(joint, 0, np.inf, args=(0,), epsabs=0, epsrel=1e-11, limit=200)[0]
            assert got[t, k] == pytest.approx(num / den, rel=1e-7)


def _em(part, batch, gamma, n_iter):
    history = []
    for _ in range(n_iter):
        part.m_step(batch, _Post(gamma))
        history.append(float(np.sum(gamma * part.log_likelihoods(batch)) + part.log_prior()))
    return history


class _Post:
    def __init__(self, gamma):
        self.gamma = gamma


def test_em_recovers_a_single_mode():
    rng = np.random.default_rng(11)
    A = np.array([[[0.5, -1.0, 0.2], [0.0, 2.0, -0.3]]])
    Sigma = np.array([[[0.04, 0.01], [0.01, 0.09]]])
    nu = np.array([4.0])
    y, X = _sampled(A, Sigma, nu, 20_000, rng)
    batch = _batch(y, X)
    part = StudentTResidualEmission(1, 2, 3)
    labels = np.zeros(len(y), dtype=np.int64)
    part.initialize(batch, labels)
    history = _em(part, batch, one_hot(labels, 1), 60)
    assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    np.testing.assert_allclose(part.A_, A, atol=0.01)
    np.testing.assert_allclose(part.Sigma_, Sigma, rtol=0.05, atol=0.003)
    assert part.dof_[0] == pytest.approx(4.0, rel=0.1)   # nu within 10 % from 20,000 steps


def test_em_recovers_two_known_modes():
    rng = np.random.default_rng(12)
    A = np.array([[[0.5, -1.0, 0.2]], [[-2.0, 0.3, 1.0]]])
    Sigma = np.array([[[0.01]], [[0.25]]])
    nu = np.array([3.0, 12.0])
    modes = rng.integers(2, size=30_000)
    y, X = _sampled(A, Sigma, nu, len(modes), rng, modes)
    batch = _batch(y, X)
    part = StudentTResidualEmission(2, 1, 3, tied_dof=False)
    part.initialize(batch, modes)
    history = _em(part, batch, one_hot(modes, 2), 80)
    assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    np.testing.assert_allclose(part.A_, A, atol=0.02)
    np.testing.assert_allclose(part.Sigma_, Sigma, rtol=0.06)
    np.testing.assert_allclose(part.dof_, nu, rtol=0.2)   # nu within 20 % from 15,000 steps a mode


def test_large_dof_is_the_gaussian_residual():
    rng = np.random.default_rng(3)
    t = _random_part(2, 2, 3, rng, nus=(DOF_MAX, DOF_MAX), fit_dof=False, dof=DOF_MAX)
    g = ResidualGaussianEmission(2, 2, 3)
    g.A_, g.Sigma_ = t.A_.copy(), t.Sigma_.copy()
    X = rng.normal(size=(500, 3))
    y = np.einsum("kij,tj->tki", t.A_, X)[:, 0] + rng.normal(size=(500, 2))
    batch = _batch(y, X)
    lt, lg = t.log_likelihoods(batch), g.log_likelihoods(batch)
    d2 = t.mahalanobis(batch)
    # log t - log N = (delta^4 - 2 D delta^2) / (4 nu) (1 + O(delta^2 / nu))
    np.testing.assert_allclose(lt - lg, (d2 ** 2 - 4 * d2) / (4 * DOF_MAX), rtol=5e-3, atol=1e-9)
    # and so is the M-step: every scale weight is 1 up to 1e-6
    gamma = rng.dirichlet([1, 1], size=500)
    t.m_step(batch, _Post(gamma))
    g.m_step(batch, _Post(gamma))
    np.testing.assert_allclose(t.A_, g.A_, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(t.Sigma_, g.Sigma_, rtol=1e-4)


@pytest.mark.parametrize("covariance_type", ["full", "diag", "spherical", "tied"])
def test_m_step_never_lowers_the_objective(covariance_type):
    rng = np.random.default_rng(4)
    A = rng.normal(size=(2, 2, 3))
    y, X = _sampled(A, np.stack([np.eye(2) * 0.1, np.eye(2)]), np.array([2.0, 5.0]), 3000, rng,
                    rng.integers(2, size=3000))
    batch = _batch(y, X)
    gamma = rng.dirichlet([0.3, 0.3], size=len(y))   # a soft posterior, not the true modes
    part = StudentTResidualEmission(2, 2, 3, covariance_type=covariance_type)
    part.initialize(batch, gamma.argmax(axis=1))
    before = float(np.sum(gamma * part.log_likelihoods(batch)) + part.log_prior())
    history = [before] + _em(part, batch, gamma, 15)
    assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    assert history[-1] > history[0]


def test_dof_step_maximises_the_weighted_likelihood():
    rng = np.random.default_rng(6)
    d2 = stats.chi2.rvs(2, size=2000, random_state=rng) / rng.gamma(2.0, 0.5, size=2000)   # t_4 distances
    g = rng.random(2000)
    nu = fit_dof(g, d2, 2, current=10.0)
    grid = np.geomspace(DOF_MIN, 200, 2000)
    obj = [np.dot(g, stats.multivariate_t.logpdf(np.column_stack([np.sqrt(d2), np.zeros(2000)]), np.zeros(2),
                                                  np.eye(2), df=v)) for v in grid[::50]]
    best = grid[::50][int(np.argmax(obj))]
    assert nu == pytest.approx(best, rel=0.15)
    # the objective at the root is at least that of every grid point
    at_nu = np.dot(g, stats.multivariate_t.logpdf(np.column_stack([np.sqrt(d2), np.zeros(2000)]), np.zeros(2),
                                                  np.eye(2), df=nu))
    assert at_nu >= max(obj) - 1e-9


def test_sampling_matches_the_moments():
    rng = np.random.default_rng(7)
    part = _random_part(2, 2, 3, rng, nus=(8.0, 5.0))
    n = 400_000
    modes = np.repeat([0, 1], n // 2)
    X = np.tile([[0.3, -0.2, 1.0]], (n, 1))
    y = part.sample(modes, np.random.default_rng(8), regressors=X)
    for k in range(2):
        yk = y[modes == k]
        nu = part.dof_[k]
        np.testing.assert_allclose(yk.mean(axis=0), part.A_[k] @ X[0], atol=0.02)
        np.testing.assert_allclose(np.cov(yk.T), part.Sigma_[k] * nu / (nu - 2), rtol=0.04, atol=0.02)
        # the Mahalanobis distance / Dy of a t_nu sample is F(Dy, nu) distributed
        r = yk - part.A_[k] @ X[0]
        f = np.einsum("ti,ij,tj->t", r, np.linalg.inv(part.Sigma_[k]), r) / 2
        assert stats.kstest(f[:20_000], stats.f(2, nu).cdf).pvalue > 1e-3
    # the same generator state, the same samples
    np.testing.assert_array_equal(y, part.sample(modes, np.random.default_rng(8), regressors=X))
    with pytest.raises(ModelError, match="regressors"):
        part.sample(modes, rng)


def test_fixed_dof_stays_fixed_and_counts_no_parameter():
    rng = np.random.default_rng(9)
    y, X = _sampled(rng.normal(size=(2, 2, 3)), np.stack([np.eye(2)] * 2), np.array([3.0, 3.0]), 2000, rng,
                    rng.integers(2, size=2000))
    batch = _batch(y, X)
    fixed = StudentTResidualEmission(2, 2, 3, dof=6.5, fit_dof=False)
    fitted = StudentTResidualEmission(2, 2, 3, dof=6.5, tied_dof=False)
    labels = rng.integers(2, size=len(y))
    for p in (fixed, fitted):
        p.initialize(batch, labels)
        _em(p, batch, one_hot(labels, 2), 3)
    np.testing.assert_array_equal(fixed.dof_, [6.5, 6.5])
    assert not np.allclose(fitted.dof_, 6.5)
    gauss = ResidualGaussianEmission(2, 2, 3)
    assert fixed.n_parameters() == gauss.n_parameters()
    assert fitted.n_parameters() == gauss.n_parameters() + 2
    assert StudentTResidualEmission(2, 2, 3).n_parameters() == gauss.n_parameters() + 1   # one shared nu


def test_tied_dof_is_one_nu_fitted_to_every_mode():
    rng = np.random.default_rng(14)
    A = np.array([[[0.5, -1.0, 0.2]], [[-2.0, 0.3, 1.0]]])
    modes = rng.integers(2, size=16_000)
    y, X = _sampled(A, np.array([[[0.01]], [[0.25]]]), np.array([5.0, 5.0]), len(modes), rng, modes)
    batch = _batch(y, X)
    gamma = one_hot(modes, 2)
    part = StudentTResidualEmission(2, 1, 3, tied_dof=True)
    part.initialize(batch, modes)
    history = _em(part, batch, gamma, 40)
    assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    assert part.dof_[0] == part.dof_[1]
    assert part.dof_[0] == pytest.approx(5.0, rel=0.15)
    # the shared nu maximises the objective summed over the modes: no other nu does better
    d2 = part.mahalanobis(batch)
    best = fit_dof(gamma.ravel(), d2.ravel(), 1, 10.0)
    for nu in (0.8 * best, 1.25 * best):
        other = StudentTResidualEmission.from_dict({**part.to_dict(), "nu": [nu, nu]})
        assert np.sum(gamma * other.log_likelihoods(batch)) < np.sum(gamma * part.log_likelihoods(batch))


@pytest.mark.parametrize("dof", [0.5, 0.0, -3.0, DOF_MAX * 10, float("nan"), float("inf"), "5", True, None])
def test_invalid_dof_is_refused(dof):
    with pytest.raises(ModelError, match="dof"):
        StudentTResidualEmission(2, 2, 3, dof=dof)


@pytest.mark.parametrize("name", ["fit_dof", "tied_dof"])
def test_dof_switches_must_be_bools(name):
    with pytest.raises(ModelError, match=name):
        StudentTResidualEmission(2, 2, 3, **{name: "yes"})


def test_file_round_trip_and_pickle():
    rng = np.random.default_rng(10)
    part = _random_part(3, 2, 3, rng, covariance_type="full")
    X, y = rng.normal(size=(50, 3)), rng.normal(size=(50, 2))
    d = json.loads(json.dumps(part.to_dict()))
    back = StudentTResidualEmission.from_dict(d)
    assert back.to_dict() == part.to_dict()
    np.testing.assert_array_equal(back.log_likelihoods(_batch(y, X)), part.log_likelihoods(_batch(y, X)))
    clone = pickle.loads(pickle.dumps(part))
    np.testing.assert_array_equal(clone.log_likelihoods(_batch(y, X)), part.log_likelihoods(_batch(y, X)))
    assert clone.to_dict() == part.to_dict()


def _hostile(change):
    part = _random_part(2, 2, 3, np.random.default_rng(0), nus=(4.0, 4.0), dof=4.0, fit_dof=False)
    d = json.loads(json.dumps(part.to_dict()))
    change(d)
    return d


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(dof=0.2), r"parts\.emission\.dof: degrees of freedom must be in"),
    (lambda d: d.update(dof=1e300), r"parts\.emission\.dof"),
    (lambda d: d.update(dof="4"), r"parts\.emission\.dof: must be a number"),
    (lambda d: d.update(nu=[4.0, 0.5]), r"parts\.emission\.nu\[1\]: must be >= 1"),
    (lambda d: d.update(nu=[4.0, float("nan")]), r"parts\.emission\.nu\[1\]: must be finite"),
    (lambda d: d.update(nu=[4.0, 1e7]), r"parts\.emission\.nu: degrees of freedom must be <="),
    (lambda d: d.update(nu=[4.0]), r"parts\.emission\.nu: must have shape"),
    (lambda d: d.update(nu=[4.0, 5.0]), r"with fit_dof false every nu must equal dof"),
    (lambda d: d.update(fit_dof=1), r"parts\.emission\.fit_dof: must be true or false"),
    (lambda d: d.update(tied_dof=None), r"parts\.emission\.tied_dof: must be true or false"),
    (lambda d: d.update(fit_dof=True, tied_dof=True, nu=[4.0, 5.0]), r"with tied_dof true every mode has the same nu"),
    (lambda d: d.pop("nu"), r"missing field 'nu' in parts\.emission"),
    (lambda d: d.update(extra=1), r"parts\.emission\.extra: is not a field"),
    (lambda d: d.update(kind="residual-gaussian"), r"parts\.emission\.kind: must be 'student-t'"),
    (lambda d: d["Sigma"][0].__setitem__(0, [-1.0, 0.0]), r"parts\.emission\.Sigma\[0\]"),
])
def test_hostile_files_are_refused(change, message):
    from contacthmm.file_schema import Fields

    with pytest.raises(ModelFileError, match="^m.json: (field )?.*" + message):
        StudentTResidualEmission.from_dict(_hostile(change), Fields("m.json"), "parts.emission")
    # read on its own, the part names itself and the field
    with pytest.raises(ModelFileError, match="^student-t part: "):
        StudentTResidualEmission.from_dict(_hostile(change))


def test_parameters_changed_in_place_are_seen():
    rng = np.random.default_rng(13)
    part = _random_part(2, 2, 3, rng)
    X, y = rng.normal(size=(20, 3)), rng.normal(size=(20, 2))
    before = part.log_likelihoods(_batch(y, X))
    part.Sigma_[1] *= 2.0
    part.dof_[0] = 3.0
    part.A_[1, 0, 0] += 1.0
    fresh = StudentTResidualEmission.from_dict(json.loads(json.dumps(part.to_dict())))
    after = part.log_likelihoods(_batch(y, X))
    np.testing.assert_array_equal(after, fresh.log_likelihoods(_batch(y, X)))
    assert not np.any(after == before)


def test_template_is_built_with_its_hyper_parameters():
    from contacthmm.models.design import Design

    template = StudentTResidualEmission(dof=4.0, fit_dof=False, covariance_type="diag")
    assert template.n_modes is None and not hasattr(template, "A_")
    design = Design(("hand", "box"), ("desired",), ("desired",))
    part = StudentTResidualEmission.build(3, design, **{k: getattr(template, k) for k in template.hyper_parameters})
    assert (part.n_modes, part.n_targets, part.n_regressors) == (3, 2, design.n_regressors)
    assert part.covariance_type == "diag" and not part.fit_dof
    np.testing.assert_array_equal(part.dof_, [4.0] * 3)


def test_describe_names_the_dof_and_the_regressions():
    part = _random_part(2, 2, 3, np.random.default_rng(15), nus=(3.5, 12.0))
    lines = part.describe(["m", "a", "1"], target_names=["hand", "box"])
    assert lines[0] == "mode 0: Student-t, nu = 3.5" and lines[3] == "mode 1: Student-t, nu = 12"
    assert lines[1].startswith("  dhand = ") and "*m" in lines[1]
    assert "Student-t_nu_k(A_k x_t, Sigma_k), x_t = [m, a, 1]" in part.formula(["m", "a", "1"])
    assert "one nu fitted" in StudentTResidualEmission(2, 2, 3, tied_dof=True).formula()
