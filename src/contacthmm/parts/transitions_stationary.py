"""Mode-transition parts of the two ARHMMs: one matrix, or one matrix per mass setting.

ARHMM-MassIndep:  p(rho_t+1 = j | rho_t = i) = T_ij
ARHMM-MassDep:    p(rho_t+1 = j | rho_t = i, m) = [T_m]_ij, m among the training mass settings

M-step (both): T_ij = (sum_t xi_t(i, j) + c) / (sum_t gamma_t(i) + K c), summed over the
transitions of the sequences of the matrix, with c = ``pseudo_count`` (Dirichlet prior).
"""

from __future__ import annotations

import numpy as np

from contacthmm.engine.messages import DenseTransitions
from contacthmm.parts.base import (
    Batch, field_path, log_normalize_rows, mass_setting_index, mass_settings_of, part_reader, part_repr,
    sample_next_modes,
)
from contacthmm.parts.initial import MASS_SETTING_TOLERANCE

#: Dirichlet pseudo-count added to every expected transition count: keeps every switch
#: possible after EM (a zero probability can never be re-learnt).
TRANSITION_PSEUDO_COUNT = 1e-2


def _label_counts(labels: np.ndarray, batch: Batch, slot: np.ndarray, n_slots: int, K: int) -> np.ndarray:
    counts = np.zeros((n_slots, K, K))
    np.add.at(counts, (slot, labels[batch.prev_rows], labels[batch.next_rows]), 1.0)
    return counts


class StationaryTransitions:
    """One transition matrix T (K, K) for every step of every sequence."""

    kind = "stationary"
    hyper_parameters = ("pseudo_count",)
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, pseudo_count: float = TRANSITION_PSEUDO_COUNT):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.pseudo_count = float(pseudo_count)
        if self.n_modes is not None:  # without n_modes: a template (sized by ``build``)
            K = self.n_modes
            self.log_T_ = log_normalize_rows(np.full((K, K), 1.0) + np.eye(K) * K)

    @classmethod
    def build(cls, n_modes: int, design, *, pseudo_count: float = TRANSITION_PSEUDO_COUNT) -> "StationaryTransitions":
        """A sized part: K = ``n_modes`` (the design gives no size this part needs)."""
        return cls(n_modes, pseudo_count)

    def log_transitions(self, batch: Batch) -> DenseTransitions:
        return DenseTransitions.stationary(self.log_T_, batch.lengths)

    def row_parameters(self, mass) -> dict:
        """The parameters of this part's compiled row for n chains of masses ``mass`` (n,):
        ``{"row": "log-constant", "log_A": (n, K, K)}`` (the online filter's compiled step)."""
        return {"row": "log-constant", "log_A": np.ascontiguousarray(self.log_matrix(None, mass))}

    def log_matrix(self, features, mass) -> np.ndarray:
        """log transition matrices for n samples, (n, K, K) (used when sampling)."""
        return np.broadcast_to(self.log_T_, (len(mass), self.n_modes, self.n_modes))

    def log_transitions_at(self, features, mass) -> DenseTransitions:
        """The one matrix for n samples: ``log_A`` (1, K, K), ``a_idx`` zeros (n,)."""
        return DenseTransitions(self.log_T_[None], np.zeros(len(mass), dtype=np.int64))

    def sample(self, modes, features, mass, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_t+1 given rho_t = modes (n,), (n,)."""
        return sample_next_modes(self.log_matrix(features, mass), modes, rng)

    def m_step(self, batch: Batch, post) -> None:
        self.log_T_ = log_normalize_rows(post.counts[0] + self.pseudo_count)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        slot = np.zeros(len(batch.next_rows), dtype=np.int64)
        counts = _label_counts(labels, batch, slot, 1, self.n_modes)
        self.log_T_ = log_normalize_rows(counts[0] + self.pseudo_count)

    def log_prior(self) -> float:
        return float(self.pseudo_count * np.sum(self.log_T_[np.isfinite(self.log_T_)]))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "pseudo_count": self.pseudo_count,
                "T": np.exp(self.log_T_).tolist()}

    #: The fields of :meth:`to_dict`.
    FIELDS = ("kind", "n_modes", "pseudo_count", "T")

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "StationaryTransitions":
        """The part of :meth:`to_dict`: ``n_modes`` a positive integer, ``pseudo_count`` >= 0,
        ``T`` (K, K) probability rows."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, cls.FIELDS)
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        K = f.integer(d["n_modes"], field_path(path, "n_modes"), 1)
        c = f.number(d["pseudo_count"], field_path(path, "pseudo_count"), 0.0)
        T = f.simplex(d["T"], field_path(path, "T"), (K, K))
        part = cls(K, c)
        with np.errstate(divide="ignore"):
            part.log_T_ = np.log(T)
        return part

    def describe(self, feature_names=None) -> list[str]:
        return ["transition matrix T[i, j] = p(rho_t+1=j | rho_t=i):"] + [
            "  " + " ".join(f"{p:6.3f}" for p in row) for row in np.exp(self.log_T_)]

    def n_parameters(self) -> int:
        """Free parameters: K (K - 1), K rows of K probabilities summing to 1."""
        return self.n_modes * (self.n_modes - 1)


class MassDependentTransitions:
    """One transition matrix per discrete mass setting seen in training (ARHMM-MassDep)."""

    kind = "mass-dependent"
    hyper_parameters = ("pseudo_count",)
    needs_features = False
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, pseudo_count: float = TRANSITION_PSEUDO_COUNT):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.pseudo_count = float(pseudo_count)
        if self.n_modes is not None:  # without n_modes: a template (sized by ``build``)
            self.mass_settings_ = np.zeros(0)
            self.log_T_ = np.zeros((0, self.n_modes, self.n_modes))

    @classmethod
    def build(cls, n_modes: int, design, *, pseudo_count: float = TRANSITION_PSEUDO_COUNT
              ) -> "MassDependentTransitions":
        """A sized part: K = ``n_modes`` (the mass settings come from the data in :meth:`initialize`)."""
        return cls(n_modes, pseudo_count)

    def index(self, mass) -> np.ndarray:
        return mass_setting_index(self.mass_settings_, mass, MASS_SETTING_TOLERANCE)

    def log_transitions(self, batch: Batch) -> DenseTransitions:
        return DenseTransitions.per_sequence(self.log_T_, self.index(batch.mass), batch.lengths)

    def row_parameters(self, mass) -> dict:
        """The parameters of this part's compiled row for n chains of masses ``mass`` (n,):
        ``{"row": "log-constant", "log_A": (n, K, K)}`` (the online filter's compiled step)."""
        return {"row": "log-constant", "log_A": np.ascontiguousarray(self.log_matrix(None, mass))}

    def log_matrix(self, features, mass) -> np.ndarray:
        """log transition matrices for n samples, (n, K, K); every mass must be a training setting."""
        return self.log_T_[self.index(mass)]

    def log_transitions_at(self, features, mass) -> DenseTransitions:
        """The matrices of the n samples' mass settings: ``log_A`` (M, K, K), ``a_idx`` (n,)."""
        return DenseTransitions(self.log_T_, self.index(mass))

    def sample(self, modes, features, mass, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_t+1 given rho_t = modes (n,), (n,)."""
        return sample_next_modes(self.log_matrix(features, mass), modes, rng)

    def m_step(self, batch: Batch, post) -> None:
        # the engine sums counts per matrix (slot = mass setting); settings without sequences
        # in this batch keep the pseudo-count only
        counts = np.zeros_like(self.log_T_)
        counts[: post.counts.shape[0]] = post.counts
        self.log_T_ = log_normalize_rows(counts + self.pseudo_count)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        self.mass_settings_ = mass_settings_of(batch)
        seq_slot = self.index(batch.mass)
        slot = np.repeat(seq_slot, np.asarray(batch.lengths) - 1)
        counts = _label_counts(labels, batch, slot, len(self.mass_settings_), self.n_modes)
        self.log_T_ = log_normalize_rows(counts + self.pseudo_count)

    def log_prior(self) -> float:
        return float(self.pseudo_count * np.sum(self.log_T_[np.isfinite(self.log_T_)]))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "pseudo_count": self.pseudo_count,
                "mass_settings": self.mass_settings_.tolist(), "T": np.exp(self.log_T_).tolist()}

    #: The fields of :meth:`to_dict`.
    FIELDS = ("kind", "n_modes", "pseudo_count", "mass_settings", "T")

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "MassDependentTransitions":
        """The part of :meth:`to_dict`: ``n_modes`` a positive integer, ``pseudo_count`` >= 0,
        ``mass_settings`` (M,) >= 0, ``T`` (M, K, K) probability rows."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, cls.FIELDS)
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        K = f.integer(d["n_modes"], field_path(path, "n_modes"), 1)
        c = f.number(d["pseudo_count"], field_path(path, "pseudo_count"), 0.0)
        m = f.array(d["mass_settings"], field_path(path, "mass_settings"), (None,), low=0.0)
        T = f.simplex(d["T"], field_path(path, "T"), (m.size, K, K))
        part = cls(K, c)
        part.mass_settings_ = m
        with np.errstate(divide="ignore"):
            part.log_T_ = np.log(T)
        return part

    def describe(self, feature_names=None) -> list[str]:
        out = []
        for m, T in zip(self.mass_settings_, np.exp(self.log_T_)):
            out.append(f"transition matrix for m = {m:g} kg:")
            out += ["  " + " ".join(f"{p:6.3f}" for p in row) for row in T]
        return out

    def n_parameters(self) -> int:
        """Free parameters: M K (K - 1), one transition matrix per mass setting (M settings)."""
        return len(self.mass_settings_) * self.n_modes * (self.n_modes - 1)
