"""Streamed EM: peak resident memory and time per step at 10^6 and 10^7 frames (10^8 with --huge).

The data: LeRobot v3.0 datasets of the pushing columns written by ``benchmarks/stream_data.py``
(pyarrow, files of 10^6 frames, row groups of 10^5).  The fit: ARHMM-MassIndep, 3 modes, k-means
start, ``--iterations`` EM iterations (tol 0), seed 0.  Each configuration runs in a fresh
process, so its peak resident set (``ru_maxrss``) is its own:

* ``serial``: ``fit_stream`` over ``LeRobotSource(chunk_frames=10^6)`` in one process, with
  its chunk cache (kept in a temporary folder so that its size can be measured, then removed);
* ``dask2``: the same on a LocalCluster of 2 worker processes (one numba thread each), each
  worker caching its chunks in its own temporary folder (the default); the peak is the
  largest of the client's and each worker's;
* ``memory``: the in-memory fit (``read_lerobot`` then ``SwitchingModel.fit``), where it fits.

ns per step = the EM iterations' wall time (``FitReport.seconds_em``: the passes over the
cached chunks) / iterations / model steps.  first_pass_s = the rest of the fit's wall time:
the pre-pass (reading every chunk, filling the cache), the initialisation (reading its
sequences, k-means) and the final scoring pass; for ``memory`` the reading of the data set and
the same start.  cache_bytes_per_step = the serial fit's cache on disk / model steps.  The load
average of the machine is recorded before every configuration.

Run:  python benchmarks/bench_stream.py [--frames 1000000,10000000] [--huge] [--iterations 3] --json
      python benchmarks/bench_stream.py --data-dir /data/pushes1e7 [--data-dir ...] --json
      (datasets written by stream_data.py, measured where they are and left there)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _label(frames: int) -> str:
    exp = len(str(frames)) - 1
    return f"1e{exp}" if frames == 10 ** exp else str(frames)


def run_one(mode: str, root: str, iterations: int) -> dict:
    """One configuration, in this (fresh) process."""
    import resource
    import warnings

    from contacthmm.models.switching import SwitchingModel

    warnings.simplefilter("ignore")
    model = SwitchingModel("arhmm-massindep", 3, init="kmeans", max_iter=iterations, tol=0.0, random_state=0)
    mapping = str(Path(root) / "MAP.toml")
    worker_peak = 0.0
    cache_bytes = None
    t0 = time.perf_counter()
    if mode == "memory":
        from contacthmm.io import read_lerobot

        data = read_lerobot(root, mapping)
        n_steps = sum(t.n_steps for t in data)
        model.fit(data)
    else:
        from contacthmm.stream import LeRobotSource
        from contacthmm.stream.fit import fit_stream

        source = LeRobotSource(root, mapping, chunk_frames=1_000_000)
        if mode == "dask2":
            import distributed

            with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                          env={"NUMBA_NUM_THREADS": "1"}) as cluster, \
                    distributed.Client(cluster, set_as_default=False) as client:
                fit_stream(model, source, dask=client)
                peaks = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
                worker_peak = max(peaks.values()) / 1024.0
        else:
            keep = Path(tempfile.mkdtemp(prefix="bench-stream-cache-"))
            try:
                fit_stream(model, source, cache=keep)
                cache_bytes = sum(f.stat().st_size for f in keep.rglob("*") if f.is_file())
            finally:
                shutil.rmtree(keep, ignore_errors=True)
        # steps = frames - episodes, from the plan (exact for LeRobot): no further read
        n_steps = sum(d.frames - len(d.episodes) for d in source.descriptors())
    wall = time.perf_counter() - t0
    report = model.fit_reports_[0]
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out = {"peak_rss_mib": round(max(own, worker_peak), 1), "client_rss_mib": round(own, 1),
           "ns_per_step": round(1e9 * report.seconds_em / max(report.n_iter, 1) / n_steps, 1),
           "first_pass_s": round(wall - report.seconds_em, 2), "n_iter": report.n_iter, "n_steps": n_steps}
    if cache_bytes is not None:
        out["cache_bytes_per_step"] = round(cache_bytes / n_steps, 1)
    return out


def dataset_frames(root) -> int:
    """The frames of a LeRobot dataset on disk, from its episode table."""
    from contacthmm.stream import LeRobotSource

    return sum(d.frames for d in LeRobotSource(root, str(Path(root) / "MAP.toml")).descriptors())


def measure(root: Path, frames: int, modes, iterations: int, figures: dict) -> None:
    label = _label(frames)
    for mode in modes:
        figures[f"load_average_{mode}_{label}"] = round(os.getloadavg()[0], 2)
        out = subprocess.run([sys.executable, __file__, "--one", mode, str(root), str(iterations)],
                             capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        for key in ("peak_rss_mib", "ns_per_step", "first_pass_s", "cache_bytes_per_step"):
            if key in r:
                figures[f"{key}_{mode}_{label}"] = r[key]
        if mode == "dask2":
            figures[f"client_rss_mib_dask2_{label}"] = r["client_rss_mib"]
        print(f"{frames:>12,} {mode:>7} {r['peak_rss_mib']:>13.1f} {r['ns_per_step']:>9.1f} "
              f"{r['first_pass_s']:>13.2f}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="1000000,10000000", help="comma-separated data set sizes")
    parser.add_argument("--huge", action="store_true", help="also 10^8 frames (streamed only)")
    parser.add_argument("--iterations", type=int, default=3, help="EM iterations per fit (default 3)")
    parser.add_argument("--memory-limit", type=int, default=10_000_000,
                        help="largest data set with an in-memory baseline (default 10^7 frames)")
    parser.add_argument("--data-dir", action="append", default=None, metavar="DIR",
                        help="measure the dataset in DIR (written by stream_data.py, with its MAP.toml) instead of "
                             "writing one; repeat for several; --frames and --huge are then ignored")
    parser.add_argument("--json", action="store_true", help="write benchmarks/results/bench_stream.json")
    parser.add_argument("--merge", action="store_true",
                        help="with --json: keep the results file's figures of the sizes not measured now")
    parser.add_argument("--one", nargs=3, metavar=("MODE", "ROOT", "ITERATIONS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], int(args.one[2]))))
        return 0
    sys.path.insert(0, str(HERE))
    from stream_data import write_dataset, write_map

    figures = {}
    print(f"{'frames':>12} {'mode':>7} {'peak RSS MiB':>13} {'ns/step':>9} {'first pass s':>13}")

    def modes_of(frames):
        return ["serial", "dask2"] + (["memory"] if frames <= args.memory_limit else [])

    if args.data_dir:
        for root in args.data_dir:
            frames = dataset_frames(root)
            measure(Path(root), frames, modes_of(frames), args.iterations, figures)
    else:
        sizes = [int(f) for f in args.frames.split(",") if f.strip()]
        if args.huge:
            sizes.append(100_000_000)
        for frames in sizes:
            with tempfile.TemporaryDirectory() as tmp:
                root = Path(tmp) / "pushes"
                write_dataset(root, frames)
                write_map(root / "MAP.toml")
                measure(root, frames, modes_of(frames), args.iterations, figures)
    figures["em_iterations"] = args.iterations
    if args.json:
        from _results import write_results

        old = HERE / "results" / "bench_stream.json"
        if args.merge and old.is_file():
            kept = json.loads(old.read_text(encoding="utf-8"))["figures"]
            kept.pop("load_average_1min", None)
            figures = {**kept, **figures}

        write_results(__file__, figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
