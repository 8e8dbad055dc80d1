"""Switching-model files written by an earlier release (tests/models/fixtures/README.md says by
which commit and how) load with today's code and score what they scored when written."""

import json
import warnings
from pathlib import Path

import pytest

from contacthmm.model_files import load_model
from contacthmm.sim import push_dataset

FIXTURES = Path(__file__).parent / "fixtures"
SCORES = json.loads((FIXTURES / "v2_scores.json").read_text())

#: The writing code and today's may sum in another order (threads, kernels); 1e-9 relative on
#: a log-likelihood of ~5e3 is far below any change of a parameter the file holds.
RTOL = 1e-9


@pytest.fixture(scope="module")
def test_data():
    return push_dataset(seed=0, masses=[0.1, 1.1], positions=[0.05, 0.07])


def test_every_preset_has_a_fixture():
    assert sorted(SCORES) == sorted(f"{name}_v2.json" for name in
                                    ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"))


@pytest.mark.parametrize("file", sorted(SCORES))
def test_a_version_2_file_loads_and_scores_as_when_written(file, test_data):
    model = load_model(FIXTURES / file)
    assert model.model == file.removesuffix("_v2.json")
    assert model.sample_rate_ == pytest.approx(2.0)  # the simulator's 2 Hz, recorded by version 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a 2-iteration fit's warnings are not what is tested
        score = model.score(test_data)
    assert score == pytest.approx(SCORES[file]["score"], rel=RTOL)
