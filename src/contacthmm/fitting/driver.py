"""The one EM driver: every model's ``fit`` is a configuration of it.

``SwitchingModel`` (the ARHMM paper's four models) and ``GaussianHMM`` (the LfD paper's) fit
through :func:`fit_em`.  The driver owns everything EM does the same way for every model:

* the shared hyper-parameters and their checks (:func:`check_em_params`: ``n_init``,
  ``max_iter`` with 0 = initialise only, ``tol``, ``random_state`` incl. a numpy
  ``RandomState``, ``verbose``, ``progress``);
* the seeding rule: one generator from ``random_state``, one child seed per restart drawn from
  it (``rng.integers(2**63 - 1, size=n_runs)``), each restart initialised from its own
  ``numpy.random.default_rng(seed)``; so the same seed gives the same fit, and a restart does
  not depend on the others;
* ``fixed`` and ``warm_start`` (:func:`resolve_fixed`, :func:`starting_parts`): EM starts a part
  from the value the model holds when ``warm_start`` is set, or when the part is ``fixed`` (a
  part without a value is initialised from the data, and a fixed one is then held); with every
  part started from held values there is one run, not ``n_init``; a value the user gave that
  initialisation overwrites gets a :class:`~contacthmm.errors.ParameterResetWarning`;
* restarts, the best restart (highest final objective, the first on ties), the progress bar,
  the verbose lines, the BLAS single-thread context around the iterations, convergence and the
  :class:`~contacthmm.fitting.em.ConvergenceWarning` (``max_iter`` reached, objective decreased:
  :func:`~contacthmm.fitting.em.run_em`);
* the :class:`~contacthmm.errors.TooFewSamplesWarning` (free parameters of the parts not
  ``fixed`` against the numbers the data hold);
* the record: :class:`FitReport` per restart, ``history_``, ``converged_``, ``n_iter_``,
  ``fit_reports_`` (:func:`record_fit`).

A model supplies only an :class:`EMProblem`: its parts from the data (``initialize``), its E-step
(``e_step``: sufficient statistics or a posterior), the M-step of each part (``m_steps``), the
objective's prior term (``log_prior``) and constant (``log_likelihood_offset``), and its words.

The objective of an iteration is

    L(theta) = sum_sequences log p(data | theta) + offset + sum_parts log p(theta_part)

evaluated after each E-step; EM stops when |L_k - L_k-1| <= tol max(|L_k-1|, 1).

Streaming
---------
The driver never looks inside the statistics: it passes what ``e_step`` returns to the
objective (its ``total_log_likelihood``) and to the M-steps.  A streamed E-step slots in as
another ``e_step``: it maps the chunks of a source to their statistics (the fused kernels'
:class:`~contacthmm.engine.em_stats.EMStatistics`, sums over sequences) and returns their sum,
added per sequence in a global order so the result does not depend on the chunk size; the
M-steps, which solve from statistics, are unchanged.  ``initialize`` would draw its labels from
a seeded subsample of bounded size, and ``prepare`` (the in-memory lane layout) does nothing.
What does not stream is an M-step that needs per-step posteriors (``GaussianHMM``'s covariance
step about fixed means reads ``gamma``): such a configuration must keep the data in memory.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from contacthmm.errors import ModelError, ParameterResetWarning, TooFewSamplesWarning
from contacthmm.fitting.em import EMRun, best_restart, fixed_names, run_em
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_RESTARTS, check_count
from contacthmm.random_state import check_random_state, validate_random_state

#: Child seeds of the restarts are drawn below this bound (numpy's int64 range).
SEED_BOUND = 2**63 - 1

#: The hyper-parameters every model fitted by the driver has, with these meanings.
EM_HYPERPARAMETERS = ("n_init", "max_iter", "tol", "random_state", "verbose", "progress", "warm_start", "fixed")


@dataclass
class FitReport:
    """What one EM run (one restart) did.

    Attributes
    ----------
    history : list of float
        The objective after every E-step (``history[-1]`` belongs to the final parameters
        when the run converged).
    converged : bool
    n_iter : int
        M-steps done.
    seconds : float
        Wall time of the run, its initialisation included.
    restart : int
        Index of the restart (0-based).
    seconds_em : float
        Wall time of the EM iterations alone (E-steps and M-steps).
    seconds_m_steps : dict of str to float
        Wall time of each M-step, by the label the model gives it (its part's name).
    """

    history: list
    converged: bool
    n_iter: int
    seconds: float
    restart: int
    seconds_em: float = 0.0
    seconds_m_steps: dict = field(default_factory=dict)

    @property
    def seconds_transition_m_step(self) -> float:
        """Wall time of the transition part's M-steps (0 when it was fixed or has none)."""
        return float(self.seconds_m_steps.get("transitions", 0.0))


@dataclass
class FitResult:
    """The kept restart's parts and report, and every restart's report."""

    parts: Any
    report: FitReport
    reports: list


class EMProblem(Protocol):
    """What a model supplies to :func:`fit_em`, for one fit on one data set.

    ``parts`` is whatever the model is made of (a tuple of part objects); the driver only
    passes it back to the model's functions.
    """

    #: the names of the model's parts, as ``fixed`` names them (in the model's docs)
    part_names: tuple
    #: what the verbose lines call the objective ("objective", "log-likelihood")
    objective_name: str
    #: the ModelError message when the objective is not finite
    non_finite: str
    #: constant added to the log-likelihood in the objective (a change of units), usually 0
    log_likelihood_offset: float

    def initialize(self, rng: np.random.Generator) -> Any:
        """The parts of one restart: from the data (drawing only from ``rng``), or from the
        values the model holds for the parts it keeps."""

    def prepare(self, starts: list) -> None:
        """What EM needs besides the parts, made once for every restart after they are all
        initialised (``starts``: every restart's parts), e.g. a lane layout of the data."""

    def e_step(self, parts) -> Any:
        """Statistics (or a posterior) with ``total_log_likelihood``, what the M-steps read."""

    def m_steps(self, free: frozenset) -> Sequence[tuple[str, Callable]]:
        """``(label, step)`` pairs, in order, updating the parts in ``free`` and no other:
        ``step(parts, statistics)`` in place.  One per free part, or one for parts whose
        M-step is joint."""

    def log_prior(self, parts) -> float:
        """The objective's prior term: the sum of the parts' log priors."""

    def n_free_parameters(self, parts, free: frozenset) -> int:
        """Free parameters of the parts in ``free``."""

    def data_numbers(self) -> tuple[int, str]:
        """(how many numbers the data hold for the model to explain, what they are in words)."""

    too_few_hint: str


def check_em_params(estimator) -> None:
    """Check the shared EM hyper-parameters of ``estimator`` (see :data:`EM_HYPERPARAMETERS`).

    Raises
    ------
    ModelError
        ``n_init`` not in 1..MAX_RESTARTS, ``max_iter`` not in 0..MAX_EM_ITERATIONS, ``tol``
        negative or NaN, ``verbose`` / ``progress`` / ``warm_start`` not booleans (``verbose``
        may be a count, scikit-learn's convention).
    ValueError
        From :func:`~contacthmm.random_state.validate_random_state` for a bad ``random_state``.
    """
    check_count(estimator.n_init, "n_init", MAX_RESTARTS, error=ModelError)
    check_count(estimator.max_iter, "max_iter (0: initialise only)", MAX_EM_ITERATIONS, low=0, error=ModelError)
    try:
        tol_ok = bool(estimator.tol >= 0)   # False for NaN
    except (TypeError, ValueError):
        tol_ok = False
    if not tol_ok:
        raise ModelError(f"tol must be >= 0, got {estimator.tol!r}")
    for name in ("verbose", "progress", "warm_start"):
        value = getattr(estimator, name, False)
        ok = isinstance(value, (bool, np.bool_)) or (
            name == "verbose" and isinstance(value, (int, np.integer)) and value >= 0)
        if not ok:
            raise ModelError(f"{name} must be True or False, got {value!r}")
    validate_random_state(estimator.random_state)


def resolve_fixed(fixed, names: tuple, aliases: dict | None = None, what: str = "part") -> frozenset:
    """The part names ``fixed`` holds, checked, with ``aliases`` (a name for a group of
    parts, e.g. ``"emission"`` for a Gaussian's means and covariances) expanded.

    Raises
    ------
    ModelError
        ``fixed`` is not a name or a sequence of names, or names something unknown.
    """
    aliases = aliases or {}
    given = fixed_names(fixed, tuple(names) + tuple(a for a in aliases if a not in names), what)
    out = set()
    for n in given:
        out.update(aliases.get(n, (n,)))
    return frozenset(out)


def starting_parts(names: tuple, held: set, fixed: frozenset, warm_start: bool, user_given: set,
                   given_where: str, label: Callable[[str], str] = str, stacklevel: int = 3) -> frozenset:
    """The parts EM starts from the values the model holds (all with ``warm_start``, the
    ``fixed`` ones otherwise; only those with a value in ``held``).

    Warns :class:`~contacthmm.errors.ParameterResetWarning` for the parts in ``user_given``
    (values the user gave: set, from a constructor of known parameters, from a file) that
    are not kept and so are initialised from the data; ``given_where`` says where they came
    from, ``label`` names a part in the message.
    """
    keep = set(names) if warm_start else set(fixed)
    kept = frozenset(n for n in names if n in keep and n in held)
    reset = [n for n in names if n in user_given and n not in kept]
    if reset:
        warnings.warn(ParameterResetWarning(
            f"fit initialises {', '.join(label(n) for n in reset)} from the data, overwriting the values "
            f"{given_where}; pass warm_start=True to start from them, or fixed=(...) to keep them"),
            stacklevel=stacklevel)
    return kept


def objective(problem: EMProblem, parts, statistics) -> float:
    """The EM objective of ``parts`` from their E-step ``statistics`` (the module's L(theta))."""
    return (statistics.total_log_likelihood + problem.log_likelihood_offset) + float(problem.log_prior(parts))


def em_iteration(problem: EMProblem, parts, free: frozenset) -> float:
    """One EM iteration in place (E-step, the M-steps of the ``free`` parts); the objective
    before the update."""
    statistics = problem.e_step(parts)
    value = objective(problem, parts, statistics)
    for _, step in problem.m_steps(free):
        step(parts, statistics)
    return value


def fit_em(problem: EMProblem, estimator, fixed: frozenset, n_runs: int | None = None,
           stacklevel: int = 3) -> FitResult:
    """Fit by EM with restarts: the driver's rules (module docstring) on ``problem``.

    Parameters
    ----------
    problem : EMProblem
    estimator
        The model, for its hyper-parameters ``n_init``, ``max_iter``, ``tol``,
        ``random_state``, ``verbose``, ``progress`` (checked by :func:`check_em_params`).
    fixed : frozenset of str
        Parts EM holds (:func:`resolve_fixed`).
    n_runs : int, optional
        1 when every part starts from held values (restarts would all be equal); default
        ``estimator.n_init``.
    stacklevel : int
        Of the warnings, as :func:`warnings.warn` counts it from ``fit_em`` (the default 3:
        the code that called the model's ``fit``, which called ``fit_em``).

    Returns
    -------
    FitResult
    """
    rng = check_random_state(estimator.random_state)
    seeds = rng.integers(SEED_BOUND, size=int(estimator.n_init) if n_runs is None else int(n_runs))
    # every restart's initialisation first, each from its own generator (so the order does not
    # change them): the model may then reshape its data for EM once (prepare) for all restarts
    starts = []
    for seed in seeds:
        t0 = time.perf_counter()
        parts = problem.initialize(np.random.default_rng(seed))
        starts.append((parts, time.perf_counter() - t0))
    problem.prepare([parts for parts, _ in starts])
    free = frozenset(problem.part_names) - frozenset(fixed)
    # counted from initialised parts: some sizes (a switching model's mass settings) are known only then
    n_free = problem.n_free_parameters(starts[0][0], free)
    n_numbers, numbers = problem.data_numbers()
    if n_numbers < n_free:
        warnings.warn(TooFewSamplesWarning(
            f"{n_free} free parameters from only {n_numbers} numbers ({numbers}): the fit is degenerate; "
            f"{problem.too_few_hint}"), stacklevel=stacklevel)
    steps = list(problem.m_steps(free))
    runs = []
    for restart, (parts, t_init) in enumerate(starts):   # a loop, not a comprehension: one frame for stacklevel
        runs.append((parts, _run(problem, estimator, parts, steps, restart, len(starts), t_init, stacklevel + 2)))
    parts, report = best_restart(runs)
    return FitResult(parts, report, [r for _, r in runs])


def record_fit(estimator, result: FitResult) -> None:
    """Set the fit attributes every model has: ``history_``, ``converged_``, ``n_iter_`` (of the
    kept restart) and ``fit_reports_`` (one :class:`FitReport` per restart)."""
    estimator.history_ = list(result.report.history)
    estimator.converged_ = result.report.converged
    estimator.n_iter_ = result.report.n_iter
    estimator.fit_reports_ = list(result.reports)


def _run(problem: EMProblem, estimator, parts, steps, restart: int, n_restarts: int, t_init: float,
         stacklevel: int) -> FitReport:
    """One restart's EM from its initialised ``parts``; its seconds include ``t_init``."""
    from contacthmm.engine.threads import single_thread_blas

    t_start = time.perf_counter() - t_init
    seconds = {label: 0.0 for label, _ in steps}
    max_iter = int(estimator.max_iter)
    bar = None
    if estimator.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iter, desc=f"EM restart {restart + 1}/{n_restarts}", unit="iter", leave=False)

    def report(it, value):
        if bar is not None:
            bar.update(1)
            bar.set_postfix(objective=f"{value:.1f}")
        if estimator.verbose:
            print(f"  restart {restart} iter {it:3d}  {problem.objective_name} {value:.6f}")

    def m_step(statistics):
        for label, step in steps:
            t0 = time.perf_counter()
            step(parts, statistics)
            seconds[label] += time.perf_counter() - t0

    t_em = time.perf_counter()
    try:
        # BLAS on one thread inside EM: its products are small, and next to numba's threads a
        # multi-threaded BLAS only oversubscribes the cores
        with single_thread_blas():
            if max_iter == 0:  # initialise only: the objective of the initial parameters
                run = EMRun([objective(problem, parts, problem.e_step(parts))], False, 0)
            else:
                run = run_em(lambda: problem.e_step(parts), lambda s: objective(problem, parts, s), m_step,
                             max_iter=max_iter, tol=estimator.tol, on_iteration=report, non_finite=problem.non_finite,
                             stacklevel=stacklevel)
    finally:
        if bar is not None:
            bar.close()
    t_end = time.perf_counter()
    return FitReport(run.history, run.converged, run.n_iter, t_end - t_start, restart, seconds_em=t_end - t_em,
                     seconds_m_steps=seconds)
