"""Wall time of ``contacthmm replicate`` end to end: ``all`` (480 fit cells) and ``all --quick``.

Each run is a fresh process (``python -m contacthmm replicate all --out <temporary folder>
--quiet [--quick] --jobs N``), so the time includes the imports, loading numba's cached kernels
in every worker, the fits, the evaluation (prediction sampling, mass estimation, decoding), the
figures and the report: what a user waits for.  ``--jobs`` defaults to the number of CPUs, as
the command's own default.  A first ``--quick`` run fills numba's on-disk cache, so no compile
time is measured.

The load average is recorded before the first timed run (``load_average_1min_before_start``:
the other processes on the machine) and, by the results writer, after the last
(``load_average_1min``: it includes the runs' own workers).

Run:  python benchmarks/bench_replicate.py [--jobs N] [--repeat R] [--quick-only] [--json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_replicate(jobs: int, quick: bool) -> float:
    """Seconds of one ``contacthmm replicate all`` run in a fresh process."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "contacthmm", "replicate", "all", "--out", str(Path(tmp) / "rep"), "--quiet",
               "--jobs", str(jobs)] + (["--quick"] if quick else [])
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: the CPUs)")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each; the best is reported")
    ap.add_argument("--quick-only", action="store_true", help="time only --quick (no results file)")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_replicate.json")
    args = ap.parse_args(argv)
    if args.quick_only and args.json:
        ap.error("--quick-only measures part of the figures: run without it to write the results file")
    run_replicate(args.jobs, quick=True)  # warm-up: numba's cache, the OS file cache
    figures = {"load_average_1min_before_start": round(os.getloadavg()[0], 2), "jobs": args.jobs}
    quick = min(run_replicate(args.jobs, quick=True) for _ in range(args.repeat))
    figures["replicate_quick_seconds"] = quick
    print(f"contacthmm replicate all --quick --jobs {args.jobs}: {quick:.1f} s (best of {args.repeat}; "
          f"load average before: {figures['load_average_1min_before_start']})")
    if not args.quick_only:
        full = min(run_replicate(args.jobs, quick=False) for _ in range(args.repeat))
        figures["replicate_all_seconds"] = full
        print(f"contacthmm replicate all --jobs {args.jobs}: {full:.1f} s ({full / 60:.1f} min; target < 120 s)")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
