"""Command line: fit -> save -> info -> estimate-mass -> predict, and every bad input."""

import json
import sys

import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv
from contacthmm.model_files import load_model


def _run(args, capsys):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_round_trip(tmp_path, data_csv, capsys):
    model = tmp_path / "m.json"
    rc, out, err = _run(["fit", data_csv, "--model", "arhmm-massindep", "--modes", "3", "--init", "kmeans",
                         "--out", model, "--seed", "1"], capsys)
    assert rc == 0, err
    assert "fitted arhmm-massindep" in out and model.exists()
    m = load_model(model)
    trajs = list(read_csv(data_csv))
    assert m.score(trajs) == pytest.approx(m.log_likelihood_, rel=1e-12)

    rc, out, err = _run(["info", model], capsys)
    assert rc == 0 and "3 modes" in out and "mode 2:" in out

    est = tmp_path / "est.csv"
    rc, out, err = _run(["estimate-mass", model, data_csv, "--masses", "0.5,1.0,1.5", "--out", est], capsys)
    assert rc == 0, err
    assert "mass RMSE" in out
    lines = est.read_text().splitlines()
    assert lines[0] == "trajectory,mass_true,mass_map,logpost:0.5,logpost:1,logpost:1.5"
    assert len(lines) == 1 + len(trajs)
    row = lines[1].split(",")
    lp = np.array([float(v) for v in row[3:]])
    assert np.exp(lp).sum() == pytest.approx(1.0)

    rc, out, err = _run(["estimate-mass", model, data_csv, "--continuous", "0.2,2.0"], capsys)
    assert rc == 0, err and "mass RMSE" in out

    pred = tmp_path / "pred.csv"
    rc, out, err = _run(["predict", model, data_csv, "--samples", "3", "--out", pred], capsys)
    assert rc == 0, err
    assert "prediction RMSE" in out
    p = read_csv(pred)
    assert len(p) == 3 * len(trajs)
    assert {t.meta_value("sample") for t in p} == {"0", "1", "2"}


def test_covariance_type_option(tmp_path, data_csv, capsys):
    model = tmp_path / "m.json"
    rc, out, err = _run(["fit", data_csv, "--model", "arhmm-massindep", "--modes", "2", "--init", "kmeans",
                         "--covariance-type", "diag", "--max-iter", "5", "--out", model], capsys)
    assert rc == 0, err
    m = load_model(model)
    assert m.covariance_type == "diag" and m.emission_.covariance_type == "diag"
    S = m.emission_.Sigma_
    assert np.all(S[:, 0, 1] == 0) and np.all(S[:, 1, 0] == 0)
    assert json.loads(model.read_text())["hyper"]["covariance_type"] == "diag"
    with pytest.raises(SystemExit) as exc:
        _run(["fit", data_csv, "--model", "arhmm-massindep", "--modes", "2", "--covariance-type", "block",
              "--out", tmp_path / "n.json"], capsys)
    assert exc.value.code == 2 and not (tmp_path / "n.json").exists()


def test_trajectory_selection(tmp_path, data_csv, capsys):
    model = tmp_path / "m.json"
    ids = [t.id for t in read_csv(data_csv)][:2]
    rc, out, err = _run(["fit", data_csv, "--model", "arhmm-massdep", "--modes", "2", "--init", "kmeans",
                         "--trajectories", ",".join(ids), "--out", model], capsys)
    assert rc == 0, err and "on 2 trajectories" in out


def _fitted(tmp_path, data_csv, capsys):
    model = tmp_path / "m.json"
    assert _run(["fit", data_csv, "--model", "arhmm-massindep", "--modes", "2", "--init", "kmeans",
                 "--out", model], capsys)[0] == 0
    return model


def _assert_clean_failure(rc, out, err, phrase):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert phrase in err, err


def test_missing_file(tmp_path, capsys):
    rc, out, err = _run(["fit", tmp_path / "nope.csv", "--model", "arhmm-massindep", "--modes", "2",
                         "--out", tmp_path / "m.json"], capsys)
    _assert_clean_failure(rc, out, err, "file not found")
    assert not (tmp_path / "m.json").exists()


def test_bad_csv_and_nan(tmp_path, data_csv, capsys):
    bad = tmp_path / "bad.csv"
    text = data_csv.read_text().splitlines()
    parts = text[3].split(",")
    parts[3] = "nan"
    bad.write_text("\n".join(text[:3] + [",".join(parts)] + text[4:]) + "\n")
    rc, out, err = _run(["fit", bad, "--model", "arhmm-massindep", "--modes", "2", "--out", tmp_path / "m.json"],
                        capsys)
    _assert_clean_failure(rc, out, err, "line 4")
    assert not (tmp_path / "m.json").exists()


def test_unknown_model_and_bad_modes(tmp_path, data_csv, capsys):
    with pytest.raises(SystemExit) as e:
        main(["fit", str(data_csv), "--model", "hmm", "--modes", "2", "--out", str(tmp_path / "m.json")])
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["fit", str(data_csv), "--model", "arhmm-massindep", "--modes", "0", "--out", str(tmp_path / "m.json")])
    assert e.value.code == 2
    assert "positive integer" in capsys.readouterr().err


def test_starhmm_needs_features(tmp_path, data_csv, capsys):
    rc, out, err = _run(["fit", data_csv, "--model", "starhmm-ee", "--modes", "2", "--out", tmp_path / "m.json"],
                        capsys)
    _assert_clean_failure(rc, out, err, "--features")


def test_wrong_version_and_garbage_model_file(tmp_path, data_csv, capsys):
    model = _fitted(tmp_path, data_csv, capsys)
    d = json.loads(model.read_text())
    d["version"] = 99
    bad = tmp_path / "v99.json"
    bad.write_text(json.dumps(d))
    rc, out, err = _run(["info", bad], capsys)
    _assert_clean_failure(rc, out, err, "version 99")
    garbage = tmp_path / "g.json"
    garbage.write_text("{not json")
    rc, out, err = _run(["estimate-mass", garbage, data_csv, "--masses", "1"], capsys)
    _assert_clean_failure(rc, out, err, "not valid JSON")
    d = json.loads(model.read_text())
    d["parts"]["emission"]["Sigma"][0][0][0] = -1.0
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps(d))
    rc, out, err = _run(["info", neg], capsys)
    _assert_clean_failure(rc, out, err, "positive definite")


def test_estimate_mass_options(tmp_path, data_csv, capsys):
    model = _fitted(tmp_path, data_csv, capsys)
    rc, out, err = _run(["estimate-mass", model, data_csv], capsys)
    _assert_clean_failure(rc, out, err, "exactly one of")
    rc, out, err = _run(["estimate-mass", model, data_csv, "--masses", "a,b"], capsys)
    _assert_clean_failure(rc, out, err, "comma-separated numbers")
    out_path = tmp_path / "missing" / "est.csv"
    rc, out, err = _run(["estimate-mass", model, data_csv, "--masses", "1", "--out", out_path], capsys)
    _assert_clean_failure(rc, out, err, "does not exist")


def test_massdep_unseen_mass_is_one_line(tmp_path, data_csv, capsys):
    model = tmp_path / "md.json"
    assert _run(["fit", data_csv, "--model", "arhmm-massdep", "--modes", "2", "--init", "kmeans", "--out", model],
                capsys)[0] == 0
    rc, out, err = _run(["estimate-mass", model, data_csv, "--masses", "0.75"], capsys)
    _assert_clean_failure(rc, out, err, "not a setting seen in training")
    rc, out, err = _run(["estimate-mass", model, data_csv, "--continuous", "0.1,2"], capsys)
    _assert_clean_failure(rc, out, err, "training masses")


def test_help_is_fast_and_imports_nothing_heavy():
    import subprocess
    code = ("import sys, contacthmm.cli.main as m; p = m.build_parser(); "
            "print(int(any(k.startswith(('numpy', 'numba', 'scipy', 'sklearn', 'matplotlib')) for k in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "0"


def test_every_lazy_export_resolves():
    import contacthmm

    for name in contacthmm._LAZY:
        assert getattr(contacthmm, name) is not None
