"""``SwitchingModel``: an autoregressive HMM over contact modes, composed of three parts.

For a trajectory s_1..s_N+1 with actions a_1..a_N and mass m (Kroemer & Peters 2017, Table I):

    p(s_1:N+1, a_1:N, rho_1:N | m) ∝ p_init(rho_1 | s_1, m)
                                    prod_{t=1}^{N}   N(s_t+1 - s_t | A_rho_t x_t, Sigma_rho_t)
                                    prod_{t=2}^{N}   p_mode(rho_t | rho_t-1, s_t, m)

with x_t = [m, a_t, 1] by default.  The four models of the paper differ only in p_init and
p_mode; they are the presets of ``contacthmm.models.registry``, where every part class is
registered by role and kind, and any part can be replaced by another registered kind or a
template instance (``SwitchingModel(..., emission=...)``).  Parameters are fitted by EM over many
trajectories: the E-step is the engine's forward-backward pass, the M-step is each part's own.
"""

from __future__ import annotations

import copy

import numpy as np
from sklearn.base import BaseEstimator

from contacthmm.data.sample_rate import check_sample_rate, sample_rate
from contacthmm.data.trajectory import trajectory_list
from contacthmm.engine import dispatch, em_stats, messages
from contacthmm.errors import ModelError, NotFittedError
from contacthmm.model_files import SWITCHING_FORMAT, register_format
from contacthmm.limits import BYTES_PER_STEP_MODE, MAX_MODES, check_count, check_memory
from contacthmm.models.design import DEFAULT_EMISSION_INPUTS, Design
from contacthmm.models.model_file import READ_VERSIONS, VERSION
from contacthmm.fitting.driver import FitReport, check_em_params  # noqa: F401 (FitReport: fit_reports_' type)
from contacthmm.fitting.driver import fit_em, record_fit, resolve_fixed, starting_parts
from contacthmm.fitting.initialization import batch_subset, init_sequences, initial_labels
from contacthmm.models.registry import (PRESETS, ROLES, build_parts, check_model_hyper, check_model_name, part_hyper,
                                        spec_class)
from contacthmm.parts.covariance import covariance_model

#: The parts of a SwitchingModel, by the names ``fixed`` (and the constructor) use.
PART_NAMES = ROLES

#: Bytes per step and mode pair of STARHMM-STD, whose transition matrix changes every step:
#: about six float64 (T, K, K) arrays (logits, log matrices, their exponentials, the expected
#: transitions and Newton's scratch), measured at about 33.
BYTES_PER_STEP_MODE_PAIR = 6 * 8


def fit_memory(model: str, n_modes: int, n_steps: int, transitions: str | None = None) -> int:
    """Bytes a fit of ``model`` with ``n_modes`` modes on ``n_steps`` steps holds at most (an
    upper estimate: :data:`~contacthmm.limits.BYTES_PER_STEP_MODE` T K, plus :data:`BYTES_PER_STEP_MODE_PAIR` T K^2
    for softmax transitions, STARHMM-STD's, a matrix per step).  ``transitions``: the kind of
    the transition part, when it is not the preset's."""
    need = BYTES_PER_STEP_MODE * n_steps * n_modes
    if (transitions or PRESETS.get(model, {}).get("transitions")) == "softmax":
        need += BYTES_PER_STEP_MODE_PAIR * n_steps * n_modes * n_modes
    return int(need)


def check_fit_size(model: str, n_modes: int, n_steps: int, transitions: str | None = None) -> None:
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
    check_memory(fit_memory(model, n_modes, n_steps, transitions), f"{model} with {n_modes} modes on {n_steps} steps",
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
        self.layout = dispatch.lane_layout(starts[0], self.batch)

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

    The model is three parts (``contacthmm.models.registry``),

        p(s_1:N+1, a_1:N, rho_1:N | m) ∝ p_initial(rho_1 | phi_1, m)
                                        prod_{t=1}^{N}   p_emission(s_t+1 - s_t | rho_t, x_t)
                                        prod_{t=2}^{N}   p_transitions(rho_t | rho_t-1, phi_t, m),

    ``model`` names a preset of the three (the ARHMM paper's four models, Table I) and
    ``initial``, ``transitions``, ``emission`` replace any of them.

    Parameters
    ----------
    model : {"arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"}
        The preset: its initial and transition parts, and the emission ``"residual-gaussian"``
        N(s_t+1 - s_t | A_k x_t, Sigma_k) of all four:

        ===================  =====================  ==================  ================================
        model                initial                transitions         p(rho_t+1 = j | rho_t = i, ...)
        ===================  =====================  ==================  ================================
        ``arhmm-massindep``  ``categorical``        ``stationary``      T_ij
        ``arhmm-massdep``    ``mass-dependent``     ``mass-dependent``  [T_m]_ij, m a training mass
        ``starhmm-std``      ``softmax``            ``softmax``         softmax_j(theta_ij . phi_t+1)
        ``starhmm-ee``       ``shared-initiation``  ``entry-exit``      (1 - e_i) 1{i = j} + e_i init_j
        ===================  =====================  ==================  ================================

        with e_i = (1 + exp(theta_term_i . phi_t+1))^-1 the termination probability and
        init_j = softmax_j(theta_init_j . phi_t+1) the shared initiation (also p(rho_1)).
    n_modes : int
        Number of modes kappa.
    emission, transitions, initial : None, str or part instance
        None (default): the preset's part.  A registered kind (``registry.part_kinds(role)``,
        e.g. ``emission="residual-gaussian"``, ``transitions="softmax"``): that part, with the
        model-level hyper-parameters below that it takes.  A part instance (e.g.
        ``ResidualGaussianEmission(covariance_type="diag")``, no sizes needed): a template;
        ``fit`` builds a fresh part of its class with its own hyper-parameters and the sizes of
        the data (``build(n_modes, design, **hyper)``) and never changes the instance; a
        model-level hyper-parameter the instance also takes is then an error.  The class of an
        instance must be registered (``registry.register_part``), so that its files load.  A
        part that reads the transition features (``needs_features``) needs ``features``.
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
        Dirichlet pseudo-count c of the categorical parts (``categorical``, ``mass-dependent``,
        ``stationary``): pi_k ∝ sum_s gamma_s1(k) + c, T_ij ∝ sum_t xi_t(i, j) + c; passed as
        ``pseudo_count`` to the initial and transition parts that take it (default: the parts'
        default).
    transition_l2 : float, optional
        L2 penalty l2/2 ||theta||^2 of the logistic / softmax parameters (``softmax``,
        ``entry-exit``); passed as ``l2`` to the initial and transition parts that take it
        (default: the parts' default).
    ridge, covariance_floor_std : float, optional
        Emission regularisation of ``residual-gaussian``, passed to the emission part: the ridge
        lambda of A_k = S_yx (S_xx + lambda I)^-1 and the smallest residual standard deviation
        (see ``contacthmm.parts.emission_residual``).
    covariance_type : {"full", "diag", "spherical", "tied"}
        Structure of the residual covariances Sigma_k, with hmmlearn's meanings (one full
        matrix per mode, the paper's; a diagonal one; sigma_k^2 I; one full matrix shared by the
        modes), see ``contacthmm.parts.covariance``; passed to the emission part.

        A model-level hyper-parameter given (other than None, or ``"full"`` for
        ``covariance_type``) that no part of its roles takes is a ModelError when the model is
        fitted, never ignored.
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

    def __init__(self, model: str = "starhmm-ee", n_modes: int = 3, *, emission=None, transitions=None, initial=None,
                 features=None,
                 emission_inputs=DEFAULT_EMISSION_INPUTS, init: str = "spectral", n_init: int = 1,
                 max_iter: int = 100, tol: float = 1e-5, random_state=None, pseudo_count: float | None = None,
                 transition_l2: float | None = None, ridge: float | None = None,
                 covariance_floor_std: float | None = None, covariance_type: str = "full", verbose: bool = False,
                 progress: bool = False, warm_start: bool = False, fixed=()):
        self.model = model
        self.n_modes = n_modes
        self.emission = emission
        self.transitions = transitions
        self.initial = initial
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
    def _check_params(self, parts_given: bool = False) -> None:
        """Refuse what cannot be fitted, before any work.  ``parts_given`` (:meth:`from_parts`, a
        model file): the parts exist, so a model-level hyper-parameter that none of them takes
        is kept as given (a file written before such were refused still loads as it says) and
        refused only when the model is fitted afresh."""
        check_model_name(self.model)
        check_count(self.n_modes, "n_modes", MAX_MODES, error=ModelError)
        check_em_params(self)   # n_init, max_iter, tol, random_state, verbose, progress, warm_start
        covariance_model(self.covariance_type)
        classes = self._part_classes()
        hyper = self._model_hyper()
        if not parts_given:
            check_model_hyper(classes, hyper)
        specs = self._part_specs()
        for role in ROLES:  # a hyper-parameter given both on the model and on a part instance
            part_hyper(role, specs[role], classes[role], hyper)
        needs = [f"{role} {cls.kind!r}" for role, cls in classes.items() if getattr(cls, "needs_features", False)]
        composed = any(spec is not None for spec in specs.values())
        if needs and not self.features:
            what = self.model if not composed else f"this model (its {', '.join(needs)} part)"
            raise ModelError(f"{what} switches modes on the observed state: give transition features, e.g. "
                             "--features 'box-hand,desired-hand,mass'")
        if not needs and self.features:
            if not composed:
                raise ModelError(f"{self.model} does not use transition features; drop --features or pick a STARHMM")
            raise ModelError("no part of this model uses transition features; drop --features or choose a part "
                             "that does (initial or transitions 'softmax', 'entry-exit')")
        self._fixed_set()

    def _fixed_set(self) -> frozenset:
        return resolve_fixed(self.fixed, PART_NAMES)

    def _part_specs(self) -> dict:
        """role -> what the constructor was given for it (None, a kind, a template instance)."""
        return {"initial": self.initial, "transitions": self.transitions, "emission": self.emission}

    def _part_classes(self) -> dict:
        """role -> the class of the part this model builds for it."""
        return {role: spec_class(role, spec, self.model) for role, spec in self._part_specs().items()}

    def _model_hyper(self) -> dict:
        """The model-level hyper-parameters that go to the parts (``registry.MODEL_HYPER``)."""
        return {"pseudo_count": self.pseudo_count, "transition_l2": self.transition_l2, "ridge": self.ridge,
                "covariance_floor_std": self.covariance_floor_std, "covariance_type": self.covariance_type}

    def _new_parts(self, design: Design):
        """Fresh (initial, transitions, emission) sized for ``design``: each part's class ``build``
        (``contacthmm.models.registry``); a part instance given to the constructor is a template
        and is never changed."""
        return build_parts(self._part_specs(), self.model, self.n_modes, design, self._model_hyper())

    # -- the E-step ---------------------------------------------------------------------
    @staticmethod
    def _e_step(parts, batch, want_posterior: bool = True, statistics_only: bool = False,
                layout: em_stats.LaneLayout | None = None):
        """The posterior (or, ``want_posterior=False``, the per-sequence log-likelihoods).

        ``statistics_only``: for EM, the fused kernels' sufficient statistics where the parts'
        rows allow it (``engine.dispatch.e_step``: ``em_stats.EMStatistics`` for dense
        transitions with one matrix per sequence, with ``layout`` several sequences at once in
        the SIMD lanes; ``em_stats.EEStatistics`` for entry-exit transitions, valid until the next
        such E-step on the same batch), else the posterior.
        """
        want = "statistics" if statistics_only else "posterior" if want_posterior else "log_likelihood"
        return dispatch.e_step(parts, batch, want, layout=layout)

    @classmethod
    def _fitted_log_likelihood(cls, parts, batch, layout) -> float:
        """log p(data) at the fitted parts: where EM ran the dense fused statistics kernel, one
        more pass of it (its log-likelihoods), so that a first fit compiles no scoring kernel;
        else the scoring path (STARHMM-EE's is its fused kernel's forward pass)."""
        if dispatch.fused_kind(parts, batch) == "dense":
            stats = cls._e_step(parts, batch, statistics_only=True, layout=layout)
        else:
            stats = None
        if isinstance(stats, em_stats.EMStatistics):
            return stats.total_log_likelihood
        return float(np.sum(cls._e_step(parts, batch, want_posterior=False)))

    @staticmethod
    def _log_prior(parts) -> float:
        return float(sum(p.log_prior() for p in parts))

    # -- fitting ------------------------------------------------------------------------
    def _starting_parts(self, design: Design, fixed: frozenset):
        """(design, parts EM starts from): the driver's one ``fixed`` / ``warm_start`` rule
        (:func:`~contacthmm.fitting.driver.starting_parts`) on this model, for a fit on data of
        ``design``; the parts kept are the model's own (copied by the EM problem), and then the
        data must have the layout they were fitted on."""
        fitted = hasattr(self, "emission_")
        kept = starting_parts(PART_NAMES, set(PART_NAMES) if fitted else set(), fixed, self.warm_start,
                              set(PART_NAMES) if getattr(self, "_parts_given", False) else set(),
                              "given to from_parts (or read from a model file)", label=lambda n: f"the {n} part")
        if not kept:
            return design, {}
        if design.to_dict() != self.design_.to_dict() or self.n_modes != self.emission_.n_modes \
                or self.model != getattr(self, "_fitted_model", self.model):
            raise ModelError("starting from the fitted parts (warm_start=True, or fixed parts) needs the model, "
                             "n_modes, features, emission_inputs and data layout the model was fitted with; set "
                             "warm_start=False and fixed=() to fit afresh")
        return self.design_, {n: p for n, p in zip(PART_NAMES, self.parts_) if n in kept}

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
        design, start = self._starting_parts(design, fixed)
        check_fit_size(self.model, self.n_modes, sum(t.n_steps for t in trajs),
                       self._part_classes()["transitions"].kind)
        batch = design.batch(trajs)
        problem = _SwitchingEM(self, design, batch, start)
        result = fit_em(problem, self, fixed, n_runs=1 if len(start) == len(PART_NAMES) else None)
        parts = result.parts
        self.design_ = design
        self.initial_, self.transitions_, self.emission_ = parts
        record_fit(self, result)
        self.log_likelihood_ = self._fitted_log_likelihood(parts, batch, problem.layout)
        self._fitted_model = self.model
        self._parts_given = False
        self._set_input_names(design)
        self.sample_rate_ = sample_rate(trajs)
        return self

    @classmethod
    def from_parts(cls, model: str, design: Design, initial, transitions, emission, /, **hyper) -> "SwitchingModel":
        """A fitted model from given parts (known parameters, or parts read from a file).

        A part whose kind is not the preset ``model``'s is recorded as that kind (the
        constructor's ``initial``, ``transitions``, ``emission``) unless ``hyper`` says what it is.
        """
        preset = PRESETS.get(model, {})
        for role, part in zip(ROLES, (initial, transitions, emission)):
            if role not in hyper and role in preset and part.kind != preset[role]:
                hyper[role] = part.kind
        self = cls(model=model, n_modes=emission.n_modes,
                   features=None if design.features is None else list(design.feature_names),
                   emission_inputs=design.emission_inputs, **hyper)
        self._check_params(parts_given=True)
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

        return model_from_dict(d, source, cls)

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
            "emission: " + (self.emission_.formula(d.regressor_names) if hasattr(self.emission_, "formula")
                            else f"the {self.emission_.kind!r} part"),
        ]
        own = [role for role, part in zip(ROLES, self.parts_) if part.kind != PRESETS[self.model][role]]
        lines.insert(1, "parts: " + ", ".join(f"{role} {part.kind!r}" for role, part in zip(ROLES, self.parts_))
                     + (f" (the preset's {', '.join(own)} replaced)" if own else ""))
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

    def known_masses(self) -> np.ndarray | None:
        """The masses the model can explain, when a part knows only its training mass settings
        (ARHMM-MassDep's mass-dependent parts: ``mass_settings_``), else None (any mass >= 0).

        Mass estimation over such a model picks among these settings; a continuous search is
        refused."""
        self._check_fitted()
        settings = [p.mass_settings_ for p in self.parts_ if getattr(p, "mass_settings_", None) is not None]
        return None if not settings else np.asarray(settings[0], dtype=float)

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
