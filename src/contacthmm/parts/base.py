"""What every model part shares: the batch of prepared sequences and the part interface.

A model is an initial-mode part, a transition part and an emission part (see
``contacthmm.models.switching``).  Each part

* turns a :class:`Batch` into what the engine needs (``log_initial``, ``messages``,
  ``log_likelihoods``),
* has its own M-step ``m_step(batch, posterior)`` that maximises its own term of the expected
  complete-data log-likelihood (plus its own named prior),
* has ``initialize(batch, labels)``: the parameters computed from hard mode assignments,
* serialises to plain JSON types (``to_dict`` / ``from_dict``).

No part inherits another's M-step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contacthmm.errors import ModelError, ModelFileError


@dataclass(frozen=True)
class Batch:
    """Many sequences prepared for a model, concatenated along time (no padding).

    Only the fields a model's parts need are filled; the others are None.

    Attributes
    ----------
    lengths : int array (S,)
        Number of modes (HMM steps) of every sequence.
    targets : array (T_total, Dy) or None
        Emission targets, e.g. s_t+1 - s_t of the modelled state dimensions.
    regressors : array (T_total, R) or None
        Emission regressors x_t, e.g. [m, a_t, 1].
    features : array (T_total, F) or None
        Transition features phi_t (standardised inside the transition parts), row t belonging to
        mode rho_t; the transition rho_t -> rho_t+1 uses row t+1.
    mass : array (S,) or None
        Mass of every sequence (NaN where unknown).
    obs : array (T_total, D) or None
        Plain observations (Gaussian-emission HMMs).
    ids : list of str
    """

    lengths: np.ndarray
    targets: np.ndarray | None = None
    regressors: np.ndarray | None = None
    features: np.ndarray | None = None
    mass: np.ndarray | None = None
    obs: np.ndarray | None = None
    ids: list = field(default_factory=list)

    @property
    def n_sequences(self) -> int:
        return int(len(self.lengths))

    @property
    def offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)

    @property
    def first_rows(self) -> np.ndarray:
        """Row of the first step of every sequence, (S,)."""
        return self.offsets[:-1]

    @property
    def next_rows(self) -> np.ndarray:
        """Row t+1 of every transition t -> t+1, (n_transitions,)."""
        first = np.zeros(int(np.sum(self.lengths)), dtype=bool)
        first[self.first_rows] = True
        return np.flatnonzero(~first)

    @property
    def prev_rows(self) -> np.ndarray:
        """Row t of every transition t -> t+1, (n_transitions,)."""
        return self.next_rows - 1


def one_hot(labels: np.ndarray, K: int) -> np.ndarray:
    out = np.zeros((len(labels), K))
    out[np.arange(len(labels)), labels] = 1.0
    return out


def mass_settings_of(batch: Batch) -> np.ndarray:
    """The sorted distinct masses of a training batch (the discrete mass settings)."""
    m = np.asarray(batch.mass, float)
    if np.any(~np.isfinite(m)):
        raise ModelError("ARHMM-MassDep is trained per mass setting: every training trajectory needs a mass")
    return np.unique(np.round(m, 9))


def mass_setting_index(settings: np.ndarray, masses: np.ndarray, tolerance: float) -> np.ndarray:
    """Index of each mass among the discrete ``settings``; unknown masses are an error."""
    settings = np.asarray(settings, float)
    masses = np.asarray(masses, float)
    if np.any(~np.isfinite(masses)):
        raise ModelError("this model needs the mass of every trajectory, and some are unknown")
    d = np.abs(masses[:, None] - settings[None, :])
    idx = np.argmin(d, axis=1)
    bad = d[np.arange(len(masses)), idx] > tolerance
    if np.any(bad):
        m = masses[bad][0]
        raise ModelError(
            f"mass {m:g} kg was not a setting seen in training ({', '.join(f'{s:g}' for s in settings)} kg); "
            "ARHMM-MassDep has one transition matrix per training mass and cannot interpolate: "
            "use one of these masses, or a STARHMM, which can"
        )
    return idx


def as_array(d: dict, key: str, shape: tuple | None = None, where: str = "model file") -> np.ndarray:
    """Read a float array from a JSON dict, checking shape and finiteness."""
    if key not in d:
        raise ModelFileError(f"{where}: missing field {key!r}")
    try:
        arr = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: field {key!r} is not a numeric array ({exc})") from None
    if shape is not None and arr.shape != tuple(shape):
        raise ModelFileError(f"{where}: field {key!r} has shape {arr.shape}, expected {tuple(shape)}")
    if np.any(np.isnan(arr)):
        raise ModelFileError(f"{where}: field {key!r} contains NaN")
    return arr


def log_normalize_rows(counts: np.ndarray) -> np.ndarray:
    """log(counts / row sums); rows of zeros become uniform."""
    counts = np.asarray(counts, float)
    tot = counts.sum(axis=-1, keepdims=True)
    K = counts.shape[-1]
    p = np.where(tot > 0, counts / np.where(tot > 0, tot, 1.0), 1.0 / K)
    with np.errstate(divide="ignore"):
        return np.log(p)
