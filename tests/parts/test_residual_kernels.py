"""The residual emission's kernels on the engine's Python threads (no OpenMP): the same bits on 1
and 2 threads and as the serial variants, and a fit above ``PARALLEL_MIN_ROWS`` that does not
depend on the number of threads."""

import warnings

import numpy as np

from contacthmm.models.switching import SwitchingModel
from contacthmm.parts import _residual_kernels as kern
from contacthmm.sim import push_dataset
from tests.engine.test_kernels_threaded import (
    assert_same_bits,
    numba_threads,
    recording_shares,
    run_on_1_and_2_threads,
)


def _inputs(T=3 * kern._CHUNK + 5, K=3, Dy=2, R=3, seed=0):
    rng = np.random.default_rng(seed)
    y, X = rng.normal(size=(T, Dy)), rng.normal(size=(T, R))
    A = rng.normal(size=(K, Dy, R))
    Linv = np.tril(rng.normal(size=(K, Dy, Dy))) + 3 * np.eye(Dy)
    const = rng.normal(size=K)
    W, Z = rng.random((T, K)), rng.normal(size=(T, R + Dy)) * 10.0 ** rng.integers(-3, 4, size=R + Dy)
    return (y, X, A, Linv, const), (W, Z)


def test_log_likelihoods_give_the_same_bits_on_1_and_2_threads_and_serially(monkeypatch):
    args, _ = _inputs()
    one, two = run_on_1_and_2_threads(monkeypatch, kern, lambda: kern.residual_log_likelihoods(*args))
    assert_same_bits(one, two)
    assert_same_bits(two, kern.residual_log_likelihoods_serial(*args))
    y, X, A, Linv, const = args
    t, k = len(y) - 1, 2                                       # the last row, of the last chunk
    r = Linv[k] @ (y[t] - A[k] @ X[t])
    np.testing.assert_allclose(two[t, k], const[k] - 0.5 * r @ r, rtol=1e-13)


def test_weighted_gram_gives_the_same_bits_on_1_and_2_threads_and_serially(monkeypatch):
    _, (W, Z) = _inputs()
    one, two = run_on_1_and_2_threads(monkeypatch, kern, lambda: kern.weighted_gram(W, Z))
    assert_same_bits(one, two)
    assert_same_bits(two, kern.weighted_gram_serial(W, Z))
    np.testing.assert_allclose(two, np.einsum("tk,ti,tj->kij", W, Z, Z), rtol=1e-12)


def _fit(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SwitchingModel("arhmm-massindep", 3, random_state=0, max_iter=5).fit(data)


def test_arhmm_fit_above_the_parallel_threshold_is_the_same_on_1_and_2_threads(monkeypatch):
    data = push_dataset(0, masses=np.linspace(0.1, 2.1, 10), positions=np.linspace(0.05, 0.45, 20), n_steps=120)
    fits = []
    for n in (1, 2):
        with numba_threads(n), recording_shares(monkeypatch, kern) as shares:
            fits.append(_fit(data))
        assert shares and set(shares) == {n}                    # the residual kernels were split
    a, b = (np.concatenate([np.ravel(v) for p in m.parts_ for v in vars(p).values() if isinstance(v, np.ndarray)])
            for m in fits)
    np.testing.assert_array_equal(a, b)
    assert fits[0].history_ == fits[1].history_
    assert np.all(np.diff(fits[0].history_) >= -1e-9 * np.abs(fits[0].history_[1:]))   # EM stays monotone
