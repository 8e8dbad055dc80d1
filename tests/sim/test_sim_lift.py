"""Lifting simulator: closed forms of the noiseless physics, the paper's settings, determinism."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.sim import (
    GRAVITY, LIFT_HEIGHTS, LIFT_MASSES, LiftNoise, lift_dataset, liftoff_offset, noiseless_liftoff_step,
    simulate_lift,
)


def test_paper_settings():
    data = lift_dataset(0)
    assert len(data) == 60
    np.testing.assert_allclose(LIFT_MASSES, [0.114 + 0.206 * i for i in range(5)])
    assert LIFT_MASSES[-1] == pytest.approx(0.938)
    assert LIFT_HEIGHTS == (0.0, 0.035, 0.06, 0.095)
    assert data.mass_settings() == pytest.approx(list(LIFT_MASSES))
    for h in LIFT_HEIGHTS:
        for m in LIFT_MASSES:
            sub = data.where(height=h, mass=m)
            assert sorted(t.meta_value("repetition") for t in sub) == ["0", "1", "2"]
    for t in data:
        assert len(t) == 31 and t.state_names == ("hand",) and t.command_names == ("desired",)
        np.testing.assert_array_equal(t.action("desired"), 0.01)
        d = t.value("desired")
        assert d[0] == 0.0 and d[-1] == pytest.approx(0.30)
        assert t.meta_value("mass10") == "0"
    # ordered by height, mass, repetition
    keys = [(float(t.meta_value("height")), t.mass, int(t.meta_value("repetition"))) for t in data]
    assert keys == sorted(keys)


def test_mass10():
    base, ext = lift_dataset(0), lift_dataset(0, mass10=True)
    assert len(ext) == 80
    extra = ext.where(mass10=1)
    assert len(extra) == 20
    for h in LIFT_HEIGHTS:
        np.testing.assert_allclose(sorted(extra.where(height=h).masses), np.array(LIFT_MASSES) + 0.103)
    assert len(ext.mass_settings()) == 10
    # the base trajectories are the same with or without the extension
    for t in base:
        np.testing.assert_array_equal(t.states, ext[t.id].states)


@pytest.mark.parametrize("m", LIFT_MASSES + (0.5,))
@pytest.mark.parametrize("h", LIFT_HEIGHTS)
def test_noiseless_liftoff(m, h):
    t = simulate_lift(m, h, noise=None)
    hand, des, mode = t.value("hand"), t.value("desired"), t.meta["mode"]
    w = liftoff_offset(m)
    assert w == pytest.approx(m * GRAVITY / 80.0)
    first = int(np.flatnonzero(mode == "lift")[0])
    assert first == noiseless_liftoff_step(m, h)
    # lift-off at m g / k above the support: the desired at the last resting sample is below
    # h + m g / k, one step later above it
    assert des[first] - h <= w < des[first + 1] - h
    np.testing.assert_array_equal(mode, ["load"] * first + ["lift"] * (len(t) - first))
    np.testing.assert_array_equal(hand[: first + 1], h)  # resting on the support
    np.testing.assert_allclose(des[first + 1:] - hand[first + 1:], w, atol=1e-12)  # hanging on the spring


def test_noisy_lift_keeps_the_switch_in_the_features():
    data = lift_dataset(1)
    for t in data:
        off = t.value("desired") - t.value("hand")
        lifting = t.meta["mode"] == "lift"
        # while hanging, desired - hand is m g / k up to mm noise
        assert np.abs(off[1:][lifting[:-1]] - liftoff_offset(t.mass)).max() < 0.01
        # while resting, the hand stays at the nominal support height up to mm noise
        first = int(np.flatnonzero(lifting)[0])
        h = float(t.meta_value("height"))
        assert np.abs(t.value("hand")[: first + 1] - h).max() < 0.006


def test_deterministic_per_seed():
    a, b, c = lift_dataset(3), lift_dataset(3), lift_dataset(4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)
    assert not np.array_equal(a[0].states, c[0].states)


def test_overrides_and_errors():
    quiet = lift_dataset(0, noise=LiftNoise.none())
    np.testing.assert_array_equal(quiet[0].value("hand")[:1], 0.0)
    with pytest.raises(TypeError, match="hand_sd"):
        lift_dataset(0, hand_noise=0.1)
    with pytest.raises(DataError, match="height"):
        simulate_lift(0.5, -0.1)
    with pytest.raises(DataError, match="gain"):
        simulate_lift(0.5, 0.0, gain=0.0)
