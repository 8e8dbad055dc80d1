"""A robust autoregressive emission: a linear Student-t residual per mode.

    s_t+1 - s_t | rho_t = k  ~  t_nu_k(A_k x_t, Sigma_k)
                             =  int N(y | A_k x_t, Sigma_k / u) Gamma(u | nu_k/2, rate nu_k/2) du

with the regressors x_t of the model's design (default [m, a_t, 1]), as
:class:`~contacthmm.parts.emission_residual.ResidualGaussianEmission` but with heavier tails:
a sample far from every mode's regression (an impact, a sensor spike) costs a log-likelihood
that grows like log delta^2 instead of delta^2 / 2, so it neither drags a mode's regression nor
decides the modes around it.  nu_k -> inf is the Gaussian residual.

EM over the latent scales u_t (Liu & Rubin 1995; Peel & McLachlan 2000 for mixtures, here with
the modes' posteriors gamma_t(k) from the engine's forward-backward):

* E-step, every step and mode: E[u | y_t, k] = (nu_k + Dy) / (nu_k + delta_tk^2), delta_tk^2 the
  squared Mahalanobis distance ||L_k^-1 (y_t - A_k x_t)||^2 at the current parameters;
* M-step for A_k and Sigma_k: the Gaussian residual's weighted least squares with the weights
  w_tk = gamma_t(k) E[u | y_t, k] and the normaliser n_k = sum_t gamma_t(k):

      A_k     = (sum_t w_tk y_t x_t^T) (sum_t w_tk x_t x_t^T + lambda I)^-1
      S_k     = (sum_t w_tk r_t r_t^T + lambda A_k A_k^T) / n_k,     r_t = y_t - A_k x_t
      Sigma_k = S_k constrained to the covariance type, its eigenvalues floored at sigma_floor^2

  (the same ridge, floor and covariance types, :mod:`contacthmm.parts.covariance`);
* degrees of freedom (ECME: the observed-data objective, at the new A_k and Sigma_k): nu_k
  maximises sum_t gamma_t(k) log t_nu(y_t | A_k x_t, Sigma_k), whose stationarity equation

      psi((nu + Dy)/2) - psi(nu/2) + (1/n_k) sum_t gamma_t(k) [ (delta_tk^2 - Dy) / (nu + delta_tk^2)
                                                                - log(1 + delta_tk^2 / nu) ] = 0

  is solved by ``scipy.optimize.brentq`` in an interval of a geometric grid on [:data:`DOF_MIN`,
  :data:`DOF_MAX`] where its left side falls from positive to negative; the root, the grid, both
  ends and the current nu_k are compared by the objective itself and the best is kept, so the
  step never lowers it.  By default (``tied_dof=True``) one nu maximises the sum of that
  objective over the modes (the same equation with the sums over t and k); ``tied_dof=False``
  fits one per mode; with ``fit_dof=False`` nu_k stays at ``dof``.

No step lowers sum_t sum_k gamma_t(k) log t_nu_k(y_t | A_k x_t, Sigma_k) plus :meth:`log_prior`
(the E-step over u is exact and each block of the M-step a constrained maximiser: an EM step
for the scales inside the EM step for the modes), so the switching model's EM stays monotone.

The log-density, written once in this module's rows: for mode k with scale matrix
Sigma_k = L_k L_k^T, W_k = L_k^-1 and D the dimension of y,

    log t_nu_k(y | A_k x, Sigma_k) = c_k + g(nu_k) - (nu_k + D)/2 log(1 + delta^2 / nu_k),
    delta^2 = ||W_k (y - A_k x)||^2,
    g(nu)   = lgamma((nu + D)/2) - lgamma(nu/2) - D/2 log(nu/2),

where c_k = sum_i log (W_k)_ii - D/2 log(2 pi) is the Gaussian normaliser of
:mod:`contacthmm.parts.rows_gaussian` (reused here with that module's whitened quadratic form,
not written again).  As nu -> inf, g(nu) -> 0 and the last term -> -delta^2 / 2: the Gaussian
log-density.  The rows (compiled with numba, ``inline="always"``; the plain-Python ones are
spliced by the engine into the kernels it generates, :mod:`contacthmm.engine.generated`):

* :func:`residual_mahalanobis`, :func:`student_t_log_density`, :func:`scale_weight` --
  delta^2 of one step, the log-density from delta^2, E[u | y] from delta^2;
* :func:`student_t_row` -- the log-density row of one step;
* :func:`student_t_gram_statistics` -- the statistics row: the scale-weighted Gram sums
  G_k += gamma_t(k) E[u_t | y_t, k] z_t z_t^T of z_t = [x_t, y_t], from which the M-step's
  weighted least squares are solved;
* :func:`student_t_lane_row` and :func:`student_t_gram_lane_statistics` -- the same two as lane
  rows (the lane kernel's template, :mod:`contacthmm.engine.kernels_lanes`: m consecutive flat
  steps of a lane-major block z of [x, y]; the Gram sums of a whole block over
  :func:`contacthmm.parts.rows_lanes.weighted_gram_lanes`);
* :func:`student_t_block_statistics` -- the statistics row in the block form of STARHMM-EE's
  fused kernel.

:meth:`StudentTResidualEmission.row_parameters` declares them.  The engine generates from them
EM with dense transitions (the ARHMMs) on the fused kernel, whose statistics give A_k and
Sigma_k (and, with ``fit_dof``, whose per-step posteriors gamma give nu_k) -- on its lane form,
8 sequences at once, where the batch's lane layout pays (fitted or fixed nu alike: the lane
kernel keeps the posteriors too); EM and scoring with STARHMM-EE's entry-exit transitions on
its fused kernel, from the lane log-density row and the block statistics row (the same
statistics, in an ``engine.em_stats.EEStatistics``); EM with STARHMM-STD's transitions on the
general log-space path (the log-likelihoods of the generated kernel, the posteriors from
``engine.messages.smooth``, then this part's M-step from ``gamma``); and the online filters'
compiled step.  Its own kernels (the log-likelihoods, the Mahalanobis distances) are compiled
and, on batches of ``PARALLEL_MIN_ROWS`` rows or more, split over the engine's threads; on the
general path the u-weighted Gram matrices are the residual emission's kernel
(:func:`contacthmm.parts._residual_kernels.weighted_gram`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.special import betaln, digamma, gammaincinv, gammaln

from contacthmm.engine.threads import split_over_threads
from contacthmm.errors import ModelError
from contacthmm.names import COVARIANCE_TYPES
from contacthmm.parts.base import Batch, field_path, one_hot, part_reader, part_repr
from contacthmm.parts.covariance import STRUCTURE_RTOL, covariance_model
from contacthmm.parts.emission_residual import COVARIANCE_FLOOR_STD, EMISSION_RIDGE
from contacthmm.parts.rows_gaussian import (
    INLINE,
    density_factors,
    log_normalizer,
    residual_log_density,
    residual_log_density_lane,
    weighted_gram_block,
    weighted_gram_step,
)
from contacthmm.parts.rows_lanes import weighted_gram_lanes

#: Degrees of freedom nu_k at the start of EM when they are fitted: tails clearly heavier than
#: a Gaussian's (an excess kurtosis of 6 / (nu - 4) = 1) while still close to it in the bulk.
DOF_START = 10.0

#: Smallest degrees of freedom (the Cauchy residual): below it the residual has no mean and a
#: mode's regression A_k x would no longer be its expected state change.
DOF_MIN = 1.0

#: Largest degrees of freedom: at nu = 1e6 the density differs from the Gaussian's by about
#: (delta^4 - 2 D delta^2) / (4 nu) nats, nothing a fit can tell apart; the bound also keeps
#: the log-gamma terms accurate.
DOF_MAX = 1e6

#: Interior points of the geometric grid on [DOF_MIN, DOF_MAX] whose values bracket the root
#: for ``brentq`` (:func:`choose_dof`): neighbours 1.5x apart, so the search starts on an
#: interval of a half instead of six decades.
DOF_GRID = 32

#: brentq's tolerances for nu (absolute and relative): far below what the data can resolve.
DOF_XTOL = 1e-10
DOF_RTOL = 1e-12

#: Rows per chunk of the kernels (chunks are the unit of the thread split).
_CHUNK = 4096

#: Batches with fewer rows than this run on one thread.
PARALLEL_MIN_ROWS = 20_000


# -- the rows: the part's maths, written once (the engine splices the plain-Python ones into the
# kernels it generates; the compiled ones are called from them) ------------------------------
@njit(cache=True, inline=INLINE)
def residual_mahalanobis(y, ty, X, tx, A, Linv, zero, k, r):
    """delta^2 = ||W_k (y[ty] - A_k X[tx])||^2 of one step, the residual left in the scratch r
    (Dy,): the Gaussian row evaluated with a zero normaliser ``zero`` (K,) is -delta^2 / 2."""
    return -2.0 * residual_log_density(y, ty, X, tx, A, Linv, zero, k, r)


@njit(cache=True, inline=INLINE)
def student_t_log_density(delta2, nu, log_const, D):
    """log t_nu(y | A_k x, Sigma_k) from delta^2, with ``log_const`` = c_k + g(nu_k)
    (:func:`student_t_log_normalizer`) and D the dimension of y."""
    return log_const - 0.5 * (nu + D) * np.log1p(delta2 / nu)


@njit(cache=True, inline=INLINE)
def scale_weight(delta2, nu, D):
    """E[u | y] = (nu + D) / (nu + delta^2): the posterior mean of the latent scale."""
    return (nu + D) / (nu + delta2)


def student_t_row(y, t, X, A, Linv, nu, log_const, zero, k, r):
    """log t_nu_k(y_t | A_k x_t, Sigma_k) of step t: y (T, Dy), X (T, R), A (K, Dy, R), Linv
    (K, Dy, Dy), nu (K,), log_const (K,) = c_k + g(nu_k), zero (K,) zeros, r a (Dy,) scratch."""
    d2 = residual_mahalanobis(y, t, X, t, A, Linv, zero, k, r)
    return student_t_log_density(d2, nu[k], log_const[k], y.shape[1])


def student_t_gram_statistics(y, t, X, A, Linv, nu, log_const, zero, gamma, G, scratch):
    """G[k] += gamma[k] E[u_t | y_t, k] z_t z_t^T, lower triangle, for every mode k: z_t =
    [x_t, y_t], gamma (K,) the posterior of step t, G (K, R + Dy, R + Dy), ``scratch`` at least
    R + Dy + K long (the residual, then z_t, and the K weights after them)."""
    R = X.shape[1]
    Dy = y.shape[1]
    P = R + Dy
    K = gamma.shape[0]
    r = scratch[:Dy]
    for k in range(K):
        d2 = residual_mahalanobis(y, t, X, t, A, Linv, zero, k, r)
        scratch[P + k] = gamma[k] * scale_weight(d2, nu[k], Dy)
    weighted_gram_step(y, t, X, scratch[P:P + K], G, scratch)


def student_t_lane_row(z, R, c0, m, A, Linv, nu, log_const, zero, k, r, wv, out):
    """out[x] = log t_nu_k(y_x | A_k x_x, Sigma_k) for the m flat steps x < m from column c0 of
    the lane-major block z (R + Dy, .): the Gaussian lane row with a zero normaliser gives
    -delta^2 / 2, then the log-density of :func:`student_t_log_density`; ``r`` (Dy, >= m) and
    ``wv`` (>= m) are scratch."""
    residual_log_density_lane(z, R, c0, m, A, Linv, zero, k, r, wv, out)
    D = A.shape[1]
    for x in range(m):
        out[x] = student_t_log_density(-2.0 * out[x], nu[k], log_const[k], D)


def student_t_gram_lane_statistics(modes, z, R, base, nw, A, Linv, nu, log_const, zero, gamma, work, r, wv, sums,
                                   gram_c):
    """gram_c[k] += sum_x gamma[k, x] E[u_x | y_x, k] z_x z_x^T (lower triangle) over the flat
    steps x < nw of a block from column ``base`` of z, for every mode k (K = len(modes)).

    The weights go to ``work`` (K, >= nw), a tile of r.shape[1] steps at a time (the scratch
    ``r`` (Dy, tile), ``wv`` (tile,) of the lane row), then one weighted Gram pass; on padding
    gamma is 0 (and z = 0, so delta^2 = 0 and the weight finite): nothing is added."""
    K = len(modes)
    D = A.shape[1]
    tile = r.shape[1]
    for x0 in range(0, nw, tile):
        m = min(tile, nw - x0)
        for k in range(K):
            wk = work[k, x0:x0 + m]
            gk = gamma[k, x0:x0 + m]
            residual_log_density_lane(z, R, base + x0, m, A, Linv, zero, k, r, wv, wk)   # -delta^2 / 2
            for x in range(m):
                wk[x] = gk[x] * scale_weight(-2.0 * wk[x], nu[k], D)
    weighted_gram_lanes(modes, work, z, base, nw, sums, gram_c)


def student_t_block_statistics(Z, R, n, A, Linv, nu, log_const, zero, gamma, G, res, wv, tmp):
    """G[k] += sum_u gamma[k * n + u] E[u_u | y_u, k] z_u z_u^T, lower triangles, over the n columns
    of the block Z (the block form of :func:`student_t_gram_statistics`); gamma is overwritten
    by the scale-weighted posteriors."""
    D = A.shape[1]
    for k in range(A.shape[0]):
        residual_log_density_lane(Z, R, 0, n, A, Linv, zero, k, res, wv, tmp)   # -delta^2 / 2
        gk = gamma[k * n:(k + 1) * n]
        for u in range(n):
            gk[u] *= scale_weight(-2.0 * tmp[u], nu[k], D)
    weighted_gram_block(gamma, Z, n, G)


def dof_log_term(nu, D):
    """g(nu) = lgamma((nu + D)/2) - lgamma(nu/2) - D/2 log(nu/2), elementwise.

    The difference of log-gammas is computed as lgamma(D/2) - log B(nu/2, D/2), which stays
    accurate for large nu, where each log-gamma is large and their difference small."""
    nu = np.asarray(nu, dtype=float)
    return gammaln(0.5 * D) - betaln(0.5 * nu, 0.5 * D) - 0.5 * D * np.log(0.5 * nu)


def student_t_log_normalizer(inverse_factor: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """c_k + g(nu_k) of every mode, (K,), from the inverse Cholesky factors (K, D, D) and the
    degrees of freedom (K,)."""
    D = inverse_factor.shape[-1]
    return log_normalizer(inverse_factor) + dof_log_term(nu, D)


# -- the compiled kernels ------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _rows_range(c0, c1, y, X, A, Linv, nu, log_const, log_density, out):
    """Rows of chunks c0 .. c1-1 into ``out`` (T, K): log t_nu_k(y_t | A_k x_t, Sigma_k) with
    ``log_density``, else delta_tk^2."""
    T, Dy = y.shape
    K = A.shape[0]
    zero = np.zeros(K)
    r = np.empty(Dy)
    for t in range(c0 * _CHUNK, min(T, c1 * _CHUNK)):
        for k in range(K):
            d2 = residual_mahalanobis(y, t, X, t, A, Linv, zero, k, r)
            out[t, k] = student_t_log_density(d2, nu[k], log_const[k], Dy) if log_density else d2


@njit(cache=True)
def _scale_weights(d2, nu, Dy):
    T, K = d2.shape
    out = np.empty((T, K))
    for t in range(T):
        for k in range(K):
            out[t, k] = scale_weight(d2[t, k], nu[k], Dy)
    return out


def _rows(y, X, factors, log_density: bool) -> np.ndarray:
    """:func:`_rows_range` over all rows, the chunks split over the engine's threads from
    ``PARALLEL_MIN_ROWS`` rows on (disjoint rows: the same numbers on any number of threads)."""
    out = np.empty((len(y), factors[0].shape[0]))
    n_chunks = (len(y) + _CHUNK - 1) // _CHUNK
    split_over_threads(lambda c0, c1: _rows_range(c0, c1, y, X, *factors, log_density, out), n_chunks,
                       len(y) >= PARALLEL_MIN_ROWS)
    return out


def check_dof(value, what: str = "dof", error=ModelError) -> float:
    """``value`` as a float degrees of freedom in [DOF_MIN, DOF_MAX], or ``error`` naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{what} must be a number in [{DOF_MIN:g}, {DOF_MAX:g}], got {value!r}")
    v = float(value)
    if not (DOF_MIN <= v <= DOF_MAX):   # also refuses NaN
        raise error(f"{what} must be in [{DOF_MIN:g}, {DOF_MAX:g}] (degrees of freedom of the Student-t "
                    f"residual; larger is closer to the Gaussian), got {value!r}")
    return v


@njit(cache=True)
def dof_sums(g, d2, nus, D):
    """The sums of the degrees-of-freedom equation at every nu of ``nus`` (M,), each one pass
    over the steps: (sum_t g_t log(1 + d2_t / nu), sum_t g_t [(d2_t - D) / (nu + d2_t)
    - log(1 + d2_t / nu)]), two arrays (M,).  Both sums share each step's logarithm (the one
    expensive operation of a step)."""
    log1p_sums = np.zeros(nus.shape[0])
    score_sums = np.zeros(nus.shape[0])
    for i in range(nus.shape[0]):
        nu = nus[i]
        a = 0.0
        b = 0.0
        for t in range(g.shape[0]):
            lg = np.log1p(d2[t] / nu)
            a += g[t] * lg
            b += g[t] * ((d2[t] - D) / (nu + d2[t]) - lg)
        log1p_sums[i] = a
        score_sums[i] = b
    return log1p_sums, score_sums


def fit_dof(g: np.ndarray, d2: np.ndarray, D: int, current: float) -> float:
    """The degrees of freedom in [DOF_MIN, DOF_MAX] that maximise sum_t g_t log t_nu(y_t) given
    the weights g (T,) and the squared Mahalanobis distances d2 (T,) of one mode: the root of
    the ECME equation (module docstring) if it changes sign on the interval, compared with both
    ends and ``current`` by the objective (the best is returned, so the objective never drops)."""
    keep = g > 0   # steps of another mode add nothing
    g, d2 = np.ascontiguousarray(g[keep], dtype=float), np.ascontiguousarray(d2[keep], dtype=float)

    def sums(nus):
        return dof_sums(g, d2, np.asarray(nus, dtype=float), float(D))

    return choose_dof(sums, float(g.sum()), D, current)


def choose_dof(sums, n: float, D: int, current: float) -> float:
    """:func:`fit_dof`'s rule on the data's sums alone: ``sums(nus)`` gives, for the degrees of
    freedom ``nus`` (a list), the arrays sum_t g_t log(1 + d2_t / nu) and
    sum_t g_t [(d2_t - D) / (nu + d2_t) - log(1 + d2_t / nu)] (those of every nu asked at once,
    so that a streamed fit reads its data once per call); ``n`` = sum_t g_t.

    One call evaluates the objective and the ECME equation at the current nu, both ends and
    the :data:`DOF_GRID` points of a geometric grid between them; every interval of the grid
    where the equation falls from positive to negative holds a maximum, and ``brentq`` finds
    the root in the interval whose ends have the largest objective (one call per step: 4 to 10
    on a grid interval, where the whole range took about 30).
    The best of the current nu, the ends, the grid and the root by the objective is returned:
    the step never lowers it."""
    from scipy.optimize import brentq   # here: scipy.optimize costs the registry's import a tenth of a second

    if not n > 0:
        return float(current)
    grid = list(np.geomspace(DOF_MIN, DOF_MAX, DOF_GRID + 2))   # (the ends included)
    candidates = [float(current)] + [float(v) for v in grid]
    log1p_sums, score_sums = sums(candidates)
    known = {nu: (a, b) for nu, a, b in zip(candidates, log1p_sums, score_sums)}

    def at(nu):   # (log1p sum, score sum) at nu: one call unless already asked
        if nu not in known:
            a, b = sums([nu])
            known[nu] = (a[0], b[0])
        return known[nu]

    def objective(nu):   # the nu-dependent part of sum_t g_t log t_nu(y_t)
        return float(n * dof_log_term(nu, D) - 0.5 * (nu + D) * at(nu)[0])

    def score(nu):       # 2 / n times its derivative in nu (the ECME equation)
        return float(digamma(0.5 * (nu + D)) - digamma(0.5 * nu) + at(nu)[1] / n)

    values = [objective(c) for c in candidates]
    on_grid = values[1:]
    falls = [i for i in range(len(grid) - 1) if score(grid[i]) > 0 > score(grid[i + 1])]
    if falls:
        i = max(falls, key=lambda i: max(on_grid[i], on_grid[i + 1]))
        root = brentq(score, grid[i], grid[i + 1], xtol=DOF_XTOL, rtol=DOF_RTOL)
        candidates.append(root)
        values.append(objective(root))
    return candidates[int(np.argmax(values))]   # the first of equal values: the current nu


class StudentTResidualEmission:
    """Per-mode linear Student-t model of the state change (see the module docstring).

    Parameters
    ----------
    n_modes, n_targets, n_regressors : int, optional
        K, Dy (the modelled state dimensions) and R (the regressors x); without them the part is
        a template of hyper-parameters, sized by :meth:`build` from a model's design.
    ridge : float
        lambda of the regressions (as :data:`contacthmm.parts.emission_residual.EMISSION_RIDGE`).
    covariance_floor_std : float
        Smallest standard deviation of every residual direction of Sigma_k.
    covariance_type : {"full", "diag", "spherical", "tied"}
        Structure of the scale matrices Sigma_k (:mod:`contacthmm.parts.covariance`).
    dof : float
        Degrees of freedom nu: the start of every mode's nu_k (``fit_dof=True``) or their fixed
        value (``fit_dof=False``); in [:data:`DOF_MIN`, :data:`DOF_MAX`].
    fit_dof : bool
        Fit the degrees of freedom in the M-step (default) or keep them at ``dof``.
    tied_dof : bool
        Fit one nu shared by all modes (default; it maximises the objective summed over the
        modes), or one per mode (False).  With spikes in the data, a mode with its own nu can
        turn into a heavy-tailed mode that collects the outliers, which a shared nu cannot
        (``benchmarks/bench_robust.py`` measures both: on spiky MuJoCo pushes the shared nu keeps
        the mass error near the Gaussian's on clean data, nu per mode does not).

    Attributes
    ----------
    A_ : array (K, Dy, R)
        Regression matrices (the residual's location is A_k x).
    Sigma_ : array (K, Dy, Dy)
        Scale matrices; the residual's covariance is Sigma_k nu_k / (nu_k - 2) for nu_k > 2.
    dof_ : array (K,)
        Degrees of freedom nu_k.
    """

    kind = "student-t"
    hyper_parameters = ("ridge", "covariance_floor_std", "covariance_type", "dof", "fit_dof", "tied_dof")
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, n_targets: int | None = None, n_regressors: int | None = None, *,
                 ridge: float = EMISSION_RIDGE, covariance_floor_std: float = COVARIANCE_FLOOR_STD,
                 covariance_type: str = "full", dof: float = DOF_START, fit_dof: bool = True,
                 tied_dof: bool = True):
        sizes = (n_modes, n_targets, n_regressors)
        self.n_modes, self.n_targets, self.n_regressors = (None if n is None else int(n) for n in sizes)
        self.ridge = float(ridge)
        self.covariance_floor_std = float(covariance_floor_std)
        self.covariance_type = covariance_model(covariance_type).name
        self.dof = check_dof(dof)
        for name, value in (("fit_dof", fit_dof), ("tied_dof", tied_dof)):
            if not isinstance(value, (bool, np.bool_)):
                raise ModelError(f"{name} must be True or False, got {value!r}")
        self.fit_dof = bool(fit_dof)
        self.tied_dof = bool(tied_dof)
        if None not in sizes:   # else a template, sized by ``build``
            K, Dy, R = self.n_modes, self.n_targets, self.n_regressors
            self.A_ = np.zeros((K, Dy, R))
            self.Sigma_ = np.broadcast_to(np.eye(Dy), (K, Dy, Dy)).copy()
            self.dof_ = np.full(K, self.dof)

    @classmethod
    def build(cls, n_modes: int, design, *, ridge: float = EMISSION_RIDGE,
              covariance_floor_std: float = COVARIANCE_FLOOR_STD, covariance_type: str = "full",
              dof: float = DOF_START, fit_dof: bool = True, tied_dof: bool = True) -> "StudentTResidualEmission":
        """A sized part: K = ``n_modes``, Dy = ``design.n_targets``, R = ``design.n_regressors``."""
        return cls(n_modes, design.n_targets, design.n_regressors, ridge=ridge, covariance_floor_std=covariance_floor_std,
                   covariance_type=covariance_type, dof=dof, fit_dof=fit_dof, tied_dof=tied_dof)

    # -- densities ------------------------------------------------------------------------
    def _data(self, batch: Batch):
        return (np.ascontiguousarray(batch.targets, dtype=float), np.ascontiguousarray(batch.regressors, dtype=float))

    def _factors(self):
        """(A, Linv, nu, log_const) of the kernels.  Kept for the parameters they were computed
        from (compared by value, so that changing a parameter in place is seen): an online filter
        calls :meth:`log_likelihoods` once per sample with the same parameters."""
        key = (self.A_.tobytes(), self.Sigma_.tobytes(), np.asarray(self.dof_, dtype=float).tobytes())
        cached = getattr(self, "_factor_cache", None)
        if cached is None or cached[0] != key:
            Linv, _ = density_factors(self.Sigma_, "mode")
            nu = np.ascontiguousarray(self.dof_, dtype=float)
            cached = (key, (np.ascontiguousarray(self.A_, dtype=float), Linv, nu, student_t_log_normalizer(Linv, nu)))
            self._factor_cache = cached
        return cached[1]

    def row_parameters(self) -> dict:
        """The part's compiled rows (:mod:`contacthmm.engine.generated`): ``{"row": "student-t",
        "log_density": student_t_row, "statistics": student_t_gram_statistics, "statistics_size":
        R + Dy, "needs_gamma": fit_dof, "n_modes": K, "parameters": (A (K, Dy, R), Linv (K, Dy, Dy),
        nu (K,), log_const (K,), zeros (K,))}`` (the rows above).  The
        statistics are the scale-weighted Gram sums :meth:`m_step` solves from; the degrees of
        freedom are fitted from the per-step posteriors (``needs_gamma``).  The same two as lane
        rows, ``"lane_log_density": student_t_lane_row`` and ``"lane_statistics":
        student_t_gram_lane_statistics``, for the lane kernel (``engine.kernels_lanes``), and the
        statistics in block form, ``"block_statistics": student_t_block_statistics``, for
        STARHMM-EE's fused kernel (with the lane log-density row over a sequence's block)."""
        A, Linv, nu, log_const = self._factors()
        return {"row": "student-t", "log_density": student_t_row, "statistics": student_t_gram_statistics,
                "statistics_size": self.n_regressors + self.n_targets, "needs_gamma": self.fit_dof,
                "n_modes": self.n_modes, "parameters": (A, Linv, nu, log_const, np.zeros(self.n_modes)),
                "lane_log_density": student_t_lane_row, "lane_statistics": student_t_gram_lane_statistics,
                "block_statistics": student_t_block_statistics}

    def mahalanobis(self, batch: Batch) -> np.ndarray:
        """delta_tk^2 = ||L_k^-1 (y_t - A_k x_t)||^2 of every step and mode, (T_total, K)."""
        return _rows(*self._data(batch), self._factors(), False)

    def log_likelihoods(self, batch: Batch) -> np.ndarray:
        """log t_nu_k(y_t | A_k x_t, Sigma_k) for every step and mode, (T_total, K)."""
        return _rows(*self._data(batch), self._factors(), True)

    def expected_scales(self, batch: Batch) -> np.ndarray:
        """E[u_t | y_t, rho_t = k] = (nu_k + Dy) / (nu_k + delta_tk^2), (T_total, K)."""
        return _scale_weights(self.mahalanobis(batch), self._factors()[2], self.n_targets)

    def mean(self, modes: np.ndarray, regressors: np.ndarray) -> np.ndarray:
        """E[y | rho, x] = A_rho x (the location; nu_k >= 1 keeps it the mean): (n,) modes,
        (n, R) regressors -> (n, Dy)."""
        return np.einsum("nij,nj->ni", self.A_[modes], regressors)

    def sample(self, modes: np.ndarray, rng: np.random.Generator, *, regressors: np.ndarray | None = None
               ) -> np.ndarray:
        """Draw y ~ t_nu_rho(A_rho x, Sigma_rho) for n samples: u ~ Gamma(nu/2, rate nu/2) by
        inverse CDF from ``rng.random(n)``, then y = A_rho x + L_rho eps / sqrt(u) with
        eps = ``rng.standard_normal((n, Dy))``.  modes (n,), regressors (n, R) -> (n, Dy).

        Drawn this way (uniforms, then normals, one call each) the samples of several
        trajectories can be computed together (``inference.prediction``)."""
        if regressors is None:
            raise ModelError("the Student-t residual emission samples y given the regressors x: pass regressors=(n, R)")
        modes = np.asarray(modes, dtype=np.int64)
        half = 0.5 * self.dof_[modes]
        # 1 - U lies in (0, 1]: u > 0, and u = inf (y at the location) only for U = 0
        u = gammaincinv(half, 1.0 - rng.random(len(modes))) / half
        L = np.linalg.cholesky(self.Sigma_)[modes]
        eps = rng.standard_normal((len(modes), self.n_targets))
        return self.mean(modes, regressors) + np.einsum("nij,nj->ni", L, eps) / np.sqrt(u)[:, None]

    # -- learning -------------------------------------------------------------------------
    def _fit_gram(self, G: np.ndarray, n: np.ndarray) -> None:
        """A_k and Sigma_k from G_k = sum_t w_tk z_t z_t^T (z = [x, y]) and n_k = sum_t gamma_t(k)."""
        K, Dy, R = self.n_modes, self.n_targets, self.n_regressors
        S_all = np.empty((K, Dy, Dy))
        for k in range(K):
            Sxx, Sxy, Syy = G[k, :R, :R], G[k, :R, R:], G[k, R:, R:]
            A = np.linalg.solve(Sxx + self.ridge * np.eye(R), Sxy).T
            S = ((Syy - A @ Sxy - Sxy.T @ A.T + A @ Sxx @ A.T + self.ridge * A @ A.T) / n[k] if n[k] > 0
                 else np.zeros((Dy, Dy)))
            self.A_[k] = A
            S_all[k] = 0.5 * (S + S.T)
        kind = covariance_model(self.covariance_type)
        constrained = S_all if kind.name == "full" else kind.constrain(S_all, np.maximum(n, 0.0))
        self.Sigma_ = kind.floored(constrained, self.covariance_floor_std ** 2)

    def _fit_weighted(self, batch: Batch, gamma: np.ndarray, weights: np.ndarray) -> None:
        from contacthmm.parts import _residual_kernels as kern

        y, X = self._data(batch)
        gram = kern.weighted_gram if len(y) >= kern.PARALLEL_MIN_ROWS else kern.weighted_gram_serial
        self._fit_gram(gram(np.ascontiguousarray(weights, dtype=float), np.hstack([X, y])), gamma.sum(axis=0))

    def m_step(self, batch: Batch, post) -> None:
        """The E-step over the scales at the current parameters, A_k and Sigma_k by weighted
        least squares, then (``fit_dof``) nu_k by ECME at the new A_k, Sigma_k (module
        docstring), from the posterior's marginals ``post.gamma`` (T_total, K), or from the
        fused kernels' statistics when they carry them (``engine.em_stats.EMStatistics`` or
        ``EEStatistics``: the scale-weighted Gram sums of this part's statistics row and sum_t gamma_t(k), the E-step
        over the scales done in the kernel; ``gamma`` too when ``fit_dof``)."""
        if getattr(post, "gram", None) is not None:
            self._fit_gram(post.gram, post.weight)
            gamma = post.gamma
        else:
            gamma = np.asarray(post.gamma, dtype=float)
            self._fit_weighted(batch, gamma, gamma * self.expected_scales(batch))
        if self.fit_dof:
            d2 = self.mahalanobis(batch)
            if self.tied_dof:   # one nu: the objective summed over the modes
                self.dof_ = np.full(self.n_modes, fit_dof(gamma.ravel(), d2.ravel(), self.n_targets, self.dof_[0]))
            else:
                self.dof_ = np.array([fit_dof(gamma[:, k], d2[:, k], self.n_targets, self.dof_[k])
                                      for k in range(self.n_modes)])

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        """A_k, Sigma_k by least squares on the labelled steps (every scale u = 1), nu_k = ``dof``."""
        W = one_hot(labels, self.n_modes)
        self._fit_weighted(batch, W, W)
        self.dof_ = np.full(self.n_modes, self.dof)

    def log_prior(self) -> float:
        """The ridge as a Gaussian prior on A: -lambda/2 sum_k tr(A_k^T Sigma_k^-1 A_k)."""
        inv = np.linalg.inv(self.Sigma_)
        return float(-0.5 * self.ridge * np.einsum("kir,kij,kjr->", self.A_, inv, self.A_))

    def n_parameters(self) -> int:
        """Free parameters: the Gaussian residual's (K Dy R and the covariance type's count) plus
        the fitted degrees of freedom (K, 1 with ``tied_dof``, 0 with ``fit_dof=False``)."""
        Dy = self.n_targets
        n = self.n_modes * Dy * self.n_regressors + covariance_model(self.covariance_type).n_parameters(
            self.n_modes, Dy)
        return n + ((1 if self.tied_dof else self.n_modes) if self.fit_dof else 0)

    # -- text -----------------------------------------------------------------------------
    def formula(self, regressor_names=None) -> str:
        """The emission's equation in one line (``SwitchingModel.describe``); ``regressor_names``
        (R,) name the regressors x."""
        regressor_names = (list(regressor_names) if regressor_names is not None
                           else [f"x{j}" for j in range(self.n_regressors)])
        cov = "" if self.covariance_type == "full" else f", {self.covariance_type} Sigma_k"
        dof = (f"nu = {self.dof:g} fixed" if not self.fit_dof else "one nu fitted" if self.tied_dof
               else "nu_k fitted")
        return f"s_t+1 - s_t ~ Student-t_nu_k(A_k x_t, Sigma_k), x_t = [{', '.join(regressor_names)}]{cov}, {dof}"

    def describe(self, feature_names=None, *, target_names=None) -> list[str]:
        """Per mode, nu_k, every target's regression and its scale; ``feature_names`` (R,) name
        the regressors x, ``target_names`` (Dy,) the targets (shown as ``d<name>``)."""
        xs = list(feature_names) if feature_names is not None else [f"x{j}" for j in range(self.n_regressors)]
        ys = list(target_names) if target_names is not None else [f"y{i}" for i in range(self.n_targets)]
        lines = []
        for k in range(self.n_modes):
            lines.append(f"mode {k}: Student-t, nu = {self.dof_[k]:.3g}")
            for i, s in enumerate(ys):
                coef = " ".join(f"{c:+.4g}*{n}" for c, n in zip(self.A_[k, i], xs))
                lines.append(f"  d{s} = {coef}   (scale {np.sqrt(self.Sigma_[k, i, i]):.3g})")
        return lines

    # -- files ----------------------------------------------------------------------------
    #: The fields of the part in a model file.
    FIELDS = ("kind", "n_modes", "n_targets", "n_regressors", "ridge", "covariance_floor_std", "covariance_type",
              "dof", "fit_dof", "tied_dof", "A", "Sigma", "nu")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_targets": self.n_targets,
                "n_regressors": self.n_regressors, "ridge": self.ridge,
                "covariance_floor_std": self.covariance_floor_std, "covariance_type": self.covariance_type,
                "dof": self.dof, "fit_dof": self.fit_dof, "tied_dof": self.tied_dof,
                "A": self.A_.tolist(), "Sigma": self.Sigma_.tolist(), "nu": self.dof_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "StudentTResidualEmission":
        """The part of :meth:`to_dict`, every field checked by the shared field rules
        (:class:`contacthmm.file_schema.Fields`; ``fields``: the model file's reader, ``path``:
        the part's field path in it, :func:`contacthmm.parts.base.part_reader`): sizes K, Dy, R
        positive integers, ``ridge`` >= 0, ``covariance_floor_std`` > 0, ``covariance_type`` one
        of the types, ``dof`` and every ``nu`` in [DOF_MIN, DOF_MAX] (all equal to ``dof`` when
        ``fit_dof`` is false, all equal when ``tied_dof`` is true), ``A`` (K, Dy, R), ``Sigma``
        (K, Dy, Dy) symmetric positive definite of the type's structure.

        Raises
        ------
        ModelFileError
            Naming the file, the field and the rule it breaks."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, cls.FIELDS)

        def at(name):
            return field_path(path, name)

        f.equal(d["kind"], at("kind"), cls.kind)
        K, Dy, R = (f.integer(d[k], at(k), 1) for k in ("n_modes", "n_targets", "n_regressors"))
        ridge = f.number(d["ridge"], at("ridge"), 0.0)
        floor = f.number(d["covariance_floor_std"], at("covariance_floor_std"), positive=True)
        ctype = f.string(d["covariance_type"], at("covariance_type"), COVARIANCE_TYPES)
        dof = f.number(d["dof"], at("dof"))
        fit = f.boolean(d["fit_dof"], at("fit_dof"))
        tied = f.boolean(d["tied_dof"], at("tied_dof"))
        if not DOF_MIN <= dof <= DOF_MAX:
            f.fail(at("dof"), f"degrees of freedom must be in [{DOF_MIN:g}, {DOF_MAX:g}], got {dof!r}")
        A = f.array(d["A"], at("A"), (K, Dy, R))
        Sigma = f.covariances(d["Sigma"], at("Sigma"), (K, Dy, Dy))
        if not covariance_model(ctype).has_structure(Sigma, STRUCTURE_RTOL):
            f.fail(at("Sigma"), f"must be of covariance_type {ctype!r}")
        nu = f.array(d["nu"], at("nu"), (K,), low=DOF_MIN)
        if np.any(nu > DOF_MAX):
            f.fail(at("nu"), f"degrees of freedom must be <= {DOF_MAX:g}")
        if not fit and np.any(nu != dof):
            f.fail(at("nu"), f"with fit_dof false every nu must equal dof = {dof!r}")
        if tied and np.any(nu != nu[0]):
            f.fail(at("nu"), "with tied_dof true every mode has the same nu")
        part = cls(K, Dy, R, ridge=ridge, covariance_floor_std=floor, covariance_type=ctype, dof=dof, fit_dof=fit,
                   tied_dof=tied)
        part.A_, part.Sigma_, part.dof_ = A, Sigma, nu
        return part
