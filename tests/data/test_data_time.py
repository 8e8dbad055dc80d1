"""The optional ``time`` column (seconds): Trajectory.times, CSV and .npz, set operations."""

from pathlib import Path

import numpy as np
import pytest

from contacthmm.data import Trajectory, TrajectorySet, load_npz, read_csv, save_npz, write_csv
from contacthmm.data.csv_format import CSVError, read_dataframe
from contacthmm.errors import DataError

FIXTURES = Path(__file__).parent / "fixtures"
HEADER = "trajectory,step,time,mass,state:x,action:x\n"


def traj(tid="a", n1=4, times=None, t0=0.0, dt=0.1):
    return Trajectory(id=tid, states=np.arange(n1, dtype=float)[:, None], state_names=("x",),
                      actions=np.ones((n1 - 1, 1)), action_names=("x",),
                      times=t0 + dt * np.arange(n1) if times is None else times)


def test_trajectory_times_are_checked():
    t = traj()
    assert t.times.dtype == np.float64 and t.times.tolist() == [0.0, 0.1, 0.2, 0.30000000000000004]
    with pytest.raises(DataError, match=r"shape \(3,\), expected \(4,\)"):
        traj(times=[0.0, 1.0, 2.0])
    with pytest.raises(DataError, match="strictly increasing"):
        traj(times=[0.0, 1.0, 1.0, 2.0])
    with pytest.raises(DataError, match="not finite"):
        traj(times=[0.0, np.nan, 2.0, 3.0])
    untimed = Trajectory(id="u", states=[[0.0], [1.0]], state_names=("x",), actions=[[1.0]], action_names=("x",))
    assert untimed.times is None
    assert not untimed.equals(untimed.replace(times=[0.0, 1.0]))
    assert np.array_equal(t.replace(id="b").times, t.times)


def test_csv_round_trip_is_exact_and_mixed_sets_leave_blanks(tmp_path):
    timed = traj("a", times=[1.5e9, 1.5e9 + 0.1, 1.5e9 + 0.2, 1.5e9 + 0.3])  # a recording's epoch clock
    untimed = traj("b").replace(times=None)
    s = TrajectorySet([timed, untimed])
    write_csv(s, tmp_path / "d.csv")
    text = (tmp_path / "d.csv").read_text()
    assert text.startswith("trajectory,step,time,mass,state:x,action:x\n")
    assert "b,0,,," in text
    back = read_csv(tmp_path / "d.csv")
    assert back.equals(s)
    assert back["b"].times is None and back["a"].times.tolist() == timed.times.tolist()
    # lossy numbers never merge two samples' times
    write_csv(s, tmp_path / "lossy.csv", float_format="%.3g")
    assert read_csv(tmp_path / "lossy.csv")["a"].times.tolist() == timed.times.tolist()


def test_csv_without_times_has_no_time_column(tmp_path):
    write_csv([traj().replace(times=None)], tmp_path / "d.csv")
    assert (tmp_path / "d.csv").read_text().splitlines()[0] == "trajectory,step,mass,state:x,action:x"


@pytest.mark.parametrize("rows, line, phrase", [
    ("a,0,0.0,,1,1\na,1,,,2,\n", 3, "time is blank here but '0.0'"),
    ("a,0,,,1,1\na,1,0.5,,2,\n", 3, "time is '0.5' here but blank"),
    ("a,0,0.5,,1,1\na,1,0.5,,2,\n", 3, r"time goes from 0.5 s \(step 0\) to 0.5 s \(step 1\)"),
    ("a,0,1,,1,1\na,1,0.5,,2,\n", 3, "strictly increasing"),
    ("a,0,0,,1,1\na,1,nan,,2,\n", 3, "numbers must be finite"),
])
def test_csv_time_rules(tmp_path, rows, line, phrase):
    p = tmp_path / "bad.csv"
    p.write_text(HEADER + rows)
    with pytest.raises(CSVError, match=phrase) as err:
        read_csv(p)
    assert err.value.line == line and err.value.trajectory == "a"


def test_csv_time_column_may_be_blank_everywhere(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text(HEADER + "a,0,,,1,1\na,1,,,2,\n")
    assert read_csv(p)["a"].times is None


def test_time_column_name_rules(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("trajectory,step,Time,mass,state:x,action:x\na,0,0,,1,1\na,1,1,,2,\n")
    with pytest.raises(CSVError, match="lower case"):
        read_csv(p)


def test_npz_round_trip_with_and_without_times(tmp_path):
    s = TrajectorySet([traj("a", t0=3.0), traj("b").replace(times=None), traj("c", n1=2, dt=0.25)])
    back = load_npz(save_npz(s, tmp_path / "d.npz"))
    assert back.equals(s) and back["b"].times is None


def test_npz_version_1_file_still_loads():
    # written by the code before the time column (see fixtures/README.md)
    back = load_npz(FIXTURES / "push_v1.npz")
    assert [t.id for t in back] == ["push-m0.1-p00", "push-m0.1-p01"]
    assert all(t.times is None for t in back) and back[0].states.shape[1] == 2


def test_dataframe_round_trip_keeps_times():
    pytest.importorskip("pandas")
    s = TrajectorySet([traj("a", t0=2.0), traj("b").replace(times=None)])
    df = s.to_dataframe()
    assert list(df.columns[:4]) == ["trajectory", "step", "time", "mass"]
    assert read_dataframe(df).equals(s)


def test_set_slicing_selection_and_concatenation_keep_times():
    s = TrajectorySet([traj("a", t0=1.0), traj("b", t0=2.0)])
    assert s[1:][0].times[0] == 2.0
    assert s.select(["b"])["b"].times[0] == 2.0
    joined = s[:1] + s[1:]
    assert joined.equals(s)
