"""The autoregressive emission of the ARHMM paper's models: a linear-Gaussian residual per mode.

    s_t+1 - s_t | rho_t = k  ~  N(A_k x_t, Sigma_k),      x_t = [m, a_t, 1]  (default)

Only the ``state:`` dimensions are modelled (``command:`` dimensions follow their actions).
The regressors can leave the mass out (the paper's Fig. 4 right) or add s_t (a full AR model);
see :class:`contacthmm.models.design.Design`.

M-step (weighted least squares with a ridge, per mode k, weights w_t = gamma_t(k)):

    A_k = (sum_t w_t y_t x_t^T) (sum_t w_t x_t x_t^T + lambda I)^-1
    S_k = (sum_t w_t r_t r_t^T + lambda A_k A_k^T) / sum_t w_t,    r_t = y_t - A_k x_t
    Sigma_k = S_k constrained to the covariance type, its eigenvalues floored at sigma_floor^2

``covariance_type`` (hmmlearn's ``"full"``, ``"diag"``, ``"spherical"``, ``"tied"``; see
:mod:`contacthmm.parts.covariance`) constrains Sigma_k; every type is held as the full
(K, Dy, Dy) stack, so the engine's kernels run on it unchanged.
"""

from __future__ import annotations

import numpy as np

from contacthmm.parts.base import Batch, field_path, one_hot, part_reader, part_repr
from contacthmm.parts.covariance import COVARIANCE_TYPES, STRUCTURE_RTOL, covariance_model
from contacthmm.parts.rows_gaussian import density_factors, gaussian_row_parameters

#: Ridge lambda added to the weighted normal equations of every mode's regression: keeps A_k
#: defined when a mode sees too few samples or collinear regressors (units of x^2).
EMISSION_RIDGE = 1e-6

#: Smallest standard deviation (in the state's units, metres) of every residual direction: the
#: M-step maximises over the covariances whose eigenvalues are all at least its square (the
#: weighted residual covariance with its smaller eigenvalues raised to it, the exact constrained
#: maximiser, so EM stays monotone; ``covariance.FullCovariance.floored``).  10 micrometres, far
#: below motion-capture noise, so that a mode whose residual is exactly zero on noiseless data (a
#: hand pressed against a box) keeps a finite density.
COVARIANCE_FLOOR_STD = 1e-5



class ResidualGaussianEmission:
    """Per-mode linear-Gaussian model of the state change (see the module docstring).

    Attributes
    ----------
    A_ : array (K, Dy, R)
        Regression matrices.
    Sigma_ : array (K, Dy, Dy)
        Residual covariances, of the structure of ``covariance_type`` (held full for every type).
    """

    kind = "residual-gaussian"
    hyper_parameters = ("ridge", "covariance_floor_std", "covariance_type")
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, n_targets: int | None = None, n_regressors: int | None = None, *,
                 ridge: float = EMISSION_RIDGE, covariance_floor_std: float = COVARIANCE_FLOOR_STD,
                 covariance_type: str = "full"):
        sizes = (n_modes, n_targets, n_regressors)
        self.n_modes, self.n_targets, self.n_regressors = (None if n is None else int(n) for n in sizes)
        self.ridge = float(ridge)
        self.covariance_floor_std = float(covariance_floor_std)
        self.covariance_type = covariance_model(covariance_type).name
        if None not in sizes:  # else a template (sized by ``build``)
            K, Dy, R = self.n_modes, self.n_targets, self.n_regressors
            self.A_ = np.zeros((K, Dy, R))
            self.Sigma_ = np.broadcast_to(np.eye(Dy), (K, Dy, Dy)).copy()

    @classmethod
    def build(cls, n_modes: int, design, *, ridge: float = EMISSION_RIDGE,
              covariance_floor_std: float = COVARIANCE_FLOOR_STD, covariance_type: str = "full"
              ) -> "ResidualGaussianEmission":
        """A sized part: K = ``n_modes``, Dy = ``design.n_targets``, R = ``design.n_regressors``."""
        return cls(n_modes, design.n_targets, design.n_regressors, ridge=ridge,
                   covariance_floor_std=covariance_floor_std, covariance_type=covariance_type)

    # -- likelihood ---------------------------------------------------------------------
    def log_likelihoods(self, batch: Batch) -> np.ndarray:
        """log N(y_t | A_k x_t, Sigma_k) for every step and mode, (T_total, K)."""
        from contacthmm.parts import _residual_kernels as kern

        kernel = (kern.residual_log_likelihoods if len(batch.targets) >= kern.PARALLEL_MIN_ROWS
                  else kern.residual_log_likelihoods_serial)
        return kernel(*self.density_arrays(batch))

    def density_arrays(self, batch: Batch):
        """(y, X, A, Linv, const) of the density log N(y_t | A_k x_t, Sigma_k) =
        const_k - 1/2 ||Linv_k (y_t - A_k x_t)||^2, for the engine's kernels.

        ``Linv[k]`` is the inverse lower Cholesky factor of Sigma_k and
        ``const[k] = -log det L_k - Dy/2 log(2 pi)`` (:mod:`contacthmm.parts.rows_gaussian`).
        """
        p = self.row_parameters()
        return (np.ascontiguousarray(batch.targets, dtype=float), np.ascontiguousarray(batch.regressors, dtype=float),
                p["A"], p["Linv"], p["const"])

    def row_parameters(self) -> dict:
        """The parameters of this part's compiled row (:mod:`contacthmm.parts.rows_gaussian`):
        ``{"row": "residual-gaussian", "A": (K, Dy, R), "Linv": (K, Dy, Dy), "const": (K,)}``, and
        its lane rows (the lane kernel's, ``engine.kernels_lanes``): ``"lane_log_density"``,
        ``"lane_statistics"`` (the Gram sums of z = [x, y]), ``"statistics_size"`` R + Dy,
        ``"n_modes"`` and ``"parameters"`` (A, Linv, const)."""
        Linv, const = density_factors(self.Sigma_, "mode")
        return gaussian_row_parameters(np.ascontiguousarray(self.A_), Linv, const)

    def mean(self, modes: np.ndarray, regressors: np.ndarray) -> np.ndarray:
        """E[y | rho, x] for n samples: (n,) modes, (n, R) regressors -> (n, Dy)."""
        return np.einsum("nij,nj->ni", self.A_[modes], regressors)

    def sample(self, modes: np.ndarray, rng: np.random.Generator, *, regressors: np.ndarray | None = None
               ) -> np.ndarray:
        """Draw y ~ N(A_rho x, Sigma_rho) for n samples: modes (n,), regressors (n, R) -> (n, Dy)."""
        if regressors is None:
            from contacthmm.errors import ModelError
            raise ModelError("the residual emission samples y given the regressors x: pass regressors=(n, R)")
        L = np.linalg.cholesky(self.Sigma_)[modes]
        eps = rng.standard_normal((len(modes), self.n_targets))
        return self.mean(modes, regressors) + np.einsum("nij,nj->ni", L, eps)

    # -- learning -----------------------------------------------------------------------
    def _fit_weighted(self, y: np.ndarray, X: np.ndarray, W: np.ndarray) -> None:
        # one weighted Gram matrix of z = [x, y] per mode gives both regressions and residuals:
        # all modes in one pass over the data
        from contacthmm.parts import _residual_kernels as kern

        gram = kern.weighted_gram if len(y) >= kern.PARALLEL_MIN_ROWS else kern.weighted_gram_serial
        weights = np.array([W[:, k].sum() for k in range(self.n_modes)])
        self._fit_gram(gram(np.ascontiguousarray(W, dtype=float), np.hstack([X, y])), weights)

    def _fit_gram(self, Gs: np.ndarray, weights: np.ndarray) -> None:
        """A_k and Sigma_k from G_k = sum_t w_tk z_t z_t^T (z = [x, y]) and n_k = sum_t w_tk."""
        K, Dy, R = self.n_modes, self.n_targets, self.n_regressors
        floor = self.covariance_floor_std ** 2
        S_all = np.empty((K, Dy, Dy))
        for k in range(K):
            G = Gs[k]
            Sxx, Sxy, Syy = G[:R, :R], G[:R, R:], G[R:, R:]
            # A's optimum does not depend on Sigma (the ridge prior is scaled by Sigma)
            A = np.linalg.solve(Sxx + self.ridge * np.eye(R), Sxy).T
            n = weights[k]
            # sum_t w r r^T with r = y - A x, expanded in the sufficient statistics, plus the
            # ridge prior's lambda A A^T: Sigma's optimum given A is this over n (the prior term
            # counts where Sigma is near its floor: lambda / Sigma ~ 1e4 on the simulated lifts)
            S = ((Syy - A @ Sxy - Sxy.T @ A.T + A @ Sxx @ A.T + self.ridge * A @ A.T) / n if n > 0
                 else np.zeros((Dy, Dy)))
            self.A_[k] = A
            S_all[k] = 0.5 * (S + S.T)
        # the type's M-step (a mode without weight counts nothing in a tied pool), then the floor
        kind = covariance_model(self.covariance_type)
        constrained = S_all if kind.name == "full" else kind.constrain(S_all, np.maximum(weights, 0.0))
        self.Sigma_ = kind.floored(constrained, floor)

    def m_step(self, batch: Batch, post) -> None:
        """Weighted least squares from the posterior's marginals ``post.gamma``, or directly from
        its Gram statistics when it carries them (``engine.em_stats.EMStatistics``)."""
        if getattr(post, "gram", None) is not None:
            self._fit_gram(post.gram, post.weight)
        else:
            self._fit_weighted(batch.targets, batch.regressors, post.gamma)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        self._fit_weighted(batch.targets, batch.regressors, one_hot(labels, self.n_modes))

    def log_prior(self) -> float:
        # the ridge is a Gaussian prior on A: -lambda/2 tr(A^T Sigma^-1 A), in units of the
        # residual covariance; the M-step maximises the expected log-likelihood plus this
        inv = np.linalg.inv(self.Sigma_)
        return float(-0.5 * self.ridge * np.einsum("kir,kij,kjr->", self.A_, inv, self.A_))

    def formula(self, regressor_names=None) -> str:
        """The emission's equation in one line (``SwitchingModel.describe``); ``regressor_names``
        (R,) name the regressors x."""
        xs = list(regressor_names) if regressor_names is not None else [f"x{j}" for j in range(self.n_regressors)]
        return (f"s_t+1 - s_t ~ N(A_k x_t, Sigma_k), x_t = [{', '.join(xs)}]"
                + ("" if self.covariance_type == "full" else f", {self.covariance_type} Sigma_k"))

    def describe(self, feature_names=None, *, target_names=None) -> list[str]:
        """Per mode, every target's regression and residual sd; ``feature_names`` (R,) name the
        regressors x, ``target_names`` (Dy,) the targets (shown as ``d<name>``, a state change)."""
        xs = list(feature_names) if feature_names is not None else [f"x{j}" for j in range(self.n_regressors)]
        ys = list(target_names) if target_names is not None else [f"y{i}" for i in range(self.n_targets)]
        lines = []
        for k in range(self.n_modes):
            lines.append(f"mode {k}:")
            for i, s in enumerate(ys):
                coef = " ".join(f"{c:+.4g}*{n}" for c, n in zip(self.A_[k, i], xs))
                sd = np.sqrt(self.Sigma_[k, i, i])
                lines.append(f"  d{s} = {coef}   (sd {sd:.3g})")
        return lines

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_targets": self.n_targets,
                "n_regressors": self.n_regressors, "ridge": self.ridge,
                "covariance_floor_std": self.covariance_floor_std, "covariance_type": self.covariance_type,
                "A": self.A_.tolist(), "Sigma": self.Sigma_.tolist()}

    #: The fields of :meth:`to_dict`; ``covariance_type`` may be absent (a file written before
    #: covariance types: full covariances).
    FIELDS = ("kind", "n_modes", "n_targets", "n_regressors", "ridge", "covariance_floor_std", "covariance_type",
              "A", "Sigma")

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "ResidualGaussianEmission":
        """The part of :meth:`to_dict`: sizes K, Dy, R positive integers, ``ridge`` and
        ``covariance_floor_std`` >= 0, ``covariance_type`` one of the types (absent: full),
        ``A`` (K, Dy, R), ``Sigma`` (K, Dy, Dy) symmetric positive definite of the type's structure."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, tuple(k for k in cls.FIELDS if k != "covariance_type" or
                                (isinstance(d, dict) and k in d)))
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        K, Dy, R = (f.integer(d[k], field_path(path, k), 1) for k in ("n_modes", "n_targets", "n_regressors"))
        ridge = f.number(d["ridge"], field_path(path, "ridge"), 0.0)
        floor = f.number(d["covariance_floor_std"], field_path(path, "covariance_floor_std"), 0.0)
        ctype = f.string(d.get("covariance_type", "full"), field_path(path, "covariance_type"), COVARIANCE_TYPES)
        A = f.array(d["A"], field_path(path, "A"), (K, Dy, R))
        sigma = f.covariances(d["Sigma"], field_path(path, "Sigma"), (K, Dy, Dy))
        if not covariance_model(ctype).has_structure(sigma, STRUCTURE_RTOL):
            f.fail(field_path(path, "Sigma"), f"must be of covariance_type {ctype!r}")
        part = cls(K, Dy, R, ridge=ridge, covariance_floor_std=floor, covariance_type=ctype)
        part.A_, part.Sigma_ = A, sigma
        return part

    def n_parameters(self) -> int:
        """Free parameters: K Dy R (a regression matrix A_k (Dy, R) per mode) plus the covariance
        type's count (K Dy (Dy + 1) / 2 full, K Dy diag, K spherical, Dy (Dy + 1) / 2 tied); the
        ridge and the floor are constants."""
        Dy = self.n_targets
        return self.n_modes * Dy * self.n_regressors + covariance_model(self.covariance_type).n_parameters(
            self.n_modes, Dy)
