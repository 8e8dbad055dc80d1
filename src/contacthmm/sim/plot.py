"""Plot trajectories of a data set: hand, box and desired position over time, shaded by mode."""

from __future__ import annotations

import math
import os

import numpy as np
from typing import Sequence

from contacthmm.atomic import atomic_path
from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import DataError

__all__ = ["MODE_COLOURS", "DEFAULT_MAX_PLOTTED", "plot_dataset"]

#: Background colour of each known mode (other mode names get colours of a qualitative map).
MODE_COLOURS = {
    "approach": "#cfe2f3",
    "load": "#fce5cd",
    "slide": "#d9ead3",
    "lift": "#d9ead3",
}
#: Trajectories plotted when none are named: that many, spread evenly over the set.
DEFAULT_MAX_PLOTTED = 6
# colour, style, width; the box is drawn first and wider so that the hand stays visible on it
_LINE_STYLES = {"box": ("tab:red", "-", 2.6), "hand": ("tab:blue", "-", 1.2), "desired": ("k", "--", 1.2)}


def _pick(trajset: TrajectorySet, ids: Sequence[str] | None, max_plotted: int):
    if ids is not None:
        ids = list(ids)
        if not ids:
            raise DataError("no trajectories named to plot")
        return list(trajset.select(ids))
    n = len(trajset)
    if n <= max_plotted:
        return list(trajset)
    # spread over the set, so that every mass setting of an ordered data set shows up
    idx = sorted({round(i * (n - 1) / (max_plotted - 1)) for i in range(max_plotted)})
    return [trajset[i] for i in idx]


def plot_dataset(trajset: TrajectorySet, path: str | os.PathLike, *, ids: Sequence[str] | None = None,
                 max_plotted: int = DEFAULT_MAX_PLOTTED, dpi: int = 120):
    """Write a PNG of some trajectories: one panel each, positions against time in seconds
    (the trajectory's ``times``), or against the step index for trajectories without times.

    Every state and command dimension is drawn (``desired`` dashed, ``hand`` and ``box``
    solid); when the trajectories have ``meta:mode``, the background of step t is coloured
    by the mode of row t (the mode of the step t -> t+1).

    Parameters
    ----------
    trajset : TrajectorySet
    path : str or path-like
        The PNG to write (all-or-nothing; its folder must exist).
    ids : sequence of str, optional
        Trajectories to plot; default ``max_plotted`` of them spread evenly over the set.
    max_plotted : int, default 6
    dpi : int, default 120

    Returns
    -------
    matplotlib.figure.Figure
        The figure written to ``path`` (closed for pyplot; one visible axes per trajectory,
        titled with its id, with one line per state and command dimension).
    """
    if len(trajset) == 0:
        raise DataError("the trajectory set is empty: nothing to plot")
    if max_plotted < 2:
        raise DataError(f"max_plotted must be at least 2, got {max_plotted}")
    trajs = _pick(trajset, ids, max_plotted)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    modes_seen: list[str] = []
    for t in trajs:
        if "mode" in t.meta:
            for m in t.meta["mode"]:
                if m not in modes_seen:
                    modes_seen.append(str(m))
    cmap = plt.get_cmap("Pastel2")
    colours = {}
    extra = 0
    for m in modes_seen:
        if m in MODE_COLOURS:
            colours[m] = MODE_COLOURS[m]
        else:
            colours[m] = cmap(extra % cmap.N)
            extra += 1

    ncols = min(3, len(trajs))
    nrows = math.ceil(len(trajs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows), squeeze=False)
    try:
        for ax in axes.flat[len(trajs):]:
            ax.set_visible(False)
        for ax, t in zip(axes.flat, trajs):
            steps = np.arange(len(t), dtype=float) if t.times is None else t.times
            # sample i owns the interval between the midpoints to its neighbours
            edges = np.concatenate([[1.5 * steps[0] - 0.5 * steps[1]], (steps[:-1] + steps[1:]) / 2,
                                    [1.5 * steps[-1] - 0.5 * steps[-2]]])
            if "mode" in t.meta:
                mode = t.meta["mode"]
                start = 0
                for i in range(1, len(mode) + 1):
                    if i == len(mode) or mode[i] != mode[start]:
                        ax.axvspan(edges[start], edges[i], color=colours[str(mode[start])], lw=0)
                        start = i
            known = [n for n in _LINE_STYLES if n in t.names]
            for name in known + [n for n in t.names if n not in _LINE_STYLES]:
                colour, style, width = _LINE_STYLES.get(name, (None, "-", 1.2))
                ax.plot(steps, t.value(name), style, color=colour, lw=width, label=name)
            mass = "unknown mass" if t.mass is None else f"{t.mass:g} kg"
            ax.set_title(f"{t.id} ({mass})", fontsize=9)
            ax.set_xlabel("step" if t.times is None else "time (s)")
            ax.set_ylabel("position (m)")
            ax.set_xlim(edges[0], edges[-1])
        handles, labels = axes.flat[0].get_legend_handles_labels()
        handles += [Patch(color=colours[m], label=m) for m in modes_seen]
        labels += modes_seen
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return fig
