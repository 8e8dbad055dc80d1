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
from contacthmm.names import INIT_METHODS
from contacthmm.parts.base import Batch



#: Most samples k-means is fitted on.  Above it, the centres are fitted on a random subset
#: of this size (drawn from ``rng``) and every sample gets its nearest centre: scikit-learn's
#: KMeans holds a standardised copy of its input and, in k-means++, (2 + log K) distance rows
#: per sample, several times the data for a large fit, while a few hundred thousand samples
#: already place K centres to well within their spread.  At or below it the fit is the same
#: as on all samples.
KMEANS_MAX_SAMPLES = 250_000

#: Rows per block when labelling all samples with the subset's centres (a few MB of scratch).
LABEL_BLOCK_ROWS = 65_536

#: Most model steps the initialisation reads.  A larger data set is initialised from a seeded
#: subsample of whole sequences (:func:`init_sequences`), by the same rule in memory and in a
#: streamed fit (``contacthmm.stream.fit``), so both start from the same parameters; at or
#: below it every sequence is read and no number is drawn (the paper's data sets and the
#: tests' are far below it).  Two million steps of a few columns are ~100 MB, a chunk's size.
INIT_MAX_STEPS = 2_000_000


def init_sequences(lengths, rng: np.random.Generator, max_steps: int = INIT_MAX_STEPS) -> np.ndarray | None:
    """The sequences the initialisation reads: None (all of them) when their steps total at most
    ``max_steps``; else the first sequences of a random permutation (drawn from ``rng``) whose
    steps total at most ``max_steps`` (at least one), in their original order.

    Parameters
    ----------
    lengths : int array (S,)
        Model steps of every sequence, in the data set's order.
    rng : numpy Generator
        Drawn from only when a subsample is taken (one permutation of S).
    max_steps : int

    Returns
    -------
    int array (S',) sorted, or None
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if int(lengths.sum()) <= max_steps:
        return None
    order = rng.permutation(len(lengths))
    keep = order[np.cumsum(lengths[order]) <= max_steps]
    return np.sort(keep if keep.size else order[:1])


def batch_subset(batch: Batch, sequences: np.ndarray | None) -> Batch:
    """The sequences ``sequences`` (sorted indices; None: all) of ``batch`` as a batch of their own."""
    if sequences is None:
        return batch
    lengths = np.asarray(batch.lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    rows = np.concatenate([np.arange(starts[i], starts[i] + lengths[i]) for i in sequences])

    def take(a):
        return None if a is None else a[rows]

    return Batch(lengths=lengths[sequences], targets=take(batch.targets), regressors=take(batch.regressors),
                 features=take(batch.features), mass=None if batch.mass is None else batch.mass[sequences],
                 obs=take(batch.obs), ids=[batch.ids[i] for i in sequences] if batch.ids else [])


def _changes(batch: Batch) -> np.ndarray:
    return np.asarray(batch.targets if batch.targets is not None else batch.obs, float)


def _standardized_changes(batch: Batch) -> np.ndarray:
    y = _changes(batch)
    sd = y.std(axis=0)
    return (y - y.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def kmeans_labels(batch: Batch, n_modes: int, rng: np.random.Generator,
                  max_samples: int = KMEANS_MAX_SAMPLES) -> np.ndarray:
    """k-means (scikit-learn) on the standardised state changes; (T_total,) labels.

    With more than ``max_samples`` samples the centres are fitted on a random subset of that
    size and every sample is labelled with its nearest centre (:data:`KMEANS_MAX_SAMPLES`).

    k-means runs on one OpenMP thread, whatever the machine: the labels then do not depend on
    its number of cores, and on 2 cores it was faster at every size we tried (a whole
    ARHMM-MassIndep fit of 120k steps 180 ms against 278 on two threads; a 1e6-row STARHMM-EE
    fit 3.7 s against 4.8), also because scikit-learn's OpenMP threads keep spinning after
    k-means and slow the first EM iterations' engine threads.
    """
    from sklearn.cluster import KMeans

    from contacthmm.engine.threads import single_thread_blas

    y = _changes(batch)
    if y.ndim == 2 and len(y) > max_samples:
        sub = np.sort(rng.choice(len(y), size=int(max_samples), replace=False))
        ys = y[sub]
        mean, sd = ys.mean(axis=0), ys.std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        km = KMeans(n_clusters=n_modes, n_init=4, random_state=int(rng.integers(2**31 - 1)))
        with single_thread_blas(None):
            km.fit((ys - mean) / sd)
        return _nearest_centre(y, mean, sd, km.cluster_centers_)
    Z = _standardized_changes(batch)
    km = KMeans(n_clusters=n_modes, n_init=4, random_state=int(rng.integers(2**31 - 1)))
    with single_thread_blas(None):
        return km.fit_predict(Z).astype(np.int64)


def _nearest_centre(y: np.ndarray, mean: np.ndarray, sd: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Label of the nearest centre of every row of (y - mean) / sd, in blocks (no copy of y)."""
    labels = np.empty(len(y), dtype=np.int64)
    for s in range(0, len(y), LABEL_BLOCK_ROWS):
        z = (y[s:s + LABEL_BLOCK_ROWS] - mean) / sd
        d2 = np.sum((z[:, None, :] - centres[None, :, :]) ** 2, axis=2)
        labels[s:s + LABEL_BLOCK_ROWS] = np.argmin(d2, axis=1)
    return labels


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
