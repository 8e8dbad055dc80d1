"""Plots of a :class:`~contacthmm.inference.segmentation.Segmentation` over the trajectories.

Per trajectory, one panel of the state and command traces with the Viterbi mode as background
colour, a stacked band of the smoothed mode posteriors underneath and, when the true modes are
known, a strip of the true modes (coloured as the mode matched to each label; labels no mode
is matched to in grey).  Mode k has the colour :func:`mode_color` (k) in every panel and every
plot, and its number is the one ``contacthmm info`` prints.  Every trace has its own colour and
its own line style (states solid, dash-dotted, ...; commands dashed, dotted, ...), so that hand
and box are told apart also in grey print.  The x axis is in seconds when the trajectories carry
their sample times (an attribute ``times``, seconds per row), else in steps.
"""

from __future__ import annotations

import numpy as np

#: Colour of a true label that no mode is matched to.
UNMATCHED_COLOR = "#bdbdbd"

#: Opacity of the Viterbi-mode background behind the traces (the traces stay readable).
BACKGROUND_ALPHA = 0.25

#: Trace colours: dark, and none of them a mode colour (tab10), so that no trace is mistaken for
#: a mode and every trace stands out on the light mode backgrounds.
TRACE_COLORS = ("black", "#b35806", "#542788", "#01665e", "#8e0152")

#: Line styles of the traces, in order: states (or inputs) cycle through the first list,
#: commands (or outputs) through the second.
STATE_STYLES = ("-", "-.", (0, (6, 2, 1, 2, 1, 2)), (0, (8, 3)))
COMMAND_STYLES = ("--", ":", (0, (3, 1, 1, 1)), (0, (1, 3)))

#: Trajectories plotted when none are chosen (a figure of a thousand panels helps no one).
DEFAULT_MAX_TRAJECTORIES = 6


def mode_color(k: int) -> str:
    """The colour of mode ``k`` (matplotlib's tab10 cycle, then tab20 beyond ten modes)."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    cmap = colormaps["tab10"] if k < 10 else colormaps["tab20"]
    return to_hex(cmap(k % cmap.N))


def default_indices(trajectories, limit: int = DEFAULT_MAX_TRAJECTORIES) -> list[int]:
    """The trajectories a plot shows when none are chosen.

    One per mass when the trajectories have at least two distinct masses (the first trajectory
    of each mass, lightest first; with more than ``limit`` masses, ``limit`` of them spread from
    the lightest to the heaviest), so that the plot shows how the modes change with the mass;
    otherwise ``limit`` trajectories spread evenly over the set.
    """
    trajs = list(trajectories)
    first: dict = {}
    for i, t in enumerate(trajs):
        m = getattr(t, "mass", None)
        if m is not None:
            first.setdefault(float(m), i)
    return pick_indices(first, len(trajs), limit)


def pick_indices(first: dict, n: int, limit: int = DEFAULT_MAX_TRAJECTORIES) -> list[int]:
    """:func:`default_indices` from ``first`` (mass -> index of the first trajectory of that
    mass) and the number ``n`` of trajectories: what a streamed segmentation keeps of its chunks."""
    if len(first) >= 2:
        masses = sorted(first)
        pick = np.unique(np.round(np.linspace(0, len(masses) - 1, min(limit, len(masses)))).astype(int))
        return [first[masses[j]] for j in pick]
    return sorted(set(np.round(np.linspace(0, n - 1, min(limit, n))).astype(int).tolist()))


def time_axis(traj) -> tuple[np.ndarray, str]:
    """x values of the rows of ``traj`` and the axis label: its ``times`` (seconds) when it has
    them (``getattr(traj, "times", None)``), else the row numbers 0..N ("step")."""
    times = getattr(traj, "times", None)
    if times is not None:
        t = np.asarray(times, float).reshape(-1)
        if t.size == len(traj) and t.size > 1 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0):
            return t, "time (s)"
    return np.arange(len(traj), dtype=float), "step"


def _edges(x: np.ndarray) -> np.ndarray:
    """Edges around each x value, half-way to its neighbours (k - 0.5, k + 0.5 for x = 0, 1, ...)."""
    if len(x) == 1:
        return np.array([x[0] - 0.5, x[0] + 0.5])
    mid = 0.5 * (x[1:] + x[:-1])
    return np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])


def _spans(ax, path: np.ndarray, edges: np.ndarray, colors, alpha: float):
    from contacthmm.inference.segmentation import phases_of

    for p in phases_of(path):
        ax.axvspan(edges[p.start], edges[p.end + 1], color=colors[p.mode], alpha=alpha, lw=0)


def _traces(t):
    """(label, values, line style) of every trace: states / inputs first, commands / outputs next."""
    if hasattr(t, "input_names"):  # a Demonstration
        first = [(f"input:{n}", t.inputs[:, d]) for d, n in enumerate(t.input_names)]
        second = [(f"output:{n}", t.outputs[:, d]) for d, n in enumerate(t.output_names)]
    else:
        first = [(f"state:{n}", t.states[:, d]) for d, n in enumerate(t.state_names)]
        second = [(f"command:{n}", t.commands[:, d]) for d, n in enumerate(t.command_names)]
    return ([(label, v, STATE_STYLES[d % len(STATE_STYLES)]) for d, (label, v) in enumerate(first)]
            + [(label, v, COMMAND_STYLES[d % len(COMMAND_STYLES)]) for d, (label, v) in enumerate(second)])


def _label_text(label: str) -> str:
    """A true label as the strip writes it: ``true 2`` for a number, the label itself otherwise."""
    return f"true {label}" if label.lstrip("-").isdigit() else label


def legend_labels(seg) -> list[str]:
    """The mode legend: ``mode k``, and ``mode k (true <label>)`` for a mode matched to a true label."""
    out = []
    for k in range(seg.n_modes):
        lab = seg.mapping.get(k) if seg.true_modes is not None and seg.mapping else None
        out.append(f"mode {k}" + ("" if lab is None else f" (true {lab})"))
    return out


def plot_segmentation(seg, trajectories, indices=None, *, title: str | None = None):
    """One column of panels per trajectory: traces over Viterbi background, posterior band, true modes.

    Parameters
    ----------
    seg : Segmentation
        Of ``trajectories`` (same order).
    trajectories : TrajectorySet or list of Trajectory, or a DemonstrationSet
        For demonstrations the traces are the inputs and outputs.
    indices : int sequence, optional
        Which trajectories to draw (default: :func:`default_indices`, one per mass).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        Axes per trajectory, top to bottom: traces (one line per state, then per command, each
        with its own colour and line style, over rows 0..N), the posterior stackplot (one filled
        band per mode, steps 0..N-1) and, with true modes, the true-mode strip.  The x axis is in
        seconds when the trajectories have ``times`` (:func:`time_axis`), else in steps.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    trajs = list(trajectories)
    if indices is None:
        indices = default_indices(trajs)
    indices = list(indices)
    K = seg.n_modes
    colors = [mode_color(k) for k in range(K)]
    with_true = seg.true_modes is not None
    per = 3 if with_true else 2
    ratios = ([3, 1, 0.35] if with_true else [3, 1]) * len(indices)
    fig = Figure(figsize=(9, (2.6 + (0.4 if with_true else 0)) * len(indices) + 0.6), layout="constrained")
    axes = fig.subplots(per * len(indices), 1, gridspec_kw={"height_ratios": ratios}, squeeze=False)[:, 0]
    label_color = {}
    if with_true:
        label_color = {lab: colors[k] for k, lab in seg.mapping.items()}
    for n, i in enumerate(indices):
        t = trajs[i]
        ax, band = axes[per * n], axes[per * n + 1]
        path, P = seg.viterbi[i], seg.posterior[i]
        x, xlabel = time_axis(t)
        edges = _edges(x)
        _spans(ax, path, edges, colors, BACKGROUND_ALPHA)
        for d, (label, values, style) in enumerate(_traces(t)):
            ax.plot(x, values, linestyle=style, color=TRACE_COLORS[d % len(TRACE_COLORS)], lw=1.6, label=label)
        ax.set_ylabel("value" if hasattr(t, "input_names") else "position (m)")
        mass = getattr(t, "mass", None)
        ax.set_title(f"{seg.ids[i]}" + (f", mass {mass:g} kg" if mass is not None else ""), loc="left", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", ncols=2)
        band.stackplot(x[:len(path)], P.T, colors=colors, step="mid", linewidth=0)
        band.set_ylim(0, 1)
        band.set_ylabel("p(mode)")
        for a in (ax, band):
            a.set_xlim(edges[0], edges[-1])
        if with_true:
            strip = axes[per * n + 2]
            true = seg.true_modes[i]
            starts = np.concatenate([[0], np.flatnonzero(true[1:] != true[:-1]) + 1])
            ends = np.concatenate([starts[1:] - 1, [len(true) - 1]])
            for s, e in zip(starts, ends):
                strip.axvspan(edges[s], edges[e + 1], color=label_color.get(str(true[s]), UNMATCHED_COLOR), lw=0)
                strip.text(0.5 * (edges[s] + edges[e + 1]), 0.5, _label_text(str(true[s])), ha="center",
                           va="center", fontsize=7)
            strip.set_xlim(edges[0], edges[-1])
            strip.set_yticks([])
            strip.set_ylabel("true", rotation=0, ha="right", va="center", fontsize=8)
        axes[per * n + per - 1].set_xlabel(xlabel)
    handles = [Patch(color=colors[k], label=text) for k, text in enumerate(legend_labels(seg))]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(K, 6), fontsize=8)
    head = title or f"Viterbi modes (background) and posteriors (band), {K} modes"
    if seg.agreement is not None:
        head += f"; agreement with the true modes {seg.agreement:.3f}"
    fig.suptitle(head, fontsize=10)
    return fig


def save_figure(fig, path) -> None:
    """Write ``fig`` as PNG, all-or-nothing."""
    from contacthmm.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
