"""The lane kernel generated from an emission's lane rows (``kernels_lanes.LANES_TEMPLATE``).

The Student-t residual's lane rows and a Laplace residual's defined here, against the general
log-space path (``messages.smooth`` on the part's own log-likelihoods, then the part's
statistics from the posteriors) to 1e-10, on ragged batches whose blocks hold padding; with the
degrees of freedom fitted (the per-step posteriors kept) and fixed; through the log-space
recomputation of a failing lane; and the engine's choice of the lanes by the row's entries.
"""

from __future__ import annotations

import numpy as np
import pytest

from contacthmm.engine import LaneLayout, dispatch, em_stats, generated, kernels_lanes, smooth
from contacthmm.engine.em_stats import row_em_statistics
from contacthmm.engine.messages import DenseTransitions
from contacthmm.parts.base import Batch
from tests.engine.test_fused_rows import LaplaceWithStatistics, _student_t, _student_t_reference
from tests.engine.test_messages_bruteforce import _random_log_stochastic

LENGTHS = [6, 1, 11, 3, 9, 2, 8, 8, 5, 13, 4]        # 2 blocks of 8 lanes, ragged: padding in both


def laplace_lane_log_density(z, R, c0, m, A, log_norm, inv_scale, k, r, wv, out):
    """out[x] = log_norm_k - sum_i |y_xi - (A_k x_x)_i| / b_ki for m flat steps from column c0."""
    Dy = A.shape[1]
    for x in range(m):
        out[x] = log_norm[k]
    for i in range(Dy):
        for x in range(m):
            wv[x] = z[R + i, c0 + x]
        for j in range(R):
            a = A[k, i, j]
            for x in range(m):
                wv[x] -= a * z[j, c0 + x]
        for x in range(m):
            out[x] -= abs(wv[x]) * inv_scale[k, i]


def laplace_lane_abs_statistics(modes, z, R, base, nw, A, log_norm, inv_scale, gamma, work, r, wv, sums, G):
    """G[k, d, d] += sum_x gamma[k, x] |y_xd - (A_k x_x)_d| over the flat steps of a block."""
    Dy = A.shape[1]
    for k in range(len(modes)):
        for d in range(Dy):
            acc = 0.0
            for x in range(nw):
                m = 0.0
                for j in range(R):
                    m += A[k, d, j] * z[j, base + x]
                acc += gamma[k, x] * abs(z[R + d, base + x] - m)
            G[k, d, d] += acc


class LaplaceWithLanes(LaplaceWithStatistics):
    def row_parameters(self):
        return dict(super().row_parameters(), lane_log_density=laplace_lane_log_density,
                    lane_statistics=laplace_lane_abs_statistics)


def _batch(seed, lengths=LENGTHS, K=3, Dy=2, R=3, per_sequence=False):
    rng = np.random.default_rng(seed)
    lengths = np.asarray(lengths, dtype=np.int64)
    T = int(lengths.sum())
    X = np.hstack([rng.normal(size=(T, R - 1)), np.ones((T, 1))])
    y = rng.standard_t(3.0, size=(T, Dy))
    log_pi = _random_log_stochastic(rng, (len(lengths), K))
    if per_sequence:                     # one matrix per mass setting
        trans = DenseTransitions.per_sequence(_random_log_stochastic(rng, (3, K, K)), np.arange(len(lengths)) % 3,
                                              lengths)
    else:
        trans = DenseTransitions.stationary(_random_log_stochastic(rng, (K, K)), lengths)
    return rng, Batch(lengths=lengths, targets=y, regressors=X), log_pi, trans


@pytest.fixture
def lane_calls(monkeypatch):
    calls = []
    real = kernels_lanes.row_lanes_em_statistics
    monkeypatch.setattr(kernels_lanes, "row_lanes_em_statistics", lambda *a, **k: calls.append(1) or real(*a, **k))
    return calls


def _on_the_lanes(part, batch, log_pi, trans, lane_calls):
    layout = LaneLayout.build(batch.targets, batch.regressors, batch.lengths, force=True)
    assert layout.serves(part.n_modes)
    stats = row_em_statistics(log_pi, trans, part.row_parameters(), batch.targets, batch.regressors, batch.lengths,
                              layout=layout)
    assert lane_calls == [1]
    return stats


def _assert_general(stats, post, gram, rtol=1e-10):
    """The lane kernel's statistics against the general path's posterior ``post`` and the
    statistics ``gram`` summed from it."""
    offsets = np.concatenate([[0], np.cumsum(post.lengths)])[:-1]
    np.testing.assert_allclose(stats.log_likelihood, post.log_likelihood, rtol=rtol)
    np.testing.assert_allclose(stats.first_gamma, post.gamma[offsets], rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(stats.counts, post.counts, rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(stats.weight, post.gamma.sum(0), rtol=rtol)
    np.testing.assert_allclose(stats.gram, gram, rtol=rtol, atol=rtol * np.abs(gram).max())


@pytest.mark.parametrize("per_sequence", [False, True])
@pytest.mark.parametrize("fit_dof", [True, False])
def test_the_student_t_on_the_lanes_equals_the_general_path(fit_dof, per_sequence, lane_calls):
    rng, batch, log_pi, trans = _batch(1 + per_sequence, per_sequence=per_sequence)
    em = _student_t(rng, 3, 2, 3, nu=(3.0, 7.5, 40.0))
    em.fit_dof = fit_dof
    stats = _on_the_lanes(em, batch, log_pi, trans, lane_calls)
    # the general path: the part's own log-likelihoods (checked against scipy's density), smooth,
    # and the scale-weighted Gram sums from the posteriors
    log_lik = em.log_likelihoods(batch)
    np.testing.assert_allclose(log_lik, _student_t_reference(em, batch.targets, batch.regressors)[0], rtol=1e-12)
    post = smooth(log_pi, trans, log_lik, batch.lengths)
    Z = np.hstack([batch.regressors, batch.targets])
    _assert_general(stats, post, np.einsum("tk,ti,tj->kij", post.gamma * em.expected_scales(batch), Z, Z))
    if fit_dof:                          # the posteriors the degrees of freedom are fitted from
        np.testing.assert_allclose(stats.gamma, post.gamma, rtol=1e-10, atol=1e-14)
    else:
        assert stats.gamma is None


def test_the_student_t_m_step_from_the_lanes_equals_the_general_m_step(lane_calls):
    """The part's M-step (A, Sigma and the tied nu) from the lane statistics and from the posterior."""
    rng, batch, log_pi, trans = _batch(3)
    em = _student_t(rng, 3, 2, 3, nu=(6.0, 6.0, 6.0))
    general = _student_t(np.random.default_rng(0), 3, 2, 3)
    for attr in ("A_", "Sigma_", "dof_"):
        setattr(general, attr, getattr(em, attr).copy())
    stats = _on_the_lanes(em, batch, log_pi, trans, lane_calls)
    general.m_step(batch, smooth(log_pi, trans, general.log_likelihoods(batch), batch.lengths))
    em.m_step(batch, stats)
    for attr in ("A_", "Sigma_", "dof_"):
        b = getattr(general, attr)
        np.testing.assert_allclose(getattr(em, attr), b, rtol=1e-10, atol=1e-10 * np.abs(b).max(), err_msg=attr)
    assert em.dof_[0] != 6.0                   # nu was fitted


def test_a_failing_student_t_lane_is_recomputed_in_log_space(lane_calls):
    """Sequence 0 can only be in mode 0, whose density (nu = 1e6: nearly Gaussian tails) is
    ~1e-900 there: its lane fails and is recomputed in log space, posteriors included."""
    W = kernels_lanes.LANES
    n_seq, T = W + 1, 6
    lengths = np.full(n_seq, T)
    rng = np.random.default_rng(0)
    y = rng.normal(size=(n_seq * T, 1))
    y[:T] = 6.5                                # mode 0: -0.5 * 6.5^2 / 1e-2 ~ -2100 nats per step
    batch = Batch(lengths=lengths, targets=y, regressors=np.ones((n_seq * T, 1)))
    em = _student_t(rng, 2, 1, 1, nu=(1e6, 1e6))
    em.A_ = np.zeros((2, 1, 1))
    em.Sigma_ = np.array([[[1e-2]], [[1.0]]])
    with np.errstate(divide="ignore"):
        log_pi = np.log(np.array([[1.0, 0.0]] + [[0.5, 0.5]] * (n_seq - 1)))
        trans = DenseTransitions.stationary(np.log([[1.0, 0.0], [0.3, 0.7]]), lengths)
    layout = LaneLayout.build(y, batch.regressors, lengths, force=True)
    raw = kernels_lanes.row_lanes_em_statistics(em.row_parameters(), False, log_pi, np.exp(trans.log_A),
                                                np.zeros(n_seq, dtype=np.int64), 1, layout.lane_sequence,
                                                layout.block_offsets, layout.z, layout.lane_length)
    assert raw[5].tolist() == [True] + [False] * (n_seq - 1)
    lane_calls.clear()
    stats = _on_the_lanes(em, batch, log_pi, trans, lane_calls)
    post = smooth(log_pi, trans, em.log_likelihoods(batch), lengths)
    Z = np.hstack([batch.regressors, y])
    _assert_general(stats, post, np.einsum("tk,ti,tj->kij", post.gamma * em.expected_scales(batch), Z, Z))
    np.testing.assert_allclose(stats.gamma, post.gamma, rtol=1e-10, atol=1e-14)


def test_a_users_lane_rows_run_on_the_lane_kernel_as_on_the_general_path(lane_calls):
    rng, batch, log_pi, trans = _batch(4, per_sequence=True)
    part = LaplaceWithLanes(rng.normal(size=(3, 2, 3)), rng.uniform(0.5, 2.0, size=(3, 2)))
    stats = _on_the_lanes(part, batch, log_pi, trans, lane_calls)
    post = smooth(log_pi, trans, part.log_likelihoods(batch), batch.lengths)
    _assert_general(stats, post, part.statistics(batch.targets, batch.regressors, post.gamma))
    # the kernel is a module of the template around the user's lane rows, the rows called in it
    source = generated.module_source((laplace_lane_log_density, laplace_lane_abs_statistics), 3,
                                     kernels_lanes.LANES_TEMPLATE)
    assert "def laplace_lane_log_density" in source and "def lanes_share" in source
    assert "laplace_lane_log_density(z, R, b0, m, p0, p1, p2, k, r, wv, Lk)" in source
    assert "laplace_lane_abs_statistics(modes, z, R, base, nw, p0, p1, p2, gamma, E, r, wv, step[0], gram[c])" in source


def test_the_engine_chooses_the_lanes_by_the_rows_entries():
    """A layout for any emission that declares its lane rows (a user's Laplace residual, whatever
    its row's name), none for one that does not (the same part without them)."""
    from contacthmm import SwitchingModel
    from tests.models._synthetic import dataset

    data = dataset([0.5, 1.0, 1.5], 3, seed=11, n_steps=25)
    m = SwitchingModel("arhmm-massindep", 2, max_iter=1, tol=0.0).fit(data)
    batch = m.batch(data)
    R, Dy = batch.regressors.shape[1], batch.targets.shape[1]
    rng = np.random.default_rng(5)
    lanes = LaplaceWithLanes(rng.normal(size=(2, Dy, R)), np.ones((2, Dy)))
    scalar = LaplaceWithStatistics(lanes.A_, lanes.scale_)
    assert dispatch.lane_layout(m.parts_, batch) is not None                 # the residual Gaussian
    layout = dispatch.lane_layout((*m.parts_[:2], lanes), batch)
    assert layout is not None and layout.serves(2)
    assert dispatch.lane_layout((*m.parts_[:2], scalar), batch) is None
    assert em_stats.LANE_ROW_ENTRIES <= set(lanes.row_parameters()) and lanes.row_parameters()["row"] != "student-t"


def test_a_lane_layout_of_other_sequences_is_refused():
    """A layout must hold the batch's own sequences and its regressors / targets split."""
    from contacthmm.errors import ModelError

    rng, batch, log_pi, trans = _batch(21)
    em = _student_t(rng, 3, 2, 3, nu=(3.0, 7.5, 40.0))
    args = (log_pi, trans, em.row_parameters(), batch.targets, batch.regressors, batch.lengths)
    shorter = LaneLayout.build(batch.targets[:-1], batch.regressors[:-1],
                               np.r_[batch.lengths[:-1], batch.lengths[-1] - 1], force=True)
    # the same columns split as 2 regressors and 3 targets instead of 3 and 2
    resplit = LaneLayout.build(np.hstack([batch.regressors[:, 2:], batch.targets]), batch.regressors[:, :2],
                               batch.lengths, force=True)
    for layout in (shorter, resplit):
        with pytest.raises(ModelError, match="other sequences than those given to row_em_statistics"):
            row_em_statistics(*args, layout=layout)
