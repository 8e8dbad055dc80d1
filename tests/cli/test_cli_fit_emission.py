"""``contacthmm fit --emission KIND`` (choices from the package's registered emissions) and the
parts' kinds in ``contacthmm info``."""

import json

import pytest

from contacthmm.cli.main import main
from contacthmm.models.registry import registered_parts
from contacthmm.names import EMISSION_KINDS


def _run(args, capsys):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_the_choices_are_the_package_s_registered_emissions():
    package = tuple(kind for role, kind, cls in registered_parts()
                    if role == "emission" and cls.__module__.startswith("contacthmm."))
    assert EMISSION_KINDS == package


def test_help_lists_the_emission_kinds(capsys):
    with pytest.raises(SystemExit) as info:
        main(["fit", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "--emission KIND" in out and all(kind in out for kind in EMISSION_KINDS)


def test_emission_option_fits_the_named_part_and_info_shows_the_kinds(tmp_path, data_csv, capsys):
    common = ["fit", data_csv, "--model", "arhmm-massindep", "--modes", "2", "--init", "kmeans", "--max-iter", "5",
              "--seed", "1", "--quiet"]
    rc, out, err = _run(common + ["--emission", "residual-gaussian", "--out", tmp_path / "a.json"], capsys)
    assert rc == 0, err
    assert "fitted arhmm-massindep (residual-gaussian emission)" in out
    rc, _, err = _run(common + ["--out", tmp_path / "b.json"], capsys)
    assert rc == 0, err
    # the preset's emission named or not: the same model, and a preset's file
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a == b and "emission" not in a["hyper"] and a["parts"]["emission"]["kind"] == "residual-gaussian"
    rc, out, err = _run(["info", tmp_path / "a.json"], capsys)
    assert rc == 0, err
    assert "parts: initial 'categorical', transitions 'stationary', emission 'residual-gaussian'" in out


def test_an_unknown_emission_is_one_line_naming_the_kinds(tmp_path, data_csv, capsys):
    with pytest.raises(SystemExit) as info:
        main(["fit", str(data_csv), "--model", "arhmm-massindep", "--modes", "2", "--out", str(tmp_path / "m.json"),
              "--emission", "laplace"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--emission: invalid choice: 'laplace'" in err
    assert all(kind in err for kind in EMISSION_KINDS)
    assert not (tmp_path / "m.json").exists()
