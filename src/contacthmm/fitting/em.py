"""The EM iteration loop of the one EM driver (:mod:`contacthmm.fitting.driver`), shared by every model.

One loop: E-step, objective, convergence test on the relative change, M-step.  The models
supply the steps; restarts keep the run with the best final objective.

The objective (log-likelihood plus the parts' log priors) never decreases in exact EM.  A run
warns with :class:`ConvergenceWarning` when it stops at ``max_iter`` before converging, and when
the objective decreases by more than :data:`OBJECTIVE_DECREASE_TOLERANCE` (relative), which
means an M-step that does not maximise what the objective measures.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
from sklearn.exceptions import ConvergenceWarning as _SklearnConvergenceWarning

from contacthmm.errors import ModelError

#: A decrease of the EM objective larger than this, relative to max(|objective|, 1), is
#: reported: rounding in the E-step is ~1e-12 relative, while the approximate priors of some
#: parts (the emission ridge for Dy > 1, the covariance floor) may move it by ~1e-9.
OBJECTIVE_DECREASE_TOLERANCE = 1e-7


class ConvergenceWarning(_SklearnConvergenceWarning):
    """EM stopped at ``max_iter`` before converging, or its objective decreased.

    A subclass of scikit-learn's ``ConvergenceWarning``, so filters written for scikit-learn
    estimators apply to contacthmm's models as well.
    """


@dataclass
class EMRun:
    """What one EM run did."""

    history: list
    converged: bool
    n_iter: int
    seconds: float = 0.0


def converged(history: list, tol: float) -> bool:
    """|L_k - L_k-1| <= tol * max(|L_k-1|, 1): the relative change of the objective is below tol."""
    return len(history) > 1 and abs(history[-1] - history[-2]) <= tol * max(abs(history[-2]), 1.0)


def run_em(e_step: Callable, objective: Callable, m_step: Callable, *, max_iter: int, tol: float,
           non_finite: str, on_iteration: Callable | None = None, stacklevel: int = 2) -> EMRun:
    """Iterate ``post = e_step(); obj = objective(post); m_step(post)`` until convergence.

    The objective is recorded after every E-step (so ``history[-1]`` belongs to the final
    parameters when the run converged).  ``non_finite`` is the message of the ModelError raised
    when the objective is not finite; ``on_iteration(it, obj)`` reports progress; ``stacklevel``
    of the warnings counts from this function (2: its caller).
    """
    history: list[float] = []
    n_iter = 0
    warned_decrease = False
    for it in range(int(max_iter)):
        post = e_step()
        obj = float(objective(post))
        if on_iteration is not None:
            on_iteration(it, obj)
        if not np.isfinite(obj):
            raise ModelError(non_finite)
        history.append(obj)
        if not warned_decrease and decreased(history):
            warned_decrease = True
            warnings.warn(f"the EM objective decreased at iteration {it}, from {history[-2]:.10g} to {obj:.10g} "
                          f"(more than the relative tolerance {OBJECTIVE_DECREASE_TOLERANCE:g}); an M-step does "
                          "not maximise the objective it is measured by", ConvergenceWarning, stacklevel=stacklevel)
        if converged(history, tol):
            return EMRun(history, True, n_iter)
        m_step(post)
        n_iter = it + 1
    last = (f"last relative change {abs(history[-1] - history[-2]) / max(abs(history[-2]), 1.0):.3g}"
            if len(history) > 1 else f"{len(history)} iteration(s) only")
    warnings.warn(f"EM stopped at max_iter={int(max_iter)} before the relative change of the objective fell below "
                  f"tol={tol:g} ({last}); raise max_iter (or tol) if the fit matters", ConvergenceWarning,
                  stacklevel=stacklevel)
    return EMRun(history, False, n_iter)


def decreased(history: list) -> bool:
    """L_k < L_k-1 - OBJECTIVE_DECREASE_TOLERANCE * max(|L_k-1|, 1)."""
    return len(history) > 1 and history[-1] < history[-2] - OBJECTIVE_DECREASE_TOLERANCE * max(abs(history[-2]), 1.0)


def fixed_names(fixed, allowed: tuple, what: str) -> frozenset:
    """The names in a model's ``fixed`` hyper-parameter (a name or a sequence of names), checked.

    Raises
    ------
    ModelError
        ``fixed`` is not a sequence of names, or names something outside ``allowed``.
    """
    names = (fixed,) if isinstance(fixed, str) else fixed
    try:
        names = frozenset(names)
    except TypeError:
        raise ModelError(f"fixed must be a sequence of {what} names, got {fixed!r}") from None
    bad = sorted(str(n) for n in names - set(allowed))
    if bad:
        raise ModelError(f"fixed names unknown {what}s {bad}; choose among {', '.join(allowed)}")
    return names


def best_restart(runs):
    """The (parts, report) pair whose report's final objective is highest (first on ties)."""
    best = None
    for parts, report in runs:
        if best is None or report.history[-1] > best[1].history[-1]:
            best = (parts, report)
    return best
