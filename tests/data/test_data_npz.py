"""Trajectory .npz files: lossless round trip, refused writes, every kind of bad file."""

import io
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contacthmm.data import Trajectory, TrajectorySet, load_npz, save_npz
from contacthmm.data.npz_format import NPZ_FORMAT, NPZ_VERSION
from contacthmm.errors import DataError


def make_set():
    rng = np.random.default_rng(3)
    out = []
    for k, (n1, mass, meta) in enumerate([(4, 0.2, {"h": "1", "note": ["", "a,b", "ü", "x"]}), (2, None, {}),
                                          (7, 0.0, {"h": "2.5"})]):
        actions = rng.normal(size=(n1 - 1, 1))
        out.append(Trajectory(id=f"t{k}", states=rng.normal(size=(n1, 2)), state_names=("hand", "box"),
                              actions=actions, action_names=("desired",),
                              commands=np.concatenate([[0.0], np.cumsum(actions[:, 0])])[:, None],
                              command_names=("desired",), mass=mass, meta=meta))
    return TrajectorySet(out)


def test_round_trip_exact_including_heterogeneous_meta(tmp_path):
    ts = make_set()
    back = load_npz(save_npz(ts, tmp_path / "set.npz"))
    assert back.equals(ts)
    assert "note" not in back[2].meta and back[1].meta == {}
    assert back[1].mass is None and back[2].mass == 0.0


def test_exact_path_and_no_object_arrays(tmp_path):
    path = save_npz(make_set(), tmp_path / "trajs.data")
    assert os.listdir(tmp_path) == ["trajs.data"]
    with np.load(path, allow_pickle=False) as z:
        assert str(z["format"]) == NPZ_FORMAT and int(z["version"]) == NPZ_VERSION
        assert all(z[k].dtype != object for k in z.files)
        assert z["states"].shape == (13, 2) and z["actions"].shape == (10, 1)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_round_trip_random(tmp_path, data):
    trajs = []
    for k in range(data.draw(st.integers(1, 3))):
        n1 = data.draw(st.integers(2, 5))
        states = np.array(data.draw(st.lists(finite, min_size=n1, max_size=n1)))[:, None]
        actions = np.array(data.draw(st.lists(finite, min_size=n1 - 1, max_size=n1 - 1)))[:, None]
        meta = {"m": data.draw(st.lists(st.text(st.characters(blacklist_characters="\x00"), max_size=4),
                                        min_size=n1, max_size=n1))}
        trajs.append(Trajectory(id=f"{k}", states=states, state_names=("x",), actions=actions, action_names=("u",),
                                mass=data.draw(st.one_of(st.none(), st.floats(0, 10))), meta=meta))
    ts = TrajectorySet(trajs)
    assert load_npz(save_npz(ts, tmp_path / "h.npz")).equals(ts)


# ------------------------------------------------------------------------------ refused writes
def test_refused_empty_set_leaves_nothing(tmp_path):
    with pytest.raises(DataError, match="no trajectories"):
        save_npz([], tmp_path / "e.npz")
    assert os.listdir(tmp_path) == []


def test_refused_nul_id_leaves_nothing(tmp_path):
    t = Trajectory(id="a\x00", states=np.zeros((2, 1)), state_names=("x",), actions=[[0.0]], action_names=("u",))
    with pytest.raises(DataError, match="NUL"):
        save_npz([t], tmp_path / "e.npz")
    assert os.listdir(tmp_path) == []


def test_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        save_npz(make_set(), tmp_path / "no" / "e.npz")


# ------------------------------------------------------------------------------ bad files
def arrays_of(tmp_path):
    path = save_npz(make_set(), tmp_path / "good.npz")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def save_raw(tmp_path, arrays, name="bad.npz"):
    path = tmp_path / name
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_npz(tmp_path / "none.npz")


def test_not_an_npz_file(tmp_path):
    (tmp_path / "x.npz").write_text("trajectory,step\n")
    with pytest.raises(DataError, match="not a trajectory .npz file"):
        load_npz(tmp_path / "x.npz")


def test_single_npy_array(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros(3))
    with pytest.raises(DataError, match="single array"):
        load_npz(tmp_path / "x.npy")


def test_object_array_refused_without_unpickling(tmp_path):
    a = arrays_of(tmp_path)
    a["ids"] = np.array(["t0", "t1", "t2"], dtype=object)
    with pytest.raises(DataError, match="cannot read"):
        load_npz(save_raw(tmp_path, a))


@pytest.mark.parametrize("change,phrase", [
    (lambda a: a.pop("format"), "no 'format' key"),
    (lambda a: a.update(format=np.array("contacthmm-model")), "not a contacthmm trajectory file"),
    (lambda a: a.pop("version"), "no 'version' key"),
    (lambda a: a.update(version=np.array(NPZ_VERSION + 1)), "unsupported trajectory file version"),
    (lambda a: a.update(version=np.array("1")), "unsupported trajectory file version"),
    (lambda a: a.pop("states"), "lacks the keys ['states']"),
    (lambda a: a.update(states=a["states"][:-1]), "key 'states' has shape"),
    (lambda a: a.update(actions=a["actions"][:, :0]), "key 'actions' has shape"),
    (lambda a: a.update(meta_present=a["meta_present"][:, :1]), "key 'meta_present' has shape"),
    (lambda a: a.update(lengths=a["lengths"][:2]), "one entry per trajectory"),
    (lambda a: a.update(states=a["states"].astype(str)), "key 'states' has dtype"),
    (lambda a: a.update(states=np.where(a["states"] > 0, np.nan, a["states"])), "non-finite"),
])
def test_damaged_files(tmp_path, change, phrase):
    a = arrays_of(tmp_path)
    change(a)
    path = save_raw(tmp_path, a)
    with pytest.raises(DataError) as info:
        load_npz(path)
    assert phrase in str(info.value) and str(path) in str(info.value)


def test_file_object_is_not_needed_for_reading_bytes(tmp_path):
    # a file saved elsewhere and copied in is read the same
    buf = io.BytesIO()
    a = arrays_of(tmp_path)
    np.savez_compressed(buf, **a)
    (tmp_path / "copy.npz").write_bytes(buf.getvalue())
    assert load_npz(tmp_path / "copy.npz").equals(make_set())
