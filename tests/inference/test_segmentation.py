"""Segmentation: Viterbi path, posteriors and phases against brute-force enumeration; matching."""

import csv
import itertools

import numpy as np
import pytest

from contacthmm.inference.segmentation import Phase, match_modes, phases_of
from contacthmm.models.switching import SwitchingModel

from tests.models._synthetic import dataset

FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def fitted():
    train = dataset((0.5, 1.5), 4, seed=3, n_steps=25)
    model = SwitchingModel("starhmm-ee", 3, features=FEATURES, random_state=0, max_iter=30).fit(train)
    return model, train


def _brute_force(model, traj):
    """Joint log p(rho_1:N, data) of every mode path of a short trajectory, by enumeration."""
    b = model.batch([traj])
    initial, transitions, emission = model.parts_
    log_pi = initial.log_initial(b)[0]
    log_A = transitions.log_matrix(b.features[b.next_rows])
    L = emission.log_likelihoods(b)
    N, K = L.shape
    paths = np.array(list(itertools.product(range(K), repeat=N)))
    score = log_pi[paths[:, 0]] + L[0, paths[:, 0]]
    for t in range(1, N):
        score = score + log_A[t - 1, paths[:, t - 1], paths[:, t]] + L[t, paths[:, t]]
    return paths, score


def test_segment_equals_brute_force_enumeration(fitted):
    model, train = fitted
    short = dataset((1.0,), 1, seed=11, n_steps=7)[0]
    seg = model.segment([short])
    paths, score = _brute_force(model, short)
    K = model.n_modes
    np.testing.assert_array_equal(seg.viterbi[0], paths[np.argmax(score)])
    w = np.exp(score - np.logaddexp.reduce(score))
    gamma = np.array([[w[paths[:, t] == k].sum() for k in range(K)] for t in range(paths.shape[1])])
    np.testing.assert_allclose(seg.posterior[0], gamma, atol=1e-10)
    assert seg.log_likelihood[0] == pytest.approx(np.logaddexp.reduce(score), rel=1e-10)
    # filtered at t: the same enumeration over the prefix 1..t only
    for t in range(paths.shape[1]):
        prefix = short.replace(states=short.states[: t + 2], actions=short.actions[: t + 1],
                               commands=short.commands[: t + 2], meta={"mode": short.meta["mode"][: t + 2]})
        p, s = _brute_force(model, prefix)
        last = np.exp(s - np.logaddexp.reduce(s))
        want = np.array([last[p[:, t] == k].sum() for k in range(K)])
        np.testing.assert_allclose(seg.filtered[0][t], want, atol=1e-10)


def test_segment_matches_the_model_methods_and_recovers_true_modes(fitted):
    model, train = fitted
    test = dataset((0.5, 1.5), 3, seed=9, n_steps=25)
    seg = model.segment(test)
    for a, b in zip(seg.viterbi, model.decode(test)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(seg.posterior, model.predict_proba(test)):
        np.testing.assert_allclose(a, b)
    for a, b in zip(seg.filtered, model.filter_proba(test)):
        np.testing.assert_allclose(a, b)
    assert seg.ids == [t.id for t in test]
    # _synthetic's modes 0/1/2 are learnt (up to a permutation) almost exactly
    assert seg.agreement > 0.95
    assert sorted(seg.mapping.values()) == ["0", "1", "2"]
    for i, t in enumerate(test):
        np.testing.assert_array_equal(seg.true_modes[i], t.meta["mode"][:-1])
        ph = seg.phases(i)
        assert ph[0].start == 0 and ph[-1].end == t.n_steps - 1
        assert sum(p.n_steps for p in ph) == t.n_steps
    assert "agreement with the true modes" in seg.summary_lines()[-1]


def test_without_meta_mode_there_is_no_agreement(fitted):
    model, train = fitted
    plain = [t.replace(meta={}) for t in train[:2]]
    seg = model.segment(plain)
    assert seg.true_modes is None and seg.agreement is None and seg.mapping is None
    assert "true_mode" not in seg.columns()


def test_phases_of_closed_form():
    assert phases_of(np.array([2, 2, 0, 0, 0, 1, 2])) == [Phase(2, 0, 1), Phase(0, 2, 4), Phase(1, 5, 5),
                                                          Phase(2, 6, 6)]
    assert phases_of(np.array([1])) == [Phase(1, 0, 0)]
    assert phases_of(np.array([], dtype=int)) == []


def test_matching_is_the_best_permutation_by_enumeration():
    rng = np.random.default_rng(0)
    labels = np.array(["a", "b", "c"])
    for _ in range(20):
        K = int(rng.integers(2, 5))
        pred = rng.integers(0, K, size=40)
        true = labels[rng.integers(0, 3, size=40)]
        mapping, agreement = match_modes(pred, true, K)
        best = 0
        m = min(K, 3)
        for modes in itertools.permutations(range(K), m):
            for labs in itertools.permutations(range(3), m):
                # mode modes[j] <-> label labs[j]
                best = max(best, sum(np.sum((pred == modes[j]) & (true == labels[labs[j]])) for j in range(m)))
        assert agreement == pytest.approx(best / 40)
        named = np.array([mapping.get(int(k), "") for k in pred])
        assert np.mean(named == true) == pytest.approx(agreement)


def test_relabelled_modes_agree_perfectly():
    pred = np.array([0, 0, 1, 1, 2, 2, 2])
    true = np.array(["slide", "slide", "approach", "approach", "load", "load", "load"])
    mapping, agreement = match_modes(pred, true, 3)
    assert agreement == 1.0
    assert mapping == {0: "slide", 1: "approach", 2: "load"}


def test_csv_tables_read_back(fitted, tmp_path):
    model, train = fitted
    seg = model.segment(train[:3])
    out, ph = tmp_path / "modes.csv", tmp_path / "phases.csv"
    seg.to_csv(out)
    seg.phases_to_csv(ph)
    rows = list(csv.DictReader(out.open()))
    K = model.n_modes
    assert list(rows[0]) == (["trajectory", "step", "mode"] + [f"posterior:{k}" for k in range(K)]
                             + [f"filtered:{k}" for k in range(K)] + ["true_mode"])
    assert len(rows) == sum(t.n_steps for t in train[:3])
    first = [r for r in rows if r["trajectory"] == train[1].id]
    np.testing.assert_array_equal([int(r["mode"]) for r in first], seg.viterbi[1])
    np.testing.assert_array_equal([[float(r[f"posterior:{k}"]) for k in range(K)] for r in first], seg.posterior[1])
    np.testing.assert_array_equal([[float(r[f"filtered:{k}"]) for k in range(K)] for r in first], seg.filtered[1])
    assert [r["true_mode"] for r in first] == list(train[1].meta["mode"][:-1])
    prow = [r for r in csv.DictReader(ph.open()) if r["trajectory"] == train[1].id]
    assert [(int(r["mode"]), int(r["start"]), int(r["end"])) for r in prow] == [
        (p.mode, p.start, p.end) for p in seg.phases(1)]
    assert all(r["matched_label"] == seg.mapping[int(r["mode"])] for r in prow)


def test_gaussian_hmm_segment_equals_its_own_inference():
    from contacthmm.lfd.hmm import GaussianHMM

    hmm = GaussianHMM.from_params([0.6, 0.4], [[0.9, 0.1], [0.2, 0.8]], [[0.0, 0.0], [3.0, 1.0]],
                                  [np.eye(2) * 0.2, np.eye(2) * 0.3])
    seqs, states = zip(*[hmm.sample(40, random_state=s) for s in range(4)])
    true = [np.where(s == 0, "free", "contact") for s in states]
    seg = hmm.segment(list(seqs), ids=["a", "b", "c", "d"], true_modes=true)
    for a, b in zip(seg.viterbi, hmm.decode(list(seqs))):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(seg.posterior, hmm.predict_proba(list(seqs))):
        np.testing.assert_allclose(a, b)
    for a, b in zip(seg.filtered, hmm.filter_proba(list(seqs))):
        np.testing.assert_allclose(a, b)
    np.testing.assert_allclose(seg.log_likelihood, hmm.log_likelihood(list(seqs)))
    assert seg.mapping == {0: "free", 1: "contact"}
    assert seg.agreement > 0.95


def test_tables_carry_the_time_of_steps_and_phases(fitted, tmp_path):
    model, train = fitted
    period = 0.5 if model.sample_rate_ is None else 1.0 / model.sample_rate_
    timed = train[0].replace(times=100.0 + period * np.arange(len(train[0])))
    untimed = train[1].replace(times=None)
    seg = model.segment([timed, untimed])
    out, ph = tmp_path / "modes.csv", tmp_path / "phases.csv"
    seg.to_csv(out)
    seg.phases_to_csv(ph)
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:4] == ["trajectory", "step", "time", "mode"]
    first = [r for r in rows if r["trajectory"] == timed.id]
    assert [float(r["time"]) for r in first] == timed.times[:-1].tolist()  # a step starts at its row's time
    assert all(r["time"] == "" for r in rows if r["trajectory"] == untimed.id)
    phases = list(csv.DictReader(ph.open()))
    mine = [r for r in phases if r["trajectory"] == timed.id]
    assert [(float(r["start_time"]), float(r["end_time"])) for r in mine] == [
        (timed.times[p.start], timed.times[p.end + 1]) for p in seg.phases(0)]
    assert float(mine[-1]["end_time"]) == timed.times[-1]  # the last phase ends with the last row
    assert all(r["start_time"] == r["end_time"] == "" for r in phases if r["trajectory"] == untimed.id)
    # without any times the tables are as before: no time columns
    plain = model.segment([untimed])
    plain.to_csv(out)
    plain.phases_to_csv(ph)
    assert "time" not in out.read_text().splitlines()[0].split(",")
    assert "start_time" not in ph.read_text().splitlines()[0]
