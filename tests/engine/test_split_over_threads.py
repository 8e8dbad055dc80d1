"""The threads of the nogil kernels: the ranges cover every item once, and the chunk sums are
added in chunk order whatever thread made them."""

import threading

import numba
import numpy as np
import pytest

from contacthmm.engine.kernels_fused import reduce_chunks
from contacthmm.engine.threads import split_over_threads


@pytest.mark.parametrize("n_items", [0, 1, 2, 3, 7, 64])
@pytest.mark.parametrize("n_threads", [1, 2])
def test_ranges_are_contiguous_disjoint_and_cover_every_item(n_items, n_threads):
    if n_threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("numba has fewer threads")
    seen = []
    lock = threading.Lock()

    def task(lo, hi):
        with lock:
            seen.append((lo, hi, threading.get_ident()))

    old = numba.get_num_threads()
    try:
        numba.set_num_threads(n_threads)
        split_over_threads(task, n_items)
    finally:
        numba.set_num_threads(old)
    ranges = sorted((lo, hi) for lo, hi, _ in seen)
    assert len(ranges) == max(1, min(n_threads, n_items))
    assert [lo for lo, _ in ranges] == [0] + [hi for _, hi in ranges[:-1]]   # contiguous, no overlap
    assert ranges[-1][1] == n_items
    assert len({ident for *_, ident in seen}) == len(ranges)                 # one thread per range


def test_a_failing_range_raises_after_every_range_has_finished():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs 2 numba threads")
    done = []

    def task(lo, hi):
        if lo == 0:
            raise ValueError("first range")
        done.append((lo, hi))

    old = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        with pytest.raises(ValueError, match="first range"):
            split_over_threads(task, 4)
    finally:
        numba.set_num_threads(old)
    assert done == [(2, 4)]


def test_chunk_sums_are_added_in_chunk_order_and_symmetrised():
    rng = np.random.default_rng(0)
    n_chunks, K, P = 5, 3, 4
    gram = np.zeros((n_chunks, K, P, P))
    low = np.tril_indices(P)
    magnitude = 10.0 ** rng.integers(-8, 8, size=len(low[0]))      # so that the order changes bits
    gram[:, :, low[0], low[1]] = rng.normal(size=(n_chunks, K, len(low[0]))) * magnitude
    weight = rng.random((n_chunks, K))
    G, w = reduce_chunks(gram, weight)
    expect = np.zeros((K, P, P))
    expect_w = np.zeros(K)
    for c in range(n_chunks):                      # (0 + g_0) + g_1 + ...: the order, bit for bit
        expect += gram[c]
        expect_w += weight[c]
    expect = np.tril(expect) + np.swapaxes(np.tril(expect, -1), 1, 2)
    np.testing.assert_array_equal(G, expect)
    np.testing.assert_array_equal(w, expect_w)
    assert not np.array_equal(G, np.tril(G))       # the upper triangle was filled in


def test_not_parallel_is_one_range_on_the_calling_thread():
    import threading

    calls = []
    split_over_threads(lambda lo, hi: calls.append((lo, hi, threading.get_ident())), 7, parallel=False)
    assert calls == [(0, 7, threading.get_ident())]
