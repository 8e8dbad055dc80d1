"""``SwitchingModel``: an autoregressive HMM over contact modes, composed of three parts.

For a trajectory s_1..s_N+1 with actions a_1..a_N and mass m (Kroemer & Peters 2017, Table I):

    p(s_1:N+1, a_1:N, rho_1:N | m) ∝ p_init(rho_1 | s_1, m)
                                    prod_{t=1}^{N}   N(s_t+1 - s_t | A_rho_t x_t, Sigma_rho_t)
                                    prod_{t=2}^{N}   p_mode(rho_t | rho_t-1, s_t, m)

with x_t = [m, a_t, 1] by default.  The four models of the paper differ only in p_init and
p_mode (see ``contacthmm.models.registry``).  Parameters are fitted by EM over many
trajectories: the E-step is the engine's forward-backward pass, the M-step is each part's own.
"""

from __future__ import annotations

import copy

import numpy as np
from sklearn.base import BaseEstimator

from contacthmm.data.sample_rate import check_sample_rate, sample_rate
from contacthmm.data.trajectory import trajectory_list
from contacthmm.engine import em_stats, messages
from contacthmm.errors import ModelError, NotFittedError
from contacthmm.model_files import SWITCHING_FORMAT, register_format
from contacthmm.limits import BYTES_PER_STEP_MODE, MAX_MODES, check_count, check_memory
from contacthmm.models.design import DEFAULT_EMISSION_INPUTS, Design
from contacthmm.models.model_file import READ_VERSIONS, VERSION
from contacthmm.fitting.driver import FitReport, check_em_params  # noqa: F401 (FitReport: fit_reports_' type)
from contacthmm.fitting.driver import fit_em, record_fit, resolve_fixed, starting_parts
from contacthmm.fitting.initialization import batch_subset, init_sequences, initial_labels
from contacthmm.models.registry import STATE_BASED, build_mode_parts, check_model_name
from contacthmm.parts.covariance import covariance_model
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.transitions_entry_exit import EntryExitTransitions

#: The parts of a SwitchingModel, by the names ``fixed`` uses.
PART_NAMES = ("initial", "transitions", "emission")

#: Bytes per step and mode pair of STARHMM-STD, whose transition matrix changes every step:
#: about six float64 (T, K, K) arrays (logits, log matrices, their exponentials, the expected
#: transitions and Newton's scratch), measured at about 33.
BYTES_PER_STEP_MODE_PAIR = 6 * 8


def fit_memory(model: str, n_modes: int, n_steps: int) -> int:
    """Bytes a fit of ``model`` with ``n_modes`` modes on ``n_steps`` steps holds at most (an
    upper estimate: :data:`~contacthmm.limits.BYTES_PER_STEP_MODE` T K, plus :data:`BYTES_PER_STEP_MODE_PAIR` T K^2
    for STARHMM-STD)."""
    need = BYTES_PER_STEP_MODE * n_steps * n_modes
    if model == "starhmm-std":
        need += BYTES_PER_STEP_MODE_PAIR * n_steps * n_modes * n_modes
    return int(need)


def check_fit_size(model: str, n_modes: int, n_steps: int) -> None:
    """Refuse, before any array is made, a number of modes the data cannot initialise or the
    memory cannot hold.

    Raises
    ------
    ModelError
        ``n_modes`` exceeds the number of steps (every mode needs a step to start from), or
        :func:`fit_memory` exceeds the memory available.
    """
    if n_modes > n_steps:
        raise ModelError(f"{n_steps} samples cannot initialise {n_modes} modes: use fewer modes or more data")
    check_memory(fit_memory(model, n_modes, n_steps), f"{model} with {n_modes} modes on {n_steps} steps",
                 "use fewer modes or less data", error=ModelError)


class _SwitchingEM:
    """A SwitchingModel's configuration of the EM driver (:class:`~contacthmm.fitting.driver.EMProblem`)
    for one fit on one batch: the parts from the initial mode assignments, the engine's E-step,
    each part's own M-step, the parts' log priors.

    ``start`` holds the parts EM starts from as the model holds them (warm start, fixed parts);
    the others are initialised from the labels of ``init``.
    """

    part_names = PART_NAMES
    objective_name = "objective"
    log_likelihood_offset = 0.0
    non_finite = ("EM reached a non-finite log-likelihood; the data may contain a trajectory that no mode can "
                  "explain (check units and outliers)")
    too_few_hint = "use fewer modes, fewer features or emission inputs, or give more data"
    #: the order of the M-steps (each reads only the statistics; the transitions' are timed, FitReport)
    m_step_order = ("emission", "initial", "transitions")

    def __init__(self, model: "SwitchingModel", design: Design, batch, start: dict):
        self.model, self.design, self.batch, self.start = model, design, batch, start
        self.layout = None

    def initialize(self, rng: np.random.Generator):
        if len(self.start) == len(PART_NAMES):   # every part held: nothing to draw
            # one deep copy of all three: a tie between parts (STARHMM-EE's initial part reads
            # its transition part) holds in the copy
            return copy.deepcopy(tuple(self.start[n] for n in PART_NAMES))
        parts = self.model._new_parts(self.design)
        batch = self.init_batch(rng)
        labels = initial_labels(batch, self.model.n_modes, self.model.init, rng)
        # every part computes its initial parameters from the labels alone
        for p in parts:
            p.initialize(batch, labels)
        del labels  # one int64 per step: not to be held through EM
        for name, p in zip(PART_NAMES, parts):
            if name in self.start:   # its learnt values into the new part object, so ties stay
                for key, value in vars(self.start[name]).items():
                    if key.endswith("_"):
                        setattr(p, key, copy.deepcopy(value))
        return parts

    def init_batch(self, rng: np.random.Generator):
        """The batch the initialisation reads: above INIT_MAX_STEPS steps a seeded subsample of
        whole sequences, by the rule a streamed fit uses too (``contacthmm.stream.fit``)."""
        return batch_subset(self.batch, init_sequences(self.batch.lengths, rng))

    def prepare(self, starts) -> None:
        # the ARHMMs (dense transitions, one matrix per sequence) run on the fused kernel: the
        # lane-major copy of their data is made once and reused by every iteration of every restart
        emission = starts[0][2]
        if self.model.model not in STATE_BASED and isinstance(emission, ResidualGaussianEmission):
            self.layout = em_stats.LaneLayout.build(*emission.density_arrays(self.batch)[:2], self.batch.lengths)

    def e_step(self, parts):
        return self.model._e_step(parts, self.batch, statistics_only=True, layout=self.layout)

    def m_steps(self, free: frozenset):
        def step(i):
            return lambda parts, stats: parts[i].m_step(self.batch, stats)

        return [(name, step(PART_NAMES.index(name))) for name in self.m_step_order if name in free]

    def log_prior(self, parts) -> float:
        return SwitchingModel._log_prior(parts)

    def n_free_parameters(self, parts, free: frozenset) -> int:
        return int(sum(p.n_parameters() for name, p in zip(PART_NAMES, parts) if name in free))

    def data_numbers(self):
        # the numbers the model explains: the targets, observed steps x state dimensions
        y = self.batch.targets
        return y.size, f"{y.shape[0]} steps x {y.shape[1]} state dimensions"


class SwitchingModel(BaseEstimator):
    """Autoregressive HMM of contact modes (ARHMM-MassIndep/-MassDep, STARHMM-STD/-EE).

    A scikit-learn estimator: ``get_params``/``set_params``, ``clone``, and ``GridSearchCV``
    over a list (or TrajectorySet) of trajectories with :meth:`score` (held-out log-likelihood).

    Parameters
    ----------
    model : {"arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"}
    n_modes : int
        Number of modes kappa.
    features : str or sequence of str, optional
        Transition features phi for the STARHMMs, e.g. ``"box-hand, desired-hand, mass"``
        (a constant is always added).
    emission_inputs : sequence of {"mass", "actions", "state"}
        Emission regressors besides the constant; default ``("mass", "actions")``, the paper's.
        Leave out ``"mass"`` for the paper's Fig. 4 (right); add ``"state"`` for a full AR model.
    init : {"spectral", "kmeans", "random"}
        Initial mode assignments (Section III-D).
    n_init : int
        EM restarts from different initialisations; the best objective is kept.
    max_iter : int
        Maximum EM iterations per restart; 0 initialises only (the initial mode assignments'
        parameters, or with ``warm_start`` the model's own), as hmmlearn's ``n_iter=0``.
    tol : float
        Convergence when the relative change of the EM objective falls below ``tol``.
    random_state : int, numpy Generator, numpy RandomState or None
    pseudo_count : float, optional
        Dirichlet pseudo-count of the ARHMMs' categorical parts (default: the parts' default).
    transition_l2 : float, optional
        L2 penalty of the STARHMMs' logistic / softmax parameters (default: the parts' default).
    ridge, covariance_floor_std : float, optional
        Emission regularisation (see ``contacthmm.parts.emission_residual``).
    covariance_type : {"full", "diag", "spherical", "tied"}
        Structure of the residual covariances Sigma_k, with hmmlearn's meanings (one full
        matrix per mode, the paper's; a diagonal one; sigma_k^2 I; one full matrix shared by the
        modes), see ``contacthmm.parts.covariance``.
    verbose : bool
        Print the objective after every EM iteration.
    progress : bool
        Show a progress bar (tqdm) over the EM iterations of every restart.
    warm_start : bool
        False (default): ``fit`` initialises the parts that are not ``fixed`` from ``init`` (and
        warns, :class:`~contacthmm.errors.ParameterResetWarning`, if they came from
        :meth:`from_parts` or a model file).  True, on a fitted model (or one from
        :meth:`from_parts` or a model file): ``fit`` starts EM from the current parts (one run;
        the trajectories must have the layout the model was built on).
    fixed : sequence of {"initial", "transitions", "emission"}
        Parts EM holds at their starting values.  A fixed part starts from the value the model
        holds (fitted, from :meth:`from_parts` or a model file; the trajectories must then have
        the layout the model was built on); one without a value is initialised from ``init``
        and then held.

    Restarts, their seeds (one child seed per restart from ``random_state``), convergence, the
    warnings, ``fixed`` and ``warm_start`` follow the one EM driver of the package
    (:mod:`contacthmm.fitting.driver`), as for :class:`~contacthmm.lfd.hmm.GaussianHMM`.

    Attributes
    ----------
    design_ : Design
    initial_, transitions_, emission_ : the fitted parts
    history_ : list of float
        EM objective (log-likelihood + log prior of the named regularisers) per iteration of the
        kept restart.
    log_likelihood_ : float
        Training log-likelihood of the fitted model.
    converged_ : bool
    n_iter_ : int
    fit_reports_ : list of :class:`~contacthmm.fitting.driver.FitReport` (one per restart)
    n_features_in_ : int
        Number of data columns per sample the model reads (states, commands, actions).
    feature_names_in_ : array of str
        Their CSV names (``state:hand``, ..., ``command:...``, ``action:...``).
    sample_rate_ : float or None
        Sample rate (Hz) of the training data, 1 / the median time between samples
        (:func:`contacthmm.data.sample_rate.sample_rate`); None when they had no times.  Data
        at another rate (median step off by more than
        :data:`~contacthmm.data.sample_rate.SAMPLE_RATE_TOLERANCE`) get a
        :class:`~contacthmm.errors.SampleRateWarning` when scored, decoded, segmented, used for
        mass estimation or prediction.
    """

    #: The ``format`` of its files (registered below with :func:`contacthmm.model_files.register_format`).
    file_format = SWITCHING_FORMAT

    def __init__(self, model: str = "starhmm-ee", n_modes: int = 3, *, features=None,
                 emission_inputs=DEFAULT_EMISSION_INPUTS, init: str = "spectral", n_init: int = 1,
                 max_iter: int = 100, tol: float = 1e-5, random_state=None, pseudo_count: float | None = None,
                 transition_l2: float | None = None, ridge: float | None = None,
                 covariance_floor_std: float | None = None, covariance_type: str = "full", verbose: bool = False,
                 progress: bool = False, warm_start: bool = False, fixed=()):
        self.model = model
        self.n_modes = n_modes
        self.features = features
        self.emission_inputs = emission_inputs
        self.init = init
        self.n_init = n_init
        self.max_iter = max_iter
        self.tol = tol
        self.random_state = random_state
        self.pseudo_count = pseudo_count
        self.transition_l2 = transition_l2
        self.ridge = ridge
        self.covariance_floor_std = covariance_floor_std
        self.covariance_type = covariance_type
        self.verbose = verbose
        self.progress = progress
        self.warm_start = warm_start
        self.fixed = fixed

    # -- scikit-learn -------------------------------------------------------------------
    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "emission_")

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = True
        tags.target_tags.required = False
        tags.input_tags.two_d_array = False  # X is a list of trajectories
        return tags

    def _more_tags(self) -> dict:  # scikit-learn < 1.6
        return {"requires_y": False, "X_types": []}

    def _set_input_names(self, design: Design) -> None:
        names = ([f"state:{n}" for n in design.state_names] + [f"command:{n}" for n in design.command_names]
                 + [f"action:{n}" for n in design.action_names])
        self.feature_names_in_ = np.array(names, dtype=object)
        self.n_features_in_ = len(names)

    # -- construction -------------------------------------------------------------------
    def _check_params(self) -> None:
        check_model_name(self.model)
        check_count(self.n_modes, "n_modes", MAX_MODES, error=ModelError)
        check_em_params(self)   # n_init, max_iter, tol, random_state, verbose, progress, warm_start
        covariance_model(self.covariance_type)
        if self.model not in STATE_BASED and self.features:
            raise ModelError(f"{self.model} does not use transition features; drop --features or pick a STARHMM")
        self._fixed_set()

    def _fixed_set(self) -> frozenset:
        return resolve_fixed(self.fixed, PART_NAMES)

    def _new_parts(self, design: Design):
        n_feat = len(design.feature_names)
        hyper = {"pseudo_count": self.pseudo_count, "transition_l2": self.transition_l2}
        initial, transitions = build_mode_parts(self.model, self.n_modes, n_feat, hyper)
        kw = {}
        if self.ridge is not None:
            kw["ridge"] = self.ridge
        if self.covariance_floor_std is not None:
            kw["covariance_floor_std"] = self.covariance_floor_std
        emission = ResidualGaussianEmission(self.n_modes, design.n_targets, design.n_regressors,
                                            covariance_type=self.covariance_type, **kw)
        return initial, transitions, emission

    # -- the E-step ---------------------------------------------------------------------
    @staticmethod
    def _e_step(parts, batch, want_posterior: bool = True, statistics_only: bool = False,
                layout: em_stats.LaneLayout | None = None):
        """The posterior (or, ``want_posterior=False``, the per-sequence log-likelihoods).

        ``statistics_only``: for EM, the fused kernel's sufficient statistics
        (``em_stats.EMStatistics``, no per-step arrays) where the parts allow it -- dense
        transitions with one matrix per sequence and the residual emission (the ARHMMs; with
        ``layout``, the batch's lane layout, several sequences at once in the SIMD lanes) --
        and ``em_stats.EEStatistics`` for entry-exit transitions with the residual emission
        (STARHMM-EE), valid until the next such E-step on the same batch (EM's loop: the arrays
        are reused).
        """
        initial, transitions, emission = parts
        log_pi = initial.log_initial(batch)
        if statistics_only and isinstance(emission, ResidualGaussianEmission) \
                and isinstance(transitions, EntryExitTransitions):
            # STARHMM-EE: the entry-exit terms are evaluated inside the fused kernel, whose output
            # arrays are reused from the batch's previous EM iteration
            last = batch.cached("ee_em_statistics", list)
            stats = em_stats.ee_em_statistics(log_pi, transitions.design_T(batch, "next"), transitions.theta_term_,
                                              transitions.theta_init_, *emission.density_arrays(batch), batch.lengths,
                                              out=last.pop() if last else None)
            last.append(stats)
            return stats
        trans = transitions.log_transitions(batch)
        if statistics_only and isinstance(emission, ResidualGaussianEmission):
            stats = em_stats.em_statistics(log_pi, trans, *emission.density_arrays(batch), batch.lengths,
                                           layout=layout)
            if stats is not None:
                return stats
        log_lik = emission.log_likelihoods(batch)
        if want_posterior:
            return messages.smooth(log_pi, trans, log_lik, batch.lengths)
        return messages.log_likelihood(log_pi, trans, log_lik, batch.lengths)

    @staticmethod
    def _log_prior(parts) -> float:
        return float(sum(p.log_prior() for p in parts))

    # -- fitting ------------------------------------------------------------------------
    def fit(self, trajectories, y=None) -> "SwitchingModel":
        """Fit by EM over a list (or TrajectorySet) of trajectories of any lengths.

        ``y`` is ignored (scikit-learn's ``fit(X, y)`` signature, e.g. inside a Pipeline).

        Returns
        -------
        self

        Warns
        -----
        TooFewSamplesWarning
            When the data hold fewer numbers (observed steps x state dimensions, the targets the
            model explains) than the free parameters (:meth:`n_parameters`, without the parts
            in ``fixed``): the fit is degenerate.
        ParameterResetWarning
            When initialisation overwrites parts given to :meth:`from_parts` (or read from a
            model file) that are neither warm-started nor fixed.
        ConvergenceWarning
            When EM stops at ``max_iter`` before converging, or its objective decreases.
        """
        self._check_params()
        trajs = trajectory_list(trajectories)
        design = Design.from_trajectories(trajs, self.emission_inputs, self.features)
        fixed = self._fixed_set()
        fitted = hasattr(self, "emission_")
        kept = starting_parts(PART_NAMES, set(PART_NAMES) if fitted else set(), fixed, self.warm_start,
                              set(PART_NAMES) if getattr(self, "_parts_given", False) else set(),
                              "given to from_parts (or read from a model file)", label=lambda n: f"the {n} part")
        start = {}
        if kept:
            if design.to_dict() != self.design_.to_dict() or self.n_modes != self.emission_.n_modes \
                    or self.model != getattr(self, "_fitted_model", self.model):
                raise ModelError("starting from the fitted parts (warm_start=True, or fixed parts) needs the model, "
                                 "n_modes, features, emission_inputs and data layout the model was fitted with; set "
                                 "warm_start=False and fixed=() to fit afresh")
            design = self.design_
            start = {n: p for n, p in zip(PART_NAMES, self.parts_) if n in kept}   # copied by initialize
        check_fit_size(self.model, self.n_modes, sum(t.n_steps for t in trajs))
        batch = design.batch(trajs)
        result = fit_em(_SwitchingEM(self, design, batch, start), self, fixed,
                        n_runs=1 if len(start) == len(PART_NAMES) else None)
        parts = result.parts
        self.design_ = design
        self.initial_, self.transitions_, self.emission_ = parts
        record_fit(self, result)
        self.log_likelihood_ = float(np.sum(self._e_step(parts, batch, want_posterior=False)))
        self._fitted_model = self.model
        self._parts_given = False
        self._set_input_names(design)
        self.sample_rate_ = sample_rate(trajs)
        return self

    @classmethod
    def from_parts(cls, model: str, design: Design, initial, transitions, emission, **hyper) -> "SwitchingModel":
        """A fitted model from given parts (known parameters, or parts read from a file)."""
        self = cls(model=model, n_modes=emission.n_modes,
                   features=None if design.features is None else list(design.feature_names),
                   emission_inputs=design.emission_inputs, **hyper)
        self._check_params()
        self.design_ = design
        self.initial_, self.transitions_, self.emission_ = initial, transitions, emission
        self.history_, self.converged_, self.n_iter_, self.fit_reports_ = [], False, 0, []
        self._fitted_model = model
        self._parts_given = True
        self._set_input_names(design)
        self.sample_rate_ = None
        return self

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The fitted model as plain JSON types: the switching-model file
        (:mod:`contacthmm.models.model_file`)."""
        from contacthmm.models.model_file import model_to_dict

        return model_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "model file") -> "SwitchingModel":
        """The model a switching-model file dict describes, every field validated
        (:class:`~contacthmm.errors.ModelFileError` naming ``source``, the field and the rule)."""
        from contacthmm.models.model_file import model_from_dict

        return model_from_dict(d, source)

    # -- using a fitted model -----------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "emission_"):
            raise NotFittedError("this model is not fitted yet: call fit(trajectories) or load a model file")

    @property
    def parts_(self):
        self._check_fitted()
        return (self.initial_, self.transitions_, self.emission_)

    def batch(self, trajectories, mass=None):
        """The model's Batch for trajectories (with an optional mass override)."""
        self._check_fitted()
        return self.design_.batch(trajectory_list(trajectories), mass)

    def check_sample_rate(self, trajectories, what: str = "scoring", stacklevel: int = 2) -> None:
        """Warn (:class:`~contacthmm.errors.SampleRateWarning`) when the trajectories' sample
        rate differs from :attr:`sample_rate_` by more than
        :data:`~contacthmm.data.sample_rate.SAMPLE_RATE_TOLERANCE`; ``what`` names the use.
        ``stacklevel`` counts from this method's caller (1), as :func:`warnings.warn` does."""
        self._check_fitted()
        check_sample_rate(getattr(self, "sample_rate_", None), trajectory_list(trajectories), what,
                          stacklevel=stacklevel + 2)

    def log_likelihood(self, trajectories, mass=None) -> np.ndarray:
        """log p(s_1:N+1, a_1:N | m) of every trajectory, (S,) — up to log p(s_1) p(a)."""
        self.check_sample_rate(trajectories, "scoring")
        return self._log_likelihood(trajectories, mass)

    def _log_likelihood(self, trajectories, mass=None) -> np.ndarray:
        # without the rate check: for callers that checked once (mass estimation's candidates)
        b = self.batch(trajectories, mass)
        return np.asarray(self._e_step(self.parts_, b, want_posterior=False))

    def score(self, trajectories, mass=None) -> float:
        """Total log-likelihood of the trajectories (what ``GridSearchCV`` maximises on held-out folds)."""
        return float(np.sum(self.log_likelihood(trajectories, mass)))

    def posterior(self, trajectories, mass=None):
        """The engine's Posterior (smoothed marginals, counts) for the trajectories."""
        return self._e_step(self.parts_, self.batch(trajectories, mass))

    def predict_proba(self, trajectories, mass=None) -> list[np.ndarray]:
        """Smoothed mode marginals p(rho_t | all data), one (N, K) array per trajectory."""
        self.check_sample_rate(trajectories, "mode inference")
        post = self.posterior(trajectories, mass)
        return messages.split(post.gamma, post.lengths)

    def filter_proba(self, trajectories, mass=None) -> list[np.ndarray]:
        """Filtered mode marginals p(rho_t | data up to s_t+1), one (N, K) array per trajectory."""
        self.check_sample_rate(trajectories, "mode inference")
        b = self.batch(trajectories, mass)
        initial, transitions, emission = self.parts_
        lf, _ = messages.forward(initial.log_initial(b), transitions.log_transitions(b), emission.log_likelihoods(b),
                                 b.lengths)
        return messages.split(np.exp(lf), b.lengths)

    def decode(self, trajectories, mass=None) -> list[np.ndarray]:
        """Viterbi mode path of every trajectory, one (N,) int array each."""
        self.check_sample_rate(trajectories, "decoding")
        b = self.batch(trajectories, mass)
        initial, transitions, emission = self.parts_
        path, _ = messages.viterbi(initial.log_initial(b), transitions.log_transitions(b), emission.log_likelihoods(b),
                                   b.lengths)
        return messages.split(path, b.lengths)

    # -- description --------------------------------------------------------------------
    def describe(self) -> str:
        """The fitted model in words: modes, matrices, emission means."""
        self._check_fitted()
        d = self.design_
        lines = [
            f"{self.model}, {self.n_modes} modes",
            f"states (modelled): {', '.join(d.state_names)}; commands: {', '.join(d.command_names) or 'none'}; "
            f"actions: {', '.join(d.action_names)}",
            f"emission: s_t+1 - s_t ~ N(A_k x_t, Sigma_k), x_t = [{', '.join(d.regressor_names)}]"
            + ("" if self.emission_.covariance_type == "full" else f", {self.emission_.covariance_type} Sigma_k"),
        ]
        if d.features is not None:
            lines.append(f"transition features phi: [{', '.join(d.feature_names)}, 1]")
        if hasattr(self, "log_likelihood_"):
            lines.append(f"training log-likelihood: {self.log_likelihood_:.3f} "
                         f"({self.n_iter_} EM iterations, converged: {self.converged_})")
        if getattr(self, "sample_rate_", None) is not None:
            rate = self.sample_rate_
            lines.append(f"training data sampled at {rate:.4g} Hz (a step of {1.0 / rate:.4g} s)")
        lines += self.initial_.describe(d.feature_names)
        lines += self.transitions_.describe(d.feature_names)
        lines += self.emission_.describe(d.regressor_names, target_names=d.state_names)
        return "\n".join(lines)

    # -- segmentation and model selection -----------------------------------------------
    def segment(self, trajectories, mass=None, true_mode_column: str | None = "mode"):
        """Viterbi modes, smoothed and filtered posteriors and contact phases of every trajectory.

        Modes are numbered as :meth:`describe` numbers them; with ``meta:<true_mode_column>`` in
        every trajectory the result also holds the agreement with the true modes after the best
        matching.  See :mod:`contacthmm.inference.segmentation`.

        Returns
        -------
        Segmentation
        """
        from contacthmm.inference.segmentation import segment_trajectories

        return segment_trajectories(self, trajectories, mass, true_mode_column)

    def n_parameters(self) -> int:
        """Number of free parameters: the sum of the parts' ``n_parameters()``.

        Counted are the values EM chooses: K - 1 per probability vector, K(K - 1) per transition
        matrix, (K - 1)(F + 1) per softmax over K outcomes (one row is fixed by the softmax's
        invariance), K (F + 1) for the termination logistics, Dy R per mode of the emission plus
        its covariances (K Dy (Dy + 1) / 2 full, K Dy diag, K spherical, Dy (Dy + 1) / 2 tied).
        Not counted: the feature standardisation (computed from the data) and the
        regularisation constants.
        """
        return int(sum(p.n_parameters() for p in self.parts_))

    def n_observations(self, trajectories) -> int:
        """Number of observed trajectory-steps N (sum of the trajectories' actions): BIC's n."""
        return int(sum(t.n_steps for t in trajectory_list(trajectories)))

    def aic(self, trajectories, mass=None) -> float:
        """Akaike's criterion  AIC = -2 log L + 2 p  (p = :meth:`n_parameters`); lower is better."""
        return float(-2.0 * self.score(trajectories, mass) + 2.0 * self.n_parameters())

    def bic(self, trajectories, mass=None) -> float:
        """Schwarz's criterion  BIC = -2 log L + p log n, with n the number of observed
        trajectory-steps (:meth:`n_observations`, one emission per step); lower is better."""
        n = self.n_observations(trajectories)
        return float(-2.0 * self.score(trajectories, mass) + self.n_parameters() * np.log(n))


register_format(SwitchingModel, version=VERSION, read_versions=READ_VERSIONS,
                holds="a switching model (fit, estimate-mass, predict, info)")
