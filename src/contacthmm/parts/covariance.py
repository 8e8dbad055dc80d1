"""Covariance types of the Gaussian emissions: ``"full"``, ``"diag"``, ``"spherical"``, ``"tied"``.

The four types have hmmlearn's meanings.  With weights w_tk (the posterior of state k at step t),
n_k = sum_t w_tk and the unconstrained maximum-likelihood estimate of every state

    S_k = sum_t w_tk (o_t - mu_k)(o_t - mu_k)^T / n_k                       (D, D)

the constrained M-steps are (each the exact maximiser of the expected log-likelihood over its
set of matrices):

    full       Sigma_k = S_k
    diag       Sigma_k = diag(S_k_11, ..., S_k_DD)              (the diagonal of the full estimate)
    spherical  Sigma_k = (tr S_k / D) I                          (the mean of that diagonal)
    tied       Sigma_k = Sigma = sum_k n_k S_k / sum_k n_k       (one matrix pooled over the states)

followed by the emission's own regularisation (``reg_covar`` added to the diagonal for the LfD
paper's Gaussian, the eigenvalue floor for the residual emission; both keep each type's
structure).  A constrained covariance is still a full (D, D) matrix: the emissions hold every
type as a (K, D, D) stack, so the engine's kernels run on its Cholesky factors unchanged.  The
compact shapes are hmmlearn's ``covars_``: (K, D, D) full, (K, D) diag, (K,) spherical,
(D, D) tied.

Free parameters per emission (what BIC and AIC count): K D (D + 1) / 2 full, K D diag, K
spherical, D (D + 1) / 2 tied.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from contacthmm.errors import ModelError
from contacthmm.names import COVARIANCE_TYPES  # noqa: F401  (the names, defined once for the CLI too)

#: A full matrix given for a constrained type may differ from the type's structure by at most
#: this times its largest diagonal entry (rounding of a value computed elsewhere, e.g. a
#: diagonal matrix scaled to other units); it is then set to the exact structure.
STRUCTURE_RTOL = 1e-10


class _CovarianceType(ABC):
    """What every covariance type provides (see the module docstring)."""

    name = ""

    @abstractmethod
    def constrain(self, S: np.ndarray, nk: np.ndarray) -> np.ndarray:
        """The type's M-step: the (K, D, D) maximiser from the per-state full estimates ``S``
        (K, D, D) and their weights ``nk`` (K,)."""
        ...

    @abstractmethod
    def n_parameters(self, K: int, D: int) -> int:
        """Free scalar parameters of K covariances of dimension D."""
        ...

    @abstractmethod
    def compact_shape(self, K: int, D: int) -> tuple:
        """hmmlearn's shape of ``covars_`` for this type."""
        ...

    @abstractmethod
    def to_compact(self, full: np.ndarray) -> np.ndarray:
        """The compact form (:meth:`compact_shape`) of a (K, D, D) stack of this type."""
        ...

    @abstractmethod
    def _from_compact(self, c: np.ndarray, K: int, D: int) -> np.ndarray:
        ...

    def _deviation(self, full: np.ndarray) -> np.ndarray:
        """How far every entry is from the type's structure (0 on it), (K, D, D)."""
        return np.zeros_like(full)

    def has_structure(self, full: np.ndarray, rtol: float = 0.0) -> bool:
        """Whether the stack (K, D, D) has the type's structure, up to ``rtol`` times its
        largest diagonal entry (at least 1)."""
        full = np.asarray(full, float)
        scale = max(float(np.max(np.abs(np.diagonal(full, axis1=1, axis2=2)), initial=0.0)), 1.0)
        return not np.any(self._deviation(full) > rtol * scale)

    def floored(self, C: np.ndarray, floor: float) -> np.ndarray:
        """argmax of sum_k n_k (-log|Sigma_k| - tr(Sigma_k^-1 C_k)) over the stacks of this type
        whose eigenvalues are all >= ``floor``, for ``C`` (K, D, D) the type's M-step result:
        its eigenvalues below ``floor`` raised to it, the eigenvectors kept (the residual
        emission's covariance floor; keeps the type's structure)."""
        out = np.empty_like(np.asarray(C, float))
        for k in range(len(C)):
            w, V = np.linalg.eigh(C[k])
            out[k] = (V * np.maximum(w, floor)) @ V.T
        return out

    def project(self, full: np.ndarray) -> np.ndarray:
        """The nearest stack of this type's structure (the M-step with equal weights)."""
        return self.constrain(full, np.ones(full.shape[0]))

    def to_full(self, value, K: int, D: int | None, what: str = "covariances") -> np.ndarray:
        """A (K, D, D) stack from either the full shape or the compact shape of this type.

        Raises
        ------
        ModelError
            For a shape that is neither, a full stack off the type's structure (beyond
            :data:`STRUCTURE_RTOL`), or a compact spherical value when D is not known yet.
        """
        v = np.array(value, dtype=float)
        full_shape = (v.shape == (K, D, D) if D is not None
                      else v.ndim == 3 and v.shape[0] == K and v.shape[1] == v.shape[2])
        if full_shape:
            full = v
            if not self.has_structure(full, STRUCTURE_RTOL):
                raise ModelError(f"{what} do not have the structure of covariance_type={self.name!r} "
                                 f"({self._structure()}); give the compact shape {self._shape_text(K, D)} or "
                                 "covariances of that structure")
            return full if self.name == "full" else self.project(full)
        c = self._compact_candidate(v, K, D)
        if c is None:
            raise ModelError(f"{what} must have shape {self._shape_text(K, D)} or ({K}, D, D) for "
                             f"covariance_type={self.name!r} and n_states={K}, got {v.shape}")
        if D is None:
            D = self._dimension_of(c)
            if D is None:
                raise ModelError(f"{what} of covariance_type='spherical' in the compact shape ({K},) need the "
                                 "dimension D: set means_ first")
        return self._from_compact(c, K, D)

    def _compact_candidate(self, v: np.ndarray, K: int, D: int | None):
        want = self.compact_shape(K, D if D is not None else -1)
        if v.shape == want or (-1 in want and v.ndim == len(want)
                               and all(w in (-1, s) for w, s in zip(want, v.shape))):
            return v
        return None

    def _dimension_of(self, c: np.ndarray):
        return c.shape[-1]

    def _shape_text(self, K: int, D) -> str:
        shape = self.compact_shape(K, -1 if D is None else D)
        return "(" + ", ".join("D" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"

    def _structure(self) -> str:
        return ""


class FullCovariance(_CovarianceType):
    """One unconstrained symmetric matrix per state."""

    name = "full"

    def constrain(self, S, nk):
        return np.array(S, dtype=float, copy=True)

    def n_parameters(self, K, D):
        return int(K) * (int(D) * (int(D) + 1) // 2)

    def compact_shape(self, K, D):
        return (K, D, D)

    def to_compact(self, full):
        return np.array(full, dtype=float, copy=True)

    def _from_compact(self, c, K, D):
        return np.array(c, dtype=float, copy=True)


class DiagonalCovariance(_CovarianceType):
    """One diagonal matrix per state: the dimensions are independent given the state."""

    name = "diag"

    def constrain(self, S, nk):
        S = np.asarray(S, float)
        D = S.shape[-1]
        out = np.zeros_like(S)
        out[:, np.arange(D), np.arange(D)] = np.diagonal(S, axis1=1, axis2=2)
        return out

    def n_parameters(self, K, D):
        return int(K) * int(D)

    def compact_shape(self, K, D):
        return (K, D)

    def to_compact(self, full):
        return np.diagonal(np.asarray(full, float), axis1=1, axis2=2).copy()

    def _from_compact(self, c, K, D):
        out = np.zeros((K, D, D))
        out[:, np.arange(D), np.arange(D)] = c
        return out

    def _deviation(self, full):
        return np.abs(full * (1.0 - np.eye(full.shape[-1])))

    def floored(self, C, floor):
        # the eigenvalues of a diagonal matrix are its diagonal
        D = C.shape[-1]
        out = np.array(C, dtype=float, copy=True)
        out[:, np.arange(D), np.arange(D)] = np.maximum(np.diagonal(C, axis1=1, axis2=2), floor)
        return out

    def _structure(self):
        return "diagonal matrices"


class SphericalCovariance(_CovarianceType):
    """One variance per state, the same in every dimension: Sigma_k = sigma_k^2 I."""

    name = "spherical"

    def constrain(self, S, nk):
        S = np.asarray(S, float)
        D = S.shape[-1]
        var = np.trace(S, axis1=1, axis2=2) / D
        return var[:, None, None] * np.eye(D)

    def n_parameters(self, K, D):
        return int(K)

    def compact_shape(self, K, D):
        return (K,)

    def to_compact(self, full):
        return np.asarray(full, float)[:, 0, 0].copy()

    def _compact_candidate(self, v, K, D):
        # hmmlearn flattens whatever holds K values (it accepts (K,), (K, 1), (K, 1, 1, 1), ...)
        if v.size == K and not (v.ndim == 3 and D is not None and D > 1):
            return v.reshape(K)
        return None

    def _dimension_of(self, c):
        return None

    def _from_compact(self, c, K, D):
        return np.asarray(c, float).reshape(K)[:, None, None] * np.eye(D)

    def _deviation(self, full):
        D = full.shape[-1]
        first = full[:, :1, :1] * np.eye(D)
        return np.abs(full - first)

    floored = DiagonalCovariance.floored

    def _structure(self):
        return "multiples of the identity"


class TiedCovariance(_CovarianceType):
    """One matrix shared by all states, estimated from all of them."""

    name = "tied"

    def constrain(self, S, nk):
        S = np.asarray(S, float)
        nk = np.asarray(nk, float)
        total = float(nk.sum())
        if not total > 0:   # no state has any weight: nothing to pool, the states' own average
            pooled = S.mean(axis=0)
        else:
            pooled = np.einsum("k,kij->ij", nk / total, S)
        return np.broadcast_to(pooled, S.shape).copy()

    def n_parameters(self, K, D):
        return int(D) * (int(D) + 1) // 2

    def compact_shape(self, K, D):
        return (D, D)

    def to_compact(self, full):
        return np.array(np.asarray(full, float)[0], copy=True)

    def _compact_candidate(self, v, K, D):
        if v.ndim == 2 and v.shape[0] == v.shape[1] and (D is None or v.shape[0] == D):
            return v
        return None

    def _from_compact(self, c, K, D):
        return np.broadcast_to(np.asarray(c, float), (K, D, D)).copy()

    def _deviation(self, full):
        return np.abs(full - full[:1])

    def floored(self, C, floor):
        # one decomposition for the shared matrix: every state gets the same bits
        return np.broadcast_to(FullCovariance.floored(self, C[:1], floor)[0], C.shape).copy()

    def _structure(self):
        return "one matrix for every state"


_TYPES = {t.name: t for t in (FullCovariance(), DiagonalCovariance(), SphericalCovariance(), TiedCovariance())}


def covariance_model(covariance_type) -> _CovarianceType:
    """The variant named ``covariance_type``.

    Raises
    ------
    ModelError
        (a ``ValueError``) for a name not in :data:`COVARIANCE_TYPES`.
    """
    if not isinstance(covariance_type, str) or covariance_type not in _TYPES:
        raise ModelError(f"covariance_type must be one of {', '.join(COVARIANCE_TYPES)}, got {covariance_type!r}")
    return _TYPES[covariance_type]


def check_structure(full: np.ndarray, covariance_type: str, where: str, error=ModelError) -> None:
    """Raise ``error`` naming ``where`` unless the stack (K, D, D) has the structure of the type
    (up to :data:`STRUCTURE_RTOL`): a file's covariances."""
    kind = covariance_model(covariance_type)
    if not kind.has_structure(full, STRUCTURE_RTOL):
        raise error(f"{where}: the covariances are not {kind._structure()} (covariance_type={kind.name!r})")
