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

The Student-t residual emission's Gram matrices have the weights gamma_t(k) E[u_t | y_t, k]:
from the fused kernels generated from its rows (dense and entry-exit transitions), or from a
posterior (STARHMM-STD) by :func:`student_t_gram`; its nu step sums :func:`student_t_dof_sums`
at the degrees of freedom it asks for.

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

__all__ = ["SummedStatistics", "gaussian_chunk_statistics", "gaussian_hmm_statistics", "student_t_dof_sums",
           "student_t_gram", "switching_statistics"]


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


def gaussian_chunk_statistics(chunk, parts, scaler, lanes: bool = True):
    """One chunk's E-step statistics of ``GaussianHMM`` parts (``EMStatistics`` of the fused
    kernel: per sequence the log-likelihood and first-step posteriors, summed the transition
    counts and the Gram matrices sum_t gamma_t(k) [1, o_t][1, o_t]^T), with the batch it ran on.
    ``chunk``: a sequence of (T_i, D) arrays in the data's units, normalised by ``scaler``."""
    from contacthmm.engine import em_stats
    from contacthmm.parts.base import Batch

    initial, transitions, emission = parts
    K = emission.n_modes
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
    return stats, batch


def gaussian_chunk_sums(chunk, parts, scaler):
    """:func:`gaussian_chunk_statistics` reduced to what is summed or kept per sequence (what a
    worker sends back: no per-step array)."""
    from types import SimpleNamespace

    stats, _ = gaussian_chunk_statistics(chunk, parts, scaler)
    return SimpleNamespace(log_likelihood=np.asarray(stats.log_likelihood), lengths=np.asarray(stats.lengths),
                           first_gamma=np.asarray(stats.first_gamma), counts=np.asarray(stats.counts),
                           gram=np.asarray(stats.gram), weight=np.asarray(stats.weight))


def gaussian_hmm_statistics(parts, scaler, chunks, *, on_chunk=None, lanes: bool = True) -> SummedStatistics:
    """The E-step statistics of ``GaussianHMM`` parts over chunks of demonstrations.

    Parameters
    ----------
    parts : (initial, transitions, emission)
        The model's parts (``GaussianHMM._parts`` during or after a fit).
    scaler : MinMaxScaler
        The model's normalisation (``scaler_``; identity without ``normalize``), applied to
        every chunk on the way in, as the fit does.
    chunks : iterable of chunks, or a chunk map
        Each chunk a sequence of (T_i, D) arrays (the demonstrations' samples, in the global
        order); a chunk map (:mod:`contacthmm.stream.executor`: here or on Dask workers) runs
        :func:`gaussian_chunk_sums` where the chunks are read.
    on_chunk : callable (index, batch, statistics), optional
        Not with a chunk map.
    lanes : bool, default True
        Run on the lane kernel where a chunk's lane layout pays (as in memory).
    """
    acc = _Sums()
    if callable(chunks) and not hasattr(chunks, "__iter__"):
        if on_chunk is not None:
            raise ModelError("on_chunk reads every chunk's batch: give the chunks, not a chunk map")
        for stats in chunks(gaussian_chunk_sums, parts, scaler):
            acc.add(stats)
        return acc.result()
    for index, chunk in enumerate(chunks):
        stats, batch = gaussian_chunk_statistics(chunk, parts, scaler, lanes)
        if on_chunk is not None:
            on_chunk(index, batch, stats)
        acc.add(stats)
    return acc.result()


# -- the Student-t residual emission ----------------------------------------------------------
def student_t_gram(emission, batch, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One chunk's statistics of the Student-t emission's M-step for A_k and Sigma_k
    (:meth:`~contacthmm.parts.emission_student_t.StudentTResidualEmission.m_step`): the Gram
    matrices sum_t gamma_t(k) E[u_t | y_t, k] z_t z_t^T of z_t = [x_t, y_t] (K, P, P), the
    scales' E-step at the emission's current parameters, and the weights sum_t gamma_t(k) (K,)."""
    from contacthmm.parts import _residual_kernels as kern

    gamma = np.ascontiguousarray(gamma, dtype=float)
    w = np.ascontiguousarray(gamma * emission.expected_scales(batch))
    z = np.hstack([np.asarray(batch.regressors, dtype=float), np.asarray(batch.targets, dtype=float)])
    return kern.weighted_gram_serial(w, z), gamma.sum(axis=0)


def student_t_dof_sums(emission, batch, gamma: np.ndarray, nus, tied: bool) -> tuple[np.ndarray, np.ndarray]:
    """One chunk's sums of the degrees-of-freedom equation
    (:func:`~contacthmm.parts.emission_student_t.choose_dof`) at every nu of ``nus`` (M,):
    sum_t g_t log(1 + d2_t / nu) and sum_t g_t [(d2_t - Dy) / (nu + d2_t) - log(1 + d2_t / nu)],
    with g = gamma (T, K) and d2 the squared Mahalanobis distances at ``emission``'s A_k and
    Sigma_k; over the steps and the modes together (``tied``: arrays (M, 1)) or per mode (M, K),
    the in-memory M-step's compiled sums on the same rows (only g > 0 counts)."""
    from contacthmm.parts.emission_student_t import dof_sums

    gamma = np.asarray(gamma, dtype=float)
    d2 = emission.mahalanobis(batch)
    columns = [(gamma.ravel(), d2.ravel())] if tied else [(gamma[:, k], d2[:, k]) for k in range(gamma.shape[1])]
    D = float(emission.n_targets)
    nus = np.asarray(nus, dtype=float)
    log1p, score = np.zeros((len(nus), len(columns))), np.zeros((len(nus), len(columns)))
    for j, (g, d) in enumerate(columns):
        keep = g > 0
        log1p[:, j], score[:, j] = dof_sums(np.ascontiguousarray(g[keep]), np.ascontiguousarray(d[keep]), nus, D)
    return log1p, score
