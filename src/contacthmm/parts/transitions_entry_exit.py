"""STARHMM-EE: entry-exit mode transitions (termination logistic per mode, shared initiation).

Seed 000, Section III-C.  A binary termination variable eps_t decides whether mode rho_t ends;
with phi_t+1 the standardised transition features of row t+1 plus a constant:

    termination   p(eps_t = 1 | rho_t = i, s_t+1, m) = (1 + exp(theta_term_i . phi_t+1))^-1
                                                     = sigmoid(-theta_term_i . phi_t+1)
    stay          eps_t = 0  =>  rho_t+1 = rho_t
    initiation    p(rho_t+1 = j | eps_t = 1, s_t+1, m) = softmax_j(theta_init_j . phi_t+1)
                  (shared by all modes; re-entering the same mode is allowed)
    first mode    p(rho_1 = j | s_1, eps_0 = 1, m) = softmax_j(theta_init_j . phi_1)

**Sign convention** (kept from the paper): the stored ``theta_term_`` is the paper's theta-hat,
so a *positive* theta_term_i . phi means the mode tends to *stay*; theta_term_ is the ordinary
logistic weight vector of the event eps = 0.  Logs are computed as log-sigmoids
(``log e = -log(1 + exp(z))``, ``log(1 - e) = -log(1 + exp(-z))``, z = theta_term_i . phi), never
as log(1 - p).

Marginalising eps gives the transition matrix A_t = diag(1 - e_t) + e_t init_t^T, which the
engine never forms (O(K) per step, :class:`contacthmm.engine.messages.EntryExitTransitions`).

M-step (this part fits both the termination and the initiation parameters): the engine's
statistics q_term[t, i] = p(rho_t = i, eps_t = 1 | data), q_init[t, j] = p(eps_t = 1,
rho_t+1 = j | data) and gamma give

    theta_term_i = argmax sum_t [ (gamma_t(i) - q_term[t, i]) log(1 - e_i(phi_t+1))
                                 + q_term[t, i] log e_i(phi_t+1) ] - l2/2 ||theta_term_i||^2
    theta_init   = argmax sum_t sum_j q_init[t, j] log init_j(phi_t+1)
                 + sum_s sum_j gamma_s1(j) log init_j(phi_s1) - l2/2 ||theta_init||^2

(the first-mode posteriors are initiation targets at the first rows: that is how
p(rho_1 | phi_1, eps_0 = 1) is learnt).  The argmax is approached by Newton's method from the
current parameters (:mod:`contacthmm.parts.logistic`): the K termination logistics together, in
one pass over the transitions per Newton step, and the initiation softmax over the transitions
and the first rows.  An EM M-step takes one Newton step of each, which decreases each objective
(a generalised-EM step: EM stays monotone and has the same fixed points); the fit from the
initial labels is solved to the optimum.

The initial-mode part of STARHMM-EE, :class:`EntryExitInitial`, holds no parameters of its
own: it evaluates this part's initiation softmax at the first rows.  That tie is deliberate.
"""

from __future__ import annotations

import numpy as np

from contacthmm.engine.messages import EntryExitTransitions as EngineEntryExit
from contacthmm.errors import ModelError, ModelFileError
from contacthmm.logspace import log_softmax
from contacthmm.parts.rows_entry_exit import entry_exit_log_terms, entry_exit_probabilities
from contacthmm.parts.base import (
    Batch, field_path, one_hot, part_reader, part_repr, sample_categorical, sample_next_modes,
)
from contacthmm.parts.logistic import (
    NEWTON_MAX_ITER_INIT, NEWTON_STEPS_PER_EM_ITERATION, TRANSITION_L2, StandardizedFeatures, describe_linear, feature_labels,
    fit_logistic_T, fit_softmax_T, read_standardized,
)

#: The sign convention a model file states (and must state) next to the parameters.
SIGN_CONVENTION = "p(eps=1 | mode i, phi) = 1 / (1 + exp(theta_term[i] . phi))"

#: Termination probability assumed, at initialisation, wherever consecutive samples share a
#: cluster (Kroemer & Peters 2017, Section III-D: "a low termination probability of 0.01").
INITIAL_TERMINATION = 0.01


class EntryExitTransitions(StandardizedFeatures):
    """Termination logistic per mode + one initiation softmax shared by all modes (STARHMM-EE).

    See the module docstring for the equations and the paper's sign convention:
    p(eps_t = 1 | rho_t = i, phi) = (1 + exp(theta_term_[i] . phi))^-1.

    Parameters
    ----------
    n_modes : int
    n_features : int
        Number of raw transition features F (the constant is added inside).
    l2 : float
        L2 penalty on ``theta_term_`` and ``theta_init_`` (standardised features), default
        ``TRANSITION_L2``.

    Attributes
    ----------
    theta_term_ : array (K, F+1)
        Termination parameters (the paper's theta-hat_i; positive . phi = stay).
    theta_init_ : array (K, F+1)
        Initiation parameters (the paper's theta-check_j), also the first-mode distribution.
    feature_mean_, feature_scale_ : arrays (F,)
    """

    kind = "entry-exit"
    where = "STARHMM-EE transition part"
    hyper_parameters = ("l2",)
    needs_features = True
    __repr__ = part_repr

    def __init__(self, n_modes: int | None = None, n_features: int | None = None, l2: float = TRANSITION_L2):
        self.n_modes = None if n_modes is None else int(n_modes)
        self.n_features = None if n_features is None else int(n_features)
        self.l2 = float(l2)
        if self.n_modes is not None and self.n_features is not None:  # else a template (sized by ``build``)
            K, F1 = self.n_modes, self.n_features + 1
            self.theta_term_ = np.zeros((K, F1))
            self.theta_init_ = np.zeros((K, F1))

    @classmethod
    def build(cls, n_modes: int, design, *, l2: float = TRANSITION_L2) -> "EntryExitTransitions":
        """A sized part: K = ``n_modes``, F = ``design.n_features`` transition features."""
        return cls(n_modes, design.n_features, l2)

    # -- probabilities ------------------------------------------------------------------
    def _terms(self, Phi: np.ndarray):
        # log e = log sigmoid(-z), log(1 - e) = log sigmoid(z) with z = theta_term . phi (both
        # stable, no log(1 - p)), and log softmax(theta_init phi): one compiled pass, no temporaries
        PhiT = np.ascontiguousarray(np.asarray(Phi, dtype=float).T)
        return entry_exit_log_terms(PhiT, np.ascontiguousarray(self.theta_term_), np.ascontiguousarray(self.theta_init_))

    def log_terms_at(self, features: np.ndarray, mass: np.ndarray | None = None):
        """(log e, log(1 - e), log init) at n samples of raw features, each (n, K)."""
        return self._terms(self._phi(features))

    def log_initiation_at(self, features: np.ndarray, mass: np.ndarray | None = None) -> np.ndarray:
        """log p(rho_next = j | eps = 1, phi) at n samples of raw features (n, F), (n, K)."""
        return log_softmax(self._phi(features) @ self.theta_init_.T)

    def log_transitions(self, batch: Batch) -> EngineEntryExit:
        """The engine's O(K) entry-exit description at the next rows of every transition."""
        log_e, log_stay, log_init = entry_exit_log_terms(self.design_T(batch, "next"), np.ascontiguousarray(
            self.theta_term_), np.ascontiguousarray(self.theta_init_))
        return EngineEntryExit(log_e=log_e, log_init=log_init, log_stay=log_stay)

    def row_parameters(self, mass=None) -> dict:
        """The parameters of this part's compiled row (the online filter's compiled step):
        ``{"row": "entry-exit", "theta_term": (K, F+1), "theta_init": (K, F+1), "feature_mean": (F,),
        "feature_scale": (F,)}`` (:func:`contacthmm.parts.rows_entry_exit.entry_exit_log_row`)."""
        return {"row": "entry-exit", "theta_term": np.ascontiguousarray(self.theta_term_),
                "theta_init": np.ascontiguousarray(self.theta_init_), "feature_mean": self.feature_mean_,
                "feature_scale": self.feature_scale_}

    def log_matrix(self, features: np.ndarray, mass: np.ndarray | None = None) -> np.ndarray:
        """log A[i, j] = log[(1 - e_i) 1{i = j} + e_i init_j] at n samples of raw features, (n, K, K)."""
        log_e, log_stay, log_init = self._terms(self._phi(features))
        K = self.n_modes
        log_A = log_e[:, :, None] + log_init[:, None, :]
        d = np.arange(K)
        log_A[:, d, d] = np.logaddexp(log_stay, log_A[:, d, d])
        return log_A

    def log_transitions_at(self, features: np.ndarray, mass: np.ndarray | None = None) -> EngineEntryExit:
        """The O(K) entry-exit form at n samples of raw features (n, F): (n, K) arrays."""
        log_e, log_stay, log_init = self.log_terms_at(features)
        return EngineEntryExit(log_e=log_e, log_init=log_init, log_stay=log_stay)

    def sample(self, modes, features: np.ndarray, mass: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_t+1 given rho_t = modes (n,) at n samples of raw features, (n,) (from the row
        of diag(1 - e) + e init^T: the same marginal as drawing eps, then the initiation).

        The row is formed from the probabilities e, 1 - e and init of the fused EM kernel's row
        (:func:`~contacthmm.parts.rows_entry_exit.entry_exit_probabilities`, compiled by the fit
        already), so that sampling compiles nothing more; features with a NaN or an infinity
        take the log-space row of :meth:`log_matrix`."""
        PhiT = np.ascontiguousarray(self._phi(features).T)
        K, n = self.n_modes, PhiT.shape[1]
        modes = np.asarray(modes, dtype=np.int64)
        zt, zi, ex, e, st, ini = (np.empty(K * n) for _ in range(6))
        if entry_exit_probabilities(PhiT, np.ascontiguousarray(self.theta_term_), np.ascontiguousarray(self.theta_init_),
                                    0, n, zt, zi, ex, np.empty(n), e, st, ini) > 0:
            return sample_next_modes(self.log_matrix(features), modes, rng)
        rows = np.arange(n)
        e, st, ini = e.reshape(K, n), st.reshape(K, n), ini.reshape(K, n)
        row = e[modes, rows][:, None] * ini.T                 # A[rho_t, j] = e init_j + (1 - e) 1{j = rho_t}
        row[rows, modes] += st[modes, rows]
        with np.errstate(divide="ignore"):                    # a probability that underflowed to 0: log 0 = -inf
            return sample_categorical(np.log(row), rng)

    # -- learning -----------------------------------------------------------------------
    def fit_weights(self, batch: Batch, stay_T: np.ndarray, term_T: np.ndarray, init_T: np.ndarray,
                    max_iter: int | None = None) -> None:
        """The M-step from its soft weights, in the kernels' layout (K rows, one column per sample).

        Parameters
        ----------
        batch : Batch
        stay_T, term_T : arrays (K, n_transitions)
            p(rho_t = i, eps_t = 0 | data) and p(rho_t = i, eps_t = 1 | data) of every transition
            t -> t+1 (the positive and negative outcome of termination logistic i at phi_t+1).
        init_T : array (K, n_transitions + S)
            Initiation targets: p(eps_t = 1, rho_t+1 = j | data) at the transitions' columns, then
            the first-step posteriors p(rho_1 = j | data) of every sequence (the column order of
            ``design_T(batch, "all")``).
        max_iter : int, optional
            Newton step cap of each regression; by default ``NEWTON_STEPS_PER_EM_ITERATION``, the
            generalised-EM M-step: one Newton step that decreases each objective.
        """
        if max_iter is None:
            max_iter = NEWTON_STEPS_PER_EM_ITERATION
        n_tr = int(np.sum(batch.lengths)) - len(batch.lengths)
        K = self.n_modes
        if stay_T.shape != (K, n_tr) or term_T.shape != (K, n_tr) or init_T.shape != (K, n_tr + len(batch.lengths)):
            raise ModelError(f"STARHMM-EE M-step: weights {stay_T.shape}, {term_T.shape}, {init_T.shape} do not fit "
                             f"a batch of {n_tr} transitions and {len(batch.lengths)} sequences with {K} modes")
        # eps = 0 is the positive outcome of the paper's theta-hat (p(eps=0) = sigmoid(theta . phi))
        self.theta_term_ = fit_logistic_T(self.design_T(batch, "next"), stay_T, term_T, self.theta_term_, self.l2,
                                          max_iter, absmax=self.design_absmax(batch, "next"))
        self.theta_init_ = fit_softmax_T(self.design_T(batch, "all"), init_T[None], self.theta_init_, self.l2,
                                         max_iter, absmax=self.design_absmax(batch, "all"))

    def m_step(self, batch: Batch, post) -> None:
        """Fit termination and initiation (the latter also serves :class:`EntryExitInitial`).

        ``post`` is an engine ``Posterior`` (``gamma``, ``q_term``, ``q_init``, ``first_gamma``)
        or statistics that carry the weights of :meth:`fit_weights` directly (``stay_T``,
        ``term_T``, ``init_T``).
        """
        if getattr(post, "stay_T", None) is not None:
            self.fit_weights(batch, post.stay_T, post.term_T, post.init_T)
            return
        if post.q_term is None or post.q_init is None:
            raise ModelError("STARHMM-EE M-step needs the termination statistics q_term/q_init of a posterior "
                             "computed with this part's log_transitions")
        # gamma_t(i) - q_term[t, i] = p(rho_t = i, eps_t = 0): clip the last rounding error
        stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
        self._fit_rows(batch, stay, post.q_term, post.q_init, post.first_gamma, NEWTON_STEPS_PER_EM_ITERATION)

    def _fit_rows(self, batch: Batch, stay, term, q_init, first, max_iter: int) -> None:
        # (n, K) weights, as the posterior holds them, into the kernels' (K, n) layout
        self.fit_weights(batch, np.ascontiguousarray(stay.T), np.ascontiguousarray(term.T),
                         np.ascontiguousarray(np.vstack([q_init, first]).T), max_iter)

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        """Parameters from hard labels (Kroemer & Peters 2017, Section III-D).

        A change of label i -> j is a termination of i (weight 1) and an initiation of j; the
        same label twice is a termination with weight ``INITIAL_TERMINATION`` (0.01) that
        re-initiates the same mode, and a stay with weight 0.99.
        """
        self._set_scaling(batch)
        labels = np.asarray(labels, dtype=np.int64)
        K = self.n_modes
        i, j = labels[batch.prev_rows], labels[batch.next_rows]
        e = np.where(i == j, INITIAL_TERMINATION, 1.0)
        term = one_hot(i, K) * e[:, None]
        stay = one_hot(i, K) * (1.0 - e)[:, None]
        q_init = one_hot(j, K) * e[:, None]
        first = one_hot(labels[batch.first_rows], K)
        self.theta_term_ = np.zeros((K, self.n_features + 1))
        self.theta_init_ = np.zeros((K, self.n_features + 1))
        self._fit_rows(batch, stay, term, q_init, first, NEWTON_MAX_ITER_INIT)

    def log_prior(self) -> float:
        """-l2/2 (||theta_term_||^2 + ||theta_init_||^2): the penalty the M-step maximises against
        (the initiation's penalty is counted here only, not in :class:`EntryExitInitial`)."""
        return -0.5 * self.l2 * float(np.sum(self.theta_term_ ** 2) + np.sum(self.theta_init_ ** 2))

    # -- files and description ----------------------------------------------------------
    def to_dict(self) -> dict:
        return {"kind": self.kind, "n_modes": self.n_modes, "n_features": self.n_features, "l2": self.l2,
                "sign_convention": SIGN_CONVENTION,
                **self._scaling_dict(), "theta_term": self.theta_term_.tolist(),
                "theta_init": self.theta_init_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)") -> "EntryExitTransitions":
        """The part of :meth:`to_dict`: the shared fields of
        :func:`~contacthmm.parts.logistic.read_standardized`, ``sign_convention`` (exactly
        :data:`SIGN_CONVENTION`), ``theta_term`` and ``theta_init`` (K, F+1)."""
        f, path, K, F, l2, mean, scale = read_standardized(cls, d, fields, path,
                                                           ("sign_convention", "theta_term", "theta_init"))
        f.equal(d["sign_convention"], field_path(path, "sign_convention"), SIGN_CONVENTION)
        term = f.array(d["theta_term"], field_path(path, "theta_term"), (K, F + 1))
        init = f.array(d["theta_init"], field_path(path, "theta_init"), (K, F + 1))
        part = cls(K, F, l2)
        part.feature_mean_, part.feature_scale_, part.theta_term_, part.theta_init_ = mean, scale, term, init
        return part

    def describe(self, feature_names=None) -> list[str]:
        names = feature_labels(feature_names, self.n_features)
        mean, scale = self.feature_mean_, self.feature_scale_
        out = ["termination p(eps=1 | mode i, phi) = 1 / (1 + exp(theta_i . phi)) "
               "(0.5 where theta_i . phi = 0; terminates where it is negative):"]
        for i in range(self.n_modes):
            out.append(f"  mode {i}: theta_i . phi = {describe_linear(self.theta_term_[i], mean, scale, names)}")
        out.append("initiation p(next = j | eps=1, phi) = softmax_j(theta_j . phi) (also the first mode); "
                   "log odds against mode 0:")
        for j in range(1, self.n_modes):
            w = self.theta_init_[j] - self.theta_init_[0]
            out.append(f"  mode {j} vs 0: {describe_linear(w, mean, scale, names)}")
        return out

    def n_parameters(self) -> int:
        """Free parameters: K (F + 1) termination weights (one logistic per mode) plus
        (K - 1)(F + 1) for the shared initiation softmax (one row not free)."""
        return (2 * self.n_modes - 1) * (self.n_features + 1)


class EntryExitInitial:
    """p(rho_1 = j | s_1, eps_0 = 1, m) = the STARHMM-EE initiation softmax at phi_1.

    Holds no parameters: it reads ``transitions.theta_init_`` of the :class:`EntryExitTransitions`
    part it was built with.  Its :meth:`m_step` and :meth:`initialize` do nothing, *on purpose*:
    the initiation parameters are fitted in the transition part's M-step (which receives the
    first-mode posteriors as initiation targets), and its :meth:`log_prior` is 0 because the
    initiation's penalty is counted once, by the transition part.  This tie is the paper's model
    (Table I: p_init = p(rho_1 | s_1, eps_0 = 1, m)), not an inherited M-step.

    Parameters
    ----------
    transitions : EntryExitTransitions
    """

    kind = "shared-initiation"
    hyper_parameters = ()
    needs_features = True
    __repr__ = part_repr
    #: built from (and read with) the model's transition part: ``build(..., transitions=part)``
    tied_to = "transitions"

    def __init__(self, transitions: EntryExitTransitions | None = None):
        if transitions is not None and not isinstance(transitions, EntryExitTransitions):
            raise ModelError(f"the shared-initiation initial part is the initiation softmax of an entry-exit "
                             f"transition part, and the model's transition part is {transitions.kind!r}: "
                             "use transitions='entry-exit' or another initial part")
        self.transitions = transitions  # None: a template (sized by ``build``)
        self.n_modes = None if transitions is None else transitions.n_modes

    @classmethod
    def build(cls, n_modes: int, design, *, transitions: EntryExitTransitions) -> "EntryExitInitial":
        """The initial part tied to the model's (already built) entry-exit ``transitions``."""
        return cls(transitions)

    @classmethod
    def from_transitions(cls, trans: EntryExitTransitions) -> "EntryExitInitial":
        """The initial part of a loaded STARHMM-EE, tied to its transition part."""
        return cls(trans)

    def log_initial(self, batch: Batch) -> np.ndarray:
        """log init_j(phi_1) of every sequence, (S, K)."""
        return self.transitions.log_initiation_at(batch.features[batch.first_rows] if batch.features is not None
                                                  else None)

    def log_initial_at(self, features: np.ndarray, mass: np.ndarray | None = None) -> np.ndarray:
        """log init_j(phi) at n samples of raw features (n, F), (n, K)."""
        return self.transitions.log_initiation_at(features)

    def row_parameters(self, mass=None) -> dict:
        """The compiled row of the shared initiation softmax (the online filter's compiled step):
        ``{"row": "softmax", "theta": theta_init_ (K, F+1), "feature_mean": (F,), "feature_scale": (F,)}``
        of the transition part."""
        t = self.transitions
        return {"row": "softmax", "theta": np.ascontiguousarray(t.theta_init_), "feature_mean": t.feature_mean_,
                "feature_scale": t.feature_scale_}

    def sample(self, features: np.ndarray, mass: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """Draw rho_1 at n samples of raw features (n, F), (n,)."""
        return sample_categorical(self.log_initial_at(features, mass), rng)

    def m_step(self, batch: Batch, post) -> None:
        """Nothing: the initiation is fitted by ``EntryExitTransitions.m_step`` (see the class docstring)."""

    def initialize(self, batch: Batch, labels: np.ndarray) -> None:
        """Nothing: the initiation is initialised by ``EntryExitTransitions.initialize``."""

    def log_prior(self) -> float:
        """0: the initiation's penalty is part of ``EntryExitTransitions.log_prior``."""
        return 0.0

    def to_dict(self) -> dict:
        return {"kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict, fields=None, path: str = "(top level)", *,
                  transitions: EntryExitTransitions | None = None) -> "EntryExitInitial":
        """Only with the model's transition part, where the parameters live: ``d`` is
        ``{"kind": "shared-initiation"}``."""
        f, path = part_reader(cls, fields, path)
        f.object(d, path, ("kind",))
        f.equal(d["kind"], field_path(path, "kind"), cls.kind)
        if transitions is None:
            raise ModelFileError("model file: a shared-initiation initial part is built from its entry-exit "
                                 "transition part (EntryExitInitial.from_transitions)")
        return cls(transitions)

    def describe(self, feature_names=None) -> list[str]:
        return ["initial mode p(rho_1 | phi_1, eps_0 = 1) = the shared initiation softmax (see transitions)"]

    def n_parameters(self) -> int:
        """0: the initiation parameters are counted by the entry-exit transition part."""
        return 0
