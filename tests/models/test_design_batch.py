"""``Design.batch`` builds its arrays on the concatenation of all trajectories; these tests pin
that it equals, bit for bit, the per-trajectory construction it replaces (y_t = s_t+1 - s_t,
x_t = [m, a_t, s_t, 1], phi_t at s_t), for every emission-input combination and with
features, and that the range check still names the first offending trajectory."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from contacthmm.data.csv_format import MAX_ABS_VALUE
from contacthmm.errors import DataError
from contacthmm.models.design import EMISSION_INPUTS, Design
from contacthmm.sim import PUSH_POSITIONS, push_dataset


@pytest.fixture(scope="module")
def data():
    return list(push_dataset(seed=0, positions=PUSH_POSITIONS[:3]))


def _reference(design, trajs, masses):
    """The per-trajectory construction: np.diff, hstack of the regressor columns, features at s_t."""
    ys, xs, fs = [], [], []
    for t, m in zip(trajs, masses):
        s = t.states[:-1]
        ys.append(np.diff(t.states, axis=0))
        cols = []
        if "mass" in design.emission_inputs:
            cols.append(np.full((t.n_steps, 1), m))
        if "actions" in design.emission_inputs:
            cols.append(t.actions)
        if "state" in design.emission_inputs:
            cols.append(s)
        xs.append(np.hstack(cols + [np.ones((t.n_steps, 1))]))
        if design.features is not None:
            cols = {n: s[:, i] for i, n in enumerate(design.state_names)}
            cols.update({n: t.commands[:-1, i] for i, n in enumerate(design.command_names)})
            fs.append(np.column_stack([sum(c * (np.full(t.n_steps, m) if n == "mass" else cols[n])
                                           for c, n in e.terms) for e in design.features.expressions]))
    return np.vstack(ys), np.vstack(xs), (np.vstack(fs) if fs else None)


INPUTS = [c for r in range(1, 4) for c in itertools.combinations(EMISSION_INPUTS, r)]


@pytest.mark.parametrize("inputs", INPUTS)
@pytest.mark.parametrize("features", [None, "box-hand, mass, 2*box - 0.5*hand"])
@pytest.mark.parametrize("mass", [None, 0.7])
def test_batch_equals_the_per_trajectory_construction(data, inputs, features, mass):
    t0 = data[0]
    names = list(t0.state_names) + list(t0.command_names)
    if features is not None and not {"box", "hand"} <= set(names):
        features = f"{names[0]}-{names[1]}, mass" if len(names) > 1 else "mass"
    design = Design.from_trajectories(data, inputs, features)
    b = design.batch(data, mass=mass)
    masses = [t.mass if mass is None else mass for t in data]
    y, x, f = _reference(design, data, masses)
    np.testing.assert_array_equal(b.targets, y)
    np.testing.assert_array_equal(b.regressors, x)
    if f is None:
        assert b.features is None
    else:
        np.testing.assert_array_equal(b.features, f)
    np.testing.assert_array_equal(b.lengths, [t.n_steps for t in data])
    np.testing.assert_array_equal(b.mass, masses)
    assert b.ids == [t.id for t in data]


def _with(traj, field, step, col, value):
    arr = getattr(traj, field).copy()
    arr[step, col] = value
    return traj.replace(**{field: arr})


@pytest.mark.parametrize("where", [0, 2, -1])
@pytest.mark.parametrize("field, prefix", [("states", "state"), ("actions", "action")])
def test_the_first_trajectory_out_of_range_is_named(data, where, field, prefix):
    design = Design.from_trajectories(data)
    bad = list(data)
    i = where % len(bad)
    step = getattr(bad[i], field).shape[0] - 1
    bad[i] = _with(bad[i], field, step, 0, -2e100)
    if i + 1 < len(bad):  # a later trajectory out of range is not the one reported
        bad[i + 1] = _with(bad[i + 1], field, 0, 0, 1e300)
    names = getattr(bad[i], field[:-1] + "_names")
    with pytest.raises(DataError) as info:
        design.batch(bad)
    assert str(info.value).startswith(f"trajectory {bad[i].id!r}, step {step}, column {prefix}:{names[0]}, is -2e+100")
    ok = list(data)
    ok[i] = _with(ok[i], field, step, 0, -MAX_ABS_VALUE)
    assert design.batch(ok).targets.shape[0] == sum(t.n_steps for t in data)


def test_out_of_range_is_reported_before_a_layout_mismatch(data):
    design = Design.from_trajectories(data)
    other = data[1].replace(state_names=tuple(n + "_x" for n in data[1].state_names))
    with pytest.raises(DataError, match="state names"):
        design.batch([data[0], other])
    with pytest.raises(DataError, match="outside the range"):
        design.batch([_with(data[0], "states", 1, 0, 1e200), other])
