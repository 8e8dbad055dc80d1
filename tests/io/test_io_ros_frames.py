"""Selecting array elements by value and composing frame poses along /tf + /tf_static, on bags
written by rosbags (ROS 1, ROS 2 sqlite3 and MCAP) and by mcap + mcap-ros2-support."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.io import MapError, read_rosbag
from tests.io._ros_writers import MS, joint_state, qos, transform, write_mcap, write_ros1, write_ros2

R2 = 2 ** -0.5
ROT_Z90 = (0.0, 0.0, R2, R2)  # 90 degrees about z


def lab_recording(publishers=2, slash=""):
    """/tf from two publishers, one for the hand (even 10 ms ticks), one for the box (odd ones),
    each stamped 1 ms before it is received; /tf_static world -> base (x + 1 m, turned 90 deg
    about z); /joint_states at 50 Hz whose names come in a changing order."""
    tf = []
    for k, t in enumerate(range(0, 1000, 10)):
        child = "hand" if k % 2 == 0 else "box"
        xyz = (t / 1e3, 0.0, 0.0) if child == "hand" else (0.5, t / 1e3, 0.0)
        tf.append((t * MS, {"transforms": [transform(slash + "base", slash + child, t * MS - MS, xyz)]}))
    js = []
    for k, t in enumerate(range(0, 1000, 20)):
        names, pos = ["j1", "j2"], [t / 1e3, -t / 1e3]
        if k % 3 == 1:  # another driver publishes the joints in the other order
            names, pos = names[::-1], pos[::-1]
        js.append((t * MS, joint_state(t * MS, names, pos)))
    return {
        "/tf": ("tf2_msgs/msg/TFMessage", tf, qos(n=publishers)),
        "/tf_static": ("tf2_msgs/msg/TFMessage",
                       [(0, {"transforms": [transform(slash + "world", slash + "base", 0, (1.0, 0.0, 0.0), ROT_Z90)]})],
                       qos("TRANSIENT_LOCAL")),
        "/joint_states": ("sensor_msgs/msg/JointState", js),
    }


MAP = {
    "state": {"hand": "/tf.transforms[child_frame_id=hand].transform.translation.x",
              "box_x": "frame:box.x", "box_y": "frame:box.y", "box_qz": "frame:box.qz", "box_qw": "frame:box.qw"},
    "command": {"j2": "/joint_states.position[name=j2]"},
    "frames": {"box": {"parent": "world", "child": "box"}},
    "source": {"clock": "/joint_states"},
}


def write(kind, tmp_path, rec):
    if kind == "mcap-file":
        return write_mcap(tmp_path / "lab.mcap", rec)
    if kind == "ros1":  # with ROS 1's leading '/' on the frame names
        rec = lab_recording(slash="/")
        return write_ros1(tmp_path / "lab.bag", {k: (v[0], v[1], 2 if k == "/tf" else 1) for k, v in rec.items()},
                          latched=("/tf_static",))
    return write_ros2(tmp_path / "lab", rec, storage=kind)


@pytest.mark.parametrize("kind", ["sqlite3", "mcap", "mcap-file", "ros1"])
def test_selection_by_value_and_frame_poses(tmp_path, kind):
    bag = write(kind, tmp_path, lab_recording())
    data = read_rosbag(bag, MAP)
    assert data.ids == ["lab"]  # no .bag / .mcap suffix
    t = data[0]
    # receive times; clock 0..980 ms every 20; the hand's /tf spans 0..980, the box's 10..990
    clock = np.arange(20, 1000, 20)
    assert len(t) == clock.size
    s = clock / 1e3
    np.testing.assert_allclose(t.value("hand"), s, atol=1e-12)  # hand x = t, interpolated exactly
    # box in base: (0.5, t); world from base: turn 90 deg about z, then x + 1 -> (1 - t, 0.5)
    np.testing.assert_allclose(t.value("box_x"), 1.0 - s, atol=1e-12)
    np.testing.assert_allclose(t.value("box_y"), 0.5, atol=1e-12)
    np.testing.assert_allclose(t.value("box_qz"), R2, atol=1e-12)
    np.testing.assert_allclose(t.value("box_qw"), R2, atol=1e-12)
    # j2 by name, whatever the order the names came in
    np.testing.assert_allclose(t.commands[:, 0], -s, atol=1e-15)


def test_header_stamps_of_transforms(tmp_path):
    bag = write("sqlite3", tmp_path, lab_recording())
    lines = []
    t = read_rosbag(bag, {**MAP, "source": {"clock": "/joint_states", "time": "header"}}, log=lines.append)[0]
    # each transform stamped 1 ms before receipt: the hand's x at clock time s is s + 1 ms
    clock = np.arange(20, 980, 20)
    assert len(t) == clock.size  # the hand's stamps end at 979 ms
    np.testing.assert_allclose(t.value("hand"), clock / 1e3 + 1e-3, atol=1e-12)
    assert lines[0] == ("times: header stamps for /joint_states, /tf (its transforms' stamps); receive times for "
                        "/tf_static")


def test_frame_composition_through_a_moving_parent(tmp_path):
    """world -> arm (moving, turning about z at 1 rad/s) -> hand (static 0.2 m along x): the hand in
    world is the arm's position plus the turned offset; slerp gives the exact angle between messages."""
    tf, static = [], []
    for t in range(0, 1001, 100):
        a = t / 1e3
        tf.append((t * MS, {"transforms": [transform("world", "arm", t * MS, (a, 0.0, 0.0),
                                                     (0.0, 0.0, np.sin(a / 2), np.cos(a / 2)))]}))
    static.append((0, {"transforms": [transform("arm", "hand", 0, (0.2, 0.0, 0.0))]}))
    rec = {"/tf": ("tf2_msgs/msg/TFMessage", tf), "/tf_static": ("tf2_msgs/msg/TFMessage", static),
           "/clock_topic": ("std_msgs/msg/Int32", [(t * MS, {"data": t}) for t in range(0, 1001, 25)])}
    bag = write_ros2(tmp_path / "arm", rec)
    m = {"state": {"x": "frame:h.x", "y": "frame:h.y", "qz": "frame:h.qz", "qw": "frame:h.qw",
                   "back_x": "frame:inv.x"},
         "action": {"k": "/clock_topic.data"},
         "frames": {"h": {"parent": "world", "child": "hand"}, "inv": {"parent": "hand", "child": "world"}},
         "source": {"clock": "/clock_topic"}}
    t = read_rosbag(bag, m)[0]
    a = np.arange(0, 1001, 25) / 1e3
    # translation interpolated linearly (x = a exactly), rotation by slerp (angle = a exactly)
    np.testing.assert_allclose(t.value("x"), a + 0.2 * np.cos(a), atol=1e-12)
    np.testing.assert_allclose(t.value("y"), 0.2 * np.sin(a), atol=1e-12)
    np.testing.assert_allclose(t.value("qz"), np.sin(a / 2), atol=1e-12)
    np.testing.assert_allclose(t.value("qw"), np.cos(a / 2), atol=1e-12)
    # world in hand: x = -(0.2 + a cos a)
    np.testing.assert_allclose(t.value("back_x"), -(0.2 + a * np.cos(a)), atol=1e-12)


def test_ambiguous_paths_are_errors(tmp_path):
    bag = write("sqlite3", tmp_path, lab_recording())
    with pytest.raises(DataError, match=r"'/tf.transforms\[0\].transform.translation.x' is ambiguous: topic /tf has 2 "
                                        r"publishers"):
        read_rosbag(bag, {**MAP, "state": {"h": "/tf.transforms[0].transform.translation.x"}})
    one = write_ros2(tmp_path / "one", lab_recording(publishers=1))
    with pytest.raises(DataError, match=r"is ambiguous: element 0 of 'transforms' is child_frame_id='hand' in some "
                                        r"messages and child_frame_id='box' in others.*"
                                        r"transforms\[child_frame_id=hand\]"):
        read_rosbag(one, {**MAP, "state": {"h": "/tf.transforms[0].transform.translation.x"}})
    with pytest.raises(DataError, match=r"element 1 of 'position' is name='j2' in some messages and name='j1'"):
        read_rosbag(one, {**MAP, "command": {"j": "/joint_states.position[1]"}})
    two = write_ros2(tmp_path / "two", {"/joint_states": ("sensor_msgs/msg/JointState", [
        (t * MS, joint_state(t * MS, ["j1", "j1"], [1.0, 2.0])) for t in range(0, 100, 10)])})
    with pytest.raises(DataError, match=r"2 elements of 'position' have name='j1' in one message"):
        read_rosbag(two, {"state": {"q": "/joint_states.position[name=j1]"},
                          "action": {"d": "/joint_states.position[0]"}})
    with pytest.raises(DataError, match=r"the bag has no message with this field \(topic /joint_states: 50"):
        read_rosbag(one, {**MAP, "command": {"j": "/joint_states.position[name=elbow]"}})
    with pytest.raises(DataError, match=r"frame 'gripper' is not in /tf or /tf_static; the frames are \['base', 'box', "
                                        r"'hand', 'world'\]"):
        read_rosbag(one, {**MAP, "frames": {"box": {"parent": "world", "child": "gripper"}}})
    with pytest.raises(MapError, match=r"frame 'cup' is not in \[frames\]"):
        read_rosbag(one, {**MAP, "state": {"c": "frame:cup.x"}})
    with pytest.raises(MapError, match=r"'roll' is not a pose component"):
        read_rosbag(one, {**MAP, "state": {"c": "frame:box.roll"}})
    with pytest.raises(MapError, match=r"\[-1\] in .* is neither an index nor a selection"):
        read_rosbag(one, {**MAP, "state": {"c": "/tf.transforms[-1].transform.x"}})
    with pytest.raises(MapError, match=r"\[frames\] box: is"):
        read_rosbag(one, {**MAP, "frames": {"box": {"parent": "world"}}})


def test_transforms_with_an_empty_frame_name_are_dropped_and_reported(tmp_path):
    """tf2 refuses a transform whose frame name is empty; the reader drops it, says so, and the
    poses come from the named transforms alone."""
    rec = lab_recording(publishers=1)
    tf = rec["/tf"][1]
    tf.append((505 * MS, {"transforms": [transform("base", "", 504 * MS, (9.0, 9.0, 9.0))]}))
    tf.append((515 * MS, {"transforms": [transform("/", "box", 514 * MS, (9.0, 9.0, 9.0))]}))
    tf.sort(key=lambda m: m[0])
    lines = []
    t = read_rosbag(write_ros2(tmp_path / "lab", rec), MAP, log=lines.append)[0]
    assert lines[-1].endswith("; dropped 1 before 0.010 s (the first message of /tf base->box), "
                              "2 /tf transforms with an empty frame name (as tf2 does)")
    np.testing.assert_allclose(t.value("box_y"), 0.5, atol=1e-12)
    np.testing.assert_allclose(t.value("box_x"), 1.0 - np.arange(20, 1000, 20) / 1e3, atol=1e-12)


def test_clock_from_a_topic_with_two_publishers(tmp_path):
    bag = write("sqlite3", tmp_path, lab_recording())
    with pytest.raises(DataError, match=r"\[source\] clock: topic /tf has 2 publishers, whose messages would all be "
                                        r"samples; select one by value"):
        read_rosbag(bag, {**MAP, "source": {"clock": "/tf"}})
    t = read_rosbag(bag, {**MAP, "source": {"clock": "/tf.transforms[child_frame_id=hand]"}})[0]
    # the hand's messages at 0, 20, ..., 980 ms; inside the box's span (10..990 ms) from 20 on
    np.testing.assert_allclose(t.value("hand"), np.arange(20, 1000, 20) / 1e3, atol=1e-15)


def test_map_addresses_with_selections_and_frames_only_for_bags():
    from contacthmm.io import load_map

    m = load_map({**MAP, "state": {**MAP["state"], "j": "/joint_states.position[name=panda_joint1]"}})
    f = m.state["j"]
    assert (f.name, f.index) == ("/joint_states.position[name=panda_joint1]", None)
    assert m.state["hand"].index is None and m.frames == {"box": ("world", "box")}
    with pytest.raises(MapError, match=r"\[frames\]: LeRobot sources have no transform tree; drop the \[frames\]"):
        m.check_source_options({}, "LeRobot")
    with pytest.raises(MapError, match=r"is not a field address"):
        load_map({**MAP, "state": {"j": "/joint_states.position[name]"}})
