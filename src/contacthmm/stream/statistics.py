"""EM's E-step statistics summed chunk by chunk, in the source's global order.

For given parts (a model's current parameters) every chunk is turned into a batch and run
through the engine's fused statistics kernel, the one an in-memory fit runs
(:func:`contacthmm.engine.em_stats.em_statistics` for dense transitions with one matrix per
sequence -- the ARHMMs and ``GaussianHMM`` -- and
:func:`~contacthmm.engine.em_stats.ee_em_statistics` for STARHMM-EE); parts without a fused
kernel (STARHMM-STD) get the engine's posterior (:func:`contacthmm.engine.messages.smooth`).
What the M-steps need as sums over sequences is added chunk after chunk with Neumaier's
compensated summation (:class:`~contacthmm.stream.prepass.CompensatedSum`):

* per sequence, in the global order: log p(x_1:T_s), p(rho_1 = k | data), the lengths;
* summed: the expected transition counts per slot (K x K per matrix), the posterior-weighted
  Gram matrices sum_t gamma_t(k) z_t z_t^T of z_t = [x_t, y_t] and the weights sum_t gamma_t(k).

A sequence's own statistics are computed by the same kernel whichever chunk holds it, so the
per-sequence values do not depend on the chunk size, and the sums equal the whole batch's to
rounding.  What is per step -- STARHMM-EE's transition weights, a posterior's gamma -- is not
summed: ``on_chunk(index, batch, statistics)`` receives every chunk's statistics, for a caller
(the transition M-step's Newton passes) that consumes them chunk by chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contacthmm.errors import ModelError
from contacthmm.stream.prepass import CompensatedSum

__all__ = ["SummedStatistics", "gaussian_hmm_statistics", "switching_statistics"]


@dataclass(frozen=True)
class SummedStatistics:
    """E-step statistics of a whole source, from per-chunk statistics.

    Attributes
    ----------
    log_likelihood : array (S,)
        log p(x_1:T_s) of every sequence, in the source's order.
    first_gamma : array (S, K)
        p(rho_1 = k | data) of every sequence.
    counts : array (n_slots, K, K) or None
        Expected transition counts per slot (dense transitions; None for entry-exit ones).
    gram : array (K, P, P) or None
        sum_t gamma_t(k) z_t z_t^T with z_t = [x_t, y_t] (None for a posterior without it).
    weight : array (K,)
        sum_t gamma_t(k).
    lengths : array (S,)
    n_chunks : int
    """

    log_likelihood: np.ndarray
    first_gamma: np.ndarray
    counts: np.ndarray | None
    gram: np.ndarray | None
    weight: np.ndarray
    lengths: np.ndarray
    n_chunks: int

    @property
    def total_log_likelihood(self) -> float:
        return float(np.sum(self.log_likelihood))


class _Sums:
    """Per-sequence arrays gathered in order, the rest added with compensation."""

    def __init__(self):
        self.per_sequence = {"log_likelihood": [], "first_gamma": [], "lengths": []}
        self.sums = {"counts": CompensatedSum(), "gram": CompensatedSum(), "weight": CompensatedSum()}
        self.n_chunks = 0
        self._slots = 0

    def add(self, stats) -> None:
        from contacthmm.engine.messages import Posterior

        lengths = np.asarray(stats.lengths)
        self.per_sequence["log_likelihood"].append(np.asarray(stats.log_likelihood))
        self.per_sequence["lengths"].append(lengths)
        if isinstance(stats, Posterior):
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
            first, gram, weight = stats.gamma[starts], None, stats.gamma.sum(axis=0)
        else:
            first, gram, weight = stats.first_gamma, stats.gram, stats.weight
        self.per_sequence["first_gamma"].append(np.asarray(first))
        counts = getattr(stats, "counts", None)
        if counts is not None:
            self._add_counts(np.asarray(counts))
        if gram is not None:
            self.sums["gram"].add(gram)
        self.sums["weight"].add(weight)
        self.n_chunks += 1

    def _add_counts(self, counts: np.ndarray) -> None:
        # a chunk's counts stop at the last matrix (mass setting) its sequences use: pad to the
        # largest seen, so slot s always means the same matrix
        acc = self.sums["counts"]
        n = max(self._slots, counts.shape[0])
        if acc.total is not None and acc.total.shape[0] < n:
            pad = ((0, n - acc.total.shape[0]), (0, 0), (0, 0))
            acc.total, acc.error = np.pad(acc.total, pad), np.pad(acc.error, pad)
        if counts.shape[0] < n:
            counts = np.pad(counts, ((0, n - counts.shape[0]), (0, 0), (0, 0)))
        self._slots = n
        acc.add(counts)

    def result(self) -> SummedStatistics:
        if not self.n_chunks:
            raise ModelError("the source gave no chunks")
        per = {k: np.concatenate(v) for k, v in self.per_sequence.items()}
        got = {k: (s.result() if s.total is not None else None) for k, s in self.sums.items()}
        return SummedStatistics(log_likelihood=per["log_likelihood"], first_gamma=per["first_gamma"],
                                counts=got["counts"], gram=got["gram"], weight=got["weight"],
                                lengths=per["lengths"].astype(np.int64), n_chunks=self.n_chunks)


def switching_chunk_statistics(parts, batch, *, lanes: bool = True, layout=None):
    """One chunk's E-step statistics for a switching model's parts, as an in-memory fit's EM
    computes them: ``EEStatistics`` (STARHMM-EE), ``EMStatistics`` (the ARHMMs; with ``lanes``
    on the lane kernel where its layout pays), else the posterior.  ``layout``: the batch's
    lane layout when made already (the chunk cache's), else it is made here."""
    from contacthmm.engine import dispatch

    # the engine's own choice of kernel, by the parts' rows, as in memory
    if layout is None:
        layout = dispatch.lane_layout(parts, batch) if lanes else None
    return dispatch.e_step(parts, batch, "statistics", layout=layout)


def switching_statistics(parts, design, source, *, on_chunk=None, lanes: bool = True) -> SummedStatistics:
    """The E-step statistics of a switching model's parts over a chunked source.

    Parameters
    ----------
    parts : (initial, transitions, emission)
        Fitted or current parts (``SwitchingModel.parts_``, or the parts of an EM iteration).
    design : Design
        How trajectories become batches (``SwitchingModel.design_``).
    source : ChunkedSource or iterable of TrajectorySet chunks
    on_chunk : callable (index, batch, statistics), optional
        Called with every chunk's own statistics (e.g. STARHMM-EE's per-transition weights).
    lanes : bool, default True
        Let the ARHMMs run on the lane kernel where a chunk's lane layout pays (as in memory).

    Returns
    -------
    SummedStatistics
    """
    acc = _Sums()
    for index, chunk in enumerate(source):
        batch = design.batch(chunk)
        stats = switching_chunk_statistics(parts, batch, lanes=lanes)
        if on_chunk is not None:
            on_chunk(index, batch, stats)
        acc.add(stats)
    return acc.result()


def gaussian_hmm_statistics(parts, scaler, chunks, *, on_chunk=None, lanes: bool = True) -> SummedStatistics:
    """The E-step statistics of ``GaussianHMM`` parts over chunks of demonstrations.

    Parameters
    ----------
    parts : (initial, transitions, emission)
        The model's parts (``GaussianHMM._parts`` during or after a fit).
    scaler : MinMaxScaler
        The model's normalisation (``scaler_``; identity without ``normalize``), applied to
        every chunk on the way in, as the fit does.
    chunks : iterable of chunks
        Each a sequence of (T_i, D) arrays (the demonstrations' samples, in the global order).
    on_chunk : callable (index, batch, statistics), optional
    lanes : bool, default True
        Run on the lane kernel where a chunk's lane layout pays (as in memory).
    """
    from contacthmm.engine import em_stats
    from contacthmm.parts.base import Batch

    initial, transitions, emission = parts
    K = emission.n_modes
    acc = _Sums()
    for index, chunk in enumerate(chunks):
        arrays = [np.asarray(a, dtype=float) for a in ([chunk] if isinstance(chunk, np.ndarray) else chunk)]
        lengths = np.array([len(a) for a in arrays], dtype=np.int64)
        batch = Batch(lengths=lengths, obs=scaler.transform(np.concatenate(arrays)))
        log_pi, trans = initial.log_initial(batch), transitions.log_transitions(batch)
        layout = None
        if lanes and em_stats.LaneLayout.would_serve(lengths, K):
            layout = em_stats.LaneLayout.build_gaussian(batch.obs, lengths)
        if layout is not None and layout.serves(K):
            data = (None, None, *emission.density_parameters())
        else:
            data = emission.density_arrays(batch)
        stats = em_stats.em_statistics(log_pi, trans, *data, lengths, layout=layout)
        if stats is None:
            raise ModelError("GaussianHMM's transitions have one matrix per sequence: the fused statistics apply")
        if on_chunk is not None:
            on_chunk(index, batch, stats)
        acc.add(stats)
    return acc.result()
