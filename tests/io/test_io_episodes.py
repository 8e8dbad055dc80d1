"""Per-episode tables (``import --episodes TABLE.csv``) joined by episode id or source file, for
every format; files written by pyarrow (as LeRobot writes), h5py and rosbags."""

import pytest

from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic, write_ros1_bag, write_ros2_bag
from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv
from contacthmm.errors import DataError
from contacthmm.io import read_lerobot, read_robomimic, read_rosbag
from contacthmm.io.episodes import episode_sources, join_episodes

LEROBOT_MAP = {"state": {"hand": "observation.state[0]"}, "command": {"desired": "action[0]"}}
ROBOMIMIC_MAP = {"state": {"x": "obs/robot0_eef_pos[0]"}, "action": {"dx": "actions[0]"}}
BAG_MAP = {"state": {"x": "/x.data"}, "action": {"u": "/u.data"}, "source": {"clock": "/x"}}


def bag_series(t0_ms, n=6, pause_after=None):
    ms = 1_000_000
    clock = [t0_ms + 20 * i + (500 if pause_after is not None and i >= pause_after else 0) for i in range(n)]
    return {"/x": ("std_msgs/msg/Float64", [(t * ms, {"data": 0.01 * i}) for i, t in enumerate(clock)]),
            "/u": ("std_msgs/msg/Float64", [(t * ms, {"data": 1.0}) for t in clock])}


@pytest.fixture
def lerobot(tmp_path):
    return write_lerobot(tmp_path / "ds", lerobot_frames([5, 6, 4], seed=0), version="v3.0")


def test_lerobot_by_episode_index_or_id(lerobot, tmp_path):
    table = tmp_path / "t.csv"
    table.write_text("episode,mass,split,meta:material\n0,0.1,train,wood\nepisode_000001,,test,steel\n2,2.5,train,wood\n")
    data = join_episodes(read_lerobot(lerobot, LEROBOT_MAP), table)
    assert [t.mass for t in data] == [0.1, None, 2.5]
    assert [t.meta_value("split") for t in data] == ["train", "test", "train"]
    assert data[1].meta_value("material") == "steel" and len(data[1].meta["split"]) == len(data[1])
    assert data.where(split="train").ids == ["episode_000000", "episode_000002"]


def test_robomimic_by_demo_name(tmp_path):
    path = tmp_path / "d.hdf5"
    write_robomimic(path, [4, 5, 3])
    table = tmp_path / "t.csv"
    table.write_text("\ufeffepisode,mass\r\ndemo_2,0.3\r\ndemo_0,0.1\r\ndemo_1,0.2\r\n")  # any order, a BOM, CRLF
    data = join_episodes(read_robomimic(path, ROBOMIMIC_MAP), table)
    assert data.ids == ["demo_0", "demo_1", "demo_2"] and [t.mass for t in data] == [0.1, 0.2, 0.3]


def test_rosbag_by_source_file(tmp_path):
    bags = [write_ros1_bag(tmp_path / "trial_01.bag", bag_series(0)),
            write_ros2_bag(tmp_path / "trial_02", bag_series(1000))]
    data = read_rosbag(bags, BAG_MAP)
    assert data.ids == ["trial_01", "trial_02"]
    sources = episode_sources("rosbag", bags, data)
    assert sources == {"trial_01": "trial_01.bag", "trial_02": "trial_02"}
    table = tmp_path / "t.csv"
    table.write_text("source,mass,label\ntrial_01.bag,0.5,light\ntrial_02,1.5,heavy\n")
    joined = join_episodes(data, table, source_of=sources)
    assert [(t.mass, t.meta_value("label")) for t in joined] == [(0.5, "light"), (1.5, "heavy")]
    # every episode of a split bag gets its bag's row
    (tmp_path / "p").mkdir()
    paused = [write_ros1_bag(tmp_path / "p" / "trial_03.bag", bag_series(0, pause_after=3))]
    split = read_rosbag(paused, dict(BAG_MAP, source={"clock": "/x", "split_gap": 0.2}))
    assert split.ids == ["trial_03-000", "trial_03-001"]
    table.write_text("source,mass\ntrial_03,0.5\n")  # the bag's name without .bag names it too
    both = join_episodes(split, table, source_of=episode_sources("rosbag", paused, split))
    assert {t.mass for t in both} == {0.5}


@pytest.mark.parametrize("text, phrase", [
    ("episode,mass\n0,0.1\n1,0.2\n", r"1 imported episode\(s\) have no row: 'episode_000002'"),
    ("episode,mass\n0,0.1\n1,0.2\n2,0.3\n7,0.4\n", r"line 5: episode '7' is not an imported trajectory id"),
    ("episode,mass\n0,0.1\n1,0.2\n2,0.3\nepisode_000002,0.3\n", r"line 5: .*second row \(the first is line 4\)"),
    ("mass\n0.1\n", "exactly one key column"),
    ("episode,source\n0,a\n", "exactly one key column"),
    ("episode,mass\n0,heavy\n1,0.2\n2,0.3\n", "line 2: mass is 'heavy'"),
    ("episode,mass\n0,-1\n1,0.2\n2,0.3\n", "line 2: mass is -1 kg, negative"),
    ("episode,mass\n0,0.1,x\n", "line 2: the row has 3 fields"),
    ("episode,split,meta:split\n0,a,b\n", "label 'split' is given twice"),
    ("episode,bad name\n0,a\n", "not a label name"),
    ("", "empty"),
])
def test_table_errors_name_the_line_and_the_fix(lerobot, tmp_path, text, phrase):
    table = tmp_path / "t.csv"
    table.write_text(text)
    with pytest.raises(DataError, match=phrase):
        join_episodes(read_lerobot(lerobot, LEROBOT_MAP), table)


def test_conflicts_with_the_map(lerobot, tmp_path):
    table = tmp_path / "t.csv"
    table.write_text("episode,mass,task\n0,1,a\n1,1,b\n2,1,c\n")
    with pytest.raises(DataError, match=r"map's \[mass\] already gives the mass"):
        join_episodes(read_lerobot(lerobot, dict(LEROBOT_MAP, mass={"value": 0.2})), table)
    with pytest.raises(DataError, match="label 'task' is also a \\[meta\\] entry"):
        join_episodes(read_lerobot(lerobot, dict(LEROBOT_MAP, meta={"task": "episode:tasks"})), table)
    with pytest.raises(DataError, match="cannot read the episode table .*no such file"):
        join_episodes(read_lerobot(lerobot, LEROBOT_MAP), tmp_path / "nope.csv")
    table.write_text("source,mass\nds,1\n")
    with pytest.raises(DataError, match="'source' key needs"):
        join_episodes(read_lerobot(lerobot, LEROBOT_MAP), table)


def test_command_line(lerobot, tmp_path, capsys):
    mp = tmp_path / "MAP.toml"
    mp.write_text('[state]\nhand = "observation.state[0]"\n[command]\ndesired = "action[0]"\n')
    table = tmp_path / "t.csv"
    table.write_text("episode,mass,split\n0,0.1,train\n1,0.6,train\n2,1.1,test\n")
    out = tmp_path / "d.csv"
    assert main(["import", "lerobot", str(lerobot), "--map", str(mp), "--episodes", str(table),
                 "--out", str(out)]) == 0
    data = read_csv(out)
    assert [t.mass for t in data] == [0.1, 0.6, 1.1] and data[2].meta_value("split") == "test"
    capsys.readouterr()
    table.write_text("episode,mass\n0,0.1\n")
    out.unlink()
    assert main(["import", "lerobot", str(lerobot), "--map", str(mp), "--episodes", str(table),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("contacthmm import: error: ") and err.count("\n") == 1 and "have no row" in err
    assert not out.exists()
    # the table is an input: writing over it is refused
    assert main(["import", "lerobot", str(lerobot), "--map", str(mp), "--episodes", str(table),
                 "--out", str(table)]) == 2
    assert table.read_text() == "episode,mass\n0,0.1\n"
