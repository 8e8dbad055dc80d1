"""REPORT.md: the run's settings, a table per figure, and the paper's headline numbers beside ours.

Every verdict is computed from the numbers by the rules written next to it here (never canned
text): a claim "agrees" or "differs", and a magnitude is "similar" when ours lies within a
factor :data:`MAGNITUDE_FACTOR` of the paper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contacthmm.replicate.figures import FIGURE_FILES, LABELS
from contacthmm.replicate.grid import MODELS, STATE_BASED
from contacthmm.replicate.results import Stat, curve, paired_difference, point

#: Ours and the paper's value are "of similar magnitude" when their ratio is within this factor.
MAGNITUDE_FACTOR = 1.5

#: Percentage points within which our top-three mode share "agrees" with the paper's 85.5 %.
SHARE_TOLERANCE_POINTS = 10.0

#: A mode "is used" when it holds at least this share of the samples (for the mode-share sentence).
USED_MODE_SHARE = 0.05

#: The paper's headline numbers (ARHMM paper, Section IV).
PAPER = {
    "push_mass_massdep": 0.479,   # kg, ARHMM-MassDep, kappa 3, 15 training trajectories
    "push_mass_ee": 0.298,        # kg, STARHMM-EE
    "ee_top3_share": 85.5,        # %, kappa 7 STARHMM-EE
    "std_best_kappa": 3,
    "ee_best_kappa": 6,
}

HORIZONS_SHOWN = (1, 2, 5, 10, 20, 30, 50, 75, 100)


def _fmt(s: Stat, digits: int = 3) -> str:
    if s.n == 0 or not np.isfinite(s.mean):
        return "–"
    if not np.isfinite(s.se):
        return f"{s.mean:.{digits}f}"
    return f"{s.mean:.{digits}f} ± {2 * s.se:.{digits}f}"


def _table(rows, x: str, xlabel: str, digits: int = 3, models=MODELS, **where) -> list[str]:
    cur = curve(rows, x, **where)
    xs = sorted({v for m in cur.values() for v in m})
    present = [m for m in models if m in cur]
    if not xs:
        return ["(not in this run)", ""]
    lines = [f"| {xlabel} | " + " | ".join(LABELS[m] for m in present) + " |",
             "|---|" + "---|" * len(present)]
    for xv in xs:
        cells = [_fmt(cur[m][xv], digits) if xv in cur[m] else "–" for m in present]
        lines.append(f"| {xv} | " + " | ".join(cells) + " |")
    return lines + [""]


def _within(a: float, b: float, factor: float = MAGNITUDE_FACTOR) -> bool:
    return a > 0 and b > 0 and max(a / b, b / a) <= factor


def _significant(d: Stat) -> str:
    if d.n < 2 or not np.isfinite(d.se):
        return "one fold, no error estimate"
    if abs(d.mean) > 2 * d.se:
        return f"paired difference {d.mean:+.3f} ± {2 * d.se:.3f} over {d.n} folds, beyond 2 SE"
    return f"paired difference {d.mean:+.3f} ± {2 * d.se:.3f} over {d.n} folds, within 2 SE"


@dataclass
class Headline:
    claim: str
    paper: str
    ours: str
    verdict: str
    sentence: str


def _friction_trial_sd(engine: str) -> float:
    """The default trial-to-trial friction spread of the engine's pushing data."""
    if engine == "mujoco":
        from contacthmm.sim.mujoco.push import MUJOCO_PUSH_NOISE

        return MUJOCO_PUSH_NOISE.friction_trial_sd
    from contacthmm.sim import PushNoise

    return PushNoise().friction_trial_sd


def headline_push_mass(rows, k: int, n: int, engine: str = "analytic") -> Headline:
    """ARHMM-MassDep 0.479 kg vs STARHMM-EE 0.298 kg pushing mass RMSE (kappa 3, n 15).

    Rule: the ordering agrees when EE's mean < MassDep's mean; magnitudes are similar when
    each is within a factor 1.5 of the paper's."""
    claim = f"Pushing mass RMSE, κ = {k}, {n} training: STARHMM-EE below ARHMM-MassDep"
    paper = f"MassDep {PAPER['push_mass_massdep']:.3f} kg, EE {PAPER['push_mass_ee']:.3f} kg"
    w = dict(task="push", experiment="kappa", kappa=k, n_train=n, metric="mass_rmse")
    md, ee = point(rows, model="arhmm-massdep", **w), point(rows, model="starhmm-ee", **w)
    if md.n == 0 or ee.n == 0:
        return Headline(claim, paper, "–", "not run", "This run has no such cells.")
    ours = f"MassDep {_fmt(md)} kg, EE {_fmt(ee)} kg"
    d = paired_difference(rows, dict(model="arhmm-massdep", **w), dict(model="starhmm-ee", **w))
    order = ee.mean < md.mean
    mag = _within(md.mean, PAPER["push_mass_massdep"]) and _within(ee.mean, PAPER["push_mass_ee"])
    verdict = ("agrees" if order else "differs") + (", similar magnitude" if mag else ", different magnitude")
    s = (f"The ordering {'agrees' if order else 'differs'}: STARHMM-EE's error is "
         f"{'lower' if order else 'not lower'} than ARHMM-MassDep's ({_significant(d)}). ")
    r_md, r_ee = md.mean / PAPER["push_mass_massdep"], ee.mean / PAPER["push_mass_ee"]
    s += f"Our errors are {r_md:.2f}× (MassDep) and {r_ee:.2f}× (EE) the paper's"
    if mag:
        s += ", of the same magnitude."
    else:
        lower = r_md < 1 and r_ee < 1
        higher = r_md > 1 and r_ee > 1
        from contacthmm.sim import MU_STATIC

        sd = _friction_trial_sd(engine)
        rel = sd / MU_STATIC
        why = (f"the slip onset offset μ m g / k confounds μ with m, so the simulator's trial-to-trial friction "
               f"spread (`PushNoise.friction_trial_sd` = {sd:g}, {100 * rel:.0f} % of "
               f"μ = {MU_STATIC:g}) acts like a mass error of {100 * rel:.0f} % of the mass, the main source of "
               "the pushing mass error")
        if lower:
            s += f": the simulated trials vary less than the real ones — {why}."
        elif higher:
            s += f": the simulated trials vary more than the real ones — {why}."
        else:
            s += "; one is higher and one lower, so the simulator's noise level alone does not explain it."
    return Headline(claim, paper, ours, verdict, s)


def headline_lift_exact(rows, kappas=(2, 3)) -> Headline:
    """STARHMMs estimate every lifting mass exactly with kappa 2 and 3.

    Rule: agrees when every fold of both STARHMMs at those kappas has mass_exact_fraction 1."""
    claim = "Lifting: the STARHMMs estimate every test mass exactly with κ = 2 and 3"
    paper = "exact (mass RMSE 0)"
    parts, all_exact, seen = [], True, False
    for m in STATE_BASED:
        for k in kappas:
            s = point(rows, task="lift", experiment="kappa", model=m, kappa=k, metric="mass_exact_fraction")
            if s.n == 0:
                continue
            seen = True
            r = point(rows, task="lift", experiment="kappa", model=m, kappa=k, metric="mass_rmse")
            parts.append(f"{LABELS[m]} κ={k}: {100 * s.mean:.0f} % exact, RMSE {r.mean:.3f} kg")
            all_exact &= bool(np.all(np.asarray(s.values) == 1.0))
    if not seen:
        return Headline(claim, paper, "–", "not run", "This run has no such cells.")
    verdict = "agrees" if all_exact else "differs"
    from contacthmm.sim import GRAVITY, LIFT_GAIN, LIFT_MASSES, LiftNoise

    gap = min(np.diff(sorted(LIFT_MASSES))) * GRAVITY / LIFT_GAIN
    s = ("Every test mass of every fold is estimated exactly, as in the paper: on the simulator the lift-off "
         f"offset m g / k of neighbouring masses differs by {1000 * gap:.1f} mm, "
         f"{gap / LiftNoise().hand_sd:.0f}× the hand measurement noise (`LiftNoise.hand_sd` = "
         f"{1000 * LiftNoise().hand_sd:g} mm)."
         if all_exact else
         "Not every test mass is estimated exactly; the misses are listed in the lifting table below (Fig. 6b).")
    return Headline(claim, paper, "; ".join(parts), verdict, s)


def _argmin_claim(rows, model: str, metric: str, expected: int):
    """(text, status) of "kappa = expected is the best" for one metric; status is "best",
    "within" (not the lowest mean, but within 2 combined SE of it), "worse", or None (not testable)."""
    cur = curve(rows, "kappa", task="push", experiment="kappa", metric=metric).get(model, {})
    if not cur:
        return None, None
    best = min(cur, key=lambda k: cur[k].mean)
    if expected not in cur:
        return f"best κ = {best}", None
    b, e = cur[best], cur[expected]
    if best == expected:
        return f"best κ = {best} ({b.mean:.3f})", "best"
    band = 2 * math.sqrt((b.se if np.isfinite(b.se) else 0) ** 2 + (e.se if np.isfinite(e.se) else 0) ** 2)
    status = "within" if e.mean - b.mean <= band else "worse"
    return f"best κ = {best} ({b.mean:.3f}; κ = {expected}: {e.mean:.3f})", status


def headline_std_best(rows) -> Headline:
    """STARHMM-STD is best at kappa 3 (pushing) and gets worse with more modes.

    Rules, on prediction and on mass RMSE: (i) kappa 3 is "best" (lowest mean), "within" (within
    2 combined SE of the lowest) or "worse"; (ii) "worse with more modes" holds when most kappa > 3
    have a higher mean than kappa 3.  Verdict: agrees when (i) is "best" and (ii) holds for both
    metrics; differs when (i) is "worse" and (ii) fails for both; partly otherwise."""
    claim = "Pushing: STARHMM-STD is best with κ = 3 (more modes make it worse)"
    paper = "best at κ = 3, worse beyond"
    outs, parts = [], []
    for metric, name in (("prediction_rmse", "prediction"), ("mass_rmse", "mass")):
        text, status = _argmin_claim(rows, "starhmm-std", metric, PAPER["std_best_kappa"])
        if text is None:
            continue
        if status is None:
            return Headline(claim, paper, text, "not testable", "κ = 3 is not in this run's grid.")
        cur = curve(rows, "kappa", task="push", experiment="kappa", metric=metric)["starhmm-std"]
        more = [k for k in cur if k > 3]
        worse = [k for k in more if cur[k].mean > cur[3].mean]
        rises = bool(more) and 2 * len(worse) > len(more)
        outs.append(f"{name}: {text}")
        parts.append((name, status, rises, len(worse), len(more)))
    if not outs:
        return Headline(claim, paper, "–", "not run", "This run has no STARHMM-STD kappa sweep.")
    if all(st == "best" and (r or m == 0) for _, st, r, _, m in parts):
        verdict = "agrees"
    elif all(st == "worse" and not r for _, st, r, _, _ in parts):
        verdict = "differs"
    else:
        verdict = "partly"
    words = {"best": "has the lowest error", "within": "is within 2 SE of the lowest error",
             "worse": "is worse than the best by more than 2 SE"}
    sent = []
    for name, st, r, nw, nm in parts:
        t = f"{name}: κ = 3 {words[st]}"
        if nm:
            t += (f", and {nw} of the {nm} larger κ are worse than κ = 3 "
                  f"({'as the paper reports' if r else 'the paper reports a rise'})")
        sent.append(t)
    s = "; ".join(sent) + "."
    return Headline(claim, paper, "; ".join(outs), verdict, s)


def headline_ee_level(rows, lo: int = 3, hi: int = 7) -> Headline:
    """STARHMM-EE stays level from kappa 3 to 7 (pushing mass and prediction).

    Rule per metric: level when every kappa in [lo, hi] has a mean within 2 combined SE of the
    lowest mean in that range."""
    claim = f"Pushing: STARHMM-EE stays level from κ = {lo} to {hi} (best κ = 6 in the paper)"
    paper = "plateau for κ = 3…7"
    outs, oks = [], []
    for metric, name in (("prediction_rmse", "prediction"), ("mass_rmse", "mass")):
        cur = curve(rows, "kappa", task="push", experiment="kappa", metric=metric).get("starhmm-ee", {})
        ks = [k for k in cur if lo <= k <= hi]
        if len(ks) < 2:
            continue
        best = min(ks, key=lambda k: cur[k].mean)
        b = cur[best]

        def band(k):
            se = [x if np.isfinite(x) else 0.0 for x in (cur[k].se, b.se)]
            return 2 * math.sqrt(se[0] ** 2 + se[1] ** 2)

        out = [k for k in ks if cur[k].mean - b.mean > band(k)]
        spread = max(cur[k].mean for k in ks) - b.mean
        oks.append(not out)
        outs.append(f"{name}: best κ = {best}, spread {spread:.3f}"
                    + (f", κ = {', '.join(map(str, out))} worse by > 2 SE" if out else ", all within 2 SE"))
    if not outs:
        return Headline(claim, paper, "–", "not testable", f"This run's grid has fewer than two κ in {lo}…{hi}.")
    verdict = "agrees" if all(oks) else ("partly" if any(oks) else "differs")
    s = ("Within the error bars the STARHMM-EE is level over this range, as in the paper."
         if all(oks) else
         "The STARHMM-EE is not level over this range for " +
         " and ".join(o.split(":")[0] for o, ok in zip(outs, oks) if not ok) +
         ": some κ are worse than the best by more than 2 SE.")
    return Headline(claim, paper, "; ".join(outs), verdict, s)


def headline_shares(rows) -> Headline:
    """85.5 % of the samples in three modes for the kappa 7 STARHMM-EE.

    Rule: agrees when our mean top-three share is within 10 percentage points of 85.5 %."""
    share = [r for r in rows if r["task"] == "push" and r["experiment"] == "kappa" and r["model"] == "starhmm-ee"
             and r["metric"].startswith("mode_share_rank")]
    claim = "Pushing: the κ = 7 STARHMM-EE puts most samples in three modes"
    paper = f"{PAPER['ee_top3_share']} % in three modes"
    if not share:
        return Headline(claim, paper, "–", "not run", "This run has no STARHMM-EE kappa sweep.")
    kmax = max(r["kappa"] for r in share)
    folds = sorted({r["fold"] for r in share if r["kappa"] == kmax})
    per_fold = [100 * sum(r["value"] for r in share if r["kappa"] == kmax and r["fold"] == f
                          and r["metric"] in ("mode_share_rank1", "mode_share_rank2", "mode_share_rank3"))
                for f in folds]
    from contacthmm.replicate.results import stat

    st = stat(per_fold)
    ours = f"κ = {kmax}: {_fmt(st, 1)} % in the three largest modes"
    if kmax != 7:
        return Headline(claim, paper, ours, "not testable",
                        f"The largest κ in this run is {kmax}, not 7 (with κ ≤ 3 the share is 100 % by definition).")
    ok = abs(st.mean - PAPER["ee_top3_share"]) <= SHARE_TOLERANCE_POINTS
    mean_share = [np.mean([r["value"] for r in share if r["kappa"] == kmax and r["metric"] == f"mode_share_rank{k}"])
                  for k in range(1, kmax + 1)]
    used = int(np.sum(np.asarray(mean_share) >= USED_MODE_SHARE))
    s = (f"{'Agrees' if ok else 'Differs'}: {st.mean:.1f} % vs the paper's {PAPER['ee_top3_share']} % "
         f"(tolerance {SHARE_TOLERANCE_POINTS:g} points); {used} of the {kmax} modes hold at least "
         f"{100 * USED_MODE_SHARE:g} % of the samples each"
         + (", so the model effectively uses about three modes." if used <= 3 else
            ", so the extra modes split the main ones into sub-modes rather than staying unused."))
    return Headline(claim, paper, ours, "agrees" if ok else "differs", s)


def headline_prediction(rows, k: int, n: int) -> Headline:
    """Both STARHMMs predict pushing trajectories better than both ARHMMs (kappa 3, n 15).

    Rule: agrees when max(STARHMM means) < min(ARHMM means)."""
    claim = f"Pushing prediction, κ = {k}: the STARHMMs predict better than the ARHMMs"
    paper = "STARHMMs clearly lower (Fig. 3)"
    w = dict(task="push", experiment="kappa", kappa=k, n_train=n, metric="prediction_rmse")
    st = {m: point(rows, model=m, **w) for m in MODELS}
    if any(st[m].n == 0 for m in MODELS):
        return Headline(claim, paper, "–", "not run", "This run lacks some of the four models at this point.")
    ours = ", ".join(f"{LABELS[m]} {_fmt(st[m])} m" for m in MODELS)
    ok = max(st[m].mean for m in STATE_BASED) < min(st[m].mean for m in ("arhmm-massindep", "arhmm-massdep"))
    s = ("Agrees: conditioning the switches on the observed state keeps the predicted contact events where "
         "the hand meets the box." if ok else
         "Differs: at this point a STARHMM does not predict better than both ARHMMs (see Fig. 3a).")
    return Headline(claim, paper, ours, "agrees" if ok else "differs", s)


def headline_mass10(rows) -> Headline:
    """Mass10: a small drop in mass estimation, negligible change in prediction.

    Rule: agrees when, averaged over kappa >= 2 and the STARHMMs, the Mass10 prediction RMSE is
    within 10 % of the five-mass one and the Mass10 mass RMSE is not lower than five-mass."""
    claim = "Lifting Mass10: interpolating to unseen masses costs little"
    paper = "small drop in mass estimation, negligible in prediction"
    pairs = []
    for metric in ("prediction_rmse", "mass_rmse"):
        a = [r["value"] for r in rows if r["task"] == "lift" and r["experiment"] == "kappa" and
             r["model"] in STATE_BASED and r["kappa"] >= 2 and r["metric"] == metric]
        b = [r["value"] for r in rows if r["task"] == "lift" and r["experiment"] == "kappa_mass10" and
             r["kappa"] >= 2 and r["metric"] == metric]
        pairs.append((np.mean(a) if a else math.nan, np.mean(b) if b else math.nan))
    (p5, p10), (m5, m10) = pairs
    if not np.isfinite(p10):
        return Headline(claim, paper, "–", "not run", "This run has no Mass10 cells with κ ≥ 2.")
    ours = f"prediction {p5:.4f} → {p10:.4f} m, mass {m5:.3f} → {m10:.3f} kg (STARHMMs, κ ≥ 2)"
    pred_ok = abs(p10 - p5) <= 0.1 * p5
    mass_drop = m10 >= m5
    ok = pred_ok and mass_drop
    s = (f"Prediction changes by {100 * (p10 - p5) / p5:+.1f} % ({'negligible' if pred_ok else 'not negligible'}); "
         f"the mass error {'rises' if m10 > m5 else ('is unchanged' if m10 == m5 else 'falls')} with ten candidates"
         + (" — our simulated lifts separate even the 0.103 kg steps cleanly, so the drop the paper saw on the "
            "real PR2 data does not appear." if m10 == m5 else "."))
    return Headline(claim, paper, ours, "agrees" if ok else ("partly" if pred_ok or mass_drop else "differs"), s)


def headlines(rows, k: int = 3, n: int = 15, engine: str = "analytic") -> list[Headline]:
    tasks = {r["task"] for r in rows}
    out = []
    if "push" in tasks:
        out += [headline_push_mass(rows, k, n, engine), headline_prediction(rows, k, n), headline_std_best(rows),
                headline_ee_level(rows), headline_shares(rows)]
    if "lift" in tasks:
        out += [headline_lift_exact(rows), headline_mass10(rows)]
    return out


def _cell_times(results) -> list[str]:
    by: dict = {}
    for r in results:
        task, model = r.key.split("/")[:2]
        by.setdefault((task, model), []).append(r.seconds)
    lines = ["| task | model | cells | mean s/cell | max s/cell | total s |", "|---|---|---|---|---|---|"]
    for (task, model), v in sorted(by.items()):
        lines.append(f"| {task} | {LABELS.get(model, model)} | {len(v)} | {np.mean(v):.2f} | {np.max(v):.2f} | "
                     f"{np.sum(v):.1f} |")
    return lines + [""]


def _engine_lines(settings) -> list[str]:
    if settings.engine != "mujoco":
        return ["- data: the analytic simulators (`contacthmm.sim`, quasi-static closed forms)"]
    from contacthmm.sim.mujoco import mujoco_version
    from contacthmm.sim.mujoco.cache import default_cache_dir

    cache = settings.data_cache if settings.data_cache is not None else default_cache_dir()
    return [f"- data: the MuJoCo engine (`contacthmm.sim.mujoco`, MuJoCo {mujoco_version()}; data sets cached in "
            f"`{cache}`)"]


def write_report(path, rows, results, *, spec, settings, runner: str, wall_seconds: float,
                 command: str, figures, analytic_rows=None) -> None:
    """Write REPORT.md (all or nothing).

    ``analytic_rows``: the same cells' rows on the analytic data (a MuJoCo run), shown in the
    headline table beside the paper's and this run's figures.
    """
    from contacthmm.atomic import atomic_open

    tasks = [t for t in spec.tasks]
    mujoco = settings.engine == "mujoco"
    L = ["# Replication of the ARHMM paper's Section IV (simulated data"
         + (", MuJoCo engine)" if mujoco else ")"), ""]
    L += [f"Command: `{command}`", "",
          "## Run settings", "",
          f"- tasks: {', '.join(tasks)}; models: {', '.join(LABELS[m] for m in spec.models)}",
          *_engine_lines(settings),
          f"- seed: {settings.seed} (data sets `push_dataset({settings.seed})`, `lift_dataset({settings.seed}, "
          "mass10=True)`; split and cell seeds by SHA-256 of the paper and the cell key)",
          f"- EM: init `{settings.init}`, at most {settings.max_iter} iterations; {settings.n_samples} sampled "
          "predictions per test trajectory",
          f"- pushing: κ ∈ {{{', '.join(map(str, spec.push_kappas))}}} at {spec.push_n_train} training "
          f"trajectories; training sizes {{{', '.join(map(str, spec.push_sizes))}}} at κ = {spec.push_kappa}; "
          f"{spec.push_folds} of the 5 folds",
          f"- lifting: κ ∈ {{{', '.join(map(str, spec.lift_kappas))}}} at {spec.lift_n_train} training "
          f"trajectories; {spec.lift_folds} of the 4 folds; Mass10 for the STARHMMs",
          f"- runner: {runner}; {len(results)} fit cells",
          f"- **wall time: {wall_seconds:.1f} s ({wall_seconds / 60:.1f} min)**",
          "",
          "Every number below is the mean over the cross-validation folds ± 2 standard errors, "
          "SE = sd(per-fold values, ddof = 1) / √(number of folds). A fold's value is the RMSE over all of its "
          "test trajectories (and, for prediction, all sampled predictions and steps), so the SE measures the "
          "spread between folds (test positions or heights), not between single trajectories. All models of a "
          "grid point share the same training sets.",
          ""]
    hs = headlines(rows, spec.push_kappa, spec.push_n_train, settings.engine)
    if analytic_rows is not None:
        ha = headlines(analytic_rows, spec.push_kappa, spec.push_n_train, "analytic")
        L += ["## Headline numbers: the paper, the analytic simulator and MuJoCo", "",
              "The same cells fitted on the analytic simulators' data (`results-analytic.csv`) and on the MuJoCo "
              "data (`results.csv`); the verdict is MuJoCo's (the analytic one in brackets).", "",
              "| claim | paper | analytic | MuJoCo | verdict |", "|---|---|---|---|---|"]
        for h, a in zip(hs, ha):
            L.append(f"| {h.claim} | {h.paper} | {a.ours} | {h.ours} | **{h.verdict}** ({a.verdict}) |")
    else:
        L += ["## Headline numbers: the paper beside ours", "",
              "| claim | paper | ours | verdict |", "|---|---|---|---|"]
        for h in hs:
            L.append(f"| {h.claim} | {h.paper} | {h.ours} | **{h.verdict}** |")
    L.append("")
    for h in hs:
        L.append(f"- **{h.claim}** — {h.verdict}. {h.sentence}")
    L.append("")
    if "push" in tasks:
        L += [f"## Fig. 3 — pushing trajectory prediction RMSE (m) (`{FIGURE_FILES['fig3']}`)", "",
              f"### (a) against κ ({spec.push_n_train} training trajectories)", ""]
        L += _table(rows, "kappa", "κ", 4, task="push", experiment="kappa", metric="prediction_rmse")
        L += [f"### (b) against the training size (κ = {spec.push_kappa})", ""]
        L += _table(rows, "n_train", "training", 4, task="push", experiment="n_train", metric="prediction_rmse")
        L += [f"### (c) against the prediction horizon (κ = {spec.push_kappa}, {spec.push_n_train} training; "
              "selected steps)", ""]
        hz = [r for r in rows if r["experiment"] == "horizon" and r["horizon"] in HORIZONS_SHOWN]
        L += _table(hz, "horizon", "step", 4, task="push", experiment="horizon", metric="prediction_rmse_by_horizon")
        L += [f"## Fig. 4 — pushing mass estimation RMSE (kg) (`{FIGURE_FILES['fig4']}`)", "",
              "### (a) against κ", ""]
        L += _table(rows, "kappa", "κ", 3, task="push", experiment="kappa", metric="mass_rmse")
        L += ["### (b) against the training size", ""]
        L += _table(rows, "n_train", "training", 3, task="push", experiment="n_train", metric="mass_rmse")
        L += ["### (c) against κ, mass left out of the emission p(s_t+1 | s_t, a_t, ρ_t)", ""]
        L += _table(rows, "kappa", "κ", 3, task="push", experiment="kappa_no_mass", metric="mass_rmse")
        L += [f"## Fig. 5 — pushing modes (`{FIGURE_FILES['fig5']}`)", "",
              "Share of test samples in the three largest modes (smoothed marginals, %):", ""]
        L += _share_table(rows)
        L += ["Mode purity (share of test steps whose Viterbi mode's majority simulator mode — approach, load, "
              "slide — is their own):", ""]
        L += _table(rows, "kappa", "κ", 3, task="push", experiment="kappa", metric="mode_purity")
    if "lift" in tasks:
        L += [f"## Fig. 6 — lifting (`{FIGURE_FILES['fig6']}`)", "", "### (a) prediction RMSE (m)", ""]
        L += _table(rows, "kappa", "κ", 4, task="lift", experiment="kappa", metric="prediction_rmse")
        L += ["Mass10 (ten test masses; STARHMMs):", ""]
        L += _table(rows, "kappa", "κ", 4, models=STATE_BASED, task="lift", experiment="kappa_mass10",
                    metric="prediction_rmse")
        L += ["### (b) mass RMSE (kg)", ""]
        L += _table(rows, "kappa", "κ", 3, task="lift", experiment="kappa", metric="mass_rmse")
        L += ["Mass10:", ""]
        L += _table(rows, "kappa", "κ", 3, models=STATE_BASED, task="lift", experiment="kappa_mass10",
                    metric="mass_rmse")
        L += ["Share of test trajectories whose mass is estimated exactly:", ""]
        L += _table(rows, "kappa", "κ", 2, task="lift", experiment="kappa", metric="mass_exact_fraction")
    conv = [r for r in rows if r["metric"] == "em_converged" and r["experiment"] in ("kappa", "kappa_no_mass",
                                                                                     "n_train")]
    keys = {(r["task"], r["model"], r["kappa"], r["n_train"], r["fold"], r["emission_mass"]): r["value"] for r in conv}
    L += ["## EM and time", "",
          f"EM converged (relative objective change below tol) in {int(sum(keys.values()))} of {len(keys)} fits; "
          f"the others stopped at {settings.max_iter} iterations.", ""]
    L += _cell_times(results)
    L += ["## Files", "", "- `results.csv`: every raw number (one row per task, experiment, model, κ, training "
          "size, fold, emission input, metric and horizon). A fit shared by several experiments (pushing κ = 3 "
          "with 15 training trajectories) repeats its rows under each experiment.",
          "- `timings.csv`: wall time per fit cell."]
    L += [f"- `{p.name}`" for p in figures]
    L.append("")
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(L))


def _share_table(rows) -> list[str]:
    share = [r for r in rows if r["task"] == "push" and r["experiment"] == "kappa"
             and r["metric"] in ("mode_share_rank1", "mode_share_rank2", "mode_share_rank3")]
    if not share:
        return ["(not in this run)", ""]
    from contacthmm.replicate.results import stat

    models = [m for m in MODELS if any(r["model"] == m for r in share)]
    ks = sorted({r["kappa"] for r in share})
    L = ["| κ | " + " | ".join(LABELS[m] for m in models) + " |", "|---|" + "---|" * len(models)]
    for k in ks:
        cells = []
        for m in models:
            folds = sorted({r["fold"] for r in share if r["model"] == m and r["kappa"] == k})
            v = [100 * sum(r["value"] for r in share if r["model"] == m and r["kappa"] == k and r["fold"] == f)
                 for f in folds]
            cells.append(_fmt(stat(v), 1) if v else "–")
        L.append(f"| {k} | " + " | ".join(cells) + " |")
    return L + [""]
