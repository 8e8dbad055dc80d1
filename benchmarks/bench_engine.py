"""Engine speed: ns per (trajectory x step) for the log-likelihood, the posterior and one EM
iteration; threads; peak memory of a large GaussianHMM fit; the numba cache.

* ARHMM-MassIndep, 3 modes, 1,000 simulated pushes x 120 steps (``contacthmm.sim``): the
  log-likelihood (``SwitchingModel.log_likelihood``), the full posterior
  (``SwitchingModel.posterior``: per-step marginals, the path of ``predict_proba``) and one EM
  iteration (the fused statistics kernel: ``fit_reports_[0].seconds_em`` of a 6-iteration fit
  divided by 6, tol=0), on 1 thread and on all numba threads; the same EM
  iteration on 15 pushes (a small batch, run on one thread by design).
* GaussianHMM, 3 states, 3-D, 10,000 x 1,000 steps (229 MiB of data): one EM iteration
  (``GaussianHMM.em_step``), one iteration inside a fit (the marginal cost of 4 more
  warm-started iterations, for ``list(X)``) and the peak resident memory of a 5-iteration
  ``fit`` above the memory held before it (the data are already held then), in a fresh
  process, for the sequences given as ``list(X)`` (views back to back in one array), as a list
  of separate arrays (concatenated for the initialisation, a copy dropped before the lane
  layout is copied from the arrays themselves), and as the 3-D array itself.
* ``contacthmm --help`` start-up; the first engine call with a cold and a warm numba cache
  (``cache=True``: compiled once per machine).
* The fused EM kernel with sequences in the SIMD lanes (``engine/kernels_lanes.py``), compiled
  afresh: how many packed float64 arithmetic instructions (``v...pd`` on ymm / zmm registers)
  its hot loops hold -- a check that they vectorise, not only that they are fast -- and its first
  call with a cold numba cache.

Run:  python benchmarks/bench_engine.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def push_data(n_pushes):
    from contacthmm.sim import push_dataset

    return push_dataset(0, masses=np.linspace(0.1, 2.1, 10), positions=np.linspace(0.05, 0.45, n_pushes // 10),
                        n_steps=120)


def em_iteration_seconds(model_name, data, repeat, **kw):
    """Median over ``repeat`` fits of the EM time of a 6-iteration fit / 6 (tol=0: all run),
    and one fitted model."""
    from contacthmm.models.switching import SwitchingModel

    def fit():
        return SwitchingModel(model_name, 3, init="kmeans", random_state=0, max_iter=6, tol=0.0, **kw).fit(data)

    fit()
    models = [fit() for _ in range(repeat)]
    return float(np.median([m.fit_reports_[0].seconds_em / m.fit_reports_[0].n_iter for m in models])), models[0]


_MEMORY_SCRIPT = r"""
import resource, time
import numpy as np
from contacthmm.lfd.hmm import GaussianHMM

rng = np.random.default_rng(0)
n_seq, n_steps, K, D = {n_seq}, {n_steps}, 3, 3
mu = np.array([[0.0, 0.0, 0.0], [2.0, -1.0, 0.5], [-1.5, 1.5, 2.0]])
form = {form!r}
X = np.empty((n_seq, n_steps, D)) if form != "list of arrays" else None
blocks = []
for s in range(0, n_seq, 500):                  # in blocks: no transient larger than the data
    z = np.repeat(rng.integers(K, size=(min(500, n_seq - s), n_steps // 50)), 50, axis=1)
    block = mu[z] + (0.5 + 0.2 * z[..., None]) * rng.standard_normal(z.shape + (D,))
    if X is None:                               # one array per sequence: fit needs one concatenated copy
        blocks += [q.copy() for q in block]
    else:
        X[s:s + 500] = block
del block
if form == "list of views":       # list(X): the sequences lie back to back in X's memory
    seqs = list(X)
elif form == "list of arrays":
    seqs = blocks
else:                             # the 3-D array itself
    seqs = X
GaussianHMM(3, normalize=False, max_iter=1, random_state=0).fit([q[:50] for q in seqs[:20]])  # compile/load
mib = sum(q.nbytes for q in seqs) / 2**20
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
m = GaussianHMM(3, normalize=False, max_iter=5, tol=0.0, random_state=0).fit(seqs)
t_fit = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
m.em_step(seqs)
t_iter = time.perf_counter() - t0
t_in_fit = float("nan")
if {in_fit}:                      # one iteration inside a fit: the marginal cost of more iterations
    # fits from the same start (random_state): the initialisation cancels in the difference
    m.set_params(tol=0.0, warm_start=False, n_init=1)
    times, iters = [], []
    for n in (2, 2 + {extra}):
        m.set_params(max_iter=n)
        t0 = time.perf_counter()
        m.fit(seqs)
        times.append(time.perf_counter() - t0)
        iters.append(m.n_iter_)
    # divided by the iterations actually run (EM may converge before max_iter)
    if iters[1] > iters[0]:
        t_in_fit = max(times[1] - times[0], 0.0) / (iters[1] - iters[0])
print(mib, base / 1024, peak / 1024, t_fit, t_iter, t_in_fit)
"""

#: The memory regression check: a fit's peak above the memory held before it (the data
#: already held) may be at most this many times the data: issue 14's target of 3x, room for
#: a concatenated copy, a lane-major copy for the kernels and the fit's scratch.  The script
#: exits with status 1 when a form exceeds it.
MEMORY_BUDGET_OVER_DATA = 3.0

#: How the sequences are handed to ``fit`` in the memory figure (see ``_MEMORY_SCRIPT``).
MEMORY_FORMS = ("list of views", "list of arrays", "3-D array")

#: Extra iterations timed for the in-fit iteration at 10,000 x 1,000 (``list(X)``; after the
#: memory figure): (warm-started fit of 1 + N iterations - fit of 1) / N, as in ``bench_peers.py``.
IN_FIT_EXTRA_ITERATIONS = 4


def large_gaussian(n_seq, n_steps, form="list of views", in_fit=False):
    """(data MiB, RSS before the fit MiB, peak RSS MiB, fit seconds, one em_step seconds, one
    iteration inside a fit seconds (NaN unless ``in_fit``)), in a fresh process, with the
    sequences given in ``form`` (one of :data:`MEMORY_FORMS`)."""
    code = _MEMORY_SCRIPT.format(n_seq=n_seq, n_steps=n_steps, form=form, in_fit=bool(in_fit),
                                 extra=IN_FIT_EXTRA_ITERATIONS)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return [float(v) for v in out.split()]


def memory_figures(figures: dict, in_fit: bool = True) -> bool:
    """The GaussianHMM memory figures (added to ``figures``), and with ``in_fit`` one iteration
    inside a fit; False when a form is over :data:`MEMORY_BUDGET_OVER_DATA`."""
    ok = True
    print("GaussianHMM K=3 D=3, 10,000 x 1,000, normalize=False: 5-iteration fit, peak resident memory above "
          "the memory held before it (the data already held), fresh process per input form")
    for form in MEMORY_FORMS:
        mib, base, peak, t_fit, t_iter, t_in_fit = large_gaussian(10_000, 1_000, form,
                                                                  in_fit and form == "list of views")
        key = "" if form == "list of views" else "_" + form.replace(" ", "_").replace("-", "")
        figures[f"gaussianhmm_fit_peak_memory_mib_above_start_10000x1000{key}"] = peak - base
        figures[f"gaussianhmm_fit_peak_memory_over_data_10000x1000{key}"] = (peak - base) / mib
        if form == "list of views":
            figures["gaussianhmm_em_iteration_s_10000x1000"] = t_iter
            figures["gaussianhmm_data_mib_10000x1000"] = mib
            if in_fit and t_in_fit == t_in_fit:      # (NaN when EM converged before the extra iterations)
                figures["gaussianhmm_em_iteration_in_fit_s_10000x1000"] = t_in_fit
        print(f"  {form:15s} ({mib:.0f} MiB of data): peak {peak - base:5.0f} MiB above the {base:.0f} MiB held "
              f"before = {(peak - base) / mib:.2f}x the data; fit {t_fit:.1f} s, one EM iteration {t_iter:.2f} s"
              + (f" per em_step call, {t_in_fit:.2f} s inside a fit" if t_in_fit == t_in_fit else ""))
        over = (peak - base) / mib > MEMORY_BUDGET_OVER_DATA
        ok = ok and not over
        if over:
            print(f"  MEMORY REGRESSION: {form} is over the budget of {MEMORY_BUDGET_OVER_DATA:g}x the data")
    return ok


def cache_start():
    code = ("import time; t=time.perf_counter(); import numpy as np; "
            "from contacthmm.engine import smooth, DenseTransitions; "
            "smooth(np.zeros((1,2)), DenseTransitions.stationary(np.log(np.full((2,2),.5)), [3]), "
            "np.zeros((3,2)), [3]); print(time.perf_counter()-t)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = [sys.executable, "-c", code]
        cold = float(subprocess.run(run, env=env, check=True, capture_output=True, text=True).stdout)
        warm = float(subprocess.run(run, env=env, check=True, capture_output=True, text=True).stdout)
    return cold, warm


_ASM_SCRIPT = r"""
import re, time
import numpy as np
t0 = time.perf_counter()
from contacthmm.engine import DenseTransitions, LaneLayout, em_statistics, kernels_lanes
rng = np.random.default_rng(0)
K, Dy, R, lengths = 3, 2, 3, [5, 7, 3]
y, X = rng.normal(size=(15, Dy)), rng.normal(size=(15, R))
em_statistics(np.log(np.full((3, K), 1 / K)), DenseTransitions.stationary(np.log(np.full((K, K), 1 / K)), lengths),
              y, X, np.zeros((K, Dy, R)), np.tile(np.eye(Dy), (K, 1, 1)), np.zeros(K), lengths,
              layout=LaneLayout.build(y, X, lengths, force=True))
compile_s = time.perf_counter() - t0
asm = "\n".join(kernels_lanes.lane_kernel(kernels_lanes.GAUSSIAN_LANE_ROWS, 3).inspect_asm().values())
# the hot loops: the kernel of K modes (forward, backward), the emission densities (both in the
# module generated from the lane template), the Gram sums
hot = [m.group(0) for m in re.finditer(
    r"(?ms)^_ZN\S*(?:contacthmm_kernel_[0-9a-f]+\d*(?:lanes_share|_densities)|rows_lanes\d*weighted_gram_lanes)\S*:$"
    r".*?(?=^\.Lfunc_end)", asm)]
ops = re.findall(r"(?m)^\s*v(?:fn?m(?:add|sub)\d+|mul|add|sub|div|max|min)pd\s+.*?%([xyz]mm)\d+\s*$",
                 "\n".join(hot))
print(compile_s, len(ops), ops.count("ymm"), ops.count("zmm"))
"""


def lane_kernel_assembly():
    """(first-call seconds with a cold numba cache, packed float64 arithmetic instructions in the
    lane kernel's hot loops, of them on ymm, on zmm): compiled afresh in a subprocess, since
    numba cannot show the assembly of code loaded from its cache."""
    with tempfile.TemporaryDirectory() as cache:
        out = subprocess.run([sys.executable, "-c", _ASM_SCRIPT], env=dict(os.environ, NUMBA_CACHE_DIR=cache),
                             check=True, capture_output=True, text=True).stdout
    seconds, n, ymm, zmm = out.split()
    return float(seconds), int(n), int(ymm), int(zmm)


def main(argv=None) -> int:
    import numba

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions; the median is reported")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_engine.json")
    ap.add_argument("--memory-only", action="store_true",
                    help="only the GaussianHMM memory figures and their regression check (no --json)")
    args = ap.parse_args(argv)
    if args.memory_only:
        return 0 if memory_figures({}, in_fit=False) else 1
    figures = {}

    data = push_data(1000)
    steps = sum(t.n_steps for t in data)
    n_threads = numba.get_num_threads()
    print(f"ARHMM-MassIndep K=3, {len(data)} pushes x {data[0].n_steps} steps, {numba.config.NUMBA_NUM_THREADS} "
          f"numba threads available (median of {args.repeat})")
    t_em, model = em_iteration_seconds("arhmm-massindep", data, args.repeat)
    numba.set_num_threads(1)
    try:
        t_em1, _ = em_iteration_seconds("arhmm-massindep", data, args.repeat)
    finally:
        numba.set_num_threads(n_threads)
    t_ll = median_time(lambda: model.log_likelihood(data), args.repeat)
    t_post = median_time(lambda: model.posterior(data), args.repeat)
    rows = {
        f"em_iteration_ns_per_step_arhmm_1000x120_{n_threads}_threads": t_em,
        "em_iteration_ns_per_step_arhmm_1000x120_1_thread": t_em1,
        "log_likelihood_ns_per_step_arhmm_1000x120": t_ll,
        "posterior_ns_per_step_arhmm_1000x120": t_post,
    }
    for key, t in rows.items():
        figures[key] = t / steps * 1e9
        print(f"  {key:58s} {t / steps * 1e9:8.1f}")
    small = push_data(1000)[:15]
    t_small, _ = em_iteration_seconds("arhmm-massindep", small, args.repeat)
    figures["em_iteration_ns_per_step_arhmm_15x120"] = t_small / (15 * 120) * 1e9
    print(f"  {'em_iteration_ns_per_step_arhmm_15x120':58s} {figures['em_iteration_ns_per_step_arhmm_15x120']:8.1f}")

    within_budget = memory_figures(figures)

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "contacthmm", "--help"], check=True, capture_output=True)
    figures["cli_help_s"] = time.perf_counter() - t0
    print(f"contacthmm --help: {figures['cli_help_s']:.3f} s (heavy modules are imported lazily)")
    compile_s, n_packed, n_ymm, n_zmm = lane_kernel_assembly()
    figures["fused_kernel_packed_double_instructions"] = n_packed
    figures["lane_kernel_first_call_s_cold_numba_cache"] = compile_s
    print(f"lane EM kernel: {n_packed} packed float64 arithmetic instructions in its hot loops ({n_ymm} on 256-bit "
          f"ymm, {n_zmm} on 512-bit zmm registers: vectorised); first call with a cold numba cache {compile_s:.1f} s")
    cold, warm = cache_start()
    figures["first_engine_call_s_cold_numba_cache"] = cold
    figures["first_engine_call_s_warm_numba_cache"] = warm
    print(f"first engine call: cold numba cache {cold:.2f} s (compiles once per machine), warm {warm:.2f} s")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=3)
    return 0 if within_budget else 1


if __name__ == "__main__":
    raise SystemExit(main())
