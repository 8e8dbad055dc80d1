"""``REPORT.md`` of a simulated LfD task: settings, success table against the paper's results,
the learned states, the paper's limitation (far starts), timings and the files written."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.lfd_tasks.figures import most_likely_exits, state_names
from contacthmm.lfd_tasks.teacher import K_LATERAL, V_PUSH

__all__ = ["report_text", "write_report", "SIGN_SWEEP"]

#: Both sign conventions measured over many seeds (:mod:`contacthmm.lfd_tasks.sign_sweep`; the
#: same table is in docs/lfd-generalisation.md): (episodes, paper's rule, continuous).
SIGN_SWEEP_COMMAND = "nice python -m contacthmm.lfd_tasks.sign_sweep --seeds 0-19 --out sign_sweep.csv"
SIGN_SWEEP_DATE = "2026-12-15"
SIGN_SWEEP_SEEDS = "0-19"
SIGN_SWEEP = (
    ("bent tube (seed task): seeds with success", "20/20", "20/20"),
    ("mixed: seeds with all 10 unseen in-region scenes successful", "20/20", "20/20"),
    ("mixed: unseen capsules in the demonstrated region", "100/100", "100/100"),
    ("mixed: unseen prisms in the demonstrated region", "100/100", "100/100"),
    ("mixed: far-start capsules (the paper's limitation)", "7/100", "6/100"),
    ("mixed: far-start prisms", "98/100", "99/100"),
    ("unseen tube bend +60 (teacher succeeded on 20/20 seeds)", "20/20", "20/20"),
    ("unseen tube bend -60 (teacher succeeded on 20/20 seeds)", "0/20", "20/20"),
    ("unseen tube bend +90 (teacher succeeded on 20/20 seeds)", "20/20", "20/20"),
    ("unseen tube bend -90 (teacher succeeded on 20/20 seeds)", "0/20", "20/20"),
    ("unseen tube s-curve +-50 (teacher succeeded on 20/20 seeds)", "0/20", "20/20"),
    ("unseen tube hump 20 (teacher succeeded on 20/20 seeds)", "20/20", "20/20"),
    ("unseen tube 3-d curve (teacher succeeded on 20/20 seeds)", "0/20", "20/20"),
    ("unseen tube 0.75-inch bent tube (teacher succeeded on 20/20 seeds)", "20/20", "20/20"),
    ("unseen tubes: all counted runs", "80/160", "160/160"),
)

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
                      "our runs differ mainly in e_1 -- a lying capsule's e_1 is its axis, and the paper's sign rule (kept at first contact) maps "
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
    walls = result.scene_objects["walls"]
    centre_x, entrance_y = 0.5 * (walls[0].x1 + walls[1].x0), walls[0].y0
    play = 0.5 * (walls[1].x0 - walls[0].x1)
    demo_vx = max(float(np.max(np.abs(e.A[:, 0]))) for e in result.demos if e.kind == "capsule")
    far_caps = [e for e in far if e.kind == "capsule"]
    if far_caps:
        far_vx = max(float(np.max(np.abs(e.A[:, 0]))) for e in far_caps)
        fr = result.scene_objects["far_region"]
        lines += ["", "Why: the teacher steers gently, as a person would -- its sideways speed is proportional to the "
                  "capsule's offset from the corridor's centre line, so an offset decays over "
                  f"V_PUSH / K_LATERAL = {100 * V_PUSH / K_LATERAL:.0f} cm of forward travel, enough for the "
                  "few-centimetre offsets of the demonstrated region.  GMR's state-wise regressions, linear in c, "
                  f"extrapolate that proportional steering to the far starts' {100 * (fr.x0 - centre_x):.0f}-"
                  f"{100 * (fr.x1 - centre_x):.0f} cm offsets: the policy commanded lateral speeds up to "
                  f"{far_vx:.3f} m/s ({far_vx / demo_vx:.1f} times the fastest demonstrated, {demo_vx:.3f} m/s), yet "
                  "the offset still shrinks only over the same forward distance, and the corridor's entrance is "
                  f"{100 * (entrance_y - fr.y1):.0f}-{100 * (entrance_y - fr.y0):.0f} cm ahead of the far starts."]
        offsets = {role: _entrance_offsets([e for e in eps if e.kind == "capsule"], centre_x, entrance_y)
                   for role, eps in (("unseen scenes", result.rollouts), ("far starts", far_caps))}
        parts = [f"{role} {1000 * min(v):.0f}-{1000 * max(v):.0f} mm" for role, v in offsets.items() if v]
        if parts:
            lines += ["", "Capsule centre's offset from the centre line when it reached the corridor's entrance "
                      f"(y = {entrance_y:.2f} m): " + ", ".join(parts) + f"; the corridor's inner half-width is "
                      f"{1000 * play:.0f} mm, so a capsule of radius r enters it only from an offset below "
                      f"{1000 * play:.0f} mm - r."]
        ok, n = counts.get("capsule", (0, 0))
        if ok == n:
            lines += ["", "**The limitation is not reproduced for the capsules in this run:** every far capsule "
                      "reached the bin (with most seeds most far capsules fail; see the documentation)."]
        else:
            failed = [e for e in far_caps if not e.success]
            on_table = [e for e in failed if not e.metrics["fallen"]]
            walled = sum(e.metrics["wall_hits"] > 0 for e in on_table)
            lost = sum(e.indentation[-1] <= 0.0 for e in failed)  # ground truth: no longer pressing it
            back = sum(e.A[-1, 1] < 0 for e in failed)
            lines += ["", f"**The limitation shows:** {n - ok} of {n} far capsule rollouts failed (see "
                      "`fig_mixed_top_view.png`; crosses mark the failures' last object poses).  "
                      f"{len(on_table)} of the failed capsules stayed on the table ({walled} of them after pressing "
                      f"against the outside of a corridor wall), {len(failed) - len(on_table)} fell off beside the "
                      f"bin.  At the end, the palm had slid off the capsule in {lost} of the failures and was moving "
                      f"back, away from the bin, in {back} (the paper's \"veered off in a wrong direction\")."]
    far_prisms = counts.get("prism")
    if far_prisms:
        lines += ["", f"Far prisms: {far_prisms[0]}/{far_prisms[1]}.  Turning the prism in place needs no travel "
                  "towards the corridor, so its start position matters little; the paper reports no far-start prism "
                  "result."]
    return lines + [""]


def _entrance_offsets(episodes, centre_x: float, entrance_y: float) -> list[float]:
    """|x - centre_x| (m) of each capsule's centre at its first step with y >= entrance_y (the
    corridor's entrance); episodes whose capsule never got there are left out."""
    out = []
    for e in episodes:
        xy = e.object_pose[:, :2]
        idx = np.flatnonzero(xy[:, 1] >= entrance_y)  # NaN rows (fallen) compare False
        if idx.size:
            out.append(float(abs(xy[idx[0], 0] - centre_x)))
    return out


def _signs_section(result) -> list[str]:
    lines = ["## Sign convention of the principal vectors", ""]
    if result.signs == "paper":
        lines += ["This run uses **the paper's rule** in every reading (`--paper-signs`): each principal vector is "
                  "signed so that its element of largest absolute value is positive.  An edge turning from +y "
                  "towards -x gets a reversed e_1 once the heading passes -45 degrees (towards +x only at 135)."]
    else:
        lines += ["This run uses **continuous signs** (the default): the first three readings of a contact (from "
                  "the first reading, or the first in contact after a reading without contact) follow the paper's "
                  "rule (largest element positive) while the patch forms; every later reading gives each principal vector the sign agreeing with the previous reading (positive "
                  "dot product) unless the vector turned by more than 20 degrees since (an axis swap or a "
                  "nearly round patch: the paper's rule again), so e_1 keeps its direction while the edge turns.  `--paper-signs` replicates the "
                  "paper's rule exactly."]
    lines += ["", f"Measured over seeds {SIGN_SWEEP_SEEDS} (`{SIGN_SWEEP_COMMAND}`, {SIGN_SWEEP_DATE}); a tube counts "
              "on a seed only where the teacher succeeded on it:", ""]
    lines += _table(["episodes", "paper's rule", "continuous"], [list(r) for r in SIGN_SWEEP])
    return lines + [""]


def _shapes_section(result) -> list[str]:
    rows = result.shape_rows()
    if not rows:
        return []
    ok = sum(r["policy_success"] for r in rows if r["counts"])
    n = sum(r["counts"] for r in rows)
    lines = ["## Unseen tubes", "",
             f"The learned policy (signs: {result.signs}) on tubes it never saw, from a start above each tube's "
             "first 4 cm, scored like the bent tube (contact on 95 % of the steps after the first, the last 4 cm "
             "reached); a tube counts only if the scripted teacher succeeds on it.  Policy: "
             f"**{ok}/{n}** counted tubes.  Table: `shapes.csv`; figures: `fig_shapes_top_view.png`, "
             "`fig_shapes_side_view.png`.", ""]
    lines += _table(["tube", "teacher", "policy", "contact after first", "end reached", "arc reached (m)", "steps"],
                    [[r["shape"], "success" if r["teacher_success"] else "failed (not counted)",
                      "**success**" if r["policy_success"] else "failed", f"{r['contact_fraction']:.1%}",
                      r["reached_end"], f"{r['final_arc_m']:.3f} / {r['length_m']:.3f}", r["steps"]] for r in rows])
    return lines + [""]


def report_text(result) -> str:
    """The REPORT.md text of a :class:`~contacthmm.lfd_tasks.tasks.TaskResult`."""
    title = {"edge-following": "Edge following (seed Section V)",
             "mixed": "Mixed object manipulation (seed Section VI)"}
    lines = [f"# Simulated LfD task: {title[result.task]}", "",
             f"`contacthmm lfd {result.task} --seed {result.seed}` -- simulated soft tactile palm (224 x 171 depth "
             "camera in a 50 mm hemispherical membrane), a kinematic end effector commanded at 5 Hz, scripted "
             "demonstrations by a teacher that uses ground truth the policy never sees, a Gaussian HMM and the "
             "GMRa policy (seed eq. 17-18).", "", "## Settings", ""]
    lines += _table(["setting", "value"], [[k, v] for k, v in result.settings.items()])
    lines += ["", "## Success", ""]
    rows = [[r["episodes"], r["kind"], f"{r['successes']}/{r['total']}", r["paper"] or "-"]
            for r in result.success_rows()]
    lines += _table(["episodes", "object", "ours", "LfD paper"], rows)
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
    lines += _shapes_section(result)
    lines += _signs_section(result)
    lines += _model_section(result)
    lines += _limitation_section(result)
    figures = list(_FIGURES[result.task])
    if result.shapes:
        figures += [("fig_shapes_top_view.png", "the unseen tubes from above: axes, teacher and policy paths, e1"),
                    ("fig_shapes_side_view.png", "the unseen tubes from the side: height along the arc length")]
    lines += ["## Figures", ""] + [f"- `{f}`: {d}" for f, d in figures] + [""]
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
              "- `success.csv`: the success table."]
    if result.shapes:
        lines += ["- `shapes.csv`: the unseen tubes' table (teacher and policy success, contact, arc reached)."]
    lines += [""]
    return "\n".join(lines)


def write_report(result, out_dir) -> Path:
    """Write ``REPORT.md`` into ``out_dir`` (all-or-nothing); returns its path."""
    path = Path(out_dir) / "REPORT.md"
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(report_text(result))
    return path
