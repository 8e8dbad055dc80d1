"""First-run compile cost: what a user waits for before the numba kernels are cached on disk.

Every job runs in a fresh subprocess with its own empty ``NUMBA_CACHE_DIR`` (cold: every kernel
it needs is compiled), then once more in a fresh subprocess on the cache the first run filled
(warm: the kernels are loaded from disk):

* ``demo`` -- ``contacthmm demo`` (simulate, fit a STARHMM-EE on 15 pushes, estimate 25 masses,
  predict);
* ``warm_all`` -- ``contacthmm warm``: the kernels of all four models and ``GaussianHMM`` compiled
  ahead, one process per core (the compile events of its processes are not recorded: the
  figures are its wall and CPU seconds, its processes' CPU included);
* ``first_fit_<model>`` -- the first fit of each model family on tiny data: ``GaussianHMM``
  (3 states, 20 sequences x 30 steps of 3-D data), ARHMM-MassIndep, STARHMM-STD and STARHMM-EE
  (3 modes, the paper's features for the STARHMMs, on 15 simulated pushes).  Tiny batches run
  the one-thread kernels; the parallel ones compile on the first batch of at least
  ``engine.kernels_scaled.PARALLEL_MIN_STEPS`` steps.

Figures: the wall time of each subprocess (interpreter start and imports included, as a user
waits for it) and its CPU time (user + system; the compiler runs on one thread, so on busy
cores the CPU time is the steadier figure), cold and warm.  The child processes record numba's
compile events (public ``numba.core.event``, ``"numba:compile"``) in CPU seconds of the
process: the tables below the figures list, per job, the compile seconds of each module of
contacthmm and the functions with the most compile seconds, exclusive of the compiles they
trigger (a function compiled from inside another one's compilation is counted once, for
itself), with how many times each was compiled (more than once: several signatures).

Run: ``python benchmarks/bench_compile.py [--jobs demo,first_fit_starhmm_ee,...] [--top N] [--json]``.
With ``--json`` the figures go to ``benchmarks/results/bench_compile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

JOBS = ("demo", "warm_all", "first_fit_gaussianhmm", "first_fit_arhmm_massindep", "first_fit_starhmm_std",
        "first_fit_starhmm_ee")
FEATURES = "box-hand, desired-hand, mass"


def _run_job(job: str) -> None:
    """The job itself (in the child process)."""
    if job in ("demo", "warm_all"):
        import contextlib
        import io

        from contacthmm.cli.main import main

        with contextlib.redirect_stdout(io.StringIO()):
            main(["demo" if job == "demo" else "warm"])
        return
    if job == "first_fit_gaussianhmm":
        import numpy as np

        from contacthmm.lfd.hmm import GaussianHMM

        rng = np.random.default_rng(0)
        X = [rng.normal(size=(30, 3)) + 3.0 * (rng.integers(3, size=(30, 1)) - 1) for _ in range(20)]
        GaussianHMM(3, max_iter=5, random_state=0).fit(X)
        return
    import warnings

    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    model = {"first_fit_arhmm_massindep": "arhmm-massindep", "first_fit_starhmm_std": "starhmm-std",
             "first_fit_starhmm_ee": "starhmm-ee"}[job]
    data = push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.15, 0.25, 0.35, 0.45))
    warnings.simplefilter("ignore")            # a 5-iteration fit stops at max_iter on purpose
    SwitchingModel(model, 3, features=FEATURES if model.startswith("starhmm") else None, random_state=0,
                   max_iter=5).fit(data)


def _child(job: str, events_path: str) -> int:
    """Run ``job`` recording numba's compile events; write them to ``events_path``."""
    from numba.core import event

    exclusive: dict[str, float] = {}
    count: dict[str, int] = {}
    stack: list[list] = []

    class CompileTimes(event.Listener):
        def on_start(self, ev):
            stack.append([time.process_time(), 0.0])

        def on_end(self, ev):
            t0, inner = stack.pop()
            seconds = time.process_time() - t0
            func = ev.data["dispatcher"].py_func
            module = func.__module__
            if module.startswith("contacthmm_kernel_"):   # generated from a part's rows: named by a hash
                module = "contacthmm.engine.generated"
            name = f"{module}.{func.__qualname__}"
            exclusive[name] = exclusive.get(name, 0.0) + seconds - inner
            count[name] = count.get(name, 0) + 1
            if stack:
                stack[-1][1] += seconds

    event.register("numba:compile", CompileTimes())
    _run_job(job)
    with open(events_path, "w", encoding="utf-8") as f:
        json.dump({"exclusive": exclusive, "count": count}, f)
    return 0


def _measure(job: str, cache: str, events_path: str) -> tuple[float, float]:
    """Wall and CPU seconds of ``job`` in a fresh subprocess on the numba cache ``cache``."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, os.path.abspath(__file__), "--child", job, "--events", events_path], env=env,
                   check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _by_module(exclusive: dict) -> dict:
    """Compile seconds summed per module of contacthmm (``engine.kernels_fused_ee``, ...; numba's
    own helpers as ``numba``; the kernels generated from the parts' rows as ``engine.generated``),
    largest first."""
    sums: dict[str, float] = {}
    for name, seconds in exclusive.items():
        module = name.rsplit(".", 1)[0].split(".<locals>")[0]
        module = module.removeprefix("contacthmm.") if module.startswith("contacthmm.") else module.split(".")[0]
        sums[module] = sums.get(module, 0.0) + seconds
    return dict(sorted(sums.items(), key=lambda kv: -kv[1]))


def _key(job: str, what: str) -> str:
    """``demo_<what>s``, ``warm_all_<what>s`` or ``first_fit_<what>s_<model>`` (the keys cold_cache_demo_s,
    cold_cache_first_fit_cpu_s_gaussianhmm, ...)."""
    if job in ("demo", "warm_all"):
        return f"{job}_{what}s"
    return f"first_fit_{what}s_{job.removeprefix('first_fit_')}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"comma-separated subset of {', '.join(JOBS)}")
    ap.add_argument("--top", type=int, default=8, help="functions listed per job (default 8)")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_compile.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--events", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return _child(args.child, args.events)
    jobs = [j.strip() for j in args.jobs.split(",") if j.strip()]
    unknown = sorted(set(jobs) - set(JOBS))
    if unknown:
        ap.error(f"unknown job(s) {', '.join(unknown)}; choose from {', '.join(JOBS)}")
    figures = {}
    events = {}
    print(f"{'job':<28} {'cold wall s':>11} {'cold cpu s':>10} {'compile s':>9} {'warm wall s':>11} {'warm cpu s':>10}")
    for job in jobs:
        with tempfile.TemporaryDirectory() as tmp:
            cache = os.path.join(tmp, "numba_cache")
            path = os.path.join(tmp, "events.json")
            cold_wall, cold_cpu = _measure(job, cache, path)
            with open(path, encoding="utf-8") as f:
                events[job] = json.load(f)
            warm_wall, warm_cpu = _measure(job, cache, path)
        compile_s = sum(events[job]["exclusive"].values())
        for name, value in ((f"cold_cache_{_key(job, '')}", cold_wall), (f"cold_cache_{_key(job, 'cpu_')}", cold_cpu),
                            (f"cold_cache_{_key(job, 'compile_')}", compile_s),
                            (f"warm_cache_{_key(job, '')}", warm_wall), (f"warm_cache_{_key(job, 'cpu_')}", warm_cpu)):
            if not (job == "warm_all" and "compile_" in name):   # (compiled in its own processes, not seen)
                figures[name] = value
        if job == "demo":
            for name, seconds in _by_module(events[job]["exclusive"]).items():
                figures[f"cold_cache_demo_compile_s_module_{name}"] = seconds
            for name, seconds in sorted(events[job]["exclusive"].items(), key=lambda kv: -kv[1])[:args.top]:
                figures[f"cold_cache_demo_compile_s_{name}"] = seconds
        shown = "-" if job == "warm_all" else f"{compile_s:.1f}"
        print(f"{job:<28} {cold_wall:>11.1f} {cold_cpu:>10.1f} {shown:>9} {warm_wall:>11.2f} {warm_cpu:>10.2f}")
    for job in jobs:
        if job == "warm_all":
            continue
        excl, count = events[job]["exclusive"], events[job]["count"]
        print(f"\n{job}: compile seconds by module (cold cache)")
        for name, seconds in _by_module(excl).items():
            print(f"  {seconds:7.2f} s  {name}")
        print(f"\n{job}: top {args.top} of {len(excl)} compiled functions, exclusive compile seconds "
              f"(cold cache), times compiled")
        for name, seconds in sorted(excl.items(), key=lambda kv: -kv[1])[:args.top]:
            print(f"  {seconds:7.2f} s  x{count[name]:<3d} {name}")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, sys.argv[1:] if argv is None else argv, digits=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
