"""The online filters' compiled step generated from an emission's row function.

The Student-t emission (every model kind) and a Laplace residual defined in a test module run a
step built from their row (``inference.online.ONLINE_STEP_TEMPLATE``); after every sample it
equals the general step through the parts' contract and the offline engine.
"""

import warnings

import numpy as np
import pytest

from contacthmm import OnlineMassEstimator, OnlineModeFilter, SwitchingModel
from contacthmm.engine import generated
from contacthmm.fitting.em import ConvergenceWarning
from contacthmm.inference import online
from tests.engine.test_generated import LaplaceResidual
from tests.inference.test_online_filters import FEATURES, MODELS, data  # noqa: F401 (the data fixture)
from tests.models._arhmm_truth import massindep_model, sample_set


@pytest.fixture(scope="module")
def student_t(data):
    out = {}
    for name in MODELS:
        with warnings.catch_warnings():  # a few iterations on purpose: the filters are exact for any parameters
            warnings.simplefilter("ignore", ConvergenceWarning)
            out[name] = SwitchingModel(name, 3, features=FEATURES if name.startswith("starhmm") else None,
                                       emission="student-t", max_iter=3, random_state=0).fit(data)
    return out


def _run(filt, traj):
    filt.reset(traj.states[0], traj.commands[0])
    return np.array([np.array(filt.step(traj.states[k + 1], traj.actions[k])) for k in range(traj.n_steps)])


@pytest.mark.parametrize("name", MODELS)
def test_the_student_t_step_is_generated_from_its_row_and_equals_the_general_step(student_t, data, name):
    model = student_t[name]
    for traj in data[::5]:
        fast, slow = OnlineModeFilter(model, mass=traj.mass), OnlineModeFilter(model, mass=traj.mass, compiled=False)
        assert fast.filter_.compiled and not slow.filter_.compiled
        assert fast.filter_._step is generated.kernel(online._row_parameters(model.emission_, "log_likelihoods")
                                                      ["log_density"], 5, online.ONLINE_STEP_TEMPLATE)
        rows = _run(fast, traj)
        np.testing.assert_allclose(rows, _run(slow, traj), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(rows, model.filter_proba([traj])[0], rtol=1e-9, atol=1e-12)
        assert fast.log_likelihood_ == pytest.approx(slow.log_likelihood_, rel=1e-12)
        assert fast.log_likelihood_ == pytest.approx(model.log_likelihood([traj])[0], rel=1e-11)


def test_the_student_t_mass_estimator_runs_compiled(student_t, data):
    model = student_t["starhmm-ee"]
    cands = [0.5, 1.0, 1.5]
    for traj in data[::4]:
        fast, slow = OnlineMassEstimator(model, cands), OnlineMassEstimator(model, cands, compiled=False)
        np.testing.assert_allclose(_run(fast, traj), _run(slow, traj), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(fast.log_posterior(), slow.log_posterior(), rtol=1e-12, atol=1e-12)


class _Laplace(LaplaceResidual):
    kind = "test-online-laplace"
    hyper_parameters = ()
    needs_features = False


@pytest.fixture
def registered(monkeypatch):
    """The test's part in the registry (a model names its parts' kinds), for this test only."""
    from contacthmm.models import registry

    monkeypatch.setitem(registry._PARTS, ("emission", _Laplace.kind), _Laplace)


def _laplace_model():
    """The known ARHMM with its Gaussian emission replaced by a Laplace residual of the same
    regressions (scales of the order of the Gaussian's standard deviations)."""
    known = massindep_model()
    em = known.emission_
    scale = np.sqrt(np.diagonal(em.Sigma_, axis1=1, axis2=2)) * np.array([[1.0, 0.7], [0.8, 1.2], [1.1, 0.9]])
    return SwitchingModel.from_parts("arhmm-massindep", known.design_, known.initial_, known.transitions_,
                                     _Laplace(em.A_, scale)), known


def test_a_users_row_part_runs_the_generated_step(registered):
    model, known = _laplace_model()
    for traj in sample_set(known, 1, 12, seed=3, masses=[0.5, 1.0]):
        fast, slow = OnlineMassEstimator(model, [0.5, 1.0, 1.5]), OnlineMassEstimator(model, [0.5, 1.0, 1.5],
                                                                                       compiled=False)
        assert fast.filter_.compiled
        # the general step evaluates the part's own numpy log-likelihoods
        np.testing.assert_allclose(_run(fast, traj), _run(slow, traj), rtol=1e-12, atol=1e-15)
        mf = OnlineModeFilter(model, mass=traj.mass)
        np.testing.assert_allclose(_run(mf, traj), model.filter_proba([traj])[0], rtol=1e-9, atol=1e-12)
        assert mf.log_likelihood_ == pytest.approx(model.log_likelihood([traj])[0], rel=1e-11)


def test_the_generated_step_snapshots_the_parameters(registered):
    """As the Gaussian's compiled step: built from the parameters the model had then."""
    model, known = _laplace_model()
    traj = sample_set(known, 1, 8, seed=4, masses=[1.0])[0]
    before = _run(OnlineModeFilter(model, mass=1.0), traj)
    mf = OnlineModeFilter(model, mass=1.0)
    model.emission_.scale_ *= 2.0
    np.testing.assert_array_equal(_run(mf, traj), before)
    model.emission_.scale_ /= 2.0


def test_the_generated_step_module_is_written_once_and_then_imported(tmp_path, monkeypatch):
    monkeypatch.setenv(generated.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(generated, "_BUILT", {})
    row = LaplaceResidual(np.zeros((2, 1, 1)), np.ones((2, 1))).row_parameters()["log_density"]
    first = generated.kernel(row, 3, online.ONLINE_STEP_TEMPLATE)
    files = sorted((tmp_path / "cache" / "kernels").glob("contacthmm_kernel_*.py"))
    assert len(files) == 1 and "def online_step" in files[0].read_text(encoding="utf-8")
    stamp = files[0].stat().st_mtime_ns
    assert generated.kernel(row, 3, online.ONLINE_STEP_TEMPLATE) is first      # built once per process
    monkeypatch.setattr(generated, "_BUILT", {})
    again = generated.kernel(row, 3, online.ONLINE_STEP_TEMPLATE)               # a new build imports the file
    assert again.py_func.__module__ == first.py_func.__module__
    assert files[0].stat().st_mtime_ns == stamp
    assert sorted((tmp_path / "cache" / "kernels").glob("contacthmm_kernel_*.py")) == files
