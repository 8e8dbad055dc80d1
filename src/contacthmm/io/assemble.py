"""Turn a source's columns into trajectories, the same way for every format.

A reader presents its data as frames concatenated over episodes (``lengths`` frames each) and
answers, for a map entry, the (R,) column of that field (:class:`Columns`).  This module
applies the map: states and commands are the columns, a command's action is the difference
of consecutive commands, a delta action is the column without each episode's last frame, the
mass is checked constant within each episode, and the frames' times (seconds), when the reader
knows them, become the trajectories' ``time`` column.  Everything is done on whole columns.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from contacthmm.data.trajectory import RESERVED_NAMES, Trajectory, TrajectorySet
from contacthmm.errors import DataError
from contacthmm.io.mapping import EXPAND_KEY, Field, ImportMap, check_names


class Columns(Protocol):
    """What a reader offers :func:`assemble` (R = total frames over the episodes).

    A reader that knows when its frames were recorded also has ``times()``: the (R,) time of
    every frame in seconds (or None), which becomes the trajectories' ``time`` column.
    """

    source: str

    def values(self, f: Field, where: str) -> np.ndarray:
        """The (R,) column of one field (index applied, not yet scaled); numbers or strings."""

    def expand(self, name: str, where: str) -> list[tuple[str, Field]]:
        """(column name, Field) for every dimension of a field (the map's ``"*"`` entry)."""

    def episode_values(self, key: str, where: str) -> list:
        """One value of an episode attribute per episode."""


def assemble(m: ImportMap, cols: Columns, lengths, ids) -> TrajectorySet:
    """Build the trajectory set from a reader's columns.

    Parameters
    ----------
    m : ImportMap
    cols : Columns
    lengths : array of int, shape (E,)
        Frames per episode (each >= 2).
    ids : list of str, length E
        Trajectory ids.

    Returns
    -------
    TrajectorySet
        Episode e has ``lengths[e]`` samples and ``lengths[e] - 1`` actions.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    ends = np.cumsum(lengths)
    starts = ends - lengths
    short = np.flatnonzero(lengths < 2)
    if short.size:
        e = int(short[0])
        raise DataError(f"{cols.source}: episode {ids[e]!r} has {int(lengths[e])} frame(s); a trajectory needs "
                        "at least 2 (one action); drop the episode from the source")
    sections = {s: dict(getattr(m, s)) for s in ("state", "command", "action")}
    for section, names in m.expand.items():
        for feature in names:
            for name, f in cols.expand(feature, f"[{section}] {EXPAND_KEY}"):
                if section != "action" and name in RESERVED_NAMES:
                    raise m.error(f"[{section}] {EXPAND_KEY}", f"the expansion of {feature!r} gives the reserved name "
                                  f"{name!r}", f"name that dimension with its own entry, e.g. object_mass = "
                                  f"\"{f.text}\"")
                if name in sections[section]:
                    raise m.error(f"[{section}] {name}", f"is given by an entry and by the expansion of {feature!r}",
                                  "drop one of them")
                sections[section][name] = f
    check_names(m, list(sections["state"]), list(sections["command"]), list(sections["action"]))

    def numbers(section: str, name: str, f: Field) -> np.ndarray:
        where = f"[{section}] {name} = {f.text!r}"
        col = cols.values(f, where)
        if col.dtype.kind not in "biuf":
            raise m.error(where, f"the field holds {col.dtype} values, not numbers",
                          "use a numeric field, or put it under [meta]")
        col = col.astype(np.float64) * f.scale if f.scale != 1.0 else col.astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            e = int(np.searchsorted(ends, bad[0], side="right"))
            raise DataError(f"{cols.source}: {where}: value {col[bad[0]]} at frame {int(bad[0] - starts[e])} of "
                            f"episode {ids[e]!r} is not finite; repair the recording or drop the episode")
        return col

    R = int(ends[-1]) if lengths.size else 0
    keep = np.ones(R, dtype=bool)
    keep[ends - 1] = False  # the last frame of an episode has no action

    def integrated(name: str, f: Field) -> np.ndarray:
        # c_0 = start, c_t+1 = c_t + scale a_t within each episode (Field.integrate)
        deltas = numbers("command", name, f)
        if isinstance(f.start, Field):
            first = numbers("command", f"{name} start", f.start)[starts]
        else:
            first = np.full(len(ids), 0.0 if f.start is None else f.start)
        out = np.empty(R)
        for e, (s, t) in enumerate(zip(starts.tolist(), ends.tolist())):
            out[s] = first[e]
            out[s + 1:t] = first[e] + np.cumsum(deltas[s:t - 1])
        return out

    def block(section):
        names = list(sections[section])
        arr = np.empty((R, len(names)))
        for j, name in enumerate(names):
            f = sections[section][name]
            arr[:, j] = integrated(name, f) if f.integrate else numbers(section, name, f)
        return names, arr

    state_names, states = block("state")
    command_names, commands = block("command")
    action_names, deltas = block("action")
    # action of a command = its next value minus its value (within the episode)
    cmd_actions = (commands[1:] - commands[:-1])[keep[:-1]] if R else np.empty((0, len(command_names)))
    actions = np.concatenate([cmd_actions, deltas[keep]], axis=1)
    action_names = command_names + action_names

    masses = _masses(m, cols, numbers, starts, ends, ids)
    meta = _meta(m, cols, len(ids), R, lengths)
    times = cols.times() if hasattr(cols, "times") else None

    trajs = []
    astarts = starts - np.arange(len(ids))
    for e, tid in enumerate(ids):
        s, t, a = int(starts[e]), int(ends[e]), int(astarts[e])
        try:
            trajs.append(Trajectory(
                id=tid, states=states[s:t], state_names=state_names, actions=actions[a:a + t - s - 1],
                action_names=action_names, commands=commands[s:t], command_names=command_names,
                mass=masses[e], meta={k: v[s:t] for k, v in meta.items()},
                times=None if times is None else times[s:t],
            ))
        except DataError as exc:
            raise DataError(f"{cols.source}: {exc}") from None
    return TrajectorySet(trajs)


def _masses(m, cols, numbers, starts, ends, ids) -> list:
    E = len(ids)
    if m.mass_kind is None:
        return [None] * E
    if m.mass_kind == "value":
        return [m.mass] * E
    if m.mass_kind == "feature":
        col = numbers("mass", "feature", m.mass)
        lo = np.minimum.reduceat(col, starts) if E else col[:0]
        hi = np.maximum.reduceat(col, starts) if E else col[:0]
        bad = np.flatnonzero(lo != hi)
        if bad.size:
            e = int(bad[0])
            raise DataError(f"{cols.source}: [mass] feature = {m.mass.text!r}: the mass is not constant in episode "
                            f"{ids[e]!r} (from {lo[e]:.9g} to {hi[e]:.9g}); one trajectory has one object: use a "
                            "field that is constant per episode, or split the episode")
        out = lo
        if cols.values(m.mass, "[mass] feature").dtype == np.float32:
            # a float32 mass is what the recorder wrote as a decimal (0.1f is 0.100000001490116...):
            # widen it through its shortest decimal text, so 0.1f becomes the float64 0.1
            out = np.array([float(str(np.float32(v))) for v in lo])
    else:
        where = f"[mass] episode = {m.mass!r}"
        raw = cols.episode_values(m.mass, where)
        try:
            out = np.array(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(f"{cols.source}: {where}: the attribute is not a number in every episode ({raw[:3]}...); "
                            "name a numeric attribute") from None
        if out.shape != (E,):
            raise DataError(f"{cols.source}: {where}: the attribute is not one number per episode; name a scalar "
                            "attribute")
    bad = np.flatnonzero(~np.isfinite(out) | (out < 0))
    if bad.size:
        e = int(bad[0])
        raise DataError(f"{cols.source}: the mass of episode {ids[e]!r} is {out[e]}; a mass is a finite number "
                        ">= 0 kg (give [mass] value, or fix the source)")
    return [float(v) for v in out]


def _meta(m, cols, E, R, lengths) -> dict[str, np.ndarray]:
    out = {}
    for name, f in m.meta.items():
        if isinstance(f, Field):
            col = cols.values(f, f"[meta] {name} = {f.text!r}")
            if col.dtype.kind == "f" and f.scale != 1.0:
                col = col * f.scale
            out[name] = _strings(col)
        else:
            raw = cols.episode_values(f, f"[meta] {name} = 'episode:{f}'")
            per_episode = np.array([_text(v) for v in raw], dtype=str)
            out[name] = np.repeat(per_episode, lengths) if E else np.empty(R, dtype=str)
    return out


def _strings(col: np.ndarray) -> np.ndarray:
    # meta columns are mostly constant along an episode: format each distinct value once
    values, inverse = np.unique(col, return_inverse=True)
    if col.dtype.kind in "SO":
        return np.array([_text(v) for v in values], dtype=str)[inverse.ravel()]
    return values.astype(str)[inverse.ravel()]


def _text(v) -> str:
    """An episode attribute as one meta string (bytes decoded, lists joined with ';')."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, (list, tuple, np.ndarray)):
        return ";".join(_text(x) for x in v)
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def source_path(path) -> Path:
    """``path`` as a Path, or a DataError when there is nothing there."""
    p = Path(path)
    if not p.exists():
        raise DataError(f"cannot read {p}: no such file or folder")
    return p
