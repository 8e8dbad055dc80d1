"""ROS 2 (sqlite3, MCAP) and ROS 1 bags written with the rosbags writers; resampling checked
against closed forms."""

import numpy as np
import pytest


from tests.io._io_layouts import write_ros1_bag, write_ros2_bag
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.errors import DataError
from contacthmm.io import MapError, read_rosbag

MS = 1_000_000  # ns


def series(t0_ms=0, clock_ms=20, n_clock=51, hand_ms=30, gap_at=None):
    """Clock /joint_states at 50 Hz (position = [t, 2t] in s, times from t0), /hand at ~33 Hz from
    50 ms to 950 ms with data = 3 t + 1 (linear), /phase Int32 at 10 Hz (value = k)."""
    clock = [t0_ms + clock_ms * i for i in range(n_clock)]
    if gap_at is not None:
        clock = [t if t < gap_at else t + 500 for t in clock]
    hand = list(range(t0_ms + 50, clock[-1] - 49, hand_ms))
    phase = list(range(t0_ms, clock[-1] + 1, 100))
    return {
        "/joint_states": ("sensor_msgs/msg/JointState",
                          [(t * MS, {"stamp": t * MS + 7, "position": [t / 1e3, 2 * t / 1e3]}) for t in clock]),
        "/hand": ("std_msgs/msg/Float64", [(t * MS, {"data": 3 * t / 1e3 + 1}) for t in hand]),
        "/phase": ("std_msgs/msg/Int32", [(t * MS, {"data": k}) for k, t in enumerate(phase)]),
    }, np.array(clock), np.array(hand), np.array(phase)


MAP = {
    "state": {"hand": "/hand.data", "q1": "/joint_states.position[1]"},
    "command": {"q0": "/joint_states.position[0]"},
    "meta": {"phase": "/phase.data"},
    "mass": {"value": 0.5},
    "source": {"clock": "/joint_states"},
}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_two_rates_on_one_clock(tmp_path, storage):
    desc, clock, hand, phase = series()
    bag = write_ros2_bag(tmp_path / f"run1_{storage}", desc, storage=storage)
    data = read_rosbag(bag, MAP)
    assert data.ids == [f"run1_{storage}"]
    t = data[0]
    # overlap rule: clock times inside [first, last] of /hand (the narrowest topic)
    kept = clock[(clock >= hand[0]) & (clock <= hand[-1])]
    assert len(t) == kept.size and kept[0] == 60 and kept[-1] == 940
    ts = kept / 1e3
    np.testing.assert_allclose(t.value("hand"), 3 * ts + 1, rtol=0, atol=1e-12)  # linear field, exact
    np.testing.assert_array_equal(t.value("q1"), 2 * kept / 1e3)  # the clock topic itself, untouched
    np.testing.assert_array_equal(t.commands[:, 0], kept / 1e3)
    np.testing.assert_allclose(t.action("q0"), np.diff(kept / 1e3), atol=1e-15)
    # the Int32 field holds its last value: phase k is published at 100 k ms
    assert t.meta["phase"].tolist() == [str(int(x // 100)) for x in kept]
    assert t.mass == 0.5
    assert read_csv(write_csv(data, tmp_path / f"{storage}.csv")).equals(data)  # the CSV contract holds


def test_hold_option_and_header_time(tmp_path):
    desc, clock, hand, _ = series()
    bag = write_ros2_bag(tmp_path / "b", desc)
    held = read_rosbag(bag, {**MAP, "source": {"clock": "/joint_states", "hold": ["/hand.data"]}})[0]
    kept = clock[clock >= hand[0]]  # a held field extends forward from its last message
    last = hand[np.searchsorted(hand, kept, side="right") - 1]
    np.testing.assert_allclose(held.value("hand"), 3 * last / 1e3 + 1, atol=1e-12)
    only_js = {"state": {"q1": "/joint_states.position[1]"}, "action": {"d": "/joint_states.position[0]"},
               "meta": {"stamp": "/joint_states.header.stamp.nanosec"}, "source": {"time": "header"}}
    t = read_rosbag(bag, only_js)[0]
    assert len(t) == clock.size
    assert t.meta["stamp"].tolist() == [str((c * MS + 7) % 10**9) for c in clock]


def test_one_bag_per_episode_and_splits(tmp_path):
    a = write_ros2_bag(tmp_path / "a", series()[0])
    b = write_ros2_bag(tmp_path / "b", series(t0_ms=5000)[0], storage="mcap")
    data = read_rosbag([a, b], {**MAP, "meta": {"bag": "episode:bag"}})
    assert data.ids == ["a", "b"] and [len(t) for t in data] == [45, 45]
    assert data[1].meta["bag"].tolist() == ["b"] * 45
    # split by a gap in the clock: 500 ms pause after 400 ms
    desc, clock, hand, _ = series(gap_at=400)
    g = write_ros2_bag(tmp_path / "g", desc)
    m = {**MAP, "source": {"clock": "/joint_states", "split_gap": 0.1}}
    parts = read_rosbag(g, m)
    kept = clock[(clock >= hand[0]) & (clock <= hand[-1])]
    assert parts.ids == ["g-000", "g-001"]
    assert [len(t) for t in parts] == [int(np.sum(kept < 400)), int(np.sum(kept >= 400))]
    np.testing.assert_array_equal(parts[1].commands[:, 0], kept[kept >= 400] / 1e3)
    # split by a field: every change of /phase.data starts an episode
    byfield = read_rosbag(a, {**MAP, "meta": {}, "source": {"clock": "/joint_states", "split": "/phase.data"}})
    assert [len(t) for t in byfield] == [2] + [5] * 8 + [3]  # clock 60..940 ms, phase changes every 100 ms
    # split by a topic: every message starts an episode (same boundaries here)
    bytopic = read_rosbag(a, {**MAP, "meta": {}, "source": {"clock": "/joint_states", "split": "/phase"}})
    assert [t.states.tolist() for t in bytopic] == [t.states.tolist() for t in byfield]


def test_ros1_bag(tmp_path):
    desc = {
        "/hand": ("std_msgs/msg/Float64", [(t * MS, {"data": t / 10}) for t in range(0, 1000, 50)]),
        "/cmd": ("std_msgs/msg/Float64", [(t * MS, {"data": t / 100}) for t in range(0, 1000, 25)]),
    }
    bag = write_ros1_bag(tmp_path / "trial.bag", desc)
    data = read_rosbag(bag, {"state": {"hand": "/hand.data"}, "command": {"c": "/cmd.data"},
                             "source": {"clock": "/hand"}})
    assert data.ids == ["trial"]
    t = data[0]
    clock = np.arange(0, 1000, 50)[np.arange(0, 1000, 50) <= 975]
    np.testing.assert_array_equal(t.value("hand"), clock / 10)
    np.testing.assert_allclose(t.value("c"), clock / 100, atol=1e-12)


def test_bad_bags_and_maps(tmp_path):
    bag = write_ros2_bag(tmp_path / "b", series()[0])
    with pytest.raises(DataError, match=r"no topic /wrench in the bag; it has \['/hand', '/joint_states', "
                                        r"'/phase'\]; fix the map"):
        read_rosbag(bag, {**MAP, "state": {"f": "/wrench.force.x"}})
    with pytest.raises(DataError, match="'/hand.value': the message has no field 'value'; it has \\['data'\\]"):
        read_rosbag(bag, {**MAP, "state": {"h": "/hand.value"}})
    with pytest.raises(DataError, match="index 5 is out of range for 'position' \\(length 2\\)"):
        read_rosbag(bag, {**MAP, "state": {"h": "/joint_states.position[5]"}})
    with pytest.raises(DataError, match="is an array of \\(2,\\) values per message"):
        read_rosbag(bag, {**MAP, "state": {"h": "/joint_states.position"}})
    with pytest.raises(MapError, match=r"\[source\] clock: the map reads 3 topics"):
        read_rosbag(bag, {k: v for k, v in MAP.items() if k != "source"})
    with pytest.raises(MapError, match="is not a bag field"):
        read_rosbag(bag, {**MAP, "state": {"h": "hand.data"}})
    with pytest.raises(MapError, match=r"\[mass\] episode: bags have no episode attributes"):
        read_rosbag(bag, {**MAP, "mass": {"episode": "mass"}})
    not_a_bag = tmp_path / "x.bag"
    not_a_bag.write_text("hello")
    with pytest.raises(DataError, match="x.bag: cannot read the bag"):
        read_rosbag(not_a_bag, MAP)
    with pytest.raises(DataError, match="no such file"):
        read_rosbag(tmp_path / "missing", MAP)
    far = write_ros2_bag(tmp_path / "far", {
        "/a": ("std_msgs/msg/Float64", [(t * MS, {"data": 1.0}) for t in range(0, 100, 10)]),
        "/b": ("std_msgs/msg/Float64", [(t * MS, {"data": 1.0}) for t in range(200, 300, 10)]),
    })
    with pytest.raises(DataError, match=r"no sample of the clock /a lies inside the time span every topic covers: "
                                        r"/a ends \(0.090 s\) before /b starts \(0.200 s\)\. Spans: /a: 10 "
                                        r"message\(s\) 0.000 s \.\. 0.090 s; /b: 10 message\(s\) 0.200 s"):
        read_rosbag(far, {"state": {"a": "/a.data"}, "action": {"b": "/b.data"}, "source": {"clock": "/a"}})


def test_several_bags_from_the_command_line(tmp_path, capsys):
    from contacthmm.cli.main import main

    bags = [str(write_ros2_bag(tmp_path / name, series()[0], storage=storage))
            for name, storage in (("a", "sqlite3"), ("b", "mcap"))]
    mp = tmp_path / "MAP.toml"
    mp.write_text('[state]\nhand = "/hand.data"\n[command]\nq0 = "/joint_states.position[0]"\n'
                  '[source]\nclock = "/joint_states"\n')
    out = tmp_path / "bags.npz"
    assert main(["import", "rosbag", *bags, "--map", str(mp), "--out", str(out)]) == 0
    from contacthmm.data.npz_format import load_npz

    assert load_npz(out).ids == ["a", "b"]
