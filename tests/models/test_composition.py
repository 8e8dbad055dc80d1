"""SwitchingModel composes registered parts: by kind name or by template instance; the four
presets are exactly their explicit compositions; a template given to the constructor is never
changed; what cannot work is a ModelError naming what to do."""

from __future__ import annotations

import copy
import json
import pickle
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

from contacthmm.errors import ModelError, ModelFileError
from contacthmm.model_files import load_model, save_model
from contacthmm.models import registry
from contacthmm.models.registry import PRESETS, part_class, part_kinds, register_part
from contacthmm.models.switching import SwitchingModel
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.transitions_softmax import SoftmaxTransitions
from contacthmm.sim import PUSH_POSITIONS, push_dataset
from tests.models.test_model_file_schema import _same, corruption

FEATURES = "box-hand, mass"


@pytest.fixture(scope="module")
def data():
    return list(push_dataset(seed=0, positions=PUSH_POSITIONS[:1]))


@pytest.fixture
def clean_registry():
    """The registry as it was before the test (a test's own parts do not leak into others)."""
    saved = dict(registry._PARTS)
    yield
    registry._PARTS.clear()
    registry._PARTS.update(saved)


def _fit(data, model, **kw):
    feats = FEATURES if model.startswith("starhmm") or kw.pop("with_features", False) else None
    kw.setdefault("features", feats)
    with warnings.catch_warnings():  # a short run: EM may stop at max_iter
        warnings.simplefilter("ignore", ConvergenceWarning)
        return SwitchingModel(model, 2, init="kmeans", max_iter=3, random_state=4, **kw).fit(data)


def _parameters(model):
    return [p.to_dict() for p in model.parts_], model.history_


@pytest.mark.parametrize("name", list(PRESETS))
def test_a_preset_is_its_explicit_composition_bit_for_bit(data, name):
    preset = _fit(data, name)
    kinds = PRESETS[name]
    by_name = _fit(data, name, **kinds)
    template = {"emission": ResidualGaussianEmission(),
                "transitions": part_class("transitions", kinds["transitions"])()}
    by_instance = _fit(data, name, **template)
    assert _parameters(by_name) == _parameters(preset)
    assert _parameters(by_instance) == _parameters(preset)
    assert [p.kind for p in preset.parts_] == [kinds[r] for r in registry.ROLES]


def test_composition_by_name_builds_the_named_parts(data):
    m = _fit(data, "arhmm-massindep", initial="softmax", transitions="softmax", with_features=True,
             transition_l2=0.5)
    assert [p.kind for p in m.parts_] == ["softmax", "softmax", "residual-gaussian"]
    assert isinstance(m.transitions_, SoftmaxTransitions) and m.transitions_.n_features == 2
    assert m.initial_.l2 == 0.5 and m.transitions_.l2 == 0.5  # routed as each part's own name
    text = m.describe()
    assert "parts: initial 'softmax', transitions 'softmax', emission 'residual-gaussian'" in text
    assert "replaced" in text
    # the same model as the preset of these parts, fitted from the same seed
    std = _fit(data, "starhmm-std", transition_l2=0.5)
    assert _parameters(m) == _parameters(std)


def test_model_hyper_parameters_reach_the_parts_that_take_them(data):
    m = _fit(data, "arhmm-massdep", pseudo_count=0.25, ridge=1e-3, covariance_floor_std=1e-4,
             covariance_type="diag")
    assert m.initial_.pseudo_count == 0.25 and m.transitions_.pseudo_count == 0.25
    e = m.emission_
    assert (e.ridge, e.covariance_floor_std, e.covariance_type) == (1e-3, 1e-4, "diag")


def test_a_template_instance_is_never_changed_and_get_params_returns_it(data):
    template = ResidualGaussianEmission(covariance_type="diag", ridge=1e-4)
    before = pickle.dumps(template)
    m = _fit(data, "starhmm-ee", emission=template)
    assert m.get_params()["emission"] is template
    assert pickle.dumps(template) == before
    assert m.emission_ is not template and m.emission_.covariance_type == "diag" and m.emission_.ridge == 1e-4
    # a fitted (sized) part as the template: its parameters stay as they were
    sized = m.emission_
    saved = sized.to_dict()
    again = _fit(data, "arhmm-massindep", emission=sized)
    assert again.get_params()["emission"] is sized and sized.to_dict() == saved
    assert again.emission_ is not sized and again.emission_.to_dict() != saved
    assert again.emission_.covariance_type == "diag"


def test_clone_copies_the_template_and_fits_the_same(data):
    template = ResidualGaussianEmission(covariance_type="spherical")
    m = SwitchingModel("arhmm-massindep", 2, emission=template, init="kmeans", max_iter=3, random_state=1)
    c = clone(m)
    assert c.get_params()["emission"] is not template
    assert vars(c.get_params()["emission"]) == vars(template)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m.fit(data)
        c.fit(data)
    assert _parameters(c) == _parameters(m)


@pytest.mark.parametrize("kw, phrase", [
    ({"emission": "student-x"}, "unknown emission part kind 'student-x'; registered emission kinds: "),
    ({"transitions": "markov"}, "unknown transitions part kind 'markov'; registered transitions kinds: stationary"),
    ({"emission": ResidualGaussianEmission}, "emission must be None, a registered kind"),
    ({"transition_l2": 1.0}, "transition_l2=1.0 is a hyper-parameter of the initial and transitions parts"),
    ({"emission": ResidualGaussianEmission(), "ridge": 0.1}, "carries its own ridge"),
    ({"transitions": "entry-exit"}, "switches modes on the observed state: give transition features"),
    ({"features": FEATURES}, "arhmm-massindep does not use transition features"),
    ({"initial": "shared-initiation", "features": FEATURES}, "the model's transition part is 'stationary'"),
])
def test_what_cannot_work_is_one_model_error_line(data, kw, phrase):
    with pytest.raises(ModelError) as info:
        SwitchingModel("arhmm-massindep", 2, max_iter=1, **kw).fit(data)
    assert phrase in str(info.value) and "\n" not in str(info.value)


def test_the_unknown_kind_message_lists_every_registered_kind():
    with pytest.raises(ModelError) as info:
        part_class("initial", "nope")
    assert str(info.value).startswith(f"unknown initial part kind 'nope'; registered initial kinds: "
                                      f"{', '.join(part_kinds('initial'))} ")


class _Doubled(ResidualGaussianEmission):
    """A user's emission: the residual Gaussian with twice the ridge (enough to tell it apart)."""

    kind = "doubled-ridge-test"

    @classmethod
    def build(cls, n_modes, design, **hyper):
        part = super().build(n_modes, design, **hyper)
        part.ridge *= 2
        return part


def test_a_user_part_is_registered_and_used(data, clean_registry):
    with pytest.raises(ModelError, match="is not registered for the emission role: register it first"):
        SwitchingModel("arhmm-massindep", 2, emission=_Doubled(), max_iter=1).fit(data)
    register_part("emission", _Doubled.kind, _Doubled)
    assert _Doubled.kind in part_kinds("emission")
    m = _fit(data, "arhmm-massindep", emission=_Doubled.kind, ridge=1e-3)
    assert type(m.emission_) is _Doubled and m.emission_.ridge == 2e-3


def test_register_part_refuses_what_cannot_be_a_part(clean_registry):
    class WrongKind(ResidualGaussianEmission):
        kind = "something-else"

    with pytest.raises(ModelError, match="is registered as 'other'"):
        register_part("emission", "other", WrongKind)
    with pytest.raises(ModelError, match="unknown part role 'emissions'"):
        register_part("emissions", "something-else", WrongKind)
    with pytest.raises(ModelError, match="it has no hyper_parameters, needs_features, build, from_dict, to_dict"):
        register_part("emission", "bare", type("Bare", (), {"kind": "bare"}))

    class Taker(ResidualGaussianEmission):  # another class under a built-in kind
        kind = "residual-gaussian"

    with pytest.raises(ModelError, match="already registered to contacthmm.parts.emission_residual"):
        register_part("emission", "residual-gaussian", Taker)
    # the same class again (a script run twice) is fine
    register_part("emission", "residual-gaussian", ResidualGaussianEmission)


def test_from_parts_records_parts_other_than_the_preset(data):
    std = _fit(data, "starhmm-std")
    m = SwitchingModel.from_parts("arhmm-massindep", std.design_, *copy.deepcopy(std.parts_))
    assert (m.initial, m.transitions, m.emission) == ("softmax", "softmax", None)
    np.testing.assert_allclose(m.score(data), std.score(data), rtol=1e-12)


# ----------------------------------------------------------------------------- model files
def test_a_preset_file_records_no_part_choices(data):
    d = _fit(data, "starhmm-ee").to_dict()
    assert not {"initial", "transitions", "emission"} & set(d["hyper"])
    assert [d["parts"][r]["kind"] for r in registry.ROLES] == [PRESETS["starhmm-ee"][r] for r in registry.ROLES]


def test_a_composed_model_round_trips_through_its_file(data, tmp_path):
    template = ResidualGaussianEmission(covariance_type="diag", ridge=1e-4)
    m = _fit(data, "arhmm-massindep", initial="softmax", transitions="softmax", emission=template,
             with_features=True)
    save_model(m, tmp_path / "m.json")
    d = json.loads((tmp_path / "m.json").read_text())
    assert d["hyper"]["initial"] == d["hyper"]["transitions"] == "softmax"
    assert d["hyper"]["emission"] == {"kind": "residual-gaussian", "ridge": 1e-4, "covariance_floor_std": 1e-5,
                                      "covariance_type": "diag"}
    back = load_model(tmp_path / "m.json")
    assert (back.initial, back.transitions) == ("softmax", "softmax")
    assert type(back.emission) is ResidualGaussianEmission and vars(back.emission) == vars(template)
    assert back.to_dict() == m.to_dict() and back.describe() == m.describe()
    np.testing.assert_array_equal(back.log_likelihood(data), m.log_likelihood(data))
    # the loaded model's parameters rebuild the same model from scratch
    again = clone(back).set_params(random_state=4)  # (a file keeps no seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        again.fit(data)
    assert _parameters(again) == _parameters(m)


@pytest.mark.parametrize("edit, phrase", [
    (lambda d: d["hyper"]["emission"].update(ridge=0.5),
     "field hyper.emission.ridge: must equal the emission part's ridge (0.0001), got 0.5"),
    (lambda d: d["hyper"].update(transitions="entry-exit"),
     "field parts.transitions.kind: a 'softmax' transitions part, but hyper.transitions says a 'entry-exit'"),
    (lambda d: d["hyper"].update(initial="nope"), "field hyper.initial: unknown initial part kind 'nope'"),
    (lambda d: d["hyper"]["emission"].update(colour=1), "field hyper.emission.colour: is not a field"),
    (lambda d: d["hyper"].pop("initial"),
     "field parts.initial.kind: a 'softmax' initial part, but a arhmm-massindep model has a 'categorical'"),
    (lambda d: d["design"].update(features=None),
     "field design.features: arhmm-massindep needs transition features (its initial 'softmax', transitions "
     "'softmax' part)"),
])
def test_a_composed_file_is_checked_across_parts(data, edit, phrase):
    m = _fit(data, "arhmm-massindep", initial="softmax", transitions="softmax",
             emission=ResidualGaussianEmission(ridge=1e-4), with_features=True)
    d = m.to_dict()
    edit(d)
    with pytest.raises(ModelFileError) as info:
        SwitchingModel.from_dict(d, "bad.json")
    assert str(info.value).startswith("bad.json: ") and phrase in str(info.value)


def test_a_user_part_is_saved_and_loaded_and_unregistered_it_is_refused(data, clean_registry, tmp_path):
    register_part("emission", _Doubled.kind, _Doubled)
    m = _fit(data, "arhmm-massindep", emission=_Doubled.kind)
    path = tmp_path / "m.json"
    save_model(m, path)
    assert json.loads(path.read_text())["parts"]["emission"]["kind"] == _Doubled.kind
    back = load_model(path)
    assert type(back.emission_) is _Doubled and back.emission == _Doubled.kind
    np.testing.assert_array_equal(back.log_likelihood(data), m.log_likelihood(data))
    del registry._PARTS[("emission", _Doubled.kind)]  # a session that did not register it
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"model file {path}: field hyper.emission: ")
    assert f"unknown emission part kind {_Doubled.kind!r}; registered emission kinds: residual-gaussian" in message


def test_the_model_repr_shows_a_template_s_hyper_parameters():
    m = SwitchingModel("starhmm-ee", 3, emission=ResidualGaussianEmission(covariance_type="diag"))
    assert "emission=ResidualGaussianEmission(ridge=1e-06, covariance_floor_std=1e-05, covariance_type='diag')" \
        in repr(m)


def test_a_file_with_a_hyper_parameter_no_part_takes_loads_as_it_says(data):
    """Written before such were refused (a STARHMM's pseudo_count was ignored): the file loads
    as it says, and fitting afresh refuses the value."""
    d = _fit(data, "starhmm-ee").to_dict()
    d["hyper"]["pseudo_count"] = 0.1
    back = SwitchingModel.from_dict(d)
    assert back.pseudo_count == 0.1 and back.to_dict() == d
    with pytest.raises(ModelError, match="pseudo_count=0.1 is a hyper-parameter of the initial and transitions"):
        clone(back).fit(data)


def test_a_composed_model_runs_online_and_in_mass_estimation_and_prediction(data):
    """A softmax first mode with entry-exit transitions (no preset's pair): the online filter
    equals the offline one, and mass estimation and prediction take it as any model."""
    from contacthmm import OnlineModeFilter
    from contacthmm.inference.mass import estimate_mass
    from contacthmm.inference.prediction import predict
    from contacthmm.sim import PUSH_MASSES

    m = _fit(data, "arhmm-massindep", initial="softmax", transitions="entry-exit", with_features=True)
    push = data[2]
    f = OnlineModeFilter(m, mass=push.mass)
    f.reset(push.states[0], push.commands[0])
    rows = np.array([f.step(s, a) for s, a in zip(push.states[1:], push.actions)])
    np.testing.assert_allclose(rows, m.filter_proba([push])[0], rtol=1e-9, atol=1e-12)
    est = estimate_mass(m, data[:2], PUSH_MASSES)
    assert np.all(np.isin(est.mass_map, PUSH_MASSES))
    (pred,) = predict(m, [push], 2, random_state=0)
    assert np.all(np.isfinite(pred.states))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(draw=st.data())
def test_a_corrupted_composed_file_loads_as_it_says_or_is_a_model_file_error(composed_file, draw):
    name, d = draw.draw(corruption({"composed": composed_file}))
    try:
        model = SwitchingModel.from_dict(copy.deepcopy(d), "corrupted.json")
    except ModelFileError as exc:
        assert "corrupted.json" in str(exc)
        return
    assert _same(model.to_dict(), d), "loaded a model that is not what the file says"


@pytest.fixture(scope="module")
def composed_file(data):
    return _fit(data, "arhmm-massdep", initial="softmax", transitions="softmax", with_features=True,
                emission=ResidualGaussianEmission(covariance_type="diag", ridge=1e-4)).to_dict()
