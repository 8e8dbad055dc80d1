"""Mass estimation (Kroemer & Peters 2017, Section III-F), offline, continuous and online.

MAP over candidate masses with a uniform prior:

    m* = argmax_m  p(s_1:N+1, a_1:N | m) p(m),

where p(s, a | m) marginalises the modes by the forward pass.  If several candidates have
equal posteriors (within ``TIE_LOG_TOLERANCE``), their average is the estimate (the paper's
rule).  ``estimate_mass_continuous`` maximises the same likelihood over an interval (the
paper mentions this for the STARHMMs and does not do it) and warns
(:class:`MassAtBoundWarning`) about estimates on an end of the interval, where the most likely
mass may lie outside it; :class:`OnlineMassEstimator` updates the posterior over the candidates
after every new sample, as a control loop needs.  :func:`plug_in_masses` gives trajectories
without a known mass their MAP mass, for the uses that need one mass per trajectory
(segmentation, decoding).
"""

from __future__ import annotations

from dataclasses import dataclass

import warnings

import numpy as np

from contacthmm.errors import ContactHMMWarning, DataError
from contacthmm.inference.online import SwitchingFilter, log_normalize
from contacthmm.logspace import logsumexp

#: Two candidate masses whose log posteriors differ by less than this (nats) are a tie.
TIE_LOG_TOLERANCE = 1e-9

#: Grid points of the coarse search that brackets the continuous estimate.
CONTINUOUS_GRID_POINTS = 41

#: Tolerance (kg) of the continuous search (scipy's bounded search stops this close to the optimum).
CONTINUOUS_XATOL = 1e-4

#: A continuous estimate within this many times the search's ``xatol`` of an end of the interval
#: sits on it: the bounded search stops that close to an end when the optimum lies beyond it.
BOUND_XATOLS = 2.0


class MassAtBoundWarning(ContactHMMWarning):
    """Continuous mass estimates sit on an end of the searched interval: widen the interval."""


@dataclass(frozen=True)
class MassEstimate:
    """MAP mass estimates of a set of trajectories.

    Attributes
    ----------
    trajectory_ids : list of str
    candidates : array (C,)
    log_posterior : array (S, C)
        log p(m_c | s, a) (normalised over the candidates; uniform prior unless given).
    mass_map : array (S,)
        The MAP estimate (ties averaged).
    mass_true : array (S,)
        The trajectories' own masses (NaN where unknown).
    """

    trajectory_ids: list
    candidates: np.ndarray
    log_posterior: np.ndarray
    mass_map: np.ndarray
    mass_true: np.ndarray

    @property
    def rmse(self) -> float:
        """RMSE between estimates and true masses over the trajectories with a known mass."""
        return mass_rmse(self.mass_map, self.mass_true)


def mass_rmse(estimates, truth) -> float:
    """sqrt(mean((m_hat - m)^2)) over the entries where the true mass is known."""
    est, tru = np.asarray(estimates, float), np.asarray(truth, float)
    ok = np.isfinite(tru)
    if not np.any(ok):
        raise DataError("no trajectory has a known mass: the RMSE is undefined")
    return float(np.sqrt(np.mean((est[ok] - tru[ok]) ** 2)))


def map_with_ties(log_posterior: np.ndarray, candidates: np.ndarray,
                  tolerance: float = TIE_LOG_TOLERANCE) -> np.ndarray:
    """MAP candidate of every row of (S, C) log posteriors; ties (within ``tolerance``) averaged."""
    lp = np.asarray(log_posterior, float)
    tie = lp >= lp.max(axis=1, keepdims=True) - tolerance
    return (tie * np.asarray(candidates, float)[None]).sum(axis=1) / tie.sum(axis=1)


def _check_candidates(candidates) -> np.ndarray:
    c = np.asarray(candidates, float).ravel()
    if c.size == 0 or np.any(~np.isfinite(c)) or np.any(c < 0):
        raise DataError(f"candidate masses must be finite, non-negative and at least one; got {candidates!r}")
    return c


def mass_log_likelihoods(model, trajectories, candidates) -> np.ndarray:
    """log p(s, a | m_c) of every trajectory at every candidate, (S, C)."""
    from contacthmm.data.trajectory import trajectory_list

    trajs = trajectory_list(trajectories)
    c = _check_candidates(candidates)
    model.check_sample_rate(trajs, "mass estimation", stacklevel=3)
    return np.column_stack([model._log_likelihood(trajs, mass=m) for m in c])


def estimate_mass(model, trajectories, candidates, *, log_prior=None) -> MassEstimate:
    """MAP mass of every trajectory among ``candidates`` (uniform prior by default)."""
    from contacthmm.data.trajectory import trajectory_list

    trajs = trajectory_list(trajectories)
    c = _check_candidates(candidates)
    ll = mass_log_likelihoods(model, trajs, c)
    if log_prior is not None:
        ll = ll + np.asarray(log_prior, float)[None]
    lp = ll - logsumexp(ll, axis=1, keepdims=True)
    truth = np.array([np.nan if t.mass is None else t.mass for t in trajs])
    return MassEstimate([t.id for t in trajs], c, lp, map_with_ties(lp, c), truth)


def estimate_mass_continuous(model, trajectories, bounds, *, grid_points: int = CONTINUOUS_GRID_POINTS,
                             xatol: float = CONTINUOUS_XATOL) -> np.ndarray:
    """Maximum-likelihood mass of every trajectory over an interval, (S,).

    A coarse grid of ``grid_points`` masses brackets the best value (the likelihood in m can be
    multi-modal), then a bounded scalar search (scipy) refines it to ``xatol`` kg.

    Warns
    -----
    MassAtBoundWarning
        Once per end of ``bounds`` that estimates sit on (within ``BOUND_XATOLS * xatol`` kg,
        :func:`bound_counts`; a lower bound of 0 kg excepted): the most likely mass may lie
        outside the interval.
    """
    from scipy.optimize import minimize_scalar

    from contacthmm.data.trajectory import trajectory_list

    lo, hi = (float(b) for b in bounds)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise DataError(f"mass bounds must satisfy 0 <= low < high, got {bounds!r}")
    trajs = trajectory_list(trajectories)
    grid = np.linspace(lo, hi, int(grid_points))
    ll = mass_log_likelihoods(model, trajs, grid)
    out = np.empty(len(trajs))
    step = grid[1] - grid[0]
    for s, t in enumerate(trajs):
        g = int(np.argmax(ll[s]))
        a, b = max(lo, grid[g] - step), min(hi, grid[g] + step)
        res = minimize_scalar(lambda m: -float(model._log_likelihood([t], mass=m)[0]), bounds=(a, b),
                              method="bounded", options={"xatol": xatol})
        out[s] = res.x if -res.fun >= ll[s, g] else grid[g]
    for message in bound_messages(out, (lo, hi), BOUND_XATOLS * xatol):
        warnings.warn(message, MassAtBoundWarning, stacklevel=2)
    return out


def bound_counts(estimates, bounds, tolerance: float = BOUND_XATOLS * CONTINUOUS_XATOL) -> tuple[int, int]:
    """How many estimates sit on the lower and on the upper end of ``bounds`` (within ``tolerance`` kg)."""
    est = np.asarray(estimates, float)
    lo, hi = (float(b) for b in bounds)
    return int(np.sum(np.abs(est - lo) <= tolerance)), int(np.sum(np.abs(est - hi) <= tolerance))


def bound_messages(estimates, bounds, tolerance: float = BOUND_XATOLS * CONTINUOUS_XATOL) -> list[str]:
    """One sentence per end of ``bounds`` that estimates sit on (what :class:`MassAtBoundWarning` says).

    A lower bound of 0 kg is never reported: a mass cannot be negative, so there is nothing to widen.
    """
    n = len(np.asarray(estimates).reshape(-1))
    out = []
    for side, b, count in zip(("lower", "upper"), bounds, bound_counts(estimates, bounds, tolerance)):
        if count and not (side == "lower" and float(b) <= 0.0):
            out.append(f"{count} of {n} estimates sit on the {side} bound {float(b):g} kg of the mass interval: the "
                       f"most likely mass may lie {'below' if side == 'lower' else 'above'} it; widen the interval")
    return out


def plug_in_masses(model, trajectories, candidates) -> tuple[np.ndarray, np.ndarray]:
    """One mass per trajectory: its own where known, else its MAP mass among ``candidates``.

    For uses that need a single mass per trajectory (segmentation, decoding, filtering).  The
    estimate is :func:`estimate_mass`'s MAP with ties averaged, except for a model whose
    transitions exist only at its training masses (ARHMM-MassDep), which gets the most probable
    candidate itself (the first of tied ones).

    Returns
    -------
    masses : array (S,)
    estimated : bool array (S,)
        True where the mass was estimated.
    """
    from contacthmm.data.trajectory import trajectory_list

    trajs = trajectory_list(trajectories)
    masses = np.array([np.nan if t.mass is None else float(t.mass) for t in trajs])
    estimated = ~np.isfinite(masses)
    if np.any(estimated):
        todo = [t for t, e in zip(trajs, estimated) if e]
        est = estimate_mass(model, todo, candidates)
        if model.known_masses() is not None:  # only the training settings: the most probable of them
            masses[estimated] = est.candidates[np.argmax(est.log_posterior, axis=1)]
        else:
            masses[estimated] = est.mass_map
        if not np.all(np.isfinite(masses)):
            bad = todo[int(np.flatnonzero(~np.isfinite(masses[estimated]))[0])].id
            raise DataError(f"the model gives no finite likelihood for trajectory {bad!r} at any candidate mass: its "
                            "values are outside what the model can represent (check the data's units)")
    return masses, estimated


class OnlineMassEstimator:
    """Posterior over candidate masses, updated sample by sample (for a control loop).

    Runs one forward filter per candidate (:class:`contacthmm.inference.online.SwitchingFilter`,
    the engine's filter step of :mod:`contacthmm.engine.filter_step`): the candidate's
    log-likelihood grows by the step's log normaliser log c_t(m), and

        p(m | s_1:t+1, a_1:t) ∝ p(m) prod_t c_t(m).

    A step costs O(K) per candidate for STARHMM-EE (its rank-one structure), O(K^2) for the
    dense transitions of the other models, all candidates in one compiled call.  After the last
    sample of a trajectory the posterior equals :func:`estimate_mass`'s.

    Parameters
    ----------
    model : SwitchingModel (fitted)
    candidates : array (C,)
        Candidate masses (finite, non-negative).
    log_prior : array (C,), optional
        log p(m) of the candidates (default uniform).

    Raises
    ------
    DataError
        From ``reset``/``step`` for a wrongly shaped, non-finite or overflowing input, or a
        sample that no mode explains; the estimator's state is then unchanged.
    ModelError
        From ``step``/``posterior``/``estimate`` called before ``reset``.

    Examples
    --------
    >>> est = OnlineMassEstimator(model, [0.1, 0.6, 1.1])      # doctest: +SKIP
    >>> est.reset(state_1, command_1)                          # doctest: +SKIP
    >>> for state, action in stream:                           # doctest: +SKIP
    ...     posterior = est.step(state, action)   # state s_t+1 observed after action a_t
    """

    def __init__(self, model, candidates, *, log_prior=None, compiled: bool = True):
        self.candidates = _check_candidates(candidates)
        C = len(self.candidates)
        if log_prior is None:
            self.log_prior = np.zeros(C)
        else:
            self.log_prior = np.asarray(log_prior, float).reshape(-1)
            if self.log_prior.shape != (C,) or np.any(np.isnan(self.log_prior)) or np.any(self.log_prior == np.inf):
                raise DataError(f"log_prior must be {C} numbers (one per candidate), none NaN or +inf")
        self.model = model
        self.filter_ = SwitchingFilter(model, self.candidates, compiled=compiled)

    @property
    def reset_called(self) -> bool:
        return self.filter_.reset_called

    @property
    def n_steps_(self) -> int:
        self.filter_._require_reset("n_steps_")
        return self.filter_.n_steps_

    def reset(self, state, command=None) -> np.ndarray:
        """Start a new trajectory at state s_1 (D,) and commands (Cc,) at step 1; returns the prior (C,)."""
        self.filter_.reset(state, command)
        return self.posterior()

    def log_posterior(self) -> np.ndarray:
        """Current log posterior over the candidates, (C,) (finite where the posterior underflows)."""
        self.filter_._require_reset("log_posterior()")
        out = np.empty(len(self.candidates))
        log_normalize(self.filter_.log_likelihood_ + self.log_prior, out)
        return out

    def posterior(self) -> np.ndarray:
        """Current posterior over the candidates, (C,)."""
        return np.exp(self.log_posterior())

    def estimate(self) -> float:
        """Current MAP estimate (ties averaged)."""
        self.filter_._require_reset("estimate()")
        lp = self.filter_.log_likelihood_ + self.log_prior
        return float(map_with_ties(lp[None], self.candidates)[0])

    def step(self, state, action) -> np.ndarray:
        """Take s_t+1 (D,) observed after action a_t (A,); returns the posterior over the candidates (C,)."""
        self.filter_.step(state, action)
        return self.posterior()
