"""engine.claim hands every unit of work to exactly one thread."""

import numpy as np
from numba import njit

from contacthmm.engine.claim import claim, new_counter
from contacthmm.engine.threads import run_shares


@njit(nogil=True)
def _take_all(counter, n_units, owner, who):
    taken = 0
    while True:
        c = claim(counter)
        if c >= n_units:
            break
        owner[c] += who + 1          # each unit written once: a second claim would add again
        for _ in range(200):         # some work, so that the threads interleave
            taken += 1
    return taken


def test_every_unit_is_claimed_once_by_one_of_the_threads():
    n_units = 20_000
    owner = np.zeros(n_units, dtype=np.int64)
    counter = new_counter()
    run_shares(lambda share: _take_all(counter, n_units, owner, share), 2)
    assert set(np.unique(owner)) <= {1, 2}          # claimed once, by thread 0 or 1
    assert counter[0] == n_units + 2                 # each thread's last claim found nothing


def test_claims_count_up_from_zero_on_one_thread():
    counter = new_counter()
    owner = np.zeros(5, dtype=np.int64)
    _take_all(counter, 5, owner, 0)
    assert owner.tolist() == [1, 1, 1, 1, 1] and counter[0] == 6
