"""The one EM driver (contacthmm.fitting.driver): its contract on a model of two trivial parts,
and both real models on it with every number of their fits as before."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from contacthmm.errors import ModelError, ParameterResetWarning, TooFewSamplesWarning
from contacthmm.fitting.driver import (EM_HYPERPARAMETERS, SEED_BOUND, check_em_params, em_iteration, fit_em,
                                       record_fit, resolve_fixed, starting_parts)
from contacthmm.fitting.em import ConvergenceWarning
from contacthmm.lfd import GaussianHMM
from contacthmm.models.switching import SwitchingModel

FIXTURE = Path(__file__).parent / "fixtures" / "driver_baseline.json"


# -- a model of two trivial parts --------------------------------------------------------------------
class Stats:
    def __init__(self, total_log_likelihood):
        self.total_log_likelihood = total_log_likelihood


class TwoParts:
    """Parts a, b (floats in a list); log-likelihood -(a - 1)^2 - (b - 2)^2 (plus ``prior`` * a);
    each M-step halves its part's distance to its optimum, as an EM step would approach it.

    Initialisation draws a, b ~ N(0, 3^2) from the restart's generator (or takes ``held``)."""

    part_names = ("a", "b")
    objective_name = "objective"
    non_finite = "the two parts went non-finite"
    log_likelihood_offset = 0.5
    too_few_hint = "give more numbers"

    def __init__(self, held=None, n_numbers=10, bad_step=False, prior=0.0):
        self.held = held or {}
        self.n_numbers = n_numbers
        self.bad_step = bad_step
        self.prior = prior
        self.initialized, self.prepared, self.e_steps = [], [], 0

    def initialize(self, rng):
        parts = [float(x) for x in 3.0 * rng.standard_normal(2)] if len(self.held) < 2 else [0.0, 0.0]
        for i, name in enumerate(self.part_names):
            if name in self.held:
                parts[i] = self.held[name]
        self.initialized.append(list(parts))
        return parts

    def prepare(self, starts):
        self.prepared.append([list(p) for p in starts])

    def e_step(self, parts):
        self.e_steps += 1
        return Stats(-(parts[0] - 1.0) ** 2 - (parts[1] - 2.0) ** 2)

    def m_steps(self, free):
        def step(i, target):
            def run(parts, stats):
                parts[i] = parts[i] + (3.0 if self.bad_step else 0.5) * (target - parts[i])
            return run
        return [(n, step(i, t)) for i, (n, t) in enumerate(zip(self.part_names, (1.0, 2.0))) if n in free]

    def log_prior(self, parts):
        return self.prior * parts[0]

    def n_free_parameters(self, parts, free):
        return len(free)

    def data_numbers(self):
        return self.n_numbers, f"{self.n_numbers} numbers in words"


class Settings:
    def __init__(self, **kw):
        self.n_init, self.max_iter, self.tol, self.random_state = 1, 100, 1e-12, 0
        self.verbose = self.progress = self.warm_start = False
        self.fixed = ()
        self.__dict__.update(kw)


def _objective(a, b, prior=0.0):
    return -(a - 1.0) ** 2 - (b - 2.0) ** 2 + 0.5 + prior * a


def _starts(seed, n):
    """The initial parts of the restarts by the seeding rule the driver documents."""
    seeds = np.random.default_rng(seed).integers(SEED_BOUND, size=n)
    return [3.0 * np.random.default_rng(s).standard_normal(2) for s in seeds]


def _fit(problem, fixed=frozenset(), n_runs=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fit_em(problem, Settings(**kw), frozenset(fixed), n_runs=n_runs)


def test_one_run_is_the_closed_form_em_iteration():
    problem = TwoParts()
    result = _fit(problem, max_iter=3, tol=0.0)
    (a0, b0), = _starts(0, 1)
    # history: the objective after each E-step, before its M-step; M-steps halve the distances
    expect = [_objective(1 + (a0 - 1) / 2 ** k, 2 + (b0 - 2) / 2 ** k) for k in range(3)]
    np.testing.assert_allclose(result.report.history, expect, rtol=1e-13)
    np.testing.assert_allclose(result.parts, [1 + (a0 - 1) / 8, 2 + (b0 - 2) / 8], rtol=1e-13)
    assert result.report.n_iter == 3 and not result.report.converged and problem.e_steps == 3
    assert set(result.report.seconds_m_steps) == {"a", "b"} and result.report.seconds >= result.report.seconds_em
    assert result.report.seconds_transition_m_step == 0.0   # no part named "transitions"


@pytest.mark.parametrize("n_init", [1, 3])
def test_same_seed_same_result_and_the_best_restart_kept(n_init):
    runs = [_fit(TwoParts(prior=0.3), n_init=n_init, random_state=11, max_iter=2, tol=0.0) for _ in range(2)]
    assert runs[0].parts == runs[1].parts and runs[0].report.history == runs[1].report.history
    starts = _starts(11, n_init)
    np.testing.assert_allclose([r.history[0] for r in runs[0].reports],
                               [_objective(a, b, 0.3) for a, b in starts], rtol=1e-13)
    # the last objective recorded is after one M-step (the second run's M-step is not scored)
    finals = [_objective(1 + (a - 1) / 2, 2 + (b - 2) / 2, 0.3) for a, b in starts]
    assert runs[0].report.restart == int(np.argmax(finals)) and len(runs[0].reports) == n_init
    np.testing.assert_allclose(runs[0].report.history[-1], max(finals), rtol=1e-13)
    # a numpy RandomState (scikit-learn's convention) is accepted: the same state, the same fit
    other = _fit(TwoParts(), n_init=n_init, random_state=np.random.RandomState(11), max_iter=2)
    again = _fit(TwoParts(), n_init=n_init, random_state=np.random.RandomState(11), max_iter=2)
    assert other.parts == again.parts


def test_every_restart_is_initialised_before_em_and_prepared_once():
    problem = TwoParts()
    _fit(problem, n_init=3, max_iter=2)
    assert len(problem.initialized) == 3 and problem.prepared == [problem.initialized]


def test_max_iter_zero_initialises_and_scores_only():
    problem = TwoParts()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit_em(problem, Settings(max_iter=0), frozenset())
    (a0, b0), = _starts(0, 1)
    assert result.parts == [a0, b0] and result.report.n_iter == 0 and not result.report.converged
    assert result.report.history == [_objective(a0, b0)] and problem.e_steps == 1


def test_fixed_parts_are_held():
    result = _fit(TwoParts(), fixed={"b"}, max_iter=200)
    (a0, b0), = _starts(0, 1)
    assert result.parts[1] == b0 and result.parts[0] == pytest.approx(1.0, abs=1e-5)
    assert set(result.report.seconds_m_steps) == {"a"}


def test_warm_start_runs_once_from_the_held_parts():
    problem = TwoParts(held={"a": 5.0, "b": -1.0})
    result = _fit(problem, n_runs=1, n_init=4, max_iter=1, tol=0.0)
    assert problem.initialized == [[5.0, -1.0]] and len(result.reports) == 1
    assert result.report.history == [_objective(5.0, -1.0)] and result.parts == [3.0, 0.5]


def test_starting_parts_keeps_and_warns_by_the_one_rule():
    names = ("a", "b", "c")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert starting_parts(names, {"a", "b"}, frozenset(), True, set(), "x") == {"a", "b"}
        assert starting_parts(names, {"a", "b"}, frozenset({"b", "c"}), False, set(), "x") == {"b"}
        # values the model learnt itself are not "given": overwriting them does not warn
        assert starting_parts(names, {"a", "b", "c"}, frozenset(), False, set(), "x") == frozenset()
    with pytest.warns(ParameterResetWarning, match=r"initialises a_, c_ from the data, overwriting the values you "
                                                   r"set; pass warm_start=True"):
        kept = starting_parts(names, {"a", "b", "c"}, frozenset({"b"}), False, {"a", "b", "c"}, "you set",
                              label=lambda n: n + "_")
    assert kept == {"b"}


def test_warnings_convergence_decrease_too_few():
    with pytest.warns(ConvergenceWarning, match="max_iter=2"):
        fit_em(TwoParts(), Settings(max_iter=2, tol=0.0), frozenset())
    with pytest.warns(ConvergenceWarning, match="decreased at iteration 1"), warnings.catch_warnings():
        warnings.filterwarnings("ignore", "EM stopped at max_iter", ConvergenceWarning)
        fit_em(TwoParts(bad_step=True), Settings(max_iter=3, tol=0.0), frozenset())
    with pytest.warns(TooFewSamplesWarning, match=r"^2 free parameters from only 1 numbers \(1 numbers in words\): "
                                                  r"the fit is degenerate; give more numbers$"):
        _fit(TwoParts(n_numbers=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", TooFewSamplesWarning)
        _fit(TwoParts(n_numbers=1), fixed={"a"})   # one free parameter: enough


def test_a_non_finite_objective_is_a_model_error():
    problem = TwoParts()
    problem.log_likelihood_offset = float("nan")
    with pytest.raises(ModelError, match="the two parts went non-finite"):
        fit_em(problem, Settings(), frozenset())


def test_verbose_lines_and_the_progress_bar(capsys):
    _fit(TwoParts(), max_iter=2, tol=0.0, verbose=True, progress=True)
    out = capsys.readouterr()
    assert out.out.splitlines()[0].startswith("  restart 0 iter   0  objective ")
    assert len(out.out.splitlines()) == 2 and "EM restart 1/1" in out.err


def test_em_iteration_and_record_fit():
    problem = TwoParts()
    parts = [3.0, 0.0]
    assert em_iteration(problem, parts, frozenset({"a"})) == _objective(3.0, 0.0) and parts == [2.0, 0.0]
    result = _fit(TwoParts(), n_init=2, max_iter=3)
    model = type("M", (), {})()
    record_fit(model, result)
    assert model.history_ == result.report.history and model.n_iter_ == result.report.n_iter
    assert model.converged_ is result.report.converged and model.fit_reports_ == result.reports


@pytest.mark.parametrize("bad, match", [
    ({"n_init": 0}, "n_init"), ({"max_iter": -1}, "max_iter"), ({"tol": float("nan")}, "tol"),
    ({"tol": "small"}, "tol"), ({"verbose": "yes"}, "verbose"), ({"progress": None}, "progress"),
    ({"warm_start": "no"}, "warm_start"), ({"random_state": -3}, "random_state"),
])
def test_shared_hyper_parameters_are_checked(bad, match):
    with pytest.raises(ValueError, match=match):
        check_em_params(Settings(**bad))


def test_shared_hyper_parameters_accepted():
    for ok in ({}, {"random_state": np.random.RandomState(0)}, {"random_state": np.random.default_rng(0)},
               {"random_state": None}, {"verbose": 2}, {"max_iter": 0}, {"tol": 0}):
        check_em_params(Settings(**ok))


def test_fixed_names_with_aliases():
    names = ("startprob", "transmat", "means", "covariances")
    aliases = {"emission": ("means", "covariances"), "initial": ("startprob",)}
    assert resolve_fixed("emission", names, aliases) == {"means", "covariances"}
    assert resolve_fixed(("initial", "means"), names, aliases) == {"startprob", "means"}
    with pytest.raises(ModelError, match="unknown parameters"):
        resolve_fixed(("emision",), names, aliases, "parameter")
    with pytest.raises(ModelError, match="sequence of part names"):
        resolve_fixed(3, names, aliases)


# -- both models on the driver --------------------------------------------------------------------------
def _close(got, want, where):
    if isinstance(want, list):
        assert len(got) == len(want), where
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12, err_msg=where)
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-10), where
    else:
        assert got == want, where


def test_fits_equal_those_of_the_models_own_em_loops():
    """Every number of 20 fits (4 models, 4 covariance types, 1-3 restarts, fixed parts, warm
    starts, max_iter=0, a RandomState seed) equals what the code before the driver computed
    (``_baseline_fits.py``, the fixture)."""
    from tests.fitting._baseline_fits import values

    want = json.loads(FIXTURE.read_text())
    got = values()
    for family in ("switching", "gaussian"):
        assert set(got[family]) == set(want[family])
        for name, fields in want[family].items():
            assert set(got[family][name]) == set(fields)
            for key, value in fields.items():
                _close(got[family][name][key], value, f"{family} {name} {key}")


def _quiet(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fn()


def _demos():
    from tests.fitting._baseline_fits import demonstrations

    return demonstrations()


def test_gaussian_hmm_fixed_takes_the_part_names():
    seqs = _demos()
    by_parameter = _quiet(lambda: GaussianHMM(3, fixed=("means", "covariances", "startprob"), max_iter=4, tol=0.0,
                                              random_state=0).fit(seqs))
    by_part = _quiet(lambda: GaussianHMM(3, fixed=("emission", "initial"), max_iter=4, tol=0.0,
                                         random_state=0).fit(seqs))
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        np.testing.assert_array_equal(getattr(by_part, name), getattr(by_parameter, name))
    assert by_part.n_parameters() == 3 * 2   # transmat's K (K - 1) alone


def test_gaussian_hmm_reports_every_restart_and_shows_progress(capsys):
    m = _quiet(lambda: GaussianHMM(3, n_init=3, max_iter=3, random_state=0, progress=True).fit(_demos()))
    assert len(m.fit_reports_) == 3 and [r.restart for r in m.fit_reports_] == [0, 1, 2]
    assert m.restart_objectives_ == [r.history[-1] for r in m.fit_reports_]
    assert m.history_ == max((r.history for r in m.fit_reports_), key=lambda h: h[-1])
    assert "EM restart 3/3" in capsys.readouterr().err


def test_switching_fixed_part_starts_from_the_value_held():
    from tests.models._synthetic import dataset

    data = dataset((0.5, 1.5), 3, 1, 30)
    m = _quiet(lambda: SwitchingModel("arhmm-massindep", 3, init="kmeans", max_iter=3, random_state=0).fit(data))
    emission = m.emission_.A_.copy(), m.emission_.Sigma_.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ParameterResetWarning)   # learnt, not given: no reset warning
        _quiet(lambda: m.set_params(fixed=("emission",), random_state=1, max_iter=2).fit(data))
    np.testing.assert_array_equal(m.emission_.A_, emission[0])
    np.testing.assert_array_equal(m.emission_.Sigma_, emission[1])
    # from given parts: the fixed one is kept, the others are initialised and the warning names them
    given = SwitchingModel.from_parts("starhmm-ee", *_ee_parts(data), max_iter=2, fixed=("transitions",))
    theta = given.transitions_.theta_term_.copy()
    with pytest.warns(ParameterResetWarning, match="initialises the initial part, the emission part from"):
        _quiet(lambda: given.fit(data))
    np.testing.assert_array_equal(given.transitions_.theta_term_, theta)
    # STARHMM-EE's initial part reads its transition part: the tie holds in the kept parts
    assert given.initial_.transitions is given.transitions_


def _ee_parts(data):
    fitted = _quiet(lambda: SwitchingModel("starhmm-ee", 3, features="box-hand", init="kmeans", max_iter=2,
                                           random_state=0).fit(data))
    return (fitted.design_, *fitted.parts_)


def test_the_warnings_point_at_the_callers_fit():
    from tests.models._synthetic import simulate

    with pytest.warns(ConvergenceWarning) as record:
        GaussianHMM(3, max_iter=1, random_state=0).fit(_demos())
    assert {r.filename for r in record} == {__file__}
    with pytest.warns((TooFewSamplesWarning, ConvergenceWarning)) as record:
        SwitchingModel("arhmm-massindep", 3, init="kmeans", max_iter=1, random_state=0).fit(
            [simulate(0.5, np.random.default_rng(0), n_steps=6)])
    assert {r.category for r in record} == {TooFewSamplesWarning, ConvergenceWarning}
    assert {r.filename for r in record} == {__file__}


def test_both_models_take_the_shared_hyper_parameters():
    for model in (SwitchingModel(), GaussianHMM()):
        assert set(EM_HYPERPARAMETERS) <= set(model.get_params())
        with pytest.raises(ModelError, match="progress must be True or False"):
            model.set_params(progress="on")._check_params()
