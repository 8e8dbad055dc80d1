"""The Dask map's bound on tasks in flight, against a stand-in client that records what is out:
results in the chunk order, never more than ``max_in_flight`` submitted and not yet used, and the
tasks still out cancelled when the caller stops early."""

import pytest

from contacthmm.stream.executor import DaskMap

pytest.importorskip("distributed")


class _Source:
    def __init__(self, n):
        self.n = n

    def descriptors(self):
        return list(range(self.n))

    def read(self, descriptor):
        return descriptor


class _Future:
    def __init__(self, client, value):
        self.client, self.value, self.released = client, value, False

    def result(self):
        return self.value

    def done(self):
        return False

    def release(self):
        self.released = True
        self.client.out.discard(self)


class _Client:
    """Runs a task at submission; ``out`` holds the futures submitted and not yet released."""

    def __init__(self, n_workers=2):
        self.out, self.most, self.cancelled, self.n_workers = set(), 0, [], n_workers

    def submit(self, fn, *args, **kw):
        fut = _Future(self, fn(*args))
        self.out.add(fut)
        self.most = max(self.most, len(self.out))
        return fut

    def cancel(self, futures, force=False):
        self.cancelled.extend(futures)

    def scheduler_info(self):
        return {"workers": {f"w{i}": {} for i in range(self.n_workers)}}


def _square(chunk):
    return chunk * chunk


@pytest.mark.parametrize("bound, most", [(None, 7), (1, 1), (3, 3), (10, 7)])
def test_at_most_max_in_flight_tasks_are_out_and_results_come_in_order(bound, most):
    client = _Client()
    got = list(DaskMap(_Source(7), client, max_in_flight=bound)(_square))
    assert got == [i * i for i in range(7)]
    assert client.most == most
    assert not client.out


def test_stopping_early_cancels_the_tasks_still_out():
    client = _Client()
    results = DaskMap(_Source(9), client, max_in_flight=3)(_square)
    assert [next(results), next(results)] == [0, 1]
    results.close()
    # chunk 1's result was in the caller's hands, chunks 2 and 3 were still out (chunk 3 submitted
    # once chunk 0 was used); 4.. never went
    assert sorted(f.value for f in client.cancelled) == [4, 9]


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_bound_is_refused(bad):
    with pytest.raises((ValueError, TypeError), match="max_in_flight"):
        DaskMap(_Source(2), _Client(), max_in_flight=bad)
