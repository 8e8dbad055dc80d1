"""STARHMM-STD: softmax (multinomial logistic) mode transitions on the observed state.

Seed 000, Section III-C, with phi_t the standardised transition features of row t plus a
constant (the user's feature expressions, e.g. box - hand, desired - hand, mass, evaluated at
s_t and m):

    p(rho_t+1 = j | rho_t = i, s_t+1, m) = exp(theta_ij . phi_t+1) / sum_k exp(theta_ik . phi_t+1)
    p(rho_1 = j | s_1, m)               = exp(theta0_j . phi_1)   / sum_k exp(theta0_k . phi_1)

one parameter vector per (source, target) pair, and one more softmax for the first mode.

M-steps (each part its own): with xi_t(i, j) = p(rho_t = i, rho_t+1 = j | data) and
gamma_1(j) = p(rho_1 = j | data),

    theta_i. = argmax sum_t sum_j xi_t(i, j) log p(j | i, phi_t+1) - l2/2 ||theta_i.||^2   (every i)
    theta0   = argmax sum_s sum_j gamma_s1(j) log p(rho_1 = j | phi_s1) - l2/2 ||theta0||^2

approached by Newton's method from the current parameters (:mod:`contacthmm.parts.logistic`;
the K softmaxes of the transitions together, one pass over the transitions per Newton step): one
Newton step per EM M-step, which decreases the objective (a generalised-EM step, the same fixed
points as exact EM); the fit from the initial labels is solved to the optimum.
The features are standardised inside the part with the training mean and standard deviation
(``feature_mean_``, ``feature_scale_``), so the parameters ``theta_`` act on standardised
features; :meth:`describe` reports them in raw units.
"""

from __future__ import annotations

import numpy as np

from contacthmm.engine.messages import DenseTransitions
from contacthmm.errors import ModelError
from contacthmm.logspace import log_softmax
from contacthmm.parts.base import Batch, field_path, one_hot, part_repr, sample_categorical, sample_next_modes
from contacthmm.parts.logistic import (
    NEWTON_MAX_ITER_INIT, NEWTON_STEPS_PER_EM_ITERATION, TRANSITION_L2, StandardizedFeatures, describe_linear, feature_labels,
    fit_softmax_T, read_standardized,
)


class SoftmaxInitial(StandardizedFeatures):
    """p(rho_1 = j | s_1, m) = softmax_j(theta0_j . phi_1) (STARHMM-STD's first mode).

    Parameters
    ----------
    n_modes : int
    n_features : int
        Number of raw transition features F (the constant is added inside).
    l2 : float
        L2 penalty on ``theta_`` (standardised features), default ``TRANSITION_L2``.

    Attributes
    ----------
    theta_ : array (K, F+1)
    feature_mean_, feature_scale_ : arrays (F,)
    """

    kind = "softmax"
    where = "STARHMM-STD initial part"
    hyper_parameters = ("l2",)
    needs_features = True
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, n_features: int | None = None, l2: float = TRANSITION_L2):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.n_features = None if n_features is None else int(n_features)
        self.l2 = float(l2)
        if self.n_modes is not None and self.n_features is not None:  # else a template (sized by ``build``)
            self.theta_ = np.zeros((self.n_modes, self.n_features + 1))

    @classmethod
    def build(cls, n_modes: int, design, *, l2: float = TRANSITION_L2) -> "SoftmaxInitial":
        """A sized part: K = ``n_modes``, F = ``design.n_features`` transition features."""
        return cls(n_modes, design.n_features, l2)

    def log_initial(self, batch: Batch) -> np.ndarray:
        """log p(rho_1 | phi_1) of every sequence, (S, K)."""
        return log_softmax(self._phi(batch.features[batch.first_rows]) @ self.theta_.T)

    def log_initial_at(self, features: np.ndarray, mass: np.ndarray | None = None) -> np.ndarray:
        """log p(rho_1 | phi_1) for n samples of raw features (n, F), (n, K); ``mass`` is unused
        (a mass feature is already a column of ``features``)."""
        return log_softmax(self._phi(features) @ self.theta_.T)

    def row_parameters(self, mass=None) -> dict:
        """The parameters of this part's compiled row (the online filter's compiled step):
        ``{"row": "softmax", "theta": (K, F+1), "feature_mean": (F,), "feature_scale": (F,)}``,
        log p = log softmax(theta . phi) with phi the standardised features and a 1
        (:func:`contacthmm.parts.rows_entry_exit.log_softmax_row`)."""
        return {"row": "softmax", "theta": np.ascontiguousarray(self.theta_), "feature_mean": self.feature_mean_,
                "feature_scale": self.feature_scale_}

    def sample(self, features: np.ndarray, mass: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_1 at n samples of raw features (n, F), (n,)."""
        return sample_categorical(self.log_initial_at(features, mass), rng)

    def _fit(self, batch: Batch, first: np.ndarray, max_iter: int) -> None:
        # first (S, K) -> the kernels' (1, K, S) layout
        Yt = np.ascontiguousarray(np.asarray(first, dtype=float).T)[None]
        self.theta_ = fit_softmax_T(self.design_T(batch, "first"), Yt, self.theta_, self.l2, max_iter,
                                    absmax=self.design_absmax(batch, "first"))

    def m_step(self, batch: Batch, post) -> None:
        self._fit(batch, post.first_gamma, NEWTON_STEPS_PER_EM_ITERATION)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        self._set_scaling(batch)
        self.theta_ = np.zeros((self.n_modes, self.n_features + 1))
        self._fit(batch, one_hot(np.asarray(labels)[batch.first_rows], self.n_modes), NEWTON_MAX_ITER_INIT)

    def log_prior(self) -> float:
        """-l2/2 ||theta_||^2: the penalty the M-step maximises against."""
        return -0.5 * self.l2 * float(np.sum(self.theta_ ** 2))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_features": self.n_features, "l2": self.l2,
                **self._scaling_dict(), "theta": self.theta_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "SoftmaxInitial":
        """The part of :meth:`to_dict`: the shared fields of
        :func:`~contacthmm.parts.logistic.read_standardized` and ``theta`` (K, F+1)."""
        f, path, K, F, l2, mean, scale = read_standardized(cls, d, fields, path, ("theta",))
        theta = f.array(d["theta"], field_path(path, "theta"), (K, F + 1))
        part = cls(K, F, l2)
        part.feature_mean_, part.feature_scale_, part.theta_ = mean, scale, theta
        return part

    def describe(self, feature_names=None) -> list[str]:
        names = feature_labels(feature_names, self.n_features)
        out = ["initial mode p(rho_1 = j | phi_1) = softmax_j(theta0_j . phi_1); log odds against mode 0:"]
        for j in range(1, self.n_modes):
            w = self.theta_[j] - self.theta_[0]
            out.append(f"  mode {j} vs 0: {describe_linear(w, self.feature_mean_, self.feature_scale_, names)}")
        return out

    def n_parameters(self) -> int:
        """Free parameters: (K - 1)(F + 1).  ``theta_`` has K (F + 1) entries, but adding one
        vector to every row leaves the softmax unchanged, so one row is not free."""
        return (self.n_modes - 1) * (self.n_features + 1)


class SoftmaxTransitions(StandardizedFeatures):
    """p(rho_t+1 = j | rho_t = i, phi_t+1) = softmax_j(theta_ij . phi_t+1) (STARHMM-STD).

    Parameters
    ----------
    n_modes : int
    n_features : int
        Number of raw transition features F (the constant is added inside).
    l2 : float
        L2 penalty on ``theta_`` (standardised features), default ``TRANSITION_L2``.

    Attributes
    ----------
    theta_ : array (K, K, F+1)
        ``theta_[i, j]`` is theta_ij, the vector of the switch i -> j.
    feature_mean_, feature_scale_ : arrays (F,)
    """

    kind = "softmax"
    where = "STARHMM-STD transition part"
    hyper_parameters = ("l2",)
    needs_features = True
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, n_features: int | None = None, l2: float = TRANSITION_L2):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.n_features = None if n_features is None else int(n_features)
        self.l2 = float(l2)
        if self.n_modes is not None and self.n_features is not None:  # else a template (sized by ``build``)
            self.theta_ = np.zeros((self.n_modes, self.n_modes, self.n_features + 1))

    @classmethod
    def build(cls, n_modes: int, design, *, l2: float = TRANSITION_L2) -> "SoftmaxTransitions":
        """A sized part: K = ``n_modes``, F = ``design.n_features`` transition features."""
        return cls(n_modes, design.n_features, l2)

    def _log_A(self, Phi: np.ndarray) -> np.ndarray:
        return log_softmax(np.einsum("nf,ijf->nij", Phi, self.theta_))

    def log_transitions(self, batch: Batch) -> DenseTransitions:
        """One (K, K) matrix per transition row; the engine returns per-step pairwise marginals."""
        log_A = self._log_A(self._phi(batch.features[batch.next_rows]))
        n_tr = log_A.shape[0]
        idx = np.arange(n_tr, dtype=np.int64)
        return DenseTransitions(log_A, idx, xi_idx=idx, n_slots=n_tr)

    def row_parameters(self, mass=None) -> dict:
        """The parameters of this part's compiled row (the online filter's compiled step):
        ``{"row": "softmax", "theta": (K, K, F+1) (row i: the source mode), "feature_mean": (F,), "feature_scale": (F,)}``,
        log p = log softmax(theta . phi) with phi the standardised features and a 1
        (:func:`contacthmm.parts.rows_entry_exit.log_softmax_row`)."""
        return {"row": "softmax", "theta": np.ascontiguousarray(self.theta_), "feature_mean": self.feature_mean_,
                "feature_scale": self.feature_scale_}

    def log_matrix(self, features: np.ndarray, mass: np.ndarray | None = None) -> np.ndarray:
        """log p(rho_t+1 = j | rho_t = i, phi) at n samples of raw features (n, F), (n, K, K)."""
        return self._log_A(self._phi(features))

    def log_transitions_at(self, features: np.ndarray, mass: np.ndarray | None = None) -> DenseTransitions:
        """One matrix per sample of raw features (n, F): ``log_A`` (n, K, K), ``a_idx`` = 0..n-1."""
        log_A = self.log_matrix(features)
        return DenseTransitions(log_A, np.arange(log_A.shape[0], dtype=np.int64))

    def sample(self, modes, features: np.ndarray, mass: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_t+1 given rho_t = modes (n,) at n samples of raw features, (n,)."""
        return sample_next_modes(self.log_matrix(features), modes, rng)

    def _fit(self, batch: Batch, xi: np.ndarray, max_iter: int) -> None:
        # xi (n_tr, K, K) -> one soft-target softmax per source mode i, solved jointly, in the
        # kernels' (G = K sources, K targets, n_tr) layout
        Yt = np.ascontiguousarray(np.asarray(xi, dtype=float).transpose(1, 2, 0))
        self.theta_ = fit_softmax_T(self.design_T(batch, "next"), Yt, self.theta_, self.l2, max_iter,
                                    absmax=self.design_absmax(batch, "next"))

    def m_step(self, batch: Batch, post) -> None:
        n_tr = len(batch.next_rows)
        if post.counts is None or post.counts.shape != (n_tr, self.n_modes, self.n_modes):
            raise ModelError("STARHMM-STD M-step needs the per-step pairwise marginals (n_transitions, K, K) "
                             "of the posterior computed with this part's log_transitions")
        self._fit(batch, post.counts, NEWTON_STEPS_PER_EM_ITERATION)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        self._set_scaling(batch)
        labels = np.asarray(labels, dtype=np.int64)
        n_tr = len(batch.next_rows)
        xi = np.zeros((n_tr, self.n_modes, self.n_modes))
        xi[np.arange(n_tr), labels[batch.prev_rows], labels[batch.next_rows]] = 1.0
        self.theta_ = np.zeros((self.n_modes, self.n_modes, self.n_features + 1))
        self._fit(batch, xi, NEWTON_MAX_ITER_INIT)

    def log_prior(self) -> float:
        """-l2/2 ||theta_||^2: the penalty the M-step maximises against."""
        return -0.5 * self.l2 * float(np.sum(self.theta_ ** 2))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_features": self.n_features, "l2": self.l2,
                **self._scaling_dict(), "theta": self.theta_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "SoftmaxTransitions":
        """The part of :meth:`to_dict`: the shared fields of
        :func:`~contacthmm.parts.logistic.read_standardized` and ``theta`` (K, K, F+1)."""
        f, path, K, F, l2, mean, scale = read_standardized(cls, d, fields, path, ("theta",))
        theta = f.array(d["theta"], field_path(path, "theta"), (K, K, F + 1))
        part = cls(K, F, l2)
        part.feature_mean_, part.feature_scale_, part.theta_ = mean, scale, theta
        return part

    def describe(self, feature_names=None) -> list[str]:
        names = feature_labels(feature_names, self.n_features)
        out = ["transitions p(rho_t+1 = j | rho_t = i, phi_t+1) = softmax_j(theta_ij . phi_t+1); "
               "log odds of switching i -> j against staying in i:"]
        for i in range(self.n_modes):
            for j in range(self.n_modes):
                if j != i:
                    w = self.theta_[i, j] - self.theta_[i, i]
                    out.append(f"  {i} -> {j}: {describe_linear(w, self.feature_mean_, self.feature_scale_, names)}")
        return out

    def n_parameters(self) -> int:
        """Free parameters: K (K - 1)(F + 1), one softmax over K targets (one row not free, see
        :meth:`SoftmaxInitial.n_parameters`) per source mode."""
        return self.n_modes * (self.n_modes - 1) * (self.n_features + 1)
