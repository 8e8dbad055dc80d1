"""The benchmark's LeRobot v3.0 writer: ``contacthmm import`` and the chunked source read it alike."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.data.npz_format import load_npz
from contacthmm.data.trajectory import TrajectorySet
from contacthmm.stream import LeRobotSource

_SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "stream_data.py"


def _module():
    spec = importlib.util.spec_from_file_location("stream_data", _SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    sd = _module()
    root = tmp_path_factory.mktemp("bench") / "push-v3"
    info = sd.write_dataset(root, 10_000, seed=0, file_frames=3_000, row_group_frames=1_000)
    return sd, root, sd.write_map(root.parent / "MAP.toml"), info


def test_import_and_source_read_the_same_trajectories(dataset, tmp_path, capsys):
    _, root, map_path, info = dataset
    assert info["total_frames"] == 10_000 and len(list((root / "data").rglob("*.parquet"))) == 4
    out = tmp_path / "push.npz"
    assert main(["import", "lerobot", str(root), "--map", str(map_path), "--out", str(out), "--quiet"]) == 0
    imported = load_npz(out)
    assert sum(len(t) for t in imported) == 10_000 and len(imported) == info["total_episodes"]
    assert imported.state_names == ("hand", "box") and imported.command_names == ("desired",)
    assert set(imported.masses) == {0.1, 0.6, 1.1, 1.6, 2.1}
    source = LeRobotSource(root, map_path, chunk_frames=2_500)
    chunks = list(source)
    assert len(chunks) >= 4 and all(sum(len(t) for t in c) <= 2_500 for c in chunks)
    # each chunk reads only the row groups that hold its episodes
    assert all(0 < len(groups) <= 4 for d in source.descriptors() for _, groups in d.row_groups)
    assert TrajectorySet([t for c in chunks for t in c]).equals(imported)


def test_the_same_seed_writes_the_same_data(dataset, tmp_path):
    sd, root, _, _ = dataset
    again = tmp_path / "again"
    sd.write_dataset(again, 10_000, seed=0, file_frames=3_000, row_group_frames=1_000)
    import pyarrow.parquet as pq

    for a in sorted((root / "data").rglob("*.parquet")):
        b = again / a.relative_to(root)
        assert pq.read_table(a).equals(pq.read_table(b))
    other = tmp_path / "other"
    sd.write_dataset(other, 10_000, seed=1, file_frames=3_000, row_group_frames=1_000)
    first = min((root / "data").rglob("*.parquet"))
    s0 = pq.read_table(first).column("observation.state").combine_chunks().flatten().to_numpy()
    s1 = pq.read_table(other / first.relative_to(root)).column("observation.state").combine_chunks().flatten()
    assert not np.array_equal(s0, s1.to_numpy())


def test_episodes_fill_the_frames_exactly():
    sd = _module()
    pool = [{"states": np.zeros((n, 2))} for n in (5, 7, 3)]
    for frames in range(2, 60):
        lengths = sd._episode_plan(frames, pool)
        assert sum(lengths) == frames and min(lengths) >= 2
