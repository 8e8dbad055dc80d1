"""Per-episode tables: values known per trial (mass, labels, split) joined to imported trajectories.

A table is a UTF-8 CSV file with one row per episode (``docs/importing.md``, "Per-episode
tables"):

* the key, exactly one of ``episode`` (the trajectory id as imported: ``episode_000003`` or
  just ``3`` for LeRobot, ``demo_3`` for robomimic, the bag's episode id for bags) or ``source``
  (the file an episode came from: a bag's file or folder name, ``trial_017.bag``; every
  episode of that source gets the row);
* ``mass`` (optional): kg, a decimal number >= 0, blank when unknown;
* any other column ``<name>`` or ``meta:<name>``: a per-episode label, the trajectory's
  constant ``meta:<name>`` (e.g. ``split``, ``material``).

Every trajectory needs exactly one row and every row must match a trajectory; anything else
is a :class:`~contacthmm.errors.DataError` naming the table, the line and what to do.
"""

from __future__ import annotations

import codecs
import csv
import io
import os
import re
from pathlib import Path

import numpy as np

from contacthmm.data.csv_format import BYTE_ORDER_MARK
from contacthmm.data.trajectory import NAME_RE, TrajectorySet
from contacthmm.errors import DataError

__all__ = ["KEY_COLUMNS", "join_episodes", "episode_sources"]

#: The key columns a table may have (exactly one).
KEY_COLUMNS = ("episode", "source")
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_LEROBOT_ID = re.compile(r"^episode_([0-9]+)$")


def _read_rows(path) -> tuple[list[str], list[tuple[int, list[str]]], str]:
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"cannot read the episode table {name}: no such file") from None
    except OSError as exc:
        raise DataError(f"cannot read the episode table {name}: {exc.strerror or exc}") from None
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8").removeprefix(BYTE_ORDER_MARK)
    except UnicodeDecodeError:
        raise DataError(f"{name}: the episode table is not UTF-8; save it as UTF-8 CSV") from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    header, rows = None, []
    try:
        for row in reader:
            if not row or all(c.strip() == "" for c in row):
                continue
            if header is None:
                header = [c.strip() for c in row]
                continue
            if len(row) != len(header):
                raise DataError(f"{name}, line {reader.line_num}: the row has {len(row)} fields, the header has "
                                f"{len(header)}; give every row one field per column (blank when unknown)")
            rows.append((reader.line_num, [c.strip() for c in row]))
    except csv.Error as exc:
        raise DataError(f"{name}, line {reader.line_num}: not valid CSV ({exc}); check the quotes") from None
    if header is None:
        raise DataError(f"{name}: the episode table is empty; write a header (episode,mass,...) and one row per "
                        "episode")
    return header, rows, name


def _columns(header: list[str], name: str):
    keys = [c for c in header if c in KEY_COLUMNS]
    if len(keys) != 1:
        found = " and ".join(repr(k) for k in keys) if keys else "neither"
        raise DataError(f"{name}, line 1: the table needs exactly one key column, 'episode' (the trajectory id) "
                        f"or 'source' (the file an episode came from); it has {found}")
    values: dict[str, int] = {}
    mass = None
    for i, col in enumerate(header):
        if col in KEY_COLUMNS:
            continue
        if col == "mass":
            mass = i
            continue
        meta = col[len("meta:"):] if col.startswith("meta:") else col
        if not NAME_RE.match(meta):
            raise DataError(f"{name}, line 1: column {col!r} is not a label name ([A-Za-z_][A-Za-z0-9_]*, optionally "
                            "after 'meta:'); rename it")
        if meta in values:
            raise DataError(f"{name}, line 1: the label {meta!r} is given twice (as {meta!r} and 'meta:{meta}'); "
                            "keep one column")
        values[meta] = i
    return keys[0], header.index(keys[0]), mass, values


def _mass(cell: str, name: str, line: int):
    if cell == "":
        return None
    if not _NUMBER_RE.fullmatch(cell) or not np.isfinite(float(cell)):
        raise DataError(f"{name}, line {line}: mass is {cell!r}, not a decimal number of kg (like 0.5); fix the cell "
                        "or leave it blank when unknown")
    value = float(cell)
    if value < 0:
        raise DataError(f"{name}, line {line}: mass is {cell} kg, negative; a mass is >= 0 kg")
    return value


def join_episodes(data, table: str | os.PathLike, *, source_of: dict | None = None) -> TrajectorySet:
    """The trajectories with the values of a per-episode table joined to them.

    Parameters
    ----------
    data : TrajectorySet
        Imported trajectories.
    table : str or path-like
        The table (CSV, see the module docstring).
    source_of : dict str -> str, optional
        Trajectory id -> the name of the file it came from (:func:`episode_sources`); needed for
        a ``source`` key.

    Returns
    -------
    TrajectorySet
        The same trajectories, in the same order, with ``mass`` set from the table's ``mass``
        column and one constant ``meta:<name>`` per label column.

    Raises
    ------
    DataError
        An unreadable table, a missing or doubled key column, an unknown or repeated key, an
        episode without a row, a bad mass, a mass also given by the import map, or a label that
        the map already gives.
    """
    data = data if isinstance(data, TrajectorySet) else TrajectorySet(data)
    header, rows, name = _read_rows(table)
    key, i_key, i_mass, labels = _columns(header, name)
    ids = data.ids
    if key == "episode":
        groups = {tid: [tid] for tid in ids}
        for tid in ids:  # LeRobot's episode_000003 may be written 3
            match = _LEROBOT_ID.match(tid)
            if match:
                groups.setdefault(str(int(match[1])), [tid])
        what = "trajectory id"
    else:
        if source_of is None:
            raise DataError(f"{name}: a 'source' key needs to know which file every episode came from; key the table "
                            "by 'episode' (the trajectory id) instead")
        groups: dict[str, list[str]] = {}
        for tid in ids:
            src = source_of[tid]
            groups.setdefault(src, []).append(tid)
            stem = _stem(src)
            if stem != src:
                groups.setdefault(stem, groups[src])
        what = "source file"
    row_of: dict[str, tuple[int, list[str]]] = {}
    for line, row in rows:
        k = row[i_key]
        if k == "":
            raise DataError(f"{name}, line {line}: the {key} is blank; give every row the {what} it is about")
        if k not in groups:
            known = sorted(groups)
            shown = ", ".join(known[:5]) + (", ..." if len(known) > 5 else "")
            raise DataError(f"{name}, line {line}: {key} {k!r} is not an imported {what} (the import has {shown}); "
                            "fix the key or drop the row")
        for tid in groups[k]:
            if tid in row_of:
                raise DataError(f"{name}, line {line}: {key} {k!r} gives trajectory {tid!r} a second row (the first is "
                                f"line {row_of[tid][0]}); one row per episode")
            row_of[tid] = (line, row)
    missing = [tid for tid in ids if tid not in row_of]
    if missing:
        shown = ", ".join(repr(m) for m in missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise DataError(f"{name}: {len(missing)} imported episode(s) have no row: {shown}; add a row for every "
                        f"episode (keyed by {what})")
    if i_mass is not None:
        given = [t.id for t in data if t.mass is not None]
        if given:
            raise DataError(f"{name}: the table has a mass column but the import map's [mass] already gives the mass "
                            f"(of {given[0]!r}, ...); drop one of them")
    clash = sorted(set(labels) & set(data.meta_names))
    if clash:
        raise DataError(f"{name}: the label {clash[0]!r} is also a [meta] entry of the import map; rename one of them")
    out = []
    for t in data:
        line, row = row_of[t.id]
        meta = dict(t.meta)
        meta.update({label: np.full(len(t), row[i]) for label, i in labels.items()})
        mass = t.mass if i_mass is None else _mass(row[i_mass], name, line)
        out.append(t.replace(mass=mass, meta=meta))
    return TrajectorySet(out)


def _stem(source: str) -> str:
    for suffix in (".bag", ".mcap", ".db3", ".hdf5", ".h5"):
        if source.endswith(suffix):
            return source[: -len(suffix)]
    return source


def episode_sources(fmt: str, sources, data) -> dict[str, str]:
    """Trajectory id -> the name of the source file or folder it was imported from.

    Parameters
    ----------
    fmt : {"lerobot", "robomimic", "rosbag"}
    sources : sequence of path-like
        What was given to the reader (one dataset folder or file; the bags).
    data : TrajectorySet
        What the reader returned.
    """
    paths = [Path(s) for s in sources]
    if fmt != "rosbag":
        return {tid: paths[0].name for tid in data.ids}
    from contacthmm.io.rosbag import bag_episode_names

    out = {}
    names = bag_episode_names(paths)
    for tid in data.ids:
        for path, n in zip(paths, names):
            if tid == n or re.fullmatch(re.escape(n) + r"-[0-9]{3,}", tid):
                out[tid] = path.name
                break
        else:
            raise DataError(f"trajectory {tid!r} matches no bag given; key the episode table by 'episode'")
    return out
