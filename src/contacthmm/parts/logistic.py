"""Weighted logistic and softmax regressions with soft targets: the STARHMMs' M-step solvers.

The transition parts of STARHMM-STD and STARHMM-EE maximise expected complete-data
log-likelihoods of the form

    softmax:   L(W) = sum_n sum_k y_nk log softmax_k(W phi_n)                  y_nk >= 0
    logistic:  L(w) = sum_n [ p_n log sigmoid(w . phi_n) + q_n log sigmoid(-w . phi_n) ]

where the soft targets y (resp. p, q) are posterior expectations from the E-step (they need not
sum to one per row).  Both are concave; we minimise

    f(W) = -L(W) + l2/2 ||W||^2

by Newton's method, whose Hessians are small and cheap to accumulate in the same pass as the
gradient:

    logistic:  H = sum_n (p_n + q_n) s_n (1 - s_n) phi_n phi_n^T + l2 I        s_n = sigmoid(w . phi_n)
    softmax:   H = sum_n Ysum_n (diag(P_n) - P_n P_n^T) (x) phi_n phi_n^T + l2 I
               P_n = softmax(W phi_n), Ysum_n = sum_k y_nk, parameters ordered (k, j)

((F+1) x (F+1) per logistic, K(F+1) x K(F+1) per softmax; positive definite thanks to the
L2 penalty).  Why Newton and not a quasi-Newton method: each iteration is one pass over the
data that returns f, gradient and Hessian together (:mod:`contacthmm.parts._logistic_kernels`),
the convergence is quadratic, and the optimum is reached to rounding.

Each step d = -H^-1 g (Cholesky, :func:`~contacthmm.parts._logistic_kernels._direction`), with
lambda^2 = g . H^-1 g the squared Newton decrement, must decrease f by the Armijo amount
f(x + t d) <= f(x) - ``ARMIJO_SLOPE`` t lambda^2.  The full step t = 1 is first checked on a
bound that needs no pass over the data (:func:`~contacthmm.parts._logistic_kernels.step_bound`):
along d, the loss of every sample (log(1 + e^z) of a logit z, or the log-sum-exp of a softmax)
has a third derivative at most r times its second, with r the largest change of a logit along
d (at most sum_j |d_j| max_n |phi_nj| for a logistic, the largest sum_j |d_kj - d_lj| max_n
|phi_nj| over class pairs for a softmax); integrating twice,

    f(x + d) - f(x) <= -lambda^2 + (lambda^2 - l2 |d|^2) (e^r - 1 - r) / r^2 + l2/2 |d|^2.

When the bound proves the decrease the step is taken without a pass (steps that change no
logit by more than about 1.5); otherwise f is evaluated at x + d and the step halved until the
Armijo condition holds.  The exact solve (the public ``fit_logistic`` / ``fit_softmax``, and
the fit from the initial labels) stops when lambda^2 / 2 (an estimate of f(x) - min f) is below
``NEWTON_TOL`` times the number of samples and the step below ``NEWTON_STEP_TOL`` (or lambda^2
is below the rounding of f, ``ROUNDING_DECREASE``), after one last Newton step that is kept if
it does not increase f (it squares the remaining error once more), or after its step cap.

**The M-step of an EM iteration is one Newton step** (``NEWTON_STEPS_PER_EM_ITERATION``) from
the current parameters, not the exact optimum: a generalised-EM step, which guarantees a
decrease of f by at least ``ARMIJO_SLOPE`` t lambda^2 (t the accepted step length), so the EM
objective never decreases and EM's convergence test sees the true objective.  It costs one pass
over the data (value, gradient and Hessian at the current point), plus a value pass at the trial
point when the bound cannot prove the decrease, where the exact solve took 3-10 passes per
regression; in exchange EM takes a few more iterations from a rough start (see
docs/performance.md).  The fixed points are the same: EM stops moving only where the Newton
step is zero, i.e. where the gradient of the M-step objective vanishes, which is the exact
M-step optimum (a test fits to a tight tolerance and compares with the exact solve from the last
E-step).  The loop (:func:`~contacthmm.parts._logistic_kernels.newton_solve`) is a few lines of
Python around two compiled calls per pass, the pass (on the engine's threads for large data) and
the per-group state machine, so a small problem costs its passes and a few microseconds each.

The L2 penalty acts on *every* entry, the constant column included.  With standardised
features (see :func:`standardization`) a penalty of ``TRANSITION_L2`` is negligible against the
hundreds of samples of a data set, keeps the softmax identifiable (softmax_k(W phi) is invariant
to adding one vector to every row of W; the penalty picks the minimum-norm representative), and
keeps the parameters finite when the data are perfectly separable (a mode that never switches).

Both objectives are vectorised over a leading group axis G: several independent regressions on
the same design matrix (one softmax per source mode of STARHMM-STD, one logistic per mode of
STARHMM-EE) are solved together, one pass over the data serving all groups; each group has its
own Newton step, line search and stopping test (the objective is separable).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from contacthmm.errors import ModelError
from contacthmm.parts._logistic_kernels import (
    GRADIENT, HESSIAN, LOGISTIC, SOFTMAX, logistic_pass, newton_solve, softmax_pass,
)
from contacthmm.parts.base import Batch, field_path, part_reader

#: Default L2 penalty (l2/2 ||theta||^2, on standardised features) of every STARHMM softmax and
#: logistic parameter.  Small against the data (1e-2 per parameter versus one unit of
#: log-likelihood per sample); bounds the weights of perfectly separable switches: a mode seen
#: staying n times and never leaving gets a switch probability of order l2 d / n, where d (the
#: logit gap at the optimum) is about 10.
TRANSITION_L2 = 1e-2

#: Newton stops when half the squared Newton decrement, lambda^2 / 2 ~ f(x) - min f, is below
#: this many units of objective per sample, and then takes one last step.  The objective is of
#: order one per sample, so this is far below any change EM can see (its tolerance is ~1e-5
#: relative); the step taken after the test squares the remaining parameter error (quadratic
#: convergence), which leaves the parameters within ~1e-8 of the optimum.
NEWTON_TOL = 1e-9

#: ... and the largest entry of the Newton step below this (the parameters act on standardised
#: features and are of order 1-20): along nearly flat directions (a nearly separable switch,
#: curvature ~l2) a small decrement still allows a long step; after the last step the error is
#: of order its square.
NEWTON_STEP_TOL = 1e-4

#: Step cap of an exact solve from a warm start (``fit_logistic`` / ``fit_softmax``): two to four
#: steps are the rule once EM has settled (more in its first iterations, while the weights of
#: nearly separable switches still grow); the cap only bounds a pathological case.
NEWTON_MAX_ITER = 20

#: Newton steps of the M-step of an EM iteration: one, a generalised-EM step (see the module
#: docstring).  A second step would cost a second pass (value, gradient and Hessian) per
#: regression and iteration; it saved about one EM iteration in ten in our fits, not the pass.
NEWTON_STEPS_PER_EM_ITERATION = 1

#: Newton steps when the parameters are first computed from hard initial labels (start at
#: zero).  Nearly separable switches make the weights grow until the L2 penalty stops them; on
#: the paper's 15 pushes (three seeds) the fits from the initial labels need 8-10 steps
#: (STARHMM-EE) and 9-14 (STARHMM-STD).
NEWTON_MAX_ITER_INIT = 50

#: Sufficient-decrease constant c of the Armijo test f(x + t d) <= f(x) - c t lambda^2.
ARMIJO_SLOPE = 1e-4

#: Step shrink factor of the backtracking line search, and the most shrinks per step (2^-40 of
#: a Newton step is below rounding for any parameter of order one).
BACKTRACK_FACTOR = 0.5
MAX_BACKTRACKS = 40

#: A Newton step whose predicted decrease (t lambda^2) is below this fraction of |f| is below the
#: rounding of f, summed over the samples: such a group has converged as far as f can tell (its
#: last step is taken without evaluating f when f is already below its start by more than that).
ROUNDING_DECREASE = 1e-14

#: Damping mu = CHOLESKY_JITTER x max diag(H) added to a Hessian block that is not numerically
#: positive definite (only possible with l2 = 0; multiplied by 10 until it factorises).
CHOLESKY_JITTER = 1e-12


class NewtonReport(NamedTuple):
    """What one Newton solve did (``full_output=True`` of the fit functions).

    ``n_iter``: Newton steps taken (the most of any group; the last one after the stopping test
    excluded); ``n_passes``: passes over the data (value-gradient-Hessian and value-only ones);
    ``converged``: every group stopped on the decrement; ``f_start``, ``f``: the objective per
    group, (G,), before and after (after: the last value computed, or its upper bound when the
    last step was taken on the step bound without a pass).
    """

    n_iter: int
    n_passes: int
    converged: bool
    f_start: np.ndarray
    f: np.ndarray


def newton_minimize(kind: int, X0: np.ndarray, PhiT: np.ndarray, P: np.ndarray, Q: np.ndarray, Yt: np.ndarray,
                    l2: float, max_iter: int = NEWTON_MAX_ITER, tol: float = NEWTON_TOL,
                    absmax: np.ndarray | None = None) -> tuple[np.ndarray, NewtonReport]:
    """Minimise G separable convex objectives f_g(x_g) (G logistics or G softmaxes on one
    design) by Newton's method with backtracking (compiled passes and steps, a few microseconds of
    Python per pass).

    Per group: d = -H^-1 g (Cholesky), taken in full without a pass when the step bound proves
    f(x + d) <= f(x) - ``ARMIJO_SLOPE`` lambda^2, else tried in full and halved
    (``BACKTRACK_FACTOR``, at most ``MAX_BACKTRACKS`` times) until
    f(x + t d) <= f(x) - ``ARMIJO_SLOPE`` t lambda^2; stop when lambda^2 / 2 <= tol n and
    max |d| <= ``NEWTON_STEP_TOL`` (or lambda^2 <= ``ROUNDING_DECREASE`` |f|), then one last step
    kept if f does not increase; at most ``max_iter`` steps (``max_iter = 1``: the
    generalised-EM M-step).  One pass over the data serves all groups' trial points.

    Parameters
    ----------
    kind : ``LOGISTIC`` or ``SOFTMAX`` (``contacthmm.parts._logistic_kernels``)
    X0 : array (G, D)
        Start point (the current parameters): D = F+1 (logistic) or K (F+1) (softmax, rows k).
    PhiT : array (F+1, n)
    P, Q : arrays (G, n)
        The logistic's weights (anything of that shape for the softmax).
    Yt : array (G, K, n)
        The softmax's targets (anything of that shape for the logistic).
    l2, max_iter, tol : see ``TRANSITION_L2``, ``NEWTON_MAX_ITER``, ``NEWTON_TOL``
    absmax : array (F+1,), optional
        max_n |phi_nj| of every column of the design (:func:`column_absmax`, computed when not
        given; the STARHMM parts pass it cached with their design matrix).

    Returns
    -------
    X : array (G, D)
        With f_g(X_g) <= f_g(X0_g) - ``ARMIJO_SLOPE`` t lambda^2 for every group that moved.
    report : NewtonReport
    """
    if absmax is None:
        absmax = column_absmax(PhiT)
    X, f_start, f, steps, passes, converged = newton_solve(
        int(kind), np.ascontiguousarray(X0, dtype=float), PhiT, P, Q, Yt, float(l2), int(max_iter),
        float(tol) * max(int(PhiT.shape[1]), 1), NEWTON_STEP_TOL, ARMIJO_SLOPE, BACKTRACK_FACTOR, int(MAX_BACKTRACKS),
        ROUNDING_DECREASE, CHOLESKY_JITTER, _contiguous(absmax))
    return X, NewtonReport(int(steps), int(passes), bool(converged.all()), f_start, f)


def column_absmax(PhiT: np.ndarray) -> np.ndarray:
    """max_n |phi_nj| of every design column, (F+1,) (zeros without samples): the step bound's
    largest logit change along a direction is computed from them."""
    PhiT = np.asarray(PhiT, dtype=float)
    return np.abs(PhiT).max(axis=1) if PhiT.shape[1] else np.zeros(PhiT.shape[0])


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

    def design_absmax(self, batch: Batch, rows: str) -> np.ndarray:
        """:func:`column_absmax` of ``design_T(batch, rows)``, (F+1,), computed once per batch (the
        Newton step bound reads it every M-step)."""
        key = ("design_absmax", rows, self.feature_mean_.tobytes(), self.feature_scale_.tobytes())
        return batch.cached(key, lambda: column_absmax(self.design_T(batch, rows)))

    def _scaling_dict(self) -> dict:
        return {"feature_mean": self.feature_mean_.tolist(), "feature_scale": self.feature_scale_.tolist()}



#: The fields every logistic part's ``to_dict`` starts with (its own parameters follow).
STANDARDIZED_FIELDS = ("kind", "n_modes", "n_features", "l2", "feature_mean", "feature_scale")


def read_standardized(cls, d, fields, path: str, own: tuple) -> tuple:
    """The shared fields of a logistic part's dict, checked by the model-file rules.

    ``d`` must hold exactly :data:`STANDARDIZED_FIELDS` and ``own``; ``n_modes`` a positive
    integer, ``n_features`` an integer >= 0, ``l2`` >= 0, ``feature_mean`` (F,) and
    ``feature_scale`` (F,) > 0.  Returns ``(fields, path, K, F, l2, feature_mean,
    feature_scale)`` (``fields`` and ``path`` as :func:`~contacthmm.parts.base.part_reader`).
    """
    f, path = part_reader(cls, fields, path)
    f.object(d, path, STANDARDIZED_FIELDS + tuple(own))
    f.equal(d["kind"], field_path(path, "kind"), cls.kind)
    K = f.integer(d["n_modes"], field_path(path, "n_modes"), 1)
    F = f.integer(d["n_features"], field_path(path, "n_features"), 0)
    l2 = f.number(d["l2"], field_path(path, "l2"), 0.0)
    mean = f.array(d["feature_mean"], field_path(path, "feature_mean"), (F,))
    scale = f.array(d["feature_scale"], field_path(path, "feature_scale"), (F,), positive=True)
    return f, path, K, F, l2, mean, scale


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
    if Phi.ndim != 2 or T3.ndim != 3 or T3.shape[1] != Phi.shape[0] or W3.shape != (T3.shape[0], T3.shape[2],
                                                                                   Phi.shape[1]):
        raise ModelError(f"softmax regression: Phi {Phi.shape}, targets {targets.shape} and W {W.shape} do not fit "
                         "(expected Phi (n, F+1), targets ([G,] n, K), W ([G,] K, F+1))")
    return np.ascontiguousarray(Phi.T), np.ascontiguousarray(T3.transpose(0, 2, 1)), np.ascontiguousarray(W3)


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
    PhiT, Yt, W = _as_groups(Phi, T3, np.reshape(w_flat, (T3.shape[0], T3.shape[2], np.shape(Phi)[1])))
    f, g, _ = softmax_pass(W, np.ones(len(W), dtype=np.bool_), PhiT, Yt, float(l2), GRADIENT)
    return float(f.sum()), g.ravel()


def softmax_hessian(w_flat: np.ndarray, Phi: np.ndarray, targets: np.ndarray, l2: float) -> np.ndarray:
    """The Hessian of :func:`softmax_objective`, one block per group, (G, K(F+1), K(F+1)):

    H_g = sum_n Ysum_gn (diag(P_gn) - P_gn P_gn^T) (x) phi_n phi_n^T + l2 I,  Ysum_gn = sum_k Y_gnk,

    parameters ordered as in ``w_flat`` (k, j) -> k (F+1) + j.
    """
    T3 = np.asarray(targets, dtype=float)
    T3 = T3[None] if T3.ndim == 2 else T3
    PhiT, Yt, W = _as_groups(Phi, T3, np.reshape(w_flat, (T3.shape[0], T3.shape[2], np.shape(Phi)[1])))
    return softmax_pass(W, np.ones(len(W), dtype=np.bool_), PhiT, Yt, float(l2), HESSIAN)[2]


def fit_softmax(Phi: np.ndarray, targets: np.ndarray, W0: np.ndarray, l2: float = TRANSITION_L2,
                max_iter: int = NEWTON_MAX_ITER, tol: float = NEWTON_TOL, full_output: bool = False):
    """Weighted multinomial logistic regression with soft targets, by Newton's method from ``W0``.

    Minimises :func:`softmax_objective` (see the module docstring for the method).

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
        Newton step cap (``NEWTON_MAX_ITER``).
    tol : float
        Stopping tolerance per sample on lambda^2 / 2 (``NEWTON_TOL``).
    full_output : bool
        Also return the :class:`NewtonReport`.

    Returns
    -------
    W : array like ``W0`` (and the report if ``full_output``)
    """
    PhiT, Yt, W3 = _as_groups(Phi, targets, W0)
    return fit_softmax_T(PhiT, Yt, np.asarray(W0, float), l2, max_iter, tol, full_output)


def fit_softmax_T(PhiT: np.ndarray, Yt: np.ndarray, W0: np.ndarray, l2: float = TRANSITION_L2,
                  max_iter: int = NEWTON_MAX_ITER, tol: float = NEWTON_TOL, full_output: bool = False,
                  absmax: np.ndarray | None = None):
    """:func:`fit_softmax` in the kernels' layout, without copies: ``PhiT`` (F+1, n) and the soft
    targets ``Yt`` (G, K, n), both C-contiguous float64; ``W0`` (K, F+1) or (G, K, F+1);
    ``absmax`` the design's :func:`column_absmax` (computed when not given)."""
    G, K, n = Yt.shape
    F1 = PhiT.shape[0]
    if PhiT.ndim != 2 or PhiT.shape[1] != n or np.size(W0) != G * K * F1:
        raise ModelError(f"softmax regression: PhiT {PhiT.shape}, targets {Yt.shape} and W0 {np.shape(W0)} do not fit "
                         "(expected PhiT (F+1, n), targets (G, K, n), W0 ([G,] K, F+1))")
    unused = np.empty((G, 0))     # the logistic's weights, not read
    X, report = newton_minimize(SOFTMAX, np.reshape(np.asarray(W0, float), (G, K * F1)), _contiguous(PhiT), unused,
                                unused, _contiguous(Yt), l2, max_iter, tol, absmax)
    W = X.reshape(np.shape(W0))
    return (W, report) if full_output else W


def _contiguous(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


# --------------------------------------------------------------------------------------
# binary logistic
# --------------------------------------------------------------------------------------
def _logistic_arrays(w_flat, Phi, pos, neg):
    P = np.asarray(pos, float)
    Q = np.asarray(neg, float)
    P = P[None] if P.ndim == 1 else P
    Q = Q[None] if Q.ndim == 1 else Q
    PhiT = _contiguous(np.asarray(Phi, float).T)
    if (Q.shape != P.shape or P.ndim != 2 or P.shape[1] != PhiT.shape[1]
            or np.size(w_flat) != P.shape[0] * PhiT.shape[0]):
        raise ModelError(f"logistic regression: Phi {np.shape(Phi)}, pos {np.shape(pos)}, neg {np.shape(neg)} and "
                         f"w {np.shape(w_flat)} do not fit (expected Phi (n, F+1), pos/neg ([G,] n), w (G (F+1),))")
    W = _contiguous(np.reshape(w_flat, (P.shape[0], PhiT.shape[0])))
    return W, PhiT, _contiguous(P), _contiguous(Q)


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
    W, PhiT, P, Q = _logistic_arrays(w_flat, Phi, pos, neg)
    f, g, _ = logistic_pass(W, np.ones(len(W), dtype=np.bool_), PhiT, P, Q, float(l2), GRADIENT)
    return float(f.sum()), g.ravel()


def logistic_hessian(w_flat: np.ndarray, Phi: np.ndarray, pos: np.ndarray, neg: np.ndarray, l2: float) -> np.ndarray:
    """The Hessian of :func:`logistic_objective`, one block per group, (G, F+1, F+1):

    H_g = sum_n (p_gn + q_gn) sigmoid(z_gn) sigmoid(-z_gn) phi_n phi_n^T + l2 I.
    """
    W, PhiT, P, Q = _logistic_arrays(w_flat, Phi, pos, neg)
    return logistic_pass(W, np.ones(len(W), dtype=np.bool_), PhiT, P, Q, float(l2), HESSIAN)[2]


def fit_logistic(Phi: np.ndarray, pos: np.ndarray, neg: np.ndarray, w0: np.ndarray, l2: float = TRANSITION_L2,
                 max_iter: int = NEWTON_MAX_ITER, tol: float = NEWTON_TOL, full_output: bool = False):
    """Weighted binary logistic regression p(positive | phi) = sigmoid(w . phi), soft targets.

    Minimises :func:`logistic_objective` by Newton's method from ``w0`` (see the module docstring).

    Parameters
    ----------
    Phi : array (n, F+1)
    pos, neg : arrays (n,) or (G, n)
        Expected counts of the positive and the negative outcome of every sample.
    w0 : array (F+1,) or (G, F+1)
    l2 : float
    max_iter : int
        Newton step cap (``NEWTON_MAX_ITER``).
    tol : float
        Stopping tolerance per sample on lambda^2 / 2 (``NEWTON_TOL``).
    full_output : bool
        Also return the :class:`NewtonReport`.

    Returns
    -------
    w : array like ``w0`` (and the report if ``full_output``)
    """
    Phi = np.asarray(Phi, float)
    P = np.asarray(pos, float)
    Q = np.asarray(neg, float)
    w0 = np.asarray(w0, float)
    G = 1 if w0.ndim == 1 else w0.shape[0]
    if Phi.ndim != 2:
        raise ModelError(f"logistic regression: Phi must be (n, F+1), got {Phi.shape}")
    n, F1 = Phi.shape
    shape = (n,) if w0.ndim == 1 else (G, n)
    if P.shape != shape or Q.shape != shape or w0.shape[-1] != F1:
        raise ModelError(f"logistic regression: Phi {Phi.shape}, pos {P.shape}, neg {Q.shape} and w0 {w0.shape} "
                         "do not fit (expected Phi (n, F+1), pos/neg ([G,] n), w0 ([G,] F+1))")
    P2, Q2 = (P[None], Q[None]) if P.ndim == 1 else (P, Q)
    return fit_logistic_T(np.ascontiguousarray(Phi.T), P2, Q2, w0, l2, max_iter, tol, full_output)


def fit_logistic_T(PhiT: np.ndarray, P: np.ndarray, Q: np.ndarray, w0: np.ndarray, l2: float = TRANSITION_L2,
                   max_iter: int = NEWTON_MAX_ITER, tol: float = NEWTON_TOL, full_output: bool = False,
                   absmax: np.ndarray | None = None):
    """:func:`fit_logistic` in the kernels' layout, without copies: ``PhiT`` (F+1, n), the soft
    weights ``P``, ``Q`` (G, n), all C-contiguous float64; ``w0`` (F+1,) or (G, F+1); ``absmax``
    the design's :func:`column_absmax` (computed when not given)."""
    G, n = P.shape
    F1 = PhiT.shape[0]
    if PhiT.ndim != 2 or PhiT.shape[1] != n or Q.shape != P.shape or np.size(w0) != G * F1:
        raise ModelError(f"logistic regression: PhiT {PhiT.shape}, pos {P.shape}, neg {Q.shape} and w0 {np.shape(w0)} "
                         "do not fit (expected PhiT (F+1, n), pos/neg (G, n), w0 ([G,] F+1))")
    X, report = newton_minimize(LOGISTIC, np.reshape(np.asarray(w0, float), (G, F1)), _contiguous(PhiT),
                                _contiguous(P), _contiguous(Q), np.empty((G, 1, 0)), l2, max_iter, tol, absmax)
    w = X.reshape(np.shape(w0))
    return (w, report) if full_output else w
