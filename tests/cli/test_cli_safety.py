"""What the command line promises (docs/safety.md), through the real console script.

Every refused case: exit status 2, one line on stderr without "Traceback", no output and no
``.part`` file left, every input file's bytes unchanged.  Read-only and full disks are simulated
by a driver that runs the same ``main`` with the writer patched to raise ``OSError(EROFS)`` or
``OSError(ENOSPC)``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from contacthmm.data.csv_format import write_csv
from contacthmm.model_files import save_model
from contacthmm.models.switching import SwitchingModel
from contacthmm.sim import PUSH_POSITIONS, push_dataset

ENV = dict(os.environ)

# Runs `contacthmm ARGS` with one fault injected (CONTACTHMM_TEST_FAULT):
#   enospc:N  the N-th temporary output file opened for writing fails with ENOSPC (1 = the first)
#   erofs     creating any temporary output fails with EROFS (a read-only file system)
#   dask      the replication's scheduler timeout is 1 s instead of 10 (an unreachable scheduler)
#   memory:B  the system reports B bytes of memory available
#   hang:N    the N-th temporary output file opened for writing (a file named .part, or one inside
#             a .part folder) is created, then the process sleeps: a test sends it a signal
DRIVER = r"""
import builtins, errno, os, sys, tempfile, time
fault = os.environ.get("CONTACTHMM_TEST_FAULT", "")
if fault.startswith("hang:"):
    target, seen, real_open = int(fault.split(":")[1]), [0], builtins.open
    def hanging_open(file, mode="r", *args, **kwargs):
        if ".part" in str(file) and any(c in mode for c in "wax"):
            seen[0] += 1
            if seen[0] == target:
                real_open(file, mode, *args, **kwargs).close()
                time.sleep(600)
        return real_open(file, mode, *args, **kwargs)
    builtins.open = hanging_open
elif fault.startswith("memory:"):
    import contacthmm.limits
    contacthmm.limits.available_memory = lambda: int(fault.split(":")[1])
elif fault.startswith("enospc:"):
    target, seen, real_open = int(fault.split(":")[1]), [0], builtins.open
    def fake_open(file, mode="r", *args, **kwargs):
        if str(file).endswith(".part") and any(c in mode for c in "wax"):
            seen[0] += 1
            if seen[0] == target:
                real_open(file, mode, *args, **kwargs).close()   # the file exists, then the disk is full
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(file))
        return real_open(file, mode, *args, **kwargs)
    builtins.open = fake_open
elif fault == "erofs":
    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
    tempfile.mkstemp = tempfile.mkdtemp = refuse
elif fault == "dask":
    import contacthmm.replicate.runners as runners
    runners.CONNECT_TIMEOUT = 1
from contacthmm.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def cli(*args, cwd, fault=None):
    """Run the console script (``python -m contacthmm``), or the driver when a fault is injected."""
    cmd = [sys.executable, "-m", "contacthmm"] if fault is None else [sys.executable, "-c", DRIVER]
    env = dict(ENV, CONTACTHMM_TEST_FAULT=fault or "")
    return subprocess.run(cmd + [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_refused(proc, phrase: str) -> None:
    # warnings (e.g. EM stopping at a small --max-iter) are one line each and not the error
    lines = [ln for ln in proc.stderr.strip().splitlines() if ": warning: " not in ln]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert phrase in proc.stderr, proc.stderr


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder with push.csv (10 simulated pushes) and m.json (an ARHMM-MassIndep fitted on them)."""
    d = tmp_path_factory.mktemp("cli")
    data = push_dataset(seed=0, positions=PUSH_POSITIONS[:2])
    write_csv(data, d / "push.csv")
    model = SwitchingModel("arhmm-massindep", 2, init="kmeans", max_iter=5, random_state=0).fit(data)
    save_model(model, d / "m.json")
    return d


@pytest.fixture()
def folder(work, tmp_path):
    """A fresh copy of the work folder for one test."""
    for name in ("push.csv", "m.json"):
        (tmp_path / name).write_bytes((work / name).read_bytes())
    return tmp_path


def refused_cleanly(folder, args, phrase, fault=None):
    before = snapshot(folder)
    proc = cli(*args, cwd=folder, fault=fault)
    assert_refused(proc, phrase)
    assert snapshot(folder) == before, "an input changed or an output / .part file was left"
    return proc


# ------------------------------------------------------------------ 1. an output that is an input
@pytest.mark.parametrize("args", [
    ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "push.csv"],
    ["estimate-mass", "m.json", "push.csv", "--masses", "0.1,0.6", "--out", "push.csv"],
    ["estimate-mass", "m.json", "push.csv", "--masses", "0.1,0.6", "--out", "m.json"],
    ["predict", "m.json", "push.csv", "--out", "./push.csv"],
    ["plot", "push.csv", "--out", "push.csv"],
    ["simulate", "push", "--out", "s.csv", "--plot", "s.csv"],
], ids=["fit", "estimate-data", "estimate-model", "predict", "plot", "simulate-plot"])
def test_output_that_is_an_input_is_refused(folder, args):
    refused_cleanly(folder, args, "also an input")


def test_output_that_is_a_link_to_an_input_is_refused(folder):
    os.symlink("push.csv", folder / "link.csv")
    refused_cleanly(folder, ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "link.csv"],
                    "also an input")


# --------------------------------------------------------------- 2. unwritable output, up front
@pytest.mark.parametrize("out, phrase", [
    ("nodir/o.json", "does not exist"),
    ("push.csv/o.json", "is a file, not a folder"),
    (".", "it is a folder"),
])
def test_bad_output_locations_are_found_before_any_work(folder, out, phrase):
    refused_cleanly(folder, ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", out], phrase)


@pytest.mark.parametrize("args", [
    ["estimate-mass", "m.json", "push.csv", "--masses", "0.1,0.6", "--out", "e.csv"],
    ["plot", "push.csv", "--out", "p.png"],
    ["simulate", "push", "--n-per-mass", "1", "--out", "s.csv"],
], ids=["estimate-mass", "plot", "simulate"])
@pytest.mark.parametrize("fault, reason", [("enospc:1", "No space left on device"), ("erofs", "Read-only file system")])
def test_full_or_read_only_disk_is_one_line_naming_the_users_path(folder, args, fault, reason):
    proc = refused_cleanly(folder, args, reason, fault=fault)
    assert f"cannot write {args[-1]}:" in proc.stderr and ".part" not in proc.stderr


def test_fit_on_a_full_disk_leaves_nothing(folder):
    proc = refused_cleanly(folder, ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--init",
                                    "kmeans", "--max-iter", "2", "--out", "m2.json", "--quiet"],
                           "cannot write m2.json: No space left on device", fault="enospc:1")
    assert proc.stdout == ""


# ------------------------------------------------------------------- 3. multi-file outputs
def test_simulate_with_a_plot_in_a_missing_folder_writes_no_csv(folder):
    refused_cleanly(folder, ["simulate", "push", "--out", "s.csv", "--plot", "nodir/s.png"], "does not exist")


def test_simulate_with_a_plot_on_a_full_disk_writes_neither_file(folder):
    # the CSV is written completely, the plot fails: neither may be left
    refused_cleanly(folder, ["simulate", "push", "--n-per-mass", "1", "--out", "s.csv", "--plot", "s.png"],
                    "cannot write s.png: No space left on device", fault="enospc:2")


@pytest.mark.parametrize("command", [["lfd", "mixed"], ["replicate", "push", "--quick"]], ids=["lfd", "replicate"])
def test_output_folders_are_checked_before_any_work(folder, command):
    refused_cleanly(folder, command + ["--out", "nodir/run"], "does not exist")
    refused_cleanly(folder, command + ["--out", "push.csv"], "not a folder")
    (folder / "mine").mkdir()
    (folder / "mine" / "notes.txt").write_text("keep me")
    refused_cleanly(folder, command + ["--out", "mine"], "holds files this command does not write")
    refused_cleanly(folder, command + ["--out", "."], "current folder")


def test_unreachable_dask_scheduler_leaves_no_folder(folder):
    refused_cleanly(folder, ["replicate", "push", "--quick", "--out", "run", "--scheduler", "tcp://127.0.0.1:9",
                             "--quiet"], "cannot connect to the Dask scheduler", fault="dask")


# ---------------------------------------------------------------------------- 4. closed pipes
def closed_stdout(args, cwd):
    """Run with standard output a pipe whose reader has gone away before anything was written."""
    proc = subprocess.Popen([sys.executable, "-m", "contacthmm"] + [str(a) for a in args], cwd=cwd, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    return proc.wait(timeout=300), err


@pytest.mark.parametrize("args", [["info", "m.json"],
                                  ["estimate-mass", "m.json", "push.csv", "--masses", "0.1,0.6,1.1"],
                                  ["fit", "--help"]],
                         ids=["info", "estimate-mass", "help"])
def test_closed_pipe_is_a_quiet_exit(folder, args):
    before = snapshot(folder)
    rc, err = closed_stdout(args, folder)
    assert (rc, err) == (141, "")
    assert snapshot(folder) == before


def test_fit_verbose_into_a_closed_pipe_still_writes_the_model(folder):
    rc, err = closed_stdout(["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--init", "kmeans",
                             "--max-iter", "3", "--verbose", "--out", "m2.json"], folder)
    assert (rc, err) == (141, "")
    assert json.loads((folder / "m2.json").read_text())["format"] == "contacthmm-switching-model"


# ----------------------------------------------------------------- 5. hand-edited model files
def test_corrupted_model_file_is_one_line_naming_file_and_field(folder):
    d = json.loads((folder / "m.json").read_text())
    d["parts"]["transitions"]["T"][0] = [1.5, 0.0]
    (folder / "m.json").write_text(json.dumps(d))
    proc = refused_cleanly(folder, ["info", "m.json"], "field parts.transitions.T[0]: probabilities must sum to 1")
    assert "m.json" in proc.stderr
    (folder / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    refused_cleanly(folder, ["estimate-mass", "deep.json", "push.csv", "--masses", "0.1"], "nested too deeply")


def test_a_gaussian_hmm_file_given_to_a_switching_command_says_what_it_is(folder):
    import numpy as np

    from contacthmm.lfd import GaussianHMM

    GaussianHMM.from_params([1.0], [[1.0]], [[0.0]], [np.eye(1)]).save(folder / "hmm.json")
    refused_cleanly(folder, ["info", "hmm.json"], "holds a Gaussian HMM")


# ------------------------------------------------------------------ 6. absurd but finite values
def test_values_beyond_the_representable_range_name_file_trajectory_step_and_column(folder):
    text = (folder / "push.csv").read_text().splitlines()
    header = text[0].split(",")
    row = text[3].split(",")
    col = next(i for i, h in enumerate(header) if h.startswith("state:"))
    row[col] = "1e300"
    text[3] = ",".join(row)
    (folder / "big.csv").write_text("\n".join(text) + "\n")
    for args in (["fit", "big.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "o.json"],
                 ["estimate-mass", "m.json", "big.csv", "--masses", "0.1,0.6"]):
        proc = refused_cleanly(folder, args, "outside the range a model can compute with")
        assert f"big.csv: trajectory '{row[0]}', step 2, column {header[col]}" in proc.stderr


@pytest.mark.parametrize("option, value, phrase", [
    ("--masses", "1e300,0.6", "outside the representable range"),
    ("--continuous", "0.1,1e300", "outside the representable range"),
    ("--masses", "0.1,nan", "outside the representable range"),
])
def test_absurd_option_values_are_refused(folder, option, value, phrase):
    refused_cleanly(folder, ["estimate-mass", "m.json", "push.csv", option, value], phrase)


# ------------------------------------------------------------------------------------- 7. seeds
@pytest.mark.parametrize("args", [
    ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "o.json"],
    ["predict", "m.json", "push.csv"],
    ["demo"],
    ["simulate", "push", "--out", "s.csv"],
    ["replicate", "push", "--out", "run"],
    ["lfd", "mixed", "--out", "run"],
], ids=["fit", "predict", "demo", "simulate", "replicate", "lfd"])
def test_one_seed_rule_for_every_command(folder, args):
    refused_cleanly(folder, args + ["--seed", "-1"], "expected a seed (an integer from 0 to 2**63 - 1), got -1")


# ----------------------------------------------------------------------- 9. misleading messages
def test_negative_looking_values_reach_the_option(folder):
    refused_cleanly(folder, ["estimate-mass", "m.json", "push.csv", "--masses", "-1,0.6"], "--masses: -1 is negative")


def test_duplicate_candidate_masses_are_refused(folder):
    refused_cleanly(folder, ["estimate-mass", "m.json", "push.csv", "--masses", "0.1,0.1,1.1"], "given twice")


def test_csv_named_npz_is_called_a_text_file(folder):
    (folder / "data.npz").write_bytes((folder / "push.csv").read_bytes())
    proc = refused_cleanly(folder, ["predict", "m.json", "data.npz"], "a CSV file? name it .csv")
    assert "pickle" not in proc.stderr


def test_non_finite_tolerance_and_features_are_refused_before_fitting(folder):
    refused_cleanly(folder, ["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--tol", "inf",
                             "--out", "o.json"], "expected a finite number >= 0")
    refused_cleanly(folder, ["fit", "push.csv", "--model", "starhmm-ee", "--modes", "2", "--features", "1e300*mass",
                             "--out", "o.json"], "--features: '1e+300*mass' takes values outside")


def test_predict_estimates_memory_up_front(folder):
    # 10 pushes x 121 rows x 4 values (2 states, 1 command, the mode) x 1,000 samples x 32 bytes
    # = 0.155 GB, more than the 0.1 GB available
    proc = refused_cleanly(folder, ["predict", "m.json", "push.csv", "--samples", "1000"], "GB of memory",
                           fault=f"memory:{10**8}")
    assert "--samples 1000 for 10 trajectories would need about 0.155 GB of memory, and 0.1 GB" in proc.stderr


def test_estimate_on_a_bound_of_the_interval_is_said(folder):
    proc = cli("estimate-mass", "m.json", "push.csv", "--continuous", "5,6", cwd=folder)
    assert proc.returncode == 0, proc.stderr
    assert ("contacthmm estimate-mass: warning: 10 of 10 estimates sit on the lower bound 5 kg of the mass interval"
            in proc.stderr)
