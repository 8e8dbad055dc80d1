"""The hostile files of the reading-layer review, one by one: each ends in one DataError naming
the file, the key or field, what was found and what was expected (files made by the real
writers, then damaged)."""

import json
import struct
import zipfile
import zlib

import h5py
import numpy as np
import pytest

from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros2_bag
from contacthmm.data import load_npz, read_csv, save_npz, write_csv
from contacthmm.data.demo_format import Demonstration, load_demos_npz, read_demos_csv, save_demos_npz, write_demos_csv
from contacthmm.data.guard import MAX_ARRAY_BYTES
from contacthmm.errors import DataError
from contacthmm.io import MapError, load_map, read_lerobot, read_robomimic, read_rosbag
from contacthmm.lfd.recordings import featurize_folder
from tests.data.test_data_npz import make_set

RM_MAP = {"state": {"x": "obs/robot0_eef_pos[0]"}, "action": {"dx": "actions[0]"}}


@pytest.fixture
def rm(tmp_path):
    path = tmp_path / "demo.hdf5"
    write_robomimic(path, [4, 5, 3])
    return path


def _edit_h5(path, fn):
    with h5py.File(path, "r+") as fh:
        fn(fh)
    return path


def _raises(fn, *phrases):
    with pytest.raises(DataError) as info:
        fn()
    for p in phrases:
        assert p in str(info.value), str(info.value)
    return str(info.value)


# ------------------------------------------------------------------------------------ robomimic
def test_robomimic_group_where_a_dataset_is_expected(rm):
    _edit_h5(rm, lambda fh: (fh["data/demo_1"].pop("obs/robot0_eef_pos"),
                             fh["data/demo_1"].create_group("obs/robot0_eef_pos")))
    _raises(lambda: read_robomimic(rm, RM_MAP), str(rm), "data/demo_1/obs/robot0_eef_pos", "a group",
            "expected a dataset")


def test_robomimic_zero_d_dataset_as_mass_feature(rm):
    _edit_h5(rm, lambda fh: [fh[f"data/demo_{i}"].create_dataset("mass", data=1.5) for i in range(3)])
    _raises(lambda: read_robomimic(rm, {**RM_MAP, "mass": {"feature": "mass"}}), "data/demo_0/mass",
            "0-d dataset", "expected a dataset with one row per sample")


@pytest.mark.parametrize("value, found", [("four", "'four'"), (4.5, "4.5"), (np.array([4, 4]), "array")])
def test_robomimic_num_samples_not_an_integer(rm, value, found):
    _edit_h5(rm, lambda fh: fh["data/demo_0"].attrs.__setitem__("num_samples", value))
    _raises(lambda: read_robomimic(rm, RM_MAP), "data/demo_0", "num_samples is", found, "an integer >= 0")


def test_robomimic_group_as_actions(rm):
    _edit_h5(rm, lambda fh: (fh["data/demo_2"].pop("actions"), fh["data/demo_2"].create_group("actions")))
    _raises(lambda: read_robomimic(rm, RM_MAP), "data/demo_2/actions", "a group")


def test_robomimic_empty_demo(rm):
    def empty(fh):
        g = fh["data/demo_1"]
        for key in list(g):
            g.pop(key)
        g.create_dataset("actions", data=np.zeros((0, 7)))
        g.create_dataset("obs/robot0_eef_pos", data=np.zeros((0, 3)))
        g.create_dataset("next_obs/robot0_eef_pos", data=np.zeros((0, 3)))
        g.attrs["num_samples"] = 0
    _edit_h5(rm, empty)
    _raises(lambda: read_robomimic(rm, RM_MAP), "demo_1", "frame(s)")


def test_robomimic_non_utf8_filter_key_entry(rm):
    _edit_h5(rm, lambda fh: (fh["mask"].pop("train"),
                             fh["mask"].create_dataset("train", data=np.array([b"demo_0", b"demo_\xff"]))))
    _raises(lambda: read_robomimic(rm, RM_MAP, filter_key="train"), "mask/train", "not UTF-8")


def test_robomimic_width_differs_between_demos(rm):
    _edit_h5(rm, lambda fh: (fh["data/demo_2"].pop("states"),
                             fh["data/demo_2"].create_dataset("states", data=np.zeros((3, 2)))))
    _raises(lambda: read_robomimic(rm, {**RM_MAP, "state": {"s": "states[4]"}}), "data/demo_2/states",
            "2 values per sample but 5 in data/demo_0")
    _raises(lambda: read_robomimic(rm, {"state": {"*": ["states"]}, "action": {"dx": "actions[0]"}}),
            "same width in every demo")


def test_robomimic_absolute_path_in_a_per_demo_map(rm):
    msg = _raises(lambda: read_robomimic(rm, {**RM_MAP, "state": {"x": "/data/demo_0/obs/robot0_eef_pos[0]"}}),
                  "absolute HDF5 path", "'obs/robot0_eef_pos[0]'")
    assert "[state] x" in msg


def test_robomimic_size_claimed_beyond_the_cap_is_refused_before_reading(rm):
    def huge(fh):
        g = fh["data/demo_0"]
        g.pop("states")
        g.create_dataset("states", shape=(4, MAX_ARRAY_BYTES), dtype="f8", chunks=(1, 1024))  # never written
    _edit_h5(rm, huge)
    _raises(lambda: read_robomimic(rm, {**RM_MAP, "state": {"s": "states[0]"}}), "data/demo_0/states",
            "MAX_ARRAY_BYTES")


# ------------------------------------------------------------------------------------ LeRobot
@pytest.fixture(params=["v2.1", "v3.0"])
def lr(tmp_path, request):
    return write_lerobot(tmp_path / "ds", lerobot_frames([4, 5, 3]), version=request.param), request.param


LR_MAP = {"state": {"hand": "observation.state[0]"}, "command": {"desired": "action[0]"}}


def _edit_json(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def test_lerobot_truncated_episode_metadata(lr):
    root, version = lr
    if version == "v2.1":
        path = root / "meta" / "episodes.jsonl"
        path.write_bytes(path.read_bytes()[:30])
        _raises(lambda: read_lerobot(root, LR_MAP), "episodes.jsonl, line 1", "not valid JSON")
    else:
        path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        path.write_bytes(path.read_bytes()[:-40])
        _raises(lambda: read_lerobot(root, LR_MAP), "file-000.parquet", "expected a parquet table")


def test_lerobot_chunks_size_zero(lr):
    root, version = lr
    _edit_json(root / "meta" / "info.json", lambda d: d.update(chunks_size=0))
    if version == "v2.1":  # v3 does not use chunks_size
        _raises(lambda: read_lerobot(root, LR_MAP), "meta/info.json: chunks_size is 0",
                "an integer >= 1")


def test_lerobot_non_integer_length(lr):
    root, version = lr
    if version != "v2.1":
        return
    path = root / "meta" / "episodes.jsonl"
    lines = path.read_text().splitlines()
    row = json.loads(lines[1])
    row["length"] = "5"
    lines[1] = json.dumps(row)
    path.write_text("\n".join(lines))
    _raises(lambda: read_lerobot(root, LR_MAP), "episodes.jsonl, line 2", "length is '5'", "an integer >= 0")


def test_lerobot_latin1_byte_in_jsonl(lr):
    root, version = lr
    if version != "v2.1":
        return
    path = root / "meta" / "episodes.jsonl"
    path.write_bytes(path.read_bytes().replace(b"push the box", b"push the b\xf6x"))
    _raises(lambda: read_lerobot(root, LR_MAP), "episodes.jsonl", "byte 0xf6 on line 1 is not UTF-8")


def test_lerobot_feature_shape_of_strings_and_feature_as_string(lr):
    root, _ = lr
    info = root / "meta" / "info.json"
    _edit_json(info, lambda d: d["features"]["observation.state"].update(shape=["3"]))
    _raises(lambda: read_lerobot(root, LR_MAP), "features.observation.state", "shape[0] is '3'",
            "an integer >= 1")
    _edit_json(info, lambda d: d["features"].update({"observation.state": "float32"}))
    _raises(lambda: read_lerobot(root, LR_MAP), "features.observation.state", "a JSON str",
            "expected an object with dtype and shape")


# ------------------------------------------------------------------------------------ ROS bags
def test_rosbag_map_option_of_the_wrong_type(tmp_path):
    bag = write_ros2_bag(tmp_path / "b", {"/hand": ("std_msgs/msg/Float64", [(i * 10**7, {"data": i / 10})
                                                                            for i in range(5)])})
    m = {"state": {"hand": "/hand.data"}, "action": {"d": "/hand.data"}}
    with pytest.raises(MapError, match=r"\[source\] hold: is \[\['/hand.data'\]\], expected a list of field"):
        read_rosbag(bag, {**m, "source": {"hold": [["/hand.data"]]}})
    with pytest.raises(MapError, match=r"\[source\] clock: has the wrong type \(int\); give a string"):
        read_rosbag(bag, {**m, "source": {"clock": 3}})
    # an index on a scalar field names the field, not a TypeError
    _raises(lambda: read_rosbag(bag, {"state": {"h": "/hand.data[0]"}, "action": {"d": "/hand.data"}}),
            "'data' is a single float, not an array")


def test_map_of_unexpected_python_types_is_a_map_error():
    with pytest.raises(MapError, match="cannot read <dict>"):
        load_map({"state": {1: "x"}, "action": {"a": "y"}})


# ------------------------------------------------------------------------------------ NPZ
def _damage_member(src, dst, key):
    """Rewrite the archive with the compressed bytes of one member damaged (a CRC-consistent zip
    whose deflate stream is broken: zlib.error on reading)."""
    with zipfile.ZipFile(src) as zin, open(dst, "wb") as out:
        data = bytearray(open(src, "rb").read())
        info = zin.getinfo(key + ".npy")
        name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26: info.header_offset + 30])
        start = info.header_offset + 30 + name_len + extra_len  # the member's compressed bytes
        data[start] = 0x07  # the first deflate block: final, of the reserved type 3
        out.write(bytes(data))


def test_npz_damaged_compressed_member_every_reader(tmp_path):
    ok = save_npz(make_set(), tmp_path / "t.npz")
    bad = tmp_path / "bad.npz"
    _damage_member(ok, bad, "states")
    with pytest.raises(zlib.error):
        with np.load(bad, allow_pickle=False) as z:  # what numpy itself does with the file
            z["states"]
    _raises(lambda: load_npz(bad), str(bad), "array 'states': zlib.error")

    d = Demonstration("a", np.arange(6.0).reshape(3, 2), np.ones((3, 1)), ("i", "j"), ("o",))
    ok = save_demos_npz([d], tmp_path / "d.npz")
    _damage_member(ok, bad, "S")
    _raises(lambda: load_demos_npz(bad), "array 'S'")

    rec = tmp_path / "rec"
    rec.mkdir()
    np.save(rec / "reference.npy", np.zeros((4, 3)))
    np.savez_compressed(tmp_path / "r.npz", clouds=np.zeros((2, 4, 3)))
    _damage_member(tmp_path / "r.npz", rec / "run.npz", "clouds")
    _raises(lambda: featurize_folder(rec), "run.npz", "array 'clouds'")


def test_npz_text_in_a_numeric_array(tmp_path):
    d = Demonstration("a", np.arange(6.0).reshape(3, 2), np.ones((3, 1)), ("i", "j"), ("o",))
    path = save_demos_npz([d], tmp_path / "d.npz")
    with np.load(path) as z:
        a = dict(z)
    a["S"] = np.array([["1", "x"]] * 3)
    np.savez(path, **a)
    _raises(lambda: load_demos_npz(path), "array 'S' holds <U1 values, expected numbers")
    rec = tmp_path / "rec"
    rec.mkdir()
    np.save(rec / "reference.npy", np.zeros((4, 3)))
    np.savez(rec / "run.npz", clouds=np.full((2, 4, 3), "a"))
    _raises(lambda: featurize_folder(rec), "run.npz", "'clouds' holds <U1 values, expected numbers")


def test_npy_header_claiming_a_huge_shape_is_refused_before_allocating(tmp_path):
    path = save_npz(make_set(), tmp_path / "t.npz")
    members = {}
    with zipfile.ZipFile(path) as z:
        for n in z.namelist():
            members[n] = z.read(n)
    raw = members["states.npy"]
    hlen = struct.unpack("<H", raw[8:10])[0]
    header = raw[10:10 + hlen].decode("latin1")
    big = header.replace("(13, 2)", "(1000000000000, 2)")
    members["states.npy"] = raw[:10] + big[:hlen].ljust(hlen).encode("latin1")[:hlen - 1] + b"\n" + raw[10 + hlen:]
    with zipfile.ZipFile(path, "w") as z:  # a consistent archive around the damaged header
        for n, b in members.items():
            z.writestr(n, b)
    msg = _raises(lambda: load_npz(path), "array 'states'", "the header claims")
    assert "bytes" in msg


# ------------------------------------------------------------------------------------ CSV
def test_csv_meta_values_longer_than_the_csv_module_limit_round_trip(tmp_path):
    import csv

    t = make_set()[0]
    long = "é" * 210_000 + ',"quoted"\nline'
    from contacthmm.data import Trajectory

    t2 = Trajectory(id="long", states=t.states, state_names=t.state_names, actions=t.actions,
                    action_names=t.action_names, commands=t.commands, command_names=t.command_names,
                    mass=t.mass, meta={"h": np.array([long] + ["x"] * (len(t) - 1)), "note": t.meta["note"]})
    back = read_csv(write_csv([t2], tmp_path / "l.csv"))
    assert back[0].meta["h"][0] == long
    d = Demonstration("a", np.ones((2, 1)), np.ones((2, 1)), ("i",), ("o",), {"m": np.array([long, ""])})
    assert read_demos_csv(write_demos_csv([d], tmp_path / "d.csv"))[0].meta["m"][0] == long
    assert csv.field_size_limit() == 131072  # the process-wide limit is restored


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_arrow_row_counts_are_checked_against_the_cap_before_reading(tmp_path, monkeypatch, version):
    import contacthmm.data.guard as guard

    root = write_lerobot(tmp_path / "ds", lerobot_frames([100, 90, 50]), version=version)
    assert read_lerobot(root, LR_MAP)
    # a cap above every feature's per-frame shape and the episode table, below a data file's
    # 100 rows x 7 values x 8 bytes
    monkeypatch.setattr(guard, "MAX_ARRAY_BYTES", 2000)
    which = "data/chunk-000/file-000.parquet" if version == "v3.0" else "data/chunk-000/episode_000000.parquet"
    _raises(lambda: read_lerobot(root, LR_MAP), which, "the header claims", "MAX_ARRAY_BYTES")


# ------------------------------------------------------------------------------------ ROS: single .mcap, clouds, /tf
def _raw_mcap(path, topic, msgtype, payloads, *, encoding="cdr"):
    """An .mcap file written by the mcap writer with the ROS 2 schema of ``msgtype`` and the given
    raw message bytes (what a damaged or foreign recorder leaves)."""
    from mcap.writer import Writer
    from tests.io._ros_writers import _store

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        sid = w.register_schema(msgtype, "ros2msg", _store(2).generate_msgdef(msgtype, ros_version=2)[0].encode())
        cid = w.register_channel(topic, encoding, sid)
        for k, data in enumerate(payloads):
            w.add_message(cid, k * 10**7, data, k * 10**7)
        w.finish()
    return path


def test_mcap_message_that_does_not_decode_names_the_topic(tmp_path):
    bag = _raw_mcap(tmp_path / "b.mcap", "/hand", "std_msgs/msg/Float64", [b"\x00\x01\x00\x00" + bytes(8), b"\x00"])
    _raises(lambda: read_rosbag(bag, {"state": {"h": "/hand.data"}, "action": {"d": "/hand.data"}}),
            str(bag), "topic /hand, the message logged at 10000000 ns", "ValueError: Invalid CDR data",
            "expected a std_msgs/msg/Float64 message in cdr")


def test_mcap_message_encoding_that_is_not_cdr_is_named(tmp_path):
    bag = _raw_mcap(tmp_path / "b.mcap", "/hand", "std_msgs/msg/Float64", [b'{"data": 1.0}'], encoding="json")
    _raises(lambda: read_rosbag(bag, {"state": {"h": "/hand.data"}, "action": {"d": "/hand.data"}}),
            str(bag), "topic /hand", "the message encoding 'json'", "expected cdr")


def _cloud_bag(tmp_path, cloud_edit=None, tf_edit=None):
    from tests.io._ros_writers import write_mcap
    from tests.io.test_reader_corruption import cloud_recording

    return write_mcap(tmp_path / "c.mcap", cloud_recording(cloud_edit, tf_edit))


def _featurize(bag, **kw):
    from contacthmm.lfd.bag_recordings import featurize_bags

    return featurize_bags(bag, "/tactile/points", reference_frames=1, **kw)


@pytest.mark.parametrize("edit,phrases", [
    ({"height": 0}, ["PointCloud2 height x width", "0 x 3 points (an empty cloud)", "expected at least one point"]),
    ({"width": 2**32 - 1}, ["declares 2 x 4294967295 points of 20 bytes", "holds 120 bytes"]),
    ({"point_step": 0}, ["field 'x' at offset 0 (4 bytes) does not fit the point_step of 0 bytes"]),
])
def test_point_cloud_layout_refused_before_allocating(tmp_path, edit, phrases):
    bag = _cloud_bag(tmp_path, lambda k, d: {**d, **edit} if k == 1 else d)
    _raises(lambda: _featurize(bag), str(bag), "/tactile/points", *phrases)


@pytest.mark.parametrize("field,value,phrase", [
    ("datatype", 9, "field 'y' has the datatype 9, which is not a PointField type (1..8)"),
    ("count", 0, "field 'y' has count 0"),
    ("offset", 2**31, "field 'y' at offset 2147483648 (4 bytes) does not fit the point_step of 20"),
])
def test_point_field_entry_damaged(tmp_path, field, value, phrase):
    def edit(k, d):
        fields = [dict(f) for f in d["fields"]]
        fields[1][field] = value
        return {**d, "fields": fields}
    bag = _cloud_bag(tmp_path, edit)
    _raises(lambda: _featurize(bag), str(bag), "/tactile/points", phrase)


def test_point_cloud_sizes_beyond_uint32_or_negative_are_named():
    from types import SimpleNamespace

    from contacthmm.io.ros_clouds import cloud_points

    fields = [SimpleNamespace(name=n, offset=4 * j, datatype=7, count=1) for j, n in enumerate("xyz")]
    msg = SimpleNamespace(height=-1, width=3, point_step=12, row_step=36, is_bigendian=False, fields=fields,
                          data=bytes(36))
    _raises(lambda: cloud_points(msg, "b.bag: /pc"), "b.bag: /pc: PointCloud2 height", "height is -1",
            "expected an integer from 0 to 4294967295")
    msg.height, msg.width = 1, 2.5
    _raises(lambda: cloud_points(msg, "b.bag: /pc"), "PointCloud2 width", "width is 2.5")


@pytest.mark.parametrize("edit,phrase", [
    (lambda tr: tr["transform"]["translation"].update(y=float("nan")), "translation.y is nan; expected finite"),
    (lambda tr: tr["transform"]["rotation"].update(x=0.0, y=0.0, z=0.0, w=0.0), "the rotation is the zero quaternion"),
    (lambda tr: tr["transform"]["rotation"].update(w=float("inf")), "rotation.w is inf"),
])
def test_tf_transform_damaged_names_topic_and_frames(tmp_path, edit, phrase):
    def tf_edit(j, tr):
        if j == 2:
            edit(tr)
        return tr
    bag = _cloud_bag(tmp_path, tf_edit=tf_edit)
    for read in (lambda: _featurize(bag, pose=("world", "sensor")),
                 lambda: read_rosbag(bag, {"state": {"x": "frame:s.x"}, "action": {"c": "/cmd.data"},
                                           "frames": {"s": {"parent": "world", "child": "sensor"}},
                                           "source": {"clock": "/cmd"}})):
        _raises(read, str(bag), "/tf: transform 'world' -> 'sensor' stamped 100000000 ns", phrase)


def test_tf_rotation_of_huge_components_is_normalised():
    from contacthmm.io.ros_frames import quaternion_to_matrix

    np.testing.assert_allclose(quaternion_to_matrix(np.array([[1e300, 0.0, 0.0, 1e300]])),
                               quaternion_to_matrix(np.array([[1.0, 0.0, 0.0, 1.0]])), atol=1e-15)


def test_msg_definition_files_garbage_and_not_utf8(tmp_path):
    from contacthmm.io.ros_bags import load_msg_types

    f = tmp_path / "defs" / "pkg" / "msg" / "Thing.msg"
    f.parent.mkdir(parents=True)
    f.write_bytes(b"float64 x\n# \xff\n")
    _raises(lambda: load_msg_types(tmp_path / "defs"), str(f), "its text", "UnicodeDecodeError", "UTF-8")
    f.write_bytes(b"float64 x\x00\x01")
    _raises(lambda: load_msg_types(tmp_path / "defs"), str(f), "a NUL byte")
    f.write_text("float64[[ x ]] %%\n")
    _raises(lambda: load_msg_types(tmp_path / "defs"), str(f), "its definitions", "expected ROS .msg / .idl syntax")
