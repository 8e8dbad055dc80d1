"""Write real source files in the layouts the importers read, with the real writers.

LeRobot: as LeRobot's own writer lays them out (meta/info.json, parquet data files with one
row per frame, fixed-size float32 list columns for vector features; v2.1 with one file per
episode and meta/episodes.jsonl + tasks.jsonl, v3.0 with several episodes per file and
meta/episodes/chunk-XXX/file-XXX.parquet + meta/tasks.parquet).  robomimic: data/demo_<i>
with obs, next_obs, actions and attributes.  ROS bags: the rosbags writers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def lerobot_frames(lengths, seed=0, mass=None):
    """Per-episode feature arrays: observation.state (3,), action (2,), observation.mass (1,),
    observation.start (1,) -- float32 as LeRobot stores them."""
    rng = np.random.default_rng(seed)
    eps = []
    for e, n in enumerate(lengths):
        m = np.float32(round(0.1 + 0.2 * e, 12) if mass is None else mass[e])
        eps.append({
            "observation.state": rng.normal(size=(n, 3)).astype(np.float32),
            "action": np.cumsum(rng.normal(size=(n, 2)), axis=0).astype(np.float32),
            "observation.mass": np.full((n, 1), m, dtype=np.float32),
            "observation.start": np.full((n, 1), np.float32(e / 10), dtype=np.float32),
        })
    return eps


LEROBOT_FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [3], "names": ["hand", "box", "z.pos"]},
    "action": {"dtype": "float32", "shape": [2], "names": {"motors": ["desired", "grip"]}},
    "observation.mass": {"dtype": "float32", "shape": [1], "names": None},
    "observation.start": {"dtype": "float32", "shape": [1], "names": None},
    "observation.images.top": {"dtype": "video", "shape": [8, 8, 3], "names": ["height", "width", "channels"]},
}


def _frame_table(pa, episodes, first_episode, first_index, fps, tasks_of, fixed=True):
    cols = {k: [] for k in ("observation.state", "action", "observation.mass", "observation.start")}
    ts, fi, ei, ix, ti = [], [], [], [], []
    index = first_index
    for k, ep in enumerate(episodes):
        e = first_episode + k
        n = ep["observation.state"].shape[0]
        for key in cols:
            cols[key].append(ep[key])
        ts.append(np.arange(n, dtype=np.float32) / np.float32(fps))
        fi.append(np.arange(n))
        ei.append(np.full(n, e))
        ix.append(np.arange(index, index + n))
        ti.append(np.full(n, tasks_of(e)))
        index += n
    arrays = {}
    for key, parts in cols.items():
        arr = np.concatenate(parts)
        if arr.shape[1] == 1:  # shape [1]: a plain value column, as LeRobot writes it
            arrays[key] = pa.array(arr[:, 0], type=pa.float32())
        elif fixed:
            arrays[key] = pa.FixedSizeListArray.from_arrays(pa.array(arr.ravel(), type=pa.float32()), arr.shape[1])
        else:  # older writers: a variable-size list column
            arrays[key] = pa.array(arr.tolist(), type=pa.list_(pa.float32()))
    arrays["timestamp"] = pa.array(np.concatenate(ts), type=pa.float32())
    for key, parts in (("frame_index", fi), ("episode_index", ei), ("index", ix), ("task_index", ti)):
        arrays[key] = pa.array(np.concatenate(parts).astype(np.int64), type=pa.int64())
    return pa.table(arrays), index


def write_lerobot(root, episodes, *, version="v3.0", episodes_per_file=2, fps=30, features=None,
                  episode_extra=None, fixed=True):
    """Write ``episodes`` (list of feature dicts) as a LeRobotDataset at ``root``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    task_names = ["push the box", "lift the box"]
    tasks_of = lambda e: e % 2  # noqa: E731
    feats = dict(features or LEROBOT_FEATURES)
    feats.update(DEFAULT_FEATURES)
    total = sum(ep["observation.state"].shape[0] for ep in episodes)
    info = {
        "codebase_version": version, "robot_type": "test_robot", "total_episodes": len(episodes),
        "total_frames": total, "total_tasks": len(task_names), "chunks_size": 1000, "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"}, "features": feats,
    }
    extra = episode_extra or (lambda e: {})
    if version.startswith("v2"):
        info.update(total_videos=0, total_chunks=1, video_path=None,
                    data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet")
        index = 0
        lines = []
        for e, ep in enumerate(episodes):
            table, index = _frame_table(pa, [ep], e, index, fps, tasks_of, fixed)
            path = root / info["data_path"].format(episode_chunk=e // 1000, episode_index=e)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            lines.append(json.dumps({"episode_index": e, "tasks": [task_names[tasks_of(e)]],
                                     "length": ep["observation.state"].shape[0], **extra(e)}))
        (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
        (root / "meta" / "tasks.jsonl").write_text(
            "\n".join(json.dumps({"task_index": i, "task": t}) for i, t in enumerate(task_names)) + "\n")
    else:
        info.update(data_files_size_in_mb=100, video_files_size_in_mb=200, video_path=None,
                    data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
        index = 0
        meta_rows = []
        for f, start in enumerate(range(0, len(episodes), episodes_per_file)):
            group = episodes[start:start + episodes_per_file]
            first = index
            table, index = _frame_table(pa, group, start, index, fps, tasks_of, fixed)
            path = root / info["data_path"].format(chunk_index=0, file_index=f)
            path.parent.mkdir(parents=True, exist_ok=True)
            writer = pq.ParquetWriter(path, schema=table.schema, compression="snappy", use_dictionary=True)
            writer.write_table(table)
            writer.close()
            for k, ep in enumerate(group):
                n = ep["observation.state"].shape[0]
                meta_rows.append({
                    "episode_index": start + k, "tasks": [task_names[tasks_of(start + k)]], "length": n,
                    "data/chunk_index": 0, "data/file_index": f,
                    "dataset_from_index": first, "dataset_to_index": first + n,
                    "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                    "stats/observation.state/mean": ep["observation.state"].mean(axis=0).tolist(),
                    **extra(start + k),
                })
                first += n
        path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(meta_rows), path, compression="snappy")
        pq.write_table(pa.table({"task_index": list(range(len(task_names))), "task": task_names}),
                       root / "meta" / "tasks.parquet")
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return root


def write_robomimic(path, lengths, *, seed=0, next_obs=True, masses=None, env_kwargs=None):
    """A robomimic-layout file; returns the per-demo arrays written.  ``env_kwargs`` goes into
    ``data.attrs["env_args"]`` (robosuite's, e.g. ``{"control_freq": 20}``)."""
    import h5py

    rng = np.random.default_rng(seed)
    demos = {}
    with h5py.File(path, "w") as fh:
        data = fh.create_group("data")
        data.attrs["total"] = int(sum(lengths))
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": dict(env_kwargs or {})})
        # written out of numeric order on purpose: demo_10 before demo_2 in name order
        order = list(range(len(lengths)))[::-1]
        for i in order:
            n = lengths[i]
            g = data.create_group(f"demo_{i}")
            eef = rng.normal(size=(n + 1, 3))
            grip = rng.normal(size=(n + 1, 2))
            act = rng.normal(size=(n, 7))
            g.create_dataset("obs/robot0_eef_pos", data=eef[:-1])
            g.create_dataset("obs/robot0_gripper_qpos", data=grip[:-1])
            if next_obs:
                g.create_dataset("next_obs/robot0_eef_pos", data=eef[1:])
                g.create_dataset("next_obs/robot0_gripper_qpos", data=grip[1:])
            g.create_dataset("actions", data=act)
            g.create_dataset("rewards", data=np.zeros(n))
            g.create_dataset("dones", data=np.r_[np.zeros(n - 1), 1].astype(np.int64))
            g.create_dataset("states", data=rng.normal(size=(n, 5)))
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = "<mujoco/>"
            if masses is not None:
                g.attrs["object_mass"] = masses[i]
            demos[f"demo_{i}"] = dict(eef=eef, grip=grip, act=act)
        mask = fh.create_group("mask")
        mask.create_dataset("train", data=np.array([f"demo_{i}".encode() for i in range(0, len(lengths), 2)]))
        mask.create_dataset("valid", data=np.array([f"demo_{i}".encode() for i in range(1, len(lengths), 2)]))
    return demos


def write_ros2_bag(path, series, *, storage="sqlite3"):
    """A ROS 2 bag; ``series`` maps topic -> (msgtype, [(time_ns, message kwargs), ...])."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        for topic, (msgtype, msgs) in series.items():
            conn = w.add_connection(topic, msgtype, typestore=ts)
            for t, kwargs in msgs:
                w.write(conn, int(t), ts.serialize_cdr(_message(ts, msgtype, kwargs), msgtype))
    return Path(path)


def write_ros1_bag(path, series):
    """A ROS 1 bag with the same ``series`` description."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(Path(path)) as w:
        for topic, (msgtype, msgs) in series.items():
            conn = w.add_connection(topic, msgtype, typestore=ts)
            for t, kwargs in msgs:
                w.write(conn, int(t), ts.serialize_ros1(_message(ts, msgtype, kwargs), msgtype))
    return Path(path)


def _message(ts, msgtype, kwargs):
    if msgtype == "sensor_msgs/msg/JointState":
        Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
        stamp = kwargs["stamp"]
        return ts.types[msgtype](
            header=Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="base"),
            name=[f"j{i}" for i in range(len(kwargs["position"]))],
            position=np.asarray(kwargs["position"], dtype=np.float64),
            velocity=np.zeros(0), effort=np.zeros(0))
    return ts.types[msgtype](**kwargs)
