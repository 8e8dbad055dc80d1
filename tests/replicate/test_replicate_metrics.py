"""Metrics of the replication on hand-made cases with known answers, the tie rule, summaries."""

import math

import numpy as np
import pytest

from contacthmm.data.trajectory import Trajectory
from contacthmm.inference.mass import map_with_ties, mass_rmse
from contacthmm.inference.prediction import Prediction, prediction_rmse, rmse_by_horizon
from contacthmm.replicate.grid import RunSettings, Cell
from contacthmm.replicate.results import paired_difference, read_csv, stat, write_csv
from contacthmm.replicate.run_cell import COLUMNS, mode_purity, mode_shares, run_cell


def _traj(tid, states):
    states = np.asarray(states, float)
    return Trajectory(id=tid, states=states, state_names=[f"s{i}" for i in range(states.shape[1])],
                      actions=np.ones((len(states) - 1, 1)), action_names=["a"], mass=1.0)


def test_prediction_rmse_known_answer():
    # two trajectories, 2 samples each; errors chosen by hand
    t1 = _traj("a", [[0, 0], [1, 1], [2, 2]])
    t2 = _traj("b", [[0, 0], [1, 1]])
    p1 = Prediction("a", np.array([[[0, 0], [1, 2], [2, 2]], [[0, 0], [3, 1], [2, 0]]], float),
                    np.zeros((2, 2), int), np.zeros((3, 0)))
    p2 = Prediction("b", np.array([[[0, 0], [1, 4]], [[0, 0], [1, 1]]], float), np.zeros((2, 1), int),
                    np.zeros((2, 0)))
    # squared errors: t1 -> 1 (sample 0, step 1) + 4 + 4 (sample 1) over 2*2*2 = 8 entries; t2 -> 9 over 4
    assert prediction_rmse([p1, p2], [t1, t2]) == pytest.approx(math.sqrt((1 + 4 + 4 + 9) / 12))
    # horizon 1 pools both trajectories (1 + 4 + 9 over 8), horizon 2 only t1 (4 over 4)
    np.testing.assert_allclose(rmse_by_horizon([p1, p2], [t1, t2]), [math.sqrt(14 / 8), 1.0])
    # the initial state s_1 is given, never an error
    p1_bad_start = Prediction("a", p1.states + np.array([5.0, 5.0])[None, None] * (np.arange(3) == 0)[None, :, None],
                              p1.modes, p1.commands)
    assert prediction_rmse([p1_bad_start, p2], [t1, t2]) == prediction_rmse([p1, p2], [t1, t2])


def test_mass_rmse_and_tie_rule_known_answers():
    candidates = np.array([0.1, 0.6, 1.1])
    lp = np.log(np.array([[0.7, 0.2, 0.1],      # clear MAP 0.1
                          [0.4, 0.4, 0.2],      # tie 0.1/0.6 -> 0.35
                          [1 / 3, 1 / 3, 1 / 3]]))  # all tie -> 0.6
    est = map_with_ties(lp, candidates)
    np.testing.assert_allclose(est, [0.1, 0.35, 0.6])
    assert mass_rmse(est, [0.1, 0.6, 1.1]) == pytest.approx(math.sqrt((0 + 0.25**2 + 0.5**2) / 3))


def test_a_model_blind_to_the_mass_ties_every_candidate_in_the_replication():
    """ARHMM-MassIndep without the mass in the emission cannot tell masses apart: every estimate is
    the mean of the five settings (1.1 kg), so the mass RMSE is sqrt(mean((m - 1.1)^2)) = sqrt(0.5)."""
    res = run_cell(Cell("push", ("kappa_no_mass",), "arhmm-massindep", 2, 5, 0, emission_mass=False),
                   RunSettings(seed=0, n_samples=2, init="kmeans", max_iter=5))
    by = {r["metric"]: r["value"] for r in res.rows}
    assert by["mass_rmse"] == pytest.approx(math.sqrt(0.5), abs=1e-12)
    assert by["mass_exact_fraction"] == pytest.approx(0.2)  # the 1.1 kg trajectories are right by luck
    assert all(r["emission_mass"] is False and r["experiment"] == "kappa_no_mass" for r in res.rows)
    assert set(COLUMNS) == set(res.rows[0])


def test_mode_shares_and_purity_known_answers():
    g = [np.array([[1, 0], [0.5, 0.5]]), np.array([[0, 1], [0, 1]])]
    np.testing.assert_allclose(mode_shares(g), [0.625, 0.375])
    paths = [np.array([0, 0, 1, 1]), np.array([2, 2])]
    truth = [np.array(["a", "b", "b", "b"]), np.array(["c", "a"])]
    # mode 0 -> majority a or b (1), mode 1 -> b (2), mode 2 -> c or a (1): 4 of 6
    assert mode_purity(paths, truth) == pytest.approx(4 / 6)


def test_stat_is_mean_and_standard_error_over_folds():
    s = stat([1.0, 2.0, 4.0])
    assert s.mean == pytest.approx(7 / 3)
    assert s.se == pytest.approx(np.std([1, 2, 4], ddof=1) / math.sqrt(3))
    assert s.half_width == pytest.approx(2 * s.se)
    one = stat([5.0])
    assert one.mean == 5.0 and math.isnan(one.se) and one.half_width == 0.0


def test_paired_difference_matches_folds():
    rows = [dict(model=m, fold=f, value=v) for m, f, v in
            [("a", 0, 1.0), ("a", 1, 3.0), ("b", 0, 0.5), ("b", 1, 1.5), ("b", 2, 9.0)]]
    d = paired_difference(rows, dict(model="a"), dict(model="b"))
    assert d.n == 2 and d.mean == pytest.approx(1.0)


def test_results_csv_round_trips_exactly(tmp_path):
    rows = [dict(task="push", experiment="horizon", model="starhmm-ee", kappa=3, n_train=15, fold=2,
                 emission_mass=True, metric="prediction_rmse_by_horizon", value=0.1 + 0.2, horizon=7),
            dict(task="lift", experiment="kappa", model="arhmm-massdep", kappa=1, n_train=15, fold=0,
                 emission_mass=False, metric="mass_rmse", value=1 / 3, horizon=None)]
    p = tmp_path / "r.csv"
    write_csv(rows, p)
    assert p.read_text().splitlines()[0] == ",".join(COLUMNS)
    assert read_csv(p) == rows
