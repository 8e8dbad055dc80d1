"""Streamed EM of the LfD paper's ``GaussianHMM`` over chunks of demonstrations, on the EM driver.

As for the switching models (:mod:`contacthmm.stream.fit`): a pre-pass reads every chunk once
(the sequence lengths, the values' check, the min-max scaler of ``normalize``); the
initialisation reads the sequences the in-memory rule picks
(:func:`~contacthmm.fitting.initialization.init_sequences`: all of them up to
:data:`~contacthmm.fitting.initialization.INIT_MAX_STEPS` samples) and runs the in-memory
k-means start on them; every E-step is one pass over the chunks
(:func:`contacthmm.stream.statistics.gaussian_hmm_statistics`), and the M-steps (eq. 11-14)
solve from the summed statistics.  ``fixed`` and ``warm_start`` are ``fit``'s
(:meth:`GaussianHMM._starting_values`); the covariance step about fixed means, which in memory
reads the per-step posteriors, solves from the same Gram sums:

    S_k = (sum_t gamma_t(k) o_t o_t^T - mu_k s_k^T - s_k mu_k^T) / n_k + mu_k mu_k^T,
    s_k = sum_t gamma_t(k) o_t,  n_k = sum_t gamma_t(k)

(in normalised units, where the data lie in [0, 1]: no cancellation to speak of).  On data that
fit in memory the result equals ``GaussianHMM.fit`` (same data, same seed) to rounding.

Where the chunks are read: here, or on Dask workers (``dask=``) for a source whose workers read
their chunks themselves (:class:`DemonstrationFiles`, or :class:`DemonstrationChunks` for chunks
already in Python); the pre-pass, the initialisation's sequences and every E-step then run there,
and the client adds the per-chunk results in the chunk order (the serial fit's numbers).
"""

from __future__ import annotations

import os

import numpy as np

from contacthmm.errors import DataError
from contacthmm.lfd.hmm import GaussianHMM, _GaussianEM
from contacthmm.parts.base import Batch
from contacthmm.stream.prepass import demonstration_arrays

__all__ = ["DemonstrationChunks", "DemonstrationFiles", "StreamedGaussianEM", "fit_stream_hmm"]


class DemonstrationChunks:
    """Chunks of demonstrations already in Python, as a source with descriptors (for ``dask=``:
    each chunk travels to the worker that processes it).

    Parameters
    ----------
    chunks : sequence of chunks
        Each chunk a sequence of (T_i, D) arrays, in the global order.
    """

    def __init__(self, chunks):
        self.chunks = [list(c) if not isinstance(c, np.ndarray) else [c] for c in chunks]
        if not self.chunks:
            raise DataError("the chunks hold no demonstrations")

    def descriptors(self) -> list:
        return list(range(len(self.chunks)))

    def read(self, descriptor) -> list:
        return self.chunks[int(descriptor)]

    def __iter__(self):
        return iter(self.chunks)

    def __len__(self) -> int:
        return len(self.chunks)


class DemonstrationFiles:
    """Demonstration files (CSV or ``.npz``, :func:`contacthmm.data.demo_format.read_demos`), one
    chunk per file: every demonstration as its joint [inputs, outputs] (T, I + O) array, what
    ``contacthmm lfd fit`` fits.  It pickles to its paths, so a Dask worker reads its file itself
    (from the same path: a file system the machines share).

    Parameters
    ----------
    paths : sequence of path-like
        The files, in the global order.
    """

    def __init__(self, paths):
        self.paths = [os.fspath(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
        if not self.paths:
            raise DataError("DemonstrationFiles needs at least one file")

    def descriptors(self) -> list:
        from contacthmm.stream.chunks import ChunkDescriptor

        return [ChunkDescriptor(index=i, paths=(p,)) for i, p in enumerate(self.paths)]

    def read(self, descriptor) -> list:
        from contacthmm.data.demo_format import read_demos

        return [np.hstack([d.inputs, d.outputs]) for d in read_demos(self.paths[descriptor.index])]

    def __iter__(self):
        for d in self.descriptors():
            yield self.read(d)

    def __len__(self) -> int:
        return len(self.paths)


class _DemoTable:
    """Pre-pass accumulator: the samples of every demonstration (global order), the demonstrations
    per chunk, and the min-max range; the values checked where the chunk is read."""

    def __init__(self):
        from contacthmm.stream.prepass import MinMaxRange

        self.lengths, self.range = [], MinMaxRange()

    @staticmethod
    def summary(chunk, index: int):
        from contacthmm.stream.prepass import MinMaxRange

        arrays = demonstration_arrays(chunk, index)
        return np.array([len(a) for a in arrays], dtype=np.int64), MinMaxRange.summary(arrays, index)

    def merge(self, summary, index: int) -> None:
        lengths, ranges = summary
        self.range.merge(ranges, index)
        self.lengths.append(lengths)

    def add(self, chunk, index: int) -> None:
        self.merge(self.summary(chunk, index), index)

    def result(self):
        """(lengths (S,), demonstrations per chunk, the MinMaxRange)."""
        if not self.lengths:
            raise DataError("the chunks hold no demonstrations")
        return (np.concatenate(self.lengths), np.array([len(n) for n in self.lengths], dtype=np.int64), self.range)


def chunk_arrays(chunk, positions) -> list:
    """The demonstrations of a chunk at ``positions`` (indices inside the chunk), as float arrays."""
    arrays = [chunk] if isinstance(chunk, np.ndarray) else list(chunk)
    return [np.asarray(arrays[int(i)], dtype=float) for i in positions]


class StreamedGaussianEM(_GaussianEM):
    """A GaussianHMM's streamed configuration of the EM driver: the in-memory configuration's
    M-steps, priors, objective constant and words, with a streamed E-step and initialisation.

    Parameters
    ----------
    model : GaussianHMM
    chunks : SerialMap or DaskMap
        Where the chunks are read (:mod:`contacthmm.stream.executor`).
    lengths : int array (S,)
        Samples of every sequence, in the global order (the pre-pass).
    scaler : MinMaxScaler
    n_dims : int
    fixed : frozenset
        The parameters EM holds.
    start_z : dict
        The values EM starts from (:meth:`GaussianHMM._normalised_start`).
    chunk_sizes : int array (n_chunks,)
        Demonstrations per chunk (the pre-pass).
    """

    def __init__(self, model: GaussianHMM, chunks, lengths: np.ndarray, scaler, n_dims: int,
                 fixed: frozenset = frozenset(), start_z: dict | None = None, chunk_sizes: np.ndarray | None = None):
        super().__init__(model, Batch(lengths=lengths), scaler, fixed, start_z=start_z)
        self.chunks, self.n_dims, self.chunk_sizes = chunks, int(n_dims), chunk_sizes
        self.is_fused = True   # every streamed E-step is the fused kernel's, chunk by chunk

    def init_batch(self, rng: np.random.Generator) -> Batch:
        from contacthmm.fitting.initialization import init_sequences

        chosen = init_sequences(self.batch.lengths, rng)
        offsets = np.concatenate([[0], np.cumsum(self.chunk_sizes)])
        cut = np.searchsorted(chosen, offsets) if chosen is not None else None
        positions = {}
        for c, n in enumerate(self.chunk_sizes):
            p = np.arange(n) if chosen is None else chosen[cut[c]:cut[c + 1]] - offsets[c]
            if len(p):
                positions[c] = p
        arrays = [a for part in self.chunks(chunk_arrays, each=positions) for a in part]
        lengths = np.array([len(a) for a in arrays], dtype=np.int64)
        return Batch(lengths=lengths, obs=self.scaler.transform(np.concatenate(arrays)))

    def prepare(self, starts) -> None:
        """Nothing: every E-step reads the chunks and lays them out anew."""

    def e_step(self, parts):
        from contacthmm.stream.statistics import gaussian_hmm_statistics

        return gaussian_hmm_statistics(parts, self.scaler, self.chunks)

    def m_steps(self, free: frozenset):
        steps = super().m_steps(free)
        if "covariances" in free and "means" not in free:
            # eq. 13 about the fixed means from the Gram sums (module docstring), not from gamma
            steps = [(label, _covariances_about_means if label == "emission" else step) for label, step in steps]
        return steps


def _covariances_about_means(parts, statistics) -> None:
    emission = parts[2]
    G, nk = statistics.gram, statistics.weight
    S = np.zeros_like(emission.covariances_)
    for k in range(emission.n_modes):
        if nk[k] > 0:
            mu, s = emission.means_[k], G[k, 0, 1:]
            Sk = (G[k, 1:, 1:] - np.outer(mu, s) - np.outer(s, mu)) / nk[k] + np.outer(mu, mu)
            S[k] = 0.5 * (Sk + Sk.T)
    emission._set_covariances(S, nk)


def fit_stream_hmm(model: GaussianHMM, chunks, *, dask=None, numba_threads: int = 1) -> GaussianHMM:
    """Fit ``model`` (a :class:`~contacthmm.lfd.hmm.GaussianHMM`) by Baum-Welch over chunks of
    demonstrations, holding one chunk at a time.

    Parameters
    ----------
    model : GaussianHMM
        Its hyper-parameters as for ``fit`` (restarts, ``max_iter``, ``tol``, ``random_state``,
        ``normalize``, ``covariance_type``, ``fixed``, ``warm_start``, ...).
    chunks : re-iterable of chunks, DemonstrationChunks or DemonstrationFiles
        Each chunk a sequence of (T_i, D) arrays (joint [S, A] observations, original units), in
        the global order; every ``for chunk in chunks`` must read them anew in that order.
    dask : str or distributed.Client, optional
        Process the chunks on Dask workers (:func:`contacthmm.stream.executor.chunk_map`:
        ``"local:N"``, a scheduler address, or a client); ``chunks`` must then have
        ``descriptors()`` and ``read()`` (:class:`DemonstrationFiles`, whose workers read their
        files themselves, or :class:`DemonstrationChunks`).  The result equals the serial fit's.
    numba_threads : int
        numba threads of each LocalCluster worker.

    Returns
    -------
    model
        Fitted, with the attributes ``fit`` sets; equal (to rounding) to ``model.fit`` on the
        concatenated demonstrations with the same seed.
    """
    from contacthmm.fitting.driver import fit_em
    from contacthmm.lfd.hmm import PARAMETERS
    from contacthmm.lfd.normalization import MinMaxScaler
    from contacthmm.stream.executor import chunk_map
    from contacthmm.stream.prepass import prepass

    model._check_params()
    fixed = model._fixed_set()
    chunk_fn = chunk_map(chunks, dask, numba_threads=numba_threads)
    try:
        (lengths, sizes, rng), = prepass(chunks, _DemoTable(), chunks=chunk_fn)
        K, D = int(model.n_states), int(rng.lo.shape[0])
        if int(lengths.sum()) < K:
            raise DataError(f"{int(lengths.sum())} samples cannot initialise {K} states: use fewer states or more "
                            "data")
        start = model._starting_values(fixed, D)
        scaler = rng.result() if model.normalize else MinMaxScaler.identity(D)
        if model.normalize and model.covariance_type == "spherical":
            # as in memory: one range for every dimension
            scaler = MinMaxScaler(scaler.data_min_, np.full(D, scaler.scale_.max()))
        start_z = model._normalised_start(start, scaler)
        problem = StreamedGaussianEM(model, chunk_fn, lengths, scaler, D, fixed, start_z, sizes)
        result = fit_em(problem, model, fixed, n_runs=1 if len(start_z) == len(PARAMETERS) else None)
        return model._record_fit(problem, result, scaler, D, int(np.sum(lengths)))
    finally:
        chunk_fn.close()
