"""The forward filter of a fitted ``SwitchingModel``, one sample at a time, for n chains at once.

:class:`SwitchingFilter` is what :class:`~contacthmm.inference.mass.OnlineMassEstimator` (one
chain per candidate mass) and :class:`~contacthmm.inference.mode_filter.OnlineModeFilter`
(one chain, the known mass) stand on.  A step takes s_t+1 observed after action a_t and applies
the engine's filter step (:mod:`contacthmm.engine.filter_step`) with

    log b_t(k) = log p_emission(s_t+1 - s_t | rho_t = k, x_t),     x_t = [m, a_t, 1] (the design's)
    transition rho_t-1 -> rho_t at phi_t = features(s_t, commands_t, m)   (p_init(. | phi_1) first)

exactly as the offline engine does for a whole trajectory, so after the last sample the chains'
log-likelihoods and filters equal ``SwitchingModel.log_likelihood`` and ``filter_proba``.

Two paths compute a step.  The *general* one asks the parts through their contract
(``log_initial_at``, ``log_transitions_at``, ``log_likelihoods``) and works for any parts.  The
*compiled* one, used when every part gives the parameters of a compiled row the step knows
(``part.row_parameters``: the registry's parts, the four models of the ARHMM paper), evaluates
the features, the transitions, the emission and the filter update of all chains in one numba
call from arrays precomputed at construction, by the parts' rows
(:mod:`contacthmm.parts.rows_gaussian`, :mod:`contacthmm.parts.rows_entry_exit`; the feature
expressions are linear, so phi is an affine map of the raw values): a control-loop step costs
microseconds instead of a hundred numpy calls.  The residual-Gaussian emission has its own step
(:func:`_compiled_step`); an emission whose row declares a row function (``"log_density"``,
such as the Student-t's or a user's part) gets a step generated from it by
:data:`ONLINE_STEP_TEMPLATE` (:mod:`contacthmm.engine.generated`); both share the transition
rows and the update (:func:`_filter_chains`).  The compiled path takes a snapshot of the model's parameters when the filter is built
(build a new filter after changing the model); tests check that both paths agree with each other
and with the offline engine.

Inputs are validated before anything changes: wrong shapes, NaN/inf, or values beyond
:data:`MAX_ABS_VALUE` (whose squares overflow) raise :class:`~contacthmm.errors.DataError` and
leave the filter as it was; so does an observation that no mode can explain.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine import generated
from contacthmm.engine.dispatch import part_row
from contacthmm.engine.filter_step import (
    check_step_result, filter_step, predict_dense_row, predict_entry_exit_row, update_row,
)
from contacthmm.errors import DataError, ModelError
from contacthmm.parts.base import Batch
from contacthmm.parts.rows_entry_exit import entry_exit_log_row, log_softmax_row
from contacthmm.parts.rows_gaussian import residual_log_density

#: Largest magnitude accepted for a state, command or action value: the square root of the
#: largest double (about 1.3e154), so that squares and products in the Gaussian densities
#: cannot overflow to inf and turn the filter into NaN.
MAX_ABS_VALUE = float(np.sqrt(np.finfo(np.float64).max))

# transition / initial kinds of the compiled step
_CONST, _SOFTMAX, _ENTRY_EXIT = 0, 1, 2


@njit(cache=True)
def _finite_within(v, bound):
    for i in range(v.shape[0]):
        if not (abs(v[i]) <= bound):  # also False for NaN
            return False
    return True


def check_values(values, n: int, what: str, names=()) -> np.ndarray:
    """``values`` as a new float (n,) array (a copy: the caller may reuse its buffer), or DataError
    naming the problem (shape, NaN/inf, range)."""
    try:
        v = np.array(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{what} must be {n} numbers, got {values!r}") from None
    if v.shape != (n,):
        if v.size == n and v.ndim > 1:
            v = v.reshape(-1)
        else:
            listed = f" ({', '.join(names)})" if names else ""
            raise DataError(f"{what} must have {n} values{listed}, got shape {np.shape(values)}")
    if not _finite_within(v, MAX_ABS_VALUE):
        if not np.all(np.isfinite(v)):
            raise DataError(f"{what} contains NaN or inf: {v.tolist()}")
        raise DataError(f"{what} has a value beyond +-{MAX_ABS_VALUE:.3g} (its square overflows): {v.tolist()}")
    return v


@njit(cache=True)
def _commit(out, log_c, log_like, new_like):
    """Status 1 (nothing usable: NaN, +inf, or no chain explains the step) or 0; on 0 writes the
    new log-likelihoods and restarts chains that cannot explain the step (-inf) uniform."""
    n, K = out.shape
    alive = False
    for r in range(n):
        v = log_c[r]
        if v != v or v == np.inf:
            return 1
        if v > -np.inf:
            alive = True
    if not alive:
        return 1
    for r in range(n):
        new_like[r] = log_like[r] + log_c[r]
        if log_c[r] == -np.inf:
            for k in range(K):
                out[r, k] = -np.log(K)
    return 0


@njit(cache=True)
def log_normalize(v, out):
    """out = v - log sum exp v for a (n,) vector with at least one finite entry."""
    m = -np.inf
    for i in range(v.shape[0]):
        if v[i] > m:
            m = v[i]
    acc = 0.0
    for i in range(v.shape[0]):
        if v[i] > -np.inf:
            acc += np.exp(v[i] - m)
    lse = m + np.log(acc)
    for i in range(v.shape[0]):
        out[i] = v[i] - lse


# -- the compiled step -------------------------------------------------------------------------
# layout of the compiled step's integer array (the parameters are one flat float array, so that
# a step passes ten arguments to numba instead of thirty: dispatch costs per argument)
_N, _K, _F, _D, _CC, _NA, _DY, _R, _INIT, _TRANS, _USE_MASS, _USE_ACTIONS, _USE_STATE = range(13)
_N_HEADER = 13
_PIECES = ("W_sc", "w_m", "f_mean", "f_scale", "log_pi_const", "theta0", "log_A_const", "theta", "theta_term",
           "theta_init", "A", "Linv", "const")


@njit(cache=True)
def _piece(P, I, i):
    return P[I[_N_HEADER + i]:I[_N_HEADER + i + 1]]


@njit(cache=True)
def _step_targets(s, s_next, I):
    """y (1, Dy): the state change s_t+1 - s_t, as one row of the 2-D array an emission row reads."""
    Dy = I[_DY]
    y = np.empty((1, Dy))
    for i in range(Dy):
        y[0, i] = s_next[i] - s[i]
    return y


@njit(cache=True)
def _regressors_row(s, a, m, I, x):
    """x[0] = the design's regressors [m, a, s, 1] of a chain of mass m (those the design uses)."""
    j = 0
    if I[_USE_MASS] != 0:
        x[0, j] = m
        j += 1
    if I[_USE_ACTIONS] != 0:
        for i in range(a.shape[0]):
            x[0, j] = a[i]
            j += 1
    if I[_USE_STATE] != 0:
        for i in range(I[_D]):
            x[0, j] = s[i]
            j += 1
    x[0, j] = 1.0


@njit(cache=True)
def _filter_chains(first, s, c, masses, P, I, log_alpha, log_b, log_like, out, log_c, new_like):
    """The transition rows, the prediction and the update of every chain (module docstring) given
    the step's emission log-likelihoods ``log_b`` (n, K); writes ``out`` (n, K), ``log_c`` (n,)
    and, on success (status 0, see :func:`_commit`), ``new_like`` (n,).

    ``P`` holds the parameters flat and ``I`` their sizes and offsets (:func:`_compiled_arrays`).
    """
    n, K, F, D, Cc = I[_N], I[_K], I[_F], I[_D], I[_CC]
    init_kind, trans_kind = I[_INIT], I[_TRANS]
    W_sc = _piece(P, I, 0).reshape((D + Cc, F))
    w_m = _piece(P, I, 1)
    f_mean = _piece(P, I, 2)
    f_scale = _piece(P, I, 3)
    log_pi_const = _piece(P, I, 4).reshape((n, K))
    theta0 = _piece(P, I, 5).reshape((K, F + 1))
    log_A_const = _piece(P, I, 6).reshape((n, K, K))
    theta = _piece(P, I, 7).reshape((K, K, F + 1))
    theta_term = _piece(P, I, 8).reshape((K, F + 1))
    theta_init = _piece(P, I, 9).reshape((K, F + 1))
    sc_phi = np.zeros(F)
    for f in range(F):
        acc = 0.0
        for i in range(D):
            acc += s[i] * W_sc[i, f]
        for i in range(Cc):
            acc += c[i] * W_sc[D + i, f]
        sc_phi[f] = acc
    phi = np.empty(F + 1)
    z = np.empty(K)
    zz = np.empty((K, K))
    log_A = np.empty((K, K))
    log_e = np.empty(K)
    log_stay = np.empty(K)
    log_init = np.empty(K)
    pred = np.empty(K)
    for ch in range(n):
        m = masses[ch]
        for f in range(F):
            phi[f] = (sc_phi[f] + m * w_m[f] - f_mean[f]) / f_scale[f]
        phi[F] = 1.0
        # prediction
        if first:
            if init_kind == _CONST:
                for k in range(K):
                    pred[k] = log_pi_const[ch, k]
            else:
                for k in range(K):
                    acc = 0.0
                    for f in range(F + 1):
                        acc += theta0[k, f] * phi[f]
                    z[k] = acc
                log_softmax_row(z, pred)
        elif trans_kind == _CONST:
            predict_dense_row(log_alpha[ch], log_A_const[ch], pred)
        elif trans_kind == _SOFTMAX:
            for i in range(K):
                for k in range(K):
                    acc = 0.0
                    for f in range(F + 1):
                        acc += theta[i, k, f] * phi[f]
                    zz[i, k] = acc
                log_softmax_row(zz[i], log_A[i])
            predict_dense_row(log_alpha[ch], log_A, pred)
        else:
            entry_exit_log_row(theta_term, theta_init, phi, z, log_e, log_stay, log_init)
            predict_entry_exit_row(log_alpha[ch], log_e, log_stay, log_init, pred)
        log_c[ch] = update_row(pred, log_b[ch], out[ch])
    return _commit(out, log_c, log_like, new_like)


@njit(cache=True)
def _compiled_step(first, s, c, a, s_next, masses, P, I, log_alpha, log_like, out, log_c, new_like):
    """One filter step of n chains with the residual-Gaussian emission row
    (:func:`contacthmm.parts.rows_gaussian.residual_log_density`, its parameters the pieces
    ``A``, ``Linv``, ``const`` of ``P``), then :func:`_filter_chains`."""
    n, K, Dy, R = I[_N], I[_K], I[_DY], I[_R]
    A = _piece(P, I, 10).reshape((K, Dy, R))
    Linv = _piece(P, I, 11).reshape((K, Dy, Dy))
    const = _piece(P, I, 12)
    y = _step_targets(s, s_next, I)
    x = np.empty((1, R))
    r = np.empty(Dy)
    log_b = np.empty((n, K))
    for ch in range(n):
        _regressors_row(s, a, masses[ch], I, x)
        for k in range(K):
            log_b[ch, k] = residual_log_density(y, 0, x, 0, A, Linv, const, k, r)
    return _filter_chains(first, s, c, masses, P, I, log_alpha, log_b, log_like, out, log_c, new_like)


#: The online step of an emission that declares a row function (``"log_density"``,
#: :mod:`contacthmm.engine.generated`): the row evaluated for every chain and mode, spliced
#: into this template and compiled with it, then the same transition and update rows as
#: :func:`_compiled_step`.  The row's parameters come first, as separate arguments.
ONLINE_STEP_TEMPLATE = generated.Template("online_step", '''
@njit(cache={cache}, nogil=True)
def online_step({params}first, s, c, a, s_next, masses, P, I, log_alpha, log_like, out, log_c, new_like):
    """One filter step of n chains with the emission row {row} (contacthmm.inference.online)."""
    n, K = out.shape
    y = _step_targets(s, s_next, I)
    x = np.empty((1, I[_R]))
    scratch = np.empty(y.shape[1])
    log_b = np.empty((n, K))
    for ch in range(n):
        _regressors_row(s, a, masses[ch], I, x)
        for k in range(K):
            log_b[ch, k] = {row}(y, 0, x, {params}k, scratch)
    return _filter_chains(first, s, c, masses, P, I, log_alpha, log_b, log_like, out, log_c, new_like)
''', imports="from contacthmm.inference.online import _R, _filter_chains, _regressors_row, _step_targets\n")


#: The compiled rows the step knows, by the name a part's ``row_parameters`` gives.
_INITIAL_ROWS = {"log-constant": _CONST, "softmax": _SOFTMAX}
_TRANSITION_ROWS = {"log-constant": _CONST, "softmax": _SOFTMAX, "entry-exit": _ENTRY_EXIT}
_EMISSION_ROWS = ("residual-gaussian",)


def _row_parameters(part, maths: str, *args):
    """The part's compiled-row parameters, or None for a part that has no compiled row (the
    engine's rule, :func:`contacthmm.engine.dispatch.part_row`: a subclass that overrides
    ``maths`` but not the row gets None, so that its own maths run on the general path)."""
    return part_row(part, maths, *args)


def _compiled_arrays(model, masses: np.ndarray):
    """(step, P, I, row arguments) of the compiled step for a model whose parts all have compiled
    rows the step knows (their ``row_parameters``), or None (then the general path runs).

    ``step`` is :func:`_compiled_step` for the residual-Gaussian row (row arguments ``()``), and
    for an emission row that declares a row function the kernel generated from
    :data:`ONLINE_STEP_TEMPLATE` (row arguments: a copy of the row's parameters)."""
    initial, transitions, emission = model.parts_
    d = model.design_
    em = _row_parameters(emission, "log_likelihoods")
    init = _row_parameters(initial, "log_initial_at", masses)
    trans = _row_parameters(transitions, "log_transitions_at", masses)
    if (em is None or init is None or trans is None
            or (em.get("row") not in _EMISSION_ROWS and "log_density" not in em)
            or init["row"] not in _INITIAL_ROWS or trans["row"] not in _TRANSITION_ROWS):
        return None
    n, K = len(masses), emission.n_modes
    F = len(d.feature_names)
    D, Cc, Na = len(d.state_names), len(d.command_names), len(d.action_names)
    Dy, R = d.n_targets, d.n_regressors
    pieces = {"log_pi_const": np.zeros((n, K)), "theta0": np.zeros((K, F + 1)), "log_A_const": np.zeros((n, K, K)),
              "theta": np.zeros((K, K, F + 1)), "theta_term": np.zeros((K, F + 1)), "theta_init": np.zeros((K, F + 1)),
              "f_mean": np.zeros(F), "f_scale": np.ones(F)}
    # phi = [states, commands] @ W_sc + m * w_m: the feature expressions are linear
    if F:
        eye = np.eye(D + Cc)
        pieces["W_sc"] = d.features_at(eye[:, :D], eye[:, D:], np.zeros(D + Cc))
        pieces["w_m"] = d.features_at(np.zeros((1, D)), np.zeros((1, Cc)), np.ones(1))[0]
    else:
        pieces["W_sc"], pieces["w_m"] = np.zeros((D + Cc, 0)), np.zeros(0)
    init_kind = _INITIAL_ROWS[init["row"]]
    if init_kind == _CONST:
        pieces["log_pi_const"] = init["log_pi"]
    else:
        pieces["theta0"], pieces["f_mean"], pieces["f_scale"] = init["theta"], init["feature_mean"], init["feature_scale"]
    trans_kind = _TRANSITION_ROWS[trans["row"]]
    if trans_kind == _CONST:
        pieces["log_A_const"] = trans["log_A"]
    else:
        if trans_kind == _SOFTMAX:
            pieces["theta"] = trans["theta"]
        else:
            pieces["theta_term"], pieces["theta_init"] = trans["theta_term"], trans["theta_init"]
        pieces["f_mean"], pieces["f_scale"] = trans["feature_mean"], trans["feature_scale"]
    if em.get("row") in _EMISSION_ROWS:
        step, row_args = _compiled_step, ()
        pieces["A"], pieces["Linv"], pieces["const"] = em["A"], em["Linv"], em["const"]
    else:
        # a snapshot of the row's parameters, as of the flat ones (the model may change later)
        row_args = tuple(np.array(p) if isinstance(p, np.ndarray) else p for p in generated.row_arguments(em))
        step = generated.kernel(em["log_density"], len(row_args), ONLINE_STEP_TEMPLATE)
        pieces["A"], pieces["Linv"], pieces["const"] = np.zeros(0), np.zeros(0), np.zeros(0)
    flat = [np.asarray(pieces[name], dtype=np.float64).ravel() for name in _PIECES]
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in flat])])
    inputs = d.emission_inputs
    header = [n, K, F, D, Cc, Na, Dy, R, init_kind, trans_kind, "mass" in inputs, "actions" in inputs,
              "state" in inputs]
    return (step, np.ascontiguousarray(np.concatenate(flat)), np.array(header + offsets.tolist(), dtype=np.int64),
            row_args)


class SwitchingFilter:
    """Forward filter of a fitted SwitchingModel over n chains, one per mass (module docstring).

    Parameters
    ----------
    model : SwitchingModel (fitted)
    masses : array (n,)
        The mass of every chain (NaN allowed only for a model that does not use the mass).
    compiled : bool
        Use the compiled step where the model's parts allow it (default); False forces the
        general path through the parts' contract.

    Attributes
    ----------
    log_alpha_ : array (n, K)
        log p(rho_t | s_1:t+1, a_1:t, m_chain) after the last step.
    log_likelihood_ : array (n,)
        log p(s_2:t+1 | s_1, a_1:t, m_chain) so far.
    n_steps_ : int
        Steps since the last :meth:`reset`.
    """

    def __init__(self, model, masses, *, compiled: bool = True):
        model._check_fitted()
        self.model = model
        self.masses = np.ascontiguousarray(np.asarray(masses, dtype=np.float64).reshape(-1))
        d = model.design_
        if d.uses_mass and not np.all(np.isfinite(self.masses)):
            raise DataError("this model uses the mass (in its emission or features): every chain needs a finite mass")
        self.n_modes = model.parts_[2].n_modes
        self._command_index = np.asarray(d.command_action_index, dtype=np.int64)
        self._n_state, self._n_command, self._n_action = len(d.state_names), len(d.command_names), len(d.action_names)
        built = _compiled_arrays(model, self.masses) if compiled else None
        self.compiled = built is not None
        self.reset_called = False
        if self.compiled:
            self._step, P, I, self._row_args = built
            self._arrays = (P, I)
            # compile (or load from numba's cache) now, so that a control loop's first step is fast
            n = len(self.masses)
            probe = np.zeros(self.n_modes)
            self._step(*self._row_args, True, np.zeros(self._n_state), np.zeros(self._n_command),
                       np.zeros(self._n_action), np.zeros(self._n_state), self.masses, P, I,
                       np.zeros((n, self.n_modes)), np.zeros(n), np.empty((n, self.n_modes)), np.empty(n), np.empty(n))
            _commit(np.zeros((n, self.n_modes)), np.zeros(n), np.zeros(n), np.empty(n))
            log_normalize(probe, np.empty_like(probe))
            _finite_within(probe, 1.0)

    def _require_reset(self, what: str) -> None:
        if not self.reset_called:
            raise ModelError(f"{what} before reset(state_1, command_1): start a trajectory with reset first")

    def reset(self, state, command=None) -> None:
        """Start a new trajectory at s_1 (and the commands at step 1); nothing changes on bad input."""
        d = self.model.design_
        s = check_values(state, self._n_state, "state", d.state_names)
        c = check_values(np.zeros(0) if command is None else command, self._n_command, "command", d.command_names)
        self._state, self._command = s, c
        self.log_alpha_ = None
        self.log_likelihood_ = np.zeros(len(self.masses))
        self.n_steps_ = 0
        self.reset_called = True

    def step(self, state, action) -> None:
        """Absorb s_t+1 observed after action a_t; nothing changes on bad input (DataError)."""
        self._require_reset("step()")
        d = self.model.design_
        s_next = check_values(state, self._n_state, "state", d.state_names)
        a = check_values(action, self._n_action, "action", d.action_names)
        first = self.log_alpha_ is None
        n, K = len(self.masses), self.n_modes
        out, log_c, new_like = np.empty((n, K)), np.empty(n), np.empty(n)
        if self.compiled:
            log_alpha = out if first else self.log_alpha_  # not read on the first step
            status = self._step(*self._row_args, first, self._state, self._command, a, s_next, self.masses,
                                *self._arrays, log_alpha, self.log_likelihood_, out, log_c, new_like)
        else:
            out, log_c = self._general_step(first, s_next, a)
            status = _commit(out, log_c, self.log_likelihood_, new_like)
        # (_commit: a chain that cannot explain the sample keeps probability 0, a -inf
        # log-likelihood, and its filter restarts uniform so that later steps stay defined)
        if status:
            check_step_result(log_c, f"the sample of step {self.n_steps_ + 1}")
        self.log_alpha_ = out
        self.log_likelihood_ = new_like
        self._state = s_next
        if self._n_command:
            self._command = self._command + a[self._command_index]
        self.n_steps_ += 1

    def _general_step(self, first: bool, s_next: np.ndarray, a: np.ndarray):
        initial, transitions, emission = self.model.parts_
        d = self.model.design_
        n = len(self.masses)
        S = np.broadcast_to(self._state, (n, self._n_state))
        cmd = np.broadcast_to(self._command, (n, self._n_command))
        phi = d.features_at(S, cmd, self.masses)
        x = d.regressors(S, np.broadcast_to(a, (n, self._n_action)), self.masses)
        y = np.broadcast_to(s_next - self._state, (n, self._n_state))
        log_b = emission.log_likelihoods(Batch(lengths=np.ones(n, dtype=np.int64), targets=y, regressors=x))
        if first:
            return filter_step(None, None, log_b, log_pi=initial.log_initial_at(phi, self.masses))
        return filter_step(self.log_alpha_, transitions.log_transitions_at(phi, self.masses), log_b)


__all__ = ["MAX_ABS_VALUE", "SwitchingFilter", "check_values", "log_normalize"]
