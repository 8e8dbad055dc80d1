"""Threads of the engine: the compiled kernels' shares on Python threads, and BLAS on one thread
next to them.

The lane kernel, the STARHMM-EE kernel and the scaled E-steps are each one compiled function
that releases the GIL (``nogil``) and computes one share of the work; :func:`run_shares` runs
the shares at the same time.  One compiled kernel then serves any number of threads, where a
numba ``prange`` twin is a second compiled copy of the whole kernel (several seconds of the
first run's compile time each), and idle workers sleep instead of spinning.  Every share writes
its own rows and chunk sums, added in a fixed order afterwards, so the results do not depend on
the number of threads.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

_THREADPOOLS = None
_POOL: ThreadPoolExecutor | None = None
_POOL_PID: int | None = None


def _pool() -> ThreadPoolExecutor:
    """The process's worker threads, made on first use (and anew in a forked child, whose copy of
    the pool has no threads)."""
    global _POOL, _POOL_PID
    if _POOL is None or _POOL_PID != os.getpid():
        import numba

        _POOL = ThreadPoolExecutor(max_workers=max(1, numba.config.NUMBA_NUM_THREADS - 1),
                                   thread_name_prefix="contacthmm-kernel")
        _POOL_PID = os.getpid()
    return _POOL


def n_threads(n_items: int) -> int:
    """How many shares ``n_items`` units of work get: ``numba.get_num_threads()`` (which
    ``NUMBA_NUM_THREADS`` and ``numba.set_num_threads`` set), at most ``n_items``, at least 1."""
    import numba

    return max(1, min(numba.get_num_threads(), int(n_items)))


def run_shares(task, n_shares: int) -> None:
    """Run ``task(0)``, ..., ``task(n_shares - 1)`` at the same time, ``task(0)`` on the calling
    thread; return when all are done.  An exception of any share is raised after the others
    have finished (none is left writing into the outputs)."""
    if n_shares <= 1:
        task(0)
        return
    futures = [_pool().submit(task, s) for s in range(1, n_shares)]
    try:
        task(0)
    finally:
        for f in futures:
            f.result()


def split_over_threads(task, n_items: int, parallel: bool = True) -> None:
    """Run ``task(lo, hi)`` on contiguous ranges that split ``range(n_items)`` into
    :func:`n_threads` parts, one per thread (:func:`run_shares`); with ``parallel=False`` (a
    batch too small to pay for a thread hand-off) as one range on the calling thread."""
    if not parallel:
        task(0, n_items)
        return
    n = n_threads(n_items)
    bounds = [i * n_items // n for i in range(n + 1)]
    run_shares(lambda s: task(bounds[s], bounds[s + 1]), n)


def single_thread_blas(user_api: str | None = "blas"):
    """A context in which BLAS (``user_api="blas"``) or every native thread pool
    (``user_api=None``: BLAS and OpenMP) runs on one thread.

    For the small products of the M-steps and of the spectral initialisation, extra threads gain
    nothing, and on a 2-core machine they lose a lot: right after the engine's parallel numba
    kernels, or next to another busy process, multi-threaded OpenBLAS waits for its sibling
    threads; each iteration of the former L-BFGS M-step became ~100x slower and a 1,500 x 1,500 matrix-vector product
    ~10x slower than on one thread.
    """
    global _THREADPOOLS
    if _THREADPOOLS is None:
        from threadpoolctl import ThreadpoolController

        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api=user_api)
