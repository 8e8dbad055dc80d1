"""``contacthmm warm`` / ``contacthmm.warmup.warm``: after warming a model, its users' jobs compile nothing."""

import os
import subprocess
import sys
import textwrap

import pytest

from contacthmm.cli.main import main
from contacthmm.cli.warm import MAX_WARM_MODES
from contacthmm.errors import ModelError
from contacthmm.names import MODEL_NAMES, WARM_TARGETS
from contacthmm.warmup import warm

#: A fresh process that records numba's compile events while it runs a user's jobs with an
#: ARHMM-MassIndep warmed for 3 modes: the demo, then a fit of other data with 12 modes (above 8
#: the kernels are those of every number of modes).
_JOBS = textwrap.dedent("""
    import contextlib, io, sys, warnings
    from numba.core import event

    compiled = []

    class Record(event.Listener):
        def on_start(self, ev):
            compiled.append(getattr(ev.data["dispatcher"].py_func, "__qualname__", "?"))

        def on_end(self, ev):
            pass

    event.register("numba:compile", Record())
    warnings.simplefilter("ignore")
    from contacthmm.cli.main import main
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "--model", "arhmm-massindep"]) == 0
    data = push_dataset(5, masses=(0.6, 1.6), positions=(0.07, 0.17, 0.27, 0.37))
    SwitchingModel("arhmm-massindep", 12, random_state=1, max_iter=2).fit(data).score(data)
    print("warmed:", len(compiled), sorted(set(compiled)))
    from numba import njit

    njit(lambda x: x + 1)(1)      # the control: a new function compiles, and is recorded
    print("control:", len(compiled))
""")


def test_after_warming_a_model_its_jobs_compile_nothing(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "CONTACTHMM_CACHE_DIR": str(tmp_path / "kernels"),
           "CONTACTHMM_COMPILE_NOTICE": "1"}
    done = subprocess.run([sys.executable, "-m", "contacthmm", "warm", "--model", "arhmm-massindep", "--jobs", "1"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("compiling the kernels of 1 model for 3 modes on 1 process")
    assert lines[1].startswith("  arhmm-massindep: ready (") and lines[1].endswith(" s)")
    assert lines[2].startswith("done in ") and str(tmp_path / "numba") in lines[2]
    assert done.stderr == ""                     # warm announces itself: no compile notice besides
    assert any((tmp_path / "numba").rglob("*.nbi"))          # numba's index files
    assert any((tmp_path / "kernels").rglob("contacthmm_kernel_*.py"))   # the generated kernels

    jobs = subprocess.run([sys.executable, "-c", _JOBS], env=env, capture_output=True, text=True, timeout=600)
    assert jobs.returncode == 0, jobs.stderr
    assert "warmed: 0 []" in jobs.stdout, jobs.stdout
    assert "control: 0" not in jobs.stdout


def test_two_processes_report_each_target_once_and_return_them_in_order():
    seen = []
    targets = ["gaussianhmm", "arhmm-massindep"]
    seconds = warm(targets, n_modes=[3], n_jobs=2, progress=lambda name, s: seen.append((name, s)))
    assert list(seconds) == targets                    # the order asked for, whichever finished first
    assert sorted(seen) == sorted(seconds.items()) and all(s > 0 for s in seconds.values())


@pytest.mark.parametrize("kwargs, match", [
    (dict(targets=["arhmm"]), "unknown model 'arhmm': choose among arhmm-massindep, "),
    (dict(targets=[]), "no model to warm: choose among"),
    (dict(targets=["gaussianhmm"], n_modes=[0]), "from 1 to 8"),
    (dict(targets=["gaussianhmm"], n_modes=[9]), "from 1 to 8"),
    (dict(targets=["gaussianhmm"], n_modes="three"), "from 1 to 8"),
    (dict(targets=["gaussianhmm"], n_modes=[3.5]), "from 1 to 8"),
    (dict(targets=["gaussianhmm"], n_modes=[]), "from 1 to 8"),
    (dict(targets=["gaussianhmm"], emission="laplace"), "unknown emission 'laplace'"),
    (dict(targets=["gaussianhmm"], n_jobs=0), "n_jobs must be at least 1"),
    (dict(targets=["gaussianhmm"], n_jobs="two"), "n_jobs must be at least 1"),
])
def test_bad_arguments_are_refused_before_any_work(kwargs, match):
    with pytest.raises(ModelError, match=match):
        warm(**kwargs)


def test_the_targets_and_the_mode_bound_agree_with_the_package():
    from contacthmm.engine.kernels_lanes import MAX_STATES

    assert MAX_WARM_MODES == MAX_STATES
    assert WARM_TARGETS == (*MODEL_NAMES, "gaussianhmm")


@pytest.mark.parametrize("argv, words", [
    (["warm", "--model", "hmm"], "invalid choice: 'hmm'"),
    (["warm", "--modes", "9"], "up to 8"),
    (["warm", "--jobs", "0"], "positive integer"),
])
def test_cli_refuses_bad_arguments_in_one_line(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1


def _processes_with(marker: str) -> list[int]:
    """Pids of the live processes whose environment holds ``marker`` (Linux's /proc)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/environ", "rb") as f:
                    if marker.encode() in f.read():
                        pids.append(int(entry))
            except OSError:   # gone, or not ours
                pass
    return pids


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="lists processes by /proc (Linux)")
def test_sigterm_stops_the_warm_up_and_its_processes_at_once(tmp_path):
    import signal
    import time

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "CONTACTHMM_CACHE_DIR": str(tmp_path / "kernels")}
    proc = subprocess.Popen([sys.executable, "-m", "contacthmm", "warm", "--model", "arhmm-massindep", "--model",
                             "starhmm-ee", "--jobs", "2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().startswith("compiling the kernels of 2 models")
    end = time.monotonic() + 60
    while len(_processes_with(str(tmp_path))) < 3 and time.monotonic() < end:   # the command and its 2 workers
        time.sleep(0.1)
    assert len(_processes_with(str(tmp_path))) >= 3, "the workers did not start"
    start = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    lines = [ln for ln in err.splitlines() if ": warning: " not in ln]
    assert lines == ["contacthmm warm: interrupted by SIGTERM; no partial output was left"], err
    assert "ready" not in out
    while _processes_with(str(tmp_path)) and time.monotonic() < start + 15:
        time.sleep(0.1)
    assert not _processes_with(str(tmp_path)), "worker processes outlived the command"
    assert time.monotonic() - start < 15     # stopped, not waited for: a model's warm-up takes longer
