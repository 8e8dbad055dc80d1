"""One log-space forward-filter step: the online half of the engine.

Every online filter of contacthmm (:class:`contacthmm.inference.OnlineMassEstimator`,
:class:`contacthmm.inference.OnlineModeFilter`, :class:`contacthmm.lfd.GMRaPolicy`) advances
n independent chains (one per candidate mass, or one) by this step.  With the normalised filter
log alpha_t-1(i) = log p(rho_t-1 = i | data up to t-1) (rows (n, K)) and the new step's log
emission likelihoods log b_t(j):

    prediction (dense)       log p_t(j) = log sum_i alpha_t-1(i) A_t[i, j]                     O(K^2)
    prediction (entry-exit)  log p_t(j) = log[ alpha_t-1(j) (1 - e_t,j)
                                               + init_t,j sum_i alpha_t-1(i) e_t,i ]            O(K)
    first step               log p_1(j) = log pi(j)
    update                   log c_t = log sum_j p_t(j) b_t(j),
                             log alpha_t(j) = log p_t(j) + log b_t(j) - log c_t

and the log normalisers log c_t add up to the log-likelihood of the data so far.  The
entry-exit form is the one the transition part gives (``log_transitions_at``), so its matrix
diag(1 - e) + e init^T is never formed.  Everything is a log-sum-exp: nothing underflows.

The row functions (``predict_dense_row``, ``predict_entry_exit_row``, ``update_row``) are
numba functions that compiled callers (the GMRa kernel, the compiled switching-model step of
:mod:`contacthmm.inference.online`) call directly; :func:`filter_step` is the array API.

A step whose normaliser is not finite (every mode impossible, or NaN from the inputs) reports it
instead of writing NaN: callers raise and keep their state.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.messages import DenseTransitions, EntryExitTransitions
from contacthmm.errors import DataError, ModelError

_NEG_INF = -np.inf


@njit(cache=True)
def predict_dense_row(log_alpha, log_A, out):
    """out[j] = log sum_i exp(log_alpha[i] + log_A[i, j]) for (K,) log_alpha, (K, K) log_A."""
    K = log_alpha.shape[0]
    for j in range(K):
        m = _NEG_INF
        for i in range(K):
            v = log_alpha[i] + log_A[i, j]
            if v > m:
                m = v
        if m == _NEG_INF:
            out[j] = _NEG_INF
            continue
        acc = 0.0
        for i in range(K):
            v = log_alpha[i] + log_A[i, j]
            if v > _NEG_INF:
                acc += np.exp(v - m)
        out[j] = m + np.log(acc)


@njit(cache=True)
def predict_entry_exit_row(log_alpha, log_e, log_stay, log_init, out):
    """out[j] = log[alpha_j (1 - e_j) + init_j sum_i alpha_i e_i], all (K,) logs, O(K)."""
    K = log_alpha.shape[0]
    m = _NEG_INF
    for i in range(K):
        v = log_alpha[i] + log_e[i]
        if v > m:
            m = v
    leave = _NEG_INF
    if m > _NEG_INF:
        acc = 0.0
        for i in range(K):
            v = log_alpha[i] + log_e[i]
            if v > _NEG_INF:
                acc += np.exp(v - m)
        leave = m + np.log(acc)
    for j in range(K):
        a = log_alpha[j] + log_stay[j]
        b = leave + log_init[j]
        if a == _NEG_INF:
            out[j] = b
        elif b == _NEG_INF:
            out[j] = a
        elif a > b:
            out[j] = a + np.log1p(np.exp(b - a))
        else:
            out[j] = b + np.log1p(np.exp(a - b))


@njit(cache=True)
def update_row(log_pred, log_b, out):
    """Write the normalised log alpha (K,) to ``out``; return log c (not finite: nothing written)."""
    K = log_pred.shape[0]
    m = _NEG_INF
    for k in range(K):
        v = log_pred[k] + log_b[k]
        if v != v:  # NaN
            return np.nan
        if v > m:
            m = v
    if not (m > _NEG_INF and m < np.inf):
        return m
    acc = 0.0
    for k in range(K):
        v = log_pred[k] + log_b[k]
        if v > _NEG_INF:
            acc += np.exp(v - m)
    log_c = m + np.log(acc)
    for k in range(K):
        out[k] = log_pred[k] + log_b[k] - log_c
    return log_c


@njit(cache=True)
def _initial_step(log_pi, log_b, out, log_c):
    pred = np.empty(log_pi.shape[1])
    for r in range(log_pi.shape[0]):
        for k in range(log_pi.shape[1]):
            pred[k] = log_pi[r, k]
        log_c[r] = update_row(pred, log_b[r], out[r])


@njit(cache=True)
def _dense_step(log_alpha, log_A, a_idx, log_b, out, log_c):
    pred = np.empty(log_alpha.shape[1])
    for r in range(log_alpha.shape[0]):
        predict_dense_row(log_alpha[r], log_A[a_idx[r]], pred)
        log_c[r] = update_row(pred, log_b[r], out[r])


@njit(cache=True)
def _entry_exit_step(log_alpha, log_e, log_stay, log_init, log_b, out, log_c):
    pred = np.empty(log_alpha.shape[1])
    for r in range(log_alpha.shape[0]):
        predict_entry_exit_row(log_alpha[r], log_e[r], log_stay[r], log_init[r], pred)
        log_c[r] = update_row(pred, log_b[r], out[r])


def filter_step(log_alpha, transitions, log_b, log_pi=None):
    """One forward-filter step of n chains (module docstring).

    Parameters
    ----------
    log_alpha : array (n, K) or None
        Normalised log filter of the previous step; None for the first step (then ``log_pi``).
    transitions : DenseTransitions or EntryExitTransitions or None
        The transition into this step, one row per chain: ``DenseTransitions`` with ``a_idx``
        (n,) into ``log_A`` (M, K, K), or ``EntryExitTransitions`` with (n, K) arrays (what a
        transition part's ``log_transitions_at`` returns).  Unused for the first step.
    log_b : array (n, K)
        log emission likelihoods of this step.
    log_pi : array (n, K), optional
        log initial-mode probabilities (first step only).

    Returns
    -------
    log_alpha : array (n, K)
        New normalised log filter; a row whose normaliser is not finite stays -inf (see ``log_c``).
    log_c : array (n,)
        log p(this step's data | data before) of every chain; -inf where the step is impossible
        for that chain, NaN where the inputs held NaN.

    Raises
    ------
    ModelError
        For inconsistent shapes or a missing ``log_pi`` / ``transitions``.
    """
    log_b = np.ascontiguousarray(log_b, dtype=np.float64)
    if log_b.ndim != 2:
        raise ModelError(f"log_b must be (n, K), got shape {log_b.shape}")
    n, K = log_b.shape
    out = np.full((n, K), _NEG_INF)
    log_c = np.empty(n)
    if log_alpha is None:
        if log_pi is None:
            raise ModelError("the first filter step needs log_pi")
        log_pi = np.ascontiguousarray(np.broadcast_to(log_pi, (n, K)), dtype=np.float64)
        _initial_step(log_pi, log_b, out, log_c)
        return out, log_c
    log_alpha = np.ascontiguousarray(log_alpha, dtype=np.float64)
    if log_alpha.shape != (n, K):
        raise ModelError(f"log_alpha must be {(n, K)} like log_b, got {log_alpha.shape}")
    structure = getattr(transitions, "structure", None)
    if structure == DenseTransitions.structure:
        log_A = np.ascontiguousarray(transitions.log_A, dtype=np.float64)
        a_idx = np.ascontiguousarray(transitions.a_idx, dtype=np.int64)
        if log_A.ndim != 3 or log_A.shape[1:] != (K, K) or a_idx.shape != (n,):
            raise ModelError(f"dense transitions must be log_A (M, {K}, {K}) and a_idx ({n},); got "
                             f"{log_A.shape} and {a_idx.shape}")
        if np.any((a_idx < 0) | (a_idx >= log_A.shape[0])):
            raise ModelError("a_idx refers to a matrix outside log_A")
        _dense_step(log_alpha, log_A, a_idx, log_b, out, log_c)
    elif structure == EntryExitTransitions.structure:
        arrs = [np.ascontiguousarray(a, dtype=np.float64)
                for a in (transitions.log_e, transitions.stay(), transitions.log_init)]
        if any(a.shape != (n, K) for a in arrs):
            raise ModelError(f"entry-exit transitions must be ({n}, {K}) arrays")
        _entry_exit_step(log_alpha, *arrs, log_b, out, log_c)
    else:
        raise ModelError(f"transitions must be DenseTransitions or EntryExitTransitions, got "
                         f"{type(transitions).__name__}")
    return out, log_c


def check_step_result(log_c: np.ndarray, what: str = "this observation") -> None:
    """Raise DataError unless some chain explains the step (a finite normaliser, none NaN or +inf)."""
    if np.any(np.isnan(log_c)) or np.any(log_c == np.inf) or not np.any(np.isfinite(log_c)):
        raise DataError(f"{what} has zero (or non-finite) probability under every mode of the model, so the "
                        "filter cannot absorb it; check units and outliers (the filter state was left unchanged)")


__all__ = ["filter_step", "check_step_result", "predict_dense_row", "predict_entry_exit_row", "update_row"]
