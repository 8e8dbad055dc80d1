"""The training sample rate: recorded by fit, kept by the model file (version 2), checked on use;
version-1 files (written by the code before it) still load."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from contacthmm.data.sample_rate import SAMPLE_RATE_TOLERANCE, sample_rate
from contacthmm.errors import ModelFileError, SampleRateWarning
from contacthmm.inference.mass import estimate_mass, estimate_mass_continuous
from contacthmm.inference.prediction import predict
from contacthmm.model_files import load_model, save_model
from contacthmm.models.switching import SwitchingModel
from contacthmm.sim import push_dataset

FIXTURES = Path(__file__).parent / "fixtures"
V1_SCORES = {"arhmm-massdep": 4878.257381666269, "starhmm-ee": 4882.139031046051}


def retimed(trajs, period):
    return [t.replace(times=period * np.arange(len(t))) for t in trajs]


@pytest.fixture(scope="module")
def fitted():
    train = push_dataset(seed=1, masses=[0.1, 1.1], positions=[0.05, 0.07, 0.09])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SwitchingModel("arhmm-massindep", n_modes=2, max_iter=3, random_state=0).fit(train)


def test_sample_rate_is_the_median_step():
    data = push_dataset(seed=0, masses=[0.1], positions=[0.05, 0.07])
    assert sample_rate(data) == pytest.approx(2.0, rel=1e-12)  # the paper's 2 Hz
    jittered = [t.replace(times=t.times + np.r_[0.0, 0.3, np.zeros(len(t) - 2)]) for t in data]
    assert sample_rate(jittered) == pytest.approx(2.0, rel=1e-12)  # one late stamp does not move the median
    assert sample_rate([t.replace(times=None) for t in data]) is None


def test_fit_records_the_rate_and_the_file_keeps_it(fitted, tmp_path):
    assert fitted.sample_rate_ == pytest.approx(2.0)
    path = tmp_path / "m.json"
    save_model(fitted, path)
    d = json.loads(path.read_text())
    assert d["version"] == 2 and d["sample_rate"] == pytest.approx(2.0)
    assert load_model(path).sample_rate_ == fitted.sample_rate_
    untimed = push_dataset(seed=1, masses=[0.1], positions=[0.05, 0.07])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = SwitchingModel("arhmm-massindep", n_modes=1, max_iter=2).fit([t.replace(times=None) for t in untimed])
    assert m.sample_rate_ is None
    save_model(m, tmp_path / "u.json")
    assert json.loads((tmp_path / "u.json").read_text())["sample_rate"] is None
    assert load_model(tmp_path / "u.json").sample_rate_ is None


@pytest.mark.parametrize("bad", [0, -2.0, "2 Hz", True])
def test_file_sample_rate_is_validated(fitted, tmp_path, bad):
    path = tmp_path / "m.json"
    save_model(fitted, path)
    d = json.loads(path.read_text())
    d["sample_rate"] = bad
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match="sample_rate"):
        load_model(path)


def test_version_2_file_needs_the_field_and_version_1_refuses_it(fitted, tmp_path):
    path = tmp_path / "m.json"
    save_model(fitted, path)
    d = json.loads(path.read_text())
    del d["sample_rate"]
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match="missing field 'sample_rate'"):
        load_model(path)
    d["version"], d["sample_rate"] = 1, 2.0
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match="sample_rate.*not a field"):
        load_model(path)


@pytest.mark.parametrize("name", sorted(V1_SCORES))
def test_version_1_files_written_by_the_previous_code_load(name):
    model = load_model(FIXTURES / f"{name}_v1.json")
    assert model.model == name and model.sample_rate_ is None
    data = push_dataset(seed=0, masses=[0.1, 1.1], positions=[0.05, 0.07])
    with warnings.catch_warnings():
        warnings.simplefilter("error", SampleRateWarning)  # no rate recorded: nothing to warn about
        assert model.score(data) == pytest.approx(V1_SCORES[name], rel=1e-12)


def test_other_rate_warns_in_every_use(fitted):
    data = push_dataset(seed=0, masses=[0.1, 1.1], positions=[0.05])
    slow = retimed(data, 1.0)  # 1 Hz against the model's 2 Hz
    uses = {
        "scoring": lambda d: fitted.score(d),
        "decoding": lambda d: fitted.decode(d),
        "mode inference": lambda d: fitted.predict_proba(d),
        "segmentation": lambda d: fitted.segment(d),
        "mass estimation": lambda d: estimate_mass(fitted, d, [0.1, 1.1]),
        "prediction": lambda d: predict(fitted, d, 2, random_state=0),
    }
    for what, use in uses.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            use(slow)
        rate = [w for w in caught if issubclass(w.category, SampleRateWarning)]
        assert len(rate) == 1, what
        text = str(rate[0].message)
        assert text.startswith(f"{what}: the data are sampled at 1 Hz") and "fitted on data at 2 Hz" in text
        with warnings.catch_warnings():
            warnings.simplefilter("error", SampleRateWarning)
            use(data)  # the model's own rate: silent
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        estimate_mass_continuous(fitted, slow[:1], (0.1, 1.1), grid_points=5)
    assert sum(issubclass(w.category, SampleRateWarning) for w in caught) == 1


def test_tolerance_boundary(fitted):
    data = push_dataset(seed=0, masses=[0.1], positions=[0.05])
    with warnings.catch_warnings():
        warnings.simplefilter("error", SampleRateWarning)
        fitted.score(retimed(data, 0.5 * (1 + 0.9 * SAMPLE_RATE_TOLERANCE)))  # within: silent
        fitted.score([t.replace(times=None) for t in data])  # no times: nothing to compare
    with pytest.warns(SampleRateWarning):
        fitted.score(retimed(data, 0.5 * (1 + 1.2 * SAMPLE_RATE_TOLERANCE)))


def test_describe_states_the_rate_and_the_cli_warns_in_one_line(fitted, tmp_path, capsys):
    from contacthmm.cli.main import main
    from contacthmm.data import write_csv

    assert "training data sampled at 2 Hz (a step of 0.5 s)" in fitted.describe()
    save_model(fitted, tmp_path / "m.json")
    data = push_dataset(seed=0, masses=[0.1], positions=[0.05])
    write_csv(retimed(data, 0.25), tmp_path / "fast.csv")
    assert main(["segment", str(tmp_path / "m.json"), str(tmp_path / "fast.csv"), "--out", str(tmp_path / "s.csv"),
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("contacthmm segment: warning: segmentation: the data are sampled at 4 Hz")
    assert err.count("\n") == 1
    header = (tmp_path / "s.csv").read_text().splitlines()[0]
    assert header.startswith("trajectory,step,time,mode")
