"""Model files: versioned JSON, lossless round trip, validated on load."""

import json

import numpy as np
import pytest

from tests.models._arhmm_truth import massdep_model, massindep_model, sample_set
from contacthmm.errors import ModelFileError
from contacthmm.model_files import load_model, save_model
from contacthmm.models.switching import SwitchingModel


@pytest.mark.parametrize("make", [massindep_model, massdep_model])
def test_round_trip_is_lossless(tmp_path, make):
    truth = make()
    data = sample_set(truth, 2, 20, seed=0)
    m = SwitchingModel(truth.model, 3, emission_inputs=truth.design_.emission_inputs, init="kmeans",
                       random_state=0).fit(data)
    path = tmp_path / "m.json"
    save_model(m, path)
    m2 = load_model(path)
    np.testing.assert_array_equal(m.log_likelihood(data), m2.log_likelihood(data))
    np.testing.assert_array_equal(m.emission_.A_, m2.emission_.A_)
    assert m2.history_ == m.history_ and m2.n_iter_ == m.n_iter_
    assert m2.describe() == m.describe()
    assert json.loads(path.read_text())["format"] == "contacthmm-switching-model"


def test_unfitted_model_cannot_be_saved(tmp_path):
    from contacthmm.errors import ModelError
    with pytest.raises(ModelError, match="not fitted"):
        save_model(SwitchingModel("arhmm-massindep", 2), tmp_path / "m.json")
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("edit, phrase", [
    (lambda d: d.pop("format"), "not a contacthmm"),
    (lambda d: d.update(version=3), "version 3"),
    (lambda d: d["parts"]["emission"].pop("A"), "missing field 'A'"),
    (lambda d: d["parts"]["transitions"].update(T=[[1.0]]), "shape"),
    (lambda d: d["parts"]["transitions"].update(kind="magic"), "unknown transitions part kind"),
    (lambda d: d["design"].pop("state_names"), "design"),
])
def test_bad_files_are_refused(tmp_path, edit, phrase):
    m = massindep_model()
    path = tmp_path / "m.json"
    save_model(m, path)
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match=phrase):
        load_model(path)
