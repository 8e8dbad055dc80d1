"""A LeRobot v3.0 dataset of N frames of the pushing columns, written with pyarrow, streamed.

The data set the streamed fits are measured on (10^6, 10^7 and 10^8 frames): episodes of the
pushing experiment (state ``hand``, ``box``; command ``desired``; a per-frame ``mass``) in the
v3.0 layout LeRobot writes and ``contacthmm.io.lerobot`` reads -- ``meta/info.json``, data files
``data/chunk-XXX/file-YYY.parquet`` of several whole episodes each (fixed-size float32 list
columns, row groups of ``row_group_frames`` frames), the episode table
``meta/episodes/chunk-000/file-000.parquet`` and ``meta/tasks.parquet``.

The episodes are a pool of simulated pushes (``contacthmm.sim.push``, seeded: five masses,
five box placements, 241 to 529 frames) taken in turn, each with its own sensor noise drawn from a generator
seeded by the data file's index; a file is generated, written and dropped before the next, so
writing 10^8 frames holds one file's frames (``file_frames``) in memory, not the data set.

Import map: :data:`MAP` (``write_map`` writes it as TOML).

Run:  python benchmarks/stream_data.py OUT_FOLDER --frames 10000000 [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: The import map of the data set (``contacthmm import lerobot OUT --map MAP.toml``).
MAP = {
    "state": {"hand": "observation.state[0]", "box": "observation.state[1]"},
    "command": {"desired": "action"},
    "mass": {"feature": "observation.mass"},
}
MAP_TOML = """[state]
hand = "observation.state[0]"
box = "observation.state[1]"

[command]
desired = "action"

[mass]
feature = "observation.mass"
"""
FPS = 30
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [2], "names": ["hand", "box"]},
    "action": {"dtype": "float32", "shape": [1], "names": ["desired"]},
    "observation.mass": {"dtype": "float32", "shape": [1], "names": None},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: Sensor noise (m) added to every frame's hand and box positions, on top of the pool's own.
FRAME_NOISE = 2e-4


def push_pool(seed: int = 0) -> list[dict]:
    """The simulated pushes the episodes are drawn from: float64 arrays per push."""
    from contacthmm.sim.push import simulate_push

    rng = np.random.default_rng(seed)
    pool = []
    for mass in (0.1, 0.6, 1.1, 1.6, 2.1):
        for box in (0.10, 0.12, 0.14, 0.16, 0.18):
            # 240 to 528 steps, 8 to 18 s at 30 frames per second: the length of a recorded
            # LeRobot episode, so that 10^8 frames are some 260,000 episodes (not millions)
            t = simulate_push(mass=mass, box_start=box, n_steps=240 + 12 * len(pool), rng=rng)
            pool.append({"states": t.states, "desired": t.commands[:, 0], "mass": mass})
    return pool


def _episode_plan(frames: int, pool: list[dict]) -> list[int]:
    """The length of every episode: the pool's pushes in turn, the last one cut to fill ``frames``
    exactly (never below 2 frames, a trajectory's least)."""
    lengths, total, k = [], 0, 0
    while total < frames:
        n = min(len(pool[k % len(pool)]["states"]), frames - total)
        if n < 2:  # too short to be an episode: give its frames to the one before
            lengths[-1] += n
        else:
            lengths.append(n)
        total += n
        k += 1
    return lengths


def write_dataset(root, frames: int, *, seed: int = 0, file_frames: int = 1_000_000,
                  row_group_frames: int = 100_000) -> dict:
    """Write the data set; returns its ``info.json`` content.

    Parameters
    ----------
    root : path-like
        The folder to create (must not exist or be empty).
    frames : int
        Total frames (>= 2).
    seed : int
        Seed of the pool and the noise; the same seed writes the same bytes of data.
    file_frames : int
        Frames per data file, at most (whole episodes; one episode longer than this is a file alone).
    row_group_frames : int
        Frames per parquet row group.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise SystemExit(f"{root}: the folder exists and is not empty")
    if frames < 2:
        raise SystemExit("--frames must be at least 2 (one episode of one action)")
    pool = push_pool(seed)
    lengths = _episode_plan(frames, pool)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    data_path = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    chunks_size = 1000
    meta_schema = pa.schema([("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
                             ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
                             ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64())])
    meta_writer = pq.ParquetWriter(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet", meta_schema)
    episode, index, n_files = 0, 0, 0
    while episode < len(lengths):
        first = episode
        count = 0
        while episode < len(lengths) and (episode == first or count + lengths[episode] <= file_frames):
            count += lengths[episode]
            episode += 1
        chunk_index, file_index = divmod(n_files, chunks_size)
        rel = data_path.format(chunk_index=chunk_index, file_index=file_index)
        rng = np.random.default_rng([seed, n_files])
        table = _file_table(pa, pool, lengths, first, episode, index, rng)
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path, row_group_size=row_group_frames, compression="snappy")
        starts = index + np.concatenate([[0], np.cumsum(lengths[first:episode])[:-1]])
        eps = np.arange(first, episode)
        meta_writer.write_table(pa.table({
            "episode_index": eps, "tasks": [["push the box"]] * len(eps), "length": lengths[first:episode],
            "data/chunk_index": np.full(len(eps), chunk_index), "data/file_index": np.full(len(eps), file_index),
            "dataset_from_index": starts, "dataset_to_index": starts + np.asarray(lengths[first:episode]),
        }, schema=meta_schema))
        index += count
        n_files += 1
        del table
    meta_writer.close()
    pq.write_table(pa.table({"task_index": [0], "task": ["push the box"]}), root / "meta" / "tasks.parquet")
    info = {"codebase_version": "v3.0", "robot_type": "pushing_hand", "total_episodes": len(lengths),
            "total_frames": int(index), "total_tasks": 1, "chunks_size": chunks_size, "fps": FPS,
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "splits": {"train": f"0:{len(lengths)}"},
            "data_path": data_path, "video_path": None, "features": FEATURES}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return info


def _file_table(pa, pool, lengths, first, stop, index, rng):
    """The frames of episodes first..stop-1 as one data file's table."""
    parts = {"state": [], "desired": [], "mass": [], "frame": [], "episode": []}
    for e in range(first, stop):
        push = pool[e % len(pool)]
        n = lengths[e]
        parts["state"].append(push["states"][:n] + FRAME_NOISE * rng.standard_normal((n, 2)))
        parts["desired"].append(push["desired"][:n])
        parts["mass"].append(np.full(n, push["mass"]))
        parts["frame"].append(np.arange(n))
        parts["episode"].append(np.full(n, e))
    state = np.concatenate(parts["state"]).astype(np.float32)
    frame = np.concatenate(parts["frame"]).astype(np.int64)
    return pa.table({
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), 2),
        "action": pa.array(np.concatenate(parts["desired"]).astype(np.float32)),
        "observation.mass": pa.array(np.concatenate(parts["mass"]).astype(np.float32)),
        "timestamp": pa.array((frame / FPS).astype(np.float32)),
        "frame_index": pa.array(frame),
        "episode_index": pa.array(np.concatenate(parts["episode"]).astype(np.int64)),
        "index": pa.array(np.arange(index, index + len(frame), dtype=np.int64)),
        "task_index": pa.array(np.zeros(len(frame), dtype=np.int64)),
    })


def write_map(path) -> Path:
    """Write :data:`MAP` as a ``MAP.toml`` file."""
    path = Path(path)
    path.write_text(MAP_TOML, encoding="utf-8")
    return path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the dataset folder to create")
    parser.add_argument("--frames", type=int, default=1_000_000, help="total frames (10^6, 10^7, 10^8)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--file-frames", type=int, default=1_000_000, help="frames per data file, at most")
    parser.add_argument("--row-group-frames", type=int, default=100_000, help="frames per parquet row group")
    args = parser.parse_args(argv)
    info = write_dataset(args.out, args.frames, seed=args.seed, file_frames=args.file_frames,
                         row_group_frames=args.row_group_frames)
    write_map(Path(args.out) / "MAP.toml")
    print(f"wrote {info['total_frames']} frames in {info['total_episodes']} episodes to {args.out} "
          f"(map: {Path(args.out) / 'MAP.toml'})")


if __name__ == "__main__":
    main()
