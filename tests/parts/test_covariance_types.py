"""Covariance types full / diag / spherical / tied (hmmlearn's meanings), in both Gaussian emissions.

Each type's M-step against its closed form on weighted data; fits on data sampled from known
constrained parameters recover them; parameter counts; hmmlearn's compact shapes assigned and
read back; model files per type (and files without the field load as full); an unknown type is
a ValueError.
"""

import copy
import itertools

import numpy as np
import pytest

from contacthmm.errors import ModelError, ModelFileError
from contacthmm.lfd import GaussianHMM
from contacthmm.model_files import load_model, save_model
from contacthmm.models.switching import SwitchingModel
from contacthmm.parts.base import Batch
from contacthmm.parts.covariance import COVARIANCE_TYPES, covariance_model
from contacthmm.parts.emission_gaussian import GaussianEmission
from contacthmm.parts.emission_residual import ResidualGaussianEmission

from tests.models._arhmm_truth import massindep_model, sample_set

CONSTRAINED = ("diag", "spherical", "tied")


def _weighted_data(seed=0, T=400, D=3, K=3):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(T, D)) @ rng.normal(size=(D, D)) + rng.normal(size=D)
    W = rng.dirichlet(np.ones(K), size=T)
    return X, W


def _closed_form(X, W, covariance_type, reg):
    """The textbook estimates: per-state weighted mean and covariance, then the type's constraint."""
    K, D = W.shape[1], X.shape[1]
    nk = W.sum(0)
    mu = (W.T @ X) / nk[:, None]
    S = np.array([np.cov(X, rowvar=False, aweights=W[:, k], bias=True) for k in range(K)])
    if covariance_type == "diag":
        S = np.array([np.diag(np.diag(s)) for s in S])
    elif covariance_type == "spherical":
        S = np.array([np.trace(s) / D * np.eye(D) for s in S])
    elif covariance_type == "tied":
        S = np.broadcast_to(sum(nk[k] * S[k] for k in range(K)) / nk.sum(), (K, D, D))
    return mu, S + reg * np.eye(D)


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_gaussian_m_step_is_the_closed_form(covariance_type):
    X, W = _weighted_data()
    K, D = W.shape[1], X.shape[1]
    mu, S = _closed_form(X, W, covariance_type, 1e-3)
    part = GaussianEmission(K, D, reg_covar=1e-3, covariance_type=covariance_type)
    part.m_step(Batch(lengths=np.array([len(X)]), obs=X), type("Post", (), {"gamma": W})())
    np.testing.assert_allclose(part.means_, mu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(part.covariances_, S, rtol=1e-10, atol=1e-12)
    # the fused kernel's path, from the Gram statistics sum_t w [1, o][1, o]^T, gives the same
    Z = np.hstack([np.ones((len(X), 1)), X])
    G = np.einsum("tk,ti,tj->kij", W, Z, Z)
    gram = GaussianEmission(K, D, reg_covar=1e-3, covariance_type=covariance_type)
    gram.m_step(None, type("Stats", (), {"gram": G, "weight": W.sum(0)})())
    np.testing.assert_allclose(gram.covariances_, S, rtol=1e-9, atol=1e-12)
    # the covariances about fixed means (EM with fixed=("means",))
    part.means_ = mu + 0.5
    part.fit_covariances_about_means(X, W)
    mu_fixed = mu + 0.5
    S_about = np.array([(W[:, k, None] * (X - mu_fixed[k])).T @ (X - mu_fixed[k]) / W[:, k].sum()
                        for k in range(K)])
    # the constraint applied to the scatter about the given means
    want = covariance_model(covariance_type).constrain(S_about, W.sum(0)) + 1e-3 * np.eye(D)
    np.testing.assert_allclose(part.covariances_, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_residual_m_step_is_the_closed_form(covariance_type):
    rng = np.random.default_rng(1)
    T, Dy, R, K = 500, 2, 3, 3
    X = np.hstack([rng.normal(size=(T, R - 1)), np.ones((T, 1))])
    y = X @ rng.normal(size=(R, Dy)) + rng.normal(size=(T, Dy)) @ np.array([[1.0, 0.4], [0.0, 0.5]])
    W = rng.dirichlet(np.ones(K), size=T)
    ridge, floor_std = 1e-6, 0.6   # a floor above some of the residual variances: it must act
    part = ResidualGaussianEmission(K, Dy, R, ridge=ridge, covariance_floor_std=floor_std,
                                    covariance_type=covariance_type)
    part.m_step(Batch(lengths=np.array([T]), targets=y, regressors=X), type("Post", (), {"gamma": W})())
    nk = W.sum(0)
    S = np.empty((K, Dy, Dy))
    for k in range(K):
        w = W[:, k]
        A = np.linalg.solve((X * w[:, None]).T @ X + ridge * np.eye(R), (X * w[:, None]).T @ y).T
        np.testing.assert_allclose(part.A_[k], A, rtol=1e-9, atol=1e-12)
        r = y - X @ A.T
        S[k] = ((r * w[:, None]).T @ r + ridge * A @ A.T) / nk[k]
    if covariance_type == "diag":
        want = np.array([np.diag(np.maximum(np.diag(s), floor_std ** 2)) for s in S])
    elif covariance_type == "spherical":
        want = np.array([max(np.trace(s) / Dy, floor_std ** 2) * np.eye(Dy) for s in S])
    else:
        if covariance_type == "tied":
            S = np.broadcast_to(np.einsum("k,kij->ij", nk / nk.sum(), S), S.shape)
        want = []
        for s in S:   # the eigenvalues below the floor raised to it
            w, V = np.linalg.eigh(s)
            want.append(V @ np.diag(np.maximum(w, floor_std ** 2)) @ V.T)
        want = np.array(want)
    assert np.any(np.linalg.eigvalsh(S) < floor_std ** 2)   # the floor matters in this case
    np.testing.assert_allclose(part.Sigma_, want, rtol=1e-9, atol=1e-12)


def _match(true_means, means):
    """The permutation of the fitted states closest to the true ones (by their means)."""
    K = len(true_means)
    return min(itertools.permutations(range(K)), key=lambda p: np.abs(means[list(p)] - true_means).sum())


TRUE_COVARIANCES = {
    "diag": np.array([[0.5, 2.0, 1.0], [1.5, 0.3, 0.8]]),
    "spherical": np.array([0.4, 1.6]),
    "tied": np.array([[1.0, 0.6, -0.3], [0.6, 2.0, 0.4], [-0.3, 0.4, 0.8]]),
}


@pytest.mark.parametrize("covariance_type", CONSTRAINED)
@pytest.mark.parametrize("normalize", [True, False])
def test_gaussian_hmm_recovers_constrained_parameters(covariance_type, normalize):
    means = np.array([[0.0, 0.0, 0.0], [6.0, -5.0, 4.0]])
    truth = GaussianHMM.from_params([0.6, 0.4], [[0.9, 0.1], [0.15, 0.85]], means,
                                    TRUE_COVARIANCES[covariance_type], covariance_type=covariance_type)
    rng = np.random.RandomState(3)
    seqs = [truth.sample(300, random_state=rng)[0] for _ in range(10)]
    m = GaussianHMM(2, covariance_type=covariance_type, normalize=normalize, random_state=0).fit(seqs)
    p = list(_match(means, m.means_))
    np.testing.assert_allclose(m.means_[p], means, atol=0.15)
    np.testing.assert_allclose(m.transmat_[np.ix_(p, p)], truth.transmat_, atol=0.04)
    kind = covariance_model(covariance_type)
    assert kind.has_structure(m.covariances_, 1e-9)    # the structure holds in the data's units
    np.testing.assert_allclose(m.covariances_[p], truth.covariances_, rtol=0.12, atol=0.05)


@pytest.mark.parametrize("covariance_type", CONSTRAINED)
def test_switching_model_recovers_constrained_residual_covariances(covariance_type):
    truth = massindep_model()
    sigma = {"diag": np.array([np.diag([1e-6, 4e-6]), np.diag([3e-6, 1e-6]), np.diag([2e-6, 2e-6])]),
             "spherical": np.array([1e-6, 4e-6, 2e-6])[:, None, None] * np.eye(2),
             "tied": np.broadcast_to([[2e-6, 0.8e-6], [0.8e-6, 1e-6]], (3, 2, 2))}[covariance_type]
    truth.emission_.Sigma_ = np.array(sigma)
    train = sample_set(truth, 10, 40, seed=10)
    m = SwitchingModel("arhmm-massindep", 3, init="kmeans", covariance_type=covariance_type,
                       random_state=0).fit(train)
    # the modes matched by their mean state change at mass 1 (the constant action 0.01 and the
    # constant regressor are collinear: only A_k x is identified)
    x = np.array([1.0, 0.01, 1.0])
    true_mean, mean = truth.emission_.A_ @ x, m.emission_.A_ @ x
    p = list(_match(true_mean, mean))
    np.testing.assert_allclose(mean[p], true_mean, atol=3e-4)
    assert covariance_model(covariance_type).has_structure(m.emission_.Sigma_)
    np.testing.assert_allclose(m.emission_.Sigma_[p], sigma, rtol=0.25, atol=2e-7)


def test_parameter_counts_and_criteria():
    K, D = 3, 4
    means = np.zeros((K, D)) + np.arange(K)[:, None]
    want = {"full": K * D * (D + 1) // 2, "diag": K * D, "spherical": K, "tied": D * (D + 1) // 2}
    for t, n_cov in want.items():
        kind = covariance_model(t)
        assert kind.n_parameters(K, D) == n_cov
        cov = kind.to_full(kind.to_compact(np.broadcast_to(np.eye(D), (K, D, D))), K, D)
        m = GaussianHMM.from_params(np.full(K, 1 / K), np.full((K, K), 1 / K), means, cov, covariance_type=t)
        assert m.n_parameters() == (K - 1) + K * (K - 1) + K * D + n_cov
        X = m.sample(50, random_state=0)[0]
        assert m.bic(X) == pytest.approx(-2 * m.score(X) + m.n_parameters() * np.log(50))
        Dy, R = 2, 3
        e = ResidualGaussianEmission(K, Dy, R, covariance_type=t)
        assert e.n_parameters() == K * Dy * R + kind.n_parameters(K, Dy)
        assert GaussianEmission(K, D, covariance_type=t).n_parameters() == K * D + n_cov
    # a fixed covariance is not counted, whatever its type
    m = GaussianHMM(2, covariance_type="tied", fixed=("covariances",))
    assert m._count_parameters(2, 3, m._fixed_set()) == 1 + 2 + 6


COMPACT = {
    "full": np.array([[[2.0, 0.5], [0.5, 1.0]], [[1.0, -0.2], [-0.2, 3.0]]]),
    "diag": np.array([[2.0, 1.0], [0.5, 3.0]]),
    "spherical": np.array([2.0, 0.5]),
    "tied": np.array([[2.0, 0.5], [0.5, 1.0]]),
}


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_compact_assignment_round_trip(covariance_type):
    kind = covariance_model(covariance_type)
    c = COMPACT[covariance_type]
    m = GaussianHMM(2, covariance_type=covariance_type)
    m.means_ = [[0.0, 0.0], [3.0, 1.0]]
    m.covariances_ = c
    full = m.covariances_
    assert full.shape == (2, 2, 2)
    np.testing.assert_array_equal(kind.to_compact(full), c)
    if covariance_type == "diag":
        np.testing.assert_array_equal(full, [np.diag(r) for r in c])
    elif covariance_type == "spherical":
        np.testing.assert_array_equal(full, [v * np.eye(2) for v in c])
    elif covariance_type == "tied":
        np.testing.assert_array_equal(full, [c, c])
    # the full shape of the type is taken too; one off the type's structure is refused
    m.covariances_ = full
    np.testing.assert_array_equal(m.covariances_, full)
    if covariance_type != "full":
        with pytest.raises(ModelError, match="structure"):
            m.covariances_ = COMPACT["full"]
    with pytest.raises(ModelError, match="shape"):
        m.covariances_ = np.ones((3, 3, 3, 3))
    # and a fitted model: the assignment in the data's units is the parameter read back
    m.transmat_ = [[0.9, 0.1], [0.1, 0.9]]
    m.startprob_ = [0.5, 0.5]
    X = m.sample(200, random_state=1)[0]
    if covariance_type != "full":
        fitted = GaussianHMM(2, covariance_type=covariance_type, max_iter=2, random_state=0).fit(X)
        fitted.covariances_ = c
        np.testing.assert_allclose(kind.to_compact(fitted.covariances_), c, rtol=1e-12)


def test_spherical_compact_needs_the_dimension_first():
    m = GaussianHMM(2, covariance_type="spherical")
    with pytest.raises(ModelError, match="set means_ first"):
        m.covariances_ = [1.0, 2.0]


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_gaussian_hmm_file_round_trip(covariance_type, tmp_path):
    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(0, 1, (100, 2)), rng.normal(4, 0.5, (100, 2))])
    m = GaussianHMM(2, covariance_type=covariance_type, max_iter=5, random_state=0).fit(X)
    save_model(m, tmp_path / "m.json")
    back = load_model(tmp_path / "m.json")
    assert back.covariance_type == covariance_type
    np.testing.assert_array_equal(back.covariances_, m.covariances_)
    assert back.score(X) == m.score(X)
    assert back.n_parameters() == m.n_parameters()
    assert (f"{covariance_type} covariances" in back.describe()) == (covariance_type != "full")


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_switching_model_file_round_trip(covariance_type, tmp_path):
    data = sample_set(massindep_model(), 2, 20, seed=0)
    m = SwitchingModel("arhmm-massindep", 3, init="kmeans", covariance_type=covariance_type, max_iter=5,
                       random_state=0).fit(data)
    save_model(m, tmp_path / "m.json")
    back = load_model(tmp_path / "m.json")
    assert back.covariance_type == covariance_type == back.emission_.covariance_type
    np.testing.assert_array_equal(back.emission_.Sigma_, m.emission_.Sigma_)
    assert back.score(data) == m.score(data)
    assert (f"{covariance_type} Sigma_k" in back.describe()) == (covariance_type != "full")


def test_files_without_the_field_are_full_and_a_wrong_structure_is_refused():
    data = sample_set(massindep_model(), 2, 20, seed=0)
    m = SwitchingModel("arhmm-massindep", 3, init="kmeans", max_iter=3, random_state=0).fit(data)
    d = m.to_dict()
    old = copy.deepcopy(d)
    del old["hyper"]["covariance_type"], old["parts"]["emission"]["covariance_type"]
    back = SwitchingModel.from_dict(old)
    assert back.covariance_type == "full" and back.emission_.covariance_type == "full"
    np.testing.assert_array_equal(back.emission_.Sigma_, m.emission_.Sigma_)
    wrong = copy.deepcopy(d)
    wrong["hyper"]["covariance_type"] = wrong["parts"]["emission"]["covariance_type"] = "diag"
    with pytest.raises(ModelFileError, match="covariance_type 'diag'"):
        SwitchingModel.from_dict(wrong)
    clash = copy.deepcopy(d)
    clash["parts"]["emission"]["covariance_type"] = "tied"
    with pytest.raises(ModelFileError, match="parts.emission.covariance_type"):
        SwitchingModel.from_dict(clash)

    rng = np.random.default_rng(0)
    X = rng.normal(size=(100, 2))
    h = GaussianHMM(2, max_iter=2, random_state=0).fit(X).to_dict()
    v1 = copy.deepcopy(h)   # a version-1 file: written before covariance types, so full ones
    del v1["hyperparameters"]["covariance_type"], v1["emission"]["covariance_type"]
    v1["version"] = 1
    assert GaussianHMM.from_dict(v1).covariance_type == "full"
    del h["emission"]["covariance_type"]   # version 2 requires both fields
    with pytest.raises(ModelFileError, match="covariance_type"):
        GaussianHMM.from_dict(h)
    h["hyperparameters"]["covariance_type"] = h["emission"]["covariance_type"] = "spherical"
    with pytest.raises(ModelFileError, match="emission.covariances"):
        GaussianHMM.from_dict(h)
    h["hyperparameters"]["covariance_type"] = h["emission"]["covariance_type"] = "round"
    with pytest.raises(ModelFileError, match="covariance_type"):
        GaussianHMM.from_dict(h)


def test_unknown_type_is_a_value_error():
    X = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(ValueError, match="covariance_type must be one of full, diag, spherical, tied"):
        GaussianHMM(2, covariance_type="badcovariance_type").fit(X)
    with pytest.raises(ValueError, match="covariance_type"):
        SwitchingModel("arhmm-massindep", 2, covariance_type="block").fit(sample_set(massindep_model(), 1, 10, 0))
    for make in (lambda: GaussianEmission(2, 2, covariance_type="DIAG"),
                 lambda: ResidualGaussianEmission(2, 2, 3, covariance_type=None),
                 lambda: covariance_model("sphere")):
        with pytest.raises(ValueError):
            make()


def test_numpy_random_state_is_accepted():
    """scikit-learn's convention: a RandomState is drawn from (the same state, the same fit)."""
    X = np.random.default_rng(0).normal(size=(200, 2))
    a = GaussianHMM(2, n_init=2, max_iter=3, random_state=np.random.RandomState(7)).fit(X)
    b = GaussianHMM(2, n_init=2, max_iter=3, random_state=np.random.RandomState(7)).fit(X)
    np.testing.assert_array_equal(a.means_, b.means_)
    s1 = a.sample(20, random_state=np.random.RandomState(1))
    s2 = a.sample(20, random_state=np.random.RandomState(1))
    np.testing.assert_array_equal(s1[0], s2[0])
    rs = np.random.RandomState(1)
    assert not np.array_equal(a.sample(20, random_state=rs)[0], a.sample(20, random_state=rs)[0])  # it advances
    data = sample_set(massindep_model(), 1, 15, seed=0)
    m1, m2 = (SwitchingModel("arhmm-massindep", 2, init="random", max_iter=2, random_state=np.random.RandomState(3))
              .fit(data) for _ in range(2))
    np.testing.assert_array_equal(m1.emission_.A_, m2.emission_.A_)


@pytest.mark.parametrize("covariance_type", CONSTRAINED)
def test_policy_and_filter_run_on_every_type(covariance_type):
    """The compiled GMRa step and the engine's filter read the full matrices of any type."""
    means = np.array([[0.0, 0.0, 0.0], [6.0, -5.0, 4.0]])
    truth = GaussianHMM.from_params([0.6, 0.4], [[0.9, 0.1], [0.15, 0.85]], means,
                                    TRUE_COVARIANCES[covariance_type], covariance_type=covariance_type)
    X = truth.sample(300, random_state=0)[0]
    m = GaussianHMM(2, covariance_type=covariance_type, max_iter=10, random_state=0).fit(X)
    policy = m.policy([0, 2], [1])
    policy.reset()
    weights = []
    for s in X[:40, [0, 2]]:
        policy.step(s)
        weights.append(policy.weights_.copy())
    np.testing.assert_allclose(np.array(weights), m.filter_proba([X[:40]], dims=[0, 2])[0], atol=1e-12)


def test_predict_takes_a_numpy_random_state():
    from contacthmm.inference.prediction import predict

    data = sample_set(massindep_model(), 1, 15, seed=0)
    m = SwitchingModel("arhmm-massindep", 2, init="kmeans", max_iter=2, random_state=0).fit(data)
    a = predict(m, data[:2], 3, random_state=np.random.RandomState(5))
    b = predict(m, data[:2], 3, random_state=np.random.RandomState(5))
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.states, q.states)
