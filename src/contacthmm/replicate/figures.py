"""The paper's figures from the tidy results (matplotlib, Agg, one PNG per figure).

- ``fig3_push_prediction.png``: pushing prediction RMSE against (a) kappa, (b) training size,
  (c) prediction horizon;
- ``fig4_push_mass.png``: pushing mass RMSE against (a) kappa, (b) training size, (c) kappa
  with the mass left out of the emission;
- ``fig5_push_modes.png``: the modes of a fitted STARHMM-STD (Viterbi) drawn over hand, box
  and desired positions of a few test trajectories, and the share of samples per mode of the
  largest-kappa STARHMM-EE;
- ``fig6_lift.png``: lifting prediction and mass RMSE against kappa (Mass10 dashed for the
  STARHMMs), and the lifting modes of a fitted model.

Error bars are mean +- 2 standard errors over the folds (see :mod:`.results`).  The four
models keep their colours in every figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contacthmm.atomic import atomic_path
from contacthmm.replicate.grid import MODELS
from contacthmm.replicate.results import curve

#: Display names of the models (the paper's).
LABELS = {"arhmm-massindep": "ARHMM-MassIndep", "arhmm-massdep": "ARHMM-MassDep",
          "starhmm-std": "STARHMM-STD", "starhmm-ee": "STARHMM-EE"}
#: One colour per model, the same in every figure.
COLORS = {"arhmm-massindep": "#7f7f7f", "arhmm-massdep": "#1f77b4", "starhmm-std": "#ff7f0e",
          "starhmm-ee": "#2ca02c"}
#: Colours of the (re-ordered) modes in the segmentation panels.
MODE_COLORS = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b2", "#937860", "#da8bc3", "#8c8c8c")

FIGURE_FILES = {"fig3": "fig3_push_prediction.png", "fig4": "fig4_push_mass.png", "fig5": "fig5_push_modes.png",
                "fig6": "fig6_lift.png"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.4")


def _curves(ax, rows, x: str, metric: str, *, models=MODELS, dodge: float = 0.0, log_x: bool = False,
            linestyle="-", label_suffix="", band: bool = False, slots=None, **where) -> bool:
    """Mean +- 2 SE against ``x`` per model (error bars, or a shaded band when ``band``).

    Series are shifted sideways by ``dodge`` (relative on a log axis) so that error bars do not
    hide each other; ``slots`` maps a model to its position among all series of the axes
    (default: its position among ``models``).  Returns False if there is nothing to draw."""
    cur = curve(rows, x, metric=metric, **where)
    present = [m for m in models if m in cur]
    if slots is None:
        slots = {m: (i, len(present)) for i, m in enumerate(present)}
    for m in present:
        pts = cur[m]
        xs = np.array(sorted(pts), float)
        mean = np.array([pts[v].mean for v in sorted(pts)])
        err = np.array([pts[v].half_width for v in sorted(pts)])
        i, n = slots[m]
        off = (i - (n - 1) / 2) * dodge
        xp = xs * (1 + off) if log_x else xs + off
        label = LABELS[m] + label_suffix
        if band:
            ax.plot(xs, mean, color=COLORS[m], linestyle=linestyle, linewidth=1.4, label=label)
            ax.fill_between(xs, mean - err, mean + err, color=COLORS[m], alpha=0.2, linewidth=0)
        else:
            ax.errorbar(xp, mean, yerr=err, color=COLORS[m], linestyle=linestyle, marker="o", markersize=3.5,
                        capsize=2.5, linewidth=1.4, label=label)
    if log_x:
        ax.set_xscale("log")
    return bool(present)


def _finish_kappa_axis(ax, rows, **where) -> None:
    ks = sorted({r["kappa"] for r in rows if all(r.get(k) == v for k, v in where.items())})
    if ks:
        ax.set_xticks(ks)


def fig3(rows, path: Path) -> Path:
    """Pushing trajectory prediction RMSE (the paper's Fig. 3)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    if _curves(ax, rows, "kappa", "prediction_rmse", dodge=0.08, task="push", experiment="kappa"):
        _finish_kappa_axis(ax, rows, task="push", experiment="kappa")
    else:
        _empty(ax, "no kappa sweep in this run")
    ax.set(xlabel="number of modes $\\kappa$", ylabel="prediction RMSE (m)", title="(a) modes")
    ax = axes[1]
    if not _curves(ax, rows, "n_train", "prediction_rmse", dodge=0.02, log_x=True, task="push",
                   experiment="n_train"):
        _empty(ax, "no training-size sweep in this run")
    else:
        ns = sorted({r["n_train"] for r in rows if r["experiment"] == "n_train"})
        ax.set_xticks(ns)
        ax.set_xticklabels([str(n) for n in ns])
        ax.minorticks_off()
    ax.set(xlabel="training trajectories", ylabel="prediction RMSE (m)", title="(b) training size")
    ax = axes[2]
    if not _curves(ax, rows, "horizon", "prediction_rmse_by_horizon", band=True, task="push",
                   experiment="horizon"):
        _empty(ax, "no horizon curve in this run")
    ax.set(xlabel="prediction step", ylabel="prediction RMSE (m)", title="(c) horizon")
    for a in axes:
        a.grid(alpha=0.3)
        a.set_ylim(bottom=0)
    _legend(fig, axes)
    fig.subplots_adjust(wspace=0.28)
    fig.suptitle("Pushing: trajectory prediction (error bars and band: $\\pm$2 SE over folds)", fontsize=11)
    _save(fig, path)
    plt.close(fig)
    return path


def _legend(fig, axes) -> None:
    handles, labels = [], []
    for a in np.ravel(axes):
        for h, lab in zip(*a.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 6), frameon=False,
                   bbox_to_anchor=(0.5, 0.0))


def fig4(rows, path: Path) -> Path:
    """Pushing mass estimation RMSE (the paper's Fig. 4)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    panels = [("kappa", "kappa", "(a) modes", "number of modes $\\kappa$"),
              ("n_train", "n_train", "(b) training size", "training trajectories"),
              ("kappa", "kappa_no_mass", "(c) modes, no mass in the emission", "number of modes $\\kappa$")]
    for ax, (x, exp, title, xlabel) in zip(axes, panels):
        log_x = x == "n_train"
        if _curves(ax, rows, x, "mass_rmse", dodge=0.02 if log_x else 0.08, log_x=log_x, task="push",
                   experiment=exp):
            vals = sorted({r[x] for r in rows if r["task"] == "push" and r["experiment"] == exp})
            ax.set_xticks(vals)
            ax.set_xticklabels([str(v) for v in vals])
            ax.minorticks_off()
        else:
            _empty(ax, f"no {exp} sweep in this run")
        ax.set(xlabel=xlabel, title=title)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(bottom=0)  # after drawing every panel: the shared top then covers all of them
    axes[0].set_ylabel("mass RMSE (kg)")
    _legend(fig, axes)
    fig.suptitle("Pushing: mass estimation (error bars $\\pm$2 SE over folds)", fontsize=11)
    _save(fig, path)
    plt.close(fig)
    return path


def mode_order(seg: dict) -> tuple[list, dict]:
    """Modes in order of first appearance along the shown trajectories, and each one's majority
    simulator mode: (order, {mode: name})."""
    first: dict = {}
    for path in seg["viterbi"]:
        for k in np.unique(path):
            t = int(np.argmax(path == k)) / max(len(path) - 1, 1)
            first.setdefault(int(k), []).append(t)
    K = seg["marginals"][0].shape[1]
    order = sorted(range(K), key=lambda k: (np.mean(first[k]) if k in first else np.inf, k))
    names = {}
    path = np.concatenate(seg["viterbi"])
    truth = np.concatenate(seg["true_modes"])
    for k in order:
        sel = truth[path == k]
        if sel.size:
            vals, counts = np.unique(sel, return_counts=True)
            names[k] = str(vals[np.argmax(counts)])
    return order, names


def _draw_segmentation(ax, seg: dict, i: int, order: list, names: dict, *, legend: bool) -> None:
    """Positions of trajectory i against the step, with the background coloured by Viterbi mode."""
    path = seg["viterbi"][i]
    rank = {k: r for r, k in enumerate(order)}
    n = len(path)
    start = 0
    for t in range(1, n + 1):
        if t == n or path[t] != path[start]:
            ax.axvspan(start - 0.5, t - 0.5, color=MODE_COLORS[rank[int(path[start])] % len(MODE_COLORS)],
                       alpha=0.18, linewidth=0)
            start = t
    steps = np.arange(seg["states"][i].shape[0])
    styles = {"hand": ("k", "-"), "box": ("#8c564b", "-"), "desired": ("0.45", "--")}
    for j, name in enumerate(seg["state_names"]):
        c, ls = styles.get(name, (None, "-"))
        ax.plot(steps, seg["states"][i][:, j], color=c, linestyle=ls, linewidth=1.3, label=name)
    for j, name in enumerate(seg["command_names"]):
        c, ls = styles.get(name, (None, "--"))
        ax.plot(steps, seg["commands"][i][:, j], color=c, linestyle=ls, linewidth=1.1, label=f"{name} (command)")
    if legend:
        import matplotlib.patches as mpatches

        h, lab = ax.get_legend_handles_labels()
        for k in order:
            if any(np.any(p == k) for p in seg["viterbi"]):
                h.append(mpatches.Patch(color=MODE_COLORS[rank[k] % len(MODE_COLORS)], alpha=0.35))
                lab.append(f"mode {rank[k] + 1}" + (f" (~{names[k]})" if k in names else ""))
        ax.legend(h, lab, fontsize=7, loc="upper left", frameon=True)


def fig5(rows, seg: dict | None, path: Path, *, share_model: str = "starhmm-ee") -> Path:
    """Pushing modes (the paper's Fig. 5) and the mode shares of Section IV-B."""
    plt = _pyplot()
    n = 3 if seg is None else len(seg["ids"])
    fig = plt.figure(figsize=(4.3 * n, 6.8))
    gs = fig.add_gridspec(2, n, height_ratios=[1.35, 1.0], hspace=0.42)
    if seg is None:
        ax = fig.add_subplot(gs[0, :])
        _empty(ax, "no segmentation cell in this run")
    else:
        order, names = mode_order(seg)
        for i in range(n):
            ax = fig.add_subplot(gs[0, i])
            _draw_segmentation(ax, seg, i, order, names, legend=i == 0)
            ax.set(title=f"{seg['ids'][i]} (m = {seg['mass'][i]:g} kg)", xlabel="step", ylabel="position (m)")
    ax = fig.add_subplot(gs[1, :])
    share_rows = [r for r in rows if r["task"] == "push" and r["experiment"] == "kappa" and r["model"] == share_model
                  and r["metric"].startswith("mode_share_rank")]
    if share_rows:
        kmax = max(r["kappa"] for r in share_rows)
        ranks = range(1, kmax + 1)
        means, errs = [], []
        for rk in ranks:
            v = np.array([r["value"] for r in share_rows if r["kappa"] == kmax and r["metric"] == f"mode_share_rank{rk}"])
            means.append(100 * v.mean())
            errs.append(200 * v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0)
        ax.bar(list(ranks), means, yerr=errs, color=COLORS[share_model], alpha=0.85, capsize=3)
        top3 = sum(means[:3])
        ax.set(xlabel="mode (sorted by share)", ylabel="share of test samples (%)", xticks=list(ranks),
               title=f"{LABELS[share_model]}, $\\kappa$ = {kmax}: the three largest modes hold {top3:.1f} % "
                     f"of the samples (paper, $\\kappa$ = 7: 85.5 %)")
        ax.grid(alpha=0.3, axis="y")
    else:
        _empty(ax, f"no {LABELS[share_model]} kappa sweep in this run")
    if seg is not None:
        fig.suptitle(f"Pushing: Viterbi modes of {seg.get('title', 'a fitted model')}", fontsize=11)
    _save(fig, path)
    plt.close(fig)
    return path


def fig6(rows, seg: dict | None, path: Path) -> Path:
    """Lifting (the paper's Fig. 6): prediction and mass RMSE against kappa, and the modes."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.9))
    fig.subplots_adjust(wspace=0.28)
    for ax, metric, ylabel, title in ((axes[0], "prediction_rmse", "prediction RMSE (m)", "(a) prediction"),
                                      (axes[1], "mass_rmse", "mass RMSE (kg)", "(b) mass estimation")):
        # six series per axes: the four models, then the two STARHMMs on Mass10
        slots = {m: (i, 6) for i, m in enumerate(MODELS)}
        ok = _curves(ax, rows, "kappa", metric, dodge=0.06, task="lift", experiment="kappa", slots=slots)
        _curves(ax, rows, "kappa", metric, dodge=0.06, task="lift", experiment="kappa_mass10",
                models=("starhmm-std", "starhmm-ee"), linestyle=":", label_suffix=" (Mass10)",
                slots={"starhmm-std": (4, 6), "starhmm-ee": (5, 6)})
        if ok:
            _finish_kappa_axis(ax, rows, task="lift", experiment="kappa")
        else:
            _empty(ax, "no lifting sweep in this run")
        ax.set(xlabel="number of modes $\\kappa$", ylabel=ylabel, title=title)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    ax = axes[2]
    if seg is None:
        _empty(ax, "no segmentation cell in this run")
    else:
        order, names = mode_order(seg)
        rank = {k: r for r, k in enumerate(order)}
        for i in range(len(seg["ids"])):
            hand = seg["states"][i][:, 0]
            des = seg["commands"][i][:, 0] if seg["commands"][i].shape[1] else None
            steps = np.arange(len(hand))
            ax.plot(steps, hand, color="0.3", linewidth=0.9)
            if des is not None and i == 0:
                ax.plot(steps, des, color="0.55", linestyle="--", linewidth=1.0, label="desired (command)")
            p = seg["viterbi"][i]
            cols = [MODE_COLORS[rank[int(k)] % len(MODE_COLORS)] for k in p]
            ax.scatter(steps[:-1], hand[:-1], c=cols, s=12, zorder=3)
            ax.annotate(f"{seg['mass'][i]:g} kg", (steps[-1], hand[-1]), fontsize=7, xytext=(2, 0),
                        textcoords="offset points", va="center")
        import matplotlib.lines as mlines

        h, lab = ax.get_legend_handles_labels()
        for k in order:
            if any(np.any(p == k) for p in seg["viterbi"]):
                h.append(mlines.Line2D([], [], color=MODE_COLORS[rank[k] % len(MODE_COLORS)], marker="o",
                                       linestyle="", markersize=5))
                lab.append(f"mode {rank[k] + 1}" + (f" (~{names[k]})" if k in names else ""))
        ax.legend(h, lab, fontsize=7, loc="upper left")
        ax.set(xlabel="step", ylabel="hand height (m)", title=f"(c) modes of {seg.get('title', 'a fitted model')}")
        ax.grid(alpha=0.3)
    _legend(fig, axes[:2])
    fig.suptitle("Lifting (error bars $\\pm$2 SE over folds; dotted: Mass10, ten candidate masses)", fontsize=11)
    _save(fig, path)
    plt.close(fig)
    return path


def write_figures(rows, artifacts: dict, out: Path, tasks) -> list[Path]:
    """Every figure of the run's tasks into ``out``; returns the paths written.

    ``artifacts`` maps ``"push"`` / ``"lift"`` to the segmentation of that task (or None).
    """
    out = Path(out)
    paths = []
    if "push" in tasks:
        paths.append(fig3(rows, out / FIGURE_FILES["fig3"]))
        paths.append(fig4(rows, out / FIGURE_FILES["fig4"]))
        paths.append(fig5(rows, artifacts.get("push"), out / FIGURE_FILES["fig5"]))
    if "lift" in tasks:
        paths.append(fig6(rows, artifacts.get("lift"), out / FIGURE_FILES["fig6"]))
    return paths
