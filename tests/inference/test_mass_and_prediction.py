"""Mass estimation (MAP, ties, continuous, online) and trajectory prediction."""


import numpy as np
import pytest

from tests.models._arhmm_truth import MASSES, massindep_model, sample_set, template

from contacthmm.errors import DataError, ModelError
from contacthmm.inference.mass import (
    OnlineMassEstimator, estimate_mass, estimate_mass_continuous, map_with_ties, mass_log_likelihoods, mass_rmse,
)
from contacthmm.inference.prediction import (
    Prediction, predict, prediction_rmse, rmse_by_horizon, sample_trajectory,
)


def test_tie_rule_averages_equal_posteriors():
    lp = np.log(np.array([[0.5, 0.5, 0.0 + 1e-300], [0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3]]))
    np.testing.assert_allclose(map_with_ties(lp, [1.0, 2.0, 4.0]), [1.5, 4.0, 7 / 3])


def test_mass_rmse_known_answer_ignores_unknown_truth():
    assert mass_rmse([1.0, 2.0, 5.0], [1.0, 4.0, np.nan]) == pytest.approx(np.sqrt(2.0))
    with pytest.raises(DataError):
        mass_rmse([1.0], [np.nan])


def test_model_without_mass_information_ties_every_candidate():
    """A model that never sees the mass gives equal posteriors: the estimate is the mean."""
    m = massindep_model()
    m.emission_.A_[:, :, 0] = 0.0  # remove the mass regressor's effect
    trajs = sample_set(m, 1, 20, seed=3)
    est = estimate_mass(m, trajs, MASSES)
    np.testing.assert_allclose(est.mass_map, MASSES.mean())
    np.testing.assert_allclose(np.exp(est.log_posterior), 1 / 3)


def test_map_posterior_is_normalised_and_matches_likelihoods():
    m = massindep_model()
    trajs = sample_set(m, 2, 30, seed=4)
    est = estimate_mass(m, trajs, MASSES)
    ll = mass_log_likelihoods(m, trajs, MASSES)
    np.testing.assert_allclose(np.exp(est.log_posterior).sum(1), 1.0)
    np.testing.assert_allclose(est.log_posterior - est.log_posterior[:, :1], ll - ll[:, :1])
    np.testing.assert_array_equal(est.mass_map, MASSES[np.argmax(ll, axis=1)])


def test_continuous_estimate_is_the_likelihood_maximum():
    m = massindep_model()
    trajs = sample_set(m, 1, 40, seed=5)
    est = estimate_mass_continuous(m, trajs, (0.2, 2.0))
    grid = np.linspace(0.2, 2.0, 721)
    ll = mass_log_likelihoods(m, trajs, grid)
    for s in range(len(trajs)):
        assert m.log_likelihood([trajs[s]], mass=est[s])[0] >= ll[s].max() - 1e-6
        assert abs(est[s] - grid[np.argmax(ll[s])]) < 0.01


def test_online_estimator_equals_offline_posterior():
    m = massindep_model()
    trajs = sample_set(m, 1, 25, seed=6)
    off = estimate_mass(m, trajs, MASSES)
    for s, t in enumerate(trajs):
        est = OnlineMassEstimator(m, MASSES)
        prior = est.reset(t.states[0], t.commands[0])
        np.testing.assert_allclose(prior, 1 / 3)
        for k in range(t.n_steps):
            post = est.step(t.states[k + 1], t.actions[k])
        np.testing.assert_allclose(np.log(post), off.log_posterior[s], atol=1e-8)
        assert est.estimate() == off.mass_map[s]


def test_online_estimator_needs_reset_and_checks_shapes():
    m = massindep_model()
    est = OnlineMassEstimator(m, MASSES)
    with pytest.raises(ModelError, match="reset"):
        est.step([0.0, 0.0], [0.01])
    est.reset([0.0, 0.05], [0.0])
    with pytest.raises(DataError):
        est.step([0.0], [0.01])


def test_prediction_samples_follow_the_model():
    """One mode with a known drift: the predicted mean and spread are the closed form."""
    m = massindep_model()
    m.initial_.log_pi_ = np.log([1.0, 1e-300, 1e-300])
    m.transitions_.log_T_ = np.log(np.array([[1.0, 1e-300, 1e-300], [0.5, 0.5, 1e-300], [0.5, 1e-300, 0.5]]))
    tpl = template(30, 1.0)
    p = sample_trajectory(m, tpl, 2000, rng=np.random.default_rng(0))
    assert p.states.shape == (2000, 31, 2) and p.modes.shape == (2000, 30)
    assert np.all(p.modes == 0)
    # mode 0: dhand = a = 0.01 per step, sd 1e-3 per step
    np.testing.assert_allclose(p.mean[-1, 0], 0.30, atol=5e-4)
    np.testing.assert_allclose(p.states[:, -1, 0].std(), 1e-3 * np.sqrt(30), rtol=0.06)
    np.testing.assert_allclose(p.commands[:, 0], 0.01 * np.arange(31))


def test_prediction_rmse_known_answer_and_horizon():
    t = template(3, 1.0).replace(states=np.zeros((4, 2)))
    states = np.zeros((2, 4, 2))
    states[0, 1:, 0] = 1.0  # errors of 1 in one dim for sample 0
    p = Prediction(t.id, states, np.zeros((2, 3), int), t.commands)
    # 3 unit errors among 2 samples x 3 steps x 2 dims = 12 entries
    assert prediction_rmse([p], [t]) == pytest.approx(np.sqrt(3 / 12))
    np.testing.assert_allclose(rmse_by_horizon([p], [t]), np.sqrt(1 / 4))


def test_predict_is_reproducible():
    m = massindep_model()
    trajs = sample_set(m, 1, 10, seed=1)
    a = predict(m, trajs, 5, random_state=3)
    b = predict(m, trajs, 5, random_state=3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)


@pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")
@pytest.mark.parametrize("name", ["arhmm-massdep", "starhmm-ee"])
def test_predict_samples_each_trajectory_as_if_alone(name):
    """predict samples trajectories of equal length together; each one's samples are exactly
    those of sample_trajectory with its own seed (the i-th integer drawn from random_state),
    whatever else is in the batch and in whatever order."""
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = list(push_dataset(seed=1))[::9]
    feats = "box-hand, desired-hand, mass" if name.startswith("starhmm") else None
    m = SwitchingModel(name, 3, features=feats, random_state=0, max_iter=3).fit(data)
    # mixed lengths: two groups of equal length, interleaved
    trajs = [t if i % 2 else t.replace(states=t.states[:61], actions=t.actions[:60], commands=t.commands[:61], meta={},
                                        times=t.times[:61])
             for i, t in enumerate(data[:5])]
    got = predict(m, trajs, 4, random_state=11)
    seeds = np.random.default_rng(11).integers(2**63 - 1, size=len(trajs))
    for t, s, p in zip(trajs, seeds, got):
        alone = sample_trajectory(m, t, 4, rng=np.random.default_rng(s))
        assert p.trajectory_id == t.id and p.states.shape == (4, t.n_steps + 1, 2)
        np.testing.assert_array_equal(p.states, alone.states)
        np.testing.assert_array_equal(p.modes, alone.modes)
        np.testing.assert_array_equal(p.commands, alone.commands)
    # one trajectory in another batch: still the same samples
    again = predict(m, trajs[2:3], 4, random_state=np.random.default_rng(0))
    alone = sample_trajectory(m, trajs[2], 4, rng=np.random.default_rng(np.random.default_rng(0).integers(2**63 - 1)))
    np.testing.assert_array_equal(again[0].states, alone.states)


def test_predict_with_a_part_that_draws_otherwise_samples_one_trajectory_at_a_time():
    """A part whose sampler uses another Generator method (here ``normal``) cannot share the
    batched draws: predict then samples each trajectory alone, with the same result."""
    m = massindep_model()
    em = m.emission_

    def sample(modes, rng, *, regressors=None):
        sd = np.sqrt(np.diagonal(em.Sigma_, axis1=1, axis2=2))[modes]
        return em.mean(modes, regressors) + rng.normal(0.0, sd)

    em.sample = sample
    trajs = sample_set(massindep_model(), 2, 15, seed=8)
    got = predict(m, trajs, 3, random_state=4)
    seeds = np.random.default_rng(4).integers(2**63 - 1, size=len(trajs))
    for t, s, p in zip(trajs, seeds, got):
        np.testing.assert_array_equal(p.states, sample_trajectory(m, t, 3, rng=np.random.default_rng(s)).states)


@pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")
@pytest.mark.parametrize("name", ["starhmm-std", "starhmm-ee"])
def test_online_estimator_equals_offline_for_starhmms(name):
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = list(push_dataset(seed=1))[::12]
    m = SwitchingModel(name, 3, features="box-hand, desired-hand, mass", random_state=0, max_iter=5).fit(data)
    cands = [0.1, 0.6, 1.1, 1.6, 2.1]
    off = estimate_mass(m, data[:3], cands)
    for s, t in enumerate(data[:3]):
        est = OnlineMassEstimator(m, cands)
        est.reset(t.states[0], t.commands[0])
        for k in range(t.n_steps):
            est.step(t.states[k + 1], t.actions[k])
        np.testing.assert_allclose(est.log_posterior(), off.log_posterior[s], rtol=1e-9, atol=1e-7)


@pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")
@pytest.mark.parametrize("name", ["starhmm-std", "starhmm-ee"])
def test_continuous_estimate_for_starhmms_beats_the_grid(name):
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.sim import push_dataset

    data = list(push_dataset(seed=2))[::10]
    m = SwitchingModel(name, 3, features="box-hand, desired-hand, mass", random_state=0, max_iter=5).fit(data)
    t = data[:2]
    est = estimate_mass_continuous(m, t, (0.05, 2.5))
    grid = np.linspace(0.05, 2.5, 41)
    ll = mass_log_likelihoods(m, t, grid)
    for s in range(len(t)):
        assert m.log_likelihood([t[s]], mass=est[s])[0] >= ll[s].max() - 1e-9


def test_continuous_estimate_warns_at_a_bound_with_the_cli_rule():
    """Estimates on an end of the interval are counted in one warning per end; inside, none."""
    import warnings

    from contacthmm.inference.mass import (
        BOUND_XATOLS, CONTINUOUS_XATOL, MassAtBoundWarning, bound_counts, bound_messages,
    )

    assert bound_counts([0.5, 0.5001, 0.9, 2.0], (0.5, 2.0)) == (2, 1)       # within 2 xatol of an end
    assert bound_counts([0.5003], (0.5, 2.0), BOUND_XATOLS * CONTINUOUS_XATOL) == (0, 0)
    assert bound_messages([1.0], (0.5, 2.0)) == []
    assert bound_messages([0.0, 1.0], (0.0, 1.0)) == ["1 of 2 estimates sit on the upper bound 1 kg of the mass "
                                                      "interval: the most likely mass may lie above it; widen the "
                                                      "interval"]                # nothing below 0 kg
    m = massindep_model()
    trajs = sample_set(m, 1, 40, seed=5)
    lo = 3.0                                       # every true mass (0.5, 1, 1.5 kg) lies below the interval
    with pytest.warns(MassAtBoundWarning) as rec:
        est = estimate_mass_continuous(m, trajs, (lo, lo + 1.0))
    assert len(rec) == 1
    n_low = int(np.sum(np.abs(est - lo) <= BOUND_XATOLS * CONTINUOUS_XATOL))
    assert n_low == len(trajs) == 3
    assert str(rec[0].message) == (f"{n_low} of {len(trajs)} estimates sit on the lower bound {lo:g} kg of the "
                                   "mass interval: the most likely mass may lie below it; widen the interval")
    inside = [trajs[0], trajs[2]]  # 0.5 and 1.5 kg: likelihoods peaked inside (the 1 kg one is flat in m)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MassAtBoundWarning)
        estimate_mass_continuous(m, inside, (0.05, 2.5))


def test_plug_in_masses_estimates_only_the_unknown():
    from contacthmm.inference.mass import plug_in_masses

    m = massindep_model()
    trajs = sample_set(m, 2, 30, seed=4)
    blank = [t.replace(mass=None) if i % 2 else t for i, t in enumerate(trajs)]
    masses, estimated = plug_in_masses(m, blank, MASSES)
    np.testing.assert_array_equal(estimated, [i % 2 == 1 for i in range(len(trajs))])
    own = [t.mass for i, t in enumerate(trajs) if i % 2 == 0]
    np.testing.assert_array_equal(masses[~estimated], own)
    est = estimate_mass(m, [t for t in blank if t.mass is None], MASSES)
    np.testing.assert_array_equal(masses[estimated], est.mass_map)
    # the segmentation at the plugged-in masses is the segmentation at those masses
    seg = m.segment(blank, mass=masses)
    np.testing.assert_array_equal(np.concatenate(seg.viterbi), np.concatenate(m.decode(blank, mass=masses)))
