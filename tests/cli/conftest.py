"""Fixtures of the command-line tests."""

import pytest

from tests.models._arhmm_truth import massindep_model, sample_set

from contacthmm.data.csv_format import write_csv


@pytest.fixture()
def data_csv(tmp_path):
    """Three 25-step trajectories sampled from a known ARHMM-MassIndep, as a trajectory CSV."""
    path = tmp_path / "data.csv"
    write_csv(sample_set(massindep_model(), 3, 25, seed=0), path)
    return path
