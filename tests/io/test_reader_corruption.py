"""Every reader against damaged files: a valid file written by the real writer (our CSV and
demonstration writers, numpy, h5py, pyarrow laid out as LeRobot writes, the rosbags writers) is
damaged at random -- truncated at any offset, bytes flipped, overwritten, inserted or deleted,
arrays given other dtypes and shapes, HDF5 nodes swapped for groups or 0-d datasets,
attributes and JSON fields replaced -- and each read either returns a valid set or raises
DataError.  No other exception may escape (the command line turns a DataError into one line).

CI runs a few dozen examples per format (the whole file in well under a minute); set
``CONTACTHMM_DEEP=1`` for the deeper profile, ten times as many.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.data.test_data_npz import make_set
from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros1_bag, write_ros2_bag
from contacthmm.data import Trajectory, TrajectorySet, load_npz, read_csv, write_csv
from contacthmm.data.demo_format import (
    Demonstration, DemonstrationSet, load_demos_npz, read_demos_csv, save_demos_npz, write_demos_csv,
)
from contacthmm.errors import DataError
from contacthmm.io import load_map, read_lerobot, read_robomimic, read_rosbag
from contacthmm.lfd.recordings import featurize_folder

DEEP = os.environ.get("CONTACTHMM_DEEP") == "1"


def examples(n: int):
    """``n`` examples in CI, ten times as many in the deep profile."""
    return settings(max_examples=10 * n if DEEP else n, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


# ----------------------------------------------------------------------------- the invariant
def read_or_data_error(read, *args, **kwargs):
    """The read's result, checked valid, or None after a DataError; anything else fails the test."""
    try:
        result = read(*args, **kwargs)
    except DataError as exc:
        assert str(exc).strip(), "a DataError without a message"
        return None
    assert isinstance(result, (TrajectorySet, DemonstrationSet)) and len(result) > 0
    for item in result:
        arrays = ((item.states, item.commands, item.actions) if isinstance(result, TrajectorySet)
                  else (item.inputs, item.outputs))
        for a in arrays:
            assert np.all(np.isfinite(a)), "a read returned a non-finite value"
    return result


# ----------------------------------------------------------------------------- damage
PUNCTUATION = st.sampled_from([b'"', b",", b"\n", b"\r", b"\r\n", b"\xef\xbb\xbf", b"\xff", b"\x00", b"nan",
                               b"1e999", b"-", b" ", b"[", b"{", b"}", b":"])
CHUNK = st.one_of(st.binary(min_size=1, max_size=12), PUNCTUATION)


@st.composite
def damaged(draw, data: bytes) -> bytes:
    """1-3 of: truncate, flip a byte, overwrite, insert, delete; offsets anywhere, with extra weight
    on the first and last 512 bytes (headers, footers, zip and parquet directories)."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        n = len(b)
        if n == 0:
            b += draw(CHUNK)
            continue
        pos = draw(st.one_of(st.integers(0, n - 1), st.integers(0, min(n, 512) - 1),
                             st.integers(max(0, n - 512), n - 1)))
        op = draw(st.sampled_from(["truncate", "flip", "flip", "write", "insert", "delete"]))
        if op == "truncate":
            del b[pos:]
        elif op == "flip":
            b[pos] ^= draw(st.integers(1, 255))
        elif op == "write":
            chunk = draw(CHUNK)
            b[pos:pos + len(chunk)] = chunk
        elif op == "insert":
            b[pos:pos] = draw(CHUNK)
        else:
            del b[pos:pos + draw(st.integers(1, 64))]
    return bytes(b)


JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(), st.text(max_size=8),
              st.sampled_from([0, -1, 1, 2**63, 1e300, "3", "", "\udcff"])),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6)


def json_paths(d, prefix=()):
    yield prefix
    if isinstance(d, dict):
        for k, v in d.items():
            yield from json_paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from json_paths(v, prefix + (i,))


@st.composite
def json_edit(draw, d):
    """A JSON document with one value replaced by anything JSON (or its key deleted)."""
    d = json.loads(json.dumps(d))
    path = draw(st.sampled_from(list(json_paths(d))))
    if not path:
        return draw(JSON_VALUES)
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    if isinstance(parent, dict) and draw(st.booleans()):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(JSON_VALUES)
    return d


@st.composite
def array_edit(draw, a: np.ndarray) -> np.ndarray:
    """The array in another dtype or shape, or another array altogether."""
    op = draw(st.sampled_from(["dtype", "rows", "ravel", "axis", "0-d", "values", "other"]))
    if op == "dtype":
        dtype = draw(st.sampled_from(["U3", "S2", "int8", "int64", "float32", "bool", "complex128", "uint64", "O"]))
        try:
            return a.astype(dtype)
        except (TypeError, ValueError, OverflowError):  # text that is no number: text of another width
            return a.astype("U1")
    if op == "rows":
        return a[:draw(st.integers(0, max(a.shape[0] if a.ndim else 0, 0)))] if a.ndim else a
    if op == "ravel":
        return a.ravel()
    if op == "axis":
        return a[..., None] if draw(st.booleans()) else a[None]
    if op == "0-d":
        return a.ravel()[0] if a.size else np.array(0)
    if op == "values" and a.dtype.kind in "iuf" and a.size:
        b = a.copy()
        b.flat[draw(st.integers(0, a.size - 1))] = draw(st.sampled_from([-1, 0, 2**31, -2**40]
                                                                         + ([np.nan, np.inf, 1e308]
                                                                            if a.dtype.kind == "f" else [])))
        return b
    shape = tuple(draw(st.lists(st.integers(0, 4), max_size=3)))
    return np.asarray(draw(st.sampled_from([np.zeros(shape), np.full(shape, "x"), np.ones(shape, dtype=np.int64)])))


# ----------------------------------------------------------------------------- fixtures
class Files(dict):
    """Relative path -> bytes of a valid source (shown by its names only in a falsifying example)."""

    def __repr__(self):
        return f"Files({sorted(self)})"


def snapshot(root: Path) -> Files:
    root = Path(root)
    if root.is_file():
        return Files({"": root.read_bytes()})
    return Files({p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()})


def restore(files: dict[str, bytes], target: Path) -> Path:
    """A fresh copy of a snapshot at ``target`` (a file when the snapshot is one file)."""
    if target.is_dir():
        shutil.rmtree(target)
    elif target.exists():
        target.unlink()
    if set(files) == {""}:
        target.write_bytes(files[""])
        return target
    for rel, data in files.items():
        (target / rel).parent.mkdir(parents=True, exist_ok=True)
        (target / rel).write_bytes(data)
    return target


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One valid source per format, written by the real writers; their bytes."""
    root = tmp_path_factory.mktemp("valid")
    out = Files()
    same_meta = [Trajectory(id=t.id, states=t.states, state_names=t.state_names, actions=t.actions,
                            action_names=t.action_names, commands=t.commands, command_names=t.command_names,
                            mass=t.mass, meta={"note": np.array(["a,b", '"q"'] + ["ü"] * (len(t) - 2))})
                 for t in make_set()]
    write_csv(same_meta, root / "t.csv")
    out["csv"] = snapshot(root / "t.csv")
    from contacthmm.data import save_npz

    save_npz(make_set(), root / "t.npz")
    out["npz"] = snapshot(root / "t.npz")
    rng = np.random.default_rng(0)
    demos = [Demonstration(f"d{i}", rng.normal(size=(n, 2)), rng.normal(size=(n, 1)), ("f_x", "f_y"), ("v",),
                           {"phase": np.array([str(k % 2) for k in range(n)])}) for i, n in enumerate([4, 3])]
    write_demos_csv(demos, root / "d.csv")
    out["demo_csv"] = snapshot(root / "d.csv")
    save_demos_npz(demos, root / "d.npz")
    out["demo_npz"] = snapshot(root / "d.npz")
    rec = root / "rec"
    rec.mkdir()
    u, v = np.meshgrid(np.linspace(-0.02, 0.02, 4), np.linspace(-0.02, 0.02, 3))
    ref = np.stack([u, v, np.full_like(u, 0.05)], axis=-1)
    clouds = np.repeat(ref[None], 3, axis=0)
    clouds[1:, ..., 2] -= 0.01 * np.exp(-(u ** 2 + v ** 2) / 1e-4)
    np.save(rec / "reference.npy", ref)
    np.savez(rec / "run_a.npz", clouds=clouds, poses=np.eye(4), reference=ref)  # no outputs: like run_b
    np.save(rec / "run_b.npy", clouds)
    np.save(rec / "run_b.poses.npy", np.repeat(np.eye(4)[None], 3, axis=0))
    out["recordings"] = snapshot(rec)
    write_robomimic(root / "rm.hdf5", [3, 4], masses=[0.5, 0.7])
    out["robomimic"] = snapshot(root / "rm.hdf5")
    for version in ("v2.1", "v3.0"):
        write_lerobot(root / version, lerobot_frames([3, 4, 2]), version=version)
        out[version] = snapshot(root / version)
    desc = {"/js": ("sensor_msgs/msg/JointState", [(i * 10**7, {"stamp": i * 10**7, "position": [i / 10, 1.0]})
                                                   for i in range(6)]),
            "/hand": ("std_msgs/msg/Float64", [(i * 10**7 + 5, {"data": i / 7}) for i in range(6)])}
    write_ros1_bag(root / "b.bag", {"/hand": desc["/hand"],
                                    "/cmd": ("std_msgs/msg/Float64", [(i * 10**7, {"data": i / 3}) for i in range(6)])})
    out["ros1"] = snapshot(root / "b.bag")
    for storage in ("sqlite3", "mcap"):
        write_ros2_bag(root / storage, desc, storage=storage)
        out[storage] = snapshot(root / storage)
    return out


@pytest.fixture
def work(tmp_path):
    return tmp_path


RM_MAP = {"state": {"x": "obs/robot0_eef_pos[0]", "*": ["obs/robot0_gripper_qpos"]},
          "action": {"dx": "actions[0]"}, "meta": {"done": "dones", "env": "episode:env_args"},
          "mass": {"episode": "object_mass"}}
LR_MAP = {"state": {"hand": "observation.state[0]", "*": ["observation.start"]}, "command": {"desired": "action[0]"},
          "meta": {"tasks": "episode:tasks"}, "mass": {"feature": "observation.mass"}}
BAG_MAP = {"state": {"hand": "/hand.data", "q": "/js.position[1]"}, "command": {"q0": "/js.position[0]"},
           "source": {"clock": "/js"}}
ROS1_MAP = {"state": {"hand": "/hand.data"}, "command": {"c": "/cmd.data"}, "source": {"clock": "/cmd"}}


# ----------------------------------------------------------------------------- CSV and demonstration files
@examples(40)
@given(data=st.data())
def test_damaged_trajectory_csv(made, work, data):
    path = work / "t.csv"
    path.write_bytes(data.draw(damaged(made["csv"][""])))
    read_or_data_error(read_csv, path)


@examples(30)
@given(data=st.data())
def test_damaged_demonstration_csv(made, work, data):
    path = work / "d.csv"
    path.write_bytes(data.draw(damaged(made["demo_csv"][""])))
    read_or_data_error(read_demos_csv, path)


# ----------------------------------------------------------------------------- npz files
def rewrite_npz(path: Path, original: bytes, draw):
    """Bytes damaged, or one array changed and the file written again by numpy."""
    if draw(st.booleans()):
        path.write_bytes(draw(damaged(original)))
        return
    path.write_bytes(original)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    key = draw(st.sampled_from(sorted(arrays)))
    if draw(st.integers(0, 5)) == 0:
        del arrays[key]
    else:
        arrays[key] = draw(array_edit(arrays[key]))
    (np.savez if draw(st.booleans()) else np.savez_compressed)(path, **arrays)  # pickles an object array


@examples(40)
@given(data=st.data())
def test_damaged_trajectory_npz(made, work, data):
    path = work / "t.npz"
    rewrite_npz(path, made["npz"][""], data.draw)
    read_or_data_error(load_npz, path)


@examples(30)
@given(data=st.data())
def test_damaged_demonstration_npz(made, work, data):
    path = work / "d.npz"
    rewrite_npz(path, made["demo_npz"][""], data.draw)
    read_or_data_error(load_demos_npz, path)


@examples(30)
@given(data=st.data())
def test_damaged_point_cloud_recordings(made, work, data):
    folder = restore(made["recordings"], work / "rec")
    name = data.draw(st.sampled_from(sorted(made["recordings"])))
    path = folder / name
    if name.endswith(".npz"):
        rewrite_npz(path, made["recordings"][name], data.draw)
    elif data.draw(st.booleans()):
        path.write_bytes(data.draw(damaged(made["recordings"][name])))
    else:
        np.save(path, data.draw(array_edit(np.load(path))), allow_pickle=True)
    read_or_data_error(featurize_folder, folder)


# ----------------------------------------------------------------------------- robomimic
def h5_nodes(path):
    names = []
    with h5py.File(path, "r") as fh:
        fh.visit(names.append)
    return sorted(names)


@st.composite
def h5_edit(draw, nodes):
    node = draw(st.sampled_from(nodes))
    op = draw(st.sampled_from(["group", "0-d", "dtype", "shape", "delete", "attr", "mask"]))
    value = draw(st.sampled_from([np.zeros(()), np.zeros((0, 3)), np.zeros((2, 9)), np.full((3,), b"\xff\xfe"),
                                  np.arange(4), np.zeros((3, 2, 2)), np.array([b"x", b"y"]), 2.5, b"\xff", "a",
                                  -1, 2**40, np.array([1, 2])]))
    return node, op, value


def apply_h5(path, edit):
    node, op, value = edit
    with h5py.File(path, "r+") as fh:
        parent, _, leaf = node.rpartition("/")
        g = fh[parent] if parent else fh
        if op == "attr":
            target = fh[node]
            key = next(iter(target.attrs), "num_samples") if len(target.attrs) else "num_samples"
            target.attrs[key] = value
            return
        if op == "mask":
            if "mask" in fh:
                del fh["mask"]
            fh.create_dataset("mask/train", data=np.array([b"demo_0", b"\xc3("]))
            return
        old = fh[node]
        data = old[()] if isinstance(old, h5py.Dataset) else None
        del g[leaf]
        if op == "delete":
            return
        if op == "group":
            g.create_group(leaf)
        elif op == "0-d":
            g.create_dataset(leaf, data=1.5)
        elif op == "dtype" and data is not None:
            g.create_dataset(leaf, data=np.asarray(data).astype("S4") if np.asarray(data).dtype.kind != "S"
                             else np.zeros(3))
        else:
            g.create_dataset(leaf, data=np.asarray(value) if not isinstance(value, (str, bytes)) else value)


@examples(40)
@given(data=st.data())
def test_damaged_robomimic_file(made, work, data):
    path = restore(made["robomimic"], work / "rm.hdf5")
    if data.draw(st.integers(0, 2)) == 0:
        path.write_bytes(data.draw(damaged(made["robomimic"][""])))
    else:
        apply_h5(path, data.draw(h5_edit(h5_nodes(path))))
    filter_key = data.draw(st.sampled_from([None, "train"]))
    read_or_data_error(read_robomimic, path, RM_MAP, filter_key=filter_key)


# ----------------------------------------------------------------------------- LeRobot
def lerobot_edit(folder: Path, files: dict, draw):
    name = draw(st.sampled_from(sorted(files)))
    path = folder / name
    kind = draw(st.sampled_from(["bytes", "json", "parquet"]))
    if kind == "json" and name.endswith(".json"):
        path.write_text(json.dumps(draw(json_edit(json.loads(files[name])))))
    elif kind == "json" and name.endswith(".jsonl"):
        lines = files[name].decode().splitlines()
        i = draw(st.integers(0, len(lines) - 1))
        lines[i] = json.dumps(draw(json_edit(json.loads(lines[i]))))
        path.write_text("\n".join(lines) + "\n")
    elif kind == "parquet" and name.endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        col = draw(st.sampled_from(table.column_names))
        i = table.column_names.index(col)
        n = table.num_rows
        change = draw(st.sampled_from(["drop", "text", "null", "float", "rows", "list"]))
        if change == "drop":
            table = table.remove_column(i)
        elif change == "rows":
            table = table.slice(0, draw(st.integers(0, n)))
        else:
            new = {"text": pa.array(["x"] * n), "null": pa.nulls(n, pa.int64()),
                   "float": pa.array(np.linspace(0.5, 2.5, n)),
                   "list": pa.array([[1.0, 2.0]] * n, type=pa.list_(pa.float64()))}[change]
            table = table.set_column(i, col, new)
        pq.write_table(table, path)
    else:
        path.write_bytes(draw(damaged(files[name])))


@examples(30)
@given(data=st.data())
def test_damaged_lerobot_v2(made, work, data):
    folder = restore(made["v2.1"], work / "ds")
    lerobot_edit(folder, made["v2.1"], data.draw)
    read_or_data_error(read_lerobot, folder, LR_MAP)


@examples(30)
@given(data=st.data())
def test_damaged_lerobot_v3(made, work, data):
    folder = restore(made["v3.0"], work / "ds")
    lerobot_edit(folder, made["v3.0"], data.draw)
    read_or_data_error(read_lerobot, folder, LR_MAP)


# ----------------------------------------------------------------------------- ROS bags
@examples(40)
@given(data=st.data())
def test_damaged_ros_bags(made, work, data):
    kind = data.draw(st.sampled_from(["ros1", "sqlite3", "mcap"]))
    files = made[kind]
    target = restore(files, work / ("b.bag" if kind == "ros1" else "bag"))
    name = data.draw(st.sampled_from(sorted(files)))
    (target / name if name else target).write_bytes(data.draw(damaged(files[name])))
    read_or_data_error(read_rosbag, target, ROS1_MAP if kind == "ros1" else BAG_MAP)


# ----------------------------------------------------------------------------- import maps
MAP_TEXT = """[state]
x = "obs/robot0_eef_pos[0]"
"*" = ["obs/robot0_gripper_qpos"]
[action]
dx = { field = "actions[0]", scale = 0.5 }
[meta]
env = "episode:env_args"
[mass]
episode = "object_mass"
[source]
filter_key = "train"
"""


@examples(30)
@given(data=st.data())
def test_damaged_map_files(made, work, data):
    hdf5 = restore(made["robomimic"], work / "rm.hdf5")
    path = work / "MAP.toml"
    path.write_bytes(data.draw(damaged(MAP_TEXT.encode())))
    try:
        m = load_map(path)
    except DataError:
        return
    read_or_data_error(read_robomimic, hdf5, m)


@examples(40)
@given(data=st.data())
def test_map_values_of_any_type(made, work, data):
    """Any value anywhere in a map (as a dict, and so as any TOML can give) -- including every
    reader's [source] options -- is a DataError or a valid read."""
    reader, source, base, options = data.draw(st.sampled_from([
        (read_robomimic, "robomimic", RM_MAP, ("filter_key", "demos")),
        (read_lerobot, "v3.0", LR_MAP, ("episodes",)),
        (read_rosbag, "sqlite3", BAG_MAP, ("clock", "time", "split", "split_gap", "hold")),
    ]))
    m = json.loads(json.dumps(base))
    m.setdefault("source", {})[data.draw(st.sampled_from(options))] = data.draw(JSON_VALUES)
    m = data.draw(json_edit(m)) if data.draw(st.booleans()) else m
    target = restore(made[source], work / ("rm.hdf5" if source == "robomimic" else "src"))
    read_or_data_error(reader, target, m)


# ----------------------------------------------------------------------------- model files
@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    import warnings

    from contacthmm.lfd import GaussianHMM
    from contacthmm.model_files import save_model

    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # two EM iterations: a convergence warning, beside the point here
        m = GaussianHMM(2, max_iter=2, random_state=1).fit([np.cumsum(rng.normal(size=(20, 2)), axis=0)
                                                             for _ in range(2)])
    path = tmp_path_factory.mktemp("model") / "m.json"
    save_model(m, path)
    return path.read_bytes()


@examples(30)
@given(data=st.data())
def test_damaged_model_file_bytes(model_file, work, data):
    """The field-by-field property test (tests/models) edits the JSON; this damages its bytes."""
    from contacthmm.errors import ModelFileError
    from contacthmm.model_files import load_model

    path = work / "m.json"
    path.write_bytes(data.draw(damaged(model_file)))
    try:
        model = load_model(path)
    except ModelFileError as exc:
        assert str(path) in str(exc)
        return
    assert np.all(np.isfinite(model.means_))


def test_the_undamaged_sources_read(made, work):
    """Each fixture is valid as written: the damage, not the fixture, is what the tests vary."""
    assert len(read_csv(restore(made["csv"], work / "t.csv"))) == 3
    assert len(load_npz(restore(made["npz"], work / "t.npz"))) == 3
    assert len(read_demos_csv(restore(made["demo_csv"], work / "d.csv"))) == 2
    assert len(load_demos_npz(restore(made["demo_npz"], work / "d.npz"))) == 2
    assert featurize_folder(restore(made["recordings"], work / "rec")).ids == ["run_a", "run_b"]
    assert len(read_robomimic(restore(made["robomimic"], work / "rm.hdf5"), RM_MAP, filter_key="train")) == 1
    for version in ("v2.1", "v3.0"):
        assert len(read_lerobot(restore(made[version], work / version), LR_MAP)) == 3
    assert len(read_rosbag(restore(made["ros1"], work / "b.bag"), ROS1_MAP)) == 1
    for storage in ("sqlite3", "mcap"):
        assert len(read_rosbag(restore(made[storage], work / storage), BAG_MAP)) == 1


# ----------------------------------------------------------------------------- tactile clouds in bags
CLOUD_TOPIC = "/tactile/points"
CLOUD_MAP = {"state": {"hand": "/hand.data", "sx": "frame:sensor.x", "qw": "frame:sensor.qw"},
             "command": {"c": "/cmd.data"}, "frames": {"sensor": {"parent": "world", "child": "sensor"}},
             "source": {"clock": "/cmd"}}


def cloud_fields(h=2, w=3, k=0) -> dict:
    """A small float32 PointCloud2 (x, y, z, intensity; 4 bytes of padding per point), pressed in from k = 2."""
    y, x = np.mgrid[0:h, 0:w] * 0.004
    z = np.full((h, w), 0.05) - (0.004 if k >= 2 else 0.0) * np.exp(-(x ** 2 + y ** 2) / 2e-5)
    rec = np.zeros((h, w), dtype=np.dtype({"names": list("xyz") + ["i"], "formats": ["<f4"] * 4,
                                          "offsets": [0, 4, 8, 12], "itemsize": 20}))
    rec["x"], rec["y"], rec["z"], rec["i"] = x, y, z, 7.0
    fields = [{"name": n, "offset": 4 * j, "datatype": 7, "count": 1} for j, n in enumerate(["x", "y", "z", "i"])]
    return {"height": h, "width": w, "fields": fields, "is_bigendian": False, "point_step": 20, "row_step": 20 * w,
            "data": rec.view(np.uint8).tobytes(), "is_dense": False}


def cloud_recording(cloud_edit=None, tf_edit=None, frames=4) -> dict:
    """Clouds at 10 Hz, /tf world -> sensor at 20 Hz, /cmd and /hand (Float64) at 25 Hz; the edits
    change the message dicts (cloud k, transform k) before they are written."""
    from tests.io._ros_writers import MS, header, transform

    clouds = []
    for k in range(frames):
        d = dict(cloud_fields(k=k), header=header((100 + 100 * k) * MS, "sensor"))
        clouds.append(((100 + 100 * k) * MS, cloud_edit(k, d) if cloud_edit else d))
    tf = []
    for j, t in enumerate(range(0, 100 * frames + 151, 50)):
        tr = transform("world", "sensor", t * MS, (0.1, t / 1e3, 0.0))
        tf.append((t * MS, {"transforms": [tf_edit(j, tr) if tf_edit else tr]}))
    return {CLOUD_TOPIC: ("sensor_msgs/msg/PointCloud2", clouds), "/tf": ("tf2_msgs/msg/TFMessage", tf),
            "/cmd": ("std_msgs/msg/Float64", [(t * MS, {"data": t / 1e3}) for t in range(0, 100 * frames + 151, 40)]),
            "/hand": ("std_msgs/msg/Float64", [(t * MS + 7, {"data": t / 7e3})
                                              for t in range(0, 100 * frames + 151, 40)])}


def write_cloud_bag(kind: str, target: Path, recording) -> Path:
    from tests.io._ros_writers import write_mcap, write_ros1, write_ros2

    if kind == "mcap-file":
        return write_mcap(target.with_suffix(".mcap"), recording)
    if kind == "ros1":
        return write_ros1(target.with_suffix(".bag"), recording)
    return write_ros2(target, recording)


def featurize(bag):
    from contacthmm.lfd.bag_recordings import featurize_bags

    return featurize_bags(bag, CLOUD_TOPIC, reference_frames=1, pose=("world", "sensor"), outputs={"v": "/cmd.data"})


@pytest.fixture(scope="module")
def cloud_bags(tmp_path_factory):
    """The tactile recording as a single .mcap file, a ROS 1 bag and a ROS 2 sqlite3 folder: their bytes."""
    root = tmp_path_factory.mktemp("clouds")
    return {kind: snapshot(write_cloud_bag(kind, root / kind, cloud_recording()))
            for kind in ("mcap-file", "ros1", "sqlite3")}


def restore_bag(files, work: Path, kind: str) -> Path:
    return restore(files, work / {"mcap-file": "b.mcap", "ros1": "b.bag"}.get(kind, "b"))


def test_the_undamaged_cloud_bags_read(cloud_bags, work):
    for kind, files in cloud_bags.items():
        demos = read_or_data_error(featurize, restore_bag(files, work, kind))
        assert demos is not None and len(demos[0]) == 4
        assert demos[0].meta["in_contact"].tolist() == ["0", "0", "1", "1"]
    trajs = read_or_data_error(read_rosbag, restore_bag(cloud_bags["mcap-file"], work, "mcap-file"), CLOUD_MAP)
    assert trajs is not None and len(trajs[0]) > 10


@examples(40)
@given(data=st.data())
def test_damaged_cloud_bag_bytes(cloud_bags, work, data):
    """Bytes of a single .mcap file, a ROS 1 bag or a ROS 2 bag's database damaged: featurize_bags and
    (on the .mcap file) read_rosbag with [frames] each give a valid set or one DataError."""
    kind = data.draw(st.sampled_from(sorted(cloud_bags)))
    files = cloud_bags[kind]
    target = restore_bag(files, work, kind)
    name = data.draw(st.sampled_from(sorted(files)))
    (target / name if name else target).write_bytes(data.draw(damaged(files[name])))
    read_or_data_error(featurize, target)
    if kind == "mcap-file":
        read_or_data_error(read_rosbag, target, CLOUD_MAP)


U32 = st.one_of(st.integers(0, 64), st.sampled_from([2**31 - 1, 2**31, 2**32 - 1, 2**16]))
FIELD_EDITS = st.fixed_dictionaries({}, optional={
    "name": st.sampled_from(["x", "y", "z", "i", "", "X", "xyz"]), "offset": U32,
    "datatype": st.integers(0, 255), "count": U32})
CLOUD_EDITS = st.fixed_dictionaries({}, optional={
    "height": U32, "width": U32, "point_step": U32, "row_step": U32, "is_bigendian": st.booleans(),
    "data": st.sampled_from(["truncate", "extend", "empty", "nan", "inf"]),
    "fields": st.one_of(st.just([]), st.lists(st.tuples(st.integers(0, 3), FIELD_EDITS), min_size=1, max_size=3))})
TF_EDITS = st.fixed_dictionaries({}, optional={
    "x": st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -0.0]), "qw": st.sampled_from([0.0, np.nan, np.inf, -1.0]),
    "qx": st.sampled_from([0.0, np.nan, 1e300]), "child": st.sampled_from(["world", "", "/sensor", "sensor"]),
    "parent": st.sampled_from(["sensor", "", "world2"]), "sec": st.sampled_from([0, 2**31 - 1])})


def apply_cloud_edit(edit: dict, d: dict) -> dict:
    d = dict(d)
    for k in ("height", "width", "point_step", "row_step", "is_bigendian"):
        if k in edit:
            d[k] = edit[k]
    data = np.frombuffer(d["data"], dtype=np.uint8).copy()
    op = edit.get("data")
    if op == "truncate":
        data = data[: len(data) // 2 + 1]
    elif op == "extend":
        data = np.concatenate([data, np.full(37, 0xEE, np.uint8)])
    elif op == "empty":
        data = data[:0]
    elif op in ("nan", "inf"):
        data.view("<f4")[::5] = np.nan if op == "nan" else np.inf  # every x
    d["data"] = data.tobytes()
    if "fields" in edit:
        fields = [dict(f) for f in d["fields"]]
        d["fields"] = [] if not edit["fields"] else fields
        for j, change in edit["fields"]:
            if fields:
                fields[j].update(change)
    return d


def apply_tf_edit(edit: dict, tr: dict) -> dict:
    tr = json.loads(json.dumps(tr))
    if "x" in edit:
        tr["transform"]["translation"]["x"] = edit["x"]
    for q in ("qw", "qx"):
        if q in edit:
            tr["transform"]["rotation"][q[1]] = edit[q]
    if "child" in edit:
        tr["child_frame_id"] = edit["child"]
    if "parent" in edit:
        tr["header"]["frame_id"] = edit["parent"]
    if "sec" in edit:
        tr["header"]["stamp"]["sec"] = edit["sec"]
    return tr


@examples(40)
@given(data=st.data())
def test_cloud_and_tf_messages_changed_before_writing(work, data):
    """PointCloud2 layouts (point_step, width, height, row_step, fields' datatype / offset / count / name,
    the data) and /tf transforms (non-finite, zero rotations, loops, renamed frames) changed in the
    messages before the real writers write them: each read is a valid set or one DataError."""
    kind = data.draw(st.sampled_from(["mcap-file", "ros1", "sqlite3"]))
    which = data.draw(st.sampled_from(["all", "one"]))
    cloud = data.draw(CLOUD_EDITS)
    tf = data.draw(TF_EDITS)
    cloud_edit = (lambda k, d: apply_cloud_edit(cloud, d) if which == "all" or k == 1 else d) if cloud else None
    tf_edit = (lambda j, tr: apply_tf_edit(tf, tr) if which == "all" or j == 3 else tr) if tf else None
    import tempfile

    bag = write_cloud_bag(kind, Path(tempfile.mkdtemp(dir=work)) / "bag", cloud_recording(cloud_edit, tf_edit))
    read_or_data_error(featurize, bag)
    if kind == "mcap-file":
        read_or_data_error(read_rosbag, bag, CLOUD_MAP)


@examples(30)
@given(h=st.integers(-3, 2**32 + 1), w=st.integers(-3, 2**32 + 1), step=st.integers(-5, 2**32 + 1),
       row=st.integers(-5, 2**33), offset=st.integers(-8, 40), count=st.integers(-1, 3),
       datatype=st.integers(-1, 9), nbytes=st.sampled_from([0, 1, 119, 120, 121, 10**4]))
def test_cloud_layout_values_beyond_the_message_types(h, w, step, row, offset, count, datatype, nbytes):
    """Decoders may hand over any integer (negative, beyond uint32): cloud_points gives points whose
    layout fits the buffer or one DataError naming the topic and the field, and never allocates
    beyond the buffer it was given."""
    from types import SimpleNamespace

    from contacthmm.io.ros_clouds import cloud_points

    fields = [SimpleNamespace(name=n, offset=o, datatype=7, count=1) for n, o in (("x", 0), ("y", 4), ("z", 8))]
    fields[2] = SimpleNamespace(name="z", offset=offset, datatype=datatype, count=count)
    msg = SimpleNamespace(height=h, width=w, point_step=step, row_step=row, is_bigendian=False, fields=fields,
                          data=bytes(nbytes))
    try:
        pts = cloud_points(msg, "b.mcap: /tactile/points")
    except DataError as exc:
        assert "b.mcap: /tactile/points" in str(exc)
        return
    assert pts.shape[-1] == 3 and pts.size // 3 * max(step, 1) <= nbytes
