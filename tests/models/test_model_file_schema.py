"""Model files of both formats: every field validated; a corrupted file loads as what it says or is a ModelFileError.

The property test corrupts valid files of all four switching models and of a Gaussian HMM
field by field (wrong type, wrong shape, NaN/inf, negative and non-normalised probabilities,
non-positive-definite matrices, deleted and extra keys) and asserts that loading either
succeeds with the model the file describes (saving it again gives the same file) or raises
ModelFileError -- never another exception.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contacthmm.errors import ContactHMMError, ModelFileError
from contacthmm.file_schema import PROBABILITY_ATOL
from contacthmm.lfd import GaussianHMM
from contacthmm.model_files import HMM_FORMAT, SWITCHING_FORMAT, load_model, model_from_dict, model_to_dict, \
    save_model
from contacthmm.models.switching import SwitchingModel
from contacthmm.sim import PUSH_POSITIONS, push_dataset


@pytest.fixture(scope="module")
def files():
    """Valid model-file dicts: the four switching models (2 modes, tiny fits) and a Gaussian HMM."""
    data = list(push_dataset(seed=0, positions=PUSH_POSITIONS[:1]))
    out = {}
    for name in ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"):
        feats = "box-hand,mass" if name.startswith("starhmm") else None
        m = SwitchingModel(name, 2, features=feats, init="kmeans", max_iter=2, random_state=0).fit(data)
        out[name] = model_to_dict(m)
    rng = np.random.default_rng(0)
    demos = [np.cumsum(rng.normal(size=(30, 3)), axis=0) for _ in range(3)]
    out["gaussian-hmm"] = GaussianHMM(2, max_iter=3, random_state=1).fit(demos).to_dict()
    return out, data, demos


def paths(d, prefix=()):
    """Every (path, value) in a nested dict/list, containers included."""
    yield prefix, d
    if isinstance(d, dict):
        for k, v in d.items():
            yield from paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from paths(v, prefix + (i,))


def _parent(d, path):
    for k in path[:-1]:
        d = d[k]
    return d


#: Optional fields and what their absence means: a file that leaves one out says this value.
ABSENT_MEANS = {"covariance_type": "full"}


def _same(a, b) -> bool:
    if isinstance(a, dict):
        if isinstance(b, dict):
            b = {**{k: v for k, v in ABSENT_MEANS.items() if k in a and k not in b}, **b}
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-9,
                                                                                             abs_tol=1e-12)
    return a == b


REPLACEMENTS = st.one_of(
    st.sampled_from([None, True, "abc", [], {}, [[1.0]], float("nan"), float("inf"), -float("inf"), -1.0, 0.0,
                     1.5, -0.5, 1e300, 2, 10**400, [1.0, 2.0, 3.0]]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-3, max_value=3),
)


@pytest.fixture(scope="module")
def valid(files):
    return files[0]


def usable(model, files) -> bool:
    """The loaded model gives a finite log-likelihood of the data it was fitted on, or refuses the
    data with a clear error (a file whose design names other columns); never NaN or a crash."""
    _, data, demos = files
    try:
        return bool(np.isfinite(model.score(demos if isinstance(model, GaussianHMM) else data)))
    except ContactHMMError:
        return True


@st.composite
def corruption(draw, files):
    name = draw(st.sampled_from(sorted(files)))
    d = copy.deepcopy(files[name])
    spots = [p for p, _ in paths(d) if p]
    path = draw(st.sampled_from(spots))
    kind = draw(st.sampled_from(["replace", "delete", "extra", "scale", "negate", "transpose-asym"]))
    parent = _parent(d, path)
    key = path[-1]
    if kind == "replace":
        parent[key] = draw(REPLACEMENTS)
    elif kind == "delete":
        if isinstance(parent, dict):
            del parent[key]
        else:
            parent.pop(key)          # wrong shape
    elif kind == "extra":
        target = parent[key] if isinstance(parent[key], (dict, list)) else parent
        if isinstance(target, dict):
            target["extra_field"] = 1.0
        else:
            target.append(copy.deepcopy(target[-1]) if target else 1.0)
    elif kind in ("scale", "negate"):   # non-normalised or negative probabilities, non-PD matrices
        v = parent[key]
        f = draw(st.sampled_from([1.5, 0.0, 1e-3])) if kind == "scale" else -1.0
        parent[key] = _map_numbers(v, lambda x: x * f)
    else:                                 # one off-diagonal entry changed: asymmetric
        v = parent[key]
        if isinstance(v, list) and v and isinstance(v[0], list) and len(v) > 1 and len(v[0]) > 1:
            v[0][1] = (v[0][1] if isinstance(v[0][1], (int, float)) else 0.0) + 0.3
    return name, d


def _map_numbers(v, fn):
    if isinstance(v, list):
        return [_map_numbers(x, fn) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return fn(v)
    return v


def test_valid_files_round_trip(valid, files, tmp_path):
    for name, d in valid.items():
        model = model_from_dict(copy.deepcopy(d), name)
        assert _same(model_to_dict(model), d), name
        save_model(model, tmp_path / f"{name}.json")
        assert _same(json.loads((tmp_path / f"{name}.json").read_text()), d)
        assert usable(model, files)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_corrupted_files_load_as_they_say_or_raise_model_file_error(valid, files, data):
    name, d = data.draw(corruption(valid))
    try:
        model = model_from_dict(copy.deepcopy(d), "corrupted.json")
    except ModelFileError as exc:
        assert "corrupted.json" in str(exc)
        return
    assert _same(model_to_dict(model), d), f"{name}: loaded a model that is not what the file says"
    assert usable(model, files), f"{name}: loaded a model whose log-likelihood is not finite"


# ----------------------------------------------------------------- the cases seen in the issue
def _edit(files, name, fn):
    d = copy.deepcopy(files[name])
    fn(d)
    return d


@pytest.mark.parametrize("name, edit, phrase", [
    ("arhmm-massindep", lambda d: d["parts"]["emission"]["Sigma"][0][0].__setitem__(0, float("inf")),
     "field parts.emission.Sigma[0][0][0]: must be finite"),
    ("arhmm-massindep", lambda d: d["parts"]["transitions"]["T"][1].__setitem__(0, -0.2),
     "field parts.transitions.T[1][0]: is a probability and must be >= 0"),
    ("arhmm-massindep", lambda d: d["parts"]["initial"].update(pi=[0.0, 0.0]),
     "field parts.initial.pi: probabilities must sum to 1"),
    ("arhmm-massindep", lambda d: d["parts"]["transitions"]["T"].__setitem__(0, [0.75, 0.75]),
     "field parts.transitions.T[0]: probabilities must sum to 1 (within 1e-06), they sum to 1.5"),
    ("arhmm-massindep", lambda d: d["parts"]["emission"]["Sigma"][1][0].__setitem__(1, 1.0),
     "field parts.emission.Sigma[1]: a covariance must be symmetric"),
    ("arhmm-massindep", lambda d: d["parts"]["emission"].update(Sigma=[[[1.0, 2.0], [2.0, 1.0]]] * 2),
     "field parts.emission.Sigma[0]: a covariance must be positive definite"),
    ("arhmm-massdep", lambda d: d.update(model="starhmm-ee"),
     "field parts.initial.kind: a 'mass-dependent' initial part, but a starhmm-ee model has a "
     "'shared-initiation' initial part"),
    ("arhmm-massindep", lambda d: d.update(fit=None), "field fit: must be an object, got null"),
    ("arhmm-massindep", lambda d: d["fit"].update(n_iter="many"), "field fit.n_iter: must be an integer >= 0"),
    ("arhmm-massindep", lambda d: d["fit"].update(history="abc"), "field fit.history: must be a list"),
    ("arhmm-massindep", lambda d: d.update(design=[]), "field design: must be an object, got a list of 0"),
    ("arhmm-massindep", lambda d: d.update(hyper=[]), "field hyper: must be an object"),
    ("starhmm-ee", lambda d: d["design"].update(features=None), "field design.features: starhmm-ee needs"),
    ("starhmm-std", lambda d: d["parts"]["transitions"]["feature_scale"].__setitem__(0, 0.0),
     "field parts.transitions.feature_scale[0]: must be > 0"),
    ("arhmm-massindep", lambda d: d["parts"]["emission"].update(n_regressors=7),
     "field parts.emission.n_regressors: must be 3"),
    ("arhmm-massindep", lambda d: d.update(colour="blue"), "field colour: is not a field of this format"),
    ("gaussian-hmm", lambda d: d["emission"]["covariances"][0][2].__setitem__(0, 5.0),
     "field emission.covariances[0]: a covariance must be symmetric"),
    ("gaussian-hmm", lambda d: d.update(state_weights=[0.2, 0.2]), "field state_weights: probabilities must sum"),
    ("gaussian-hmm", lambda d: d["hyperparameters"].update(random_state=-1),
     "field hyperparameters.random_state: must be an integer from 0 to"),
    ("gaussian-hmm", lambda d: d["training"].update(converged="yes"), "field training.converged: must be true"),
])
def test_each_rule_names_file_field_and_rule(valid, name, edit, phrase):
    with pytest.raises(ModelFileError, match="^bad.json: ") as info:
        model_from_dict(_edit(valid, name, edit), "bad.json")
    assert phrase in str(info.value)


def test_probability_tolerance_is_the_stated_one(valid):
    ok = _edit(valid, "arhmm-massindep", lambda d: d["parts"]["initial"].update(pi=[0.5 + PROBABILITY_ATOL / 2, 0.5]))
    model_from_dict(ok)
    bad = _edit(valid, "arhmm-massindep", lambda d: d["parts"]["initial"].update(pi=[0.5 + 2 * PROBABILITY_ATOL, 0.5]))
    with pytest.raises(ModelFileError, match="sum to 1"):
        model_from_dict(bad)


def test_deep_nesting_and_non_finite_json_are_model_file_errors(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModelFileError, match="nested too deeply"):
        load_model(p)
    p.write_text('{"format": "contacthmm-switching-model", "a":' + "[" * 50 + "]" * 50 + "}")
    with pytest.raises(ModelFileError, match="nested deeper than"):
        load_model(p)
    p.write_text('{"format": "contacthmm-gaussian-hmm", "x": NaN}')
    with pytest.raises(ModelFileError, match="NaN is not allowed"):
        load_model(p)


def test_one_pair_dispatches_on_the_format(valid, tmp_path):
    for name, d in valid.items():
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps(d))
        model = load_model(p)
        assert isinstance(model, GaussianHMM if name == "gaussian-hmm" else SwitchingModel)
    with pytest.raises(ModelFileError, match="expected a switching model .* holds a Gaussian HMM"):
        load_model(tmp_path / "gaussian-hmm.json", expect=SWITCHING_FORMAT)
    with pytest.raises(ModelFileError, match="expected a Gaussian HMM .* holds a switching model"):
        load_model(tmp_path / "starhmm-ee.json", expect=HMM_FORMAT)
    # GaussianHMM.load is load_model with its format expected: it refuses a switching-model file too
    with pytest.raises(ModelFileError, match="expected a Gaussian HMM .* holds a switching model"):
        GaussianHMM.load(tmp_path / "starhmm-ee.json")


def test_lfd_model_file_does_not_import_the_model_class():
    import ast
    import inspect

    import contacthmm.lfd.model_file as mf

    tree = ast.parse(inspect.getsource(mf))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    # the format module takes the format string from the registry's module, never the class
    # (tests/test_import_graph.py checks that nothing closes a cycle)
    assert "contacthmm.lfd.hmm" not in imported and "contacthmm.model_files" in imported
