"""Initial-mode parts p(rho_1): one categorical, or one per discrete mass setting."""

from __future__ import annotations

import numpy as np

from contacthmm.parts.base import (
    Batch, field_path, log_normalize_rows, mass_setting_index, mass_settings_of, part_reader, part_repr,
    sample_categorical,
)

#: Dirichlet pseudo-count added to every initial-mode count (a MAP estimate with a
#: symmetric Dirichlet(1 + c) prior); keeps modes that no training sequence starts in possible.
INITIAL_PSEUDO_COUNT = 1e-2

#: Two masses closer than this (kg) are the same discrete mass setting.
MASS_SETTING_TOLERANCE = 1e-6


class CategoricalInitial:
    """p(rho_1 = k) = pi_k, the same for every sequence (ARHMM-MassIndep, Gaussian HMM).

    M-step: pi_k = (sum_s gamma_s1(k) + c) / (S + K c) with c = ``pseudo_count``.
    """

    kind = "categorical"
    hyper_parameters = ("pseudo_count",)
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, pseudo_count: float = INITIAL_PSEUDO_COUNT):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.pseudo_count = float(pseudo_count)
        if self.n_modes is not None:  # without n_modes: a template (sized by ``build``)
            self.log_pi_ = np.full(self.n_modes, -np.log(self.n_modes))

    @classmethod
    def build(cls, n_modes: int, design, *, pseudo_count: float = INITIAL_PSEUDO_COUNT) -> "CategoricalInitial":
        """A sized part: K = ``n_modes`` (the design gives no size this part needs)."""
        return cls(n_modes, pseudo_count)

    def log_initial(self, batch: Batch) -> np.ndarray:
        return np.broadcast_to(self.log_pi_, (batch.n_sequences, self.n_modes)).copy()

    def log_initial_at(self, features: np.ndarray | None, mass: np.ndarray) -> np.ndarray:
        """log p(rho_1) for n samples, (n, K) (used when sampling trajectories)."""
        return np.broadcast_to(self.log_pi_, (len(mass), self.n_modes)).copy()

    def row_parameters(self, mass) -> dict:
        """The parameters of this part's compiled row for n chains of masses ``mass`` (n,):
        ``{"row": "log-constant", "log_pi": (n, K)}`` (the online filter's compiled step)."""
        return {"row": "log-constant", "log_pi": np.ascontiguousarray(self.log_initial_at(None, mass))}

    def sample(self, features, mass, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_1 for n samples (n = len(mass)), (n,)."""
        return sample_categorical(self.log_initial_at(features, mass), rng)

    def m_step(self, batch: Batch, post) -> None:
        self.log_pi_ = log_normalize_rows(post.first_gamma.sum(0) + self.pseudo_count)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        counts = np.bincount(labels[batch.first_rows], minlength=self.n_modes).astype(float)
        self.log_pi_ = log_normalize_rows(counts + self.pseudo_count)

    def log_prior(self) -> float:
        return float(self.pseudo_count * np.sum(self.log_pi_[np.isfinite(self.log_pi_)]))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "pseudo_count": self.pseudo_count,
                "pi": np.exp(self.log_pi_).tolist()}

    #: The fields of :meth:`to_dict`.
    FIELDS = ("kind", "n_modes", "pseudo_count", "pi")

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "CategoricalInitial":
        """The part of :meth:`to_dict`: ``n_modes`` a positive integer, ``pseudo_count`` >= 0,
        ``pi`` a probability vector (K,)."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, cls.FIELDS)
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        K = f.integer(d["n_modes"], field_path(path, "n_modes"), 1)
        c = f.number(d["pseudo_count"], field_path(path, "pseudo_count"), 0.0)
        pi = f.simplex(d["pi"], field_path(path, "pi"), (K,))
        part = cls(K, c)
        with np.errstate(divide="ignore"):
            part.log_pi_ = np.log(pi)
        return part

    def describe(self, feature_names=None) -> list[str]:
        return ["initial mode p(rho_1): " + ", ".join(f"{p:.3f}" for p in np.exp(self.log_pi_))]

    def n_parameters(self) -> int:
        """Free parameters: K - 1 (a probability vector over K modes)."""
        return self.n_modes - 1


class MassDependentInitial:
    """p(rho_1 = k | m) = pi_{m,k}: one categorical per discrete mass setting (ARHMM-MassDep).

    The settings are the distinct masses of the training data (``mass_settings_``); a mass not
    among them is an error.  M-step per setting as in :class:`CategoricalInitial`.
    """

    kind = "mass-dependent"
    hyper_parameters = ("pseudo_count",)
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, pseudo_count: float = INITIAL_PSEUDO_COUNT):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.pseudo_count = float(pseudo_count)
        if self.n_modes is not None:  # without n_modes: a template (sized by ``build``)
            self.mass_settings_ = np.zeros(0)
            self.log_pi_ = np.zeros((0, self.n_modes))

    @classmethod
    def build(cls, n_modes: int, design, *, pseudo_count: float = INITIAL_PSEUDO_COUNT) -> "MassDependentInitial":
        """A sized part: K = ``n_modes`` (the mass settings come from the data in :meth:`initialize`)."""
        return cls(n_modes, pseudo_count)

    def index(self, mass) -> np.ndarray:
        return mass_setting_index(self.mass_settings_, mass, MASS_SETTING_TOLERANCE)

    def log_initial(self, batch: Batch) -> np.ndarray:
        return self.log_pi_[self.index(batch.mass)]

    def log_initial_at(self, features, mass) -> np.ndarray:
        """log p(rho_1 | m) for n samples, (n, K); every mass must be a training setting."""
        return self.log_pi_[self.index(mass)]

    def row_parameters(self, mass) -> dict:
        """The parameters of this part's compiled row for n chains of masses ``mass`` (n,):
        ``{"row": "log-constant", "log_pi": (n, K)}`` (the online filter's compiled step)."""
        return {"row": "log-constant", "log_pi": np.ascontiguousarray(self.log_initial_at(None, mass))}

    def sample(self, features, mass, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_1 for n samples, (n,)."""
        return sample_categorical(self.log_initial_at(features, mass), rng)

    def _fit_counts(self, idx: np.ndarray, first: np.ndarray) -> None:
        counts = np.zeros((len(self.mass_settings_), self.n_modes))
        np.add.at(counts, idx, first)
        self.log_pi_ = log_normalize_rows(counts + self.pseudo_count)

    def m_step(self, batch: Batch, post) -> None:
        self._fit_counts(self.index(batch.mass), post.first_gamma)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        self.mass_settings_ = mass_settings_of(batch)
        first = np.eye(self.n_modes)[labels[batch.first_rows]]
        self._fit_counts(self.index(batch.mass), first)

    def log_prior(self) -> float:
        return float(self.pseudo_count * np.sum(self.log_pi_[np.isfinite(self.log_pi_)]))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "pseudo_count": self.pseudo_count,
                "mass_settings": self.mass_settings_.tolist(), "pi": np.exp(self.log_pi_).tolist()}

    #: The fields of :meth:`to_dict`.
    FIELDS = ("kind", "n_modes", "pseudo_count", "mass_settings", "pi")

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "MassDependentInitial":
        """The part of :meth:`to_dict`: ``n_modes`` a positive integer, ``pseudo_count`` >= 0,
        ``mass_settings`` (M,) at least one, strictly increasing, >= 0; ``pi`` (M, K)
        probability rows."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, cls.FIELDS)
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        K = f.integer(d["n_modes"], field_path(path, "n_modes"), 1)
        c = f.number(d["pseudo_count"], field_path(path, "pseudo_count"), 0.0)
        m = f.array(d["mass_settings"], field_path(path, "mass_settings"), (None,), low=0.0)
        if m.size == 0:
            f.fail(field_path(path, "mass_settings"), "must hold at least one mass")
        f.increasing(m, field_path(path, "mass_settings"))
        pi = f.simplex(d["pi"], field_path(path, "pi"), (m.size, K))
        part = cls(K, c)
        part.mass_settings_ = m
        with np.errstate(divide="ignore"):
            part.log_pi_ = np.log(pi)
        return part

    def describe(self, feature_names=None) -> list[str]:
        return [f"initial mode p(rho_1 | m={m:g}): " + ", ".join(f"{p:.3f}" for p in np.exp(row))
                for m, row in zip(self.mass_settings_, self.log_pi_)]

    def n_parameters(self) -> int:
        """Free parameters: M (K - 1), one probability vector per mass setting (M settings)."""
        return len(self.mass_settings_) * (self.n_modes - 1)
