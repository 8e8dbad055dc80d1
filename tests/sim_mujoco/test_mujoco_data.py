"""MuJoCo data sets: the analytic sets' layout, seeding, parallel runs, the disk cache, the CLI."""

import sys

import mujoco
import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv
from contacthmm.errors import DataError
from contacthmm.sim import PUSH_POSITIONS, PushNoise, lift_dataset as analytic_lift, push_dataset as analytic_push
from contacthmm.sim.mujoco import (
    CACHE_ENV, MujocoMissingError, lift_dataset, push_dataset, require_mujoco, simulate_lift, simulate_push,
)
from contacthmm.sim.mujoco.cache import cache_path

SMALL_PUSH = dict(masses=(0.1, 1.1), positions=(0.05, 0.15), n_steps=40)


def _same(a, b):
    assert a.ids == b.ids
    for x, y in zip(a, b):
        assert x.equals(y), x.id


def test_same_seed_same_arrays_whatever_the_number_of_processes():
    serial = push_dataset(3, jobs=1, cache=False, **SMALL_PUSH)
    _same(serial, push_dataset(3, jobs=2, cache=False, **SMALL_PUSH))
    other = push_dataset(4, jobs=1, cache=False, **SMALL_PUSH)
    assert not np.array_equal(serial[0].states, other[0].states)
    np.testing.assert_array_equal(simulate_lift(0.5, 0.035, rng=7).states, simulate_lift(0.5, 0.035, rng=7).states)


def test_same_layout_as_the_analytic_sets():
    mj = push_dataset(0, jobs=1, cache=False, **SMALL_PUSH)
    an = analytic_push(0, masses=SMALL_PUSH["masses"], positions=SMALL_PUSH["positions"], n_steps=40)
    assert mj.ids == an.ids and mj.state_names == an.state_names and mj.command_names == an.command_names
    assert set(an.meta_names) - {"mode"} <= set(mj.meta_names)
    for x, y in zip(mj, an):
        np.testing.assert_array_equal(x.commands, y.commands)
        np.testing.assert_array_equal(x.actions, y.actions)
        assert x.mass == y.mass and x.meta_value("box_start") == y.meta_value("box_start")
        assert x.meta_value("engine") == "mujoco" and x.meta_value("mujoco") == mujoco.__version__
        assert set(x.meta["mode"]) <= {"approach", "load", "slide"}
    lifts = lift_dataset(0, mass10=True, heights=(0.06,), repetitions=1, jobs=1, cache=False)
    base = analytic_lift(0, mass10=True, heights=(0.06,), repetitions=1)
    assert lifts.ids == base.ids and len(lifts) == 10
    assert [t.meta_value("mass10") for t in lifts] == [t.meta_value("mass10") for t in base]


def test_noise_is_drawn_as_documented():
    exact = simulate_push(0.6, 0.05, n_steps=10, noise=None)
    noisy = simulate_push(0.6, 0.05, n_steps=10, noise=PushNoise.none().with_overrides(hand_sd=0.001), rng=1)
    z = np.random.default_rng(1)
    z.standard_normal(2 + 10)  # placement, friction, executions
    np.testing.assert_allclose(noisy.value("hand") - exact.value("hand"), 0.001 * z.standard_normal(11))
    with pytest.raises(DataError, match="friction_table_sd"):
        simulate_push(0.6, 0.05, n_steps=5, noise=PushNoise())
    with pytest.raises(DataError, match="cache must be"):
        push_dataset(0, cache=3, **SMALL_PUSH)
    with pytest.raises(DataError, match="jobs must be"):
        push_dataset(0, jobs=0, cache=False, **SMALL_PUSH)


def test_cache_is_keyed_by_parameters_and_reused(tmp_path, monkeypatch):
    first = push_dataset(1, jobs=1, cache=tmp_path, **SMALL_PUSH)
    files = sorted((tmp_path / "mujoco").iterdir())
    assert len(files) == 1
    # a second call loads the file instead of simulating (MuJoCo is not even needed)
    import contacthmm.sim.mujoco.datasets as ds

    monkeypatch.setattr(ds, "simulate_push", lambda **kw: pytest.fail("simulated again"))
    _same(first, push_dataset(1, jobs=1, cache=tmp_path, **SMALL_PUSH))
    monkeypatch.undo()
    push_dataset(1, jobs=1, cache=tmp_path, mu=0.3, **SMALL_PUSH)
    assert len(list((tmp_path / "mujoco").iterdir())) == 2
    # the key holds the MuJoCo version
    a = cache_path("push", {"seed": 1, "mujoco": "3.2.0"}, tmp_path)
    assert a != cache_path("push", {"seed": 1, "mujoco": "3.3.0"}, tmp_path)
    # a damaged file is simulated again and replaced
    files[0].write_bytes(b"not a zip")
    _same(first, push_dataset(1, jobs=1, cache=tmp_path, **SMALL_PUSH))
    # the environment variable names the default folder
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "env"))
    lift_dataset(0, masses=(0.2,), heights=(0.0,), repetitions=1, n_steps=5, jobs=1)
    assert len(list((tmp_path / "env" / "mujoco").iterdir())) == 1


def test_cli_simulate_mujoco_writes_the_protocol(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    out = tmp_path / "push.csv"
    assert main(["simulate", "push", "--engine", "mujoco", "--n-per-mass", "1", "--seed", "2", "--out", str(out)]) == 0
    data = read_csv(out)
    assert len(data) == 5 and all(len(t) == 121 for t in data)
    _same(data, push_dataset(2, positions=PUSH_POSITIONS[:1]))
    out = tmp_path / "lift.csv"
    assert main(["simulate", "lift", "--engine", "mujoco", "--repetitions", "1", "--noiseless", "--out", str(out)]) == 0
    lifts = read_csv(out)
    assert len(lifts) == 20 and all(len(t) == 31 for t in lifts)
    assert all(t.meta["mode"][0] == "load" and t.meta["mode"][-1] == "lift" for t in lifts)


def test_without_mujoco_one_line_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now fails
    with pytest.raises(MujocoMissingError, match=r"pip install 'contacthmm\[mujoco\]'"):
        require_mujoco()
    out = tmp_path / "push.csv"
    assert main(["simulate", "push", "--engine", "mujoco", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("contacthmm simulate: error:") and "pip install" in err
    assert not out.exists()
    assert main(["replicate", "lift", "--quick", "--engine", "mujoco", "--out", str(tmp_path / "rep"), "--quiet"]) == 2
    assert "pip install" in capsys.readouterr().err and not (tmp_path / "rep").exists()
