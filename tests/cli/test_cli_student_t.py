"""``contacthmm fit --emission student-t``, then the fitted file through info, estimate-mass and
predict: the command line's whole path with the Student-t residual emission."""

import json

from contacthmm.cli.main import main
from contacthmm.data.csv_format import write_csv
from contacthmm.model_files import load_model
from contacthmm.parts.emission_student_t import StudentTResidualEmission
from tests.models._synthetic import dataset


def test_fit_info_estimate_mass_and_predict_with_the_student_t(tmp_path, capsys):
    data = tmp_path / "data.csv"
    write_csv(dataset([0.5, 1.0, 1.5], 2, seed=3, n_steps=20), data)
    model = tmp_path / "m.json"
    rc = main(["fit", str(data), "--model", "starhmm-ee", "--modes", "3", "--features", "box-hand, desired-hand, mass",
               "--emission", "student-t", "--max-iter", "5", "--seed", "0", "--quiet", "--out", str(model)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "(student-t emission)" in out
    saved = json.loads(model.read_text())
    assert saved["parts"]["emission"]["kind"] == "student-t"
    assert isinstance(load_model(model).emission_, StudentTResidualEmission)
    assert main(["info", str(model)]) == 0
    assert "emission 'student-t'" in capsys.readouterr().out
    rc = main(["estimate-mass", str(model), str(data), "--masses", "0.5,1.0,1.5", "--out", str(tmp_path / "mass.csv")])
    assert rc == 0, capsys.readouterr().err
    assert len((tmp_path / "mass.csv").read_text().splitlines()) == 7   # a header and the six trajectories
    rc = main(["predict", str(model), str(data), "--samples", "3", "--seed", "1", "--out", str(tmp_path / "pred")])
    assert rc == 0, capsys.readouterr().err
