"""Gaussian-HMM and policy files written by an earlier release (tests/lfd/fixtures/README.md
says by which commit and how) load with today's code and predict what they did when written."""

import json
from pathlib import Path

import numpy as np
import pytest

from contacthmm.lfd.hmm import GaussianHMM
from contacthmm.lfd.policy_file import LfDPolicy
from contacthmm.model_files import load_model

FIXTURES = Path(__file__).parent / "fixtures"
EXPECTED = json.loads((FIXTURES / "v2_predictions.json").read_text())
RTOL = 1e-9  # another summation order, not another parameter


@pytest.fixture(scope="module")
def Y():
    rng = np.random.default_rng(0)
    rng.normal(0, 1, (60, 2)), rng.normal(4, 0.5, (60, 2))  # the draws the models were fitted on
    return np.r_[rng.normal(0, 1, (20, 2)), rng.normal(4, 0.5, (20, 2))]


@pytest.mark.parametrize("ctype", ["full", "diag"])
def test_a_gaussian_hmm_file_loads_and_scores_as_when_written(ctype, Y):
    file = f"gaussian-hmm-{ctype}_v2.json"
    for model in (load_model(FIXTURES / file), GaussianHMM.load(FIXTURES / file)):
        assert isinstance(model, GaussianHMM) and model.covariance_type == ctype
        assert model.score([Y]) == pytest.approx(EXPECTED[file]["score"], rel=RTOL)


def test_a_policy_file_loads_and_acts_as_when_written(Y):
    want = EXPECTED["lfd-policy_v1.json"]
    for policy in (load_model(FIXTURES / "lfd-policy_v1.json"), LfDPolicy.load(FIXTURES / "lfd-policy_v1.json")):
        assert isinstance(policy, LfDPolicy)
        assert policy.input_names == ("x0",) and policy.output_names == ("x1",)
        assert policy.hmm.score([Y]) == pytest.approx(want["score"], rel=RTOL)
        np.testing.assert_allclose(policy.policy().predict(Y[:, :1]).ravel(), want["actions"], rtol=RTOL, atol=1e-12)
