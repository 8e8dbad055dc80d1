"""The clock rules of the bag reader as labs record: header and receive times per topic, held and
latched topics, counted drops, splits that keep the last trial, custom types, broken files."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.io import MapError, read_rosbag
from tests.io._ros_writers import MS, header, joint_state, qos, write_mcap, write_ros1, write_ros2


def arm(t_end=1000, mass_at=(5,), mass_qos=None, trial_at=(0, 300, 600)):
    """/joint_states at 50 Hz stamped 3 ms before receipt; /mass (Float64, no header) at the times
    in mass_at; /trial (Int32 marker) at trial_at; /label (String) once."""
    js = [(t * MS, joint_state(t * MS - 3 * MS, ["j1"], [t / 1e3])) for t in range(0, t_end, 20)]
    rec = {
        "/joint_states": ("sensor_msgs/msg/JointState", js),
        "/mass": ("std_msgs/msg/Float64", [(t * MS, {"data": 0.25}) for t in mass_at]),
        "/trial": ("std_msgs/msg/Int32", [(t * MS, {"data": k}) for k, t in enumerate(trial_at)]),
    }
    if mass_qos is not None:
        rec["/mass"] = rec["/mass"] + (mass_qos,)
    return rec


BASE = {"state": {"q": "/joint_states.position[0]"}, "command": {"c": "/joint_states.position[name=j1]"}}


def test_latched_and_held_topics_extend_forward(tmp_path):
    m = {**BASE, "mass": {"feature": "/mass.data"}, "source": {"clock": "/joint_states"}}
    latched = write_ros2(tmp_path / "latched", arm(mass_qos=qos("TRANSIENT_LOCAL")))
    lines = []
    t = read_rosbag(latched, m, log=lines.append)[0]
    assert t.mass == 0.25 and len(t) == 49  # every clock sample from 20 ms (the mass came at 5 ms)
    assert lines[1] == ("latched: 50 samples of the clock /joint_states, 49 kept; dropped 1 before 0.005 s (the "
                        "first message of /mass)")
    plain = write_ros2(tmp_path / "plain", arm())
    with pytest.raises(DataError, match=r"no sample of the clock /joint_states lies inside the time span every topic "
                                        r"covers: the clock /joint_states has no message between 0.005 s and 0.005 s"
                                        r"\. Spans: /joint_states: 50 message\(s\) 0.000 s \.\. 0.980 s; .*/mass: 1 "
                                        r"message\(s\) 0.005 s \.\. 0.005 s.*hold a topic published once"):
        read_rosbag(plain, m)
    held = read_rosbag(plain, {**m, "source": {"clock": "/joint_states", "hold": ["/mass"]}})[0]
    assert len(held) == 49
    ros1 = write_ros1(tmp_path / "r1.bag", arm(), latched=("/mass",))
    assert len(read_rosbag(ros1, m)[0]) == 49


def test_header_time_per_topic_and_headerless_topics(tmp_path):
    bag = write_ros2(tmp_path / "b", arm(mass_at=(0, 500)))
    m = {**BASE, "meta": {"trial": "/trial.data"}, "mass": {"feature": "/mass.data"},
         "source": {"clock": "/joint_states", "time": "header", "hold": ["/mass.data"]}}
    lines = []
    t = read_rosbag(bag, m, log=lines.append)[0]
    assert lines[0] == "times: header stamps for /joint_states; receive times for /mass (no header), /trial (no header)"
    # the clock is the stamps, 3 ms before receipt: -3 ms .. 977 ms; the mass starts at 0
    assert len(t) == 49 and t.value("q")[0] == 0.02
    table = read_rosbag(bag, {**m, "source": {"clock": "/joint_states", "time": {"/joint_states": "header"},
                                             "hold": ["/mass.data"]}}, log=lines.append)[0]
    assert table.states.tolist() == t.states.tolist()
    assert lines[-2] == "times: header stamps for /joint_states; receive times for /mass, /trial"
    with pytest.raises(MapError, match=r"\[source\] time: has \{'/joint_states': 'stamp'\}"):
        read_rosbag(bag, {**m, "source": {"time": {"/joint_states": "stamp"}}})


def test_split_marker_keeps_the_last_trial_and_drops_are_counted(tmp_path):
    bag = write_ros2(tmp_path / "session", arm(trial_at=(100, 400, 700)))
    lines = []
    for split in ("/trial", "/trial.data"):
        data = read_rosbag(bag, {**BASE, "source": {"split": split}}, log=lines.append)
        assert data.ids == ["session-000", "session-001", "session-002"]
        # clock 0..980 every 20: before 100 ms dropped; trials [100, 400), [400, 700), [700, 980]
        assert [len(t) for t in data] == [15, 15, 15]
        assert lines[-1] == ("session: 50 samples of the clock /joint_states, 45 kept in 3 episodes; dropped 5 "
                             f"before the first {split} message (0.100 s)")


def test_custom_types_from_msg_and_idl_definitions(tmp_path):
    from rosbags.typesys import get_types_from_msg

    definition = "float64 width\nstring state\n"
    types = get_types_from_msg(definition, "lab_msgs/msg/Gripper")
    rec = {"/gripper": ("lab_msgs/msg/Gripper", [(t * MS, {"width": t / 1e4, "state": "open" if t < 500 else "shut"})
                                                 for t in range(0, 1000, 10)])}
    bag = write_ros2(tmp_path / "humble", rec, custom_types=types, humble=True)
    m = {"state": {"w": "/gripper.width"}, "action": {"d": "/gripper.width"}, "meta": {"s": "/gripper.state"}}
    with pytest.raises(DataError, match=r"topic /gripper has the type lab_msgs/msg/Gripper, which the bag does not "
                                        r"define \(sqlite3 bags store no definitions\); give the folder of its "
                                        r"\.msg/\.idl files with --msg-path DIR"):
        read_rosbag(bag, m)
    msgs = tmp_path / "defs" / "lab_msgs" / "msg"
    msgs.mkdir(parents=True)
    (msgs / "Gripper.msg").write_text(definition)
    t = read_rosbag(bag, m, msg_path=tmp_path / "defs")[0]
    np.testing.assert_array_equal(t.value("w"), np.arange(0, 1000, 10) / 1e4)
    assert t.meta["s"][49] == "open" and t.meta["s"][50] == "shut"
    idl = tmp_path / "idl" / "Gripper.idl"
    idl.parent.mkdir()
    idl.write_text("module lab_msgs {\n  module msg {\n    struct Gripper {\n      double width;\n      string state;\n"
                   "    };\n  };\n};\n")
    assert read_rosbag(bag, m, msg_path=tmp_path / "idl")[0].equals(t)
    from contacthmm.cli.main import main

    mp = tmp_path / "MAP.toml"
    mp.write_text('[state]\nw = "/gripper.width"\n[action]\nd = "/gripper.width"\n')
    out = tmp_path / "g.npz"
    assert main(["import", "rosbag", str(bag), "--map", str(mp), "--msg-path", str(tmp_path / "defs"),
                 "--out", str(out)]) == 0
    assert main(["import", "robomimic", str(bag), "--map", str(mp), "--msg-path", str(tmp_path / "defs"),
                 "--out", str(tmp_path / "r.npz")]) == 2
    bad = tmp_path / "flat"
    bad.mkdir()
    (bad / "Gripper.msg").write_text(definition)
    with pytest.raises(DataError, match=r"must lie at <package>/msg/<Name>\.msg"):
        read_rosbag(bag, m, msg_path=bad)


def test_truncated_mcap_duplicates_ids_and_the_suggested_clock(tmp_path):
    rec = arm()
    full = write_mcap(tmp_path / "run.mcap", rec)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"cut\.mcap: the MCAP file cut\.mcap is incomplete .* `mcap recover "
                                        r".*cut\.mcap -o cut-recovered\.mcap`"):
        read_rosbag(cut, BASE)
    from mcap.writer import IndexType, Writer

    with open(tmp_path / "bare.mcap", "wb") as fh:  # a valid MCAP written without its summary section
        w = Writer(fh, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False, use_statistics=False,
                   use_summary_offsets=False, use_chunking=False)
        w.start("ros2", "test")
        w.finish()
    with pytest.raises(DataError, match=r"bare\.mcap: the MCAP file has no summary section .*`mcap recover "):
        read_rosbag(tmp_path / "bare.mcap", BASE)
    folder = write_ros2(tmp_path / "rec", rec, storage="mcap")
    part = next(folder.glob("*.mcap"))
    part.write_bytes(part.read_bytes()[:-100])
    with pytest.raises(DataError, match=r"is incomplete .*`ros2 bag reindex .*rec`"):
        read_rosbag(folder, BASE)
    (folder / "metadata.yaml").unlink()
    with pytest.raises(DataError, match=r"no metadata\.yaml .*`ros2 bag reindex .*rec`"):
        read_rosbag(folder, BASE)
    with pytest.raises(DataError, match=r"the same bag is given twice"):
        read_rosbag([full, tmp_path / "." / "run.mcap"], BASE)
    assert read_rosbag(full, BASE).ids == ["run"]
    # the suggested clock: the state topic with the most messages
    many = {**rec, "/hand": ("std_msgs/msg/Float64", [(t * MS, {"data": t / 1e3}) for t in range(0, 1000, 5)]),
            "/slow": ("std_msgs/msg/Float64", [(t * MS, {"data": 1.0}) for t in range(0, 1000, 100)])}
    b = write_ros2(tmp_path / "many", many)
    with pytest.raises(MapError, match=r"\[source\] clock: the map reads 3 topics \(/hand 200, /joint_states 50, "
                                       r"/slow 10 messages\); name the topic whose times are the samples, e\.g\. "
                                       r'clock = "/hand" \(the fastest state topic\)'):
        read_rosbag(b, {"state": {"q": "/joint_states.position[0]", "h": "/hand.data"}, "action": {"s": "/slow.data"}})


def test_header_of_a_topic_without_one_and_the_command_line(tmp_path, capsys):
    from contacthmm.cli.main import main

    rec = arm()
    rec["/wrench"] = ("geometry_msgs/msg/WrenchStamped",
                      [(t * MS, {"header": header(t * MS), "wrench": {"force": {"x": 0.0, "y": 0.0, "z": t / 1e3}}})
                       for t in range(0, 1000, 10)])
    bag = write_ros2(tmp_path / "b", rec)
    mp = tmp_path / "MAP.toml"
    mp.write_text('[state]\nq = "/joint_states.position[name=j1]"\nfz = "/wrench.wrench.force.z"\n'
                  '[command]\nc = "/joint_states.position[0]"\n[mass]\nfeature = "/mass.data"\n'
                  '[source]\nclock = "/joint_states"\ntime = "header"\nhold = ["/mass"]\n')
    out = tmp_path / "b.csv"
    assert main(["import", "rosbag", str(bag), "--map", str(mp), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == "times: header stamps for /joint_states, /wrench; receive times for /mass (no header)"
    assert printed[1].startswith("b: 50 samples of the clock /joint_states, 49 kept; dropped 1 before 0.008 s")
    assert main(["import", "rosbag", str(bag), str(bag), "--map", str(mp), "--out", str(tmp_path / "c.csv")]) == 2
    assert "the same bag is given twice" in capsys.readouterr().err


def test_progress_bar_only_for_long_reads_on_a_terminal(monkeypatch):
    import io

    from contacthmm.io import ros_bags

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    assert ros_bags._progress(ros_bags.PROGRESS_MIN_MESSAGES - 1, "bag") is None
    bar = ros_bags._progress(ros_bags.PROGRESS_MIN_MESSAGES, "bag")
    bar.update(ros_bags.PROGRESS_MIN_MESSAGES)
    bar.close()
    shown = term.getvalue()  # from the start, on stderr
    assert "bag:   0%|" in shown and f"0/{ros_bags.PROGRESS_MIN_MESSAGES}" in shown
    monkeypatch.setattr("sys.stderr", io.StringIO())  # a pipe or a file: no bar
    assert ros_bags._progress(10 ** 6, "bag") is None


def test_clock_messages_at_one_time_are_counted(tmp_path):
    rec = arm()
    js = rec["/joint_states"][1]
    rec["/joint_states"] = ("sensor_msgs/msg/JointState", js + js[10:13])  # three sent again at their times
    lines = []
    t = read_rosbag(write_ros2(tmp_path / "dup", rec), BASE, log=lines.append)[0]
    assert len(t) == 50
    assert lines[-1] == ("dup: 53 samples of the clock /joint_states, 50 kept; dropped 3 clock messages at a time "
                         "another one already has")
