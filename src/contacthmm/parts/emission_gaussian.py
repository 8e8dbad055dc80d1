"""The emission of the LfD paper's HMM: one full-covariance Gaussian per state on the joint [S, A].

    b_k(o_t) = N(o_t | mu_k, Sigma_k)                                        (Huang & Bajcsy 2020, eq. 1)

M-step (eq. 12-13, weights w_t = gamma_t(k) summed over all demonstrations):

    mu_k    = sum_t w_t o_t / sum_t w_t
    Sigma_k = sum_t w_t (o_t - mu_k)(o_t - mu_k)^T / sum_t w_t + reg_covar I

With ``covariance_type`` other than ``"full"`` (hmmlearn's ``"diag"``, ``"spherical"``,
``"tied"``) Sigma_k is the constrained maximiser from the same statistics before ``reg_covar``
is added (:mod:`contacthmm.parts.covariance`); every type is held as the full (K, D, D) stack.

``reg_covar`` (:data:`REG_COVAR`) is added to the diagonal, as in scikit-learn's
``GaussianMixture``: it keeps Sigma_k invertible when a state sees fewer than D + 1 distinct
points or a dimension that is constant inside the state (the paper's principal variances are
exactly 0 before contact).  It is a floor, not the maximiser of a fixed prior, so
:meth:`GaussianEmission.log_prior` is 0 and Baum-Welch is exactly monotone for
``reg_covar = 0`` and monotone up to O(reg_covar) changes otherwise.
"""

from __future__ import annotations

import numpy as np
from contacthmm.errors import ModelError, ModelFileError
from contacthmm.parts.base import Batch, as_array
from contacthmm.parts.covariance import check_structure, covariance_model
from contacthmm.parts.rows_gaussian import density_factors, inverse_cholesky, log_normalizer

#: Variance added to the diagonal of every state covariance after the M-step (eq. 13).  In the
#: normalised [0, 1] units of :class:`contacthmm.lfd.GaussianHMM` this is a standard deviation
#: of 1e-3, i.e. 0.1 % of a feature's demonstrated range.
REG_COVAR = 1e-6

def precision_cholesky(covariances: np.ndarray, what: str = "state") -> np.ndarray:
    """Upper-triangular P_k = L_k^-T with L_k L_k^T = Sigma_k, for a stack (K, D, D)
    (scikit-learn's "precision Cholesky"; the transpose of the rows' ``Linv``,
    :func:`contacthmm.parts.rows_gaussian.inverse_cholesky`).

    Then (x - mu)^T Sigma^-1 (x - mu) = ||(x - mu) P||^2 and log|Sigma|^-1/2 = sum log diag(P).

    Raises
    ------
    ModelError
        If a covariance is not symmetric positive definite.
    """
    Linv = inverse_cholesky(covariances, what, remedy="increase reg_covar")
    return np.ascontiguousarray(np.swapaxes(Linv, 1, 2))


def log_normalizers(prec_chol: np.ndarray) -> np.ndarray:
    """-D/2 log(2 pi) - 1/2 log|Sigma_k| of every state, (K,), from :func:`precision_cholesky`
    (:func:`contacthmm.parts.rows_gaussian.log_normalizer`)."""
    return log_normalizer(prec_chol)


def log_gaussian_density(X: np.ndarray, means: np.ndarray, prec_chol: np.ndarray,
                         log_norm: np.ndarray | None = None) -> np.ndarray:
    """log N(x_t | mu_k, Sigma_k) for n points and K Gaussians, (n, K): the rows'
    c_k - 1/2 ||L_k^-1 (x_t - mu_k)||^2 (:mod:`contacthmm.parts.rows_gaussian`).

    Parameters
    ----------
    X : array (n, D)
    means : array (K, D)
    prec_chol : array (K, D, D)
        From :func:`precision_cholesky`.
    log_norm : array (K,), optional
        From :func:`log_normalizers` (computed when omitted).
    """
    X = np.ascontiguousarray(X, dtype=float)
    if log_norm is None:
        log_norm = log_normalizers(prec_chol)
    Linv = np.ascontiguousarray(np.swapaxes(prec_chol, 1, 2), dtype=float)
    return _gaussian_log_likelihoods(X, np.ascontiguousarray(means, dtype=float), Linv,
                                     np.ascontiguousarray(log_norm, dtype=float))


def _gaussian_log_likelihoods(obs, means, Linv, const):
    """log N(o_t | mu_k, L_k L_k^T) of every row, (n, K): the residual kernel with x_t = [1], A_k = mu_k."""
    from contacthmm.parts import _residual_kernels as kern

    kernel = (kern.residual_log_likelihoods if len(obs) >= kern.PARALLEL_MIN_ROWS
              else kern.residual_log_likelihoods_serial)
    return kernel(obs, np.ones((len(obs), 1)), np.ascontiguousarray(means[:, :, None]), Linv, const)


def check_covariances(covariances: np.ndarray, where: str, error=ModelError) -> None:
    """Raise ``error`` unless every Sigma_k is symmetric positive definite."""
    c = np.asarray(covariances, float)
    if not np.allclose(c, np.swapaxes(c, 1, 2), rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(c).max()))):
        raise error(f"{where}: a covariance matrix is not symmetric")
    for k in range(c.shape[0]):
        try:
            np.linalg.cholesky(c[k])
        except np.linalg.LinAlgError:
            raise error(f"{where}: the covariance of state {k} is not positive definite") from None


class GaussianEmission:
    """Full-covariance Gaussian emission per state (see the module docstring).

    Parameters
    ----------
    n_modes : int
        Number of states K.
    n_dims : int
        Observation dimension D.
    reg_covar : float
        Variance added to every covariance diagonal after the M-step (:data:`REG_COVAR`).
    covariance_type : {"full", "diag", "spherical", "tied"}
        The covariances' structure (:mod:`contacthmm.parts.covariance`).

    Attributes
    ----------
    means_ : array (K, D)
    covariances_ : array (K, D, D)
        Of the type's structure, held full whatever the type.
    """

    kind = "gaussian"

    def __init__(self, n_modes: int, n_dims: int, reg_covar: float = REG_COVAR, covariance_type: str = "full"):
        self.n_modes = int(n_modes)
        self.n_dims = int(n_dims)
        self.reg_covar = float(reg_covar)
        if not (self.reg_covar >= 0):
            raise ModelError(f"reg_covar must be >= 0, got {reg_covar!r}")
        self.covariance_type = covariance_model(covariance_type).name
        K, D = self.n_modes, self.n_dims
        self.means_ = np.zeros((K, D))
        self.covariances_ = np.broadcast_to(np.eye(D), (K, D, D)).copy()

    # -- likelihood ---------------------------------------------------------------------
    def log_likelihoods(self, batch: Batch) -> np.ndarray:
        """log N(o_t | mu_k, Sigma_k) for every step of ``batch.obs`` and every state, (T_total, K)."""
        X = np.asarray(batch.obs, float)
        if X.ndim != 2 or X.shape[1] != self.n_dims:
            raise ModelError(f"observations must be (T, {self.n_dims}), got {X.shape}")
        _, Linv, const = self.density_parameters()
        return _gaussian_log_likelihoods(np.ascontiguousarray(X), np.ascontiguousarray(self.means_), Linv, const)

    def density_arrays(self, batch: Batch):
        """(y, X, A, Linv, const) of log N(o_t | mu_k, Sigma_k) written as the engine's
        linear-Gaussian density const_k - 1/2 ||Linv_k (y_t - A_k x_t)||^2 with y = o, x_t = [1]
        and A_k = mu_k (``engine.em_stats.em_statistics``)."""
        obs = np.ascontiguousarray(batch.obs, dtype=float)
        if obs.ndim != 2 or obs.shape[1] != self.n_dims:
            raise ModelError(f"observations must be (T, {self.n_dims}), got {obs.shape}")
        ones = batch.cached(("ones_column", len(obs)), lambda: np.ones((len(obs), 1)))   # x_t = [1], made once
        return (obs, ones, *self.density_parameters())

    def density_parameters(self):
        """(A, Linv, const) of :meth:`density_arrays` without the data: A_k = mu_k (K, D, 1),
        Linv_k = L_k^-1 (K, D, D) with L_k L_k^T = Sigma_k, const_k = -log det L_k - D/2 log(2 pi)
        (:func:`contacthmm.parts.rows_gaussian.density_factors`; for a lane layout that holds the
        data, ``engine.em_stats.LaneLayout.build_gaussian``)."""
        Linv, const = density_factors(self.covariances_, "state", remedy="increase reg_covar")
        return np.ascontiguousarray(self.means_[:, :, None]), Linv, const

    def row_parameters(self) -> dict:
        """The parameters of this part's compiled row (:mod:`contacthmm.parts.rows_gaussian`):
        ``{"row": "residual-gaussian", "A": (K, D, 1), "Linv": (K, D, D), "const": (K,)}``, the
        Gaussian N(o | mu_k, Sigma_k) as the residual row with x = [1], A_k = mu_k."""
        A, Linv, const = self.density_parameters()
        return {"row": "residual-gaussian", "A": A, "Linv": Linv, "const": const}

    def marginal(self, dims) -> "GaussianEmission":
        """The emission of the dimensions ``dims`` only: N(o[dims] | mu_k[dims], Sigma_k[dims, dims])."""
        dims = np.asarray(dims, dtype=np.int64)
        part = GaussianEmission(self.n_modes, len(dims), self.reg_covar, self.covariance_type)
        part.means_ = self.means_[:, dims].copy()
        part.covariances_ = self.covariances_[:, dims][:, :, dims].copy()
        return part

    def sample(self, modes: np.ndarray, rng: np.random.Generator, *, regressors: np.ndarray | None = None
               ) -> np.ndarray:
        """Draw o_t ~ N(mu_rho_t, Sigma_rho_t) for n given states (n,), (n, D) (no regressors)."""
        if regressors is not None:
            raise ModelError("the Gaussian emission has no regressors")
        modes = np.asarray(modes, dtype=np.int64)
        L = np.linalg.cholesky(self.covariances_)[modes]
        eps = rng.standard_normal((len(modes), self.n_dims))
        return self.means_[modes] + np.einsum("nij,nj->ni", L, eps)

    # -- learning -----------------------------------------------------------------------
    def _set_covariances(self, S: np.ndarray, nk: np.ndarray) -> None:
        """Sigma_k from the per-state full estimates ``S`` (K, D, D; symmetric, any value where
        n_k = 0) and weights ``nk`` (K,): the covariance type's M-step, plus ``reg_covar``.  A
        state with no responsibility keeps its covariance (a tied one: all keep theirs when no
        state has any)."""
        kind = covariance_model(self.covariance_type)
        if kind.name == "full":
            # no tie between the states: each one's estimate as it is, in a loop of few
            # operations (an EM iteration on small data costs a few hundred microseconds)
            reg = self.reg_covar * np.eye(self.n_dims)
            for k in range(self.n_modes):
                if nk[k] > 0:
                    self.covariances_[k] = S[k] + reg
            return
        seen = nk > 0
        if not np.any(seen):
            return
        S = np.where(seen[:, None, None], S, 0.0)
        C = kind.constrain(S, np.where(seen, nk, 0.0)) + self.reg_covar * np.eye(self.n_dims)
        if kind.name != "tied":
            C[~seen] = self.covariances_[~seen]
        self.covariances_ = C

    def _fit_weighted(self, X: np.ndarray, W: np.ndarray) -> None:
        K, D = self.n_modes, self.n_dims
        nk = W.sum(axis=0)
        S = np.zeros((K, D, D))
        for k in range(K):
            # a state with no responsibility at all keeps its parameters (nothing to learn from)
            if not nk[k] > 0:
                continue
            w = W[:, k]
            mu = w @ X / nk[k]
            d = X - mu
            Sk = (d * w[:, None]).T @ d / nk[k]
            self.means_[k] = mu
            S[k] = 0.5 * (Sk + Sk.T)
        self._set_covariances(S, nk)

    def _fit_gram(self, G: np.ndarray, nk: np.ndarray) -> None:
        """Eq. 12-13 from the statistics G_k = sum_t w_tk [1, o_t][1, o_t]^T and n_k = sum_t w_tk:
        mu_k = sum w o / n_k, Sigma_k = sum w o o^T / n_k - mu_k mu_k^T (constrained to the
        covariance type, + ``reg_covar``)."""
        K, D = self.n_modes, self.n_dims
        S = np.zeros((K, D, D))
        for k in range(K):
            if not nk[k] > 0:
                continue
            mu = G[k, 0, 1:] / nk[k]
            Sk = G[k, 1:, 1:] / nk[k] - np.outer(mu, mu)
            self.means_[k] = mu
            S[k] = 0.5 * (Sk + Sk.T)
        self._set_covariances(S, nk)

    def fit_covariances_about_means(self, X: np.ndarray, W: np.ndarray) -> None:
        """Eq. 13 about the means held (fixed): S_k = sum_t w_tk (x_t - mu_k)(x_t - mu_k)^T /
        sum_t w_tk, constrained to the covariance type, + ``reg_covar``; ``X`` (T, D), ``W`` (T, K)."""
        K, D = self.n_modes, self.n_dims
        nk = W.sum(axis=0)
        S = np.zeros((K, D, D))
        for k in range(K):
            if nk[k] > 0:
                d = X - self.means_[k]
                Sk = (d * W[:, [k]]).T @ d / nk[k]
                S[k] = 0.5 * (Sk + Sk.T)
        self._set_covariances(S, nk)

    def m_step(self, batch: Batch, post) -> None:
        """Eq. 12-13 with the smoothed marginals ``post.gamma`` (T_total, K), plus ``reg_covar``;
        from the fused kernel's Gram statistics when ``post`` carries them (``EMStatistics``)."""
        if getattr(post, "gram", None) is not None:
            self._fit_gram(post.gram, post.weight)
        else:
            self._fit_weighted(np.asarray(batch.obs, float), post.gamma)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        """Means and covariances (+ ``reg_covar``) of the points carrying each label."""
        from contacthmm.parts._residual_kernels import label_gram_with_ones

        labels = np.asarray(labels, dtype=np.int64)
        if labels.shape != (len(batch.obs),) or (labels.size and (labels.min() < 0 or labels.max() >= self.n_modes)):
            raise ModelError(f"labels must be {len(batch.obs)} integers in [0, {self.n_modes}), got {labels.shape}")
        G = label_gram_with_ones(labels, np.ascontiguousarray(batch.obs, dtype=float), self.n_modes)
        self._fit_gram(G, G[:, 0, 0].copy())

    def log_prior(self) -> float:
        """0: ``reg_covar`` is a floor on the covariances, not a prior term (module docstring)."""
        return 0.0

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_dims": self.n_dims, "reg_covar": self.reg_covar,
                "covariance_type": self.covariance_type,
                "means": self.means_.tolist(), "covariances": self.covariances_.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "GaussianEmission":
        try:
            part = cls(int(d["n_modes"]), int(d["n_dims"]), float(d.get("reg_covar", REG_COVAR)),
                       d.get("covariance_type", "full"))   # files without the field: full covariances
        except (KeyError, TypeError, ValueError, ModelError) as exc:
            raise ModelFileError(f"emission part: bad or missing size fields ({exc})") from None
        K, D = part.n_modes, part.n_dims
        part.means_ = as_array(d, "means", (K, D), "emission part")
        part.covariances_ = as_array(d, "covariances", (K, D, D), "emission part")
        if not (np.all(np.isfinite(part.means_)) and np.all(np.isfinite(part.covariances_))):
            raise ModelFileError("emission part: means or covariances are not finite")
        check_covariances(part.covariances_, "emission part", ModelFileError)
        check_structure(part.covariances_, part.covariance_type, "emission part", ModelFileError)
        return part

    def describe(self, feature_names=None) -> list[str]:
        """Mean and sd of every state; ``feature_names`` (D,) name the dimensions (shown as
        ``name=value``; default: values only)."""
        lines = []
        for k in range(self.n_modes):
            sd = np.sqrt(np.diagonal(self.covariances_[k]))
            if feature_names is None:
                mean_text = " ".join(f"{m:.3g}" for m in self.means_[k])
                sd_text = " ".join(f"{s:.3g}" for s in sd)
            else:
                mean_text = " ".join(f"{n}={m:.3g}" for n, m in zip(feature_names, self.means_[k]))
                sd_text = " ".join(f"{n}={s:.3g}" for n, s in zip(feature_names, sd))
            lines.append(f"state {k}: mean {mean_text}  sd {sd_text}")
        return lines

    def n_parameters(self) -> int:
        """Free parameters: K D means plus the covariance type's count (K D (D + 1) / 2 full,
        K D diag, K spherical, D (D + 1) / 2 tied)."""
        D = self.n_dims
        return self.n_modes * D + covariance_model(self.covariance_type).n_parameters(self.n_modes, D)
