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
    Batch, as_array, log_normalize_rows, mass_setting_index, mass_settings_of, sample_next_modes,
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

    def __init__(self, n_modes: int, pseudo_count: float = TRANSITION_PSEUDO_COUNT):
        self.n_modes = int(n_modes)
        self.pseudo_count = float(pseudo_count)
        K = self.n_modes
        self.log_T_ = log_normalize_rows(np.full((K, K), 1.0) + np.eye(K) * K)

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

    @classmethod
    def from_dict(cls, d: dict) -> "StationaryTransitions":
        part = cls(int(d["n_modes"]), float(d.get("pseudo_count", TRANSITION_PSEUDO_COUNT)))
        with np.errstate(divide="ignore"):
            part.log_T_ = np.log(as_array(d, "T", (part.n_modes, part.n_modes), "transition part"))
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

    def __init__(self, n_modes: int, pseudo_count: float = TRANSITION_PSEUDO_COUNT):
        self.n_modes = int(n_modes)
        self.pseudo_count = float(pseudo_count)
        self.mass_settings_ = np.zeros(0)
        self.log_T_ = np.zeros((0, self.n_modes, self.n_modes))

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

    @classmethod
    def from_dict(cls, d: dict) -> "MassDependentTransitions":
        part = cls(int(d["n_modes"]), float(d.get("pseudo_count", TRANSITION_PSEUDO_COUNT)))
        part.mass_settings_ = as_array(d, "mass_settings", None, "transition part")
        K = part.n_modes
        with np.errstate(divide="ignore"):
            part.log_T_ = np.log(as_array(d, "T", (len(part.mass_settings_), K, K), "transition part"))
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
