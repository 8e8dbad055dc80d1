"""The one message-passing engine: log-space forward, backward, marginals, counts, Viterbi.

Every model of contacthmm is an HMM over modes rho_1..rho_T of many sequences:

    p(x_1:T, rho_1:T) = pi(rho_1) b_rho_1(x_1) prod_{t=1}^{T-1} A_t[rho_t, rho_t+1] b_rho_t+1(x_t+1)

The engine takes, for a batch of sequences of different lengths (concatenated along time, no
padding):

* ``log_pi`` (S, K): log initial-mode probabilities of every sequence,
* a transition description: ``DenseTransitions(log_A (M, K, K), a_idx (n_transitions,))``
  (M = 1: stationary; one matrix per sequence or per step otherwise), or
  ``EntryExitTransitions(log_e, log_init)`` (n_transitions, K) each, whose matrix
  A_t = diag(1 - e_t) + e_t init_t^T is never formed (O(K) per step),
* ``log_lik`` (T_total, K): per-step log emission likelihoods log b_k(x_t),
* ``lengths`` (S,): the sequence lengths T_s >= 1.

Forward messages are normalised at every step (the log normalisers sum to the
log-likelihood), so nothing underflows on sequences of any length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from contacthmm.errors import ModelError


def _offsets(lengths) -> np.ndarray:
    lengths = np.asarray(lengths, dtype=np.int64)
    if lengths.ndim != 1 or lengths.size == 0:
        raise ModelError("lengths must be a non-empty 1-D array of sequence lengths")
    if np.any(lengths < 1):
        raise ModelError(f"every sequence needs at least one step; got lengths {lengths[lengths < 1][:5]}")
    return np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)


@dataclass(frozen=True)
class DenseTransitions:
    """A stack of log transition matrices and the matrix used at each transition.

    Parameters
    ----------
    log_A : array (M, K, K)
        ``log_A[m, i, j] = log p(rho_t+1 = j | rho_t = i)`` under matrix m (rows normalised).
    a_idx : int array (n_transitions,)
        Matrix used by each transition row (``sum(lengths) - n_sequences`` rows).
    xi_idx : int array (n_transitions,) or None
        Slot into which each transition's pairwise marginal is summed by
        ``expected_counts``; defaults to ``a_idx`` (counts per matrix).
    n_slots : int or None
        Number of slots (defaults to M).

    The engine tells the two descriptions apart by their ``structure`` (``"dense"``,
    ``"entry-exit"``), not by their class.
    """

    structure: ClassVar[str] = "dense"
    log_A: np.ndarray
    a_idx: np.ndarray
    xi_idx: np.ndarray | None = None
    n_slots: int | None = None

    @staticmethod
    def stationary(log_A: np.ndarray, lengths) -> "DenseTransitions":
        """One (K, K) matrix for every transition of every sequence (``a_idx`` is a read-only
        broadcast of one 0: no n_transitions array is made or scanned every EM iteration)."""
        n_tr = int(np.sum(lengths)) - len(lengths)
        return DenseTransitions(np.asarray(log_A, float)[None], np.broadcast_to(np.zeros(1, dtype=np.int64), (n_tr,)))

    @staticmethod
    def per_sequence(log_A: np.ndarray, seq_matrix: np.ndarray, lengths) -> "DenseTransitions":
        """Matrix ``seq_matrix[s]`` of the stack ``log_A`` (M, K, K) for sequence s."""
        lengths = np.asarray(lengths, dtype=np.int64)
        idx = np.repeat(np.asarray(seq_matrix, dtype=np.int64), lengths - 1)
        return DenseTransitions(np.asarray(log_A, float), idx)

    @staticmethod
    def per_step(log_A: np.ndarray) -> "DenseTransitions":
        """A separate matrix for every transition row: ``log_A`` is (n_transitions, K, K)."""
        log_A = np.asarray(log_A, float)
        return DenseTransitions(log_A, np.arange(log_A.shape[0], dtype=np.int64))


@dataclass(frozen=True)
class EntryExitTransitions:
    """Entry-exit transitions A_t = diag(1 - e_t) + e_t init_t^T.

    Parameters
    ----------
    log_e : array (n_transitions, K)
        log p(eps_t = 1 | rho_t = i, phi_t+1): log termination probability of mode i.
    log_init : array (n_transitions, K)
        log p(rho_t+1 = j | eps_t = 1, phi_t+1): log initiation probability (rows normalised).
    log_stay : array (n_transitions, K) or None
        log(1 - e); pass it when it is known more precisely than ``log1p(-exp(log_e))``.
    """

    structure: ClassVar[str] = "entry-exit"
    log_e: np.ndarray
    log_init: np.ndarray
    log_stay: np.ndarray | None = None

    def stay(self) -> np.ndarray:
        if self.log_stay is not None:
            return self.log_stay
        with np.errstate(divide="ignore"):
            return np.log1p(-np.exp(self.log_e))

    def dense(self) -> DenseTransitions:
        """The same transitions as a (n_transitions, K, K) stack (for tests and Viterbi)."""
        K = self.log_e.shape[1]
        A = np.exp(self.log_e)[:, :, None] * np.exp(self.log_init)[:, None, :]
        A[:, np.arange(K), np.arange(K)] += np.exp(self.stay())
        with np.errstate(divide="ignore"):
            return DenseTransitions.per_step(np.log(A))


@dataclass(frozen=True)
class Posterior:
    """Result of the E-step over a batch of sequences.

    Attributes
    ----------
    log_likelihood : array (S,)
        log p(x_1:T_s) of every sequence.
    gamma : array (T_total, K)
        Smoothed marginals p(rho_t = k | x_1:T).
    filtered : array (T_total, K)
        Filtered marginals p(rho_t = k | x_1:t) (``log_filter`` gives their logarithm).
    counts : array (n_slots, K, K) or None
        Expected transition counts summed per slot (dense transitions).
    q_term, q_init : arrays (n_transitions, K) or None
        Entry-exit statistics: p(rho_t = i, eps_t = 1 | data) and
        p(eps_t = 1, rho_t+1 = j | data).
    lengths : array (S,)
    """

    log_likelihood: np.ndarray
    gamma: np.ndarray
    filtered: np.ndarray
    lengths: np.ndarray
    counts: np.ndarray | None = None
    q_term: np.ndarray | None = None
    q_init: np.ndarray | None = None

    @property
    def log_filter(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.filtered)

    @property
    def total_log_likelihood(self) -> float:
        return float(np.sum(self.log_likelihood))

    @property
    def first_gamma(self) -> np.ndarray:
        """p(rho_1 = k | data) of every sequence, (S, K)."""
        return self.gamma[_offsets(self.lengths)[:-1]]


def _is_entry_exit(transitions) -> bool:
    """Whether a transition description has the entry-exit structure (else it is dense)."""
    return getattr(transitions, "structure", None) == EntryExitTransitions.structure


def _check(log_pi, log_lik, lengths):
    log_lik = np.ascontiguousarray(log_lik, dtype=float)
    offsets = _offsets(lengths)
    if log_lik.ndim != 2 or log_lik.shape[0] != offsets[-1]:
        raise ModelError(f"log_lik must be (sum(lengths)={offsets[-1]}, K), got {log_lik.shape}")
    log_pi = np.ascontiguousarray(log_pi, dtype=float)
    if log_pi.shape != (len(offsets) - 1, log_lik.shape[1]):
        raise ModelError(f"log_pi must be (n_sequences, K)={(len(offsets) - 1, log_lik.shape[1])}, got {log_pi.shape}")
    if np.any(np.isnan(log_lik)) or np.any(np.isnan(log_pi)):
        raise ModelError("NaN in the log-likelihoods or log initial probabilities given to the engine")
    return log_pi, log_lik, offsets


def _dense_arrays(trans: DenseTransitions, n_tr: int, K: int):
    log_A = np.ascontiguousarray(trans.log_A, dtype=float)
    a_idx = np.ascontiguousarray(trans.a_idx, dtype=np.int64)
    if log_A.ndim != 3 or log_A.shape[1:] != (K, K):
        raise ModelError(f"log_A must be (M, {K}, {K}), got {log_A.shape}")
    if a_idx.shape != (n_tr,):
        raise ModelError(f"a_idx must have one entry per transition ({n_tr}), got {a_idx.shape}")
    if n_tr and (a_idx.min() < 0 or a_idx.max() >= log_A.shape[0]):
        raise ModelError("a_idx refers to a transition matrix that does not exist")
    return log_A, a_idx


def _ee_arrays(trans: EntryExitTransitions, n_tr: int, K: int):
    arrs = []
    for name, a in (("log_e", trans.log_e), ("log_stay", trans.stay()), ("log_init", trans.log_init)):
        a = np.ascontiguousarray(a, dtype=float)
        if a.shape != (n_tr, K):
            raise ModelError(f"{name} must be (n_transitions={n_tr}, K={K}), got {a.shape}")
        arrs.append(a)
    return arrs


def forward(log_pi, transitions, log_lik, lengths):
    """Filtered log marginals and the per-step log normalisers.

    Returns
    -------
    log_filter : array (T_total, K)
        log p(rho_t | x_1:t).
    log_c : array (T_total,)
        log p(x_t | x_1:t-1); summing over a sequence's rows gives its log-likelihood.
    """
    post, log_c = _scaled_pass(log_pi, transitions, log_lik, lengths, do_backward=False, return_log_c=True)
    return post.log_filter, log_c


def _per_sequence_sum(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return np.add.reduceat(values, offsets[:-1]) if values.size else np.zeros(len(offsets) - 1)


def log_likelihood(log_pi, transitions, log_lik, lengths) -> np.ndarray:
    """log p(x_1:T_s) of every sequence, (S,) (forward pass only)."""
    return _scaled_pass(log_pi, transitions, log_lik, lengths, do_backward=False).log_likelihood


def _rows_of(offsets: np.ndarray, seqs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step rows and transition rows of the sequences ``seqs``."""
    rows = np.concatenate([np.arange(offsets[s], offsets[s + 1]) for s in seqs])
    trows = np.concatenate([np.arange(offsets[s] - s, offsets[s + 1] - s - 1) for s in seqs])
    return rows, trows.astype(np.int64)


def _smooth_log_space(log_pi, transitions, log_lik, offsets):
    """The pure log-space E-step (exact fallback of the scaled kernels)."""
    from contacthmm.engine import kernels

    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    K = log_lik.shape[1]
    if _is_entry_exit(transitions):
        log_e, log_stay, log_init = _ee_arrays(transitions, n_tr, K)
        la, lc = kernels.ee_forward(log_pi, log_e, log_stay, log_init, log_lik, offsets)
        lb = kernels.ee_backward(log_e, log_stay, log_init, log_lik, lc, offsets)
        extra = kernels.ee_termination_stats(log_e, log_stay, log_init, log_lik, la, lb, lc, offsets)
    else:
        log_A, a_idx = _dense_arrays(transitions, n_tr, K)
        la, lc = kernels.dense_forward(log_pi, log_A, a_idx, log_lik, offsets)
        lb = kernels.dense_backward(log_A, a_idx, log_lik, lc, offsets)
        per_step = np.arange(n_tr, dtype=np.int64)
        extra = (kernels.dense_pairwise(log_A, a_idx, log_lik, la, lb, lc, offsets, per_step, n_tr),)
    log_gamma = la + lb
    log_gamma -= np.logaddexp.reduce(log_gamma, axis=1, keepdims=True)
    return np.exp(la), lc, np.exp(log_gamma), extra


def _subset_transitions(transitions, trows):
    if _is_entry_exit(transitions):
        return EntryExitTransitions(transitions.log_e[trows], transitions.log_init[trows],
                                    None if transitions.log_stay is None else transitions.log_stay[trows])
    return DenseTransitions(transitions.log_A, np.asarray(transitions.a_idx)[trows])


def smooth(log_pi, transitions, log_lik, lengths) -> Posterior:
    """E-step: smoothed marginals, transition statistics and log-likelihoods.

    For ``DenseTransitions`` the expected transition counts
    sum_t p(rho_t = i, rho_t+1 = j | data) are summed into slots ``xi_idx`` (default: one slot per
    matrix).  For ``EntryExitTransitions`` the termination statistics ``q_term``/``q_init`` are
    returned instead (O(K) per step).

    The recursion runs on per-step normalised probabilities (see ``kernels_scaled``); a
    sequence that under- or overflows there is recomputed in pure log space.
    """
    return _scaled_pass(log_pi, transitions, log_lik, lengths, do_backward=True)


@dataclass
class _CountPlan:
    """Where the expected transition counts of dense transitions are summed.

    ``per_sequence``: every sequence uses one slot (stationary, per mass), so the kernel sums
    counts per sequence (``seq_slot[s]``, for the sequences ``has_transition``); otherwise it
    returns them per transition row and they are summed into ``xi_idx``.
    """

    xi_idx: np.ndarray
    n_slots: int
    per_sequence: bool
    seq_slot: np.ndarray
    has_transition: np.ndarray


def _count_plan(transitions: DenseTransitions, offsets: np.ndarray, n_matrices: int) -> _CountPlan:
    n_seq = len(offsets) - 1
    n_tr = int(offsets[-1]) - n_seq
    lengths = np.diff(offsets)
    xi_idx = (np.ascontiguousarray(transitions.a_idx, dtype=np.int64) if transitions.xi_idx is None
              else np.ascontiguousarray(transitions.xi_idx, dtype=np.int64))
    n_slots = n_matrices if transitions.n_slots is None else int(transitions.n_slots)
    if xi_idx.shape != (n_tr,) or (n_tr and (xi_idx.min() < 0 or xi_idx.max() >= n_slots)):
        raise ModelError("xi_idx must give a slot in [0, n_slots) for every transition")
    tr_first = offsets[:-1] - np.arange(n_seq)
    has = lengths > 1
    seq_slot = np.zeros(n_seq, dtype=np.int64)
    seq_slot[has] = xi_idx[tr_first[has]]
    per_sequence = _constant_per_sequence(xi_idx, seq_slot, tr_first, has, n_tr)
    return _CountPlan(xi_idx, n_slots, per_sequence, seq_slot, has)


def _constant_per_sequence(idx: np.ndarray, value: np.ndarray, tr_first: np.ndarray, has: np.ndarray,
                           n_tr: int) -> bool:
    """Whether every transition row of sequence s has ``idx == value[s]``: the test
    ``array_equal(repeat(value, lengths - 1), idx)`` by the per-sequence minimum and maximum
    (reductions over each sequence's rows), without an (n_transitions,) array per E-step."""
    if idx.shape != (n_tr,):
        return False
    if n_tr == 0:
        return True
    starts = tr_first[has]
    return bool(np.array_equal(np.minimum.reduceat(idx, starts), value[has])
                and np.array_equal(np.maximum.reduceat(idx, starts), value[has]))


@dataclass
class _ScaledRun:
    """Outputs of one scaled kernel run: per-step arrays, transition statistics, failures."""

    alpha: np.ndarray
    log_c: np.ndarray
    gamma: np.ndarray
    failed: np.ndarray
    q_term: np.ndarray | None = None
    q_init: np.ndarray | None = None
    counts_raw: np.ndarray | None = None
    plan: _CountPlan | None = None


def _run_entry_exit(log_pi, transitions, log_lik, offsets, do_backward: bool, parallel: bool) -> _ScaledRun:
    from contacthmm.engine import kernels_scaled

    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    log_e, log_stay, log_init = _ee_arrays(transitions, n_tr, log_lik.shape[1])
    kernel = kernels_scaled.ee_smooth if parallel else kernels_scaled.ee_smooth_serial
    alpha, lc, gamma, q_term, q_init, failed = kernel(log_pi, log_e, log_stay, log_init, log_lik, offsets,
                                                      do_backward)
    return _ScaledRun(alpha, lc, gamma, failed, q_term=q_term, q_init=q_init)


def _run_dense(log_pi, transitions, log_lik, offsets, do_backward: bool, parallel: bool) -> _ScaledRun:
    from contacthmm.engine import kernels_scaled

    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    log_A, a_idx = _dense_arrays(transitions, n_tr, log_lik.shape[1])
    plan = _count_plan(transitions, offsets, log_A.shape[0])
    kernel = kernels_scaled.dense_smooth if parallel else kernels_scaled.dense_smooth_serial
    alpha, lc, gamma, counts_raw, failed = kernel(log_pi, np.exp(log_A), a_idx, log_lik, offsets,
                                                  not plan.per_sequence, do_backward)
    return _ScaledRun(alpha, lc, gamma, failed, counts_raw=counts_raw, plan=plan)


def _recompute_failed(run: _ScaledRun, log_pi, transitions, log_lik, offsets) -> None:
    """Overwrite, in place, the results of the sequences whose scaled recursion under- or
    overflowed with the pure log-space results."""
    lengths = np.diff(offsets)
    bad = np.flatnonzero(run.failed)
    rows, trows = _rows_of(offsets, bad)
    sub_off = np.concatenate([[0], np.cumsum(lengths[bad])]).astype(np.int64)
    fa, fc, fg, fx = _smooth_log_space(log_pi[bad], _subset_transitions(transitions, trows), log_lik[rows], sub_off)
    run.alpha[rows], run.log_c[rows], run.gamma[rows] = fa, fc, fg
    if run.plan is None:
        run.q_term[trows], run.q_init[trows] = fx
    elif not run.plan.per_sequence:
        run.counts_raw[trows] = fx[0]
    else:
        run.counts_raw[bad] = [fx[0][sub_off[i] - i: sub_off[i + 1] - i - 1].sum(0) for i in range(len(bad))]


def _slot_counts(run: _ScaledRun, K: int) -> np.ndarray:
    """The kernel's per-sequence or per-row counts summed into their slots, (n_slots, K, K)."""
    plan = run.plan
    n_tr = len(plan.xi_idx)
    if plan.per_sequence:
        # bincount adds the weights in sequence order, as np.add.at does (the same sums bit for
        # bit), at a fraction of add.at's per-element cost
        if plan.n_slots == 1:
            # a sum over axis 0 adds the rows in order, as bincount does: the same bits, without
            # K^2 passes
            has = plan.has_transition
            return (run.counts_raw if has.all() else run.counts_raw[has]).sum(axis=0, keepdims=True)
        slot = plan.seq_slot[plan.has_transition]
        raw = run.counts_raw[plan.has_transition].reshape(len(slot), K * K)
        counts = np.empty((plan.n_slots, K * K))
        for c in range(K * K):
            counts[:, c] = np.bincount(slot, weights=raw[:, c], minlength=plan.n_slots)
        return counts.reshape(plan.n_slots, K, K)
    if plan.n_slots == n_tr and np.array_equal(plan.xi_idx, np.arange(n_tr)):
        return run.counts_raw
    counts = np.zeros((plan.n_slots, K, K))
    np.add.at(counts, plan.xi_idx, run.counts_raw)
    return counts


def _scaled_pass(log_pi, transitions, log_lik, lengths, do_backward: bool, return_log_c: bool = False):
    """Validate, run the scaled kernel, recompute failed sequences in log space, aggregate."""
    from contacthmm.engine import kernels_scaled

    log_pi, log_lik, offsets = _check(log_pi, log_lik, lengths)
    parallel = int(offsets[-1]) >= kernels_scaled.PARALLEL_MIN_STEPS and len(offsets) > 2
    run_kernel = _run_entry_exit if _is_entry_exit(transitions) else _run_dense
    run = run_kernel(log_pi, transitions, log_lik, offsets, do_backward, parallel)
    if np.any(run.failed):
        _recompute_failed(run, log_pi, transitions, log_lik, offsets)
    extra = (dict(q_term=run.q_term, q_init=run.q_init) if run.plan is None
             else dict(counts=_slot_counts(run, log_lik.shape[1])))
    post = Posterior(log_likelihood=_per_sequence_sum(run.log_c, offsets), gamma=run.gamma, filtered=run.alpha,
                     lengths=np.diff(offsets), **extra)
    return (post, run.log_c) if return_log_c else post


def pairwise_marginals(log_pi, transitions, log_lik, lengths) -> np.ndarray:
    """p(rho_t = i, rho_t+1 = j | data) for every transition row, (n_transitions, K, K)."""
    log_pi, log_lik, offsets = _check(log_pi, log_lik, lengths)
    if _is_entry_exit(transitions):
        transitions = transitions.dense()
    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    per_step = DenseTransitions(transitions.log_A, transitions.a_idx, np.arange(n_tr, dtype=np.int64), n_tr)
    return smooth(log_pi, per_step, log_lik, lengths).counts


def viterbi(log_pi, transitions, log_lik, lengths):
    """Most probable mode sequence of every sequence.

    Returns
    -------
    path : int array (T_total,)
        argmax over rho_1:T of p(rho_1:T | x_1:T), concatenated like ``log_lik``.
    log_prob : array (S,)
        log p(x_1:T, rho*_1:T) of the best path.
    """
    from contacthmm.engine import kernels

    log_pi, log_lik, offsets = _check(log_pi, log_lik, lengths)
    if _is_entry_exit(transitions):
        transitions = transitions.dense()
    n_tr = int(offsets[-1]) - (len(offsets) - 1)
    log_A, a_idx = _dense_arrays(transitions, n_tr, log_lik.shape[1])
    return kernels.dense_viterbi(log_pi, log_A, a_idx, log_lik, offsets)


def split(values: np.ndarray, lengths) -> list[np.ndarray]:
    """Split a concatenated per-step array back into one array per sequence."""
    return np.split(values, _offsets(lengths)[1:-1])
