"""Streamed EM: peak resident memory and time per step at 10^6 and 10^7 frames (10^8 with --huge).

The data: LeRobot v3.0 datasets of the pushing columns written by ``benchmarks/stream_data.py``
(pyarrow, files of 10^6 frames, row groups of 10^5).  The fit: ARHMM-MassIndep, 3 modes, k-means
start, ``--iterations`` EM iterations (tol 0), seed 0.  Each configuration runs in a fresh
process, so its peak resident set (``ru_maxrss``) is its own:

* ``serial``: ``fit_stream`` over ``LeRobotSource(chunk_frames=10^6)`` in one process;
* ``dask2``: the same on a LocalCluster of 2 worker processes (one numba thread each); the
  peak is the largest of the client's and each worker's;
* ``memory``: the in-memory fit (``read_lerobot`` then ``SwitchingModel.fit``), where it fits.

ns per step = the EM iterations' wall time (``FitReport.seconds_em``, reading the chunks
included: a streamed iteration reads the data set again) / iterations / model steps.

Run:  python benchmarks/bench_stream.py [--frames 1000000,10000000] [--huge] [--iterations 3] --json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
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
            fit_stream(model, source)
        # steps = frames - episodes, from the plan (exact for LeRobot): no further read
        n_steps = sum(d.frames - len(d.episodes) for d in source.descriptors())
    report = model.fit_reports_[0]
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"peak_rss_mib": round(max(own, worker_peak), 1), "client_rss_mib": round(own, 1),
            "ns_per_step": round(1e9 * report.seconds_em / max(report.n_iter, 1) / n_steps, 1),
            "n_iter": report.n_iter, "n_steps": n_steps}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="1000000,10000000", help="comma-separated data set sizes")
    parser.add_argument("--huge", action="store_true", help="also 10^8 frames (streamed only)")
    parser.add_argument("--iterations", type=int, default=3, help="EM iterations per fit (default 3)")
    parser.add_argument("--memory-limit", type=int, default=10_000_000,
                        help="largest data set with an in-memory baseline (default 10^7 frames)")
    parser.add_argument("--json", action="store_true", help="write benchmarks/results/bench_stream.json")
    parser.add_argument("--one", nargs=3, metavar=("MODE", "ROOT", "ITERATIONS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], int(args.one[2]))))
        return 0
    sys.path.insert(0, str(HERE))
    from stream_data import write_dataset, write_map

    sizes = [int(f) for f in args.frames.split(",") if f.strip()]
    if args.huge:
        sizes.append(100_000_000)
    figures = {}
    print(f"{'frames':>12} {'mode':>7} {'peak RSS MiB':>13} {'ns/step':>9}")
    for frames in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "pushes"
            write_dataset(root, frames)
            write_map(root / "MAP.toml")
            modes = ["serial", "dask2"] + (["memory"] if frames <= args.memory_limit else [])
            for mode in modes:
                out = subprocess.run([sys.executable, __file__, "--one", mode, str(root), str(args.iterations)],
                                     capture_output=True, text=True, check=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                label = _label(frames)
                figures[f"peak_rss_mib_{mode}_{label}"] = r["peak_rss_mib"]
                figures[f"ns_per_step_{mode}_{label}"] = r["ns_per_step"]
                if mode == "dask2":
                    figures[f"client_rss_mib_dask2_{label}"] = r["client_rss_mib"]
                print(f"{frames:>12,} {mode:>7} {r['peak_rss_mib']:>13.1f} {r['ns_per_step']:>9.1f}", flush=True)
    figures["em_iterations"] = args.iterations
    if args.json:
        from _results import write_results

        write_results(__file__, figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
