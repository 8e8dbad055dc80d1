"""The Student-t residual emission streamed: the scale-weighted Gram sums of the E-step and the
ECME step for nu (a pass over the chunks per evaluation of its equation) give the in-memory fit,
for all four models, nu shared by the modes, nu per mode and nu fixed."""

import warnings

import numpy as np
import pytest

from contacthmm.models.switching import SwitchingModel
from contacthmm.parts.emission_student_t import StudentTResidualEmission, choose_dof, fit_dof
from contacthmm.stream.fit import fit_stream
from tests.stream._data import pushes, split
from tests.stream.test_fit import assert_same_fit

FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def data():
    data = pushes(n=8)
    for t in data[::3]:      # sensor spikes: what the Student-t is for (nu then leaves its start)
        t.states[10, 1] += 0.03
    return data


def fit_both(data, n_chunks, model, emission):
    kw = dict(model=model, n_modes=2, max_iter=5, tol=1e-10, random_state=1, emission=emission,
              features=FEATURES if model.startswith("starhmm") else None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = SwitchingModel(**kw).fit(data)
        got = fit_stream(SwitchingModel(**kw), split(data, n_chunks))
    return got, want


@pytest.mark.parametrize("model", ["arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee"])
def test_student_t_streams_as_in_memory(data, model):
    got, want = fit_both(data, 3, model, StudentTResidualEmission())
    assert want.n_iter_ == 5
    assert not np.allclose(want.emission_.dof_, want.emission_.dof)    # nu was fitted, not left at its start
    assert_same_fit(got, want, data)


@pytest.mark.parametrize("model, n_chunks", [("arhmm-massindep", 7), ("starhmm-ee", 3)])
def test_nu_per_mode_streams_as_in_memory(data, model, n_chunks):
    got, want = fit_both(data, n_chunks, model, StudentTResidualEmission(tied_dof=False))
    assert want.emission_.dof_[0] != want.emission_.dof_[1]
    assert_same_fit(got, want, data)


@pytest.mark.parametrize("model", ["arhmm-massdep", "starhmm-std"])
def test_fixed_nu_streams_as_in_memory(data, model):
    got, want = fit_both(data, 3, model, StudentTResidualEmission(fit_dof=False, dof=4.0))
    np.testing.assert_array_equal(got.emission_.dof_, [4.0, 4.0])
    assert_same_fit(got, want, data)


def test_the_nu_rule_on_sums_is_the_rule_on_the_data():
    # choose_dof sees the data only through its sums: a brute-force maximiser of the objective on
    # a grid finds the same nu (to the grid's spacing) for heavy, light and Gaussian tails
    from scipy.special import gammaln

    rng = np.random.default_rng(0)
    D = 2
    for nu_true in (2.0, 8.0, None):
        n = 2000
        u = rng.gamma(nu_true / 2, 2 / nu_true, n) if nu_true else np.ones(n)
        y = rng.standard_normal((n, D)) / np.sqrt(u)[:, None]
        d2, g = np.sum(y * y, axis=1), rng.uniform(0.2, 1.0, n)
        got = fit_dof(g, d2, D, 10.0)
        v = np.exp(np.linspace(0, np.log(1e6), 2001))[:, None]
        obj = np.sum(g * (gammaln((v + D) / 2) - gammaln(v / 2) - D / 2 * np.log(v) - (v + D) / 2 * np.log1p(d2 / v)),
                     axis=1)
        grid = v[:, 0]
        best = grid[int(np.argmax(obj))]
        assert abs(np.log(got) - np.log(best)) <= 2 * np.log(grid[1] / grid[0]) or (nu_true is None and got > 100)
    # no weight: the current nu stays, and the sums are never asked for
    assert choose_dof(lambda nus: pytest.fail("asked"), 0.0, D, 7.0) == 7.0


def test_the_nu_search_asks_for_few_passes_and_finds_the_root():
    # every call of sums is a pass over the chunks of a streamed fit: the grid's first call
    # brackets the root, so brentq starts on an interval 1.5x wide, not on six decades
    from scipy.special import digamma

    from contacthmm.parts.emission_student_t import dof_sums

    rng = np.random.default_rng(1)
    for nu_true, D in ((1.5, 1), (4.0, 2), (20.0, 3)):
        n = 3000
        y = rng.standard_t(nu_true, size=(n, D))
        d2, g = np.sum(y * y, axis=1), rng.uniform(0.2, 1.0, n)
        calls = []

        def sums(nus):
            calls.append(len(nus))
            return dof_sums(g, d2, np.asarray(nus, dtype=float), float(D))

        nu = choose_dof(sums, float(g.sum()), D, 10.0)
        assert len(calls) <= 12 and calls[0] == 35 and all(c == 1 for c in calls[1:])
        # an interior root of the ECME equation, to brentq's tolerance
        # the equation's sum written out in numpy
        score_sum = np.sum(g * ((d2 - D) / (nu + d2) - np.log1p(d2 / nu)))
        score = digamma((nu + D) / 2) - digamma(nu / 2) + score_sum / g.sum()
        assert 1.0 < nu < 1e6 and abs(score) < 1e-8


def test_the_modes_searches_share_their_passes():
    from contacthmm.stream.fit import side_by_side

    def search(n_asks, offset):
        def run(sums):
            return [float(sums([offset + j])[0]) for j in range(n_asks)]
        return run

    rounds = []

    def evaluate(requests):
        rounds.append(dict(requests))
        return {i: np.array(nus) * 10 for i, nus in requests.items()}

    got = side_by_side([search(3, 0), search(5, 100), search(1, 200)], evaluate)
    assert got == [[0, 10, 20], [1000, 1010, 1020, 1030, 1040], [2000]]
    assert len(rounds) == 5                       # the longest search's asks, not their sum (9)
    assert rounds[0] == {0: [0], 1: [100], 2: [200]} and rounds[4] == {1: [104]}

    def failing(requests):
        if len(rounds) == 7:
            raise RuntimeError("a chunk failed")
        rounds.append(requests)
        return {i: np.array(nus) for i, nus in requests.items()}

    with pytest.raises(RuntimeError, match="a chunk failed"):
        side_by_side([search(3, 0), search(5, 0)], failing)
    import threading
    assert not [t for t in threading.enumerate() if t.name.startswith("contacthmm-search-")]   # none left waiting
