"""Bounds, signals, names and links (docs/safety.md, "Limits, signals and names").

Same harness as ``test_cli_safety.py``: the real console script in a subprocess; a refused
command exits 2 with one stderr line and leaves every input's bytes unchanged and nothing else.
Signals are really sent, from this process, to a command running in a subprocess.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from contacthmm.limits import MAX_EM_ITERATIONS, MAX_FOLDS, MAX_JOBS, MAX_MODES, MAX_REPETITIONS, MAX_RESTARTS, \
    MAX_SAMPLES
from tests.cli.test_cli_safety import DRIVER, ENV, cli, refused_cleanly, snapshot

FIT = ["fit", "push.csv", "--out", "o.json"]
SELECT = ["select", "push.csv", "--model", "arhmm-massindep", "--out", "sel"]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    from contacthmm.data.csv_format import write_csv
    from contacthmm.model_files import save_model
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import PUSH_POSITIONS, push_dataset

    d = tmp_path_factory.mktemp("guards")
    data = push_dataset(seed=0, positions=PUSH_POSITIONS[:2])
    write_csv(data, d / "push.csv")
    save_model(SwitchingModel("arhmm-massindep", 2, init="kmeans", max_iter=5, random_state=0).fit(data), d / "m.json")
    return d


@pytest.fixture()
def folder(work, tmp_path):
    for name in ("push.csv", "m.json"):
        (tmp_path / name).write_bytes((work / name).read_bytes())
    return tmp_path


# ------------------------------------------------------------------------------ 1. bounds
def parse_refusal(args, capsys):
    """Run ``main`` in this process; return (stderr, seconds) of a refusal while parsing."""
    from contacthmm.cli.main import main

    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    seconds = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1, err
    return err, seconds


@pytest.mark.parametrize("args, option, limit", [
    (FIT + ["--model", "arhmm-massindep", "--modes", "1000000"], "--modes", MAX_MODES),
    (FIT + ["--model", "arhmm-massdep", "--modes", "1000000"], "--modes", MAX_MODES),
    (FIT + ["--model", "starhmm-std", "--features", "mass", "--modes", "1000000"], "--modes", MAX_MODES),
    (FIT + ["--model", "starhmm-ee", "--features", "mass", "--modes", "1000000"], "--modes", MAX_MODES),
    (FIT + ["--model", "starhmm-ee", "--modes", "3", "--n-init", "100000000"], "--n-init", MAX_RESTARTS),
    (FIT + ["--model", "starhmm-ee", "--modes", "3", "--max-iter", "10" * 30], "--max-iter", MAX_EM_ITERATIONS),
    (SELECT + ["--folds", "1000000"], "--folds", MAX_FOLDS),
    (SELECT + ["--jobs", "1000000"], "--jobs", MAX_JOBS),
    (SELECT + ["--n-init", "1000000"], "--n-init", MAX_RESTARTS),
    (["predict", "m.json", "push.csv", "--samples", "1000000000"], "--samples", MAX_SAMPLES),
    (["simulate", "lift", "--out", "l.csv", "--repetitions", "100000000"], "--repetitions", MAX_REPETITIONS),
    (["replicate", "push", "--out", "run", "--jobs", "100000"], "--jobs", MAX_JOBS),
    (["replicate", "push", "--out", "run", "--max-iter", "100000000"], "--max-iter", MAX_EM_ITERATIONS),
    (["demo", "--modes", "5000"], "--modes", MAX_MODES),
    (["lfd", "fit", "d.csv", "--states", "1000000", "--out", "p.json"], "--states", MAX_MODES),
    (["lfd", "fit", "d.csv", "--states", "2", "--n-init", "1000000", "--out", "p.json"], "--n-init", MAX_RESTARTS),
], ids=lambda v: v if isinstance(v, str) else None)
def test_count_options_are_refused_while_parsing_naming_option_and_limit(folder, monkeypatch, capsys, args,
                                                                         option, limit):
    monkeypatch.chdir(folder)
    err, seconds = parse_refusal(args, capsys)
    assert f"argument {option}: expected a positive integer up to {limit:,} (the limit on" in err
    assert seconds < 1.0  # before any file is read or array made
    assert sorted(os.listdir(folder)) == ["m.json", "push.csv"]


def test_the_four_models_get_the_same_message_for_too_many_modes(folder, monkeypatch, capsys):
    monkeypatch.chdir(folder)
    messages = {parse_refusal(FIT + ["--model", m, "--modes", "1000000"], capsys)[0]
                for m in ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee")}
    assert len(messages) == 1


def test_a_huge_number_is_not_echoed_whole(folder, monkeypatch, capsys):
    monkeypatch.chdir(folder)
    err, _ = parse_refusal(FIT + ["--model", "starhmm-ee", "--modes", "9" * 5000], capsys)
    assert "expected a positive integer up to 1,000" in err and len(err) < 300


@pytest.mark.parametrize("modes, phrase", [
    ("1-3,5-2", "the range '5-2' is reversed; write 2-5"),
    ("1,,3", "has an empty piece"),
    ("1-3,", "has an empty piece"),
    ("1-30000000", "'1-30000000' is outside 1 to 1,000 (the limit on modes)"),
    ("0-3", "is outside 1 to 1,000"),
    ("3-", "got '3-'"),
    ("2,1-3", "gives kappa 2 twice"),
])
def test_modes_ranges_are_checked_piece_by_piece(folder, modes, phrase):
    t0 = time.perf_counter()
    refused_cleanly(folder, SELECT + ["--modes", modes], phrase)
    assert time.perf_counter() - t0 < 30  # a subprocess's start; no 30-million-element list is made


def test_parse_modes_expands_valid_pieces():
    from contacthmm.cli.select import parse_modes

    assert parse_modes("1-3,6") == [1, 2, 3, 6]
    assert parse_modes(" 7 , 2-2") == [2, 7]
    assert parse_modes(f"1-{MAX_MODES}") == list(range(1, MAX_MODES + 1))


def test_fit_refuses_more_modes_than_memory_holds_before_any_array(folder):
    # STARHMM-STD holds (T, K, K) arrays: 1,200 steps x 1,000^2 modes x 48 bytes = 57.6 GB at least
    proc = refused_cleanly(folder, FIT + ["--model", "starhmm-std", "--features", "mass", "--modes", "1000"],
                           "starhmm-std with 1000 modes on 1200 steps would need about", fault=f"memory:{10**9}")
    assert "use fewer modes or less data" in proc.stderr


# --------------------------------------------------------------------- 2. the Python API
def test_switching_model_refuses_absurd_counts_at_fit_without_allocating():
    from contacthmm.errors import ModelError
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import PUSH_POSITIONS, push_dataset

    data = push_dataset(seed=0, positions=PUSH_POSITIONS[:1])
    for model in ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"):
        feats = "mass" if model.startswith("starhmm") else None
        with pytest.raises(ModelError, match=r"n_modes must be an integer from 1 to 1,000 \(contacthmm's limit\), "
                                             r"got 1,000,000"):
            SwitchingModel(model, 10**6, features=feats).fit(data)
        # within the limit but more modes than the 600 steps: refused before the parts are made
        with pytest.raises(ModelError, match="600 samples cannot initialise 1000 modes"):
            SwitchingModel(model, 1000, features=feats).fit(data)
    with pytest.raises(ModelError, match="n_init must be an integer from 1 to 1,000"):
        SwitchingModel("arhmm-massindep", 2, n_init=10**9).fit(data)
    with pytest.raises(ModelError, match="max_iter"):
        SwitchingModel("arhmm-massindep", 2, max_iter=10**9).fit(data)


def test_fit_memory_estimate_grows_as_documented():
    from contacthmm.limits import BYTES_PER_STEP_MODE
    from contacthmm.models.switching import BYTES_PER_STEP_MODE_PAIR, fit_memory

    assert fit_memory("starhmm-ee", 10, 1000) == BYTES_PER_STEP_MODE * 10 * 1000
    assert fit_memory("starhmm-std", 10, 1000) == (BYTES_PER_STEP_MODE * 10 + BYTES_PER_STEP_MODE_PAIR * 100) * 1000
    # the transition part decides, not the preset's name
    assert fit_memory("arhmm-massindep", 10, 1000, "softmax") == fit_memory("starhmm-std", 10, 1000)
    assert fit_memory("starhmm-std", 10, 1000, "entry-exit") == fit_memory("starhmm-ee", 10, 1000)


def test_memory_check_in_the_library(monkeypatch):
    import contacthmm.limits as limits
    from contacthmm.errors import DataError, ModelError
    from contacthmm.inference.prediction import predict
    from contacthmm.lfd.hmm import GaussianHMM
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import PUSH_POSITIONS, push_dataset

    data = list(push_dataset(seed=0, positions=PUSH_POSITIONS[:1]))
    model = SwitchingModel("arhmm-massindep", 2, init="kmeans", max_iter=1, random_state=0).fit(data)
    monkeypatch.setattr(limits, "available_memory", lambda: 10**6)  # 1 MB
    with pytest.raises(ModelError, match="arhmm-massindep with 20 modes on 600 steps would need about 0.00154 GB"):
        SwitchingModel("arhmm-massindep", 20).fit(data)   # 128 B x 600 steps x 20 modes
    with pytest.raises(DataError, match="1000 samples of 5 trajectories would need about"):
        predict(model, data, 1000)
    with pytest.raises(DataError, match="n_samples must be an integer from 1 to 100,000"):
        predict(model, data, 10**9)
    X = np.vstack([t.states for t in data])  # 5 pushes x 121 rows
    with pytest.raises(ModelError, match="a Gaussian HMM with 100 states on 605 samples would need"):
        GaussianHMM(100).fit(X)
    with pytest.raises(ModelError, match="n_states must be an integer from 1 to 1,000"):
        GaussianHMM(10**6).fit(data[0].states)


def test_select_modes_refuses_absurd_values_before_any_fit():
    from contacthmm.errors import ModelError
    from contacthmm.selection import select_modes
    from contacthmm.sim import PUSH_POSITIONS, push_dataset

    data = push_dataset(seed=0, positions=PUSH_POSITIONS[:1])
    t0 = time.perf_counter()
    with pytest.raises(ModelError, match="more than 1,000 kappas"):
        select_modes(data, "arhmm-massindep", modes=range(1, 10**9))
    with pytest.raises(ModelError, match="folds must be an integer from 2 to 1,000"):
        select_modes(data, "arhmm-massindep", modes=[1], folds=10**6)
    with pytest.raises(ModelError, match="n_jobs must be an integer from 1 to 256"):
        select_modes(data, "arhmm-massindep", modes=[1], n_jobs=10**6)
    with pytest.raises(ModelError, match="600 samples cannot initialise 900 modes"):
        select_modes(data, "arhmm-massindep", modes=[2, 900])
    assert time.perf_counter() - t0 < 5


# ----------------------------------------------------------------------------- 3. signals
def start(args, cwd, fault=None):
    cmd = [sys.executable, "-m", "contacthmm"] if fault is None else [sys.executable, "-c", DRIVER]
    return subprocess.Popen(cmd + [str(a) for a in args], cwd=cwd, env=dict(ENV, CONTACTHMM_TEST_FAULT=fault or ""),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(condition, proc, seconds=120.0):
    end = time.monotonic() + seconds
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"the command ended first: {proc.returncode}, {proc.stderr.read()}")
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError("timed out")
        time.sleep(0.05)


def temporaries(folder):
    return [p.name for p in folder.iterdir() if p.name.endswith((".part", ".old"))]


def stopped_cleanly(proc, signum):
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, (proc.returncode, err)
    lines = [ln for ln in err.strip().splitlines() if ": warning: " not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"interrupted by {signal.Signals(signum).name}" in lines[0]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=["TERM", "HUP", "INT"])
def test_a_signal_while_segment_writes_leaves_no_part_file_and_the_earlier_output(work, folder, signum):
    if not (work / "s.csv").exists():  # an earlier run's outputs, made once for the three signals
        first = cli("segment", "m.json", "push.csv", "--out", "s.csv", "--phases", "ph.csv", cwd=work)
        assert first.returncode == 0, first.stderr
    for name in ("s.csv", "ph.csv"):
        (folder / name).write_bytes((work / name).read_bytes())
    before = snapshot(folder)
    proc = start(["segment", "m.json", "push.csv", "--out", "s.csv", "--phases", "ph.csv"], folder, fault="hang:2")
    wait_for(lambda: len(temporaries(folder)) >= 2, proc)  # both files staged, one being written
    proc.send_signal(signum)
    stopped_cleanly(proc, signum)
    assert snapshot(folder) == before  # inputs and the earlier outputs byte-identical, no .part file


def test_a_signal_while_select_writes_its_folder_leaves_no_temporary_folder(folder):
    proc = start(SELECT + ["--modes", "1", "--folds", "2", "--max-iter", "2", "--quiet"], folder, fault="hang:1")
    wait_for(lambda: temporaries(folder), proc)
    proc.send_signal(signal.SIGHUP)
    stopped_cleanly(proc, signal.SIGHUP)
    assert sorted(os.listdir(folder)) == ["m.json", "push.csv"]


def children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as fh:
                    stat = fh.read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(name))
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
def test_sigterm_stops_replicate_and_its_worker_processes(folder):
    proc = start(["replicate", "push", "--quick", "--jobs", "2", "--out", "run", "--quiet"], folder)
    workers = []

    def two_workers():
        workers[:] = [c for c in children(proc.pid) if "loky" in open(f"/proc/{c}/cmdline").read().lower()]
        return len(workers) >= 2

    wait_for(two_workers, proc)
    time.sleep(1.0)  # the workers are fitting cells
    proc.send_signal(signal.SIGTERM)
    stopped_cleanly(proc, signal.SIGTERM)
    end = time.monotonic() + 30
    while any(alive(w) for w in workers) and time.monotonic() < end:
        time.sleep(0.1)
    assert not any(alive(w) for w in workers), "a worker process outlived the command"
    assert sorted(os.listdir(folder)) == ["m.json", "push.csv"]


# ----------------------------------------------------------------------- 4. names and links
def test_a_255_byte_output_name_works(folder):
    name = "a" * 251 + ".csv"
    plot = "é" * 125 + ".png"   # 250 bytes of UTF-8 + 4
    proc = cli("simulate", "push", "--n-per-mass", "1", "--out", name, "--plot", plot, cwd=folder)
    assert proc.returncode == 0, proc.stderr
    assert (folder / name).is_file() and (folder / plot).is_file()
    assert not temporaries(folder)


def test_temporary_names_fit_the_folders_limit_and_stay_hidden_and_unique(tmp_path):
    from pathlib import Path

    from contacthmm.atomic import atomic_path, staged_folder, temp_prefix

    for name in ("x" * 255, "ü" * 127, "short"):
        prefix = temp_prefix(Path(name), tmp_path, ".part")
        assert prefix.startswith(".") and len(os.fsencode(prefix)) + 8 + len(".part") <= 255
        assert name.startswith(prefix[1:-1])
    long = tmp_path / ("f" * 255)
    with atomic_path(long) as a, atomic_path(tmp_path / ("f" * 254 + "g")) as b:
        assert a != b and Path(a).name.startswith(".")
        Path(a).write_text("1")
        Path(b).write_text("2")
    with staged_folder(tmp_path / ("d" * 255), replaces=("x.txt",)) as tmp:
        (tmp / "x.txt").write_text("x")
    with staged_folder(tmp_path / ("d" * 255), replaces=("x.txt",)) as tmp:  # replaces the earlier one (the .old step)
        (tmp / "x.txt").write_text("y")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["d" * 255, "f" * 254 + "g", "f" * 255])
    assert long.read_text() == "1" and (tmp_path / ("d" * 255) / "x.txt").read_text() == "y"


@pytest.mark.parametrize("args, phrase", [
    (["fit", "loop", "--model", "arhmm-massindep", "--modes", "2", "--out", "o.json"], "loop is a symbolic link loop"),
    (["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "loop"], "loop is a symbolic link loop"),
    (["fit", "push.csv", "--model", "arhmm-massindep", "--modes", "2", "--out", "loop/o.json"],
     "loop/o.json: "),
    (["info", "loop"], "loop is a symbolic link loop"),
    (["segment", "m.json", "dangling", "--out", "s.csv"], "dangling is a symbolic link to nowhere.csv, which does not "
                                                          "exist"),
    (["estimate-mass", "m.json", "push.csv", "--masses", "0.1", "--out", "dangling"], "dangling is a symbolic link"),
    (["lfd", "info", "dangling"], "dangling is a symbolic link to nowhere.csv"),
], ids=["input-loop", "out-loop", "folder-loop", "info-loop", "input-dangling", "out-dangling", "lfd-dangling"])
def test_link_loops_and_dangling_links_are_one_line(folder, args, phrase):
    os.symlink("loop2", folder / "loop")
    os.symlink("loop", folder / "loop2")
    os.symlink("nowhere.csv", folder / "dangling")
    proc = refused_cleanly(folder, args, phrase)
    assert "fix or remove the link" in proc.stderr
    assert not (folder / "nowhere.csv").exists()


def test_sigterm_cancels_the_runs_cells_on_a_dask_cluster(folder):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1") as c:
        proc = start(SELECT + ["--modes", "1-3", "--folds", "2", "--max-iter", "5", "--scheduler",
                               c.scheduler_address, "--quiet"], folder)
        wait_for(lambda: len(c.scheduler.tasks) > 0, proc)
        proc.send_signal(signal.SIGTERM)
        stopped_cleanly(proc, signal.SIGTERM)
        end = time.monotonic() + 30
        while c.scheduler.tasks and time.monotonic() < end:
            time.sleep(0.1)
        assert not c.scheduler.tasks, "the cluster still holds cells of the stopped run"
    assert sorted(os.listdir(folder)) == ["m.json", "push.csv"]


def test_a_signal_inside_a_deferred_step_is_raised_when_the_step_is_done():
    from contacthmm.interrupts import Interrupted, deferred, handling_signals

    before = signal.getsignal(signal.SIGTERM)
    steps = []
    with handling_signals():
        with pytest.raises(Interrupted) as exc:
            with deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.01)  # the handler runs here and only records the signal
                steps.append("done")
        os.kill(os.getpid(), signal.SIGINT)  # while stopping, a second signal does not cut the clean-up short
        time.sleep(0.01)
        steps.append("cleaned up")
    assert steps == ["done", "cleaned up"] and exc.value.signum == signal.SIGTERM and exc.value.exit_status == 143
    assert isinstance(exc.value, KeyboardInterrupt)  # the path of Ctrl-C
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_signal_while_writing_removes_the_temporary_and_keeps_the_old_file(tmp_path):
    from contacthmm.atomic import atomic_open, staged_files
    from contacthmm.interrupts import Interrupted, handling_signals

    (tmp_path / "a.txt").write_text("old")
    with handling_signals():
        with pytest.raises(Interrupted):
            with atomic_open(tmp_path / "a.txt") as fh:
                fh.write("new, half")
                os.kill(os.getpid(), signal.SIGHUP)
                time.sleep(0.01)
    with handling_signals():  # one signal stops one run: a new run takes signals again
        with pytest.raises(Interrupted):
            with staged_files(tmp_path / "a.txt", tmp_path / "b.txt") as (ta, tb):
                open(ta, "w").write("new")
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.01)
    assert sorted(os.listdir(tmp_path)) == ["a.txt"] and (tmp_path / "a.txt").read_text() == "old"
