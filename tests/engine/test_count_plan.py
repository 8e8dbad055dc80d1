"""The E-step's bookkeeping of which transition matrix (and count slot) every sequence uses,
done without (n_transitions,) temporaries: checked against the direct definitions it replaces
(``array_equal(repeat(value, lengths - 1), idx)`` and ``np.add.at``), bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from contacthmm.engine.messages import _constant_per_sequence, _CountPlan, _ScaledRun, _slot_counts


def _case(rng, n_seq, n_slots):
    lengths = rng.integers(1, 6, size=n_seq)
    lengths[rng.random(n_seq) < 0.3] = 1          # sequences without a transition
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    tr_first = offsets[:-1] - np.arange(n_seq)
    has = lengths > 1
    value = np.where(has, rng.integers(n_slots, size=n_seq), 0)
    return lengths, tr_first, has, value, int(offsets[-1]) - n_seq


@pytest.mark.parametrize("seed", range(30))
def test_constant_per_sequence_is_the_repeat_definition(seed):
    rng = np.random.default_rng(seed)
    lengths, tr_first, has, value, n_tr = _case(rng, int(rng.integers(1, 8)), 3)
    idx = np.repeat(value, lengths - 1)
    if n_tr and seed % 2:                         # break one row in half of the cases
        idx[rng.integers(n_tr)] += int(rng.integers(1, 3))
    want = bool(np.array_equal(np.repeat(value, lengths - 1), idx))
    assert _constant_per_sequence(idx, value, tr_first, has, n_tr) is want
    assert _constant_per_sequence(idx[:-1], value, tr_first, has, n_tr) is False or n_tr == 0


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("n_slots", [1, 4])
def test_per_sequence_slot_counts_equal_add_at_bit_for_bit(seed, n_slots):
    rng = np.random.default_rng(seed)
    K = 3
    lengths, tr_first, has, value, n_tr = _case(rng, 50, n_slots)
    raw = rng.random((len(lengths), K, K)) * 10.0 ** rng.uniform(-8, 3, size=(len(lengths), 1, 1))
    plan = _CountPlan(np.repeat(value, lengths - 1), n_slots, True, value, has)
    got = _slot_counts(_ScaledRun(None, None, None, None, counts_raw=raw, plan=plan), K)
    want = np.zeros((n_slots, K, K))
    np.add.at(want, value[has], raw[has])
    assert got.shape == (n_slots, K, K)
    np.testing.assert_array_equal(got, want)
