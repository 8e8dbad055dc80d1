"""The fused EM kernel with sequences in the SIMD lanes against the scalar one, A/B in one process.

``engine.em_statistics`` (the E-step and every sufficient statistic of one EM iteration) timed
with a lane layout (``engine.LaneLayout.build(..., force=True)``: ``kernels_lanes``) and
without one (``kernels_fused``, one sequence at a time), on the same data and parameters,
best of ``--repeat``, in ns per trajectory-step, on 1 thread and on all numba threads:

* GaussianHMM K=3 D=3 (x = [1], P = 4), ``bench_peers.py``'s data: 1,000 x 200, 100 x 10,000
  and 125 x 50 steps (parameters: a 2-iteration fit);
* ARHMM-MassIndep K=3 (Dy = 2, R = 3, P = 5), ``bench_engine.py``'s 1,000 simulated pushes x
  120 steps (parameters: a 2-iteration fit).

Also the layout's padding, whether ``LaneLayout.build`` (without ``force``) picks the lanes, and
the largest relative difference between the two kernels' statistics; and the lane kernel's
compile cost: in a fresh process with an empty ``NUMBA_CACHE_DIR``, the CPU seconds of the first
``em_statistics`` call with a layout for K = 3 modes (the kernel and the functions it shares
with every K) and then for K = 2 and K = 4 (one more compiled kernel each). The count of the
lane kernel's packed vector instructions is in ``bench_engine.py``.

Run:  python benchmarks/bench_lanes.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def best_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.min(times))


def gaussian_problem(n_seq, n_steps):
    """em_statistics arguments of a fitted 3-state GaussianHMM on ``bench_peers.py``'s data."""
    from contacthmm.engine import DenseTransitions
    from contacthmm.lfd.hmm import GaussianHMM

    from bench_peers import gaussian_data  # benchmarks/bench_peers.py: the same data

    K, D = 3, 3
    obs = gaussian_data(n_seq, n_steps)
    m = GaussianHMM(K, normalize=False, max_iter=2, random_state=0).fit(list(obs))
    y = obs.reshape(-1, D)
    lengths = np.full(n_seq, n_steps)
    Lc = np.linalg.cholesky(m.covariances_)
    const = -np.log(np.diagonal(Lc, axis1=1, axis2=2)).sum(1) - 0.5 * D * np.log(2 * np.pi)
    log_pi = np.log(np.broadcast_to(m.startprob_, (n_seq, K)))
    trans = DenseTransitions.stationary(np.log(m.transmat_), lengths)
    return (log_pi, trans, y, np.ones((len(y), 1)), m.means_[:, :, None], np.linalg.inv(Lc), const, lengths)


def arhmm_problem(n_pushes):
    """em_statistics arguments of a fitted ARHMM-MassIndep on ``bench_engine.py``'s pushes."""
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = push_dataset(0, masses=np.linspace(0.1, 2.1, 10), positions=np.linspace(0.05, 0.45, n_pushes // 10),
                        n_steps=120)
    m = SwitchingModel("arhmm-massindep", 3, init="kmeans", random_state=0, max_iter=2).fit(data)
    batch = m.design_.batch(data)
    y, X, A_em, Linv, const = m.emission_.density_arrays(batch)
    return (m.initial_.log_initial(batch), m.transitions_.log_transitions(batch), y, X, A_em, Linv, const,
            batch.lengths)


_COMPILE_SCRIPT = r"""
import time
import numpy as np
from contacthmm.engine import DenseTransitions, LaneLayout, em_statistics
rng = np.random.default_rng(0)
Dy, R, lengths = 2, 3, [5, 7, 3]
y, X = rng.normal(size=(15, Dy)), rng.normal(size=(15, R))
layout = LaneLayout.build(y, X, lengths, force=True)
for K in (3, 2, 4):
    c0 = time.process_time()
    em_statistics(np.log(np.full((3, K), 1 / K)), DenseTransitions.stationary(np.log(np.full((K, K), 1 / K)), lengths),
                  y, X, np.zeros((K, Dy, R)), np.tile(np.eye(Dy), (K, 1, 1)), np.zeros(K), lengths, layout=layout)
    print(time.process_time() - c0)
"""


def compile_seconds():
    """CPU seconds of the first lane-kernel call for K = 3, then K = 2 and K = 4, in a fresh
    process with an empty numba cache (CPU time: the compilation is single-threaded, and CPU
    time is less disturbed than wall time by other processes)."""
    with tempfile.TemporaryDirectory() as cache:
        out = subprocess.run([sys.executable, "-c", _COMPILE_SCRIPT], env=dict(os.environ, NUMBA_CACHE_DIR=cache),
                             check=True, capture_output=True, text=True).stdout
    return [float(v) for v in out.split()]


def main(argv=None) -> int:
    import numba

    from contacthmm.engine import LaneLayout, em_statistics
    from contacthmm.engine import kernels_lanes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="timed repetitions; the best is reported")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_lanes.json")
    args = ap.parse_args(argv)
    problems = {
        "gaussianhmm_1000x200": lambda: gaussian_problem(1000, 200),
        "gaussianhmm_100x10000": lambda: gaussian_problem(100, 10_000),
        "gaussianhmm_125x50": lambda: gaussian_problem(125, 50),
        "arhmm_massindep_1000x120": lambda: arhmm_problem(1000),
    }
    n_threads = numba.get_num_threads()
    figures = {}
    print(f"em_statistics ns per step, best of {args.repeat}: scalar fused kernel vs {kernels_lanes.LANES} "
          f"sequences in the SIMD lanes")
    print(f"  {'problem':28s} {'threads':>7s} {'scalar':>8s} {'lanes':>8s} {'speed-up':>8s}  padding  picked")
    for name, make in problems.items():
        p = make()
        lengths = p[-1]
        steps = int(np.sum(lengths))
        layout = LaneLayout.build(p[2], p[3], lengths, force=True)
        padding = layout.block_offsets[-1] * kernels_lanes.LANES / steps - 1.0
        picked = LaneLayout.build(p[2], p[3], lengths).uses_lanes
        a, b = em_statistics(*p), em_statistics(*p, layout=layout)
        rel = max(float(np.max(np.abs(getattr(a, f) - getattr(b, f))) / np.max(np.abs(getattr(a, f))))
                  for f in ("log_likelihood", "gram", "counts", "weight"))
        for threads in sorted({1, n_threads}):
            numba.set_num_threads(threads)
            try:
                t_old = best_time(lambda: em_statistics(*p), args.repeat) / steps * 1e9
                t_new = best_time(lambda: em_statistics(*p, layout=layout), args.repeat) / steps * 1e9
            finally:
                numba.set_num_threads(n_threads)
            tag = f"{threads}_thread" + ("s" if threads > 1 else "")
            figures[f"scalar_kernel_ns_per_step_{name}_{tag}"] = t_old
            figures[f"lane_kernel_ns_per_step_{name}_{tag}"] = t_new
            print(f"  {name:28s} {threads:7d} {t_old:8.1f} {t_new:8.1f} {t_old / t_new:7.2f}x  {padding:6.1%}  "
                  f"{'lanes' if picked else 'scalar'}")
        figures[f"lane_padding_fraction_{name}"] = padding
        figures[f"lane_vs_scalar_max_relative_difference_{name}"] = rel
    first, *further = compile_seconds()
    figures["lane_kernel_compile_cpu_s_first_k"] = first
    figures["lane_kernel_compile_cpu_s_per_further_k"] = float(np.mean(further))
    print(f"lane kernel compile, empty numba cache: first K (K=3, with the parts every K shares) {first:.1f} s CPU, "
          f"each further K (K=2, K=4) {np.mean(further):.1f} s CPU")
    print("(the lane kernel's vector instructions: benchmarks/bench_engine.py)")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=4)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
