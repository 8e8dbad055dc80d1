"""Transition-feature expressions: grammar, canonical form, errors, evaluation, mass override."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from contacthmm.data import FeatureExpression, FeatureSet, Trajectory, TrajectorySet
from contacthmm.errors import DataError

HAND = np.array([0.0, 0.01, 0.02, 0.03])
BOX = np.array([0.05, 0.05, 0.051, 0.06])
DESIRED = np.array([0.0, 0.02, 0.04, 0.06])


def traj(mass=0.3, tid="a"):
    return Trajectory(id=tid, states=np.column_stack([HAND, BOX]), state_names=("hand", "box"),
                      actions=np.column_stack([np.diff(DESIRED), np.ones(3)]), action_names=("desired", "push"),
                      commands=DESIRED[:, None], command_names=("desired",), mass=mass)


# ------------------------------------------------------------------------------ parsing
@pytest.mark.parametrize("text,terms,canonical", [
    ("box - hand", ((1.0, "box"), (-1.0, "hand")), "box - hand"),
    ("box-hand", ((1.0, "box"), (-1.0, "hand")), "box - hand"),
    ("desired - hand", ((1.0, "desired"), (-1.0, "hand")), "desired - hand"),
    ("mass", ((1.0, "mass"),), "mass"),
    ("2*box - hand", ((2.0, "box"), (-1.0, "hand")), "2*box - hand"),
    ("  0.5 *box +1e-2* hand ", ((0.5, "box"), (0.01, "hand")), "0.5*box + 0.01*hand"),
    ("-hand + box", ((-1.0, "hand"), (1.0, "box")), "-hand + box"),
    ("+box", ((1.0, "box"),), "box"),
    ("-2.5*mass", ((-2.5, "mass"),), "-2.5*mass"),
    (".5*x_1", ((0.5, "x_1"),), "0.5*x_1"),
    ("1E3*_a", ((1000.0, "_a"),), "1000*_a"),
    ("3*box - 2*hand + 4*box", ((7.0, "box"), (-2.0, "hand")), "7*box - 2*hand"),
    ("box + hand - box + box", ((1.0, "box"), (1.0, "hand")), "box + hand"),
    ("2*box - 2*box + hand", ((1.0, "hand"),), "hand"),
    ("1*box - 1*hand", ((1.0, "box"), (-1.0, "hand")), "box - hand"),
    ("1e20*x", ((1e20, "x"),), "1e+20*x"),
])
def test_valid_expressions(text, terms, canonical):
    e = FeatureExpression.parse(text)
    assert e.terms == terms and str(e) == canonical and e.text == text
    again = FeatureExpression.parse(str(e))
    assert again.terms == e.terms and str(again) == canonical


def test_names_and_mass():
    e = FeatureExpression.parse("2*box - mass + hand")
    assert e.names == ("box", "mass", "hand") and e.data_names == ("box", "hand") and e.uses_mass
    assert e.coefficient("mass") == -1.0 and e.coefficient("nothing") == 0.0
    assert not FeatureExpression.parse("box").uses_mass


def test_equality_ignores_term_order():
    assert FeatureExpression.parse("box - hand") == FeatureExpression.parse("-hand + box")
    assert hash(FeatureExpression.parse("box - hand")) == hash(FeatureExpression.parse("-hand+box"))
    assert FeatureExpression.parse("box - hand") != FeatureExpression.parse("box + hand")


def test_coefficient_arithmetic_is_float_addition():
    e = FeatureExpression.parse("0.1*a + 0.2*a")
    assert e.terms == ((0.1 + 0.2, "a"),)
    assert FeatureExpression.parse(str(e)).terms == e.terms  # canonical form is exact


coef = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False)


@given(st.lists(st.tuples(coef, st.sampled_from([-1.0, 1.0]), st.sampled_from(["box", "hand", "mass", "z"])),
                min_size=1, max_size=5))
def test_canonical_form_round_trips_exactly(terms):
    try:
        e = FeatureExpression([(s * c, n) for c, s, n in terms])
    except DataError:
        return  # all terms cancelled
    back = FeatureExpression.parse(str(e))
    assert back.terms == e.terms


@pytest.mark.parametrize("text,position,expected", [
    ("box - - hand", 6, "expected a name or a number"),
    ("", 0, "expected a name or a number"),
    ("   ", 3, "expected a name or a number"),
    ("box -", 5, "expected a name or a number"),
    ("--box", 1, "expected a name or a number"),
    ("box hand", 4, "expected '+', '-' or the end"),
    ("box*2", 3, "a coefficient goes before its name"),
    ("2 box", 2, "expected '*' after the number '2'"),
    ("3", 1, "bare numbers are not allowed"),
    ("box + 3", 7, "bare numbers are not allowed"),
    ("box - 0.5", 9, "constant term"),
    ("2*", 2, "expected a name after '*'"),
    ("2*3*box", 2, "expected a name after '*'"),
    ("2**box", 2, "expected a name after '*'"),
    ("(box)", 0, "unexpected character '('"),
    ("box / 2", 4, "unexpected character '/'"),
    ("box, hand", 3, "unexpected character ','"),
    ("__import__('os')", 10, "unexpected character '('"),
])
def test_syntax_errors(text, position, expected):
    with pytest.raises(DataError) as info:
        FeatureExpression.parse(text)
    msg = str(info.value)
    assert msg.startswith(f"feature {text!r}: ")
    assert f"at position {position}" in msg and expected in msg, msg


def test_spec_error_example():
    with pytest.raises(DataError, match=r"^feature 'box - - hand': expected a name or a number at position 6"):
        FeatureExpression.parse("box - - hand")


def test_other_parse_errors():
    with pytest.raises(DataError, match="identically zero"):
        FeatureExpression.parse("box - box")
    with pytest.raises(DataError, match="too large"):
        FeatureExpression.parse("1e999*box")
    with pytest.raises(DataError, match="a string"):
        FeatureExpression.parse(3)


# ------------------------------------------------------------------------------ evaluation
def test_evaluate_against_hand_computed():
    t = traj()
    np.testing.assert_array_equal(FeatureExpression.parse("box - hand").evaluate(t), BOX - HAND)
    np.testing.assert_array_equal(FeatureExpression.parse("desired - hand").evaluate(t), DESIRED - HAND)
    np.testing.assert_array_equal(FeatureExpression.parse("mass").evaluate(t), np.full(4, 0.3))
    np.testing.assert_allclose(FeatureExpression.parse("2*box - 0.5*hand + mass").evaluate(t),
                               2 * BOX - 0.5 * HAND + 0.3, rtol=0, atol=1e-15)
    assert FeatureExpression.parse("box").evaluate(t).shape == (4,)


def test_mass_override_and_missing_mass():
    t = traj(mass=None)
    e = FeatureExpression.parse("box - hand + 2*mass")
    np.testing.assert_allclose(e.evaluate(t, mass=0.5), BOX - HAND + 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(e.evaluate(traj(0.1), mass=0.5), BOX - HAND + 1.0, rtol=0, atol=1e-15)
    with pytest.raises(DataError, match="uses the mass, but trajectory 'a' has none.*mass="):
        e.evaluate(t)
    with pytest.raises(DataError, match="not a finite number"):
        e.evaluate(t, mass=float("nan"))
    np.testing.assert_array_equal(FeatureExpression.parse("box").evaluate(t), BOX)  # mass not needed


def test_unknown_name_lists_the_available_names():
    with pytest.raises(DataError) as info:
        FeatureExpression.parse("bx - hand").evaluate(traj())
    msg = str(info.value)
    assert "unknown name 'bx'" in msg and "['hand', 'box', 'desired']" in msg
    with pytest.raises(DataError, match="'push' is an action"):
        FeatureExpression.parse("push").evaluate(traj())


# ------------------------------------------------------------------------------ sets
def test_feature_set_parse_and_evaluate():
    fs = FeatureSet.parse("box-hand, desired - hand, mass")
    assert fs.names == ("box - hand", "desired - hand", "mass") and fs.uses_mass and len(fs) == 3
    assert fs.n_features == 3 and str(fs) == "box - hand, desired - hand, mass"
    assert FeatureSet.parse(["box-hand", "desired - hand", "mass"]) == fs
    phi = fs.evaluate(traj())
    assert phi.shape == (4, 3)
    np.testing.assert_array_equal(phi, np.column_stack([BOX - HAND, DESIRED - HAND, np.full(4, 0.3)]))
    np.testing.assert_array_equal(fs.evaluate(traj(None), mass=2.0)[:, 2], np.full(4, 2.0))
    assert not FeatureSet.parse("box - hand").uses_mass


def test_empty_feature_set():
    fs = FeatureSet.parse("")
    assert len(fs) == 0 and fs.names == () and not fs.uses_mass
    assert fs.evaluate(traj()).shape == (4, 0)
    assert FeatureSet.parse([]) == fs


def test_feature_set_errors():
    with pytest.raises(DataError, match="item 2 of the comma-separated list is empty"):
        FeatureSet.parse("box - hand, , mass")
    with pytest.raises(DataError, match="listed twice"):
        FeatureSet.parse("box - hand, -hand + box")
    with pytest.raises(DataError, match=r"feature 'desired - - hand': expected a name or a number at position 10"):
        FeatureSet.parse("box - hand,  desired - - hand")


def test_validate():
    ts = TrajectorySet([traj(0.1, "a"), traj(None, "b")])
    fs = FeatureSet.parse("box - hand, mass")
    assert fs.validate(ts) is fs and fs.validate(ts[0]) is fs and fs.validate(list(ts)) is fs
    with pytest.raises(DataError, match="trajectory 'b' has none"):
        fs.validate(ts, require_mass=True)
    fs.validate(ts[:1], require_mass=True)
    with pytest.raises(DataError, match=r"unknown name 'lid'.*\['hand', 'box', 'desired'\]"):
        FeatureSet.parse("lid - hand").validate(ts)


def test_affine_in_mass():
    fs = FeatureSet.parse("box - hand, 2*mass - hand, mass")
    offset, slope = fs.evaluate_affine(traj(None))
    np.testing.assert_array_equal(slope, [0.0, 2.0, 1.0])
    for m in (0.0, 0.25, 3.0):
        np.testing.assert_allclose(offset + m * slope, fs.evaluate(traj(None), mass=m), rtol=0, atol=1e-14)


def test_json_round_trip():
    fs = FeatureSet.parse("box-hand, 0.1*desired + 0.2*desired, mass")
    text = json.dumps(fs.to_json())
    assert json.loads(text) == ["box - hand", "0.30000000000000004*desired", "mass"]
    back = FeatureSet.from_json(json.loads(text))
    assert back == fs and back.names == fs.names
    for bad in ("box - hand", [1, 2], {"a": 1}):
        with pytest.raises(DataError, match="list of strings"):
            FeatureSet.from_json(bad)
