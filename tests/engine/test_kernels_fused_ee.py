"""The fused STARHMM-EE kernel (entry-exit terms + densities + scaled forward-backward + M-step
weights in one pass) against the unfused path (``entry_exit_log_terms`` + densities +
``smooth``, weights as ``EntryExitTransitions.m_step`` builds them), against enumeration, and
in EM."""

import numpy as np
import pytest
from scipy.special import log_softmax, logsumexp

from contacthmm.engine import EntryExitTransitions, kernels_fused_ee, smooth
from contacthmm.engine.em_stats import ee_em_statistics
from contacthmm.parts.rows_entry_exit import entry_exit_log_terms

from tests.engine.test_fused_statistics import _emission, _numpy_log_lik
from tests.engine.test_messages_bruteforce import _random_log_stochastic

FEATURES = "box-hand, desired-hand, mass"


def _problem(rng, lengths, K=3, F1=4, Dy=2, R=3, scale=1.5):
    T = int(np.sum(lengths))
    n_tr = T - len(lengths)
    A, Sigma, Linv, const = _emission(rng, K, Dy, R)
    PhiT = np.vstack([rng.normal(size=(F1 - 1, n_tr)), np.ones((1, n_tr))])
    return dict(log_pi=_random_log_stochastic(rng, (len(lengths), K)), PhiT=PhiT,
                theta_term=rng.normal(size=(K, F1)) * scale, theta_init=rng.normal(size=(K, F1)) * scale,
                y=rng.normal(size=(T, Dy)) * 2.0, X=rng.normal(size=(T, R)), A=A, Sigma=Sigma, Linv=Linv,
                const=const, lengths=np.asarray(lengths))


def _fused(p):
    return ee_em_statistics(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"],
                            p["Linv"], p["const"], p["lengths"])


def _run_kernel(kernel, args):
    """The kernel's per-sequence outputs, then the Gram statistics."""
    S = len(args[-1]) - 1
    outputs = kernels_fused_ee.new_outputs(S, args[1].shape[1], args[0].shape[1])
    return (*outputs, *kernel(*args, *outputs))


def _reference(p, log_lik=None):
    """The unfused path: log terms, densities, smooth(), then the M-steps' weights and Gram."""
    log_e, log_stay, log_init = entry_exit_log_terms(p["PhiT"], p["theta_term"], p["theta_init"])
    trans = EntryExitTransitions(log_e=log_e, log_init=log_init, log_stay=log_stay)
    if log_lik is None:
        log_lik = _numpy_log_lik(p["y"], p["X"], p["A"], p["Sigma"])
    post = smooth(p["log_pi"], trans, log_lik, p["lengths"])
    offsets = np.concatenate([[0], np.cumsum(p["lengths"])])
    last = np.zeros(offsets[-1], dtype=bool)
    last[offsets[1:] - 1] = True
    stay = np.maximum(post.gamma[~last] - post.q_term, 0.0)
    Z = np.hstack([p["X"], p["y"]])
    return dict(log_likelihood=post.log_likelihood, stay_T=stay.T, term_T=post.q_term.T,
                init_T=np.vstack([post.q_init, post.first_gamma]).T, first_gamma=post.first_gamma,
                gram=np.einsum("tk,ti,tj->kij", post.gamma, Z, Z), weight=post.gamma.sum(0))


def _assert_close(stats, ref, rtol=1e-10):
    for name, value in ref.items():
        got = getattr(stats, name)
        assert got.shape == value.shape, name
        # stay = gamma - q_term is formed directly in the kernel: its absolute error is that of
        # gamma (1e-16), so entries far below 1 are compared to the array's scale
        np.testing.assert_allclose(got, value, rtol=rtol, atol=rtol * np.abs(value).max(initial=0.0), err_msg=name)


@pytest.mark.parametrize("K", [1, 2, 3])
@pytest.mark.parametrize("lengths", [[50], [1, 2, 50], [1, 1, 1], [7, 1, 12, 3, 40, 1, 2]])
def test_fused_ee_statistics_equal_the_unfused_path(K, lengths):
    p = _problem(np.random.default_rng(K * 100 + len(lengths)), lengths, K=K)
    stats = _fused(p)
    assert not stats.failed.any()
    _assert_close(stats, _reference(p))
    np.testing.assert_array_equal(stats.lengths, lengths)


def test_long_sequences_in_several_chunks():
    # sequences longer than the SIMD loops' unrolling and more of them than one chunk holds
    from contacthmm.engine.kernels_fused import SEQUENCES_PER_CHUNK

    rng = np.random.default_rng(7)
    lengths = np.concatenate([[129, 261, 300], rng.integers(1, 30, size=SEQUENCES_PER_CHUNK + 8)])
    p = _problem(rng, lengths, K=3, scale=3.0)
    _assert_close(_fused(p), _reference(p))


def _brute_ee(log_pi, log_e, log_stay, log_init, log_lik):
    """Enumerate every (mode, termination) path of one sequence."""
    import itertools

    T, K = log_lik.shape
    paths, lps = [], []
    for z in itertools.product(range(K), repeat=T):
        for eps in itertools.product((0, 1), repeat=T - 1):
            v = log_pi[z[0]] + log_lik[0, z[0]]
            for t in range(T - 1):
                if eps[t] == 0:
                    if z[t + 1] != z[t]:
                        v = -np.inf
                        break
                    v += log_stay[t, z[t]]
                else:
                    v += log_e[t, z[t]] + log_init[t, z[t + 1]]
                v += log_lik[t + 1, z[t + 1]]
            if np.isfinite(v):
                paths.append((z, eps))
                lps.append(v)
    lps = np.array(lps)
    ll = logsumexp(lps)
    w = np.exp(lps - ll)
    gamma, stay, term, init = np.zeros((T, K)), np.zeros((T - 1, K)), np.zeros((T - 1, K)), np.zeros((T - 1, K))
    for (z, eps), wz in zip(paths, w):
        for t in range(T):
            gamma[t, z[t]] += wz
        for t in range(T - 1):
            if eps[t]:
                term[t, z[t]] += wz
                init[t, z[t + 1]] += wz
            else:
                stay[t, z[t]] += wz
    return ll, gamma, stay, term, init


def test_fused_ee_statistics_equal_enumeration():
    rng = np.random.default_rng(11)
    lengths = [4, 1, 3]
    p = _problem(rng, lengths, K=2, F1=3, Dy=1, R=2)
    stats = _fused(p)
    log_lik = _numpy_log_lik(p["y"], p["X"], p["A"], p["Sigma"])
    # the model's terms in closed form (sigmoid / softmax in scipy)
    z = (p["theta_term"] @ p["PhiT"]).T
    log_e, log_stay = -np.logaddexp(0, z), -np.logaddexp(0, -z)
    log_init = log_softmax((p["theta_init"] @ p["PhiT"]).T, axis=1)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    gram = np.zeros_like(stats.gram)
    for s in range(len(lengths)):
        t0, t1 = offsets[s], offsets[s + 1]
        r0, r1 = t0 - s, t1 - s - 1
        ll, gamma, stay, term, init = _brute_ee(p["log_pi"][s], log_e[r0:r1], log_stay[r0:r1], log_init[r0:r1],
                                                log_lik[t0:t1])
        np.testing.assert_allclose(stats.log_likelihood[s], ll, rtol=1e-12)
        np.testing.assert_allclose(stats.first_gamma[s], gamma[0], rtol=1e-10)
        np.testing.assert_allclose(stats.init_T[:, stats.stay_T.shape[1] + s], gamma[0], rtol=1e-10)
        np.testing.assert_allclose(stats.stay_T[:, r0:r1], stay.T, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(stats.term_T[:, r0:r1], term.T, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(stats.init_T[:, r0:r1], init.T, rtol=1e-10, atol=1e-15)
        Z = np.hstack([p["X"][t0:t1], p["y"][t0:t1]])
        gram += np.einsum("tk,ti,tj->kij", gamma, Z, Z)
        # every step with a successor splits its posterior into stay and terminate
        np.testing.assert_allclose(stats.stay_T[:, r0:r1] + stats.term_T[:, r0:r1], gamma[:-1].T, rtol=1e-10)
    np.testing.assert_allclose(stats.gram, gram, rtol=1e-10)


def _underflowing_problem():
    """Sequence 1 starts in mode 0 for sure (log_pi) and cannot leave it before its 4th step
    (termination ~ e^-40 there), while mode 0's density is ~e^-2100 at every step: the scaled
    recursion underflows.  Its neighbours are ordinary."""
    rng = np.random.default_rng(12)
    lengths = [5, 6, 4]
    p = _problem(rng, lengths, K=2, F1=2, Dy=1, R=1)
    p["A"] = np.zeros((2, 1, 1))
    p["Sigma"] = np.array([[[1e-2]], [[1.0]]])
    L = np.sqrt(p["Sigma"])
    p["Linv"] = 1.0 / L
    p["const"] = -np.log(L[:, 0, 0]) - 0.5 * np.log(2 * np.pi)
    p["X"] = np.ones((15, 1))
    p["y"][5:11] = 6.5
    with np.errstate(divide="ignore"):
        p["log_pi"][1] = np.log([1.0, 0.0])
    # mode 0 stays (z = +40, e ~ 4e-18) everywhere; mode 1 terminates half the time
    p["theta_term"] = np.array([[0.0, 40.0], [0.0, 0.0]])
    p["PhiT"][1] = 1.0
    return p


def test_underflowing_sequence_is_recomputed_in_log_space():
    """The flagged sequence's weights come from the log-space path; its neighbours are untouched."""
    p = _underflowing_problem()
    args = (p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"], p["Linv"], p["const"],
            np.array([0, 5, 11, 15]))
    assert _run_kernel(kernels_fused_ee.ee_em_statistics_serial, args)[5].tolist() == [False, True, False]
    stats = _fused(p)
    assert stats.failed.tolist() == [False, True, False]
    for name in ("log_likelihood", "stay_T", "term_T", "init_T", "gram", "weight"):
        assert np.all(np.isfinite(getattr(stats, name))), name
    _assert_close(stats, _reference(p))


def test_parallel_and_serial_fused_ee_kernels_are_bit_identical():
    rng = np.random.default_rng(13)
    lengths = rng.integers(1, 150, size=300)
    p = _problem(rng, lengths, K=3)
    args = (p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"], p["Linv"], p["const"],
            np.concatenate([[0], np.cumsum(lengths)]))
    for a, b in zip(_run_kernel(kernels_fused_ee.ee_em_statistics, args),
                    _run_kernel(kernels_fused_ee.ee_em_statistics_serial, args)):
        np.testing.assert_array_equal(a, b)


def test_fused_ee_kernel_is_bit_identical_with_one_and_two_threads():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba was started with a single thread")
    rng = np.random.default_rng(14)
    lengths = rng.integers(1, 150, size=300)
    p = _problem(rng, lengths, K=3)
    args = (p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"], p["Linv"], p["const"],
            np.concatenate([[0], np.cumsum(lengths)]))
    old = numba.get_num_threads()
    out = []
    try:
        for n in (1, 2):
            numba.set_num_threads(n)
            out.append(_run_kernel(kernels_fused_ee.ee_em_statistics, args))
    finally:
        numba.set_num_threads(old)
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)


def test_reused_outputs_are_overwritten_everywhere():
    """EM hands the previous iteration's statistics back as ``out``: filled with NaN (and a
    failed flag) they give exactly the fresh result, failed sequences included."""
    p = _underflowing_problem()
    fresh = _fused(p)
    assert fresh.failed.any()
    stale = _fused(p)
    for name in ("log_likelihood", "stay_T", "term_T", "init_T", "first_gamma"):
        getattr(stale, name)[...] = np.nan
    stale.failed[...] = True
    again = ee_em_statistics(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"],
                             p["Linv"], p["const"], p["lengths"], out=stale)
    assert again.stay_T is stale.stay_T
    for name in ("log_likelihood", "stay_T", "term_T", "init_T", "first_gamma", "gram", "weight", "failed"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name), err_msg=name)


def test_bad_transition_inputs_are_clear_errors():
    from contacthmm.errors import ModelError

    p = _problem(np.random.default_rng(15), [3, 4], K=2)
    q = dict(p, PhiT=p["PhiT"][:, :-1])
    with pytest.raises(ModelError, match="n_transitions"):
        _fused(q)
    q = dict(p, theta_term=np.full_like(p["theta_term"], np.nan))
    with pytest.raises(ModelError, match="NaN"):
        _fused(q)
    q = dict(p, y=p["y"].copy())
    q["y"][2] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        _fused(q)


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("where", ["a_step_that_succeeds", "a_sequence_whose_densities_fail"])
def test_a_non_finite_design_column_is_an_error_whatever_theta(bad, where):
    """The kernel checks phi^T through the logits it computes (an infinite entry times a zero weight
    is NaN, so every bad entry shows); a sequence that fails for another reason first has its
    columns checked by the fallback."""
    from contacthmm.errors import ModelError

    p = _problem(np.random.default_rng(16), [5, 4, 6], K=2)
    theta = p["theta_term"].copy()
    theta[:, 1] = 0.0                          # the bad feature has weight 0 in the termination
    q = dict(p, PhiT=p["PhiT"].copy(), theta_term=theta)
    q["PhiT"][1, 5] = bad                      # a transition of the second sequence
    if where == "a_sequence_whose_densities_fail":
        q["y"] = q["y"].copy()
        q["y"][5:9] = 1e160                    # far from every mode: the scaled recursion fails
    with pytest.raises(ModelError, match="NaN or infinity in the transition features"):
        _fused(q)
    _fused(dict(q, PhiT=p["PhiT"]))            # the same problem with finite columns runs


# -- scoring on the same kernel ----------------------------------------------------------------
def _log_likelihood(p):
    from contacthmm.engine.em_stats import ee_log_likelihood

    return ee_log_likelihood(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"], p["A"],
                             p["Linv"], p["const"], p["lengths"])


@pytest.mark.parametrize("lengths", [[50], [1, 2, 50], [1, 1, 1], [7, 1, 12, 3, 40, 1, 2]])
def test_the_forward_pass_alone_gives_the_log_likelihoods(lengths):
    p = _problem(np.random.default_rng(len(lengths) + 40), lengths, K=3)
    ll = _log_likelihood(p)
    np.testing.assert_allclose(ll, _reference(p)["log_likelihood"], rtol=1e-12)
    # the same forward recursion as the statistics' pass, so the same bits
    np.testing.assert_array_equal(ll, _fused(p).log_likelihood)


def test_the_forward_pass_equals_enumeration_and_recomputes_underflows():
    p = _underflowing_problem()
    ll = _log_likelihood(p)
    assert np.all(np.isfinite(ll))
    np.testing.assert_allclose(ll, _reference(p)["log_likelihood"], rtol=1e-12)
    rng = np.random.default_rng(11)
    q = _problem(rng, [4, 1, 3], K=2, F1=3, Dy=1, R=2)
    log_lik = _numpy_log_lik(q["y"], q["X"], q["A"], q["Sigma"])
    z = (q["theta_term"] @ q["PhiT"]).T
    log_e, log_stay = -np.logaddexp(0, z), -np.logaddexp(0, -z)
    log_init = log_softmax((q["theta_init"] @ q["PhiT"]).T, axis=1)
    got = _log_likelihood(q)
    offsets = [0, 4, 5, 8]
    for s in range(3):
        t0, t1 = offsets[s], offsets[s + 1]
        r0, r1 = t0 - s, t1 - s - 1
        ll_s = _brute_ee(q["log_pi"][s], log_e[r0:r1], log_stay[r0:r1], log_init[r0:r1], log_lik[t0:t1])[0]
        np.testing.assert_allclose(got[s], ll_s, rtol=1e-12)


def test_the_forward_pass_refuses_what_the_statistics_refuse():
    from contacthmm.errors import ModelError

    p = _problem(np.random.default_rng(15), [3, 4], K=2)
    with pytest.raises(ModelError, match="n_transitions"):
        _log_likelihood(dict(p, PhiT=p["PhiT"][:, :-1]))
    q = dict(p, y=p["y"].copy())
    q["y"][2] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        _log_likelihood(q)
    q = dict(p, PhiT=p["PhiT"].copy())
    q["PhiT"][0, 1] = np.inf
    with pytest.raises(ModelError, match="NaN or infinity in the transition features"):
        _log_likelihood(q)


def test_a_starhmm_ee_scores_on_its_em_kernel():
    """SwitchingModel.log_likelihood of a STARHMM-EE runs the fused kernel's forward pass; the
    general path (entry-exit log terms, densities, the scaled forward pass) gives the same."""
    from contacthmm.engine import messages
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = push_dataset(0, masses=(0.1, 1.1), positions=(0.05, 0.25, 0.45))
    m = SwitchingModel("starhmm-ee", 3, features=FEATURES, random_state=0, max_iter=3, tol=0.0).fit(data)
    b = m.batch(data)
    initial, transitions, emission = m.parts_
    general = messages.log_likelihood(initial.log_initial(b), transitions.log_transitions(b),
                                      emission.log_likelihoods(b), b.lengths)
    np.testing.assert_allclose(m.log_likelihood(data), general, rtol=1e-12)
    np.testing.assert_allclose(m.log_likelihood_, general.sum(), rtol=1e-12)


# -- in EM ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_starhmm_ee_fit_equals_the_unfused_fit(seed, monkeypatch):
    """The same EM run with the fused E-step and with the unfused one (log_transitions +
    densities + smooth()).  Compared after 8 iterations: the regression matrices A_k are fixed
    by the ridge along directions the regressors [m, a, 1] of one push barely span (cond(Sxx)
    ~ 1e17), so A_k itself moves by ~1e-7 relative with the summation order of the Gram
    statistics; what the data determine -- the fitted means A_k x_t, the covariances, the
    transition weights and the objective -- are compared."""
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.parts.transitions_entry_exit import EntryExitTransitions as EEPart
    from contacthmm.sim import push_dataset

    data = push_dataset(seed)
    kw = dict(features=FEATURES, random_state=seed, max_iter=8, tol=0.0)
    fused = SwitchingModel("starhmm-ee", 3, **kw).fit(data)
    original = SwitchingModel._e_step

    def e_step(parts, batch, want_posterior=True, statistics_only=False, layout=None):
        return original(parts, batch, want_posterior, statistics_only and not isinstance(parts[1], EEPart), layout)

    monkeypatch.setattr(SwitchingModel, "_e_step", staticmethod(e_step))
    unfused = SwitchingModel("starhmm-ee", 3, **kw).fit(data)
    np.testing.assert_allclose(fused.history_, unfused.history_, rtol=1e-10)
    np.testing.assert_allclose(fused.log_likelihood_, unfused.log_likelihood_, rtol=1e-10)
    X = fused.design_.batch(data).regressors

    def close(a, b, name):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8 * np.abs(b).max(), err_msg=name)

    close(np.einsum("kir,tr->tki", fused.emission_.A_, X), np.einsum("kir,tr->tki", unfused.emission_.A_, X), "A x")
    close(fused.emission_.Sigma_, unfused.emission_.Sigma_, "Sigma")
    close(fused.transitions_.theta_term_, unfused.transitions_.theta_term_, "theta_term")
    close(fused.transitions_.theta_init_, unfused.transitions_.theta_init_, "theta_init")


@pytest.mark.parametrize("seed", [0, 3])
def test_em_with_the_fused_ee_e_step_is_monotone(seed):
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    m = SwitchingModel("starhmm-ee", 3, features=FEATURES, random_state=seed, init="kmeans", max_iter=30,
                       tol=0.0).fit(push_dataset(seed))
    h = np.asarray(m.history_)
    assert len(h) > 5
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[1:]))
