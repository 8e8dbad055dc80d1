"""What every model part shares: the batch of prepared sequences and the part contract.

A model is an initial-mode part, a transition part and an emission part (see
``contacthmm.models.switching`` and ``contacthmm.lfd.hmm``).  The contract each part meets is
written in code below as :class:`typing.Protocol` classes: one per role, :class:`InitialPart`,
:class:`TransitionPart` and :class:`EmissionPart` (over :class:`Part`, what every part has); what
a model needs to build and read a part, :class:`BuildablePart`; and, optionally, the compiled
row the engine's kernels take, :class:`CompiledRowPart`.  ``tests/parts/test_part_contract.py``
checks every registered part against them (signatures, round trips, the M-step's
monotonicity, sampling).

Protocols rather than abstract base classes: a part conforms by having the methods, not by
inheriting a base (no part inherits another's M-step, and the logistic parts already share a
feature-standardisation mixin), and ``isinstance(part, TransitionPart)`` still works
(``runtime_checkable``) for the checks that need it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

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
    cache : dict
        Arrays a part derives from the batch once per fit and reuses every EM iteration (e.g. the
        STARHMM design matrices); filled by :meth:`cached`, never part of equality or repr.  The
        batch's arrays are treated as read-only, so a cached value stays valid for its lifetime.
    """

    lengths: np.ndarray
    targets: np.ndarray | None = None
    regressors: np.ndarray | None = None
    features: np.ndarray | None = None
    mass: np.ndarray | None = None
    obs: np.ndarray | None = None
    ids: list = field(default_factory=list)
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def cached(self, key, make):
        """``make()`` computed once for this batch under ``key`` (hashable), then reused."""
        if key not in self.cache:
            self.cache[key] = make()
        return self.cache[key]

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


def part_reader(cls, fields=None, path: str = "(top level)"):
    """The :class:`~contacthmm.file_schema.Fields` reader and the field path of a part's
    ``from_dict``: the model file's own (so a complaint names the file and, e.g.,
    ``parts.emission.Sigma[1]``), or, for a part read on its own, one that names the part."""
    if fields is None:
        from contacthmm.file_schema import Fields

        return Fields(f"{cls.kind} part"), "(top level)"
    return fields, path


def part_repr(part) -> str:
    """``Class(n_modes=K, <hyper-parameters>)`` (``n_modes`` left out on a template): what
    ``SwitchingModel``'s repr shows of a part given to it."""
    items = ([] if getattr(part, "n_modes", None) is None else [f"n_modes={part.n_modes!r}"]) + \
        [f"{h}={getattr(part, h)!r}" for h in type(part).hyper_parameters]
    return f"{type(part).__name__}({', '.join(items)})"


def field_path(path: str, key: str) -> str:
    """The path of field ``key`` inside the object at ``path``."""
    return key if path in ("", "(top level)") else f"{path}.{key}"


def log_normalize_rows(counts: np.ndarray) -> np.ndarray:
    """log(counts / row sums); rows of zeros become uniform."""
    counts = np.asarray(counts, float)
    tot = counts.sum(axis=-1, keepdims=True)
    K = counts.shape[-1]
    p = np.where(tot > 0, counts / np.where(tot > 0, tot, 1.0), 1.0 / K)
    with np.errstate(divide="ignore"):
        return np.log(p)


def sample_categorical(log_p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One category per row of log probabilities (n, K), by inverse CDF; (n,) ints.

    Rows need not be normalised.  One uniform number per row is drawn from ``rng``.
    """
    # column by column: numpy's reductions along a short last axis are slow for small K (2x here)
    # (the same numbers: max and counting are exact in any order)
    n, K = log_p.shape
    top = log_p[:, 0].copy()
    for k in range(1, K):
        np.maximum(top, log_p[:, k], out=top)
    c = np.cumsum(np.exp(log_p - top[:, None]), axis=1)
    u = rng.random(n) * c[:, -1]
    below = np.zeros(n, dtype=np.int64)
    for k in range(K):
        below += c[:, k] < u
    return np.minimum(below, K - 1)


def sample_next_modes(log_A: np.ndarray, modes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """rho_t+1 drawn from row ``modes[r]`` of every matrix of log_A (n, K, K); (n,) ints."""
    modes = np.asarray(modes, dtype=np.int64)
    return sample_categorical(log_A[np.arange(len(modes)), modes], rng)


# -- the part contract ------------------------------------------------------------------------
# Shapes: S sequences, T_total steps of a batch, K modes, n samples (online filters and
# sampling evaluate a part at n points at once, e.g. one per candidate mass), F raw transition
# features.  ``post`` is the engine's :class:`contacthmm.engine.messages.Posterior` of the
# same batch.


class Part(Protocol):
    """What every part has: learning from a posterior or hard labels, its prior, JSON, text.

    Attributes
    ----------
    kind : str
        The part's name in model files (and, for a registered part, in
        ``SwitchingModel(emission=...)``).
    n_modes : int
        Number of modes K.
    """

    kind: str
    n_modes: int

    def m_step(self, batch: Batch, post) -> None:
        """Maximise the part's term of the expected complete-data log-likelihood under ``post``
        plus :meth:`log_prior`, in place (initial part: sum_s sum_k gamma_s1(k) log p(rho_1 = k);
        transitions: the expected log transition probabilities; emission:
        sum_t sum_k gamma_t(k) log p(y_t | k, x_t))."""

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        """Parameters from hard mode labels (T_total,) ints (the M-step with one-hot posteriors)."""

    def log_prior(self) -> float:
        """log of the part's named prior / penalty at the current parameters (0 if none); finite."""

    def to_dict(self) -> dict:
        """Plain JSON types: ``{"kind": ..., ...}``; ``from_dict(to_dict())`` gives the same part."""

    def describe(self, feature_names=None) -> list[str]:
        """Lines of text for people; ``feature_names`` name the part's inputs (the raw transition
        features (F,) for the mode parts, the regressors x or the observation dimensions for an
        emission)."""

    def n_parameters(self) -> int:
        """The free parameters EM chooses for this part (for AIC, BIC and the too-few-samples
        check); constants such as regularisers and the feature standardisation do not count."""


@runtime_checkable
class CompiledRowPart(Protocol):
    """What a part gives so that the engine compiles its maths in (optional: a part without it
    runs on the general log-space path, :mod:`contacthmm.engine.dispatch`).

    ``row_parameters(...)`` returns a dict whose ``"row"`` names the row and whose other entries
    are its parameters: ``"residual-gaussian"`` (``A``, ``Linv``, ``const``) and ``"log-constant"``
    / ``"softmax"`` / ``"entry-exit"`` rows (transition and initial parts, given the masses) are
    compiled into the fused EM kernels and the online filter step; an emission's
    ``"log_density"`` row function (with ``"parameters"`` and ``"n_modes"``) into kernels
    generated from its source (:mod:`contacthmm.engine.generated`: the (T, K) log-likelihoods
    and the online filter step), and with a ``"statistics"`` row function too (and
    ``"statistics_size"``; ``"needs_gamma"`` optional) into the fused EM kernel, the part's
    ``m_step`` then taking :class:`~contacthmm.engine.em_stats.EMStatistics`.  A class must
    always return the same row name and entries (the engine asks each class once).
    """

    def row_parameters(self, *masses) -> dict:
        """The compiled row's name and parameters (transition and initial parts take the masses
        of the sequences or filter chains, (n,))."""


@runtime_checkable
class InitialPart(Part, Protocol):
    """p(rho_1 | phi_1, m): the distribution of the first mode of every sequence."""

    def log_initial(self, batch: Batch) -> np.ndarray:
        """log p(rho_1 = k) of every sequence of ``batch``, (S, K)."""

    def log_initial_at(self, features: np.ndarray | None, mass: np.ndarray) -> np.ndarray:
        """log p(rho_1 = k | phi, m) at n points: features (n, F) or None, mass (n,) -> (n, K)."""

    def sample(self, features: np.ndarray | None, mass: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_1 at n points (as :meth:`log_initial_at`); (n,) ints in 0..K-1."""


@runtime_checkable
class TransitionPart(Part, Protocol):
    """p(rho_t+1 | rho_t, phi_t+1, m): the mode transitions.

    A transition part describes its transitions to the engine in one of two forms
    (:mod:`contacthmm.engine.messages`): a stack of dense log matrices
    (:class:`~contacthmm.engine.messages.DenseTransitions`), or the O(K) entry-exit form
    A_t = diag(1 - e_t) + e_t init_t^T (:class:`~contacthmm.engine.messages.EntryExitTransitions`),
    whose matrix is never formed.
    """

    def log_transitions(self, batch: Batch):
        """The log transition probabilities of every transition row of ``batch`` (n_transitions =
        T_total - S rows, row r is the step into ``batch.next_rows[r]``), as ``DenseTransitions``
        or ``EntryExitTransitions``."""

    def log_transitions_at(self, features: np.ndarray | None, mass: np.ndarray):
        """The same description at n points, one transition each: features (n, F) or None,
        mass (n,) -> ``DenseTransitions`` with ``a_idx`` (n,) or ``EntryExitTransitions`` with
        (n, K) arrays.  What an online filter step (:mod:`contacthmm.engine.filter_step`) needs."""

    def log_matrix(self, features: np.ndarray | None, mass: np.ndarray) -> np.ndarray:
        """log A[i, j] = log p(rho_t+1 = j | rho_t = i, phi, m) at n points, (n, K, K)."""

    def sample(self, modes: np.ndarray, features: np.ndarray | None, mass: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
        """Draw rho_t+1 given rho_t = ``modes`` (n,) at n points; (n,) ints in 0..K-1."""


@runtime_checkable
class EmissionPart(Part, Protocol):
    """p(y_t | rho_t = k, x_t): the per-mode emission density."""

    def log_likelihoods(self, batch: Batch) -> np.ndarray:
        """log p(y_t | rho_t = k, x_t) of every step and mode of ``batch``, (T_total, K)."""

    def sample(self, modes: np.ndarray, rng: np.random.Generator, *, regressors: np.ndarray | None = None
               ) -> np.ndarray:
        """Draw y given the modes (n,) (and regressors (n, R) where the emission has them); (n, Dy)."""


@runtime_checkable
class BuildablePart(Protocol):
    """What a part of ``SwitchingModel`` has besides its role's contract, so that the model can
    build it (:func:`contacthmm.models.registry.register_part` checks it).

    The constructor called with the hyper-parameters alone gives a *template* (no sizes, no
    parameters); ``build(n_modes, design, **hyper)`` gives a sized part, its sizes from K and the
    design (``design.n_targets``, ``design.n_regressors``, ``design.n_features``).  A part tied to
    the model's transition part (``tied_to = "transitions"``, STARHMM-EE's initial part) also
    takes ``transitions=`` in ``build`` and ``from_dict``.

    Attributes
    ----------
    kind : str
    hyper_parameters : tuple of str
        The constructor's hyper-parameters (keywords), held as attributes of the same names;
        a template's are what ``build`` receives.
    needs_features : bool
        True when the part reads the transition features phi (a model with it needs features).
    """

    kind: str
    hyper_parameters: tuple
    needs_features: bool

    @classmethod
    def build(cls, n_modes: int, design, **hyper) -> "BuildablePart":
        """A fresh part of K = ``n_modes`` modes sized for ``design`` (a
        :class:`~contacthmm.models.design.Design`), with the hyper-parameters ``hyper``."""

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "BuildablePart":
        """The part its ``to_dict`` wrote, every field checked by the rules of
        :class:`~contacthmm.file_schema.Fields` (``fields``: the model file's reader, ``path``:
        the part's field path in it; see :func:`part_reader`); a violation is a
        :class:`~contacthmm.errors.ModelFileError` naming the field and the rule."""
