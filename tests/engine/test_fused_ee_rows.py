"""STARHMM-EE's fused kernel generated from an emission's rows (``kernels_fused_ee``'s template).

The Student-t's rows (their block form) against the unfused path; the Student-t residual
(fixed and fitted nu) in STARHMM-EE fits on the generated entry-exit kernel as on the general
log-space path (``messages.smooth`` over the entry-exit form, the part's M-step on the
posterior); a user's row (a Laplace residual with its own statistics row, defined in the tests:
the template's per-step instance) runs on it with the statistics of the unfused path and of
brute-force enumeration; a sequence whose scaled recursion underflows is recomputed in log
space by the same rows; the threads do not change a bit.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from contacthmm.engine import EntryExitTransitions, dispatch, em_stats, kernels_fused_ee, messages, smooth
from contacthmm.engine.em_stats import EEStatistics, row_ee_em_statistics, row_ee_log_likelihood
from contacthmm.parts.base import Batch
from contacthmm.parts.emission_student_t import StudentTResidualEmission
from contacthmm.parts.rows_entry_exit import entry_exit_log_terms
from tests.engine.test_fused_rows import LaplaceWithStatistics, _student_t, _student_t_reference
from tests.engine.test_kernels_fused_ee import _brute_ee, _problem, _underflowing_problem

FEATURES = "box-hand, desired-hand, mass"


# -- the engine: the generated kernel against the unfused path and enumeration ------------------
def _unfused(p, log_lik, statistics):
    """Log terms, ``smooth`` and the M-steps' weights from the posterior, as the general path
    builds them; ``statistics(gamma)`` the emission's statistics."""
    log_e, log_stay, log_init = entry_exit_log_terms(p["PhiT"], p["theta_term"], p["theta_init"])
    post = smooth(p["log_pi"], EntryExitTransitions(log_e=log_e, log_init=log_init, log_stay=log_stay), log_lik,
                  p["lengths"])
    offsets = np.concatenate([[0], np.cumsum(p["lengths"])])
    last = np.zeros(offsets[-1], dtype=bool)
    last[offsets[1:] - 1] = True
    return dict(log_likelihood=post.log_likelihood, stay_T=np.maximum(post.gamma[~last] - post.q_term, 0.0).T,
                term_T=post.q_term.T, init_T=np.vstack([post.q_init, post.first_gamma]).T,
                first_gamma=post.first_gamma, gram=statistics(post.gamma), weight=post.gamma.sum(0)), post.gamma


def _assert_close(stats, ref, rtol=1e-10):
    for name, value in ref.items():
        got = getattr(stats, name)
        assert got.shape == value.shape, name
        np.testing.assert_allclose(got, value, rtol=rtol, atol=rtol * np.abs(value).max(initial=0.0), err_msg=name)


def _run(p, row):
    return row_ee_em_statistics(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], row, p["y"], p["X"],
                                p["lengths"])


@pytest.mark.parametrize("fit_dof", [True, False])
def test_the_student_t_rows_on_the_ee_kernel_equal_the_unfused_path(fit_dof):
    """The Student-t's block rows (its per-step rows run the template's other instance, as the
    Laplace's below; each instance compiles for seconds)."""
    rng = np.random.default_rng(3)
    p = _problem(rng, [7, 1, 30, 2], K=2, Dy=2, R=3)
    em = _student_t(rng, 2, 2, 3)
    em.fit_dof = fit_dof
    log_lik, scale = _student_t_reference(em, p["y"], p["X"])
    Z = np.hstack([p["X"], p["y"]])
    ref, gamma = _unfused(p, log_lik, lambda g: np.einsum("tk,ti,tj->kij", g * scale, Z, Z))
    row = em.row_parameters()
    assert all(name in row for name in kernels_fused_ee.BLOCK_ROW_ENTRIES)
    stats = _run(p, row)
    assert not stats.failed.any()
    _assert_close(stats, ref)
    if fit_dof:   # the nu step reads the per-step posteriors
        np.testing.assert_allclose(stats.gamma, gamma, rtol=1e-10, atol=1e-14)
    else:
        assert stats.gamma is None
    scored = row_ee_log_likelihood(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], row, p["y"], p["X"],
                                   p["lengths"])
    np.testing.assert_allclose(scored, ref["log_likelihood"], rtol=1e-12)


def test_a_users_statistics_row_runs_on_the_ee_kernel_as_enumeration_says():
    rng = np.random.default_rng(4)
    lengths = [4, 1, 3]
    p = _problem(rng, lengths, K=2, F1=3, Dy=2, R=2)
    part = LaplaceWithStatistics(rng.normal(size=(2, 2, 2)), rng.uniform(0.5, 2.0, size=(2, 2)))
    log_lik = part.log_likelihoods(Batch(lengths=np.asarray(lengths), targets=p["y"], regressors=p["X"]))
    stats = _run(p, part.row_parameters())
    log_e, log_stay, log_init = entry_exit_log_terms(p["PhiT"], p["theta_term"], p["theta_init"])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    gamma = np.zeros_like(log_lik)
    for s in range(len(lengths)):
        t0, t1 = offsets[s], offsets[s + 1]
        r0, r1 = t0 - s, t1 - s - 1
        ll, g, stay, term, init = _brute_ee(p["log_pi"][s], log_e[r0:r1], log_stay[r0:r1], log_init[r0:r1],
                                            log_lik[t0:t1])
        gamma[t0:t1] = g
        np.testing.assert_allclose(stats.log_likelihood[s], ll, rtol=1e-12)
        np.testing.assert_allclose(stats.stay_T[:, r0:r1], stay.T, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(stats.term_T[:, r0:r1], term.T, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(stats.init_T[:, r0:r1], init.T, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(stats.first_gamma[s], g[0], rtol=1e-10)
    np.testing.assert_allclose(stats.gram, part.statistics(p["y"], p["X"], gamma), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(stats.weight, gamma.sum(0), rtol=1e-10)
    assert stats.gamma is None


def test_an_underflowing_sequence_is_recomputed_in_log_space_by_the_rows():
    """The Gaussian kernel's underflowing problem with its modes as Student-t's of nu = 1e6 (scale
    0.1 for mode 0, whose density is ~e^-2100 where sequence 1 cannot leave it): the scaled
    recursion underflows; the log-space recursion with the same rows gives its statistics and
    posteriors."""
    p = _underflowing_problem()
    em = StudentTResidualEmission(2, 1, 1, dof=1e6)
    em.A_ = np.zeros((2, 1, 1))
    em.Sigma_ = np.array([[[1e-2]], [[1.0]]])
    log_lik, scale = _student_t_reference(em, p["y"], p["X"])
    Z = np.hstack([p["X"], p["y"]])
    ref, gamma = _unfused(p, log_lik, lambda g: np.einsum("tk,ti,tj->kij", g * scale, Z, Z))
    stats = _run(p, em.row_parameters())
    assert stats.failed.tolist() == [False, True, False]
    _assert_close(stats, ref)
    np.testing.assert_allclose(stats.gamma, gamma, rtol=1e-10, atol=1e-14)


def test_the_generated_ee_kernel_gives_the_same_bits_on_one_and_more_threads():
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 60, size=100)
    p = _problem(rng, lengths, K=3, Dy=2, R=3)
    row = _student_t(rng, 3, 2, 3, nu=(3.0, 7.5, 20.0)).row_parameters()
    args, offsets = em_stats._ee_arguments(p["log_pi"], p["PhiT"], p["theta_term"], p["theta_init"], p["y"], p["X"],
                                           row, lengths)
    runs = []
    for threads in (False, True):
        outputs = kernels_fused_ee.new_outputs(len(lengths), offsets[-1] - len(lengths), 3)
        gamma = np.empty((offsets[-1], 3))
        sums = kernels_fused_ee.row_ee_em_statistics(row, threads, *args, *outputs, gamma=gamma)
        runs.append((*outputs, gamma, *sums))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


# -- the models: which kernel runs, and the same fits as the general path -------------------------
@pytest.fixture(scope="module")
def data():
    from tests.models._synthetic import dataset

    return dataset([0.5, 1.0, 1.5], 3, seed=11, n_steps=25)


def _fit(data, emission, general: bool, monkeypatch, max_iter=3):
    from contacthmm import SwitchingModel

    if general:   # no emission row is complete enough for a fused kernel: the general path
        monkeypatch.setattr(dispatch, "FUSED_ROW_ENTRIES", dispatch.FUSED_ROW_ENTRIES | {"no-such-entry"})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = SwitchingModel("starhmm-ee", 3, features=FEATURES, emission=emission, max_iter=max_iter, tol=0.0,
                               random_state=0).fit(data)
            return m, m.score(data)
    finally:
        if general:
            monkeypatch.undo()


@pytest.mark.parametrize("emission", [StudentTResidualEmission(fit_dof=False, dof=5.0), StudentTResidualEmission(),
                                      StudentTResidualEmission(tied_dof=False)])
@pytest.mark.parametrize("max_iter", [1, 3])
def test_the_student_t_starhmm_ee_fits_on_the_ee_kernel_as_on_the_general_path(data, emission, max_iter, monkeypatch):
    calls = []
    real = kernels_fused_ee.row_ee_em_statistics
    monkeypatch.setattr(kernels_fused_ee, "row_ee_em_statistics", lambda *a, **k: calls.append(k) or real(*a, **k))
    fused, fused_score = _fit(data, emission, False, monkeypatch, max_iter)
    em_calls = [k for k in calls if k.get("statistics", True)]
    assert len(em_calls) >= fused.n_iter_ and len(calls) > len(em_calls)   # EM and the scoring
    monkeypatch.setattr(kernels_fused_ee, "row_ee_em_statistics", real)
    general, general_score = _fit(data, emission, True, monkeypatch, max_iter)
    np.testing.assert_allclose(fused.history_, general.history_, rtol=1e-10)
    np.testing.assert_allclose(fused.log_likelihood_, general.log_likelihood_, rtol=1e-10)
    np.testing.assert_allclose(fused_score, general_score, rtol=1e-10)
    for attr in ("Sigma_", "dof_"):
        a, b = getattr(fused.emission_, attr), getattr(general.emission_, attr)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max(), err_msg=attr)
    # the regressions, by what they predict: the regressors are nearly collinear here (the
    # actions nearly constant), so single coefficients carry rounding amplified ~1e4 times
    X = fused.batch(data).regressors
    a, b = (np.einsum("kir,tr->tki", m.emission_.A_, X) for m in (fused, general))
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max(), err_msg="A_ x")
    for attr in ("theta_term_", "theta_init_"):
        b = getattr(general.transitions_, attr)
        np.testing.assert_allclose(getattr(fused.transitions_, attr), b, rtol=1e-10, atol=1e-10 * np.abs(b).max(),
                                   err_msg=attr)


def test_a_users_row_part_gets_the_ee_kernel_in_a_starhmm_ee(data):
    """A fitted STARHMM-EE's initial and transition parts with a Laplace residual of the test's:
    the engine picks the fused entry-exit kernel from the rows alone, and its statistics are those
    of the general path's posterior."""
    from contacthmm import SwitchingModel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = SwitchingModel("starhmm-ee", 2, features=FEATURES, max_iter=2).fit(data)
    batch = m.batch(data)
    rng = np.random.default_rng(6)
    Dy, R = batch.targets.shape[1], batch.regressors.shape[1]
    part = LaplaceWithStatistics(rng.normal(size=(2, Dy, R)) * 0.1, rng.uniform(0.5, 2.0, size=(2, Dy)))
    parts = (m.initial_, m.transitions_, part)
    assert dispatch.fused_kind(parts, batch) == "entry-exit"
    stats = dispatch.e_step(parts, batch, "statistics")
    assert isinstance(stats, EEStatistics)
    post = dispatch.e_step(parts, batch, "posterior")
    assert isinstance(post, messages.Posterior)
    np.testing.assert_allclose(stats.log_likelihood, post.log_likelihood, rtol=1e-10)
    np.testing.assert_allclose(dispatch.e_step(parts, batch, "log_likelihood"), post.log_likelihood, rtol=1e-10)
    np.testing.assert_allclose(stats.gram, part.statistics(batch.targets, batch.regressors, post.gamma), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(stats.weight, post.gamma.sum(0), rtol=1e-10)
