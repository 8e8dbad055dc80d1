"""Chunked sources read the same trajectories as ``contacthmm import``, chunk by chunk, whole episodes."""

import pickle

import numpy as np
import pytest

from contacthmm.data.csv_format import write_csv
from contacthmm.data.npz_format import save_npz
from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import DataError
from contacthmm.io import read_lerobot, read_robomimic, read_rosbag
from contacthmm.stream import (
    ChunkDescriptor,
    ChunkedSource,
    LeRobotSource,
    RobomimicSource,
    RosbagSource,
    TrajectoryChunks,
    TrajectoryFiles,
    open_source,
)
from contacthmm.stream.chunks import group_episodes
from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros1_bag

LENGTHS = [5, 7, 4, 6, 3, 9, 2, 8]
MAP = {
    "state": {"hand": "observation.state[0]", "box": "observation.state[1]"},
    "command": {"desired": "action[0]"},
    "meta": {"task": "episode:tasks"},
    "mass": {"feature": "observation.mass[0]"},
}


def joined(source) -> TrajectorySet:
    out = []
    for chunk in source:
        out.extend(chunk)
    return TrajectorySet(out)


def test_group_episodes_cuts_between_episodes_and_keeps_long_ones_whole():
    assert group_episodes([3, 3, 3, 3], 6) == [(0, 2), (2, 4)]
    assert group_episodes([3, 3, 3, 3], 7) == [(0, 2), (2, 4)]
    # a long episode is its own chunk, whole
    assert group_episodes([2, 10, 2, 2], 5) == [(0, 1), (1, 2), (2, 4)]
    assert group_episodes([4], 2) == [(0, 1)]
    for bound in range(2, 40):
        chunks = group_episodes(LENGTHS, bound)
        assert [i for a, b in chunks for i in range(a, b)] == list(range(len(LENGTHS)))
        for a, b in chunks:
            assert b - a == 1 or sum(LENGTHS[a:b]) <= bound


@pytest.fixture(params=["v2.1", "v3.0"])
def lerobot(request, tmp_path):
    eps = lerobot_frames(LENGTHS, seed=3)
    root = write_lerobot(tmp_path / "ds", eps, version=request.param, episodes_per_file=3)
    return root


@pytest.mark.parametrize("bound", [2, 9, 13, 20, 1000])
def test_lerobot_chunks_equal_the_import(lerobot, bound):
    whole = read_lerobot(lerobot, MAP)
    source = LeRobotSource(lerobot, MAP, chunk_frames=bound)
    assert isinstance(source, ChunkedSource)
    chunks = list(source)
    assert joined(source).equals(whole)
    for chunk in chunks:  # whole episodes, within the bound unless one episode alone
        assert len(chunk) == 1 or sum(len(t) for t in chunk) <= bound
    assert [d.frames for d in source.descriptors()] == [sum(len(t) for t in c) for c in chunks]


def test_lerobot_v3_reads_only_the_row_groups_of_its_episodes(tmp_path):
    import pyarrow.parquet as pq

    eps = lerobot_frames(LENGTHS, seed=4)
    root = write_lerobot(tmp_path / "ds", eps, version="v3.0", episodes_per_file=len(LENGTHS))
    data_file = next((root / "data").rglob("*.parquet"))
    table = pq.read_table(data_file)
    pq.write_table(table, data_file, row_group_size=4)  # row groups that cut episodes
    n_groups = pq.ParquetFile(data_file).metadata.num_row_groups
    source = LeRobotSource(root, MAP, chunk_frames=10)
    descriptors = source.descriptors()
    assert len(descriptors) > 2
    for d in descriptors:
        ((_, groups),) = d.row_groups
        assert 0 < len(groups) < n_groups
        # the row groups named are exactly those holding the chunk's frames
        ep = table.column("episode_index").to_numpy()
        rows = np.flatnonzero(np.isin(ep, d.episodes))
        assert sorted({int(r) // 4 for r in rows}) == list(groups)
    assert joined(source).equals(read_lerobot(root, MAP))


def test_lerobot_episode_selection_and_order(lerobot):
    source = LeRobotSource(lerobot, MAP, chunk_frames=10, episodes=[6, 1, 3])
    assert joined(source).equals(read_lerobot(lerobot, MAP, episodes=[1, 3, 6]))
    assert joined(source).ids == ["episode_000001", "episode_000003", "episode_000006"]


def test_max_episode_frames_refuses_a_longer_episode_in_one_line(lerobot):
    with pytest.raises(DataError, match=r"episode 'episode_000005' has 9 frames, more than max_episode_frames = 8") \
            as err:
        LeRobotSource(lerobot, MAP, max_episode_frames=8).descriptors()
    assert "\n" not in str(err.value)
    assert len(joined(LeRobotSource(lerobot, MAP, max_episode_frames=9))) == len(LENGTHS)


def test_descriptors_pickle_and_a_copy_of_the_source_reads_them(lerobot):
    source = LeRobotSource(lerobot, MAP, chunk_frames=12)
    descriptors = source.descriptors()
    worker = pickle.loads(pickle.dumps(source))  # what a worker process gets
    assert worker._descriptors is None
    for d in descriptors:
        d2 = pickle.loads(pickle.dumps(d))
        assert d2 == d and isinstance(d2, ChunkDescriptor)
        assert worker.read(d2).equals(source.read(d))
    assert len(pickle.dumps(descriptors[0])) < 1000


def test_lerobot_map_errors_are_the_import_errors(lerobot):
    bad = dict(MAP, state={"hand": "observation.nothing[0]"})
    with pytest.raises(DataError) as a:
        read_lerobot(lerobot, bad)
    with pytest.raises(DataError) as b:
        LeRobotSource(lerobot, bad).descriptors()
    assert str(a.value) == str(b.value)


ROBO_MAP = {"state": {"x": "obs/robot0_eef_pos[0]", "y": "obs/robot0_eef_pos[1]"},
            "action": {"a": "actions[0]"}, "mass": {"episode": "object_mass"}}


@pytest.mark.parametrize("bound", [2, 10, 25, 10_000])
def test_robomimic_chunks_equal_the_import(tmp_path, bound):
    path = tmp_path / "demo.hdf5"
    write_robomimic(path, [4, 8, 3, 11, 5, 6, 7, 2, 9, 3, 4], masses=[0.1 * i for i in range(11)],
                    env_kwargs={"control_freq": 20})
    whole = read_robomimic(path, ROBO_MAP)
    source = RobomimicSource(path, ROBO_MAP, chunk_frames=bound)
    assert joined(source).equals(whole)
    assert whole.ids[:3] == ["demo_0", "demo_1", "demo_2"] and whole.ids[-1] == "demo_10"  # numeric order
    train = RobomimicSource(path, ROBO_MAP, chunk_frames=bound, filter_key="train")
    assert joined(train).equals(read_robomimic(path, ROBO_MAP, filter_key="train"))


def _bag(path, start, n):
    msgs = [(start + i * 10**7, {"x": float(np.sin(i)), "y": float(i)}) for i in range(n)]
    return write_ros1_bag(path, {"/pose": ("geometry_msgs/msg/Point", [(t, dict(kw, z=0.0)) for t, kw in msgs])})


def test_rosbag_chunks_are_bags_with_the_import_ids(tmp_path):
    m = {"state": {"x": "/pose.x"}, "command": {"y": "/pose.y"}, "mass": {"value": 1.0}}
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    bags = [_bag(tmp_path / "a" / "trial.bag", 10**9, 6), _bag(tmp_path / "b" / "trial.bag", 2 * 10**9, 4),
            _bag(tmp_path / "c.bag", 3 * 10**9, 5)]
    whole = read_rosbag(bags, m)
    source = RosbagSource(bags, m)
    assert len(source.descriptors()) == 3
    assert joined(source).equals(whole)
    assert joined(source).ids == ["000_trial", "001_trial", "002_c"]  # a shared name numbered as the import does
    with pytest.raises(DataError, match=r"a/trial.bag: episode '000_trial' has 6 frames, more than max_episode_frames"):
        list(RosbagSource(bags, m, max_episode_frames=5))


def _sets(n_files=3, per_file=4):
    from contacthmm.sim.push import simulate_push

    rng = np.random.default_rng(0)
    return [TrajectorySet([simulate_push(mass=0.5 + 0.1 * k, box_start=0.2, n_steps=int(rng.integers(10, 30)),
                                         rng=rng, id=f"f{f}-p{k}") for k in range(per_file)])
            for f in range(n_files)]


def test_trajectory_files_folder_glob_and_list(tmp_path):
    sets = _sets()
    save_npz(sets[0], tmp_path / "a.npz")
    write_csv(sets[1], tmp_path / "b.csv")
    save_npz(sets[2], tmp_path / "c.npz")
    (tmp_path / "notes.txt").write_text("not data")
    whole = TrajectorySet([t for s in sets for t in s])
    folder = TrajectoryFiles(tmp_path)
    assert [len(c) for c in folder] == [4, 4, 4]
    assert joined(folder).equals(whole)
    assert joined(TrajectoryFiles(str(tmp_path / "*.npz"))).equals(sets[0] + sets[2])
    assert joined(TrajectoryFiles([tmp_path / "c.npz", tmp_path / "a.npz"])).equals(sets[2] + sets[0])
    assert joined(open_source("npz", str(tmp_path / "?.npz"))).equals(sets[0] + sets[2])
    with pytest.raises(DataError, match="not a trajectory file"):
        TrajectoryFiles([tmp_path / "notes.txt"])
    with pytest.raises(DataError, match="no file matches"):
        TrajectoryFiles(str(tmp_path / "*.h5"))
    with pytest.raises(DataError, match="chunk_frames does not apply"):
        open_source("csv", tmp_path, chunk_frames=100)


def test_in_memory_chunks():
    sets = _sets()
    whole = TrajectorySet([t for s in sets for t in s])
    for bound in (2, 30, 75, 10**6):
        source = TrajectoryChunks(whole, chunk_frames=bound)
        assert joined(source).equals(whole)
        assert joined(source).equals(joined(source))  # re-iterable
    given = TrajectoryChunks(sets)
    assert [len(c) for c in given] == [4, 4, 4] and joined(given).equals(whole)
    with pytest.raises(DataError, match="iterator, which can be read only once"):
        TrajectoryChunks(s for s in sets)

    class Again:  # a re-iterable that is not a sequence
        def __iter__(self):
            return iter(sets)

    source = TrajectoryChunks(Again())
    assert [source.read(d).ids for d in source.descriptors()] == [s.ids for s in sets]


def test_open_source_needs_a_map_for_recordings(tmp_path):
    with pytest.raises(DataError, match="needs an import map"):
        open_source("lerobot", tmp_path)
    with pytest.raises(DataError, match="unknown source format"):
        open_source("parquet", tmp_path)


def test_lerobot_file_without_statistics_is_read_whole(tmp_path):
    import pyarrow.parquet as pq

    eps = lerobot_frames(LENGTHS, seed=5)
    root = write_lerobot(tmp_path / "ds", eps, version="v3.0", episodes_per_file=4)
    files = sorted((root / "data").rglob("*.parquet"))
    pq.write_table(pq.read_table(files[0]), files[0], row_group_size=4, write_statistics=False)
    source = LeRobotSource(root, MAP, chunk_frames=10)
    named = {rel for d in source.descriptors() for rel, _ in d.row_groups}
    assert files[0].relative_to(root).as_posix() not in named
    assert files[1].relative_to(root).as_posix() in named
    assert joined(source).equals(read_lerobot(root, MAP))


def test_a_missing_data_file_fails_the_chunks_that_read_it(tmp_path):
    eps = lerobot_frames(LENGTHS, seed=6)
    root = write_lerobot(tmp_path / "ds", eps, version="v3.0", episodes_per_file=4)
    last = max((root / "data").rglob("*.parquet"))
    last.unlink()
    source = LeRobotSource(root, MAP, chunk_frames=10)
    descriptors = source.descriptors()
    assert source.read(descriptors[0]).ids[0] == "episode_000000"
    with pytest.raises(DataError, match=r"file-001.parquet: data file missing"):
        source.read(descriptors[-1])


def test_robomimic_max_episode_frames_is_checked_before_reading(tmp_path):
    path = tmp_path / "demo.hdf5"
    write_robomimic(path, [4, 8, 3], masses=[0.1, 0.2, 0.3])
    with pytest.raises(DataError, match=r"demo.hdf5: episode 'demo_1' has 9 frames, more than max_episode_frames = 6"):
        RobomimicSource(path, ROBO_MAP, max_episode_frames=6).descriptors()


def _read_in_worker(source, descriptor):
    return source.read(descriptor)


def test_a_separate_process_reads_its_chunk_itself(lerobot):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    source = LeRobotSource(lerobot, MAP, chunk_frames=12)
    descriptors = source.descriptors()
    # a spawned process shares nothing with this one: it gets the pickled source and descriptor
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        got = list(pool.map(_read_in_worker, [source] * len(descriptors), descriptors))
    assert TrajectorySet([t for c in got for t in c]).equals(read_lerobot(lerobot, MAP))


def test_a_dataset_changed_on_disk_is_planned_anew(tmp_path):
    eps = lerobot_frames(LENGTHS, seed=7)
    root = write_lerobot(tmp_path / "ds", eps, version="v3.0", episodes_per_file=3)
    assert len(joined(LeRobotSource(root, MAP))) == len(LENGTHS)
    import shutil

    shutil.rmtree(root)
    write_lerobot(root, eps[:3], version="v3.0", episodes_per_file=3)
    assert len(joined(LeRobotSource(root, MAP))) == 3
