"""The Student-t residual emission inside the four switching models: EM, prediction sampling,
mass estimation and the online filters (their step generated from the row)."""

import numpy as np
import pytest

from contacthmm import OnlineMassEstimator, OnlineModeFilter
from contacthmm.inference.mass import estimate_mass
from contacthmm.inference.online import SwitchingFilter
from contacthmm.inference.prediction import predict, sample_trajectory
from contacthmm.model_files import load_model, save_model
from contacthmm.models.registry import part_class
from contacthmm.models.switching import SwitchingModel
from contacthmm.names import STATE_BASED
from contacthmm.parts.emission_student_t import StudentTResidualEmission
from tests.models._synthetic import dataset

K = 3
FEATURES = "box-hand, desired-hand, mass"
MODELS = ["arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"]
MASSES = [0.5, 1.0, 1.5]

pytestmark = pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")


@pytest.fixture(scope="module")
def data():
    trajs = dataset(MASSES, 3, seed=31, n_steps=20)
    # a sensor spike of 3 cm on one sample of a few pushes: what the Student-t is for
    for t in trajs[::4]:
        t.states[10, 1] += 0.03
    return trajs


def _fit(name, trajs, emission="student-t"):
    return SwitchingModel(name, K, features=FEATURES if name in STATE_BASED else None, emission=emission,
                          max_iter=15, random_state=0).fit(trajs)


@pytest.fixture(scope="module")
def fitted(data):
    return {name: _fit(name, data) for name in MODELS}


def test_registered_as_student_t():
    assert part_class("emission", "student-t") is StudentTResidualEmission


@pytest.mark.parametrize("name", MODELS)
def test_em_is_monotone_and_fits_the_dof(fitted, name):
    model = fitted[name]
    assert isinstance(model.emission_, StudentTResidualEmission)
    h = np.array(model.history_)
    assert len(h) > 1
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h[1:]))
    assert not np.allclose(model.emission_.dof_, model.emission_.dof)
    assert np.isfinite(model.log_likelihood_)


@pytest.mark.parametrize("name", MODELS)
def test_online_filters_run_the_step_generated_from_the_row_and_equal_the_offline_engine(fitted, data, name):
    model = fitted[name]
    assert SwitchingFilter(model, [1.0]).compiled is True
    traj = data[4]
    mf = OnlineModeFilter(model, mass=traj.mass)
    mf.reset(traj.states[0], traj.commands[0])
    rows = np.array([mf.step(s, a) for s, a in zip(traj.states[1:], traj.actions)])
    np.testing.assert_allclose(rows, model.filter_proba([traj])[0], rtol=1e-9, atol=1e-12)
    assert mf.log_likelihood_ == pytest.approx(model.log_likelihood([traj])[0], rel=1e-11)
    off = estimate_mass(model, data[::4], MASSES)
    for s, t in enumerate(data[::4]):
        est = OnlineMassEstimator(model, MASSES)
        est.reset(t.states[0], t.commands[0])
        for k in range(t.n_steps):
            est.step(t.states[k + 1], t.actions[k])
        np.testing.assert_allclose(est.log_posterior(), off.log_posterior[s], rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("name", MODELS)
def test_prediction_samples_trajectories_together_and_alone_alike(fitted, data, name):
    model = fitted[name]
    trajs = data[:3]
    got = predict(model, trajs, 4, random_state=5)
    seeds = np.random.default_rng(5).integers(2**63 - 1, size=len(trajs))
    for t, s, p in zip(trajs, seeds, got):
        assert np.all(np.isfinite(p.states))
        np.testing.assert_array_equal(p.states, sample_trajectory(model, t, 4, rng=np.random.default_rng(s)).states)


def test_a_template_fixes_the_dof_and_is_not_changed(data):
    template = StudentTResidualEmission(dof=4.0, fit_dof=False)
    model = _fit("starhmm-ee", data, emission=template)
    np.testing.assert_array_equal(model.emission_.dof_, [4.0] * K)
    assert model.n_iter_ > 1
    assert model.get_params()["emission"] is template and not hasattr(template, "A_")


def test_warm_start_continues_from_the_fitted_part(data):
    model = _fit("arhmm-massindep", data)
    last = model.history_[-1]
    model.set_params(warm_start=True, max_iter=3).fit(data)
    # the continued EM starts where the first stopped (one M-step further) and never goes down
    assert model.history_[0] >= last - 1e-9 * abs(last)
    assert np.all(np.diff(model.history_) >= -1e-9 * abs(last))


@pytest.mark.parametrize("name", MODELS)
def test_model_file_round_trip(fitted, data, name, tmp_path):
    model = fitted[name]
    save_model(model, tmp_path / "m.json")
    loaded = load_model(tmp_path / "m.json")
    assert isinstance(loaded.emission_, StudentTResidualEmission)
    assert loaded.emission_.to_dict() == model.emission_.to_dict()
    np.testing.assert_array_equal(loaded.log_likelihood(data), model.log_likelihood(data))


def test_describe_prints_the_student_t_formula(fitted):
    text = fitted["starhmm-ee"].describe()
    assert "Student-t_nu_k(A_k x_t, Sigma_k)" in text and "mode 0: Student-t, nu = " in text


def test_a_fitted_model_pickles(fitted, data):
    import pickle

    model = fitted["starhmm-std"]
    back = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(back.log_likelihood(data), model.log_likelihood(data))
    np.testing.assert_array_equal(back.emission_.dof_, model.emission_.dof_)


def test_model_selection_takes_the_emission(data):
    from contacthmm import select_modes

    result = select_modes(data, "arhmm-massindep", modes=[2, 3], folds=2, emission="student-t", max_iter=5)
    assert result.chosen in (2, 3)
