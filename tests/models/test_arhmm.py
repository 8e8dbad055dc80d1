"""The two ARHMMs: brute force, EM monotonicity, parameters and masses fitted back."""

import itertools
import warnings

import numpy as np
import pytest

from contacthmm.fitting.em import ConvergenceWarning
from contacthmm.model_files import load_model, save_model
from scipy.special import logsumexp

from tests.models._arhmm_truth import MASSES, massdep_model, massindep_model, sample_set
from contacthmm.engine import messages
from contacthmm.errors import ModelError
from contacthmm.inference.mass import estimate_mass
from contacthmm.models.switching import SwitchingModel


def _brute_force(model, traj):
    """Enumerate all mode paths of one trajectory through the model's own parts."""
    b = model.batch([traj])
    ini, tr, em = model.parts_
    log_pi = ini.log_initial(b)[0]
    log_b = em.log_likelihoods(b)
    T, K = log_b.shape
    log_A = tr.log_matrix(None, np.full(T, b.mass[0]))[0]
    paths = list(itertools.product(range(K), repeat=T))
    lp = np.array([log_pi[z[0]] + log_b[0, z[0]] + sum(log_A[z[t - 1], z[t]] + log_b[t, z[t]] for t in range(1, T))
                   for z in paths])
    ll = logsumexp(lp)
    w = np.exp(lp - ll)
    gamma = np.zeros((T, K))
    for z, wz in zip(paths, w):
        gamma[np.arange(T), z] += wz
    return ll, gamma, np.array(paths[int(np.argmax(lp))])


@pytest.mark.parametrize("make", [massindep_model, massdep_model])
def test_model_equals_enumeration(make):
    truth = make()
    trajs = sample_set(truth, 1, 5, seed=4)
    # a broader emission so that several paths matter
    truth.emission_.Sigma_[:] = np.diag([4e-5, 4e-5])
    for t in trajs:
        ll, gamma, best = _brute_force(truth, t)
        np.testing.assert_allclose(truth.log_likelihood([t])[0], ll, rtol=1e-10)
        np.testing.assert_allclose(truth.predict_proba([t])[0], gamma, atol=1e-10)
        np.testing.assert_array_equal(truth.decode([t])[0], best)


@pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")
@pytest.mark.filterwarnings("error:the EM objective decreased:contacthmm.fitting.em.ConvergenceWarning")
@pytest.mark.parametrize("name", ["arhmm-massindep", "arhmm-massdep"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_em_never_decreases(name, seed):
    data = sample_set(massindep_model(), 3, 30, seed=seed)
    m = SwitchingModel(name, 3, init="random", random_state=seed, max_iter=25, tol=0).fit(data)
    h = np.array(m.history_)
    assert len(h) > 5  # tol=0: runs until the objective stops changing at all
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[:-1])), np.diff(h)


def _accuracy_up_to_permutation(true_paths, est_paths, K):
    t = np.concatenate(true_paths)
    e = np.concatenate(est_paths)
    return max(np.mean(np.array(p)[e] == t) for p in itertools.permutations(range(K)))


def test_massindep_fitted_back():
    truth = massindep_model()
    train = sample_set(truth, 8, 40, seed=10)
    test = sample_set(truth, 6, 40, seed=11)
    m = SwitchingModel("arhmm-massindep", 3, init="kmeans", random_state=0).fit(train)
    true_paths = [t.meta["mode"][:-1].astype(int) for t in test]
    assert _accuracy_up_to_permutation(true_paths, m.decode(test), 3) > 0.97
    # the emission's mass coefficient of the sliding mode is recovered
    k_slide = int(np.argmax(m.emission_.A_[:, 1, 1] + m.emission_.A_[:, 1, 2]))  # box moves
    assert m.emission_.A_[k_slide, 1, 0] == pytest.approx(-0.004, abs=0.0015)
    est = estimate_mass(m, test, MASSES)
    # the mass only shows in the sliding speed: most estimates right, the RMSE well below chance
    assert np.mean(est.mass_map == est.mass_true) >= 0.6
    assert est.rmse < 0.35


def test_massdep_fitted_back_and_masses_estimated():
    truth = massdep_model()
    train = sample_set(truth, 25, 40, seed=20)
    test = sample_set(truth, 10, 40, seed=21)
    m = SwitchingModel("arhmm-massdep", 3, emission_inputs=("actions",), init="kmeans", random_state=0).fit(train)
    true_paths = [t.meta["mode"][:-1].astype(int) for t in test]
    assert _accuracy_up_to_permutation(true_paths, m.decode(test), 3) > 0.97
    est = estimate_mass(m, test, MASSES)
    # the loading duration is the only mass cue: the MAP beats chance (1/3) clearly
    assert np.mean(est.mass_map == est.mass_true) > 0.55
    np.testing.assert_allclose(m.transitions_.mass_settings_, MASSES)


def test_massdep_unknown_mass_is_a_clear_error():
    truth = massdep_model()
    t = sample_set(truth, 1, 10, seed=0)[0]
    with pytest.raises(ModelError, match="not a setting seen in training"):
        truth.log_likelihood([t], mass=0.75)


def test_restarts_keep_the_best_and_are_reproducible():
    data = sample_set(massindep_model(), 3, 30, seed=5)
    a = SwitchingModel("arhmm-massindep", 3, init="random", n_init=3, random_state=7, max_iter=20).fit(data)
    b = SwitchingModel("arhmm-massindep", 3, init="random", n_init=3, random_state=7, max_iter=20).fit(data)
    finals = [r.history[-1] for r in a.fit_reports_]
    assert a.history_[-1] == max(finals)
    assert a.log_likelihood_ == b.log_likelihood_
    np.testing.assert_array_equal(a.emission_.A_, b.emission_.A_)


def test_no_mass_in_emission_and_full_ar_regressors():
    data = sample_set(massindep_model(), 3, 20, seed=6)
    m = SwitchingModel("arhmm-massindep", 2, emission_inputs=("actions",), init="kmeans", random_state=0).fit(data)
    assert m.design_.regressor_names == ["action:desired", "1"]
    assert np.isfinite(m.score(data))
    m2 = SwitchingModel("arhmm-massindep", 2, emission_inputs=("mass", "actions", "state"), init="kmeans",
                        random_state=0).fit(data)
    assert m2.design_.regressor_names == ["mass", "action:desired", "state:hand", "state:box", "1"]
    # more regressors can only fit the training data better (nested models)
    assert m2.log_likelihood_ >= m.log_likelihood_ - 1e-6


@pytest.mark.parametrize("bad", [dict(n_modes=0), dict(n_modes=2.5), dict(model="arhmm"), dict(max_iter=-1),
                                 dict(features="box-hand")])
def test_bad_hyper_parameters(bad):
    kw = dict(model="arhmm-massindep", n_modes=2, init="kmeans")
    kw.update(bad)
    with pytest.raises(ModelError):
        SwitchingModel(**kw).fit(sample_set(massindep_model(), 1, 10, seed=0))


def test_max_iter_0_initialises_only_and_em_continues_from_there(tmp_path):
    """max_iter=0 keeps the initial parameters: its objective is their log-likelihood (plus the
    log-priors), and a warm start from it runs exactly the iterations of a cold fit."""
    data = sample_set(massindep_model(), 2, 30, seed=3)
    kw = dict(model="arhmm-massindep", n_modes=3, init="kmeans", random_state=5, tol=0)
    init = SwitchingModel(max_iter=0, **kw).fit(data)
    assert init.n_iter_ == 0 and len(init.history_) == 1 and not init.converged_
    save_model(init, tmp_path / "init.json")                       # and it is a valid model file
    assert load_model(tmp_path / "init.json").max_iter == 0
    prior = sum(p.log_prior() for p in init.parts_)
    assert init.history_[0] == pytest.approx(float(np.sum(init.log_likelihood(data))) + prior, rel=1e-12)
    with pytest.warns(ConvergenceWarning):
        cold = SwitchingModel(max_iter=4, **kw).fit(data)
    warm = SwitchingModel(max_iter=0, **kw).fit(data)
    warm.set_params(max_iter=4, warm_start=True)
    with pytest.warns(ConvergenceWarning):
        warm.fit(data)
    assert cold.history_[0] == pytest.approx(init.history_[0], rel=1e-12)  # EM starts where max_iter=0 stops
    np.testing.assert_allclose(warm.history_, cold.history_, rtol=1e-12)
    np.testing.assert_allclose(warm.parts_[2].A_, cold.parts_[2].A_, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("model", ["arhmm-massindep", "arhmm-massdep"])
def test_fitted_log_likelihood_comes_from_the_em_kernel_and_is_the_score(model, monkeypatch):
    """The fit's log_likelihood_ is one more pass of the kernel EM ran (a first fit compiles no
    scoring kernel), and it is the model's score of the training data."""
    truth = massindep_model() if model == "arhmm-massindep" else massdep_model()
    data = sample_set(truth, 3, 30, seed=11)

    def scoring(*args, **kwargs):
        raise AssertionError("the fit ran the scoring path")

    with monkeypatch.context() as m, warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)        # 5 iterations on purpose
        m.setattr(messages, "log_likelihood", scoring)
        fitted = SwitchingModel(model, 3, random_state=0, max_iter=5, tol=0.0).fit(data)
    assert fitted.log_likelihood_ == pytest.approx(float(np.sum(fitted.log_likelihood(data))), rel=1e-12)
