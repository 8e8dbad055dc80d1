"""Streamed EM of the LfD paper's ``GaussianHMM`` over chunks of demonstrations, on the EM driver.

As for the switching models (:mod:`contacthmm.stream.fit`): a pre-pass reads every chunk once
(the sequence lengths, the values' check, the min-max scaler of ``normalize``); the
initialisation reads the sequences the in-memory rule picks
(:func:`~contacthmm.fitting.initialization.init_sequences`: all of them up to
:data:`~contacthmm.fitting.initialization.INIT_MAX_STEPS` samples) and runs the in-memory
k-means start on them; every E-step is one pass over the chunks
(:func:`contacthmm.stream.statistics.gaussian_hmm_statistics`), and the M-steps (eq. 11-14)
solve from the summed statistics.  On data that fit in memory the result equals
``GaussianHMM.fit`` (same data, same seed) to rounding.

Not streamed: ``fixed`` and ``warm_start`` (fit in memory for them).
"""

from __future__ import annotations

import numpy as np

from contacthmm.errors import DataError, ModelError
from contacthmm.lfd.hmm import GaussianHMM, _GaussianEM
from contacthmm.parts.base import Batch

__all__ = ["StreamedGaussianEM", "fit_stream_hmm"]


def _arrays(chunk, index: int) -> list:
    arrays = [chunk] if isinstance(chunk, np.ndarray) else list(chunk)
    out = []
    for a in arrays:
        a = np.asarray(a, dtype=float)
        if a.ndim != 2 or a.shape[0] < 1:
            raise DataError(f"chunk {index}: a demonstration must be a (T, D) array of samples, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise DataError(f"chunk {index}: a demonstration holds NaN or inf values; clean or drop them")
        out.append(a)
    return out


class StreamedGaussianEM(_GaussianEM):
    """A GaussianHMM's streamed configuration of the EM driver: the in-memory configuration's
    M-steps, priors, objective constant and words, with a streamed E-step and initialisation.

    Parameters
    ----------
    model : GaussianHMM
    chunks : re-iterable of chunks, each a sequence of (T_i, D) arrays
    lengths : int array (S,)
        Samples of every sequence, in the global order (the pre-pass).
    scaler : MinMaxScaler
    n_dims : int
    """

    def __init__(self, model: GaussianHMM, chunks, lengths: np.ndarray, scaler, n_dims: int):
        super().__init__(model, Batch(lengths=lengths), scaler)
        self.chunks, self.n_dims = chunks, int(n_dims)

    def init_batch(self, rng: np.random.Generator) -> Batch:
        from contacthmm.fitting.initialization import init_sequences

        chosen = init_sequences(self.batch.lengths, rng)
        arrays, offset = [], 0
        for chunk in self.chunks:
            seqs = list(chunk) if not isinstance(chunk, np.ndarray) else [chunk]
            if chosen is None:
                arrays.extend(seqs)
            else:
                lo, hi = np.searchsorted(chosen, [offset, offset + len(seqs)])
                arrays.extend(seqs[int(i - offset)] for i in chosen[lo:hi])
            offset += len(seqs)
        arrays = [np.asarray(a, dtype=float) for a in arrays]
        lengths = np.array([len(a) for a in arrays], dtype=np.int64)
        return Batch(lengths=lengths, obs=self.scaler.transform(np.concatenate(arrays)))

    def prepare(self, starts) -> None:
        """Nothing: every E-step reads the chunks and lays them out anew."""

    def e_step(self, parts):
        from contacthmm.stream.statistics import gaussian_hmm_statistics

        return gaussian_hmm_statistics(parts, self.scaler, self.chunks)


def fit_stream_hmm(model: GaussianHMM, chunks) -> GaussianHMM:
    """Fit ``model`` (a :class:`~contacthmm.lfd.hmm.GaussianHMM`) by Baum-Welch over chunks of
    demonstrations, holding one chunk at a time.

    Parameters
    ----------
    model : GaussianHMM
        Its hyper-parameters as for ``fit`` (restarts, ``max_iter``, ``tol``, ``random_state``,
        ``normalize``, ``covariance_type``, ...); ``fixed`` and ``warm_start`` are not streamed.
    chunks : re-iterable of chunks
        Each chunk a sequence of (T_i, D) arrays (joint [S, A] observations, original units), in
        the global order; every ``for chunk in chunks`` must read them anew in that order.

    Returns
    -------
    model
        Fitted, with the attributes ``fit`` sets; equal (to rounding) to ``model.fit`` on the
        concatenated demonstrations with the same seed.
    """
    from contacthmm.fitting.driver import fit_em
    from contacthmm.lfd.normalization import MinMaxScaler
    from contacthmm.stream.prepass import MinMaxRange

    from contacthmm.fitting.driver import starting_parts
    from contacthmm.lfd.hmm import PARAMETERS

    model._check_params()
    if model._fixed_set() or model.warm_start:
        raise ModelError("fixed and warm_start are not streamed: fit the GaussianHMM in memory for them")
    # values the user set are initialised over, with fit's warning
    starting_parts(PARAMETERS, set(model._current_values()), frozenset(), False,
                   set(getattr(model, "_user_set", ())), "you set", label=lambda n: n + "_")
    lengths, rng = [], MinMaxRange()
    for index, chunk in enumerate(chunks):
        arrays = _arrays(chunk, index)
        rng.add(arrays, index)
        lengths.extend(len(a) for a in arrays)
    lengths = np.array(lengths, dtype=np.int64)
    if not lengths.size:
        raise DataError("the chunks hold no demonstrations")
    K, D = int(model.n_states), int(rng.lo.shape[0])
    if int(lengths.sum()) < K:
        raise DataError(f"{int(lengths.sum())} samples cannot initialise {K} states: use fewer states or more data")
    scaler = rng.result() if model.normalize else MinMaxScaler.identity(D)
    if model.normalize and model.covariance_type == "spherical":
        # as in memory: one range for every dimension
        scaler = MinMaxScaler(scaler.data_min_, np.full(D, scaler.scale_.max()))
    problem = StreamedGaussianEM(model, chunks, lengths, scaler, D)
    result = fit_em(problem, model, frozenset())
    return model._record_fit(problem, result, scaler, D, int(np.sum(lengths)))

