"""STARHMM-EE E-step, unfused vs fused, A/B in one process: from the parameters to everything
the M-steps need.

* unfused (the path before the fused kernel): the entry-exit log terms (``log_transitions``),
  the residual log-likelihoods, ``engine.smooth``, the transition M-step's weights built from the
  posterior (gamma - q_term, transposes, stacking) and the emission's weighted Gram inside its
  M-step;
* fused: ``engine.ee_em_statistics`` (what ``SwitchingModel.fit`` runs every EM iteration), then
  the emission M-step from its Gram statistics.

Both sides include the emission M-step's small solves (so that the Gram of the unfused path is
counted); they run on the same parameters (a 3-iteration k-means-start fit), on the paper's 15
pushes x 100 steps and on 1,250 pushes x 120 steps, with 1 and (when numba has them) 2 threads.
Best of ``--repeat`` runs.  Also printed: one EM iteration of a 6-iteration fit
(``fit_reports_[0].seconds_em / n_iter``) and the fused E-step's share of it.

Run:  python benchmarks/bench_ee_estep.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import copy
import time
import warnings

import numpy as np

FEATURES = "box-hand, desired-hand, mass"


def best_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(min(times))


def main(argv=None) -> int:
    import numba

    from bench_starhmm_fit import many_pushes  # benchmarks/bench_starhmm_fit.py
    from contacthmm.engine import ee_em_statistics, smooth
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="timed repetitions; the best is reported")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_ee_estep.json")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")            # the short fits stop at max_iter on purpose
    datasets = {"15x100": push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.15, 0.25, 0.35, 0.45),
                                       n_steps=100),
                "1250x120": many_pushes(1250)}
    threads = [n for n in (1, 2) if n <= numba.config.NUMBA_NUM_THREADS]
    figures = {}
    print(f"{'data':>9} {'threads':>7} {'unfused ms':>11} {'fused ms':>9} {'fused ns/step':>13} {'speed-up':>8} "
          f"{'EM iter ms':>10} {'E-step share':>12}")
    old_threads = numba.get_num_threads()
    try:
        for name, data in datasets.items():
            def fit(n_iter):
                return SwitchingModel("starhmm-ee", 3, features=FEATURES, init="kmeans", random_state=0,
                                      max_iter=n_iter, tol=0.0).fit(data)

            model = fit(3)
            batch = model.batch(data)
            steps = int(np.sum(batch.lengths))
            initial, trans, emission = model.parts_
            scratch = copy.deepcopy(emission)

            def unfused():
                post = smooth(initial.log_initial(batch), trans.log_transitions(batch),
                              emission.log_likelihoods(batch), batch.lengths)
                stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
                weights = (np.ascontiguousarray(stay.T), np.ascontiguousarray(post.q_term.T),
                           np.ascontiguousarray(np.vstack([post.q_init, post.first_gamma]).T))
                scratch.m_step(batch, post)
                return weights

            last = [None]

            def fused():
                last[0] = ee_em_statistics(initial.log_initial(batch), trans.design_T(batch, "next"), trans.theta_term_,
                                           trans.theta_init_, *emission.density_arrays(batch), batch.lengths,
                                           out=last[0])
                scratch.m_step(batch, last[0])

            for n in threads:
                numba.set_num_threads(n)
                unfused(), fused()             # compile / cache load
                t_old = min(best_time(unfused, args.repeat) for _ in range(2))
                t_new = min(best_time(fused, args.repeat) for _ in range(2))
                fit(6)
                t_iter = min(r.seconds_em / r.n_iter for r in (fit(6).fit_reports_[0] for _ in range(3)))
                key = f"{name}_{n}_threads"
                figures[f"unfused_e_step_ms_{key}"] = t_old * 1e3
                figures[f"fused_e_step_ms_{key}"] = t_new * 1e3
                figures[f"fused_e_step_ns_per_step_{key}"] = t_new / steps * 1e9
                figures[f"em_iteration_ms_{key}"] = t_iter * 1e3
                print(f"{name:>9} {n:>7} {t_old * 1e3:>11.2f} {t_new * 1e3:>9.2f} {t_new / steps * 1e9:>13.0f} "
                      f"{t_old / t_new:>7.1f}x {t_iter * 1e3:>10.1f} {t_new / t_iter * 100:>11.0f} %")
    finally:
        numba.set_num_threads(old_threads)
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=3)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
