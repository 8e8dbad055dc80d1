"""The CSV interchange format of ``docs/data-format.md``: ``read_csv`` and ``write_csv``
(``read_csv_text`` for text, ``read_dataframe`` for the same table in a pandas DataFrame).

One row per time sample, one header row, UTF-8, comma separated.  A trajectory with N actions
has N + 1 rows, ``step`` = 0 ... N.  Columns::

    trajectory, step, [time,] mass, state:<name>..., command:<name>..., action:<name>..., meta:<name>...

``time`` (optional) is each sample's time in seconds, strictly increasing inside a trajectory.

Every broken rule raises :class:`CSVError` (a :class:`~contacthmm.errors.DataError`) whose
message names the file, the 1-based line of the file (the header is line 1), the trajectory
when there is one, the rule, and what to do.  The writer checks the text it is about to write
with the reader's own rules, so whatever ``write_csv`` writes, ``read_csv`` reads back; a
refused write leaves no file behind.
"""

from __future__ import annotations

import codecs
import contextlib
import csv
import io
import math
import os
import re
import threading
from pathlib import Path
from typing import Iterable

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.data.guard import guarded
from contacthmm.data.trajectory import NAME_RE, RESERVED_NAMES, Trajectory, TrajectorySet
from contacthmm.errors import DataError

__all__ = [
    "COMMAND_TOLERANCE",
    "LOSSLESS_FLOAT_FORMAT",
    "CSVError",
    "read_csv",
    "read_csv_text",
    "write_csv",
]

#: Largest absolute mismatch (file units) allowed between ``command:x`` at step t+1 and
#: ``command:x + action:x`` at step t; the spec fixes it at 1e-6.
COMMAND_TOLERANCE = 1e-6

#: ``float_format`` value meaning "the shortest text that reads back to the same float64"
#: (Python's ``repr``): write -> read is then bitwise lossless.
LOSSLESS_FLOAT_FORMAT = "repr"

#: Largest magnitude of a number a model accepts (a data file may hold any finite float64;
#: :func:`check_model_range` is the models' rule).  Squares of such values (1e200) and sums of
#: them over any data set stay far from float64 overflow (1.8e308), so the likelihoods,
#: covariances and regressions computed from them are finite; no physical measurement in SI
#: units comes near it.
MAX_ABS_VALUE = 1e100

REQUIRED_COLUMNS = ("trajectory", "step", "mass")
#: Columns a file may have without a prefix besides the required ones: ``time`` (seconds).
OPTIONAL_COLUMNS = ("time",)
PREFIXES = ("state", "command", "action", "meta")

# Decimal numbers only: no nan/inf, no hex, no digit-group underscores, ASCII digits only
# (Python's float() accepts all of those, the spec does not).
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_STEP_RE = re.compile(r"[0-9]+")
_NON_FINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}
_COLUMN_HELP = ("columns are trajectory, step, time (optional), mass, state:<name>, command:<name>, "
                "action:<name> and meta:<name>")


class CSVError(DataError):
    """A CSV file (or the text about to be written as one) breaks the format.

    Attributes
    ----------
    path : str
        The file.
    line : int
        1-based line of the file (the header is line 1).
    trajectory : str or None
        The trajectory concerned, None for header and file-level rules.
    rule : str
        The rule broken, e.g. ``"step goes from 3 to 5 (a gap)"``.
    fix : str
        What to do about it.
    """

    def __init__(self, path: str, line: int, rule: str, fix: str, trajectory: str | None = None,
                 *, writing: bool = False):
        self.path, self.line, self.trajectory, self.rule, self.fix = str(path), int(line), trajectory, rule, fix
        self.writing = writing
        who = "" if trajectory is None else f"trajectory {trajectory!r}: "
        if writing:
            where = f"refusing to write {path}: line {line} of the file would break the CSV format"
        else:
            where = f"{path}, line {line}"
        super().__init__(f"{where}: {who}{rule}; {fix}")


def check_model_range(trajectories, source: str | None = None) -> None:
    """Refuse a value beyond :data:`MAX_ABS_VALUE`, naming the file, trajectory, step and column.

    The CSV format holds any finite float64 losslessly; a model cannot compute with values whose
    squares overflow, so the commands that fit or use a model check their data with this first,
    and so does every model when its trajectories become a design batch
    (:meth:`contacthmm.models.design.Design.batch`).  ``source`` (a file name) starts the message
    when given.
    """
    import numpy as np

    where = f"{source}: " if source else ""
    for t in trajectories:
        if t.mass is not None and abs(t.mass) > MAX_ABS_VALUE:
            raise DataError(f"{where}trajectory {t.id!r}, column mass, is {t.mass!r}, outside the range a model "
                            f"can compute with (|x| <= {MAX_ABS_VALUE:g}); rescale the data (other units)")
        for prefix, arr, names in (("state", t.states, t.state_names), ("command", t.commands, t.command_names),
                                   ("action", t.actions, t.action_names)):
            bad = np.abs(arr) > MAX_ABS_VALUE
            if np.any(bad):
                step, col = (int(i) for i in np.argwhere(bad)[0])
                raise DataError(f"{where}trajectory {t.id!r}, step {step}, column {prefix}:{names[col]}, is "
                                f"{float(arr[step, col])!r}, outside the range a model can compute with "
                                f"(|x| <= {MAX_ABS_VALUE:g}); rescale the data (for example to other units)")


#: Longest field (characters) the CSV readers accept, so that a trajectory id or meta value of
#: any practical length round-trips.  Python's ``csv`` module stops at 131072 characters by
#: default; the readers raise its limit to this (the largest every platform's C long holds)
#: while they parse, and restore it afterwards.
MAX_FIELD_CHARS = 2**31 - 1

_field_limit_lock = threading.Lock()
_field_limit_state = {"readers": 0, "restore": 0}  # readers parsing now; the limit to restore after them


@contextlib.contextmanager
def long_fields():
    """Raise ``csv.field_size_limit`` to :data:`MAX_FIELD_CHARS` while any reader parses."""
    with _field_limit_lock:
        if _field_limit_state["readers"] == 0:
            _field_limit_state["restore"] = csv.field_size_limit(MAX_FIELD_CHARS)
        _field_limit_state["readers"] += 1
    try:
        yield
    finally:
        with _field_limit_lock:
            _field_limit_state["readers"] -= 1
            if _field_limit_state["readers"] == 0:
                csv.field_size_limit(_field_limit_state["restore"])


# --------------------------------------------------------------------------------- reading
def read_csv(path: str | os.PathLike) -> TrajectorySet:
    """Read a trajectory CSV file.

    Parameters
    ----------
    path : str or path-like
        A UTF-8 file following ``docs/data-format.md``.  Tolerated beyond the letter of
        the spec: a leading byte-order mark, CRLF line ends, empty lines (skipped), and spaces
        around numbers.  Trajectory ids and meta values are kept exactly as written.

    Returns
    -------
    TrajectorySet
        The trajectories in file order.  For a trajectory with rows 0 ... N:
        ``states`` has shape (N+1, D) in header order of the ``state:`` columns,
        ``commands`` (N+1, C), ``actions`` (N, A) (the blank last row dropped), ``mass`` a float
        or None (blank), ``meta[name]`` the (N+1,) strings of ``meta:name``, untouched.

    Raises
    ------
    CSVError
        When the file breaks a rule of the format (message: file, line, trajectory, rule, fix).
    DataError
        When the file cannot be read at all.
    """
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"cannot read {name}: no such file") from None
    except OSError as exc:
        raise DataError(f"cannot read {name}: {exc.strerror or exc}") from None
    with guarded(name, "a trajectory CSV file (docs/data-format.md)"):  # a last net: one DataError
        return read_csv_text(_decode(data, name), source=name)


#: The byte-order mark as a character: what a UTF-8 BOM decodes to.
BYTE_ORDER_MARK = "\ufeff"


#: The first bytes of binary files a CSV is mistaken for, and what to do with each.
BINARY_MAGICS = {
    b"\x93NUMPY": ("a numpy .npy array", "give the CSV text file, or an .npz archive named .npz"),
    b"PK\x03\x04": ("a zip archive (an .npz file?)", "name an .npz file .npz"),
    b"\x89HDF\r\n\x1a\n": ("an HDF5 file", "import robomimic files with `contacthmm import robomimic`"),
    b"PAR1": ("a Parquet file", "import LeRobot datasets with `contacthmm import lerobot`"),
    b"#ROSBAG": ("a ROS 1 bag", "import bags with `contacthmm import rosbag`"),
    b"\x89MCAP": ("an MCAP recording", "import bags with `contacthmm import rosbag`"),
    b"SQLite format 3\x00": ("an SQLite database (a ROS 2 bag's?)", "import bags with `contacthmm import rosbag`"),
}


def _decode(data: bytes, name: str) -> str:
    if data.startswith(codecs.BOM_UTF8):  # spreadsheets write one; it is not part of the header
        data = data[len(codecs.BOM_UTF8):]
    for magic, (kind, fix) in BINARY_MAGICS.items():
        if data.startswith(magic):
            raise CSVError(name, 1, f"the file is {kind}, not CSV text", fix)
    nul = data.find(b"\x00")
    if nul >= 0:  # no text holds one: a binary file, or one damaged on copy (csv would take it as a value)
        raise CSVError(name, data[:nul].count(b"\n") + 1, f"a NUL byte (0x00) at byte {nul}, which no text holds",
                       "give the CSV text file (a binary or damaged file is not one)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise CSVError(name, line, f"byte 0x{data[exc.start]:02x} is not valid UTF-8 (the file must be UTF-8)",
                       "save the file as UTF-8 (in a spreadsheet: 'CSV UTF-8')") from None


def read_csv_text(text: str, *, source: str = "<string>") -> TrajectorySet:
    """Parse the text of a trajectory CSV file; ``source`` names it in error messages.

    Same rules and result as :func:`read_csv`, including a leading byte-order mark (U+FEFF, text
    decoded from a file that had one) being dropped: it is not part of the header.
    """
    with long_fields():  # values of any length (the csv module's own limit is 128 KiB)
        return _parse_csv_text(text, source)


def read_dataframe(df) -> TrajectorySet:
    """Trajectories from a pandas DataFrame in the contract's long format (the table
    :meth:`TrajectorySet.to_dataframe` gives).

    One row per sample with the columns of ``docs/data-format.md`` (``trajectory``, ``step``,
    optionally ``time``, ``mass``, ``state:<name>``, ``command:<name>``, ``action:<name>``,
    ``meta:<name>``); NaN (or None) stands for a blank cell.  The index is ignored.  Every rule
    of the contract applies exactly as for a CSV file (the frame is checked by this module's
    reader), and floats are taken bit for bit: ``read_dataframe(s.to_dataframe())`` equals ``s``.

    Parameters
    ----------
    df : pandas.DataFrame

    Returns
    -------
    TrajectorySet

    Raises
    ------
    DataError
        Naming the DataFrame row (0-based position), the trajectory and the rule broken.
    """
    if not (hasattr(df, "columns") and hasattr(df, "itertuples")):
        raise DataError(f"read_dataframe needs a pandas DataFrame, got {type(df).__name__}")
    columns = [str(c) for c in df.columns]
    if len(set(columns)) != len(columns):
        raise DataError(f"the DataFrame has duplicate column names {columns}; give every column its own name")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    # a step column that turned float (e.g. after a merge) is still a count: 3.0 is step 3
    i_step = columns.index("step") if "step" in columns else -1
    for row in df.itertuples(index=False, name=None):
        cells = [_cell_text(v) for v in row]
        if i_step >= 0 and isinstance(row[i_step], (float, np.floating)) and float(row[i_step]).is_integer():
            cells[i_step] = str(int(row[i_step]))
        writer.writerow(cells)
    try:
        return read_csv_text(buf.getvalue(), source="the DataFrame")
    except CSVError as exc:
        who = "" if exc.trajectory is None else f"trajectory {exc.trajectory!r}: "
        where = "the DataFrame's columns" if exc.line <= 1 else f"DataFrame row {exc.line - 2} (0-based position)"
        raise DataError(f"{where}: {who}{exc.rule}; {exc.fix}") from None


def _cell_text(value) -> str:
    """The CSV text of one DataFrame cell: blank for None/NaN, shortest exact text for floats."""
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return "" if np.isnan(value) else repr(float(value))
    if isinstance(value, (bool, np.bool_)):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    try:
        if value != value:  # pandas.NA, NaT and other missing markers
            return ""
    except (TypeError, ValueError):
        return ""
    return str(value)


def _parse_csv_text(text: str, source: str) -> TrajectorySet:
    text = text.removeprefix(BYTE_ORDER_MARK)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    layout: _Layout | None = None
    trajectories: list[Trajectory] = []
    seen: dict[str, int] = {}  # trajectory id -> line of its first row
    pending: _Pending | None = None
    end = 0
    try:
        for row in reader:
            line, end = end + 1, reader.line_num
            if not row:  # an empty line carries no sample
                continue
            if layout is None:
                layout = _Layout(row, source)
                continue
            width = len(layout.columns)
            if len(row) <= layout.i_traj:
                raise CSVError(source, line, f"the row has {len(row)} fields, the header has {width}",
                               "every row needs one field per header column (leave unknown values blank)")
            tid = row[layout.i_traj]
            if pending is None or tid != pending.id:
                if pending is not None:
                    trajectories.append(pending.finish(layout))
                if tid == "":
                    raise CSVError(source, line, "the trajectory id is empty",
                                   "give every row the id of its trajectory")
                if "," in tid:
                    raise CSVError(source, line, f"the trajectory id {tid!r} contains a comma (quoted)",
                                   "use an id without commas, e.g. with ';' or '_' instead")
                if tid in seen:
                    raise CSVError(source, line,
                                   f"the trajectory's rows started at line {seen[tid]} and it reappears here "
                                   "after another trajectory (the rows of one trajectory must be contiguous)",
                                   "sort the file by trajectory, or give the second run its own id", tid)
                seen[tid] = line
                pending = _Pending(tid, source)
            if len(row) != width:
                raise CSVError(source, line, f"the row has {len(row)} fields, the header has {width}",
                               "every row needs one field per header column (leave unknown values blank)", tid)
            pending.add(row, line, layout)
    except csv.Error as exc:
        raise CSVError(source, reader.line_num, f"the line is not valid CSV ({exc})",
                       "check the quotes on this line") from None
    if layout is None:
        raise CSVError(source, 1, "the file is empty",
                       "a file needs a header line (trajectory,step,mass,state:...,action:...) and data rows")
    if pending is None:
        raise CSVError(source, 2, "the file has a header but no data rows",
                       "add one row per time sample below the header")
    trajectories.append(pending.finish(layout))
    return TrajectorySet(trajectories)


class _Layout:
    """The columns of a file, from its header row (line 1)."""

    def __init__(self, header: list[str], source: str):
        self.source = source
        self.columns = header
        fixed: dict[str, int] = {}
        groups: dict[str, list[tuple[str, int]]] = {p: [] for p in PREFIXES}
        seen: dict[str, int] = {}
        for i, col in enumerate(header):
            if col == "":
                self._error(f"column {i + 1} of the header is empty (a stray comma?)",
                            "remove the empty column or name it")
            if col in seen:
                self._error(f"column {col!r} appears twice in the header (columns {seen[col] + 1} and {i + 1})",
                            "every column name must be unique: remove or rename one")
            seen[col] = i
            if col in REQUIRED_COLUMNS or col in OPTIONAL_COLUMNS:
                fixed[col] = i
                continue
            prefix, colon, name = col.partition(":")
            if not colon or prefix not in PREFIXES:
                self._error(f"unknown column {col!r} ({_COLUMN_HELP})", _unknown_column_fix(col))
            if not NAME_RE.match(name):
                self._error(f"column {col!r}: the name after '{prefix}:' must match [A-Za-z_][A-Za-z0-9_]*",
                            "rename the column (letters, digits and '_', not starting with a digit)")
            groups[prefix].append((name, i))
        for col in REQUIRED_COLUMNS:
            if col not in fixed:
                extra = " (it may be blank on every row, but the column must exist)" if col == "mass" else ""
                self._error(f"the required column {col!r} is missing{extra}", f"add a {col!r} column")
        for prefix in ("state", "action"):
            if not groups[prefix]:
                self._error(f"the header has no '{prefix}:<name>' column (at least one is required)",
                            f"add the {prefix} dimensions as '{prefix}:<name>' columns")
        state_names = {n for n, _ in groups["state"]}
        action_names = {n for n, _ in groups["action"]}
        for name, _ in groups["command"]:
            if name in state_names:
                self._error(f"{name!r} is both a state and a command ('state:{name}' and 'command:{name}')",
                            "a dimension is either observed (state:) or commanded (command:); drop one")
            if name not in action_names:
                self._error(f"'command:{name}' has no 'action:{name}' column (a command is advanced by "
                            "the action that shares its name)",
                            f"add 'action:{name}', or make the column 'state:{name}' if it is observed")
        for prefix in ("state", "command"):
            for name, _ in groups[prefix]:
                if name in RESERVED_NAMES:
                    self._error(f"'{prefix}:{name}' uses the reserved name {name!r} (feature expressions "
                                "use it for the object's mass, which lives in the 'mass' column)",
                                "rename the dimension")
        self.i_traj, self.i_step, self.i_mass = fixed["trajectory"], fixed["step"], fixed["mass"]
        self.i_time = fixed.get("time")
        self.state_names = tuple(n for n, _ in groups["state"])
        self.command_names = tuple(n for n, _ in groups["command"])
        self.action_names = tuple(n for n, _ in groups["action"])
        self.meta_names = tuple(n for n, _ in groups["meta"])
        self.state_cols = [(f"state:{n}", i) for n, i in groups["state"]]
        self.command_cols = [(f"command:{n}", i) for n, i in groups["command"]]
        self.action_cols = [(f"action:{n}", i) for n, i in groups["action"]]
        self.meta_cols = [i for _, i in groups["meta"]]
        # command c is advanced by action column command_action[c]
        self.command_action = [self.action_names.index(n) for n in self.command_names]

    def _error(self, rule: str, fix: str):
        raise CSVError(self.source, 1, rule, fix)


def _show(cell: str) -> str:
    return "blank" if cell == "" else repr(cell)


def _unknown_column_fix(col: str) -> str:
    stripped = col.strip()
    if stripped != col and (stripped in REQUIRED_COLUMNS + OPTIONAL_COLUMNS or stripped.partition(":")[0] in PREFIXES):
        return f"remove the spaces around {stripped!r}"
    low = col.lower()
    if low in REQUIRED_COLUMNS or low in OPTIONAL_COLUMNS or (":" in low and low.partition(":")[0] in PREFIXES):
        return "column names and prefixes are lower case"
    if NAME_RE.match(col):
        return f"rename it 'meta:{col}' to carry it through, or remove it"
    return "rename it with one of those prefixes, or remove it"


class _Pending:
    """The rows of the trajectory being read, checked as they arrive."""

    def __init__(self, tid: str, source: str):
        self.id, self.source = tid, source
        self.rows: list[list[str]] = []
        self.lines: list[int] = []

    def _error(self, line: int, rule: str, fix: str):
        raise CSVError(self.source, line, rule, fix, self.id)

    def add(self, row: list[str], line: int, layout: _Layout):
        cell = row[layout.i_step].strip()
        expected = len(self.rows)
        if not _STEP_RE.fullmatch(cell):
            what = "blank" if cell == "" else f"{cell!r}, not a whole number"
            self._error(line, f"step is {what}", "steps are 0, 1, ..., N inside each trajectory")
        step = int(cell)
        if step != expected:
            if expected == 0:
                rule = f"the first row has step {step} (a trajectory starts at step 0)"
            elif step > expected:
                rule = f"step goes from {expected - 1} to {step} (a gap)"
            else:
                rule = f"step goes from {expected - 1} to {step} (steps must be strictly increasing by one)"
            self._error(line, rule, "number the rows 0, 1, ..., N increasing by one, or split the trajectory "
                        "at the gap into trajectories with their own ids")
        self.rows.append(row)
        self.lines.append(line)

    def _number(self, cell: str, column: str, line: int) -> float:
        text = cell.strip()
        if _NUMBER_RE.fullmatch(text):
            value = float(text)
            if math.isfinite(value):
                return value
            self._error(line, f"{column} is {text!r}, too large for a float64",
                        "rescale the column (for example to other units)")
        if text == "":
            self._error(line, f"{column} is blank where a number is required",
                        "fill in the value, or drop the sample and split the trajectory")
        if text.lower() in _NON_FINITE:
            self._error(line, f"{column} is {text!r}: numbers must be finite (nan and inf are not allowed)",
                        "repair or drop the sample (split the trajectory there if needed)")
        self._error(line, f"{column} is {text!r}, not a decimal number (like 0.05, -2 or 1e-3)",
                    "write the number with a '.' decimal point and no thousands separators")

    def finish(self, layout: _Layout) -> Trajectory:
        rows, lines, n1 = self.rows, self.lines, len(self.rows)
        if n1 < 2:
            self._error(lines[0], "the trajectory has only 1 row (at least 2 are needed: one action)",
                        "add its remaining rows or remove it")
        number = self._number
        mass = self._mass(layout)
        times = self._times(layout)
        states = np.empty((n1, len(layout.state_cols)))
        commands = np.empty((n1, len(layout.command_cols)))
        actions = np.empty((n1 - 1, len(layout.action_cols)))
        for t, (row, line) in enumerate(zip(rows, lines)):
            for k, (col, i) in enumerate(layout.state_cols):
                states[t, k] = number(row[i], col, line)
            for k, (col, i) in enumerate(layout.command_cols):
                commands[t, k] = number(row[i], col, line)
            if t < n1 - 1:
                for k, (col, i) in enumerate(layout.action_cols):
                    actions[t, k] = number(row[i], col, line)
            else:
                for col, i in layout.action_cols:
                    if row[i].strip() != "":
                        self._error(line, f"{col} is {row[i].strip()!r} on the last row (step {n1 - 1}); an "
                                    "action leads to the next row, so the last row has none",
                                    "leave the action blank on the last row of each trajectory")
        self._check_commands(layout, commands, actions)
        meta = {name: np.array([row[i] for row in rows], dtype=str)
                for name, i in zip(layout.meta_names, layout.meta_cols)}
        try:
            return Trajectory(id=self.id, states=states, state_names=layout.state_names, actions=actions,
                              action_names=layout.action_names, commands=commands,
                              command_names=layout.command_names, mass=mass, meta=meta, times=times)
        except DataError as exc:  # every rule is checked above; this keeps the file and line if one is not
            raise CSVError(self.source, lines[0], str(exc), "fix the trajectory's rows", self.id) from None

    def _mass(self, layout: _Layout) -> float | None:
        i = layout.i_mass
        first = self.rows[0][i].strip()
        mass = None if first == "" else self._number(first, "mass", self.lines[0])
        if mass is not None and mass < 0:
            self._error(self.lines[0], f"mass is {first} kg, negative", "a mass is >= 0 kg, or blank when unknown")
        for row, line in zip(self.rows, self.lines):
            cell = row[i].strip()
            if cell == first:
                continue
            if mass is None or cell == "":
                self._error(line, f"mass is {_show(cell)} here but {_show(first)} on the trajectory's first row "
                            f"(line {self.lines[0]}): the mass is either blank on every row or given on every row",
                            "write the same mass on every row of the trajectory, or leave it blank on all of them")
            if self._number(cell, "mass", line) != mass:
                self._error(line, f"mass changes inside the trajectory ({first} on line {self.lines[0]}, {cell} here)",
                            "one trajectory has one object: write the same mass on every row, or split it")
        return mass

    def _times(self, layout: _Layout) -> np.ndarray | None:
        i = layout.i_time
        if i is None:
            return None
        cells = [row[i].strip() for row in self.rows]
        blank = [c == "" for c in cells]
        if all(blank):
            return None
        if any(blank):
            k = blank.index(True) if not blank[0] else blank.index(False)
            self._error(self.lines[k], f"time is {_show(cells[k])} here but {_show(cells[0])} on the trajectory's "
                        f"first row (line {self.lines[0]}): the time is either given on every row or blank on "
                        "every row",
                        "fill in the time of every sample, or leave the column blank for the whole trajectory")
        times = np.array([self._number(c, "time", line) for c, line in zip(cells, self.lines)])
        back = np.flatnonzero(np.diff(times) <= 0)
        if back.size:
            k = int(back[0]) + 1
            self._error(self.lines[k], f"time goes from {cells[k - 1]} s (step {k - 1}) to {cells[k]} s (step {k}); "
                        "times must be strictly increasing inside a trajectory",
                        "drop repeated samples, sort the rows, or split the trajectory where its clock restarts")
        return times

    def _check_commands(self, layout: _Layout, commands: np.ndarray, actions: np.ndarray):
        for c, a in enumerate(layout.command_action):
            predicted = commands[:-1, c] + actions[:, a]
            off = np.abs(commands[1:, c] - predicted)
            bad = np.flatnonzero(off > COMMAND_TOLERANCE)
            if bad.size:
                t = int(bad[0])
                name = layout.command_names[c]
                self._error(
                    self.lines[t + 1],
                    f"command:{name} does not follow its action: it is {commands[t + 1, c]:.9g} at step {t + 1}, "
                    f"but command:{name} + action:{name} at step {t} give {predicted[t]:.9g} (off by "
                    f"{off[t]:.3g}, more than the tolerance {COMMAND_TOLERANCE:g})",
                    "fix the command or the action; a commanded value that is noisy belongs in a "
                    f"'state:{name}' column instead",
                )


# --------------------------------------------------------------------------------- writing
def write_csv(trajectories: TrajectorySet | Iterable[Trajectory], path: str | os.PathLike, *,
              float_format: str = LOSSLESS_FLOAT_FORMAT) -> Path:
    """Write trajectories as one CSV file, all-or-nothing.

    Columns are written in the order ``trajectory, step, time, mass, state:*, command:*,
    action:*, meta:*`` (names in the trajectories' order; ``time`` only when some trajectory
    has times, blank on the others, always written losslessly); the action cells of each
    trajectory's last row (step N) are blank, as is ``mass`` when it is unknown.

    Parameters
    ----------
    trajectories : TrajectorySet or iterable of Trajectory
        At least one trajectory; all with the same names and the same meta columns.
    path : str or path-like
        The file to write (its folder must exist).  It is replaced only if the whole write
        succeeds; a refused write leaves no file (and an existing file unchanged).
    float_format : str, default ``"repr"``
        ``"repr"`` (:data:`LOSSLESS_FLOAT_FORMAT`) writes the shortest decimal text that reads
        back to the identical float64, so ``read_csv(write_csv(x))`` equals ``x`` bit for bit.
        A %-format such as ``"%.9g"`` gives smaller, lossy files.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    CSVError
        When the text would not read back (for example a ``command:`` column that does not
        follow its action to within :data:`COMMAND_TOLERANCE`); nothing is written.
    DataError
        For an empty set, trajectories with different meta columns, or a bad ``float_format``;
        nothing is written.
    OutputError
        When the file cannot be written (missing or read-only folder, full disk); nothing is
        left behind.
    """
    name = str(path)
    tset = trajectories if isinstance(trajectories, TrajectorySet) else TrajectorySet(trajectories)
    if len(tset) == 0:
        raise DataError(f"refusing to write {name}: there are no trajectories (a file needs at least one)")
    fmt = _formatter(float_format, name)
    meta_names = tuple(tset[0].meta)
    for t in tset:
        if set(t.meta) != set(meta_names):
            raise DataError(
                f"refusing to write {name}: trajectory {t.id!r} has meta columns {sorted(t.meta)} but "
                f"{tset[0].id!r} has {sorted(meta_names)}; a CSV file has one header, so give every "
                "trajectory the same meta columns"
            )
    timed = any(t.times is not None for t in tset)
    header = (["trajectory", "step"] + ["time"] * timed + ["mass"] + [f"state:{n}" for n in tset.state_names]
              + [f"command:{n}" for n in tset.command_names] + [f"action:{n}" for n in tset.action_names]
              + [f"meta:{n}" for n in meta_names])
    lines = [",".join(_quote(c) for c in header)]
    n_actions = len(tset.action_names)
    for t in tset:
        tid = _quote(t.id)
        mass = "" if t.mass is None else fmt(t.mass)
        states = t.states.tolist()
        commands = t.commands.tolist()
        actions = t.actions.tolist() + [[""] * n_actions]
        fmt_actions = [[fmt(v) for v in row] for row in actions[:-1]] + [actions[-1]]
        meta = [[_quote(v) for v in t.meta[k].tolist()] for k in meta_names]
        times = ([] if not timed else [[""]] * len(t) if t.times is None
                 else [[_time_text(v)] for v in t.times.tolist()])
        for step in range(len(t)):
            lines.append(",".join([tid, str(step), *(times[step] if timed else ()), mass, *map(fmt, states[step]),
                                   *map(fmt, commands[step]),
                                   *fmt_actions[step], *(m[step] for m in meta)]))
    lines.append("")
    text = "\n".join(lines)
    try:  # whatever the project writes, it must read back: check with the reader's rules first
        read_csv_text(text, source=name)
    except CSVError as exc:
        raise CSVError(name, exc.line, exc.rule, exc.fix, exc.trajectory, writing=True) from None
    try:
        data = text.encode("utf-8")
    except UnicodeEncodeError as exc:  # e.g. a lone surrogate in a meta string
        line = text.count("\n", 0, exc.start) + 1
        raise CSVError(name, line, f"the text holds {text[exc.start]!r}, which UTF-8 cannot encode",
                       "remove the character from the trajectory id or meta value", writing=True) from None
    with atomic_open(path, "wb") as fh:  # an OSError becomes an OutputError naming ``path``
        fh.write(data)
    return Path(path)


def _time_text(v: float) -> str:
    # times are always written losslessly: a lossy float_format could merge two close samples
    return repr(v)


def _quote(field: str) -> str:
    """One CSV field: quoted (with doubled quotes) when it holds a comma, quote or line break.

    Written by hand because ``csv.writer`` leaves a lone carriage return unquoted when the
    line terminator is ``"\\n"``, which would split the row on reading.
    """
    if any(c in field for c in ',"\r\n'):
        return '"' + field.replace('"', '""') + '"'
    return field


def _formatter(float_format: str, name: str):
    if float_format == LOSSLESS_FLOAT_FORMAT:
        return float.__repr__
    try:
        sample = float_format % 0.125
    except (TypeError, ValueError):
        sample = None
    if not isinstance(sample, str) or not _NUMBER_RE.fullmatch(sample.strip()):
        raise DataError(f"refusing to write {name}: float_format {float_format!r} is not a %-format for one "
                        f"number; use {LOSSLESS_FLOAT_FORMAT!r} (lossless) or e.g. '%.9g'")
    return lambda v: float_format % v
