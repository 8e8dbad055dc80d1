"""EM's sufficient statistics in one fused pass per sequence, without (T, K) arrays.

:func:`em_statistics` serves the models with dense transitions (one matrix per sequence) and the
linear-Gaussian emission -- the ARHMMs and ``GaussianHMM`` -- on the lane kernel
(``kernels_lanes``, several sequences in the SIMD lanes, over a :class:`LaneLayout` made once
per fit) or the scalar fused kernel (``kernels_fused``); :func:`row_em_statistics` serves any
other emission whose row declares its log-density and statistics rows on the same two kernels,
generated from those rows (the lane kernel from their lane forms, where the row declares them:
the Student-t residual's does); :func:`ee_em_statistics` serves STARHMM-EE (entry-exit
transitions, ``kernels_fused_ee``) with the linear-Gaussian emission, :func:`row_ee_em_statistics`
with an emission's rows, and both hand its transition M-step the weights in the layout it fits
on.  A sequence whose scaled recursion under- or overflows is recomputed in pure log space
(:mod:`contacthmm.engine.messages`), so the statistics are those of the exact recursion on every
input the kernels accept.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from contacthmm.engine.messages import (
    DenseTransitions,
    EntryExitTransitions,
    _constant_per_sequence,
    _count_plan,
    _CountPlan,
    _dense_arrays,
    _offsets,
    _per_sequence_sum,
    _rows_of,
    _ScaledRun,
    _slot_counts,
    _smooth_log_space,
    _subset_transitions,
)
from contacthmm.engine.threads import split_over_threads
from contacthmm.errors import ModelError


@dataclass(frozen=True)
class EMStatistics:
    """The sufficient statistics of one EM iteration, from :func:`em_statistics` (no (T, K) arrays).

    Attributes
    ----------
    log_likelihood : array (S,)
        log p(x_1:T_s) of every sequence.
    first_gamma : array (S, K)
        p(rho_1 = k | data) of every sequence.
    counts : array (n_slots, K, K)
        Expected transition counts summed per slot, as ``Posterior.counts``.
    gram : array (K, P, P)
        sum_t gamma_t(k) z_t z_t^T with z_t = [x_t, y_t] (regressors, then targets).
    weight : array (K,)
        sum_t gamma_t(k).
    lengths : array (S,)
    gamma : array (T_total, K) or None
        The per-step posteriors, kept only for an emission whose M-step needs them besides its
        statistics (its row declares ``"needs_gamma"``, :func:`row_em_statistics`).

    For the linear-Gaussian emission ``gram`` is the Gram sums of [x_t, y_t]; for another
    emission on the fused kernel (:func:`row_em_statistics`) it holds that emission's own
    statistics, summed by its statistics row.
    """

    log_likelihood: np.ndarray
    first_gamma: np.ndarray
    counts: np.ndarray
    gram: np.ndarray
    weight: np.ndarray
    lengths: np.ndarray
    gamma: np.ndarray | None = None

    @property
    def total_log_likelihood(self) -> float:
        return float(np.sum(self.log_likelihood))


def _sequence_matrices(transitions: DenseTransitions, offsets: np.ndarray, n_matrices: int) -> np.ndarray | None:
    """The one matrix each sequence uses, (S,), or None when some sequence uses several."""
    lengths = np.diff(offsets)
    n_tr = int(offsets[-1]) - len(lengths)
    a_idx = np.ascontiguousarray(transitions.a_idx, dtype=np.int64)
    has = lengths > 1
    seq_matrix = np.zeros(len(lengths), dtype=np.int64)
    seq_matrix[has] = a_idx[(offsets[:-1] - np.arange(len(lengths)))[has]]
    if not _constant_per_sequence(a_idx, seq_matrix, offsets[:-1] - np.arange(len(lengths)), has, n_tr):
        return None
    return seq_matrix


#: The lane kernel (``kernels_lanes``) is used when the padding of its blocks adds at most this
#: fraction to the steps computed. Per computed lane-step it is 2.5-4x faster than the scalar
#: fused kernel (measured with ``benchmarks/bench_engine.py``'s models, AVX-512 and one
#: thread), so it still pays at 100 % padding; above that (a few sequences, or a few long ones
#: among short ones that leave most lanes of their blocks empty) the scalar kernel is kept.
LANE_MAX_PADDING = 1.0


@dataclass(frozen=True)
class LaneLayout:
    """The data of a batch laid out for the lane kernel, made once per fit and reused by every EM
    iteration (:func:`em_statistics` ``layout=``).

    The sequences are sorted by length (stable) and grouped ``kernels_lanes.LANES`` at a time
    into blocks; block b is as long as its longest sequence and occupies the rows
    ``block_offsets[b]:block_offsets[b + 1]``, and step u of lane l of block b is column
    ``(block_offsets[b] + u) * LANES + l`` of the lane-major copy ``z`` (R + Dy, rows x LANES) of
    [x_t, y_t]; ``lane_length`` (n_blocks, LANES) holds the length of each lane's sequence, so a
    lane's steps from its length on are padding. Memory: one copy of the data (x's columns
    included) and of the padding, (R + Dy) x LANES x rows numbers.

    When the padding would add more than ``LANE_MAX_PADDING`` of the real steps, the layout holds
    no copy (``uses_lanes`` is False) and :func:`em_statistics` runs the scalar fused kernel.

    Attributes
    ----------
    lengths : int array (S,)
    lane_sequence : int array (n_blocks, LANES) or None
        Sequence in each lane, -1 for an empty lane.
    block_offsets : int array (n_blocks + 1,) or None
    z : array (R + Dy, rows x LANES) or None
    lane_length : float array (n_blocks, LANES) or None
        Length of the sequence in each lane (0 for an empty lane).
    n_regressors : int or None
        R, the leading rows of ``z`` that hold x (the rest hold y).

    A layout that uses the lanes holds the whole data: :func:`em_statistics` then needs no other
    copy of it (``y = X = None``; the rows of a sequence the kernel flags are read back from
    ``z`` by :meth:`sequence_data`).  So a plain Gaussian's column of ones x_t = [1], which
    :meth:`build_gaussian` writes straight into ``z``, never exists as a (T, 1) array.
    """

    lengths: np.ndarray
    lane_sequence: np.ndarray | None = None
    block_offsets: np.ndarray | None = None
    z: np.ndarray | None = None
    lane_length: np.ndarray | None = None
    n_regressors: int | None = None

    @property
    def uses_lanes(self) -> bool:
        return self.z is not None

    def serves(self, n_states: int) -> bool:
        """Whether :func:`em_statistics` runs the lane kernel on this layout for ``n_states`` modes
        (the layout uses the lanes and the kernel is compiled for that many modes); only then can
        it take the data from the layout alone."""
        from contacthmm.engine import kernels_lanes

        return self.uses_lanes and n_states <= kernels_lanes.MAX_STATES

    @staticmethod
    def _blocks(lengths):
        """(offsets, lengths, lane_sequence, block_offsets, padding) of sequences of ``lengths``."""
        from contacthmm.engine import kernels_lanes

        offsets = _offsets(lengths)
        lengths = np.diff(offsets)
        W = kernels_lanes.LANES
        S = len(lengths)
        n_blocks = -(-S // W)
        order = np.argsort(lengths, kind="stable")
        lane_sequence = np.full(n_blocks * W, -1, dtype=np.int64)
        lane_sequence[:S] = order
        lane_sequence = lane_sequence.reshape(n_blocks, W)
        block_len = lengths[order][np.minimum(np.arange(1, n_blocks + 1) * W, S) - 1]   # sorted: the last lane
        block_offsets = np.concatenate([[0], np.cumsum(block_len)]).astype(np.int64)
        padding = block_offsets[-1] * W / max(int(offsets[-1]), 1) - 1.0
        return offsets, lengths, lane_sequence, block_offsets, padding

    @classmethod
    def build(cls, y, X, lengths, force: bool | None = None) -> "LaneLayout":
        """The layout of targets ``y`` (T, Dy) and regressors ``X`` (T, R) of sequences of
        ``lengths``; ``force=True``/``False`` uses / avoids the lanes whatever the padding."""
        from contacthmm.engine import kernels_lanes, kernels_scaled

        offsets, lengths, lane_sequence, block_offsets, padding = cls._blocks(lengths)
        y, X = _step_arrays(y, X, offsets)
        if not (padding <= LANE_MAX_PADDING if force is None else force):
            return cls(lengths)
        W = lane_sequence.shape[1]
        rows = int(block_offsets[-1])
        z = np.empty((X.shape[1] + y.shape[1], rows * W))      # every column is written, padding too
        lane_length = np.empty(lane_sequence.shape)
        fill = partial(kernels_lanes.fill_layout, y, X, offsets, lane_sequence, block_offsets, z, lane_length)
        split_over_threads(fill, len(lane_sequence), rows * W >= kernels_scaled.PARALLEL_MIN_STEPS)
        return cls(lengths, lane_sequence, block_offsets, z, lane_length, X.shape[1])

    @classmethod
    def would_serve(cls, lengths, n_states: int) -> bool:
        """Whether :meth:`build` / :meth:`build_gaussian` (``force=None``) make a layout that
        :meth:`serves` ``n_states`` modes for sequences of ``lengths`` (computed from the
        lengths alone)."""
        from contacthmm.engine import kernels_lanes

        return cls._blocks(lengths)[-1] <= LANE_MAX_PADDING and n_states <= kernels_lanes.MAX_STATES

    @classmethod
    def build_gaussian(cls, obs, lengths, shift=None, scale=None, max_abs: float = np.inf,
                       force: bool | None = None) -> "LaneLayout | None":
        """The layout of a plain Gaussian's data -- targets y_t = (obs_t - shift) / scale, the
        regressor x_t = [1] -- in one compiled pass over the data that also checks them.

        The same layout as ``build((obs - shift) / scale, ones((T, 1)), lengths)``, bit for bit,
        without the column of ones, the normalised copy or a zeroing pass.

        Parameters
        ----------
        obs : array (T_total, D), or list of arrays (T_s, D)
            The sequences back to back, or one array per sequence (C-contiguous float64 arrays
            are read where they are: a list is never concatenated).
        lengths : int array (S,)
        shift, scale : arrays (D,), optional
            The affine map (default 0 and 1: none).
        max_abs : float
            Largest magnitude accepted.
        force : bool, optional
            As in :meth:`build`.

        Returns
        -------
        LaneLayout, or None when the pass meets a value that is not finite or exceeds
        ``max_abs`` in magnitude (the caller names it).  When the padding rules the lanes out
        the layout holds no copy and the data are not read.
        """
        from contacthmm.engine import kernels_layout, kernels_scaled

        offsets, lengths, lane_sequence, block_offsets, padding = cls._blocks(lengths)
        if isinstance(obs, np.ndarray):
            obs = np.ascontiguousarray(obs, dtype=float)
            if obs.ndim != 2 or len(obs) != offsets[-1]:
                raise ModelError(f"obs must have sum(lengths)={offsets[-1]} rows, got {np.shape(obs)}")
            pieces = [obs]
        else:
            pieces = [np.ascontiguousarray(a, dtype=float) for a in obs]   # no copy of float64 arrays
        D = pieces[0].shape[1] if pieces and pieces[0].ndim == 2 else 0
        if len(pieces) > 1 and (len(pieces) != len(lengths) or any(a.shape != (n, D) for a, n in zip(pieces, lengths))):
            raise ModelError(f"obs must be {len(lengths)} arrays (lengths[s], D), got {[np.shape(a) for a in pieces]}")
        # every sequence as an offset, in float64 numbers, from the lowest address among them
        address = np.array([a.__array_interface__["data"][0] for a in pieces], dtype=np.int64)
        base = int(address.min())
        if np.any((address - base) % 8):    # (views at odd byte offsets): one aligned copy
            pieces = [np.concatenate(pieces)]
            address = np.array([pieces[0].__array_interface__["data"][0]], dtype=np.int64)
            base = int(address[0])
        first = (address - base) // 8
        span = int(np.max(first + np.array([a.size for a in pieces], dtype=np.int64)))
        starts = first if len(pieces) > 1 else offsets[:-1] * D
        shift = np.zeros(D) if shift is None else np.ascontiguousarray(shift, dtype=float)
        scale = np.ones(D) if scale is None else np.ascontiguousarray(scale, dtype=float)
        if shift.shape != (D,) or scale.shape != (D,):
            raise ModelError(f"shift and scale must be ({D},), got {shift.shape} and {scale.shape}")
        if not (padding <= LANE_MAX_PADDING if force is None else force):
            return cls(lengths)
        W = lane_sequence.shape[1]
        z = np.empty((1 + D, int(block_offsets[-1]) * W))       # every column is written, padding too
        lane_length = np.empty(lane_sequence.shape)
        n_blocks = len(lane_sequence)
        ok = np.ones(n_blocks, dtype=np.bool_)

        def fill(lo, hi):
            ok[lo] = kernels_layout.fill_gaussian_layout(base, span, starts, lengths, D, shift, scale, float(max_abs),
                                                         lane_sequence, block_offsets, z, lane_length, lo, hi)

        split_over_threads(fill, n_blocks, z.shape[1] >= kernels_scaled.PARALLEL_MIN_STEPS)
        del pieces                          # (kept alive until here: the kernel read them by address)
        return cls(lengths, lane_sequence, block_offsets, z, lane_length, 1) if ok.all() else None

    def sequence_data(self, seqs) -> tuple[np.ndarray, np.ndarray]:
        """(y, X) of the sequences ``seqs`` back to back, (sum T_s, Dy) and (sum T_s, R), read
        back from ``z``: the same numbers as the rows of the arrays the layout was built from."""
        W = self.lane_sequence.shape[1]
        where = np.full(len(self.lengths), -1, dtype=np.int64)
        flat = self.lane_sequence.reshape(-1)
        where[flat[flat >= 0]] = np.flatnonzero(flat >= 0)
        cols = [(self.block_offsets[where[s] // W] + np.arange(self.lengths[s])) * W + where[s] % W for s in seqs]
        Z = self.z[:, np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)].T
        R = int(self.n_regressors)
        return np.ascontiguousarray(Z[:, R:]), np.ascontiguousarray(Z[:, :R])


def _broadcast_stationary(transitions: DenseTransitions, n_tr: int, K: int) -> bool:
    """Whether ``transitions`` is one (K, K) matrix with the broadcast zero index of
    ``DenseTransitions.stationary``: valid without a scan of its n_transitions entries."""
    a = transitions.a_idx
    return (isinstance(a, np.ndarray) and a.dtype == np.int64 and a.shape == (n_tr,) and a.strides == (0,)
            and (n_tr == 0 or a[0] == 0) and np.shape(transitions.log_A) == (1, K, K)
            and transitions.xi_idx is None and transitions.n_slots is None)


def _dense_plan(transitions, offsets, K):
    """(log_A (M, K, K), seq_matrix (S,), count plan) of dense transitions with one matrix per
    sequence, or None (other transitions: the fused kernels do not apply)."""
    if getattr(transitions, "structure", None) != DenseTransitions.structure:
        return None
    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    if _broadcast_stationary(transitions, n_tr, K):
        log_A, a_idx = np.ascontiguousarray(transitions.log_A, dtype=float), transitions.a_idx
    else:
        log_A, a_idx = _dense_arrays(transitions, n_tr, K)
    if log_A.shape[0] == 1 and transitions.xi_idx is None and transitions.n_slots is None:
        # one matrix (stationary; a_idx is all 0, as _dense_arrays checked): every sequence
        # uses it and sums its counts into slot 0, without the per-sequence scans of the
        # general case (two reductions over the transitions each, every EM iteration)
        seq_matrix = np.zeros(len(offsets) - 1, dtype=np.int64)
        plan = _CountPlan(a_idx, 1, True, seq_matrix, np.diff(offsets) > 1)
    else:
        seq_matrix = _sequence_matrices(transitions, offsets, log_A.shape[0])
        plan = _count_plan(transitions, offsets, log_A.shape[0])
        if seq_matrix is None or not plan.per_sequence:
            return None
    return log_A, seq_matrix, plan


def _step_arrays(y, X, offsets) -> tuple[np.ndarray, np.ndarray]:
    """The targets and regressors as contiguous float arrays of sum(lengths) rows each."""
    y = np.ascontiguousarray(y, dtype=float)
    X = np.ascontiguousarray(X, dtype=float)
    if y.ndim != 2 or X.ndim != 2 or len(y) != offsets[-1] or len(X) != offsets[-1]:
        raise ModelError(f"y and X must have sum(lengths)={offsets[-1]} rows, got {np.shape(y)} and {np.shape(X)}")
    return y, X


def _initial_logs(log_pi, offsets, K: int) -> np.ndarray:
    """log p(rho_1) of every sequence, (n_sequences, K) without NaN."""
    log_pi = np.ascontiguousarray(log_pi, dtype=float)
    if log_pi.shape != (len(offsets) - 1, K) or np.any(np.isnan(log_pi)):
        raise ModelError(f"log_pi must be (n_sequences, K)={(len(offsets) - 1, K)} without NaN, got {log_pi.shape}")
    return log_pi



def _dense_inputs(log_pi, transitions, y, X, offsets, K: int):
    """The dense fused kernels' inputs: (y, X, log_pi, log_A, seq_matrix, plan), y and X as the
    kernels read them (left None when None: the data are in a lane layout), or None for
    transitions that are not one matrix per sequence."""
    if y is not None or X is not None:
        y, X = _step_arrays(y, X, offsets)
    log_pi = _initial_logs(log_pi, offsets, K)
    dense = _dense_plan(transitions, offsets, K)
    if dense is None:
        return None
    return (y, X, log_pi) + tuple(dense)


def _check_layout(layout, offsets, rows: int, caller: str, *, regressors: int | None = None,
                  data_rows: int | None = None) -> None:
    """A lane layout made for these sequences: their lengths, ``rows`` = R + Dy rows of [x, y]
    (as many as the given data's ``data_rows``, and R = ``regressors``, when given)."""
    if not np.array_equal(layout.lengths, np.diff(offsets)) or layout.z.shape[0] != rows \
            or (data_rows is not None and data_rows != rows) \
            or (regressors is not None and layout.n_regressors != regressors):
        raise ModelError(f"the lane layout was made for other sequences than those given to {caller}")

def em_statistics(log_pi, transitions, y, X, A_emission, Linv, const, lengths,
                  layout: LaneLayout | None = None) -> EMStatistics | None:
    """E-step and sufficient statistics of EM in one fused pass per sequence (no (T, K) arrays).

    For dense transitions with one matrix per sequence (stationary or per mass setting; counts
    per slot as in :func:`smooth`) and the linear-Gaussian emission

        log b_t(k) = log N(y_t | A_k x_t, Sigma_k),   Sigma_k = L_k L_k^T,

    returns the statistics the M-steps need (see :class:`EMStatistics`), computed by
    ``kernels_fused`` (parallel over chunks of sequences for large batches, the same numbers on
    any number of threads).  Sequences whose scaled recursion under- or overflows are
    recomputed in pure log space, as in :func:`smooth`.  Returns None when the transitions do
    not have one matrix per sequence (use :func:`smooth`).

    Parameters
    ----------
    log_pi : array (S, K)
    transitions : DenseTransitions
    y : array (T_total, Dy), X : array (T_total, R), or both None
        Targets and regressors (for a plain Gaussian, X is a column of ones and A_k = mu_k);
        None when ``layout`` holds them (``layout.serves(K)``).
    A_emission : array (K, Dy, R)
    Linv : array (K, Dy, Dy)
        Inverse lower Cholesky factors of the covariances.
    const : array (K,)
        -log det L_k - Dy/2 log(2 pi).
    lengths : array (S,)
    layout : LaneLayout, optional
        The lane layout of (y, X, lengths), made once per fit: with it the kernel runs
        ``kernels_lanes.LANES`` sequences at once in the SIMD lanes when that pays
        (``layout.uses_lanes``); without it, one sequence at a time.
    """
    from contacthmm.engine import kernels_fused, kernels_lanes

    offsets = _offsets(lengths)
    K = len(const)
    in_layout = y is None and X is None       # the data only in the layout (LaneLayout docstring)
    if in_layout and not (layout is not None and layout.serves(K)):
        raise ModelError("em_statistics needs y and X unless given a lane layout that serves the model "
                         "(layout.serves(K))")
    dense = _dense_inputs(log_pi, transitions, y, X, offsets, K)
    if dense is None:
        return None
    y, X, log_pi, log_A, seq_matrix, plan = dense
    args = (log_pi, np.exp(log_A), seq_matrix, y, X, np.ascontiguousarray(A_emission, dtype=float),
            np.ascontiguousarray(Linv, dtype=float), np.ascontiguousarray(const, dtype=float), offsets)
    parallel = _threaded(offsets)
    if layout is not None and layout.serves(K):
        # (R + Dy of the emission's parameters)
        _check_layout(layout, offsets, args[5].shape[1] + args[5].shape[2], "em_statistics",
                      data_rows=None if in_layout else X.shape[1] + y.shape[1])
        kernel = kernels_lanes.lanes_em_statistics if parallel else kernels_lanes.lanes_em_statistics_serial
        log_lik, first, counts_seq, gram, weight, failed = kernel(
            (0,) * K, log_pi, args[1], seq_matrix, *args[5:8], layout.lane_sequence, layout.block_offsets, layout.z,
            layout.lane_length)
    else:
        kernel = kernels_fused.fused_em_statistics if parallel else kernels_fused.fused_em_statistics_serial
        log_lik, first, counts_seq, gram, weight, failed = kernel(*args)
    if np.any(failed):
        _recompute_failed_statistics(failed, args, transitions, offsets, log_lik, first, counts_seq, gram, weight,
                                     layout)
    run = _ScaledRun(None, None, None, failed, counts_raw=counts_seq, plan=plan)
    return EMStatistics(log_likelihood=log_lik, first_gamma=first, counts=_slot_counts(run, K), gram=gram,
                        weight=weight, lengths=np.diff(offsets))


def _recompute_failed_statistics(failed, args, transitions, offsets, log_lik, first, counts_seq, gram, weight,
                                 layout=None):
    """Add, in place, the log-space statistics of the sequences the fused kernel flagged (their
    data read back from ``layout`` when ``args`` hold no y and X), for the linear-Gaussian
    emission (its Gram sums of [x, y])."""
    from contacthmm.engine import kernels_fused

    log_pi, _, _, y, X, A_em, Linv, const, _ = args

    def gram_of(y_bad, X_bad, g):
        Z = np.hstack([X_bad, y_bad])
        return np.einsum("tk,ti,tj->kij", g, Z, Z)

    _recompute_failed(failed, log_pi, transitions, offsets, y, X, log_lik, first, counts_seq, gram, weight,
                      lambda y_bad, X_bad: kernels_fused.emission_log_likelihoods(y_bad, X_bad, A_em, Linv, const),
                      gram_of, layout=layout)


def _recompute_failed(failed, log_pi, transitions, offsets, y, X, log_lik, first, counts_seq, gram, weight,
                      log_likelihoods, statistics, gamma=None, layout=None):
    """Add, in place, the log-space statistics of the flagged sequences: ``log_likelihoods(y, X)``
    gives their (T, K) emission log-likelihoods, ``statistics(y, X, gamma)`` the emission's
    statistics given their posteriors; ``gamma`` (T, K), when kept, gets their posteriors."""
    lengths = np.diff(offsets)
    bad = np.flatnonzero(failed)
    rows, trows = _rows_of(offsets, bad)
    sub_off = np.concatenate([[0], np.cumsum(lengths[bad])]).astype(np.int64)
    y_bad, X_bad = layout.sequence_data(bad) if y is None else (y[rows], X[rows])
    sub_lik = log_likelihoods(y_bad, X_bad)
    if np.any(np.isnan(sub_lik)):
        raise ModelError("NaN in the emission log-likelihoods: the data or the emission parameters contain NaN")
    _, lc, g, (xi,) = _smooth_log_space(log_pi[bad], _subset_transitions(transitions, trows), sub_lik, sub_off)
    log_lik[bad] = _per_sequence_sum(lc, sub_off)
    first[bad] = g[sub_off[:-1]]
    counts_seq[bad] = [xi[sub_off[i] - i: sub_off[i + 1] - i - 1].sum(0) for i in range(len(bad))]
    gram += statistics(y_bad, X_bad, g)
    weight += g.sum(0)
    if gamma is not None:
        gamma[rows] = g


#: The entries of an emission row that the lane kernel compiles in (besides those of the fused
#: kernel, whose statistics row also serves the log-space recomputation of a failed lane).
LANE_ROW_ENTRIES = frozenset({"lane_log_density", "lane_statistics"})


def row_em_statistics(log_pi, transitions, row: dict, y, X, lengths,
                      layout: LaneLayout | None = None) -> EMStatistics | None:
    """E-step and sufficient statistics of EM in one fused pass per sequence for an emission
    whose row declares its log-density and statistics rows (``row["log_density"]``,
    ``row["statistics"]``, ``row["statistics_size"]`` Q, ``row["parameters"]``; optionally
    ``row["needs_gamma"]``): the fused kernel generated from them
    (:func:`contacthmm.engine.kernels_fused.row_em_statistics`), with dense transitions of one
    matrix per sequence.  With a ``layout`` that serves the model (:meth:`LaneLayout.serves`) and
    a row that also declares its lane rows (:data:`LANE_ROW_ENTRIES`), the lane kernel generated
    from those (:func:`contacthmm.engine.kernels_lanes.row_lanes_em_statistics`), ``LANES``
    sequences at once, instead.

    Returns the :class:`EMStatistics` whose ``gram`` (K, Q, Q) holds the emission's statistics
    (symmetric) and, with ``needs_gamma``, ``gamma`` the per-step posteriors; None for other
    transitions (use :func:`smooth`).  Sequences whose scaled recursion under- or overflows are
    recomputed in log space, the statistics from the posteriors by the same statistics row.

    Parameters
    ----------
    log_pi : array (S, K)
    transitions : DenseTransitions
    row : dict
        The emission's ``row_parameters()``.
    y : array (T_total, Dy), X : array (T_total, R)
        The batch's targets and regressors (the arrays the rows read).
    lengths : array (S,)
    layout : LaneLayout, optional
        The lane layout of (y, X, lengths), made once per fit.
    """
    from contacthmm.engine import generated, kernels_fused, kernels_lanes

    offsets = _offsets(lengths)
    K = int(row["n_modes"])
    dense = _dense_inputs(log_pi, transitions, y, X, offsets, K)
    if dense is None:
        return None
    y, X, log_pi, log_A, seq_matrix, plan = dense
    parallel = _threaded(offsets)
    keep = bool(row.get("needs_gamma", False))
    if layout is not None and layout.serves(K) and LANE_ROW_ENTRIES <= set(row):
        _check_layout(layout, offsets, X.shape[1] + y.shape[1], "row_em_statistics", regressors=X.shape[1])
        log_lik, first, counts_seq, gram, weight, failed, gamma = kernels_lanes.row_lanes_em_statistics(
            row, parallel, log_pi, np.exp(log_A), seq_matrix, layout.n_regressors, layout.lane_sequence,
            layout.block_offsets, layout.z, layout.lane_length, offsets if keep else None)
    else:
        log_lik, first, counts_seq, gram, weight, failed, gamma = kernels_fused.row_em_statistics(
            row, parallel, log_pi, np.exp(log_A), seq_matrix, y, X, offsets, keep_gamma=keep)
    if np.any(failed):
        _recompute_failed(failed, log_pi, transitions, offsets, y, X, log_lik, first, counts_seq, gram, weight,
                          lambda y_bad, X_bad: generated.emission_log_likelihoods(row, y_bad, X_bad),
                          lambda y_bad, X_bad, g: kernels_fused.posterior_statistics(row, y_bad, X_bad, g), gamma)
    run = _ScaledRun(None, None, None, failed, counts_raw=counts_seq, plan=plan)
    return EMStatistics(log_likelihood=log_lik, first_gamma=first, counts=_slot_counts(run, K), gram=gram,
                        weight=weight, lengths=np.diff(offsets), gamma=gamma)


@dataclass(frozen=True)
class EEStatistics:
    """The sufficient statistics of one STARHMM-EE EM iteration, from :func:`ee_em_statistics`.

    The transition weights are in the layout of ``EntryExitTransitions.fit_weights`` (K rows,
    one column per transition t -> t+1, in batch order).

    Attributes
    ----------
    log_likelihood : array (S,)
        log p(x_1:T_s) of every sequence.
    stay_T, term_T : arrays (K, n_transitions)
        p(rho_t = i, eps_t = 0 | data) and p(rho_t = i, eps_t = 1 | data).
    init_T : array (K, n_transitions + S)
        p(eps_t = 1, rho_t+1 = j | data) of every transition, then p(rho_1 = j | data) of every
        sequence (the initiation targets, columns as ``design_T(batch, "all")``).
    first_gamma : array (S, K)
        p(rho_1 = k | data) of every sequence.
    gram : array (K, P, P)
        sum_t gamma_t(k) z_t z_t^T with z_t = [x_t, y_t] (regressors, then targets).
    weight : array (K,)
        sum_t gamma_t(k).
    failed : bool array (S,)
        The sequences the scaled recursion could not handle (recomputed in log space).
    lengths : array (S,)
    gamma : array (T_total, K) or None
        The per-step posteriors, kept only for an emission whose M-step needs them besides its
        statistics (its row declares ``"needs_gamma"``, :func:`row_ee_em_statistics`).

    For the linear-Gaussian emission ``gram`` is the Gram sums of [x_t, y_t]; for another
    emission with rows (:func:`row_ee_em_statistics`) its statistics row's sums (K, Q, Q).
    """

    log_likelihood: np.ndarray
    stay_T: np.ndarray
    term_T: np.ndarray
    init_T: np.ndarray
    first_gamma: np.ndarray
    gram: np.ndarray
    weight: np.ndarray
    failed: np.ndarray
    lengths: np.ndarray
    gamma: np.ndarray | None = None

    @property
    def total_log_likelihood(self) -> float:
        return float(np.sum(self.log_likelihood))


def _entry_exit_log_arrays(PhiT: np.ndarray, theta_term: np.ndarray, theta_init: np.ndarray):
    """(log e, log(1 - e), log init) at the columns of ``PhiT`` (F+1, n) (the few columns of
    the sequences that need the log-space path), by the part's row
    (:func:`contacthmm.parts.rows_entry_exit.entry_exit_log_terms`)."""
    from contacthmm.parts.rows_entry_exit import entry_exit_log_terms

    return entry_exit_log_terms(np.ascontiguousarray(PhiT, dtype=float), np.ascontiguousarray(theta_term, dtype=float),
                                np.ascontiguousarray(theta_init, dtype=float))


def _entry_exit_log_terms(PhiT: np.ndarray, theta_term: np.ndarray, theta_init: np.ndarray) -> EntryExitTransitions:
    """The engine's entry-exit description of :func:`_entry_exit_log_arrays`."""
    log_e, log_stay, log_init = _entry_exit_log_arrays(PhiT, theta_term, theta_init)
    return EntryExitTransitions(log_e=log_e, log_init=log_init, log_stay=log_stay)


def _ee_output_arrays(stats: EEStatistics) -> tuple:
    return stats.log_likelihood, stats.stay_T, stats.term_T, stats.init_T, stats.first_gamma, stats.failed


def ee_em_statistics(log_pi, PhiT, theta_term, theta_init, y, X, A_emission, Linv, const, lengths,
                     out: EEStatistics | None = None) -> EEStatistics:
    """E-step and M-step weights of STARHMM-EE in one fused pass per sequence (no (T, K) arrays).

    For entry-exit transitions whose terms are evaluated at the design columns phi_t+1,

        e_i = p(eps_t = 1 | rho_t = i) = sigmoid(-theta_term_i . phi_t+1),
        init_j = p(rho_t+1 = j | eps_t = 1) = softmax_j(theta_init_j . phi_t+1),

    and the linear-Gaussian emission log b_t(k) = log N(y_t | A_k x_t, Sigma_k), returns the
    weights of the transition M-step, the first-step posteriors and the Gram statistics of the
    emission M-step (see :class:`EEStatistics`), computed by ``kernels_fused_ee``'s template with
    the Gaussian rows (parallel over chunks of sequences for large batches, the same numbers on
    any number of threads): :func:`row_ee_em_statistics` with the rows of
    :func:`contacthmm.engine.kernels_fused_ee.gaussian_row`.  Sequences whose scaled recursion
    under- or overflows are recomputed in pure log space.

    Parameters
    ----------
    log_pi : array (S, K)
        log p(rho_1 = k) of every sequence (the initiation softmax at phi_1 for STARHMM-EE).
    PhiT : array (F+1, n_transitions)
        Design columns phi_t+1 of every transition (``design_T(batch, "next")``).
    theta_term, theta_init : arrays (K, F+1)
    y : array (T_total, Dy), X : array (T_total, R)
    A_emission : array (K, Dy, R)
    Linv : array (K, Dy, Dy)
        Inverse lower Cholesky factors of the covariances.
    const : array (K,)
        -log det L_k - Dy/2 log(2 pi).
    lengths : array (S,)
    out : EEStatistics or None
        A previous result of the same batch whose arrays are overwritten and returned (EM
        passes the last iteration's: its ~10 bytes x K x 3 per step are then not allocated and
        page-faulted again every iteration).  ``out`` is invalid afterwards.
    """
    return row_ee_em_statistics(log_pi, PhiT, theta_term, theta_init, gaussian_ee_row(A_emission, Linv, const), y,
                                X, lengths, out=out)


def gaussian_ee_row(A_emission, Linv, const) -> dict:
    """The linear-Gaussian emission's row for STARHMM-EE's fused kernel (its lane log-density and
    block statistics rows, :func:`contacthmm.engine.kernels_fused_ee.gaussian_row`)."""
    from contacthmm.engine import kernels_fused_ee

    return kernels_fused_ee.gaussian_row(A_emission, Linv, const)   # (made contiguous where the kernel runs)


def row_ee_em_statistics(log_pi, PhiT, theta_term, theta_init, row: dict, y, X, lengths,
                         out: EEStatistics | None = None) -> EEStatistics:
    """:func:`ee_em_statistics` for an emission whose row declares its log-density and
    statistics rows (``row["log_density"]``, ``row["statistics"]``, ``row["statistics_size"]``
    Q, ``row["n_modes"]``, ``row["parameters"]``; optionally ``row["needs_gamma"]``, and the
    rows' block forms, ``kernels_fused_ee.BLOCK_ROW_ENTRIES``): STARHMM-EE's fused kernel
    generated from them (:func:`contacthmm.engine.kernels_fused_ee.row_kernel`).

    Returns the :class:`EEStatistics` whose ``gram`` (K, Q, Q) holds the emission's statistics
    (symmetric) and, with ``needs_gamma``, ``gamma`` the per-step posteriors.  Sequences whose
    scaled recursion under- or overflows are recomputed in log space, their statistics from
    the posteriors by the same statistics row.

    Parameters
    ----------
    log_pi, PhiT, theta_term, theta_init, lengths, out
        As :func:`ee_em_statistics`.
    row : dict
        The emission's ``row_parameters()``.
    y : array (T_total, Dy), X : array (T_total, R)
        The batch's targets and regressors (the arrays the rows read).
    """
    from contacthmm.engine import kernels_fused_ee

    args, offsets = _ee_arguments(log_pi, PhiT, theta_term, theta_init, y, X, row, lengths)
    n_seq = len(offsets) - 1
    n_tr = int(offsets[-1]) - n_seq
    K = args[0].shape[1]
    outputs = kernels_fused_ee.new_outputs(n_seq, n_tr, K)
    if out is not None and all(o.shape == a.shape for o, a in zip(_ee_output_arrays(out), outputs)):
        outputs = _ee_output_arrays(out)
    gamma = None
    if row.get("needs_gamma", False):
        reuse = None if out is None else out.gamma
        gamma = reuse if reuse is not None and reuse.shape == (int(offsets[-1]), K) else np.empty((int(offsets[-1]), K))
    gram, weight = kernels_fused_ee.row_ee_em_statistics(row, _threaded(offsets), *args, *outputs, gamma=gamma)
    log_lik, stay_T, term_T, init_T, first, failed = outputs
    if np.any(failed):
        _recompute_failed_ee(failed, args, row, offsets, log_lik, stay_T, term_T, init_T, first, gram, weight, gamma)
    return EEStatistics(log_likelihood=log_lik, stay_T=stay_T, term_T=term_T, init_T=init_T, first_gamma=first,
                        gram=gram, weight=weight, failed=failed, lengths=np.diff(offsets), gamma=gamma)


def ee_log_likelihood(log_pi, PhiT, theta_term, theta_init, y, X, A_emission, Linv, const, lengths) -> np.ndarray:
    """log p(x_1:T_s) of every sequence, (S,), under STARHMM-EE's entry-exit transitions and the
    linear-Gaussian emission (arguments as :func:`ee_em_statistics`): :func:`row_ee_log_likelihood`
    with the Gaussian rows."""
    return row_ee_log_likelihood(log_pi, PhiT, theta_term, theta_init, gaussian_ee_row(A_emission, Linv, const), y,
                                 X, lengths)


def row_ee_log_likelihood(log_pi, PhiT, theta_term, theta_init, row: dict, y, X, lengths) -> np.ndarray:
    """log p(x_1:T_s) of every sequence, (S,), under STARHMM-EE's entry-exit transitions and the
    emission of ``row`` (arguments as :func:`row_ee_em_statistics`): the forward pass of the
    fused kernel alone, so that scoring a STARHMM-EE runs the kernel its EM compiled (a cold
    start then compiles no posterior kernel and no (T, K) emission kernel for it).  A sequence
    whose scaled recursion under- or overflows is recomputed in pure log space."""
    from contacthmm.engine import kernels, kernels_fused_ee

    args, offsets = _ee_arguments(log_pi, PhiT, theta_term, theta_init, y, X, row, lengths)
    n_seq = len(offsets) - 1
    K = args[0].shape[1]
    log_lik, failed = np.empty(n_seq), np.empty(n_seq, dtype=np.bool_)
    no_columns = np.empty((K, 0))
    kernels_fused_ee.row_ee_em_statistics(row, _threaded(offsets), *args, log_lik, no_columns, no_columns,
                                          no_columns, np.empty((n_seq, K)), failed, statistics=False)
    if np.any(failed):
        log_pi, PhiT, theta_term, theta_init, y, X, _ = args
        bad = np.flatnonzero(failed)
        rows, trows = _rows_of(offsets, bad)
        if not np.all(np.isfinite(PhiT[:, trows])):
            raise ModelError(_NON_FINITE_TRANSITION_INPUT)
        sub_off = np.concatenate([[0], np.cumsum(np.diff(offsets)[bad])]).astype(np.int64)
        sub_lik = _fallback_log_likelihoods(row, y[rows], X[rows])
        log_e, log_stay, log_init = (np.ascontiguousarray(a) for a in
                                     _entry_exit_log_arrays(PhiT[:, trows], theta_term, theta_init))
        _, lc = kernels.ee_forward(np.ascontiguousarray(log_pi[bad]), log_e, log_stay, log_init, sub_lik, sub_off)
        log_lik[bad] = _per_sequence_sum(lc, sub_off)
    return log_lik


def _threaded(offsets) -> bool:
    """Whether a fused kernel runs on the engine's threads: batches of at least
    ``kernels_scaled.PARALLEL_MIN_STEPS`` steps in two sequences or more."""
    from contacthmm.engine import kernels_scaled

    return int(offsets[-1]) >= kernels_scaled.PARALLEL_MIN_STEPS and len(offsets) > 2


def _ee_arguments(log_pi, PhiT, theta_term, theta_init, y, X, row, lengths):
    """The fused STARHMM-EE kernel's inputs but the row, checked and C-contiguous: (log_pi, PhiT,
    theta_term, theta_init, y, X, offsets), and the batch's offsets."""
    offsets = _offsets(lengths)
    n_seq = len(offsets) - 1
    n_tr = int(offsets[-1]) - n_seq
    y, X = _step_arrays(y, X, offsets)
    K = int(row["n_modes"])
    log_pi = _initial_logs(log_pi, offsets, K)
    PhiT = np.ascontiguousarray(PhiT, dtype=float)
    theta_term = np.ascontiguousarray(theta_term, dtype=float)
    theta_init = np.ascontiguousarray(theta_init, dtype=float)
    if PhiT.ndim != 2 or PhiT.shape[1] != n_tr or theta_term.shape != (K, PhiT.shape[0]) \
            or theta_init.shape != theta_term.shape:
        raise ModelError(f"PhiT must be (F+1, n_transitions={n_tr}) and theta_term, theta_init (K={K}, F+1), got "
                         f"{PhiT.shape}, {theta_term.shape}, {theta_init.shape}")
    if not (np.all(np.isfinite(theta_term)) and np.all(np.isfinite(theta_init))):
        raise ModelError(_NON_FINITE_TRANSITION_INPUT)
    return (log_pi, PhiT, theta_term, theta_init, y, X, offsets), offsets


_NON_FINITE_TRANSITION_INPUT = "NaN or infinity in the transition features or parameters given to the engine"


def _fallback_log_likelihoods(row, y, X) -> np.ndarray:
    """The (T, K) emission log-likelihoods of the steps of failed sequences: the Gaussian's
    hand-written kernel, another row's generated one.

    Raises
    ------
    ModelError
        If they hold NaN (the data or the emission parameters do)."""
    from contacthmm.engine import generated, kernels_fused

    if row.get("row") == "residual-gaussian":
        sub_lik = kernels_fused.emission_log_likelihoods(y, X, *row["parameters"])
    else:
        sub_lik = generated.emission_log_likelihoods(row, y, X)
    if np.any(np.isnan(sub_lik)):
        raise ModelError("NaN in the emission log-likelihoods: the data or the emission parameters contain NaN")
    return sub_lik


def _fallback_statistics(row, y, X, gamma) -> np.ndarray:
    """The row's statistics (K, Q, Q) of steps given their posteriors (the failed sequences): the
    Gram sums of [x, y] in numpy for the Gaussian, another row's statistics row."""
    from contacthmm.engine import kernels_fused

    if row.get("row") == "residual-gaussian":
        Z = np.hstack([X, y])
        return np.einsum("tk,ti,tj->kij", gamma, Z, Z)
    return kernels_fused.posterior_statistics(row, y, X, gamma)


def _recompute_failed_ee(failed, args, row, offsets, log_lik, stay_T, term_T, init_T, first, gram, weight,
                         gamma=None):
    """Overwrite / add, in place, the log-space statistics of the sequences the fused EE kernel
    flagged (the weights of ``EntryExitTransitions.m_step`` from a posterior, the emission's
    statistics by its row; ``gamma``, when kept, gets their posteriors)."""
    log_pi, PhiT, theta_term, theta_init, y, X, _ = args
    lengths = np.diff(offsets)
    n_tr = stay_T.shape[1]
    bad = np.flatnonzero(failed)
    rows, trows = _rows_of(offsets, bad)
    # the kernel fails a sequence whose design columns are not all finite (and checks no others'):
    # so the whole phi^T need not be scanned every EM iteration
    if not np.all(np.isfinite(PhiT[:, trows])):
        raise ModelError(_NON_FINITE_TRANSITION_INPUT)
    sub_off = np.concatenate([[0], np.cumsum(lengths[bad])]).astype(np.int64)
    sub_lik = _fallback_log_likelihoods(row, y[rows], X[rows])
    trans = _entry_exit_log_terms(PhiT[:, trows], theta_term, theta_init)
    _, lc, g, (q_term, q_init) = _smooth_log_space(log_pi[bad], trans, sub_lik, sub_off)
    log_lik[bad] = _per_sequence_sum(lc, sub_off)
    first[bad] = g[sub_off[:-1]]
    # gamma_t(i) - q_term[t, i] = p(rho_t = i, eps_t = 0) at the rows t that have a successor
    last = np.zeros(len(rows), dtype=bool)
    last[sub_off[1:] - 1] = True
    stay_T[:, trows] = np.maximum(g[~last] - q_term, 0.0).T
    term_T[:, trows] = q_term.T
    init_T[:, trows] = q_init.T
    init_T[:, n_tr + bad] = first[bad].T
    gram += _fallback_statistics(row, y[rows], X[rows], g)
    weight += g.sum(0)
    if gamma is not None:
        gamma[rows] = g
