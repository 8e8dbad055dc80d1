"""The Student-t residual emission inside the four switching models: EM, prediction sampling,
mass estimation and the online filters (which take their general path for it)."""

import numpy as np
import pytest

from contacthmm import OnlineMassEstimator, OnlineModeFilter
from contacthmm.inference.mass import estimate_mass
from contacthmm.inference.online import SwitchingFilter
from contacthmm.inference.prediction import predict, sample_trajectory
from contacthmm.models.design import Design
from contacthmm.models.registry import build_mode_parts, part_class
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


def _from_parts(name, trajs, **emission_kw):
    """A model of ``name`` with the Student-t emission, its parts initialised from the true modes,
    then fitted by EM from them (``warm_start=True``)."""
    design = Design.from_trajectories(trajs, features=FEATURES if name in STATE_BASED else None)
    batch = design.batch(trajs)
    initial, transitions = build_mode_parts(name, K, len(design.feature_names), {})
    emission = StudentTResidualEmission(K, design.n_targets, design.n_regressors, **emission_kw)
    labels = np.concatenate([t.meta["mode"][:-1] for t in trajs]).astype(np.int64)
    for p in (initial, transitions, emission):
        p.initialize(batch, labels)
    model = SwitchingModel.from_parts(name, design, initial, transitions, emission, warm_start=True, max_iter=15)
    return model.fit(trajs)


@pytest.fixture(scope="module")
def fitted(data):
    return {name: _from_parts(name, data) for name in MODELS}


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
def test_online_filters_take_the_general_path_and_equal_the_offline_engine(fitted, data, name):
    model = fitted[name]
    assert SwitchingFilter(model, [1.0]).compiled is False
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


def test_fixed_dof_stays_fixed_through_em(data):
    model = _from_parts("starhmm-ee", data, dof=4.0, fit_dof=False)
    np.testing.assert_array_equal(model.emission_.dof_, [4.0] * K)
    assert model.n_iter_ > 1

