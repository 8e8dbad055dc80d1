"""The importers fill the time column from the recordings: LeRobot's timestamp, the bag clock's
stamps, robomimic's control rate (files written by pyarrow, h5py and rosbags)."""

import numpy as np
import pytest

from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros2_bag
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.errors import DataError
from contacthmm.io import MapError, read_lerobot, read_robomimic, read_rosbag

LEROBOT_MAP = {"state": {"hand": "observation.state[0]"}, "command": {"desired": "action[0]"}}
ROBOMIMIC_MAP = {"state": {"x": "obs/robot0_eef_pos[0]"}, "action": {"dx": "actions[0]"}}


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_lerobot_timestamps_become_times(tmp_path, version):
    lengths = [5, 7, 4]
    root = write_lerobot(tmp_path / "ds", lerobot_frames(lengths, seed=1), version=version, fps=30)
    data = read_lerobot(root, LEROBOT_MAP)
    for t, n in zip(data, lengths):
        # LeRobot writes float32 frame_index / fps; the import gives the decimal the writer meant
        expected = [float(str(np.float32(i) / np.float32(30))) for i in range(n)]
        assert t.times.tolist() == expected
        assert t.times[1] == 0.033333335
    assert read_csv(write_csv(data, tmp_path / "d.csv")).equals(data)


def test_lerobot_non_increasing_timestamp_is_refused(tmp_path):
    import pyarrow.parquet as pq

    root = write_lerobot(tmp_path / "ds", lerobot_frames([4, 5], seed=1), version="v2.1")
    path = root / "data" / "chunk-000" / "episode_000001.parquet"
    table = pq.read_table(path)
    ts = table.column("timestamp").to_numpy().copy()
    ts[2] = ts[1]
    import pyarrow as pa

    pq.write_table(table.set_column(table.column_names.index("timestamp"), "timestamp",
                                    pa.array(ts, type=pa.float32())), path)
    with pytest.raises(DataError, match=r"episode_000001.*strictly increasing"):
        read_lerobot(root, LEROBOT_MAP)


def test_robomimic_control_freq_gives_times(tmp_path):
    path = tmp_path / "d.hdf5"
    write_robomimic(path, [4, 6], env_kwargs={"control_freq": 20})
    data = read_robomimic(path, ROBOMIMIC_MAP)
    for t in data:
        assert t.times.tolist() == (np.arange(len(t)) / 20.0).tolist()
    # the map's rate when the file has none, or to override it
    plain = tmp_path / "p.hdf5"
    write_robomimic(plain, [4, 6])
    assert all(t.times is None for t in read_robomimic(plain, ROBOMIMIC_MAP))
    given = read_robomimic(plain, dict(ROBOMIMIC_MAP, source={"control_rate": 10}))
    assert given[0].times.tolist() == [0.0, 0.1, 0.2, 0.3, 0.4]
    with pytest.raises(MapError, match="control_rate.*number > 0"):
        read_robomimic(plain, dict(ROBOMIMIC_MAP, source={"control_rate": 0}))
    bad = tmp_path / "b.hdf5"
    write_robomimic(bad, [4], env_kwargs={"control_freq": "fast"})
    with pytest.raises(DataError, match="control_freq = 'fast'"):
        read_robomimic(bad, ROBOMIMIC_MAP)


def test_rosbag_clock_stamps_become_times(tmp_path):
    ms = 1_000_000
    t0 = 1_700_000_000_000  # ms since the epoch: a real recording's clock
    clock = [t0 + 20 * i for i in range(11)]
    desc = {"/x": ("std_msgs/msg/Float64", [(t * ms, {"data": 0.001 * i}) for i, t in enumerate(clock)]),
            "/u": ("std_msgs/msg/Float64", [(t * ms, {"data": 1.0}) for t in clock])}
    bag = write_ros2_bag(tmp_path / "run", desc)
    data = read_rosbag(bag, {"state": {"x": "/x.data"}, "action": {"u": "/u.data"}, "source": {"clock": "/x"}})
    t = data[0]
    np.testing.assert_array_equal(t.times, np.array(clock) * ms * 1e-9)
    np.testing.assert_allclose(np.diff(t.times), 0.02, rtol=0, atol=1e-6)


def test_rosbag_clock_with_repeated_stamps_keeps_one_sample_per_time(tmp_path):
    ms = 1_000_000
    clock = [0, 20, 20, 40, 60]  # simulated time: two messages within one tick
    desc = {"/x": ("std_msgs/msg/Float64", [(t * ms, {"data": 0.001 * i}) for i, t in enumerate(clock)])}
    bag = write_ros2_bag(tmp_path / "sim", desc)
    notes = []
    data = read_rosbag(bag, {"state": {"x": "/x.data"}, "action": {"u": "/x.data"}}, log=notes.append)
    # one sample per clock time, the repeated one counted among the drops; the times increase
    np.testing.assert_allclose(data[0].times, [0.0, 0.02, 0.04, 0.06], rtol=0, atol=1e-9)
    assert any("1 clock messages at a time another one already has" in n for n in notes), notes
