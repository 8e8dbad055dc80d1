"""The engine's log-space and fused EM kernels on the engine's Python threads (no OpenMP): the same
bits on 1 and 2 threads and as the serial path, with the batch really split in two; and no
contacthmm module defines a ``prange`` kernel any more."""

import ast
import contextlib
import pathlib

import numba
import numpy as np
import pytest

import contacthmm
from contacthmm.engine import kernels, kernels_fused, threads
from contacthmm.engine.kernels_scaled import PARALLEL_MIN_STEPS
from tests.engine.test_fused_statistics import _emission
from tests.engine.test_messages_bruteforce import _random_log_stochastic

#: Modules (relative to the package) allowed a ``prange`` / ``parallel=True`` kernel: none (the
#: STARHMM Newton passes, the last ones, run on the engine's threads too).
ALLOWED_PARALLEL: set = set()


def _needs_two_threads():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba was started with a single thread")


@contextlib.contextmanager
def numba_threads(n):
    """``numba.set_num_threads(n)`` for the block (restored afterwards)."""
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(n)
        yield
    finally:
        numba.set_num_threads(old)


@contextlib.contextmanager
def recording_shares(monkeypatch, module):
    """Record, for every threaded ``split_over_threads`` call of ``module``, how many shares it ran."""
    shares = []
    original = module.split_over_threads

    def recording(task, n_items, parallel=True):
        if parallel:
            shares.append(threads.n_threads(n_items))
        return original(task, n_items, parallel)

    monkeypatch.setattr(module, "split_over_threads", recording)
    yield shares
    monkeypatch.setattr(module, "split_over_threads", original)


def run_on_1_and_2_threads(monkeypatch, module, fn):
    """``fn()`` with 1 and with 2 numba threads; asserts that the second run was split in two
    shares by ``module`` and returns both results."""
    _needs_two_threads()
    results = []
    for n in (1, 2):
        with numba_threads(n), recording_shares(monkeypatch, module) as shares:
            results.append(fn())
        assert shares and set(shares) == {n}, f"{module.__name__} ran {shares} shares on {n} threads"
    return results


def assert_same_bits(a, b):
    a = a if isinstance(a, tuple) else (a,)
    b = b if isinstance(b, tuple) else (b,)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def _problem(seed=0, K=3, n_seq=250):
    """A batch (above ``PARALLEL_MIN_STEPS`` by default) with per-step dense and entry-exit
    transitions; sequences of 1 and 2 steps first and on either side of the 2-thread split."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 200, size=n_seq)
    lengths[[0, 1, n_seq // 2 - 1, n_seq // 2]] = [1, 2, 1, 2]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    T, n_tr = int(offsets[-1]), int(offsets[-1]) - n_seq
    log_e = np.log(rng.random((n_tr, K)) * 0.3)
    return dict(lengths=lengths, offsets=offsets, log_pi=_random_log_stochastic(rng, (n_seq, K)),
                log_A=_random_log_stochastic(rng, (4, K, K)), a_idx=rng.integers(4, size=n_tr).astype(np.int64),
                log_lik=rng.normal(size=(T, K)) * 3.0, log_e=log_e, log_stay=np.log1p(-np.exp(log_e)),
                log_init=_random_log_stochastic(rng, (n_tr, K)))


def _all_log_space(p, offsets=None, rows=None, trows=None, seqs=None):
    """Every log-space kernel's outputs, on the whole batch or on the sub-batch given by the
    step rows / transition rows / sequences."""
    off = p["offsets"] if offsets is None else offsets
    pick = (lambda a, r: a if r is None else a[r])
    log_pi, log_lik = pick(p["log_pi"], seqs), pick(p["log_lik"], rows)
    a_idx, log_e, log_stay, log_init = (pick(p[k], trows) for k in ("a_idx", "log_e", "log_stay", "log_init"))
    la, lc = kernels.dense_forward(log_pi, p["log_A"], a_idx, log_lik, off)
    lb = kernels.dense_backward(p["log_A"], a_idx, log_lik, lc, off)
    path, best = kernels.dense_viterbi(log_pi, p["log_A"], a_idx, log_lik, off)
    ea, ec = kernels.ee_forward(log_pi, log_e, log_stay, log_init, log_lik, off)
    eb = kernels.ee_backward(log_e, log_stay, log_init, log_lik, ec, off)
    qt, qi = kernels.ee_termination_stats(log_e, log_stay, log_init, log_lik, ea, eb, ec, off)
    return la, lc, lb, path, best, ea, ec, eb, qt, qi


def test_log_space_kernels_give_the_same_bits_on_1_and_2_threads(monkeypatch):
    p = _problem()
    assert p["offsets"][-1] >= PARALLEL_MIN_STEPS
    one, two = run_on_1_and_2_threads(monkeypatch, kernels, lambda: _all_log_space(p))
    assert_same_bits(one, two)
    assert np.all(np.isfinite(one[1])) and np.all(one[3] >= 0)


def test_log_space_kernels_on_a_split_batch_equal_each_sequence_alone(monkeypatch):
    """Whatever range a sequence falls in, its rows are those of the sequence run on its own
    (below ``PARALLEL_MIN_STEPS``: the serial path)."""
    _needs_two_threads()
    p = _problem(seed=1)
    assert p["offsets"][-1] >= PARALLEL_MIN_STEPS
    with numba_threads(2):
        whole = _all_log_space(p)
    off = p["offsets"]
    n_seq = len(off) - 1
    for s in [0, 1, 2, n_seq // 2 - 2, n_seq // 2 - 1, n_seq // 2, n_seq // 2 + 1, n_seq - 1]:
        rows = np.arange(off[s], off[s + 1])
        trows = np.arange(off[s] - s, off[s + 1] - s - 1)
        alone = _all_log_space(p, np.array([0, len(rows)], dtype=np.int64), rows, trows, [s])
        per_row = (rows, rows, rows, rows, [s], rows, rows, rows, trows, trows)
        for w, a, r in zip(whole, alone, per_row):
            np.testing.assert_array_equal(w[r], a)


def test_small_batches_run_on_the_calling_thread(monkeypatch):
    p = _problem(n_seq=20)
    assert p["offsets"][-1] < PARALLEL_MIN_STEPS
    with numba_threads(numba.config.NUMBA_NUM_THREADS), recording_shares(monkeypatch, kernels) as shares:
        _all_log_space(p)
    assert shares == []


def _fused_args(seed=4, n_seq=300):
    rng = np.random.default_rng(seed)
    K, Dy, R = 3, 2, 3
    lengths = rng.integers(1, 60, size=n_seq)
    T = int(lengths.sum())
    A, _, Linv, const = _emission(rng, K, Dy, R)
    return (_random_log_stochastic(rng, (n_seq, K)), np.exp(_random_log_stochastic(rng, (2, K, K))),
            rng.integers(2, size=n_seq), rng.normal(size=(T, Dy)), rng.normal(size=(T, R)), A, Linv, const,
            np.concatenate([[0], np.cumsum(lengths)]))


def test_fused_statistics_give_the_same_bits_on_1_and_2_threads_and_serially(monkeypatch):
    args = _fused_args()
    n_chunks = -(-len(args[0]) // kernels_fused.SEQUENCES_PER_CHUNK)
    assert n_chunks >= 3                                       # the two shares sum several chunks each
    one, two = run_on_1_and_2_threads(monkeypatch, kernels_fused, lambda: kernels_fused.fused_em_statistics(*args))
    assert_same_bits(one, two)
    assert_same_bits(two, kernels_fused.fused_em_statistics_serial(*args))
    log_lik, *_, weight, failed = two
    assert not failed.any() and np.all(np.isfinite(log_lik))
    np.testing.assert_allclose(weight.sum(), len(args[3]), rtol=1e-12)   # every step's posterior sums to 1


def _decorator_is_parallel(dec) -> bool:
    return isinstance(dec, ast.Call) and any(
        kw.arg == "parallel" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False)
        for kw in dec.keywords)


def parallel_kernels(source: str) -> list[str]:
    """Names of the functions of ``source`` decorated with ``...(parallel=<not False>)`` or
    calling ``prange``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            uses_prange = any(isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", None))
                              == "prange" for n in ast.walk(node))
            if uses_prange or any(_decorator_is_parallel(d) for d in node.decorator_list):
                found.append(node.name)
    return found


def test_the_scan_finds_a_prange_kernel():
    source = ("from numba import njit, prange\nimport numba\n"
              "@njit(cache=True, parallel=True)\ndef a(x):\n    return x\n"
              "@numba.njit(parallel=True)\ndef b(x):\n    return x\n"
              "@njit(cache=True, nogil=True)\ndef c(x):\n    for i in numba.prange(3):\n        pass\n"
              "@njit(cache=True, parallel=False)\ndef d(x):\n    return x\n")
    assert parallel_kernels(source) == ["a", "b", "c"]


def test_no_contacthmm_module_starts_openmp_threads():
    root = pathlib.Path(contacthmm.__file__).parent
    offenders = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        names = parallel_kernels(path.read_text())
        if names and rel not in ALLOWED_PARALLEL:
            offenders[rel] = names
    assert offenders == {}, "prange / parallel=True kernels (use engine.threads.split_over_threads): " \
        f"{offenders}"
