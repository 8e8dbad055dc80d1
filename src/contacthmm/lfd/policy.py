"""Run-time action prediction: the GMRa control-loop policy and plain GMR, in original units.

GMRa (Huang & Bajcsy 2020, eq. 17-18) weights the states' regressions by the HMM forward variable on the
input dimensions S only:

    h_i(S_1) = pi_i N(S_1 | mu_i^S, Sigma_i^SS) / sum_k pi_k N(S_1 | mu_k^S, Sigma_k^SS)
    h_i(S_t) = N(S_t | mu_i^S, Sigma_i^SS) sum_j h_j(S_t-1) a_ji / (same summed over i)
    A_t      = sum_i h_i(S_t) [mu_i^A + Sigma_i^AS (Sigma_i^SS)^-1 (S_t - mu_i^S)]

all in log space: the filter is the engine's forward-filter step
(:mod:`contacthmm.engine.filter_step`, dense form) with the input marginal as emission.
:class:`GMRaPolicy` holds the filter state ``log_h_`` and precomputes
everything at construction (input Cholesky factors, regression matrices, constants), so that
``step`` is one compiled kernel call (numba).  Inputs are min-max normalised with the model's
scaler on the way in and actions un-normalised on the way out.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine.filter_step import predict_dense_row, update_row
from contacthmm.errors import DataError, ModelError
from contacthmm.lfd.gmr import condition, log_responsibilities, mixture_moments
from contacthmm.lfd.normalization import MinMaxScaler
from contacthmm.parts.rows_gaussian import whitened_log_density

_NEG_INF = -np.inf

#: kernel status codes -> message
_STATUS = {
    1: "the sensor input contains NaN or inf; the policy state was left unchanged",
    2: ("the sensor input is so far from every state that its log density overflows "
        "(|input| beyond ~1e150 normalised units); the policy state was left unchanged"),
}


@njit(cache=True)
def _gmra_step(s, first, in_min, in_scale, out_min, out_scale, log_pi, log_A, mu_in, Linv_in, log_norm,
               mu_out, W, log_h, out):
    """One GMRa step (eq. 17/18 + the mixture mean); updates ``log_h`` (K,), writes ``out`` (O,).

    The filter part is the engine's forward-filter step (``contacthmm.engine.filter_step``) with
    the input marginal N(S_t | mu_i^S, Sigma_i^SS) as emission, by the Gaussian row
    (``parts.rows_gaussian``; ``Linv_in`` (K, I, I) the inverse lower Cholesky factors of the
    Sigma_i^SS).  Returns 0 on success, or a ``_STATUS`` code (state untouched).
    """
    n_in = s.shape[0]
    K = mu_in.shape[0]
    n_out = mu_out.shape[1]
    for d in range(n_in):
        if not np.isfinite(s[d]):
            return 1
    diff = np.empty((K, n_in))
    work = np.empty((3, K))  # one allocation for the emission, the prediction and the new filter
    log_b, pred, new = work[0], work[1], work[2]
    for k in range(K):
        for d in range(n_in):
            diff[k, d] = (s[d] - in_min[d]) / in_scale[d] - mu_in[k, d]
        log_b[k] = whitened_log_density(Linv_in, log_norm, k, diff[k])
    if first:
        for k in range(K):
            pred[k] = log_pi[k]
    else:
        predict_dense_row(log_h, log_A, pred)
    log_c = update_row(pred, log_b, new)
    if not (log_c > _NEG_INF and log_c < np.inf):
        return 2
    for o in range(n_out):
        out[o] = 0.0
    for k in range(K):
        log_h[k] = new[k]
        h = np.exp(new[k])
        if h > 0.0:
            for o in range(n_out):
                y = mu_out[k, o]
                for d in range(n_in):
                    y += W[k, o, d] * diff[k, d]
                out[o] += h * y
    for o in range(n_out):
        out[o] = out[o] * out_scale[o] + out_min[o]
    return 0


@njit(cache=True)
def _gmra_sequence(S, in_min, in_scale, out_min, out_scale, log_pi, log_A, mu_in, Linv_in, log_norm, mu_out,
                   W, log_h, out, weights):
    """``_gmra_step`` over the rows of S (T, I) from a reset filter; returns (status, failing row)."""
    for t in range(S.shape[0]):
        status = _gmra_step(S[t], t == 0, in_min, in_scale, out_min, out_scale, log_pi, log_A, mu_in, Linv_in,
                            log_norm, mu_out, W, log_h, out[t])
        if status != 0:
            return status, t
        for k in range(log_h.shape[0]):
            weights[t, k] = log_h[k]
    return 0, -1


def _check_params(startprob, transmat, means, covariances):
    pi = np.asarray(startprob, float)
    A = np.asarray(transmat, float)
    mu = np.asarray(means, float)
    cov = np.asarray(covariances, float)
    K = pi.shape[0] if pi.ndim == 1 else -1
    if pi.ndim != 1 or A.shape != (K, K) or mu.ndim != 2 or mu.shape[0] != K or cov.shape != (K,) + mu.shape[1:] * 2:
        raise ModelError(
            f"expected startprob (K,), transmat (K, K), means (K, D), covariances (K, D, D); got "
            f"{pi.shape}, {A.shape}, {mu.shape}, {cov.shape}"
        )
    return pi, A, mu, cov


class GMRaPolicy:
    """A reactive policy for a control loop: GMRa with the filter state inside (module docstring).

    Build it with :meth:`contacthmm.lfd.GaussianHMM.policy`.  Parameters are in the model's
    normalised units; ``step`` and ``predict`` take and return original units.  The numba
    kernel is compiled (or loaded from numba's on-disk cache) at construction, so the first
    ``step`` in a control loop is as fast as the others.

    Parameters
    ----------
    startprob : array (K,)
    transmat : array (K, K)
    means : array (K, D)
    covariances : array (K, D, D)
    input_dims : int sequence
        Dimensions S the policy observes (the order of the values given to ``step``).
    output_dims : int sequence, optional
        Dimensions A it predicts (default: all others).
    scaler : MinMaxScaler, optional
        The model's normalisation of all D dimensions (default: none).

    Attributes
    ----------
    input_dims, output_dims : int arrays
    log_h_ : array (K,)
        log h_i(S_t) of the last step (eq. 17-18); log pi before the first step after ``reset``.
    n_steps_ : int
        Steps since the last ``reset``.

    Examples
    --------
    >>> policy = model.policy(input_dims=range(9))       # doctest: +SKIP
    >>> policy.reset()                                   # doctest: +SKIP
    >>> while running:                                   # doctest: +SKIP
    ...     robot.command_velocity(policy.step(read_tactile_features()))
    """

    def __init__(self, startprob, transmat, means, covariances, input_dims, output_dims=None, scaler=None):
        pi, A, mu, cov = _check_params(startprob, transmat, means, covariances)
        D = mu.shape[1]
        if scaler is None:
            scaler = MinMaxScaler.identity(D)
        if scaler.n_dims != D:
            raise ModelError(f"the scaler has {scaler.n_dims} dimensions, the model {D}")
        cond = condition(mu, cov, input_dims, output_dims)
        self.input_dims = cond.in_idx
        self.output_dims = cond.out_idx
        self.n_states = int(pi.shape[0])
        self.conditional_ = cond
        c = np.ascontiguousarray
        # the rows take the lower inverse factor L^-1: the conditional's P = L^-T transposed, once
        with np.errstate(divide="ignore"):
            self._log_pi = c(np.log(pi))
            self._log_A = c(np.log(A))
        self._arrays = (
            c(scaler.data_min_[cond.in_idx]), c(scaler.scale_[cond.in_idx]),
            c(scaler.data_min_[cond.out_idx]), c(scaler.scale_[cond.out_idx]),
            self._log_pi, self._log_A, c(cond.means_in), c(np.swapaxes(cond.prec_chol_in, 1, 2)), c(cond.log_norm_in),
            c(cond.means_out), c(cond.regression),
        )
        self._n_in = len(cond.in_idx)
        self._n_out = len(cond.out_idx)
        # compile (or load from numba's cache) now, so that the control loop's first step is fast
        probe = scaler.inverse_transform(cond.means_in[0], cond.in_idx)
        _gmra_step(probe, True, *self._arrays, self._log_pi.copy(), np.empty(self._n_out))
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next ``step`` uses eq. 18 (the initial-state prior pi)."""
        self.log_h_ = self._log_pi.copy()
        self.n_steps_ = 0

    @property
    def weights_(self) -> np.ndarray:
        """h_i(S_t) of the last step, (K,)."""
        return np.exp(self.log_h_)

    def step(self, s) -> np.ndarray:
        """Observe one sensor input S_t (I,) in original units; return the action A_t (O,).

        Raises
        ------
        DataError
            For a wrongly shaped or non-finite input (the filter state is then unchanged).
        """
        x = np.asarray(s, dtype=np.float64)
        if x.shape != (self._n_in,):
            raise DataError(f"the policy expects {self._n_in} input values (dims {self.input_dims.tolist()}), "
                            f"got shape {x.shape}")
        out = np.empty(self._n_out)
        status = _gmra_step(x, self.n_steps_ == 0, *self._arrays, self.log_h_, out)
        if status:
            raise DataError(_STATUS[status])
        self.n_steps_ += 1
        return out

    def predict(self, S, return_weights: bool = False):
        """Actions for a whole input sequence: exactly ``reset()`` then ``step(S[t])`` for every row.

        Parameters
        ----------
        S : array (T, I)
        return_weights : bool
            Also return the GMRa weights h_i(S_t), (T, K).

        Returns
        -------
        actions : array (T, O)
        weights : array (T, K), only if ``return_weights``
        """
        X = np.ascontiguousarray(np.asarray(S, dtype=np.float64))
        if X.ndim != 2 or X.shape[1] != self._n_in:
            raise DataError(f"the policy expects a (T, {self._n_in}) input sequence, got shape {X.shape}")
        self.reset()
        out = np.empty((X.shape[0], self._n_out))
        log_w = np.empty((X.shape[0], self.n_states))
        status, row = _gmra_sequence(X, *self._arrays, self.log_h_, out, log_w)
        if status:
            # the rows before the bad one were processed, as a step loop would have
            self.n_steps_ = int(row)
            raise DataError(f"row {row}: {_STATUS[status]}")
        self.n_steps_ = int(X.shape[0])
        return (out, np.exp(log_w)) if return_weights else out

    def __repr__(self) -> str:
        return (f"GMRaPolicy(n_states={self.n_states}, input_dims={self.input_dims.tolist()}, "
                f"output_dims={self.output_dims.tolist()})")


class GMRRegressor:
    """Plain GMR (weights from the state priors, no temporal filter), in original units.

    Parameters
    ----------
    priors : array (K,)
        Mixture weights w_k.
    means, covariances : arrays (K, D), (K, D, D)
        In the scaler's normalised units.
    input_dims, output_dims : int sequences
    scaler : MinMaxScaler, optional
    """

    def __init__(self, priors, means, covariances, input_dims, output_dims=None, scaler=None):
        mu = np.asarray(means, float)
        p = np.asarray(priors, float)
        if p.shape != (mu.shape[0],) or np.any(p < 0) or not np.isclose(p.sum(), 1.0):
            raise ModelError(f"priors must be {mu.shape[0]} non-negative numbers summing to 1")
        self.scaler = MinMaxScaler.identity(mu.shape[1]) if scaler is None else scaler
        self.conditional_ = condition(mu, covariances, input_dims, output_dims)
        self.input_dims = self.conditional_.in_idx
        self.output_dims = self.conditional_.out_idx
        with np.errstate(divide="ignore"):
            self.log_priors = np.log(p)

    def log_weights(self, X) -> np.ndarray:
        """log h_k(x_n) of inputs X (n, I) in original units, (n, K)."""
        Z = self._inputs(X)
        return log_responsibilities(self.conditional_, Z, self.log_priors)

    def _inputs(self, X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, float))
        if X.ndim != 2 or X.shape[1] != len(self.input_dims):
            raise DataError(f"GMR expects inputs of shape (n, {len(self.input_dims)}), got {np.shape(X)}")
        if not np.all(np.isfinite(X)):
            raise DataError("the GMR inputs contain NaN or inf")
        return self.scaler.transform(X, self.input_dims)

    def predict(self, X, return_covariance: bool = False):
        """E[A | S = x_n] (n, O) (and Cov[A | S = x_n] (n, O, O)) in original units."""
        Z = self._inputs(X)
        lw = log_responsibilities(self.conditional_, Z, self.log_priors)
        res = mixture_moments(self.conditional_, Z, lw, return_covariance)
        o = self.output_dims
        if return_covariance:
            return (self.scaler.inverse_transform(res[0], o), self.scaler.inverse_transform_covariance(res[1], o))
        return self.scaler.inverse_transform(res, o)

    def __repr__(self) -> str:
        return f"GMRRegressor(input_dims={self.input_dims.tolist()}, output_dims={self.output_dims.tolist()})"


__all__ = ["GMRaPolicy", "GMRRegressor"]
