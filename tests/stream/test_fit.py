"""Streamed EM equals the in-memory fit (same data, same seed) for 1, 3 and 7 chunks."""

import warnings

import numpy as np
import pytest

from contacthmm.errors import NotFittedError
from contacthmm.fitting import initialization
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream.fit import fit_stream, log_likelihood_stream, score_stream
from tests.stream._data import CHUNK_COUNTS, pushes, split

RTOL = 1e-8


@pytest.fixture(scope="module")
def data():
    return pushes()


def params(m):
    """Every learnt array of the three parts, by name."""
    out = {}
    for name, part in zip(("initial", "transitions", "emission"), m.parts_):
        for key, value in vars(part).items():
            if key.endswith("_"):
                out[f"{name}.{key}"] = np.asarray(value, dtype=float)
    return out


def assert_same_fit(got, want, data):
    """Every parameter array within RTOL of the in-memory one, relative to its size, and the
    objective's history and the log-likelihood within RTOL.

    The regression matrices A_k are judged by what they are, the predicted state changes A_k x_t
    on the data's regressors: the mass column of x_t = [m, a_t, 1] is nearly collinear with the
    constant within a mode, so a coefficient of A_k alone carries the Gram solve's condition
    number (~1e8 here) times the rounding of the sums, while A_k x_t is determined to rounding.
    """
    pg, pw = params(got), params(want)
    assert pg.keys() == pw.keys()
    X = want.design_.batch(data).regressors
    for key in pw:
        a, b = pg[key], pw[key]
        if key == "emission.A_":
            a, b = np.einsum("kyr,tr->kty", a, X), np.einsum("kyr,tr->kty", b, X)
        finite = np.isfinite(b)
        np.testing.assert_array_equal(np.isfinite(a), finite, err_msg=key)
        a, b = a[finite], b[finite]
        assert np.linalg.norm(a - b) <= RTOL * max(np.linalg.norm(b), 1e-300), key
    assert got.log_likelihood_ == pytest.approx(want.log_likelihood_, rel=RTOL)
    np.testing.assert_allclose(got.history_, want.history_, rtol=RTOL)
    assert (got.n_iter_, got.converged_) == (want.n_iter_, want.converged_)
    assert len(got.fit_reports_) == len(want.fit_reports_)


def fit_both(data, n_chunks, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = SwitchingModel(**kw).fit(data)
        got = fit_stream(SwitchingModel(**kw), split(data, n_chunks))
    return got, want


@pytest.mark.parametrize("n_chunks", CHUNK_COUNTS)
@pytest.mark.parametrize("model", ["arhmm-massindep", "arhmm-massdep", "starhmm-ee", "starhmm-std"])
def test_streamed_fit_equals_in_memory(data, model, n_chunks):
    features = "box-hand, desired-hand, mass" if model.startswith("starhmm") else None
    # tol small: EM runs several iterations (the differences of rounding must not grow over them)
    got, want = fit_both(data, n_chunks, model=model, n_modes=3, max_iter=15, tol=1e-10, random_state=4,
                         features=features)
    assert want.n_iter_ >= 3
    assert_same_fit(got, want, data)
    assert got.sample_rate_ == want.sample_rate_
    np.testing.assert_array_equal(got.feature_names_in_, want.feature_names_in_)


def test_every_restart_streams_as_in_memory(data):
    # restarts that reach one optimum (up to a relabelling of the modes) tie to rounding, so
    # which one is kept may differ: every restart's own run is what must agree
    got, want = fit_both(data, 3, model="arhmm-massdep", n_modes=3, n_init=3, max_iter=10, random_state=5)
    assert len(got.fit_reports_) == 3
    for g, w in zip(got.fit_reports_, want.fit_reports_):
        np.testing.assert_allclose(g.history, w.history, rtol=RTOL)
        assert (g.n_iter, g.converged) == (w.n_iter, w.converged)


def test_kmeans_initialisation_and_convergence_too(data):
    got, want = fit_both(data, 3, model="arhmm-massindep", n_modes=2, init="kmeans", max_iter=200, tol=1e-4,
                         random_state=1)
    assert want.converged_
    assert_same_fit(got, want, data)


def test_above_the_bound_both_initialise_from_the_same_subsample(data, monkeypatch):
    # a bound below the data set's steps: both fits draw the same seeded subsample of sequences
    lengths = np.array([t.n_steps for t in data])
    bound = int(lengths.sum()) // 2
    monkeypatch.setattr(initialization.init_sequences, "__defaults__", (bound,))
    assert len(initialization.init_sequences(lengths, np.random.default_rng(0))) < len(data)
    got, want = fit_both(data, 7, model="arhmm-massindep", n_modes=3, max_iter=5, random_state=2)
    assert_same_fit(got, want, data)
    monkeypatch.setattr(initialization.init_sequences, "__defaults__", (int(lengths.sum()),))
    _, whole = fit_both(data, 1, model="arhmm-massindep", n_modes=3, max_iter=5, random_state=2)
    assert whole.log_likelihood_ != want.log_likelihood_   # the subsample did change the start


def test_init_sequences_rule():
    rng = np.random.default_rng(0)
    lengths = np.array([5, 7, 3, 9, 4])
    assert initialization.init_sequences(lengths, rng, max_steps=28) is None
    state = rng.bit_generator.state
    assert initialization.init_sequences(lengths, rng, max_steps=28) is None
    assert rng.bit_generator.state == state          # at or below the bound nothing is drawn
    chosen = initialization.init_sequences(lengths, np.random.default_rng(3), max_steps=12)
    assert list(chosen) == sorted(chosen) and lengths[chosen].sum() <= 12
    again = initialization.init_sequences(lengths, np.random.default_rng(3), max_steps=12)
    np.testing.assert_array_equal(chosen, again)
    only = initialization.init_sequences(np.array([20, 30]), np.random.default_rng(0), max_steps=10)
    assert len(only) == 1                            # one sequence longer than the bound: that one alone


def test_fixed_and_warm_start_stream_too(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = SwitchingModel(model="arhmm-massindep", n_modes=3, max_iter=4, random_state=0).fit(data)
        want.set_params(fixed=("emission",), max_iter=4).fit(data)
        got = SwitchingModel(model="arhmm-massindep", n_modes=3, max_iter=4, random_state=0).fit(data)
        fit_stream(got.set_params(fixed=("emission",)), split(data, 3))
    assert_same_fit(got, want, data)




def test_log_likelihood_and_score_over_chunks(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = SwitchingModel(model="starhmm-ee", n_modes=2, max_iter=3, random_state=0,
                           features="box-hand, desired-hand").fit(data)
    want = m.log_likelihood(data)
    for n in CHUNK_COUNTS:
        np.testing.assert_allclose(log_likelihood_stream(m, split(data, n)), want, rtol=1e-12)
    assert score_stream(m, split(data, 3)) == pytest.approx(m.score(data), rel=1e-12)
    with pytest.raises(NotFittedError, match="not fitted"):
        score_stream(SwitchingModel(), split(data, 2))


def test_a_part_the_stream_does_not_know_is_refused(data):
    from contacthmm.errors import ModelError
    from contacthmm.parts.emission_residual import ResidualGaussianEmission
    from contacthmm.stream.fit import streamed_kinds

    class OwnEmission(ResidualGaussianEmission):   # a subclass may read other statistics
        pass

    from contacthmm.models.design import Design

    m = SwitchingModel(model="starhmm-std", n_modes=2)
    initial, transitions, _ = m._new_parts(Design.from_trajectories(data, features="box-hand"))
    assert streamed_kinds((initial, transitions, ResidualGaussianEmission(2, 2, 3))) == {
        "initial": "softmax", "transitions": "softmax", "emission": "sums"}
    with pytest.raises(ModelError, match="does not support the emission part OwnEmission"):
        streamed_kinds((initial, transitions, OwnEmission(2, 2, 3)))
