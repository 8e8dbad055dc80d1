"""``LaneLayout.build_gaussian`` (a plain Gaussian's data laid out, checked and normalised in one
compiled pass) against ``LaneLayout.build``; ``sequence_data``; ``em_statistics`` from the
layout alone (no y, X), the failed-lane fallback included."""

import numpy as np
import pytest

from contacthmm.engine import DenseTransitions, LaneLayout, kernels_lanes
from contacthmm.engine.em_stats import em_statistics
from contacthmm.errors import ModelError

from tests.engine.test_kernels_lanes import RAGGED, _problem

W = kernels_lanes.LANES
FIELDS = ("log_likelihood", "first_gamma", "counts", "gram", "weight")


def _obs(seed, lengths, D=3):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(int(np.sum(lengths)), D)) * 3.0 + 1.0


def _same_layout(a, b):
    for name in ("lengths", "lane_sequence", "block_offsets", "z", "lane_length"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.n_regressors == b.n_regressors == 1


@pytest.mark.parametrize("case", list(RAGGED))
@pytest.mark.parametrize("affine", [False, True])
def test_build_gaussian_equals_build_with_a_column_of_ones(case, affine):
    lengths = RAGGED[case]
    obs = _obs(len(case), lengths)
    shift, scale = (obs.min(axis=0), np.ptp(obs, axis=0)) if affine else (None, None)
    z = (obs - shift) / scale if affine else obs
    want = LaneLayout.build(z, np.ones((len(obs), 1)), lengths, force=True)
    _same_layout(LaneLayout.build_gaussian(obs, lengths, shift, scale, force=True), want)
    # the padding rule is the same as build's
    assert LaneLayout.build_gaussian(obs, lengths, shift, scale).uses_lanes == \
        LaneLayout.build(z, np.ones((len(obs), 1)), lengths).uses_lanes


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, 1e6 + 1, -2e6])
@pytest.mark.parametrize("row", [0, 7, -1])
def test_build_gaussian_refuses_a_bad_value_anywhere(value, row):
    lengths = [5, 9, 3, 12, 1, 4, 8, 2, 6]
    obs = _obs(1, lengths)
    obs[row, 1] = value
    assert LaneLayout.build_gaussian(obs, lengths, max_abs=1e6, force=True) is None
    obs[row, 1] = -1e6                     # at the bound: accepted
    assert LaneLayout.build_gaussian(obs, lengths, max_abs=1e6, force=True).uses_lanes


def test_build_gaussian_without_lanes_holds_and_reads_nothing():
    obs = _obs(2, [4, 6])
    obs[0, 0] = np.nan                     # not read: the layout holds no copy
    lay = LaneLayout.build_gaussian(obs, [4, 6], force=False)
    assert not lay.uses_lanes and not lay.serves(3) and lay.z is None
    with pytest.raises(ModelError, match="rows"):
        LaneLayout.build_gaussian(obs, [4, 5])
    with pytest.raises(ModelError, match="shift and scale"):
        LaneLayout.build_gaussian(obs, [4, 6], shift=np.zeros(2))


def test_sequence_data_reads_back_the_rows_of_any_sequences():
    lengths = np.array(RAGGED["mixed 1..50"])
    args, _ = _problem(3, lengths)
    y, X = args[2], args[3]
    lay = LaneLayout.build(y, X, lengths, force=True)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for seqs in ([0], [36, 2, 17], list(range(len(lengths)))[::-1]):
        rows = np.concatenate([np.arange(offsets[s], offsets[s + 1]) for s in seqs])
        got_y, got_X = lay.sequence_data(np.array(seqs))
        np.testing.assert_array_equal(got_y, y[rows])
        np.testing.assert_array_equal(got_X, X[rows])


@pytest.mark.parametrize("case", ["W", "W+1", "mixed 1..50", "one long, many short"])
def test_em_statistics_from_the_layout_alone_are_the_same_bits(case):
    args, _ = _problem(10 + len(case), RAGGED[case], R=1)
    log_pi, trans, y, X, A, Linv, const, lengths = args
    X = np.ones_like(X)                    # a plain Gaussian's regressor
    lay = LaneLayout.build_gaussian(y, lengths, force=True)
    want = em_statistics(log_pi, trans, y, X, A, Linv, const, lengths, layout=lay)
    got = em_statistics(log_pi, trans, None, None, A, Linv, const, lengths, layout=lay)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)


def test_a_failing_lane_is_recomputed_from_the_layout_alone():
    """The problem of test_kernels_lanes' failing-lane test: sequence 0 fails on the lanes and is
    recomputed in log space from its rows read back from the layout (the same bits as from y, X)."""
    K, T = 2, 6
    A = np.zeros((K, 1, 1))
    Sigma = np.array([[[1e-2]], [[1.0]]])
    Linv = 1.0 / np.sqrt(Sigma)
    const = -np.log(np.sqrt(Sigma[:, 0, 0])) - 0.5 * np.log(2 * np.pi)
    n_seq = W + 1
    lengths = [T] * n_seq
    y = np.random.default_rng(0).normal(size=(n_seq * T, 1))
    y[:T] = 6.5
    with np.errstate(divide="ignore"):
        log_pi = np.log(np.array([[1.0, 0.0]] + [[0.5, 0.5]] * (n_seq - 1)))
        log_A = np.log([[1.0, 0.0], [0.3, 0.7]])
    trans = DenseTransitions.stationary(log_A, lengths)
    lay = LaneLayout.build_gaussian(y, lengths, force=True)
    failed = kernels_lanes.lanes_em_statistics_serial(
        (0, 0), log_pi, np.exp(log_A)[None], np.zeros(n_seq, dtype=np.int64), A, Linv, const, lay.lane_sequence,
        lay.block_offsets, lay.z, lay.lane_length)[-1]
    assert failed[0] and not failed[1:].any()
    want = em_statistics(log_pi, trans, y, np.ones((len(y), 1)), A, Linv, const, lengths, layout=lay)
    got = em_statistics(log_pi, trans, None, None, A, Linv, const, lengths, layout=lay)
    assert np.all(np.isfinite(got.gram))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)


def test_em_statistics_without_data_needs_a_layout_that_holds_them():
    args, _ = _problem(5, [4, 6, 3], R=1)
    log_pi, trans, y, X, A, Linv, const, lengths = args
    with pytest.raises(ModelError, match="needs y and X"):
        em_statistics(log_pi, trans, None, None, A, Linv, const, lengths)
    with pytest.raises(ModelError, match="needs y and X"):
        em_statistics(log_pi, trans, None, None, A, Linv, const, lengths,
                      layout=LaneLayout.build_gaussian(y, lengths, force=False))
    other = LaneLayout.build_gaussian(y[:10], [4, 6], force=True)
    with pytest.raises(ModelError, match="other sequences"):
        em_statistics(log_pi, trans, None, None, A, Linv, const, lengths, layout=other)
    wide = LaneLayout.build_gaussian(np.hstack([y, y]), lengths, force=True)
    with pytest.raises(ModelError, match="other sequences"):
        em_statistics(log_pi, trans, None, None, A, Linv, const, lengths, layout=wide)
    # data given beside a layout: they must have the layout's (and the parameters') columns
    own = LaneLayout.build_gaussian(y, lengths, force=True)
    with pytest.raises(ModelError, match="other sequences"):
        em_statistics(log_pi, trans, np.hstack([y, y]), X, A, Linv, const, lengths, layout=own)


@pytest.mark.parametrize("affine", [False, True])
def test_build_gaussian_reads_separate_arrays_where_they_are(affine):
    lengths = RAGGED["one long, many short"]
    obs = _obs(7, lengths)
    pieces = np.split(obs, np.cumsum(lengths)[:-1])
    separate = [p.copy() for p in pieces]
    separate[3] = np.asfortranarray(separate[3])           # not C-contiguous: copied, still equal
    shift, scale = (obs.min(axis=0), np.ptp(obs, axis=0)) if affine else (None, None)
    want = LaneLayout.build_gaussian(obs, lengths, shift, scale, force=True)
    _same_layout(LaneLayout.build_gaussian(separate, lengths, shift, scale, force=True), want)
    separate[-1][-1, 2] = np.nan
    assert LaneLayout.build_gaussian(separate, lengths, shift, scale, force=True) is None
    with pytest.raises(ModelError, match="arrays"):
        LaneLayout.build_gaussian(separate[:-1], lengths)
