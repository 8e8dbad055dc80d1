"""Trajectories of a manipulation: observed states, commanded states, actions, mass, meta.

A trajectory with N actions has N + 1 samples (states s_1 ... s_{N+1}, actions a_1 ... a_N),
exactly as in the CSV contract (``docs/data-format.md``).  Arrays are stored
0-indexed: ``states[t]`` is s_{t+1}, ``actions[t]`` is a_{t+1}.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

from contacthmm.errors import DataError

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

#: Names that a state or command dimension may not take: ``mass`` is the word feature
#: expressions use for the object's mass (``docs/data-format.md``, "Transition features").
RESERVED_NAMES = frozenset({"mass"})


def _as_2d(values, rows: int | None, what: str, traj_id: str) -> np.ndarray:
    # A private C-contiguous float64 copy: the trajectory never aliases the caller's array, and
    # compiled kernels get the memory layout they expect.
    try:
        arr = np.array(values, dtype=np.float64, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError(f"trajectory {traj_id!r}: {what} must be an array of numbers ({exc})") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DataError(f"trajectory {traj_id!r}: {what} must be a 2-D array (rows, dims), got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise DataError(f"trajectory {traj_id!r}: {what} has {arr.shape[0]} rows, expected {rows}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise DataError(
            f"trajectory {traj_id!r}: {what} has a non-finite value ({arr[bad[0], bad[1]]}) at row {bad[0]}, "
            f"column {bad[1]}; drop or repair the sample before building the trajectory"
        )
    return arr


def _check_names(names: Sequence[str], width: int, what: str, traj_id: str) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    if len(names) != width:
        raise DataError(f"trajectory {traj_id!r}: {len(names)} {what} names for {width} columns")
    for n in names:
        if not NAME_RE.match(n):
            raise DataError(f"trajectory {traj_id!r}: {what} name {n!r} is not of the form [A-Za-z_][A-Za-z0-9_]*")
    if len(set(names)) != len(names):
        raise DataError(f"trajectory {traj_id!r}: duplicate {what} names {names}; give every dimension its own name")
    return names


def _check_times(values, n1: int, traj_id: str) -> np.ndarray:
    """The (N+1,) sample times in seconds: finite and strictly increasing."""
    try:
        arr = np.array(values, dtype=np.float64, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError(f"trajectory {traj_id!r}: times must be an array of numbers (seconds) ({exc})") from None
    if arr.shape != (n1,):
        raise DataError(f"trajectory {traj_id!r}: times has shape {arr.shape}, expected ({n1},): one time (s) per "
                        "sample (a trajectory cut to fewer samples needs its times cut too)")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise DataError(f"trajectory {traj_id!r}: time {arr[bad[0]]} at sample {int(bad[0])} is not finite; "
                        "repair the time stamp or drop the sample")
    back = np.flatnonzero(np.diff(arr) <= 0)
    if back.size:
        i = int(back[0])
        raise DataError(f"trajectory {traj_id!r}: time goes from {arr[i]!r} s at sample {i} to {arr[i + 1]!r} s at "
                        f"sample {i + 1}; times must be strictly increasing (drop repeated samples or sort them)")
    return arr


def _same_floats(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape and bitwise-identical values (so -0.0 differs from 0.0)."""
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One manipulation trial.

    Parameters
    ----------
    id : str
        Identifier (any string without commas).
    states : array, shape (N+1, D)
        Observed, modelled state dimensions s_1 ... s_{N+1} (``state:<name>`` columns).
    state_names : sequence of str, length D
        Names of the form ``[A-Za-z_][A-Za-z0-9_]*``; ``mass`` is reserved (feature expressions
        use it for the object's mass) and may not name a state or command.
    actions : array, shape (N, A)
        Actions a_1 ... a_N (``action:<name>`` columns).
    action_names : sequence of str, length A
    commands : array, shape (N+1, C), optional
        Commanded (known) state dimensions (``command:<name>`` columns); each is advanced by
        the action of the same name: ``commands[t+1, c] = commands[t, c] + actions[t, a(c)]``.
    command_names : sequence of str, length C
    mass : float or None
        The object's mass in kg, or None when unknown.
    meta : mapping str -> array of str, shape (N+1,)
        ``meta:<name>`` columns, carried through untouched (as strings).
    times : array, shape (N+1,), optional
        The time of every sample in seconds (the ``time`` column), finite and strictly
        increasing; None when the recording gave no times.
    """

    id: str
    states: np.ndarray
    state_names: tuple[str, ...]
    actions: np.ndarray
    action_names: tuple[str, ...]
    commands: np.ndarray = field(default=None)  # type: ignore[assignment]
    command_names: tuple[str, ...] = ()
    mass: float | None = None
    meta: Mapping[str, np.ndarray] = field(default_factory=dict)
    times: np.ndarray | None = None

    def __post_init__(self):
        tid = str(self.id)
        if "," in tid or tid == "":
            raise DataError(f"trajectory id {tid!r} must be a non-empty string without commas")
        object.__setattr__(self, "id", tid)
        states = _as_2d(self.states, None, "states", tid)
        n1 = states.shape[0]
        if n1 < 2:
            raise DataError(f"trajectory {tid!r}: needs at least 2 samples (1 action), got {n1}")
        actions = _as_2d(self.actions, n1 - 1, "actions", tid)
        if self.commands is None:
            commands = np.zeros((n1, 0))
        else:
            commands = _as_2d(self.commands, n1, "commands", tid) if np.size(self.commands) else np.zeros((n1, 0))
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "commands", commands)
        object.__setattr__(self, "state_names", _check_names(self.state_names, states.shape[1], "state", tid))
        object.__setattr__(self, "action_names", _check_names(self.action_names, actions.shape[1], "action", tid))
        object.__setattr__(self, "command_names", _check_names(self.command_names, commands.shape[1], "command", tid))
        if states.shape[1] < 1:
            raise DataError(f"trajectory {tid!r}: needs at least one state dimension")
        if actions.shape[1] < 1:
            raise DataError(f"trajectory {tid!r}: needs at least one action dimension")
        clash = set(self.state_names) & set(self.command_names)
        if clash:
            raise DataError(
                f"trajectory {tid!r}: {sorted(clash)} named both as state and as command; "
                "a name must be one or the other"
            )
        reserved = RESERVED_NAMES & set(self.state_names + self.command_names)
        if reserved:
            raise DataError(
                f"trajectory {tid!r}: {sorted(reserved)[0]!r} cannot name a state or command, it is the word "
                "feature expressions use for the object's mass; rename the dimension"
            )
        missing = [c for c in self.command_names if c not in self.action_names]
        if missing:
            raise DataError(
                f"trajectory {tid!r}: command {missing[0]!r} has no action of the same name; a command is "
                "advanced by its action, so add that action or make the command a state"
            )
        if self.mass is not None:
            m = float(self.mass)
            if not np.isfinite(m) or m < 0:
                raise DataError(f"trajectory {tid!r}: mass must be a finite non-negative number, got {self.mass}")
            object.__setattr__(self, "mass", m)
        meta = {}
        for k, v in dict(self.meta).items():
            if not NAME_RE.match(str(k)):
                raise DataError(f"trajectory {tid!r}: meta name {k!r} is not of the form [A-Za-z_][A-Za-z0-9_]*")
            arr = np.asarray(v)
            if arr.ndim == 0:
                arr = np.full(n1, arr)
            arr = arr.astype(str)
            if arr.shape != (n1,):
                raise DataError(f"trajectory {tid!r}: meta {k!r} has shape {arr.shape}, expected ({n1},)")
            meta[str(k)] = arr
        object.__setattr__(self, "meta", meta)
        object.__setattr__(self, "times", None if self.times is None else _check_times(self.times, n1, tid))

    # -- shape -------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Number of actions N (the trajectory has N + 1 samples)."""
        return self.actions.shape[0]

    def __len__(self) -> int:
        return self.states.shape[0]

    # -- named access --------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """All names usable in a feature expression: state names then command names."""
        return self.state_names + self.command_names

    def value(self, name: str) -> np.ndarray:
        """The (N+1,) column of a state or command dimension, by name."""
        if name in self.state_names:
            return self.states[:, self.state_names.index(name)]
        if name in self.command_names:
            return self.commands[:, self.command_names.index(name)]
        raise DataError(
            f"trajectory {self.id!r} has no state or command named {name!r}; it has {list(self.names)}"
        )

    def action(self, name: str) -> np.ndarray:
        """The (N,) column of an action dimension, by name."""
        if name not in self.action_names:
            raise DataError(f"trajectory {self.id!r} has no action named {name!r}; it has {list(self.action_names)}")
        return self.actions[:, self.action_names.index(name)]

    def meta_value(self, name: str) -> str:
        """The value of a meta column that is constant along the trajectory."""
        if name not in self.meta:
            raise DataError(f"trajectory {self.id!r} has no meta column {name!r}; it has {sorted(self.meta)}")
        col = self.meta[name]
        if not np.all(col == col[0]):
            raise DataError(f"trajectory {self.id!r}: meta {name!r} is not constant along the trajectory")
        return str(col[0])

    def replace(self, **changes) -> "Trajectory":
        """A copy with some fields replaced (validated again)."""
        fields = dict(
            id=self.id, states=self.states, state_names=self.state_names, actions=self.actions,
            action_names=self.action_names, commands=self.commands, command_names=self.command_names,
            mass=self.mass, meta=self.meta, times=self.times,
        )
        fields.update(changes)
        return Trajectory(**fields)

    def equals(self, other: "Trajectory") -> bool:
        """True when ``other`` holds exactly the same data (bitwise-equal floats, same names,
        same mass, same meta strings).  ``==`` is identity; this is the value comparison."""
        if not isinstance(other, Trajectory):
            return False
        same_mass = (self.mass is None and other.mass is None) or (
            self.mass is not None and other.mass is not None and self.mass == other.mass
        )
        return (
            self.id == other.id
            and same_mass
            and self.state_names == other.state_names
            and self.command_names == other.command_names
            and self.action_names == other.action_names
            and _same_floats(self.states, other.states)
            and _same_floats(self.actions, other.actions)
            and _same_floats(self.commands, other.commands)
            and sorted(self.meta) == sorted(other.meta)
            and all(np.array_equal(self.meta[k], other.meta[k]) for k in self.meta)
            and (self.times is None) == (other.times is None)
            and (self.times is None or _same_floats(self.times, other.times))
        )

    def __repr__(self) -> str:
        return (f"Trajectory(id={self.id!r}, N={self.n_steps}, states={list(self.state_names)}, "
                f"commands={list(self.command_names)}, actions={list(self.action_names)}, mass={self.mass})")


class TrajectorySet(Sequence[Trajectory]):
    """An ordered collection of trajectories with unique ids and a common layout.

    All trajectories share the same state, command and action names (the layout of one CSV
    file).  Selection by id or by a meta value returns a new ``TrajectorySet``.
    """

    def __init__(self, trajectories: Iterable[Trajectory] = ()):
        trajs = list(trajectories)
        seen = set()
        for t in trajs:
            if not isinstance(t, Trajectory):
                raise DataError(f"TrajectorySet holds Trajectory objects, got {type(t).__name__}")
            if t.id in seen:
                raise DataError(f"duplicate trajectory id {t.id!r}")
            seen.add(t.id)
        if trajs:
            first = trajs[0]
            for t in trajs[1:]:
                for attr in ("state_names", "command_names", "action_names"):
                    if getattr(t, attr) != getattr(first, attr):
                        raise DataError(
                            f"trajectory {t.id!r} has {attr} {getattr(t, attr)}, but {first.id!r} has "
                            f"{getattr(first, attr)}: a set needs one layout"
                        )
        self._trajs = trajs
        self._index = {t.id: i for i, t in enumerate(trajs)}

    def __len__(self) -> int:
        return len(self._trajs)

    def __iter__(self) -> Iterator[Trajectory]:
        return iter(self._trajs)

    def __getitem__(self, key):
        if isinstance(key, slice):
            return TrajectorySet(self._trajs[key])
        if isinstance(key, str):
            if key not in self._index:
                raise KeyError(f"no trajectory with id {key!r}")
            return self._trajs[self._index[key]]
        return self._trajs[key]

    def __repr__(self) -> str:
        return f"TrajectorySet({len(self)} trajectories, states={list(self.state_names)}, masses={self.mass_settings()})"

    # -- layout --------------------------------------------------------------------------
    def _first(self) -> Trajectory:
        if not self._trajs:
            raise DataError("the trajectory set is empty")
        return self._trajs[0]

    @property
    def ids(self) -> list[str]:
        return [t.id for t in self._trajs]

    @property
    def state_names(self) -> tuple[str, ...]:
        return self._first().state_names if self._trajs else ()

    @property
    def command_names(self) -> tuple[str, ...]:
        return self._first().command_names if self._trajs else ()

    @property
    def action_names(self) -> tuple[str, ...]:
        return self._first().action_names if self._trajs else ()

    @property
    def meta_names(self) -> tuple[str, ...]:
        """Meta column names, in first-seen order over the trajectories (the union)."""
        out: dict[str, None] = {}
        for t in self._trajs:
            out.update(dict.fromkeys(t.meta))
        return tuple(out)

    @property
    def masses(self) -> np.ndarray:
        """Masses of the trajectories, NaN where unknown, shape (n_trajectories,)."""
        return np.array([np.nan if t.mass is None else t.mass for t in self._trajs], dtype=float)

    def mass_settings(self) -> list[float]:
        """The sorted distinct known masses."""
        m = self.masses
        return sorted(set(np.round(m[np.isfinite(m)], 12).tolist()))

    # -- selection -----------------------------------------------------------------------
    def select(self, ids: Iterable[str]) -> "TrajectorySet":
        """The trajectories with the given ids, in the order given."""
        out = []
        for i in ids:
            if i not in self._index:
                raise DataError(f"no trajectory with id {i!r} (the set has {len(self)} trajectories)")
            out.append(self._trajs[self._index[i]])
        return TrajectorySet(out)

    def where(self, **meta_equals) -> "TrajectorySet":
        """The trajectories whose constant meta values equal the given ones (compared as strings,
        or as numbers when both sides parse as numbers); ``mass=`` compares the mass."""
        def ok(t: Trajectory) -> bool:
            for k, v in meta_equals.items():
                if k == "mass":
                    if t.mass is None or not np.isclose(t.mass, float(v)):
                        return False
                    continue
                have = t.meta_value(k)
                try:
                    if not np.isclose(float(have), float(v)):
                        return False
                except ValueError:
                    if have != str(v):
                        return False
            return True
        return TrajectorySet([t for t in self._trajs if ok(t)])

    def equals(self, other: "TrajectorySet") -> bool:
        """True when both sets hold value-equal trajectories (``Trajectory.equals``) in the same order."""
        return len(self) == len(other) and all(a.equals(b) for a, b in zip(self, other))

    def filter(self, predicate) -> "TrajectorySet":
        """The trajectories for which ``predicate(trajectory)`` is true."""
        return TrajectorySet([t for t in self._trajs if predicate(t)])

    def __add__(self, other: "TrajectorySet") -> "TrajectorySet":
        return TrajectorySet(list(self) + list(other))

    # -- pandas --------------------------------------------------------------------------
    def to_dataframe(self):
        """The trajectories as one pandas DataFrame in the CSV contract's long format.

        Columns ``trajectory, step, [time,] mass, state:*, command:*, action:*, meta:*`` (as
        :func:`~contacthmm.data.csv_format.write_csv` orders them; ``time`` when some trajectory
        has times, NaN on the others); ``mass`` is NaN where unknown
        and the actions are NaN on each trajectory's last row (step N).
        :func:`contacthmm.data.csv_format.read_dataframe` reads it back: ``read_dataframe(s.to_dataframe())``
        equals ``s`` bit for bit.
        """
        try:
            import pandas as pd
        except ImportError:
            from contacthmm.extras import install_hint

            raise ImportError("to_dataframe needs pandas: " + install_hint("pandas")) from None
        first = self._first()
        meta_names = self.meta_names
        for t in self._trajs:
            if set(t.meta) != set(meta_names):
                raise DataError(f"trajectory {t.id!r} has meta columns {sorted(t.meta)} but the set has "
                                f"{sorted(meta_names)}; a table has one header, so give every trajectory the same ones")
        cols: dict[str, np.ndarray] = {
            "trajectory": np.concatenate([np.full(len(t), t.id, dtype=object) for t in self._trajs]),
            "step": np.concatenate([np.arange(len(t), dtype=np.int64) for t in self._trajs]),
        }
        if any(t.times is not None for t in self._trajs):
            cols["time"] = np.concatenate([np.full(len(t), np.nan) if t.times is None else t.times
                                           for t in self._trajs])
        cols["mass"] = np.concatenate([np.full(len(t), np.nan if t.mass is None else t.mass) for t in self._trajs])
        for i, n in enumerate(first.state_names):
            cols[f"state:{n}"] = np.concatenate([t.states[:, i] for t in self._trajs])
        for i, n in enumerate(first.command_names):
            cols[f"command:{n}"] = np.concatenate([t.commands[:, i] for t in self._trajs])
        for i, n in enumerate(first.action_names):
            cols[f"action:{n}"] = np.concatenate([np.append(t.actions[:, i], np.nan) for t in self._trajs])
        for n in meta_names:
            cols[f"meta:{n}"] = np.concatenate([t.meta[n].astype(object) for t in self._trajs])
        return pd.DataFrame(cols)


def trajectory_list(trajectories) -> list[Trajectory]:
    """One trajectory, or a sequence / TrajectorySet of them, as a non-empty list of Trajectory.

    Raises
    ------
    DataError
        For an empty sequence or an element that is not a Trajectory.
    """
    if isinstance(trajectories, Trajectory):
        return [trajectories]
    try:
        trajs = list(trajectories)
    except TypeError:
        raise DataError(f"expected a Trajectory or a sequence of them, got {type(trajectories).__name__}") from None
    if not trajs:
        raise DataError("no trajectories given")
    for t in trajs:
        if not isinstance(t, Trajectory):
            raise DataError(f"expected Trajectory objects, got {type(t).__name__}")
    return trajs
