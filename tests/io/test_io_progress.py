"""The import progress bar: tqdm on stderr when asked for, closed on success and on error; the
command line shows it only on a terminal and never with --quiet."""

import pytest

from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros2_bag
from contacthmm.cli.main import main
from contacthmm.errors import DataError
from contacthmm.io import progress as progress_module
from contacthmm.io import read_lerobot, read_robomimic, read_rosbag

LEROBOT_MAP = {"state": {"hand": "observation.state[0]"}, "command": {"desired": "action[0]"}}


@pytest.fixture
def no_delay(monkeypatch):
    monkeypatch.setattr(progress_module, "PROGRESS_DELAY", 0.0)


def test_each_reader_draws_its_bar_on_stderr(tmp_path, capsys, no_delay):
    root = write_lerobot(tmp_path / "ds", lerobot_frames([4, 5, 3], seed=0), version="v2.1")
    read_lerobot(root, LEROBOT_MAP, progress=True)
    err = capsys.readouterr().err
    assert "reading data files" in err and "/3 [" in err  # the bar knows its total
    write_robomimic(tmp_path / "d.hdf5", [4, 5])
    read_robomimic(tmp_path / "d.hdf5", {"state": {"x": "obs/robot0_eef_pos[0]"}, "action": {"u": "actions[0]"}},
                   progress=True)
    err = capsys.readouterr().err
    assert "reading demos" in err and "/4 [" in err  # 2 fields x 2 demos
    ms = 1_000_000
    bags = [write_ros2_bag(tmp_path / f"b{i}", {"/x": ("std_msgs/msg/Float64",
                                                     [(t * ms, {"data": t / 1e3}) for t in range(0, 100, 20)])})
            for i in range(2)]
    read_rosbag(bags, {"state": {"x": "/x.data"}, "action": {"u": "/x.data"}}, progress=True)
    err = capsys.readouterr().err
    assert "reading bags" in err and "/2 [" in err
    assert progress_module._open_bars == []


def test_quiet_by_default_and_closed_on_error(tmp_path, capsys, no_delay):
    root = write_lerobot(tmp_path / "ds", lerobot_frames([4, 5], seed=0), version="v2.1")
    read_lerobot(root, LEROBOT_MAP)
    assert capsys.readouterr().err == ""
    (root / "data" / "chunk-000" / "episode_000001.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataError, match="not a readable parquet file"):
        read_lerobot(root, LEROBOT_MAP, progress=True)
    assert progress_module._open_bars == []  # closed: the error does not land on the bar's line


def test_command_line_bar_only_on_a_terminal_and_not_with_quiet(tmp_path, capsys, monkeypatch, no_delay):
    root = write_lerobot(tmp_path / "ds", lerobot_frames([4, 5], seed=0), version="v2.1")
    mp = tmp_path / "MAP.toml"
    mp.write_text('[state]\nhand = "observation.state[0]"\n[command]\ndesired = "action[0]"\n')
    argv = ["import", "lerobot", str(root), "--map", str(mp), "--out", str(tmp_path / "d.csv")]
    assert main(argv) == 0
    assert "reading" not in capsys.readouterr().err  # captured stderr is not a terminal
    import sys

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert main(argv) == 0
    assert "reading data files" in capsys.readouterr().err
    assert main(argv + ["--quiet"]) == 0
    assert "reading" not in capsys.readouterr().err


def test_a_bar_closed_by_its_user_is_forgotten(capsys, no_delay):
    """A job that opens and closes a bar per pass (a streamed fit's E-steps) holds none of them."""
    before = list(progress_module._open_bars)
    for _ in range(3):
        bar = progress_module.progress_bar(True, 2, "E-step", "chunk")
        bar.update(2)
        assert progress_module._open_bars[-1] is bar
        bar.close()
    assert progress_module._open_bars == before
    assert "E-step" in capsys.readouterr().err
