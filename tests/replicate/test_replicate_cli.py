"""``contacthmm replicate --quick`` end to end, its output, and its errors."""

import csv

import pytest

from contacthmm.cli.main import main
from contacthmm.replicate.figures import FIGURE_FILES
from contacthmm.replicate.grid import QUICK, build_cells
from contacthmm.replicate.run_cell import COLUMNS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "quick"  # does not exist yet: replicate creates it
    rc = main(["replicate", "all", "--out", str(out), "--quick", "--jobs", "2", "--quiet"])
    return rc, out


def test_quick_replication_writes_every_file(quick_run, capsys):
    rc, out = quick_run
    assert rc == 0
    for name in ["results.csv", "timings.csv", "REPORT.md", *FIGURE_FILES.values()]:
        assert (out / name).is_file(), name
    for name in FIGURE_FILES.values():
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    report = (out / "REPORT.md").read_text()
    assert "wall time" in report and "## Headline numbers" in report
    assert "0.479" in report and "0.298" in report and "85.5" in report
    for fig in ("Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6"):
        assert fig in report


def test_quick_csv_has_every_expected_cell(quick_run):
    _, out = quick_run
    with open(out / "results.csv", newline="") as fh:
        rd = csv.DictReader(fh)
        assert tuple(rd.fieldnames) == COLUMNS
        rows = list(rd)
    have = {}
    for r in rows:
        key = (r["task"], r["experiment"], r["model"], int(r["kappa"]), int(r["n_train"]), int(r["fold"]),
               r["emission_mass"])
        have.setdefault(key, set()).add(r["metric"])
    expected = set()
    for c in build_cells(QUICK):
        for exp in c.experiments:
            key = (c.task, exp, c.model, c.n_modes, c.n_train, c.fold, "true" if c.emission_mass else "false")
            expected.add(key)
            metrics = have.get(key, set())
            if exp == "horizon":
                assert metrics == {"prediction_rmse_by_horizon"}, key
            elif exp == "kappa_mass10":
                assert {"prediction_rmse", "mass_rmse", "mass_exact_fraction"} <= metrics, key
            else:
                assert {"prediction_rmse", "mass_rmse", "mass_exact_fraction", "mode_share_rank1",
                        "mode_purity", "em_iterations"} <= metrics, key
    assert set(have) == expected
    # one row per horizon (push trajectories have PUSH_N_STEPS steps) per horizon cell
    from contacthmm.sim import PUSH_N_STEPS
    hz = [r for r in rows if r["experiment"] == "horizon"]
    assert len(hz) == PUSH_N_STEPS * 4 * QUICK.push_folds
    assert all(r["horizon"] == "" for r in rows if r["experiment"] != "horizon")
    assert all(0 <= float(r["value"]) for r in rows)


def test_missing_parent_folder_is_exit_2_with_one_line(tmp_path, capsys):
    rc = main(["replicate", "push", "--out", str(tmp_path / "no" / "such"), "--quick", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "does not exist" in err


def test_out_that_is_a_file_is_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["replicate", "lift", "--out", str(f), "--quick", "--quiet"]) == 2
    assert "not a folder" in capsys.readouterr().err
