"""The engine chooses its kernels by the rows the parts declare, never by their class."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

from contacthmm.engine import dispatch, em_stats, messages

SRC = pathlib.Path(__file__).resolve().parents[2] / "src" / "contacthmm"
PARTS = SRC / "parts"
MODEL_MATHS = {"log_likelihoods", "log_transitions", "log_initial"}


def _module_name(path: pathlib.Path) -> str:
    return ".".join(("contacthmm",) + path.relative_to(SRC).with_suffix("").parts)


def _part_classes() -> dict[str, str]:
    """{class name: module} of every concrete part class of ``contacthmm.parts`` (a class with a
    model's maths: log-likelihoods, log-transitions or log-initial probabilities)."""
    found = {}
    for path in PARTS.glob("*.py"):
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.ClassDef):
                methods = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
                if methods & MODEL_MATHS:
                    found[node.name] = _module_name(path)
    return found


def _imported(tree: ast.Module, module: str) -> dict[str, str]:
    """{local name: the module it was imported from} of a module's ``from ... import`` names."""
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            base = node.module
            if node.level:
                base = ".".join(module.split(".")[:-node.level] + [node.module])
            for alias in node.names:
                names[alias.asname or alias.name] = base
    return names


def _class_names(node) -> list[str]:
    """The class names an ``isinstance`` / ``type() is`` test names (Name, Attribute, tuples)."""
    if isinstance(node, ast.Tuple):
        return [n for elt in node.elts for n in _class_names(elt)]
    if isinstance(node, ast.Name):
        return [node.id]
    if isinstance(node, ast.Attribute):
        return [node.attr]
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]                  # type(x).__name__ == "SomePart"
    return []


def _is_type_call(node) -> bool:
    if isinstance(node, ast.Attribute):       # type(x).__name__
        node = node.value
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "type"


def class_tests(tree: ast.Module):
    """(line, class name) of every isinstance / issubclass / type() comparison in a module."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id in ("isinstance", "issubclass") and len(node.args) == 2:
            for name in _class_names(node.args[1]):
                yield node.lineno, name
        elif isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any(_is_type_call(s) for s in sides):
                for s in sides:
                    if not _is_type_call(s):
                        for name in _class_names(s):
                            yield node.lineno, name


def test_the_scan_finds_a_class_test():
    """The scan itself: it sees isinstance, tuples, attributes and type() comparisons."""
    tree = ast.parse("isinstance(p, (A, m.B))\nif type(p) is C: pass\nif type(p).__name__ == 'D': pass\n")
    assert sorted(name for _, name in class_tests(tree)) == ["A", "B", "C", "D"]


def test_no_class_test_on_a_concrete_part_outside_its_module_and_the_registry():
    parts = _part_classes()
    assert {"ResidualGaussianEmission", "GaussianEmission", "EntryExitTransitions", "StationaryTransitions",
            "SoftmaxTransitions", "CategoricalInitial"} <= set(parts)
    offences = []
    for path in SRC.rglob("*.py"):
        module = _module_name(path)
        if module == "contacthmm.models.registry":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        imported = _imported(tree, module)
        for line, name in class_tests(tree):
            if name not in parts or parts[name] == module:
                continue
            # a name imported from elsewhere is another class of the same name (the engine's
            # EntryExitTransitions description is not the part)
            source = imported.get(name)
            if source is not None and source != parts[name]:
                continue
            offences.append(f"{path.relative_to(SRC)}:{line}: {name}")
    assert offences == [], "class tests on concrete parts (dispatch on their rows instead): " + ", ".join(offences)


# -- the dispatch itself -------------------------------------------------------------------------
FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def pushes():
    from contacthmm.sim import push_dataset

    return push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.25, 0.45))


def _fitted(name, data):
    import warnings

    from contacthmm.models.switching import SwitchingModel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SwitchingModel(name, 3, features=FEATURES if name.startswith("starhmm") else None,
                              random_state=0, max_iter=3).fit(data)


@pytest.mark.parametrize("name, kind", [("arhmm-massindep", "dense"), ("arhmm-massdep", "dense"),
                                        ("starhmm-std", None), ("starhmm-ee", "entry-exit")])
def test_the_kind_follows_the_rows(pushes, name, kind):
    m = _fitted(name, pushes)
    batch = m.batch(pushes)
    assert dispatch.fused_kind(m.parts_, batch) == kind
    assert (dispatch.lane_layout(m.parts_, batch) is not None) == (kind == "dense")


class _Delegating:
    """A part without rows: every method of the wrapped part, but no ``row_parameters``."""

    def __init__(self, part):
        self._part = part

    def __getattr__(self, name):
        if name == "row_parameters":
            raise AttributeError(name)
        return getattr(self._part, name)


def _subclass_overriding(part, method):
    """An instance of a subclass of ``part``'s class that overrides ``method`` with the same maths."""
    cls = type(part)
    sub = type(f"My{cls.__name__}", (cls,), {method: lambda self, *a, **k: getattr(cls, method)(self, *a, **k)})
    obj = object.__new__(sub)
    obj.__dict__.update(part.__dict__)
    return obj


@pytest.mark.parametrize("name", ["arhmm-massindep", "starhmm-ee"])
def test_parts_without_rows_get_the_general_path_with_the_same_numbers(pushes, name):
    m = _fitted(name, pushes)
    batch = m.batch(pushes)
    initial, transitions, emission = m.parts_
    fused = dispatch.e_step(m.parts_, batch, "statistics", layout=dispatch.lane_layout(m.parts_, batch))
    assert isinstance(fused, (em_stats.EMStatistics, em_stats.EEStatistics))
    general = dispatch.e_step(m.parts_, batch, "posterior")
    np.testing.assert_allclose(fused.log_likelihood, general.log_likelihood, rtol=1e-10)
    for parts in [(initial, transitions, _Delegating(emission)), (initial, _Delegating(transitions), emission),
                  (initial, transitions, _subclass_overriding(emission, "log_likelihoods")),
                  (initial, _subclass_overriding(transitions, "log_transitions"), emission),
                  (initial, transitions, _subclass_overriding(emission, "m_step"))]:
        assert dispatch.fused_kind(parts, batch) is None
        assert dispatch.lane_layout(parts, batch) is None
        post = dispatch.e_step(parts, batch, "statistics")
        assert isinstance(post, messages.Posterior)
        np.testing.assert_allclose(post.log_likelihood, general.log_likelihood, rtol=1e-12)
        np.testing.assert_allclose(dispatch.e_step(parts, batch, "log_likelihood"), general.log_likelihood,
                                   rtol=1e-12)


def test_a_subclass_that_overrides_the_row_too_keeps_the_fused_path(pushes):
    m = _fitted("arhmm-massindep", pushes)
    initial, transitions, emission = m.parts_
    sub = _subclass_overriding(_subclass_overriding(emission, "log_likelihoods"), "row_parameters")
    assert dispatch.fused_kind((initial, transitions, sub), m.batch(pushes)) == "dense"


def test_an_unknown_want_is_refused(pushes):
    m = _fitted("arhmm-massindep", pushes)
    with pytest.raises(ValueError, match="want"):
        dispatch.e_step(m.parts_, m.batch(pushes), "everything")


def test_transition_descriptions_are_told_apart_by_their_structure():
    """A description of the same fields but another class runs the same kernels (duck typing)."""
    from dataclasses import dataclass

    rng = np.random.default_rng(0)
    K, lengths = 3, np.array([4, 6])
    log_pi = np.log(np.full((2, K), 1.0 / K))
    log_A = np.log(rng.dirichlet(np.ones(K), size=K))
    log_lik = rng.normal(size=(10, K))

    @dataclass(frozen=True)
    class MyDense:
        log_A: np.ndarray
        a_idx: np.ndarray
        xi_idx: np.ndarray | None = None
        n_slots: int | None = None
        structure = "dense"

    ours = messages.DenseTransitions.stationary(log_A, lengths)
    mine = MyDense(log_A[None], np.zeros(8, dtype=np.int64))
    np.testing.assert_array_equal(messages.smooth(log_pi, ours, log_lik, lengths).gamma,
                                  messages.smooth(log_pi, mine, log_lik, lengths).gamma)
