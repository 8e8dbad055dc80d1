"""Trajectory / TrajectorySet validation and access."""

import numpy as np
import pytest

from contacthmm.data import Trajectory, TrajectorySet
from contacthmm.errors import DataError


def make(**changes):
    fields = dict(id="a", states=np.array([[0.0, 1.0], [0.1, 1.0], [0.2, 1.1]]), state_names=("hand", "box"),
                  actions=np.array([[0.1], [0.1]]), action_names=("desired",),
                  commands=np.array([[0.0], [0.1], [0.2]]), command_names=("desired",), mass=0.5,
                  meta={"height": "0.2"})
    fields.update(changes)
    return Trajectory(**fields)


def test_access():
    t = make()
    assert t.n_steps == 2 and len(t) == 3 and t.names == ("hand", "box", "desired")
    np.testing.assert_array_equal(t.value("box"), [1.0, 1.0, 1.1])
    np.testing.assert_array_equal(t.value("desired"), [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(t.action("desired"), [0.1, 0.1])
    assert t.meta_value("height") == "0.2" and list(t.meta["height"]) == ["0.2"] * 3
    with pytest.raises(DataError, match=r"no state or command named 'lid'; it has \['hand', 'box', 'desired'\]"):
        t.value("lid")
    with pytest.raises(DataError, match="no action named"):
        t.action("hand")


def test_arrays_are_private_float64_copies():
    states = np.array([[0, 1], [2, 3]], dtype=np.int32)
    t = make(states=states, actions=[[1.0]], commands=None, command_names=())
    assert t.states.dtype == np.float64 and t.states.flags.c_contiguous
    f = np.array([[0.0], [1.0]])
    t2 = make(states=f, state_names=("x",), actions=[[1.0]], commands=None, command_names=())
    f[0, 0] = 99.0
    assert t2.states[0, 0] == 0.0


@pytest.mark.parametrize("field,value", [
    ("states", [[0.0, np.nan], [0.1, 1.0], [0.2, 1.1]]),
    ("states", [[0.0, np.inf], [0.1, 1.0], [0.2, 1.1]]),
    ("actions", [[0.1], [-np.inf]]),
    ("commands", [[0.0], [np.nan], [0.2]]),
])
def test_non_finite_arrays(field, value):
    with pytest.raises(DataError, match=f"{field} has a non-finite value"):
        make(**{field: value})


@pytest.mark.parametrize("changes,phrase", [
    (dict(actions=[[0.1]]), "actions has 1 rows, expected 2"),
    (dict(commands=[[0.0], [0.1]]), "commands has 2 rows, expected 3"),
    (dict(states=[[0.0, 1.0]], actions=np.zeros((0, 1)), commands=[[0.0]]), "at least 2 samples"),
    (dict(states=np.zeros((3, 2, 1))), "2-D array"),
    (dict(states=[["a", "b"], ["c", "d"], ["e", "f"]]), "array of numbers"),
    (dict(state_names=("hand",)), "1 state names for 2 columns"),
])
def test_bad_shapes(changes, phrase):
    with pytest.raises(DataError, match=phrase):
        make(**changes)


def test_command_without_action():
    with pytest.raises(DataError, match="command 'goal' has no action of the same name"):
        make(command_names=("goal",))


@pytest.mark.parametrize("changes,phrase", [
    (dict(state_names=("hand", "desired")), "named both as state and as command"),
    (dict(state_names=("hand", "hand")), "duplicate state names"),
    (dict(state_names=("hand", "mass")), "'mass' cannot name a state or command"),
    (dict(state_names=("hand", "2box")), "not of the form"),
    (dict(meta={"bad-name": "1"}), "meta name 'bad-name'"),
    (dict(meta={"h": ["1", "2"]}), r"meta 'h' has shape \(2,\)"),
])
def test_name_clashes_and_bad_names(changes, phrase):
    with pytest.raises(DataError, match=phrase):
        make(**changes)


@pytest.mark.parametrize("tid", ["", "a,b"])
def test_bad_ids(tid):
    with pytest.raises(DataError, match="non-empty string without commas"):
        make(id=tid)


@pytest.mark.parametrize("mass", [-0.1, np.nan, np.inf])
def test_bad_mass(mass):
    with pytest.raises(DataError, match="finite non-negative"):
        make(mass=mass)


def test_equals_is_bitwise():
    t = make()
    assert t.equals(make()) and t.equals(t.replace())
    assert not t.equals(make(mass=None)) and not t.equals(make(meta={"height": "0.3"}))
    nudged = t.states.copy()
    nudged[2, 1] = np.nextafter(nudged[2, 1], 2.0)  # one ulp
    assert not t.equals(make(states=nudged))
    z = make(states=[[0.0, 1.0], [0.1, 1.0], [0.2, 1.1]])
    assert not z.equals(make(states=[[-0.0, 1.0], [0.1, 1.0], [0.2, 1.1]]))  # -0.0 is kept distinct


def test_set_layout_selection_and_masses():
    a, b, c = make(id="a", mass=0.5), make(id="b", mass=None, meta={"height": "0.3"}), make(id="c", mass=0.25)
    ts = TrajectorySet([a, b, c])
    assert ts.ids == ["a", "b", "c"] and ts["b"] is b and ts[1:].ids == ["b", "c"]
    np.testing.assert_array_equal(ts.masses, [0.5, np.nan, 0.25])
    assert ts.mass_settings() == [0.25, 0.5]
    assert ts.select(["c", "a"]).ids == ["c", "a"]
    assert ts.where(height=0.3).ids == ["b"] and ts.where(mass=0.25).ids == ["c"]
    assert ts.meta_names == ("height",)
    assert ts.equals(TrajectorySet([make(id="a"), make(id="b", mass=None, meta={"height": "0.3"}),
                                    make(id="c", mass=0.25)]))
    with pytest.raises(DataError, match="duplicate trajectory id"):
        TrajectorySet([a, a])
    with pytest.raises(DataError, match="one layout"):
        TrajectorySet([a, make(id="d", state_names=("hand", "lid"))])
    with pytest.raises(DataError, match="no trajectory with id"):
        ts.select(["zz"])
