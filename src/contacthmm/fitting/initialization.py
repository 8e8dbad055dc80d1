"""Initial mode assignments for EM (Kroemer & Peters 2017, Section III-D).

Every method returns one label per model step (concatenated over sequences); the model's parts
then compute their initial parameters from these hard assignments.

* ``"kmeans"``: k-means on the standardised state changes s_t+1 - s_t.
* ``"random"``: labels drawn uniformly at random.
* ``"spectral"``: spectral clustering with a squared-exponential affinity (see
  :func:`spectral_labels`).
"""

from __future__ import annotations

import numpy as np

from contacthmm.errors import ModelError
from contacthmm.parts.base import Batch

from contacthmm.names import INIT_METHODS

#: k-means on fewer samples than this runs on one OpenMP thread: there scikit-learn's threads
#: cost more than they gain (on 2 shared cores, 6,250 samples took 60 ms on two threads and 7 ms
#: on one).  The same threshold as the engine's parallel kernels
#: (``engine.kernels_scaled.PARALLEL_MIN_STEPS``).
KMEANS_SINGLE_THREAD_MAX_SAMPLES = 20_000


def _standardized_changes(batch: Batch) -> np.ndarray:
    y = np.asarray(batch.targets if batch.targets is not None else batch.obs, float)
    sd = y.std(axis=0)
    return (y - y.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def kmeans_labels(batch: Batch, n_modes: int, rng: np.random.Generator) -> np.ndarray:
    """k-means (scikit-learn) on the standardised state changes; (T_total,) labels."""
    from sklearn.cluster import KMeans

    import contextlib

    from contacthmm.engine.threads import single_thread_blas

    Z = _standardized_changes(batch)
    km = KMeans(n_clusters=n_modes, n_init=4, random_state=int(rng.integers(2**31 - 1)))
    small = len(Z) < KMEANS_SINGLE_THREAD_MAX_SAMPLES
    with single_thread_blas(None) if small else contextlib.nullcontext():
        return km.fit_predict(Z).astype(np.int64)


def random_labels(batch: Batch, n_modes: int, rng: np.random.Generator) -> np.ndarray:
    """Labels drawn uniformly at random; (T_total,)."""
    return rng.integers(n_modes, size=int(np.sum(batch.lengths))).astype(np.int64)


def initial_labels(batch: Batch, n_modes: int, method: str, rng: np.random.Generator) -> np.ndarray:
    """Initial mode of every step by ``method`` (one of ``INIT_METHODS``)."""
    n = int(np.sum(batch.lengths))
    if n < n_modes:
        raise ModelError(f"{n} samples cannot initialise {n_modes} modes: use fewer modes or more data")
    if method == "kmeans":
        return kmeans_labels(batch, n_modes, rng)
    if method == "random":
        return random_labels(batch, n_modes, rng)
    if method == "spectral":
        return spectral_labels(batch, n_modes, rng)
    raise ModelError(f"unknown initialisation {method!r}; choose among {', '.join(INIT_METHODS)}")


def spectral_labels(batch: Batch, n_modes: int, rng: np.random.Generator) -> np.ndarray:
    """Spectral clustering of the state changes (``contacthmm.fitting.spectral_init``)."""
    from contacthmm.fitting.spectral_init import spectral_labels as _spectral

    return _spectral(batch, n_modes, rng)
