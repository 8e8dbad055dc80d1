"""``REPORT.md`` of a simulated LfD task: settings, success table against the seed's results,
the learned states, the seed's limitation (far starts), timings and the files written."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.tactile.figures import most_likely_exits, state_names

__all__ = ["report_text", "write_report"]

_FIGURES = {
    "edge-following": [
        ("fig05_edge_demonstrations.png", "Fig. 5: demonstration trajectories on the straight pipes, e1 arrows"),
        ("fig06_edge_states_lambda.png", "Fig. 6: demonstrations in normalised lambda space, 95 % ellipsoids"),
        ("fig07_edge_e1_spherical.png", "Fig. 7: e1 in spherical coordinates, demonstration vs execution"),
        ("fig04_edge_execution.png", "Fig. 4: the policy's rollout on the bent tube, coloured by state"),
        ("fig_edge_transitions.png", "state-transition diagram (most likely exits)"),
        ("fig_edge_rollout.png", "indentation, contact and GMRa weights during the rollout"),
    ],
    "mixed": [
        ("fig11_mixed_transitions.png", "Fig. 11: the 4 states with their most likely exits"),
        ("fig12_capsule_states_c.png", "Fig. 12: capsule demonstrations in normalised c space, 95 % ellipsoids"),
        ("fig13_prism_states_c.png", "Fig. 13: prism demonstrations in normalised c space, 95 % ellipsoids"),
        ("fig14_mixed_states_lambda.png", "Fig. 14: all demonstrations in normalised lambda space"),
        ("fig15_capsule_centroid_xy.png", "Fig. 15: capsule contact centroids in normalised xy, demo vs execution"),
        ("fig16_prism_e1_spherical.png", "Fig. 16: prism e1 in spherical coordinates, demo vs execution"),
        ("fig_mixed_top_view.png", "top view: table, corridor, bin, regions, object paths of every rollout"),
    ],
}


def _table(header, rows) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out


def _model_section(result) -> list[str]:
    model = result.model
    names = state_names(result)
    a, pi = model.transmat_, model.startprob_
    rows = []
    for i, j, p in most_likely_exits(a):
        exit_ = f"{names[j].split(':')[0]} ({p:.3f})" if p > 0 else "none (absorbing)"
        rows.append([names[i], f"{pi[i]:.2f}", f"{a[i, i]:.3f}", exit_])
    lines = ["## Learned model", "",
             f"{model.n_states}-state Gaussian HMM on [S, A] ({model.n_dims_} dimensions, min-max normalised, "
             f"k-means initialisation, best of {model.n_init} Baum-Welch restarts; training log-likelihood "
             f"{model.log_likelihood_:.1f}, {model.n_iter_} EM iterations, converged: {model.converged_}). "
             "A state is named after the teacher phase most of its demonstration steps were in (GMRa weights, "
             "eq. 17).", ""]
    lines += _table(["state", "start prob.", "stay prob.", "most likely exit"], rows)
    lines += [""]
    if result.task == "mixed":
        lines += ["The seed's four states were pre-contact lowering (Q3), pushing (Q1), rotating (Q2) and "
                  "post-pushing (Q4)."]
        phases = [n.split(": ", 1)[1] for n in names]
        if len(set(phases)) < len(phases):
            lines += ["Here two states share a phase: the pushing steps are split between two states, which in "
                      "our runs differ mainly in e_1 -- a lying capsule's e_1 is its axis, and the sign rule maps "
                      "the headings onto a 270-degree arc with a jump, which one Gaussian fits badly -- and the "
                      "few steps after the fall (the palm holds still) share the no-contact state with the "
                      "lowering."]
        after = [e.A[np.isnan(e.object_pose[:, 0])] for e in result.rollouts if e.kind == "capsule"]
        after = [a for a in after if len(a)]
        if after:
            speed = max(float(np.max(np.linalg.norm(a[:, :3], axis=1))) for a in after)
            lines += [f"After a capsule fell, the policy commanded at most {1000 * speed:.1f} mm/s (the teacher: "
                      "0, holding still)."]
        lines += [""]
    return lines


def _limitation_section(result) -> list[str]:
    lines = ["## The seed's limitation", ""]
    if result.task == "edge-following":
        lines += ["The seed notes that the edge-following policy only follows an edge in the demonstrated sense (+y) "
                  "and has no stopping condition: it moves as long as it senses an edge and lowers itself again "
                  "when contact is lost.  Our rollout is stopped by ground truth at the tube's end; the policy "
                  "itself never stops (the learned sliding state has no exit to a resting state).", ""]
        return lines
    far = result.far_rollouts
    counts = result.counts(far)
    lines += ["The seed: from starts \"at the opposite side of the table, around which the robot never recorded any "
              "demonstration\", the capsule either did not squeeze through the corridor or the palm veered off in "
              "a wrong direction, because the centroid c is highly correlated with the end-effector position.", "",
              "Ours: " + ", ".join(f"{k} {a}/{b} successes" for k, (a, b) in counts.items())
              + " from starts in the far region "
              f"(x in [{result.scene_objects['far_region'].x0:.2f}, {result.scene_objects['far_region'].x1:.2f}] m, "
              f"the corridor's centre line is at x = "
              f"{0.5 * (result.scene_objects['walls'][0].x1 + result.scene_objects['walls'][1].x0):.2f} m)."]
    demo_vx = max(float(np.max(np.abs(e.A[:, 0]))) for e in result.demos if e.kind == "capsule")
    far_caps = [e for e in far if e.kind == "capsule"]
    if far_caps:
        far_vx = max(float(np.max(np.abs(e.A[:, 0]))) for e in far_caps)
        lines += ["", f"In the far capsule rollouts the policy commanded lateral speeds up to {far_vx:.3f} m/s, "
                  f"{far_vx / demo_vx:.1f} times the fastest lateral speed demonstrated ({demo_vx:.3f} m/s): the "
                  "inputs are far outside the demonstrated range and the GMR regression of each state, linear in c, "
                  "extrapolates."]
        ok, n = counts.get("capsule", (0, 0))
        if ok == n:
            lines += ["", "**The limitation is not reproduced for the capsules in this run.** The teacher's lateral "
                      "steering is linear in the capsule's position, GMR's state-wise regression is linear in c, "
                      "and the kinematic world drags a pressed object at any speed, so the extrapolated command "
                      "still works.  The simulation models nothing that would stop such commands on a robot "
                      "(slip at high drag speeds, speed and workspace limits), and the seed's human "
                      "demonstrations were not exactly linear in c.  Over other seeds some far starts do fail "
                      "(see the documentation)."]
        else:
            lines += ["", f"The limitation shows: {n - ok} of {n} far capsule rollouts failed (see "
                      "`fig_mixed_top_view.png`; crosses mark the failures' last object poses)."]
    return lines + [""]


def report_text(result) -> str:
    """The REPORT.md text of a :class:`~contacthmm.tactile.tasks.TaskResult`."""
    title = {"edge-following": "Edge following (seed Section V)",
             "mixed": "Mixed object manipulation (seed Section VI)"}
    lines = [f"# Simulated LfD task: {title[result.task]}", "",
             f"`contacthmm lfd {result.task} --seed {result.seed}` -- simulated soft tactile palm (224 x 171 depth "
             "camera in a 50 mm hemispherical membrane), a kinematic end effector commanded at 5 Hz, scripted "
             "demonstrations by a teacher that uses ground truth the policy never sees, a Gaussian HMM and the "
             "GMRa policy (seed eq. 17-18).", "", "## Settings", ""]
    lines += _table(["setting", "value"], [[k, v] for k, v in result.settings.items()])
    lines += ["", "## Success", ""]
    rows = [[r["episodes"], r["kind"], f"{r['successes']}/{r['total']}", r["seed"] or "-"]
            for r in result.success_rows()]
    lines += _table(["episodes", "object", "ours", "seed paper"], rows)
    lines += [""]
    if result.task == "edge-following":
        m = result.rollouts[0].metrics
        lines += [f"Bent tube ({m['length']:.2f} m): contact on {m['contact_fraction']:.1%} of the {m['steps']} steps "
                  f"after the first contact (step {m['first_contact_step']}; required "
                  f"{result.settings['contact required after first contact']:.0%}), end reached: {m['reached_end']} "
                  f"(arc length {m['final_arc']:.3f} m).", ""]
    else:
        caps = [e for e in result.rollouts if e.kind == "capsule"]
        prisms = [e for e in result.rollouts if e.kind == "prism"]
        lines += ["Unseen capsules: " + "; ".join(
            f"d = {100 * e.scene['diameter']:.1f} cm, {'in the bin' if e.metrics['in_bin'] else 'missed'}"
            f" ({e.metrics['wall_hits']} wall contacts)" for e in caps) + ".",
                  "Unseen prisms (start -> final misalignment): " + "; ".join(
            f"{e.metrics['start_angle_deg']:.1f} -> {e.metrics['final_angle_deg']:.1f} deg" for e in prisms) + ".", ""]
    lines += _model_section(result)
    lines += _limitation_section(result)
    lines += ["## Figures", ""] + [f"- `{f}`: {d}" for f, d in _FIGURES[result.task]] + [""]
    t = result.timings
    lines += ["## Wall time", "",
              f"demonstrations {t.get('demonstrations_s', 0):.1f} s, HMM fit {t.get('fit_s', 0):.1f} s, "
              f"rollouts {t.get('execution_s', 0):.1f} s, figures {t.get('figures_s', 0):.1f} s; task total "
              f"{t.get('total_s', 0) + t.get('figures_s', 0):.1f} s.", "",
              "## Files", "",
              "- `demonstrations.npz`, `rollouts.npz`: every step's S, A, palm position and yaw, features, "
              "contact, ground-truth indentation and object pose, concatenated (`lengths`, `episode` index); no "
              "pickle (`numpy.load(path)`).",
              "- `model.json`: the learned HMM (`contacthmm.lfd.load_hmm`).",
              "- `success.csv`: the success table.", ""]
    return "\n".join(lines)


def write_report(result, out_dir) -> Path:
    """Write ``REPORT.md`` into ``out_dir`` (all-or-nothing); returns its path."""
    path = Path(out_dir) / "REPORT.md"
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(report_text(result))
    return path
