"""Gaussian-HMM model files: round trip, and clear errors for bad files."""

import json

import numpy as np
import pytest

from contacthmm.errors import ModelFileError
from contacthmm.lfd import GaussianHMM, MinMaxScaler, load_hmm


@pytest.fixture()
def model():
    rng = np.random.default_rng(0)
    sc = MinMaxScaler(np.array([1.0, -2.0, 0.0]), np.array([2.0, 4.0, 0.5]))
    cov = np.array([np.eye(3) * 0.01 + 0.002, np.eye(3) * 0.02])
    m = GaussianHMM.from_params([0.25, 0.75], [[0.9, 0.1], [0.0, 1.0]], rng.uniform(size=(2, 3)), cov, scaler=sc)
    return m


def test_round_trip_keeps_parameters_and_predictions(model, tmp_path):
    p = tmp_path / "hmm.json"
    model.save(p)
    back = GaussianHMM.load(p)
    for name in ("startprob_", "transmat_", "means_", "covariances_", "state_weights_"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    np.testing.assert_array_equal(back.scaler_.data_min_, model.scaler_.data_min_)
    X, _ = model.sample(20, random_state=1)
    assert back.score([X]) == model.score([X])
    np.testing.assert_array_equal(back.policy([0, 2]).predict(X[:, [0, 2]]), model.policy([0, 2]).predict(X[:, [0, 2]]))
    d = json.loads(p.read_text())
    assert d["format"] == "contacthmm-gaussian-hmm" and d["version"] == 2


@pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")
def test_round_trip_of_a_fitted_model(tmp_path):
    rng = np.random.default_rng(1)
    demos = [rng.normal(size=(25, 2)) for _ in range(3)]
    m = GaussianHMM(2, random_state=3, max_iter=5).fit(demos)
    m.save(tmp_path / "m.json")
    back = load_hmm(tmp_path / "m.json")
    assert back.history_ == m.history_ and back.random_state == 3 and back.n_iter_ == m.n_iter_
    assert back.score(demos) == m.score(demos)


def _write(tmp_path, d):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("edit,msg", [
    (lambda d: d.update(format="contacthmm-model"), "format"),
    (lambda d: d.update(version=3), "version 3"),
    (lambda d: d["emission"].update(means=[[0.0, 0.0]]), "shape"),
    (lambda d: d["emission"]["covariances"][0][0].__setitem__(0, -1.0), "positive definite"),
    (lambda d: d["transitions"].update(T=[[0.5, 0.6], [0.0, 1.0]]), "sum to 1"),
    (lambda d: d["initial"].update(pi=[0.5, "x"]), "numeric"),
    (lambda d: d.update(n_states=0), "positive integer"),
    (lambda d: d["scaler"].update(scale=[1.0, 0.0, 1.0]), "scale"),
    (lambda d: d.pop("hyperparameters"), "hyperparameters"),
    (lambda d: d["hyperparameters"].update(reg_covar=-1.0), "reg_covar"),
])
def test_bad_files_give_model_file_errors(model, tmp_path, edit, msg):
    model.save(tmp_path / "good.json")
    d = json.loads((tmp_path / "good.json").read_text())
    edit(d)
    with pytest.raises(ModelFileError, match=msg):
        load_hmm(_write(tmp_path, d))


def test_missing_and_non_json_files(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_hmm(tmp_path / "nope.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_hmm(tmp_path / "x.json")
    (tmp_path / "y.json").write_text("[1, 2]")
    with pytest.raises(ModelFileError, match="JSON object"):
        load_hmm(tmp_path / "y.json")


def test_an_initialise_only_model_is_a_valid_file(tmp_path):
    """max_iter=0 (initialise only, hmmlearn's n_iter=0) is a hyper-parameter a file may hold."""
    rng = np.random.default_rng(0)
    seqs = [rng.normal(size=(40, 2)) + (k % 2) * 3.0 for k in range(4)]
    m = GaussianHMM(2, max_iter=0, random_state=0).fit(seqs)
    m.save(tmp_path / "init.json")
    back = GaussianHMM.load(tmp_path / "init.json")
    assert back.max_iter == 0 and back.n_iter_ == 0
    np.testing.assert_array_equal(back.means_, m.means_)


def test_a_version_1_file_still_loads_as_full_covariances():
    """A file written by the release before covariance types (fixture and how it was made:
    tests/lfd/fixtures/README.md) loads as a full-covariance model and scores as it did."""
    from pathlib import Path

    from contacthmm.lfd.model_file import VERSION
    from contacthmm.model_files import load_model

    fixture = Path(__file__).parent / "fixtures" / "gaussian-hmm_v1.json"
    model = load_model(fixture)
    assert model.covariance_type == "full" and VERSION == 2
    rng = np.random.default_rng(0)
    rng.normal(0, 1, (60, 2)), rng.normal(4, 0.5, (60, 2))   # the draws the model was fitted on
    Y = np.r_[rng.normal(0, 1, (20, 2)), rng.normal(4, 0.5, (20, 2))]
    np.testing.assert_allclose(model.score([Y]), -96.28515309879803, rtol=1e-12)
    # a version-1 file with a version-2 field is not a file any contacthmm wrote
    import json

    d = json.loads(fixture.read_text())
    d["hyperparameters"]["covariance_type"] = "full"
    with pytest.raises(ModelFileError, match="covariance_type"):
        GaussianHMM.from_dict(d)
