"""STARHMM fit speed: full fits (spectral initialisation + EM to convergence) and EM iterations.

* The paper's 15 pushes (``contacthmm.sim.push_dataset``: 3 masses x 5 box positions x 100
  steps), 3-mode STARHMM-STD and STARHMM-EE with features ``box-hand, desired-hand, mass``:
  the spectral initialisation alone, and per model the median wall time of a full fit, its EM
  iterations and the time its transition M-steps took (``fit_reports_``).
* The same 15 pushes, ARHMM-MassIndep (no transition features): a full fit.
* A 3-state 3-D full-covariance GaussianHMM on 125 sequences x 50 steps sampled from a known
  model (the small problems of issue 14 that must not get slower): a full fit (k-means start).
* STARHMM-EE on 1,250 pushes x 120 steps: one EM iteration (``fit_reports_[0].seconds_em`` of a
  6-iteration fit divided by 6; tol=0, k-means start) in ns per step, and its transition M-step
  (``seconds_transition_m_step`` / 6) in ms.
* With ``--large``: a STARHMM-EE fit on 1e6 rows (8,334 pushes x 120 steps, k-means start).

A warm-up fit first excludes numba's compile (or cache load) time.

Run:  python benchmarks/bench_starhmm_fit.py [--repeat N] [--large] [--small-only] [--json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


FEATURES = "box-hand, desired-hand, mass"


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def small_gaussian_sequences(n_seq=125, n_steps=50, seed=0):
    """Sequences of a 3-state 3-D Gaussian HMM that switches state every 10 steps at random."""
    rng = np.random.default_rng(seed)
    mu = np.array([[0.0, 0.0, 0.0], [2.0, -1.0, 0.5], [-1.5, 1.5, 2.0]])
    z = np.repeat(rng.integers(3, size=(n_seq, n_steps // 10)), 10, axis=1)
    X = mu[z] + (0.5 + 0.2 * z[..., None]) * rng.standard_normal(z.shape + (3,))
    return list(X)


def many_pushes(n_pushes):
    from contacthmm.sim import push_dataset

    n_pos = -(-n_pushes // 10)
    data = push_dataset(0, masses=np.linspace(0.1, 2.1, 10), positions=np.linspace(0.05, 0.45, n_pos), n_steps=120)
    return data[:n_pushes]


def main(argv=None) -> int:
    from contacthmm.fitting.initialization import initial_labels
    from contacthmm.lfd.hmm import GaussianHMM
    from contacthmm.models.design import Design
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions; the median is reported")
    ap.add_argument("--large", action="store_true", help="also fit STARHMM-EE on 1e6 rows")
    ap.add_argument("--small-only", action="store_true", help="only the 15-push and 125 x 50 figures")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_starhmm_fit.json")
    args = ap.parse_args(argv)
    if args.small_only and args.json:
        ap.error("--small-only measures part of the figures: run without it to write the results file")
    figures = {}

    data = push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.15, 0.25, 0.35, 0.45), n_steps=100)
    batch = Design.from_trajectories(data, features=FEATURES).batch(data)
    print(f"data: {len(data)} pushes x {data[0].n_steps} steps, 3 modes, features [{FEATURES}, 1] "
          f"(median of {args.repeat})")
    t_init = median_time(lambda: initial_labels(batch, 3, "spectral", np.random.default_rng(0)), args.repeat)
    figures["spectral_initialisation_15_pushes_ms"] = t_init * 1e3
    print(f"spectral initialisation ({int(np.sum(batch.lengths))} samples): {t_init * 1e3:.0f} ms")
    for name in ("starhmm-std", "starhmm-ee"):
        def fit():
            return SwitchingModel(name, 3, features=FEATURES, random_state=0).fit(data)

        fit()  # warm-up: numba compile / cache load
        seconds = median_time(fit, args.repeat)
        m = fit()
        rep = m.fit_reports_[0]
        key = name.replace("-", "_")
        figures[f"{key}_fit_15_pushes_ms"] = seconds * 1e3
        figures[f"{key}_fit_15_pushes_transition_m_step_ms"] = rep.seconds_transition_m_step * 1e3
        print(f"{name}: full fit {seconds * 1e3:5.0f} ms, {rep.n_iter} EM iterations (converged: {rep.converged}), "
              f"transition M-steps {rep.seconds_transition_m_step * 1e3:.0f} ms of the last one "
              f"({rep.seconds_transition_m_step / rep.seconds * 100:.0f} %) | log-lik {m.log_likelihood_:.1f}")

    def fit_arhmm():
        return SwitchingModel("arhmm-massindep", 3, random_state=0).fit(data)

    fit_arhmm()
    seconds = median_time(fit_arhmm, args.repeat)
    m = fit_arhmm()
    figures["arhmm_massindep_fit_15_pushes_ms"] = seconds * 1e3
    print(f"arhmm-massindep: full fit {seconds * 1e3:5.0f} ms, {m.n_iter_} EM iterations (converged: {m.converged_}) "
          f"| log-lik {m.log_likelihood_:.1f}")

    seqs = small_gaussian_sequences()

    def fit_gaussian():
        return GaussianHMM(3, random_state=0).fit(seqs)

    fit_gaussian()
    seconds = median_time(fit_gaussian, args.repeat)
    g = fit_gaussian()
    figures["gaussianhmm_fit_125x50_ms"] = seconds * 1e3
    print(f"GaussianHMM K=3 D=3, {len(seqs)} x {len(seqs[0])}: full fit {seconds * 1e3:5.0f} ms, "
          f"{g.n_iter_} EM iterations (converged: {g.converged_})")

    if not args.small_only:
        big = many_pushes(1250)
        steps = sum(t.n_steps for t in big)

        def fit_big(n):
            return SwitchingModel("starhmm-ee", 3, features=FEATURES, init="kmeans", random_state=0, max_iter=n,
                                  tol=0.0).fit(big)

        fit_big(6)
        reports = [fit_big(6).fit_reports_[0] for _ in range(args.repeat)]
        t_iter = float(np.median([r.seconds_em / r.n_iter for r in reports]))
        t_m_step = float(np.median([r.seconds_transition_m_step / r.n_iter for r in reports]))
        figures["starhmm_ee_em_iteration_ns_per_step_1250x120"] = t_iter / steps * 1e9
        figures["starhmm_ee_transition_m_step_ms_1250x120"] = t_m_step * 1e3
        print(f"starhmm-ee, {len(big)} pushes x 120 steps: one EM iteration {t_iter * 1e3:.0f} ms = "
              f"{t_iter / steps * 1e9:.0f} ns per step, of which the transition M-step {t_m_step * 1e3:.1f} ms")

    if args.large:
        huge = many_pushes(8334)
        rows = sum(t.n_steps for t in huge)
        t0 = time.perf_counter()
        m = SwitchingModel("starhmm-ee", 3, features=FEATURES, init="kmeans", random_state=0).fit(huge)
        t_fit = time.perf_counter() - t0
        figures["starhmm_ee_fit_1e6_rows_s"] = t_fit
        print(f"starhmm-ee fit on {rows} rows (k-means start): {t_fit:.1f} s, {m.n_iter_} EM iterations")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
