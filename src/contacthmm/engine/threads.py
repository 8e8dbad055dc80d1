"""Native thread pools during fitting: BLAS on one thread next to numba's threads."""

from __future__ import annotations

_THREADPOOLS = None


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
