"""Weighted logistic and softmax regressions with soft targets: the STARHMMs' M-step optimisers.

The transition parts of STARHMM-STD and STARHMM-EE maximise expected complete-data
log-likelihoods of the form

    softmax:   L(W) = sum_n sum_k y_nk log softmax_k(W phi_n)                  y_nk >= 0
    logistic:  L(w) = sum_n [ p_n log sigmoid(w . phi_n) + q_n log sigmoid(-w . phi_n) ]

where the soft targets y (resp. p, q) are posterior expectations from the E-step (they need not
sum to one per row).  Both are concave; we minimise

    f(W) = -L(W) + l2/2 ||W||^2

with ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)`` and analytic gradients (value and
gradient in one compiled pass over the samples, :mod:`contacthmm.parts._logistic_kernels`), starting
from the current parameters (warm start across EM iterations).  L-BFGS never accepts a step
that increases f, and we keep the start point if the optimiser returns anything worse, so
every M-step is a generalised-EM step: the EM objective never decreases.

The L2 penalty acts on *every* entry, the constant column included.  With standardised
features (see :func:`standardization`) a penalty of ``TRANSITION_L2`` is negligible against the
hundreds of samples of a data set, keeps the softmax identifiable (softmax_k(W phi) is invariant
to adding one vector to every row of W; the penalty picks the minimum-norm representative), and
keeps the parameters finite when the data are perfectly separable (a mode that never switches).

Both objectives are vectorised over a leading group axis G: several independent regressions on
the same design matrix (one softmax per source mode of STARHMM-STD, one logistic per mode of
STARHMM-EE) are solved in one L-BFGS run over their summed (separable) objective.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from contacthmm.errors import ModelError, ModelFileError
from contacthmm.engine.threads import single_thread_blas
from contacthmm.parts._logistic_kernels import logistic_fg, softmax_fg
from contacthmm.parts.base import Batch, as_array

#: Default L2 penalty (l2/2 ||theta||^2, on standardised features) of every STARHMM softmax and
#: logistic parameter.  Small against the data (1e-2 per parameter versus one unit of
#: log-likelihood per sample); bounds the weights of perfectly separable switches: a mode seen
#: staying n times and never leaving gets a switch probability of order l2 d / n, where d (the
#: logit gap at the optimum) is about 10.
TRANSITION_L2 = 1e-2

#: Maximum L-BFGS iterations per M-step.  EM calls the M-step again from the result (warm
#: start), so a partial M-step (a generalised-EM step) still increases the objective and EM
#: converges in about as many iterations (on 15 simulated pushes x 100 steps, caps of 10, 20 and
#: 100 all needed 26-62 EM iterations), while the M-step time grows with the cap: nearly
#: separable switches make L-BFGS creep along growing weights until the L2 penalty stops them.
LBFGS_MAX_ITER = 20

#: Maximum L-BFGS iterations when parameters are first computed from hard initial labels.
LBFGS_MAX_ITER_INIT = 200


# --------------------------------------------------------------------------------------
# feature standardisation and description (inside the STARHMM parts, invisible to the user)
# --------------------------------------------------------------------------------------
#: A feature column whose standard deviation is below this fraction of its largest absolute
#: value is constant (e.g. the mass when training on one mass only): rounding leaves such a
#: column a spread of ~1e-17, which standardising would blow up into noise of order one.
CONSTANT_FEATURE_RTOL = 1e-9


def standardization(features: np.ndarray | None, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and scale of the raw features, (F,) each.

    Constant columns (sd <= ``CONSTANT_FEATURE_RTOL`` x max |x|; a single training mass) get
    scale 1, so they become a column of (numerically) zeros after centring.
    """
    if features is None:
        raise ModelError(f"{where} switches modes on the observed state and needs transition features; "
                         "give them with features='box-hand, desired-hand, mass' (or --features)")
    x = np.asarray(features, float)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ModelError(f"{where}: transition features must be a non-empty (samples, F) array, got {x.shape}")
    mean = x.mean(axis=0)
    sd = x.std(axis=0)
    constant = sd <= CONSTANT_FEATURE_RTOL * np.abs(x).max(axis=0)
    return mean, np.where(constant, 1.0, sd)


def design_matrix(features: np.ndarray, mean: np.ndarray, scale: np.ndarray, where: str = "transition part") -> np.ndarray:
    """phi = [(x - mean) / scale, 1] for n samples: (n, F) raw features -> (n, F + 1)."""
    x = np.asarray(features, float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[1] != len(mean):
        raise ModelError(f"{where}: expected features of shape (n, {len(mean)}), got {x.shape}; "
                         "the model was trained with a different number of transition features")
    return np.hstack([(x - mean) / scale, np.ones((x.shape[0], 1))])


def raw_coefficients(w: np.ndarray, mean: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, float]:
    """A standardised-feature linear function w . [(x - mean)/scale, 1] as b . x + c in raw units."""
    b = w[:-1] / scale
    return b, float(w[-1] - np.dot(b, mean))


class StandardizedFeatures:
    """Feature standardisation of the STARHMM parts (a helper, no M-step).

    ``initialize`` sets ``feature_mean_`` and ``feature_scale_`` once from the training
    features; every later design matrix is phi = [(x - feature_mean_) / feature_scale_, 1].
    """

    n_features: int
    where = "STARHMM part"

    def _set_scaling(self, batch: Batch) -> None:
        mean, scale = standardization(batch.features, self.where)
        if len(mean) != self.n_features:
            raise ModelError(f"{self.where}: built for {self.n_features} transition features, "
                             f"the data have {len(mean)}")
        self.feature_mean_, self.feature_scale_ = mean, scale

    def _phi(self, features) -> np.ndarray:
        if not hasattr(self, "feature_mean_"):
            raise ModelError(f"{self.where} is not initialised: fit the model first")
        if features is None:
            raise ModelError(f"{self.where} needs the transition features of the data")
        return design_matrix(features, self.feature_mean_, self.feature_scale_, self.where)

    def design_T(self, batch: Batch, rows: str) -> np.ndarray:
        """The transposed design matrix phi^T (F+1, n) of the batch, C-contiguous, computed once
        per batch (``Batch.cached``) and reused by every EM iteration.

        ``rows``: ``"next"`` the rows t+1 of every transition (n_transitions columns), ``"first"``
        the first row of every sequence (S columns), ``"all"`` both, the transitions' columns
        first (n_transitions + S columns; the STARHMM-EE initiation is fitted on both).
        """
        if rows not in ("next", "first", "all"):
            raise ModelError(f"design_T: rows must be 'next', 'first' or 'all', got {rows!r}")
        if not hasattr(self, "feature_mean_"):
            raise ModelError(f"{self.where} is not initialised: fit the model first")
        key = ("design_T", rows, self.feature_mean_.tobytes(), self.feature_scale_.tobytes())

        def make():
            if rows == "all":
                return np.ascontiguousarray(np.hstack([self.design_T(batch, "next"), self.design_T(batch, "first")]))
            idx = batch.next_rows if rows == "next" else batch.first_rows
            return np.ascontiguousarray(self._phi(batch.features[idx]).T)

        return batch.cached(key, make)

    def _scaling_dict(self) -> dict:
        return {"feature_mean": self.feature_mean_.tolist(), "feature_scale": self.feature_scale_.tolist()}

    def _read_scaling(self, d: dict, where: str) -> None:
        self.feature_mean_ = as_array(d, "feature_mean", (self.n_features,), where)
        self.feature_scale_ = as_array(d, "feature_scale", (self.n_features,), where)
        if np.any(self.feature_scale_ <= 0):
            raise ModelFileError(f"{where}: feature_scale must be positive")


def header_fields(d: dict, where: str, l2_default: float) -> tuple[int, int, float]:
    """``n_modes``, ``n_features`` and ``l2`` of a STARHMM part's dict, validated."""
    try:
        K, F, l2 = int(d["n_modes"]), int(d["n_features"]), float(d.get("l2", l2_default))
    except KeyError as exc:
        raise ModelFileError(f"{where}: missing field {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: n_modes, n_features and l2 must be numbers ({exc})") from None
    if K < 1 or F < 0 or not (l2 >= 0):
        raise ModelFileError(f"{where}: need n_modes >= 1, n_features >= 0 and l2 >= 0, got {K}, {F}, {l2}")
    return K, F, l2


def feature_labels(names, n: int) -> list[str]:
    """Printable feature names: ``phi0, phi1, ...`` when unknown; expressions in parentheses."""
    if names is None or len(names) != n:
        return [f"phi{f}" for f in range(n)]
    return [f"({x})" if any(c in str(x) for c in "+-* ") else str(x) for x in names]


def describe_linear(w: np.ndarray, mean: np.ndarray, scale: np.ndarray, names: list[str]) -> str:
    """A standardised-feature logit w . phi in raw units, and where it crosses zero.

    The zero crossing is solved for the dominant feature (largest |weight| on the standardised
    scale), e.g. ``0 at desired-hand = 0.04*mass + 0.001``.
    """
    b, c = raw_coefficients(w, mean, scale)
    terms = " ".join(f"{v:+.4g}*{n}" for v, n in zip(b, names))
    text = f"{terms} {c:+.4g}"
    if len(b) and np.any(w[:-1] != 0):
        k = int(np.argmax(np.abs(w[:-1])))
        others = [f"{-v / b[k]:+.4g}*{n}" for f, (v, n) in enumerate(zip(b, names)) if f != k and v != 0]
        rhs = " ".join(others + [f"{-c / b[k]:+.4g}"])
        text += f"; 0 at {names[k]} = {rhs} ({'rising' if b[k] > 0 else 'falling'} with {names[k]})"
    return text


# --------------------------------------------------------------------------------------
# softmax
# --------------------------------------------------------------------------------------
def _as_groups(Phi, targets, W):
    Phi = np.asarray(Phi, float)
    targets = np.asarray(targets, float)
    W = np.asarray(W, float)
    single = targets.ndim == 2
    T3 = targets[None] if single else targets
    W3 = W[None] if W.ndim == 2 else W
    n, F1 = Phi.shape
    if T3.ndim != 3 or T3.shape[1] != n or W3.shape != (T3.shape[0], T3.shape[2], F1):
        raise ModelError(f"softmax regression: Phi {Phi.shape}, targets {targets.shape} and W {W.shape} do not fit "
                         "(expected Phi (n, F+1), targets ([G,] n, K), W ([G,] K, F+1))")
    return Phi, T3, W3, single


def softmax_objective(w_flat: np.ndarray, Phi: np.ndarray, targets: np.ndarray, l2: float) -> tuple[float, np.ndarray]:
    """Penalised negative expected log-likelihood of a softmax regression and its gradient.

    f(W) = -sum_g sum_n sum_k Y_gnk log softmax_k(W_g phi_n) + l2/2 ||W||^2
    df/dW_gk = sum_n (P_gnk sum_k' Y_gnk' - Y_gnk) phi_n + l2 W_gk

    Parameters
    ----------
    w_flat : array (G * K * (F+1),)
        The parameters W (G, K, F+1), flattened (G = 1 when ``targets`` is 2-D).
    Phi : array (n, F+1)
        Design matrix (standardised features and a constant column).
    targets : array (n, K) or (G, n, K)
        Soft counts Y >= 0.
    l2 : float

    Returns
    -------
    f : float
    grad : array, like ``w_flat``
    """
    T3 = np.asarray(targets, dtype=float)
    T3 = T3[None] if T3.ndim == 2 else T3
    return softmax_fg(np.ascontiguousarray(w_flat, dtype=float), np.ascontiguousarray(np.asarray(Phi, float).T),
                      np.ascontiguousarray(T3.transpose(0, 2, 1)), float(l2))


def fit_softmax(Phi: np.ndarray, targets: np.ndarray, W0: np.ndarray, l2: float = TRANSITION_L2,
                max_iter: int = LBFGS_MAX_ITER) -> np.ndarray:
    """Weighted multinomial logistic regression with soft targets, by L-BFGS from ``W0``.

    Minimises :func:`softmax_objective`.

    Parameters
    ----------
    Phi : array (n, F+1)
    targets : array (n, K) or (G, n, K)
        Soft counts (posterior expectations); rows need not sum to one.
    W0 : array (K, F+1) or (G, K, F+1)
        Start point (the current parameters).
    l2 : float
        L2 penalty (see ``TRANSITION_L2``).
    max_iter : int
        L-BFGS iteration cap.

    Returns
    -------
    W : array like ``W0``
    """
    Phi, T3, W3, _ = _as_groups(Phi, targets, W0)
    return fit_softmax_T(np.ascontiguousarray(Phi.T), np.ascontiguousarray(T3.transpose(0, 2, 1)), W0, l2, max_iter)


def fit_softmax_T(PhiT: np.ndarray, Yt: np.ndarray, W0: np.ndarray, l2: float = TRANSITION_L2,
                  max_iter: int = LBFGS_MAX_ITER) -> np.ndarray:
    """:func:`fit_softmax` in the kernels' layout, without copies: ``PhiT`` (F+1, n) and the soft
    targets ``Yt`` (G, K, n), both C-contiguous float64; ``W0`` (K, F+1) or (G, K, F+1)."""
    G, K, n = Yt.shape
    if PhiT.shape[1] != n or np.size(W0) != G * K * PhiT.shape[0]:
        raise ModelError(f"softmax regression: PhiT {PhiT.shape}, targets {Yt.shape} and W0 {np.shape(W0)} do not fit "
                         "(expected PhiT (F+1, n), targets (G, K, n), W0 ([G,] K, F+1))")
    args = (_contiguous(PhiT), _contiguous(Yt), float(l2))
    return _minimize(softmax_fg, np.ascontiguousarray(np.asarray(W0, float).ravel()), args,
                     max_iter).reshape(np.shape(W0))


def _contiguous(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


# --------------------------------------------------------------------------------------
# binary logistic
# --------------------------------------------------------------------------------------
def logistic_objective(w_flat: np.ndarray, Phi: np.ndarray, pos: np.ndarray, neg: np.ndarray,
                       l2: float) -> tuple[float, np.ndarray]:
    """Penalised negative expected log-likelihood of a binary logistic regression and its gradient.

    With z_gn = w_g . phi_n:

    f(w) = -sum_g sum_n [ p_gn log sigmoid(z_gn) + q_gn log sigmoid(-z_gn) ] + l2/2 ||w||^2
    df/dw_g = sum_n [ q_gn sigmoid(z_gn) - p_gn sigmoid(-z_gn) ] phi_n + l2 w_g

    Parameters
    ----------
    w_flat : array (G * (F+1),)
    Phi : array (n, F+1)
    pos, neg : arrays (n,) or (G, n)
        Soft weights p, q >= 0 of the positive and negative outcome.
    l2 : float
    """
    P = pos[None] if pos.ndim == 1 else pos
    Q = neg[None] if neg.ndim == 1 else neg
    return logistic_fg(np.ascontiguousarray(w_flat, dtype=float), np.ascontiguousarray(np.asarray(Phi, float).T),
                       np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(Q, dtype=float), float(l2))


def fit_logistic(Phi: np.ndarray, pos: np.ndarray, neg: np.ndarray, w0: np.ndarray, l2: float = TRANSITION_L2,
                 max_iter: int = LBFGS_MAX_ITER) -> np.ndarray:
    """Weighted binary logistic regression p(positive | phi) = sigmoid(w . phi), soft targets.

    Minimises :func:`logistic_objective` by L-BFGS from ``w0``.

    Parameters
    ----------
    Phi : array (n, F+1)
    pos, neg : arrays (n,) or (G, n)
        Expected counts of the positive and the negative outcome of every sample.
    w0 : array (F+1,) or (G, F+1)
    l2 : float
    max_iter : int

    Returns
    -------
    w : array like ``w0``
    """
    Phi = np.asarray(Phi, float)
    P = np.asarray(pos, float)
    Q = np.asarray(neg, float)
    w0 = np.asarray(w0, float)
    G = 1 if w0.ndim == 1 else w0.shape[0]
    n, F1 = Phi.shape
    shape = (n,) if w0.ndim == 1 else (G, n)
    if P.shape != shape or Q.shape != shape or w0.shape[-1] != F1:
        raise ModelError(f"logistic regression: Phi {Phi.shape}, pos {P.shape}, neg {Q.shape} and w0 {w0.shape} "
                         "do not fit (expected Phi (n, F+1), pos/neg ([G,] n), w0 ([G,] F+1))")
    P2, Q2 = (P[None], Q[None]) if P.ndim == 1 else (P, Q)
    return fit_logistic_T(np.ascontiguousarray(Phi.T), P2, Q2, w0, l2, max_iter)


def fit_logistic_T(PhiT: np.ndarray, P: np.ndarray, Q: np.ndarray, w0: np.ndarray, l2: float = TRANSITION_L2,
                   max_iter: int = LBFGS_MAX_ITER) -> np.ndarray:
    """:func:`fit_logistic` in the kernels' layout, without copies: ``PhiT`` (F+1, n), the soft
    weights ``P``, ``Q`` (G, n), all C-contiguous float64; ``w0`` (F+1,) or (G, F+1)."""
    G, n = P.shape
    if PhiT.shape[1] != n or Q.shape != P.shape or np.size(w0) != G * PhiT.shape[0]:
        raise ModelError(f"logistic regression: PhiT {PhiT.shape}, pos {P.shape}, neg {Q.shape} and w0 {np.shape(w0)} "
                         "do not fit (expected PhiT (F+1, n), pos/neg (G, n), w0 ([G,] F+1))")
    args = (_contiguous(PhiT), _contiguous(P), _contiguous(Q), float(l2))
    return _minimize(logistic_fg, np.ascontiguousarray(np.asarray(w0, float).ravel()), args,
                     max_iter).reshape(np.shape(w0))


def _minimize(fun, x0: np.ndarray, args: tuple, max_iter: int) -> np.ndarray:
    if x0.size == 0:
        return x0
    with single_thread_blas():
        f0, _ = fun(x0, *args)
        res = minimize(fun, x0, args=args, jac=True, method="L-BFGS-B", options={"maxiter": int(max_iter)})
    # a generalised-EM step must not decrease the objective: keep the start if L-BFGS
    # stopped abnormally somewhere worse (or non-finite)
    if not np.all(np.isfinite(res.x)) or not (res.fun <= f0):
        return x0
    return res.x
