"""Both simulated LfD tasks end to end with the real 224 x 171 sensor and fixed seeds: the
teachers succeed on their own demonstrations, the learned policies succeed at the seed's
rates (edge following on the bent tube; mixed manipulation 10/10), and the outputs (CLI
files, model JSON, arrays, figures, report) are written.

The success counts of seed 0 are golden outcomes (``@pytest.mark.golden``): fixed-seed results of
whole tasks, not closed forms."""

import csv
import dataclasses

import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.lfd import load_hmm
from contacthmm.lfd_tasks import scenes
from contacthmm.lfd_tasks.tasks import (
    EDGE_CONTACT_FRACTION,
    PRISM_SUCCESS_DEG,
    run_edge_following,
    run_mixed,
    run_shapes,
    save_result,
)

SEED = 0


@pytest.fixture(scope="module")
def edge():
    return run_edge_following(SEED)


@pytest.fixture(scope="module")
def mixed():
    return run_mixed(SEED)


# ------------------------------------------------------------------ edge following


@pytest.mark.golden
def test_edge_teacher_succeeds_on_its_demonstrations(edge):
    assert len(edge.demos) == 6
    for ep in edge.demos:
        assert ep.success, ep.metrics
        assert ep.metrics["reached_end"] and ep.metrics["contact_fraction"] >= EDGE_CONTACT_FRACTION
        assert set(ep.phase) == {"lowering", "sliding"}
        assert ep.S.shape == (len(ep), 6) and ep.A.shape == (len(ep), 6)


@pytest.mark.golden
def test_edge_policy_follows_the_bent_tube(edge):
    (ep,) = edge.rollouts
    assert ep.kind == "tube" and ep.success, ep.metrics
    assert ep.metrics["reached_end"]
    assert ep.metrics["contact_fraction"] >= EDGE_CONTACT_FRACTION
    # it starts in the lowering state and switches to sliding once, at contact
    names = [n.split(": ")[1] for n in _state_names(edge)]
    state = np.argmax(ep.weights, axis=1)
    assert names[state[0]] == "lowering" and names[state[-1]] == "sliding"
    first = ep.metrics["first_contact_step"]
    assert np.all(ep.in_contact[first:]) or ep.in_contact[first:].mean() >= EDGE_CONTACT_FRACTION
    # the tube's e1 directions were never demonstrated (seed Fig. 7): it generalises
    az_demo = np.degrees(np.arctan2(np.concatenate([d.e1[d.in_contact, 1] for d in edge.demos]),
                                    np.concatenate([d.e1[d.in_contact, 0] for d in edge.demos])))
    az_exec = np.degrees(np.arctan2(ep.e1[ep.in_contact, 1], ep.e1[ep.in_contact, 0]))
    assert az_exec.min() < az_demo.min() - 5.0


def test_edge_model_has_the_seed_shape(edge):
    m = edge.model
    assert m.n_states == 2 and m.n_dims_ == 12
    assert sorted(n.split(": ")[1] for n in _state_names(edge)) == ["lowering", "sliding"]


def _state_names(result):
    from contacthmm.lfd_tasks.figures import state_names

    return state_names(result)


# ------------------------------------------------------------------ mixed manipulation


@pytest.mark.golden
def test_mixed_teachers_succeed_on_their_demonstrations(mixed):
    caps = [e for e in mixed.demos if e.kind == "capsule"]
    prisms = [e for e in mixed.demos if e.kind == "prism"]
    assert len(caps) == 10 and len(prisms) == 10
    assert all(e.success and e.metrics["in_bin"] for e in caps)
    assert all(e.success and e.metrics["final_angle_deg"] <= PRISM_SUCCESS_DEG for e in prisms)
    # 8 different capsules, 1-5 cm
    d = sorted({e.scene["diameter"] for e in caps})
    assert len(d) == 8 and d[0] == pytest.approx(0.01) and d[-1] == pytest.approx(0.05)


@pytest.mark.golden
def test_mixed_policy_succeeds_on_all_ten_unseen_scenes(mixed):
    assert mixed.counts(mixed.rollouts) == {"capsule": (5, 5), "prism": (5, 5)}
    for e in mixed.rollouts:
        assert scenes.DEMO_REGION.contains([e.scene["x"], e.scene["y"]])
        assert e.weights is not None and e.weights.shape == (len(e), 4)
    # unseen objects: no capsule diameter repeats a demonstrated one
    demo_d = {e.scene["diameter"] for e in mixed.demos if e.kind == "capsule"}
    assert not demo_d & {e.scene["diameter"] for e in mixed.rollouts if e.kind == "capsule"}


@pytest.mark.golden
def test_far_starts_are_run_and_reported(mixed):
    assert len(mixed.far_rollouts) == 10
    for e in mixed.far_rollouts:
        assert scenes.FAR_REGION.contains([e.scene["x"], e.scene["y"]])
    rows = {(r["role"], r["kind"]): (r["successes"], r["total"]) for r in mixed.success_rows()}
    assert rows[("far", "capsule")][1] == 5 and rows[("far", "prism")][1] == 5
    # the seed's limitation: the teacher's gentle proportional steering, extrapolated by GMR
    # from the far side, does not bring most capsules into the corridor (seed 0: none)
    assert rows[("far", "capsule")][0] <= 2
    failed = [e for e in mixed.far_rollouts if e.kind == "capsule" and not e.success]
    assert all(not e.metrics["in_bin"] for e in failed)
    from contacthmm.lfd_tasks.report import report_text

    text = report_text(mixed)
    assert "far starts" in text and "## The seed's limitation" in text
    assert "**The limitation shows:**" in text and "not reproduced" not in text


def test_mixed_model_has_the_seed_shape(mixed):
    m = mixed.model
    assert m.n_states == 4 and m.n_dims_ == 15
    names = " ".join(_state_names(mixed))
    for phase in ("lowering", "pushing", "turning"):
        assert phase in names


# ------------------------------------------------------------------ outputs


def test_cli_writes_the_expected_files(tmp_path, edge, capsys):
    out = tmp_path / "edge"
    assert main(["lfd", "edge-following", "--out", str(out), "--seed", str(SEED), "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"demonstrations.npz", "rollouts.npz", "model.json", "success.csv", "REPORT.md",
            "fig04_edge_execution.png", "fig05_edge_demonstrations.png", "fig06_edge_states_lambda.png",
            "fig07_edge_e1_spherical.png", "fig_edge_transitions.png"} <= names
    # same seed, same model: the run is deterministic
    model = load_hmm(out / "model.json")
    np.testing.assert_allclose(model.means_, edge.model.means_)
    with np.load(out / "demonstrations.npz", allow_pickle=False) as z:
        assert z["S"].shape[1] == 6 and z["lengths"].sum() == z["S"].shape[0] == sum(len(e) for e in edge.demos)
        assert list(z["input_names"][:3]) == ["lambda_1", "lambda_2", "lambda_3"]
    with open(out / "success.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["kind"], r["successes"], r["total"]) for r in rows} == {("pipe", "6", "6"), ("tube", "1", "1")}
    # beside each row, what the LfD paper reports for it (empty where it reports nothing)
    paper = {(r["role"], r["kind"]): r["paper_result"] for r in rows}
    assert paper[("exec", "tube")] == "success (bent gas connector)"
    report = (out / "REPORT.md").read_text()
    assert "| policy, unseen scenes | tube | 1/1 |" in report and "Wall time" in report
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wall time" in capsys.readouterr().out


def test_mixed_outputs(tmp_path, mixed):
    files = save_result(mixed, tmp_path / "mixed")
    names = {p.name for p in files}
    assert {"fig11_mixed_transitions.png", "fig12_capsule_states_c.png", "fig13_prism_states_c.png",
            "fig14_mixed_states_lambda.png", "fig15_capsule_centroid_xy.png", "fig16_prism_e1_spherical.png",
            "fig_mixed_top_view.png", "model.json", "REPORT.md", "rollouts.npz"} <= names
    with np.load(tmp_path / "mixed" / "rollouts.npz", allow_pickle=False) as z:
        assert len(z["lengths"]) == 20 and z["weights"].shape[1] == 4
        assert set(z["role"]) == {"exec", "far"}
    assert "| policy, unseen scenes | capsule | 5/5 | 5/5 |" in (tmp_path / "mixed" / "REPORT.md").read_text()


def test_cli_rejects_bad_output_folders(tmp_path, capsys):
    assert main(["lfd", "mixed", "--out", str(tmp_path / "missing" / "out"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["lfd", "mixed", "--out", str(f), "--quiet"]) == 2
    with pytest.raises(SystemExit):
        main(["lfd", "walking", "--out", str(tmp_path)])


# ------------------------------------------------------------------ sign conventions and unseen tubes


def test_golden_edge_policy_follows_unseen_bends_to_both_sides(edge):
    # the default (continuous) signs: the policy learned on straight pipes within +-29 degrees
    # follows 90-degree bends to +x and to -x; the teacher succeeds on both (they count)
    assert edge.signs == "continuous"
    runs = run_shapes(edge, ["bend +90", "bend -90"])
    for r in runs:
        assert r.teacher.success and r.counts, (r.name, r.teacher.metrics)
        assert r.policy.success, (r.name, r.policy.metrics)
        assert r.policy.metrics["contact_fraction"] >= EDGE_CONTACT_FRACTION
    # e1 turned with the tube, past -45 degrees, without reversing
    e1 = runs[1].policy.e1[runs[1].policy.in_contact]
    az = np.degrees(np.arctan2(e1[:, 0], e1[:, 1]))  # heading from +y towards +x
    assert az.min() < -80.0 and np.all(np.einsum("ti,ti->t", e1[1:], e1[:-1]) > 0.0)


def test_golden_paper_signs_reverse_the_policy_on_a_bend_past_minus_45(edge):
    # the same model, features signed by the paper's rule: e1 flips where the heading passes
    # -45 degrees and the commanded velocity reverses; the palm stalls on the bend
    paper_view = dataclasses.replace(edge, signs="paper", shapes=[])
    (run,) = run_shapes(paper_view, ["bend -90"])
    assert run.teacher.success and not run.policy.success
    assert not run.policy.metrics["reached_end"] and run.policy.metrics["contact_fraction"] >= EDGE_CONTACT_FRACTION
    assert run.policy.metrics["final_arc"] < 0.35  # it never got round the bend (0.14-0.34 m)


def test_cli_paper_signs_and_shapes(tmp_path, monkeypatch, capsys):
    # one unseen tube keeps the run short; --paper-signs replicates the paper's features
    monkeypatch.setattr(scenes, "UNSEEN_TUBES", {"bend -60": scenes.UNSEEN_TUBES["bend -60"]})
    out = tmp_path / "paper"
    assert main(["lfd", "edge-following", "--out", str(out), "--seed", str(SEED), "--paper-signs", "--shapes"]) == 0
    printed = capsys.readouterr().out
    assert "unseen tube bend -60" in printed
    with np.load(out / "demonstrations.npz", allow_pickle=False) as z:
        e1 = z["S"][:, 3:6]
    top = e1[np.arange(len(e1)), np.argmax(np.abs(e1), axis=1)]
    assert np.all(top > 0)  # every reading by the paper's rule: the largest element positive
    with open(out / "shapes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["shape"], r["teacher_success"], r["policy_success"], r["signs"]) for r in rows] == [
        ("bend -60", "True", "False", "paper")]
    report = (out / "REPORT.md").read_text()
    assert "## Unseen tubes" in report and "| bend -60 | success | failed |" in report
    assert "uses **the paper's rule**" in report
    for name in ("fig_shapes_top_view.png", "fig_shapes_side_view.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_rejects_shapes_for_the_mixed_task(tmp_path, capsys):
    assert main(["lfd", "mixed", "--out", str(tmp_path / "m"), "--shapes", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--shapes" in err and "edge-following" in err
    assert not (tmp_path / "m").exists()


def test_tasks_refuse_unknown_sign_conventions():
    from contacthmm.errors import DataError

    with pytest.raises(DataError, match="signs must be one of"):
        run_edge_following(SEED, signs="largest")
    with pytest.raises(DataError, match="signs must be one of"):
        run_mixed(SEED, signs="")
