"""TrajectorySet.to_dataframe / read_dataframe: pandas DataFrames in the CSV contract's long format."""

import numpy as np
import pandas as pd
import pytest

from contacthmm.data.csv_format import read_csv, read_dataframe, write_csv
from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError
from contacthmm.sim import push_dataset


@pytest.fixture(scope="module")
def pushes():
    s = push_dataset(seed=0)
    return TrajectorySet(list(s)[:6])


def test_round_trip_is_bitwise_and_has_the_contract_columns(pushes):
    df = pushes.to_dataframe()
    assert list(df.columns) == ["trajectory", "step", "time", "mass", "state:hand", "state:box", "command:desired",
                                "action:desired"] + [f"meta:{n}" for n in pushes.meta_names]
    assert len(df) == sum(len(t) for t in pushes)
    last = df.groupby("trajectory", sort=False).tail(1)
    assert last["action:desired"].isna().all() and (last["step"].to_numpy() == [t.n_steps for t in pushes]).all()
    assert read_dataframe(df).equals(pushes)


def test_unknown_mass_and_irregular_floats_survive():
    t = Trajectory(id="a", states=[[0.1 + 0.2], [1 / 3], [-0.0]], state_names=("x",), actions=[[1e-300], [np.pi]],
                   action_names=("u",), mass=None, meta={"note": ["0.10", "", "x,y"]})
    s = TrajectorySet([t])
    df = s.to_dataframe()
    assert np.isnan(df["mass"]).all()
    back = read_dataframe(df)
    assert back.equals(s)  # bitwise, -0.0 included; meta strings untouched


def test_frame_read_by_pandas_from_a_written_csv_gives_the_same_set(pushes, tmp_path):
    path = write_csv(pushes, tmp_path / "p.csv")
    meta = {c: str for c in pd.read_csv(path, nrows=0).columns if c.startswith("meta:")}
    df = pd.read_csv(path, dtype=meta, keep_default_na=False, na_values={"mass": [""], "action:desired": [""]})
    assert read_dataframe(df).equals(read_csv(path))


def test_index_is_ignored_and_a_float_step_column_is_a_count(pushes):
    df = pushes.to_dataframe()
    df.index = np.arange(len(df))[::-1] * 7
    df["step"] = df["step"].astype(float)
    assert read_dataframe(df).equals(pushes)


def test_contract_violations_name_the_row_and_the_rule(pushes):
    df = pushes.to_dataframe()
    gap = df.copy()
    gap.loc[5, "step"] = 9
    with pytest.raises(DataError, match=r"DataFrame row 5 .*push-m0.1-p00.*gap"):
        read_dataframe(gap)
    with pytest.raises(DataError, match="columns: the required column 'mass' is missing"):
        read_dataframe(df.drop(columns="mass"))
    last_action = df.copy()
    last_action.loc[len(pushes[0]) - 1, "action:desired"] = 0.01
    with pytest.raises(DataError, match=f"DataFrame row {len(pushes[0]) - 1} .*last row"):
        read_dataframe(last_action)
    nan_state = df.copy()
    nan_state.loc[3, "state:box"] = np.nan
    with pytest.raises(DataError, match="DataFrame row 3"):
        read_dataframe(nan_state)
    with pytest.raises(DataError, match="needs a pandas DataFrame"):
        read_dataframe(df.to_numpy())
    with pytest.raises(DataError, match="unknown|not a known"):
        read_dataframe(df.rename(columns={"state:box": "box"}))
