"""Pickle and deepcopy round trips: models, parts, online estimators, joblib workers.

JSON stays the file format; pickle must simply work for in-process tools (joblib, Dask,
multiprocessing), so a round trip must give back the same numbers, bit for bit.
"""

import copy
import importlib
import inspect
import pickle
import pkgutil
import warnings

import numpy as np
import pytest
from joblib import Parallel, delayed
from sklearn.exceptions import ConvergenceWarning

import contacthmm.parts
from contacthmm.data.feature_expressions import FeatureExpression, FeatureSet
from contacthmm.inference.mass import OnlineMassEstimator
from contacthmm.inference.mode_filter import OnlineModeFilter
from contacthmm.models.registry import MODEL_NAMES, part_kinds
from contacthmm.models.switching import SwitchingModel

ROUND_TRIPS = {"pickle": lambda x: pickle.loads(pickle.dumps(x)), "deepcopy": copy.deepcopy}


def _same_dict(a, b):
    """Equal nested to_dict() structures (floats compared exactly)."""
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same_dict(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same_dict(x, y)
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b)
    else:
        assert a == b


@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_feature_expressions_round_trip_equal_and_immutable(trip):
    e = FeatureExpression.parse("2*box -  hand + 0.5*mass")
    back = ROUND_TRIPS[trip](e)
    assert back == e and back.terms == e.terms and back.text == e.text
    with pytest.raises(AttributeError, match="immutable"):
        back.text = "x"
    fs = FeatureSet(["box - hand", "mass"])
    assert ROUND_TRIPS[trip](fs) == fs


@pytest.mark.parametrize("trip", ROUND_TRIPS)
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_switching_models_round_trip(switching_models, push_data, name, trip):
    m = switching_models[name]
    back = ROUND_TRIPS[trip](m)
    assert back is not m and back.get_params() == m.get_params()
    for a, b in zip(m.parts_, back.parts_):
        assert type(a) is type(b)
        _same_dict(a.to_dict(), b.to_dict())
    np.testing.assert_array_equal(back.log_likelihood(push_data), m.log_likelihood(push_data))
    for p, q in zip(back.filter_proba(push_data), m.filter_proba(push_data)):
        np.testing.assert_array_equal(p, q)
    assert back.log_likelihood_ == m.log_likelihood_


def _part_classes():
    """Every class in contacthmm.parts that a model is made of (it has to_dict / from_dict)."""
    out = set()
    for info in pkgutil.iter_modules(contacthmm.parts.__path__):
        mod = importlib.import_module(f"contacthmm.parts.{info.name}")
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ == mod.__name__ and hasattr(cls, "to_dict") and hasattr(cls, "from_dict"):
                out.add(cls)
    return out


@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_every_part_class_round_trips(switching_models, fitted_hmm, push_data, trip):
    seen = set()
    with warnings.catch_warnings():   # a short run: EM may stop at max_iter
        warnings.simplefilter("ignore", ConvergenceWarning)
        # the emissions that are no preset's own
        others = [SwitchingModel("arhmm-massindep", 3, emission=kind, max_iter=4, random_state=0).fit(push_data)
                  for kind in part_kinds("emission") if kind != "residual-gaussian"]
    for m in [*switching_models.values(), *others]:
        batch = m.batch(push_data)
        for part in m.parts_:
            back = ROUND_TRIPS[trip](part)
            seen.add(type(part))
            assert type(back) is type(part)
            _same_dict(back.to_dict(), part.to_dict())
            for method in ("log_initial", "log_likelihoods"):
                if hasattr(part, method):
                    np.testing.assert_array_equal(getattr(back, method)(batch), getattr(part, method)(batch))
    for part in fitted_hmm.parts_:
        seen.add(type(part))
        _same_dict(ROUND_TRIPS[trip](part).to_dict(), part.to_dict())
    assert _part_classes() <= seen, f"part classes never round-tripped: {_part_classes() - seen}"


@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_gaussian_hmm_round_trips(fitted_hmm, demos, trip):
    back = ROUND_TRIPS[trip](fitted_hmm)
    assert back.get_params() == fitted_hmm.get_params()
    for name in ("startprob_", "transmat_", "means_", "covariances_", "state_weights_"):
        np.testing.assert_array_equal(getattr(back, name), getattr(fitted_hmm, name))
    np.testing.assert_array_equal(back.log_likelihood(demos), fitted_hmm.log_likelihood(demos))
    np.testing.assert_array_equal(back.predict_proba(demos)[1], fitted_hmm.predict_proba(demos)[1])


@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_online_mass_estimator_round_trip_mid_stream(switching_models, push_data, trip):
    t = push_data[1]
    est = OnlineMassEstimator(switching_models["starhmm-ee"], [0.25, 0.5, 1.0, 2.0])
    est.reset(t.states[0], t.commands[0])
    for k in range(10):
        est.step(t.states[k + 1], t.actions[k])
    back = ROUND_TRIPS[trip](est)
    np.testing.assert_array_equal(back.posterior(), est.posterior())
    for k in range(10, t.n_steps):
        np.testing.assert_array_equal(back.step(t.states[k + 1], t.actions[k]), est.step(t.states[k + 1], t.actions[k]))
    assert back.estimate() == est.estimate() and back.n_steps_ == est.n_steps_ == t.n_steps


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_online_mode_filter_round_trip_mid_stream(switching_models, push_data, trip, compiled):
    t = push_data[1]
    mf = OnlineModeFilter(switching_models["starhmm-ee"], mass=t.mass, compiled=compiled)
    mf.reset(t.states[0], t.commands[0])
    for k in range(10):
        mf.step(t.states[k + 1], t.actions[k])
    back = ROUND_TRIPS[trip](mf)
    np.testing.assert_array_equal(back.log_mode_proba_, mf.log_mode_proba_)
    assert back.log_likelihood_ == mf.log_likelihood_ and back.n_steps_ == mf.n_steps_ == 10
    # the copy steps on its own (the original is stepped once per step too, after it)
    for k in range(10, t.n_steps):
        np.testing.assert_array_equal(back.step(t.states[k + 1], t.actions[k]), mf.step(t.states[k + 1], t.actions[k]))
    assert back.log_likelihood_ == mf.log_likelihood_ and back.n_steps_ == mf.n_steps_ == t.n_steps
    # and both equal the offline forward filter of the whole trajectory
    np.testing.assert_allclose(back.mode_proba_, switching_models["starhmm-ee"].filter_proba([t])[0][-1],
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("trip", ROUND_TRIPS)
def test_gmra_policy_round_trip_mid_stream(fitted_hmm, demos, trip):
    policy = fitted_hmm.policy(input_dims=[0, 1], output_dims=[2])
    S = demos[0][:, :2]
    policy.reset()
    for s in S[:20]:
        policy.step(s)
    back = ROUND_TRIPS[trip](policy)
    np.testing.assert_array_equal(back.weights_, policy.weights_)
    for s in S[20:]:
        np.testing.assert_array_equal(back.step(s), policy.step(s))


def _scores(model, trajectories):
    return model.log_likelihood(trajectories)


def test_joblib_parallel_over_a_fitted_starhmm_ee(switching_models, push_data):
    model = switching_models["starhmm-ee"]
    chunks = [push_data[:3], push_data[3:]]
    # loky pickles the model into two worker processes
    got = Parallel(n_jobs=2, backend="loky")(delayed(_scores)(model, c) for c in chunks)
    np.testing.assert_array_equal(np.concatenate(got), model.log_likelihood(push_data))
