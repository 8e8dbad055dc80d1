"""Delta actions summed into an absolute set point ([command] x = { integrate, scale, start }), on
robomimic files written by h5py and a LeRobot dataset written by pyarrow."""

import numpy as np
import pytest

from tests.io._io_layouts import lerobot_frames, write_lerobot, write_robomimic
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.io import MapError, load_map, read_lerobot, read_robomimic

SCALE = 0.05  # robosuite's OSC controller: a delta action of 1 moves the set point 5 cm


def test_robomimic_deltas_become_a_set_point(tmp_path):
    path = tmp_path / "d.hdf5"
    demos = write_robomimic(path, [5, 7])
    mp = {"state": {"x": "obs/robot0_eef_pos[0]"},
          "command": {"x_set": {"integrate": "actions[0]", "scale": SCALE, "start": "obs/robot0_eef_pos[0]"}}}
    data = read_robomimic(path, mp)
    for t, name in zip(data, ["demo_0", "demo_1"]):
        eef, act = demos[name]["eef"], demos[name]["act"]
        assert len(t) == act.shape[0] + 1  # N actions: N + 1 set points, the observations decide the samples
        expected = eef[0, 0] + SCALE * np.concatenate([[0.0], np.cumsum(act[:, 0])])
        np.testing.assert_allclose(t.value("x_set"), expected, rtol=0, atol=1e-14)
        assert t.value("x_set")[0] == eef[0, 0]
        np.testing.assert_allclose(t.action("x_set"), SCALE * act[:, 0], rtol=0, atol=1e-14)
    assert read_csv(write_csv(data, tmp_path / "d.csv")).equals(data)  # command = command + action holds


def test_start_number_and_default(tmp_path):
    path = tmp_path / "d.hdf5"
    demos = write_robomimic(path, [4])
    act = demos["demo_0"]["act"]
    for start, first in ((0.25, 0.25), (None, 0.0)):
        entry = {"integrate": "actions[1]", "scale": 2.0} | ({} if start is None else {"start": start})
        (t,) = read_robomimic(path, {"state": {"x": "obs/robot0_eef_pos[0]"}, "command": {"y": entry}})
        np.testing.assert_allclose(t.value("y"), first + 2.0 * np.concatenate([[0.0], np.cumsum(act[:, 1])]),
                                   rtol=0, atol=1e-14)


def test_lerobot_deltas(tmp_path):
    eps = lerobot_frames([5, 6], seed=2)
    root = write_lerobot(tmp_path / "ds", eps, version="v2.1")
    data = read_lerobot(root, {"state": {"hand": "observation.state[0]"},
                               "command": {"set": {"integrate": "action[1]", "scale": 0.5, "start": 1.0}}})
    for t, ep in zip(data, eps):
        a = ep["action"][:, 1].astype(np.float64)
        np.testing.assert_allclose(t.value("set"), 1.0 + 0.5 * np.concatenate([[0.0], np.cumsum(a[:-1])]),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("entry, phrase", [
    ({"integrate": "actions[0]", "field": "x"}, "takes the keys integrate, scale and start, not 'field'"),
    ({"integrate": "actions[0]", "start": True}, "start is True"),
    ({"integrate": "actions[0]", "scale": "big"}, "scale is 'big'"),
    ({"integrate": 3}, "not a field address"),
])
def test_bad_entries(entry, phrase):
    with pytest.raises(MapError, match=phrase):
        load_map({"state": {"x": "obs/a[0]"}, "command": {"c": entry}})
