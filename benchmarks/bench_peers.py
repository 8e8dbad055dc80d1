"""contacthmm beside the peers a user would pick instead: one EM iteration, ns per trajectory-step.

Same data and same start parameters for every library; each prints its first-iteration
log-likelihood, which must agree (a check that the same computation is timed).

* GaussianHMM, full covariances: 3 states, 3-D, on 1,000 x 200 and 100 x 10,000 steps, and
  10 states, 6-D, on 1,000 x 200 steps (keys ending ``_k10_d6``):
  contacthmm ``GaussianHMM.em_step``, hmmlearn ``GaussianHMM.fit`` (n_iter=1, scaling
  implementation), dynamax ``GaussianHMM`` (jax on the CPU, float64; e_step + m_step jitted
  once, compile time excluded).
* The same GaussianHMMs, one iteration inside a fit (the data validated and laid out once, as
  dynamax's jitted step has them on the device): the marginal cost of 10 more iterations of a
  warm-started contacthmm fit, and of an hmmlearn fit.
* ARHMM-MassIndep, 3 modes, 1,000 simulated pushes x 120 steps: contacthmm (``fit_reports_[0].seconds_em``
  of a 6-iteration fit divided by 6; tol=0) against dynamax's
  ``LinearRegressionHMM`` on the same targets and regressors.

hmmlearn and dynamax are optional (``pip install contacthmm[bench]``; dynamax separately,
``pip install dynamax``): a peer that cannot be imported is skipped with a message.

Run:  python benchmarks/bench_peers.py [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def gaussian_data(n_seq, n_steps, K=3, D=3, seed=0):
    """A K-state, D-dimensional Gaussian HMM sample: (n_seq, n_steps, D).  K = D = 3 is the
    fixed 3-state model; other sizes draw the state means from N(0, 4 I)."""
    rng = np.random.default_rng(seed)
    if (K, D) == (3, 3):
        A = np.full((K, K), 0.05) + np.eye(K) * 0.85
        mu = np.array([[0.0, 0.0, 0.0], [2.0, -1.0, 0.5], [-1.5, 1.5, 2.0]])
    else:  # stay with probability 0.9, the rest spread evenly
        A = np.full((K, K), 0.1 / (K - 1)) + np.eye(K) * (0.9 - 0.1 / (K - 1))
        mu = 2.0 * np.random.default_rng(seed + 1).standard_normal((K, D))
    L = np.array([np.linalg.cholesky(np.eye(D) * (0.3 + 0.2 * (k % 3)) + 0.1) for k in range(K)])
    z = np.empty((n_seq, n_steps), dtype=np.int64)
    z[:, 0] = rng.integers(K, size=n_seq)
    u = rng.random((n_seq, n_steps))
    cum = np.cumsum(A, axis=1)
    for t in range(1, n_steps):
        z[:, t] = (u[:, t, None] > cum[z[:, t - 1]]).sum(axis=1)
    eps = rng.standard_normal((n_seq, n_steps, D))
    return mu[z] + np.einsum("stij,stj->sti", L[z], eps)


def ours_gaussian(X, repeat, n_states=3):
    from contacthmm.lfd.hmm import GaussianHMM

    seqs = list(X)
    start = GaussianHMM(n_states, normalize=False, max_iter=1, random_state=0).fit(seqs)
    params = (start.startprob_.copy(), start.transmat_.copy(), start.means_.copy(), start.covariances_.copy())

    def fresh():
        return GaussianHMM.from_params(*params)

    ll = fresh().em_step(seqs)
    model = fresh()
    t = median_time(lambda: model.em_step(seqs), repeat)
    return t, ll, params


#: Extra iterations timed for the in-fit figure: (fit of 1 + N iterations - fit of 1) / N.
IN_FIT_EXTRA_ITERATIONS = 10


def ours_gaussian_in_fit(X, params, repeat):
    """One EM iteration inside ``fit`` (the data validated and laid out once per fit): the
    marginal cost of ``IN_FIT_EXTRA_ITERATIONS`` more iterations of a warm-started fit."""
    import warnings

    from contacthmm.lfd.hmm import GaussianHMM

    seqs = list(X)

    def fit(n):
        m = GaussianHMM.from_params(*params)
        m.set_params(max_iter=n, tol=0.0, warm_start=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # ConvergenceWarning: max_iter is the point here
            m.fit(seqs)

    fit(1)
    one = median_time(lambda: fit(1), repeat)
    more = median_time(lambda: fit(1 + IN_FIT_EXTRA_ITERATIONS), repeat)
    return max(more - one, 0.0) / IN_FIT_EXTRA_ITERATIONS


def hmmlearn_gaussian_in_fit(X, params, repeat):
    """hmmlearn's iteration inside ``fit``, measured the same way as ours."""
    try:
        from hmmlearn.hmm import GaussianHMM
    except ImportError:
        return None
    flat = X.reshape(-1, X.shape[2])
    lengths = [X.shape[1]] * X.shape[0]

    def fit(n):
        h = GaussianHMM(len(params[0]), covariance_type="full", n_iter=n, tol=0.0, init_params="", params="stmc",
                        implementation="scaling")
        h.startprob_, h.transmat_, h.means_, h.covars_ = (np.array(p) for p in params)
        h.fit(flat, lengths)

    one = median_time(lambda: fit(1), repeat)
    more = median_time(lambda: fit(1 + IN_FIT_EXTRA_ITERATIONS), repeat)
    return max(more - one, 0.0) / IN_FIT_EXTRA_ITERATIONS


def hmmlearn_gaussian(X, params, repeat):
    try:
        from hmmlearn.hmm import GaussianHMM
    except ImportError:
        return None
    flat = X.reshape(-1, X.shape[2])
    lengths = [X.shape[1]] * X.shape[0]

    def fresh():
        h = GaussianHMM(len(params[0]), covariance_type="full", n_iter=1, tol=0.0, init_params="", params="stmc",
                        implementation="scaling")
        h.startprob_, h.transmat_, h.means_, h.covars_ = (np.array(p) for p in params)
        return h

    h = fresh()
    h.fit(flat, lengths)
    ll = float(h.monitor_.history[0])

    def run():
        fresh().fit(flat, lengths)

    return median_time(run, repeat), ll


def _dynamax():
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
        import dynamax.hidden_markov_model as dhmm
    except Exception as exc:  # ImportError, or a jax that does not load on this machine
        print(f"  dynamax skipped: cannot import it ({type(exc).__name__}: {exc})")
        return None
    return jax, dhmm


def _dynamax_em_step(jax, model, props, emissions, inputs=None):
    """dynamax's own EM step (the body of ``fit_em``), jitted once."""
    from jax import vmap

    def step(params, m_state):
        if inputs is None:
            stats, lls = vmap(lambda e: model.e_step(params, e))(emissions)
        else:
            stats, lls = vmap(lambda e, u: model.e_step(params, e, u))(emissions, inputs)
        params2, m_state = model.m_step(params, props, stats, m_state)
        return params2, m_state, lls.sum()

    return jax.jit(step)


def dynamax_gaussian(X, params, repeat):
    loaded = _dynamax()
    if loaded is None:
        return None
    jax, dhmm = loaded
    jnp = jax.numpy
    model = dhmm.GaussianHMM(len(params[0]), X.shape[2])
    p, props = model.initialize(jax.random.PRNGKey(0), initial_probs=jnp.asarray(params[0]),
                                transition_matrix=jnp.asarray(params[1]), emission_means=jnp.asarray(params[2]),
                                emission_covariances=jnp.asarray(params[3]))
    step = _dynamax_em_step(jax, model, props, jnp.asarray(X))
    m_state = model.initialize_m_step_state(p, props)
    out = step(p, m_state)
    jax.block_until_ready(out)                  # compile
    ll = float(out[2])
    return median_time(lambda: jax.block_until_ready(step(p, m_state)), repeat), ll


def push_data(n_pushes):
    from contacthmm.sim import push_dataset

    n_pos = n_pushes // 10
    return push_dataset(0, masses=np.linspace(0.1, 2.1, 10), positions=np.linspace(0.05, 0.45, n_pos), n_steps=120)


def ours_arhmm(data, repeat):
    from contacthmm.models.switching import SwitchingModel

    import warnings

    def fit(n):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # ConvergenceWarning: max_iter is the point here
            return SwitchingModel("arhmm-massindep", 3, init="kmeans", random_state=0, max_iter=n, tol=0.0).fit(data)

    fit(6)
    reports = [fit(6).fit_reports_[0] for _ in range(repeat)]
    return float(np.median([r.seconds_em / r.n_iter for r in reports])), fit(1)


def dynamax_arhmm(start, data, repeat):
    loaded = _dynamax()
    if loaded is None:
        return None
    jax, dhmm = loaded
    jnp = jax.numpy
    batch = start.batch(data)
    S, T = len(batch.lengths), int(batch.lengths[0])
    y = batch.targets.reshape(S, T, -1)
    X = batch.regressors.reshape(S, T, -1)
    const = np.all(X[..., -1] == 1.0)
    if not const:
        print("  dynamax ARHMM skipped: the regressors have no constant last column")
        return None
    u = X[..., :-1]                             # dynamax adds the bias itself
    emission = start.parts_[2]
    K = start.n_modes
    model = dhmm.LinearRegressionHMM(K, u.shape[2], y.shape[2])
    p, props = model.initialize(jax.random.PRNGKey(0), initial_probs=jnp.asarray(np.exp(start.parts_[0].log_pi_)),
                                transition_matrix=jnp.asarray(np.exp(start.parts_[1].log_T_)),
                                emission_weights=jnp.asarray(emission.A_[:, :, :-1]),
                                emission_biases=jnp.asarray(emission.A_[:, :, -1]),
                                emission_covariances=jnp.asarray(emission.Sigma_))
    step = _dynamax_em_step(jax, model, props, jnp.asarray(y), jnp.asarray(u))
    m_state = model.initialize_m_step_state(p, props)
    out = step(p, m_state)
    jax.block_until_ready(out)
    return median_time(lambda: jax.block_until_ready(step(p, m_state)), repeat), float(out[2])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions; the median is reported")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_peers.json")
    args = ap.parse_args(argv)
    figures = {}
    print("one EM iteration, ns per trajectory-step (median of", args.repeat, "runs)")
    for K, D, n_seq, n_steps in ((3, 3, 1000, 200), (3, 3, 100, 10_000), (10, 6, 1000, 200)):
        X = gaussian_data(n_seq, n_steps, K, D)
        steps = n_seq * n_steps
        tag = f"{n_seq}x{n_steps}" + ("" if (K, D) == (3, 3) else f"_k{K}_d{D}")
        print(f"GaussianHMM K={K} D={D} full covariance, {n_seq} x {n_steps}:")
        t, ll, params = ours_gaussian(X, args.repeat, K)
        figures[f"gaussianhmm_em_iteration_ns_per_step_contacthmm_{tag}"] = t / steps * 1e9
        print(f"  contacthmm : {t / steps * 1e9:8.1f} ns/step   first log-lik {ll:.6f}")
        peer = hmmlearn_gaussian(X, params, args.repeat)
        if peer is None:
            print("  hmmlearn skipped: not installed (pip install hmmlearn)")
        else:
            figures[f"gaussianhmm_em_iteration_ns_per_step_hmmlearn_{tag}"] = peer[0] / steps * 1e9
            print(f"  hmmlearn   : {peer[0] / steps * 1e9:8.1f} ns/step   first log-lik {peer[1]:.6f}"
                  f"   ({peer[0] / t:.1f}x ours)")
        t_fit = ours_gaussian_in_fit(X, params, args.repeat)
        figures[f"gaussianhmm_em_iteration_in_fit_ns_per_step_contacthmm_{tag}"] = t_fit / steps * 1e9
        print(f"  contacthmm, one iteration inside fit (data laid out once): {t_fit / steps * 1e9:8.1f} ns/step")
        h_fit = hmmlearn_gaussian_in_fit(X, params, args.repeat)
        if h_fit is not None:
            figures[f"gaussianhmm_em_iteration_in_fit_ns_per_step_hmmlearn_{tag}"] = h_fit / steps * 1e9
            print(f"  hmmlearn,   one iteration inside fit                     : {h_fit / steps * 1e9:8.1f} ns/step"
                  f"   ({h_fit / t_fit:.1f}x ours)")
        peer = dynamax_gaussian(X, params, args.repeat)
        if peer is not None:
            figures[f"gaussianhmm_em_iteration_ns_per_step_dynamax_{tag}"] = peer[0] / steps * 1e9
            print(f"  dynamax    : {peer[0] / steps * 1e9:8.1f} ns/step   first log-lik {peer[1]:.6f}"
                  f"   ({peer[0] / t:.1f}x ours' em_step, {peer[0] / t_fit:.1f}x ours inside fit; a jitted "
                  "step on data already on the device)")
    data = push_data(1000)
    steps = sum(t.n_steps for t in data)
    print(f"ARHMM-MassIndep K=3, {len(data)} pushes x {data[0].n_steps} steps:")
    t, start = ours_arhmm(data, args.repeat)
    figures["arhmm_massindep_em_iteration_ns_per_step_contacthmm_1000x120"] = t / steps * 1e9
    print(f"  contacthmm : {t / steps * 1e9:8.1f} ns/step   (EM time of a 6-iteration fit / 6)")
    peer = dynamax_arhmm(start, data, args.repeat)
    if peer is not None:
        figures["arhmm_massindep_em_iteration_ns_per_step_dynamax_1000x120"] = peer[0] / steps * 1e9
        print(f"  dynamax    : {peer[0] / steps * 1e9:8.1f} ns/step   LinearRegressionHMM, first log-lik "
              f"{peer[1]:.6f}   ({peer[0] / t:.1f}x ours)")
        print(f"  contacthmm log-lik at the same start: {float(start.log_likelihood(data).sum()):.6f}")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures, digits=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
