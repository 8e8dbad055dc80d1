"""The demonstration file format of ``docs/demonstration-format.md`` (CSV and ``.npz``).

A demonstration is a sequence of T samples of named *inputs* (what the policy observes, e.g.
tactile features) and named *outputs* (what it commands, e.g. velocities), as the LfD paper's
HMM/GMRa policy learns them.  CSV: one row per sample, one header row, UTF-8, comma separated::

    sequence, step, input:<name>..., output:<name>..., meta:<name>...

Every broken rule raises :class:`DemoFormatError` (a :class:`~contacthmm.errors.DataError`)
naming the file, the 1-based line (the header is line 1), the column when there is one, the
sequence when there is one, the rule and what to do.  The writer checks its text with the
reader's rules, so whatever is written reads back, bit for bit (floats as ``repr``).

``.npz`` (lossless, ``allow_pickle=False``): ``input_names`` (I,), ``output_names`` (O,),
``S`` (T_total, I), ``A`` (T_total, O), ``lengths`` (M,), optional ``ids`` (M,) and meta arrays
``meta_<name>`` of T_total strings.  The ``demonstrations.npz`` / ``rollouts.npz`` written by
the simulated LfD tasks follow this layout; their per-episode ``kind``, ``role`` and
``success`` and per-step ``phase`` arrays are read as meta columns.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contacthmm.atomic import atomic_open, atomic_path
from contacthmm.data.csv_format import _NON_FINITE, _NUMBER_RE, BYTE_ORDER_MARK, _decode, _quote, long_fields
from contacthmm.data.guard import guarded, read_npz
from contacthmm.data.trajectory import NAME_RE
from contacthmm.errors import DataError

__all__ = ["Demonstration", "DemonstrationSet", "DemoFormatError", "read_demos", "read_demos_csv",
           "read_demos_csv_text", "write_demos_csv", "load_demos_npz", "save_demos_npz"]

REQUIRED_COLUMNS = ("sequence", "step")
PREFIXES = ("input", "output", "meta")
_STEP_RE = re.compile(r"[0-9]+")
_COLUMN_HELP = "columns are sequence, step, input:<name>, output:<name> and meta:<name>"

#: Arrays of the simulated tasks' npz files read as meta columns: per episode (M,) or per step.
TASK_META_ARRAYS = ("kind", "role", "success", "phase")
#: The other arrays of the simulated tasks' npz files (the robot's and the sensor's records, read by
#: :func:`contacthmm.lfd.recordings.featurize_task_file`, not by :func:`load_demos_npz`).
TASK_RECORD_ARRAYS = ("position", "yaw", "centroid", "variances", "e1", "in_contact", "indentation", "object_pose",
                      "episode", "weights")
#: The arrays of the format itself (``ids`` optional).
_FORMAT_ARRAYS = ("input_names", "output_names", "S", "A", "lengths", "ids")


class DemoFormatError(DataError):
    """A demonstration file (or the text about to be written as one) breaks the format.

    Attributes
    ----------
    path : str
    line : int
        1-based line of the file (the header is line 1).
    column : str or None
    sequence : str or None
    rule, fix : str
    """

    def __init__(self, path, line: int, rule: str, fix: str, *, column: str | None = None,
                 sequence: str | None = None, writing: bool = False):
        self.path, self.line, self.column, self.sequence = str(path), int(line), column, sequence
        self.rule, self.fix, self.writing = rule, fix, writing
        where = (f"refusing to write {path}: line {line} would break the demonstration format" if writing
                 else f"{path}, line {line}")
        col = "" if column is None else f", column {column!r}"
        who = "" if sequence is None else f"sequence {sequence!r}: "
        super().__init__(f"{where}{col}: {who}{rule}; {fix}")


# --------------------------------------------------------------------------------- containers
def _names(names, what: str, sid: str) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    for n in names:
        if not NAME_RE.match(n):
            raise DataError(f"demonstration {sid!r}: {what} name {n!r} is not of the form [A-Za-z_][A-Za-z0-9_]*")
    if len(set(names)) != len(names):
        raise DataError(f"demonstration {sid!r}: duplicate {what} names {names}")
    return names


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: T samples of inputs and outputs (outputs may be absent: O = 0).

    Attributes
    ----------
    id : str
    inputs : array (T, I)
    outputs : array (T, O)
    input_names, output_names : tuples of str
    meta : dict name -> str array (T,)
    """

    id: str
    inputs: np.ndarray
    outputs: np.ndarray
    input_names: tuple
    output_names: tuple
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        sid = str(self.id)
        object.__setattr__(self, "id", sid)
        S = np.array(self.inputs, dtype=np.float64, order="C")
        A = np.array(self.outputs, dtype=np.float64, order="C")
        if S.ndim != 2 or A.ndim != 2 or S.shape[0] != A.shape[0] or S.shape[0] < 1:
            raise DataError(f"demonstration {sid!r}: inputs (T, I) and outputs (T, O) need the same T >= 1 rows, "
                            f"got {S.shape} and {A.shape}")
        for what, arr in (("inputs", S), ("outputs", A)):
            if not np.all(np.isfinite(arr)):
                t, d = np.argwhere(~np.isfinite(arr))[0]
                raise DataError(f"demonstration {sid!r}: {what} has a NaN or inf at row {t}, column {d}")
        ins = _names(self.input_names, "input", sid)
        outs = _names(self.output_names, "output", sid)
        if len(ins) != S.shape[1] or len(outs) != A.shape[1]:
            raise DataError(f"demonstration {sid!r}: {len(ins)} input and {len(outs)} output names for arrays "
                            f"of {S.shape[1]} and {A.shape[1]} columns")
        if not ins and not outs:
            raise DataError(f"demonstration {sid!r} has neither inputs nor outputs")
        both = set(ins) & set(outs)
        if both:
            raise DataError(f"demonstration {sid!r}: {sorted(both)} are both inputs and outputs")
        meta = {}
        for k, v in dict(self.meta).items():
            if not NAME_RE.match(str(k)):
                raise DataError(f"demonstration {sid!r}: meta name {k!r} is not of the form [A-Za-z_][A-Za-z0-9_]*")
            a = np.asarray(v, dtype=str)
            if a.shape != (S.shape[0],):
                raise DataError(f"demonstration {sid!r}: meta {k!r} has shape {a.shape}, expected ({S.shape[0]},)")
            meta[str(k)] = a
        for name, arr in (("inputs", S), ("outputs", A)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "input_names", ins)
        object.__setattr__(self, "output_names", outs)
        object.__setattr__(self, "meta", meta)

    def __len__(self) -> int:
        return self.inputs.shape[0]

    def columns(self, names) -> np.ndarray:
        """The (T, len(names)) array of the named input/output columns, in that order."""
        cols = []
        for n in names:
            if n in self.input_names:
                cols.append(self.inputs[:, self.input_names.index(n)])
            elif n in self.output_names:
                cols.append(self.outputs[:, self.output_names.index(n)])
            else:
                raise DataError(f"demonstration {self.id!r} has no input or output named {n!r}; it has inputs "
                                f"{list(self.input_names)} and outputs {list(self.output_names)}")
        return np.column_stack(cols) if cols else np.zeros((len(self), 0))

    def equals(self, other) -> bool:
        """Same id, names, bitwise-equal values and meta strings."""
        return (isinstance(other, Demonstration) and self.id == other.id
                and self.input_names == other.input_names and self.output_names == other.output_names
                and self.inputs.shape == other.inputs.shape and self.outputs.shape == other.outputs.shape
                and np.array_equal(self.inputs.view(np.int64), other.inputs.view(np.int64))
                and np.array_equal(self.outputs.view(np.int64), other.outputs.view(np.int64))
                and sorted(self.meta) == sorted(other.meta)
                and all(np.array_equal(self.meta[k], other.meta[k]) for k in self.meta))


class DemonstrationSet(list):
    """Demonstrations sharing their input, output and meta names (a list of :class:`Demonstration`)."""

    def __init__(self, demos=()):
        super().__init__(demos)
        if not self:
            raise DataError("no demonstrations")
        first = self[0]
        ids = set()
        for d in self:
            if not isinstance(d, Demonstration):
                raise DataError(f"expected Demonstration objects, got {type(d).__name__}")
            if (d.input_names, d.output_names) != (first.input_names, first.output_names):
                raise DataError(f"demonstration {d.id!r} has inputs {list(d.input_names)} and outputs "
                                f"{list(d.output_names)}, {first.id!r} has {list(first.input_names)} and "
                                f"{list(first.output_names)}: a set shares its columns")
            if sorted(d.meta) != sorted(first.meta):
                raise DataError(f"demonstration {d.id!r} has meta columns {sorted(d.meta)}, {first.id!r} has "
                                f"{sorted(first.meta)}: a set shares its columns")
            if d.id in ids:
                raise DataError(f"two demonstrations have the id {d.id!r}: ids must be unique")
            ids.add(d.id)

    @property
    def input_names(self) -> tuple:
        return self[0].input_names

    @property
    def output_names(self) -> tuple:
        return self[0].output_names

    @property
    def meta_names(self) -> tuple:
        return tuple(self[0].meta)

    @property
    def ids(self) -> list:
        return [d.id for d in self]

    def select(self, ids) -> "DemonstrationSet":
        by = {d.id: d for d in self}
        missing = [i for i in ids if i not in by]
        if missing:
            raise DataError(f"no demonstration with id {missing[0]!r}; the ids are {self.ids[:5]}"
                            + (" ..." if len(self) > 5 else ""))
        return DemonstrationSet([by[i] for i in ids])

    def equals(self, other) -> bool:
        return len(self) == len(other) and all(a.equals(b) for a, b in zip(self, other))


# --------------------------------------------------------------------------------- CSV reading
def read_demos_csv(path) -> DemonstrationSet:
    """Read a demonstration CSV file (rules: ``docs/demonstration-format.md``).

    Tolerated beyond the letter of the format: a leading byte-order mark, CRLF line ends, empty
    lines (skipped) and spaces around numbers.

    Raises
    ------
    DemoFormatError
        A rule is broken (file, line, column, sequence, rule, fix).
    DataError
        The file cannot be read.
    """
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"cannot read {name}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"cannot read {name}: it is a folder, expected a demonstration file") from None
    except OSError as exc:
        raise DataError(f"cannot read {name}: {exc.strerror or exc}") from None
    try:
        text = _decode(data, name)
    except DataError as exc:
        raise DemoFormatError(name, exc.line, exc.rule, exc.fix) from None
    with guarded(name, "a demonstration CSV file"):  # a last net: one DataError
        return read_demos_csv_text(text, source=name)


class _Header:
    def __init__(self, row, source):
        self.source, self.columns = source, row
        groups = {p: [] for p in PREFIXES}
        fixed, seen = {}, {}
        for i, col in enumerate(row):
            if col == "":
                self._error(f"column {i + 1} of the header is empty (a stray comma?)", "remove or name the column")
            if col in seen:
                self._error(f"column {col!r} appears twice in the header (columns {seen[col] + 1} and {i + 1})",
                            "every column name must be unique", col)
            seen[col] = i
            if col in REQUIRED_COLUMNS:
                fixed[col] = i
                continue
            prefix, colon, nm = col.partition(":")
            if not colon or prefix not in PREFIXES:
                fix = (f"rename it 'meta:{col}' to carry it through, or remove it" if NAME_RE.match(col)
                       else "rename it with one of those prefixes, or remove it")
                if col.strip() != col:
                    fix = f"remove the spaces around {col.strip()!r}"
                elif col.lower() in REQUIRED_COLUMNS or col.lower().partition(":")[0] in PREFIXES:
                    fix = "column names and prefixes are lower case"
                self._error(f"unknown column {col!r} ({_COLUMN_HELP})", fix, col)
            if not NAME_RE.match(nm):
                self._error(f"the name after '{prefix}:' must match [A-Za-z_][A-Za-z0-9_]*",
                            "rename the column (letters, digits and '_', not starting with a digit)", col)
            groups[prefix].append((nm, i))
        for col in REQUIRED_COLUMNS:
            if col not in fixed:
                self._error(f"the required column {col!r} is missing", f"add a {col!r} column")
        if not groups["input"] and not groups["output"]:
            self._error("the header has no 'input:<name>' or 'output:<name>' column",
                        "name the policy's observed columns input:<name> and its commanded ones output:<name>")
        both = {n for n, _ in groups["input"]} & {n for n, _ in groups["output"]}
        if both:
            n = sorted(both)[0]
            self._error(f"{n!r} is both an input and an output", "a column is observed or commanded: drop one",
                        f"output:{n}")
        self.i_seq, self.i_step = fixed["sequence"], fixed["step"]
        self.input_cols = [(f"input:{n}", i) for n, i in groups["input"]]
        self.output_cols = [(f"output:{n}", i) for n, i in groups["output"]]
        self.meta_cols = [(n, i) for n, i in groups["meta"]]
        self.input_names = tuple(n for n, _ in groups["input"])
        self.output_names = tuple(n for n, _ in groups["output"])

    def _error(self, rule, fix, column=None):
        raise DemoFormatError(self.source, 1, rule, fix, column=column)


def _number(cell: str, source, line, column, sid) -> float:
    text = cell.strip()
    if _NUMBER_RE.fullmatch(text):
        v = float(text)
        if math.isfinite(v):
            return v
        raise DemoFormatError(source, line, f"{text!r} is too large for a float64", "rescale the column",
                              column=column, sequence=sid)
    if text == "":
        rule, fix = "blank where a number is required", "fill in the value, or drop the sample"
    elif text.lower() in _NON_FINITE:
        rule, fix = f"{text!r}: numbers must be finite (nan and inf are not allowed)", "repair or drop the sample"
    else:
        rule, fix = f"{text!r} is not a decimal number (like 0.05, -2 or 1e-3)", "write it with a '.' decimal point"
    raise DemoFormatError(source, line, rule, fix, column=column, sequence=sid)


def read_demos_csv_text(text: str, *, source: str = "<string>") -> DemonstrationSet:
    """Parse the text of a demonstration CSV file (same rules and result as :func:`read_demos_csv`,
    a leading byte-order mark dropped as there)."""
    with long_fields():  # values of any length (the csv module's own limit is 128 KiB)
        return _parse_demos_text(text, source)


def _parse_demos_text(text: str, source: str) -> DemonstrationSet:
    text = text.removeprefix(BYTE_ORDER_MARK)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    header = None
    demos, seen = [], {}
    cur_id, rows, lines = None, [], []
    end = 0

    def finish():
        S = np.empty((len(rows), len(header.input_cols)))
        A = np.empty((len(rows), len(header.output_cols)))
        for t, (row, line) in enumerate(zip(rows, lines)):
            for k, (col, i) in enumerate(header.input_cols):
                S[t, k] = _number(row[i], source, line, col, cur_id)
            for k, (col, i) in enumerate(header.output_cols):
                A[t, k] = _number(row[i], source, line, col, cur_id)
        meta = {n: np.array([r[i] for r in rows], dtype=str) for n, i in header.meta_cols}
        demos.append(Demonstration(cur_id, S, A, header.input_names, header.output_names, meta))

    try:
        for row in reader:
            line, end = end + 1, reader.line_num
            if not row:
                continue
            if header is None:
                header = _Header(row, source)
                continue
            width = len(header.columns)
            if len(row) != width:
                raise DemoFormatError(source, line, f"the row has {len(row)} fields, the header has {width}",
                                      "every row needs one field per header column",
                                      sequence=row[header.i_seq] if len(row) > header.i_seq else None)
            sid = row[header.i_seq]
            if sid != cur_id:
                if cur_id is not None:
                    finish()
                if sid == "":
                    raise DemoFormatError(source, line, "the sequence id is empty", "give every row its sequence id",
                                          column="sequence")
                if "," in sid:
                    raise DemoFormatError(source, line, f"the sequence id {sid!r} contains a comma",
                                          "use an id without commas", column="sequence")
                if sid in seen:
                    raise DemoFormatError(source, line, f"the sequence's rows started at line {seen[sid]} and it "
                                          "reappears after another sequence (rows of one sequence are contiguous)",
                                          "sort the file by sequence, or give the second run its own id",
                                          column="sequence", sequence=sid)
                seen[sid] = line
                cur_id, rows, lines = sid, [], []
            cell = row[header.i_step].strip()
            if not _STEP_RE.fullmatch(cell):
                raise DemoFormatError(source, line, "step is " + ("blank" if cell == "" else f"{cell!r}, not a "
                                      "whole number"), "steps are 0, 1, ..., T-1 inside each sequence",
                                      column="step", sequence=sid)
            if int(cell) != len(rows):
                exp = len(rows)
                rule = (f"the first row has step {int(cell)} (a sequence starts at step 0)" if exp == 0 else
                        f"step goes from {exp - 1} to {int(cell)} (steps increase by one)")
                raise DemoFormatError(source, line, rule, "number the rows 0, 1, ..., T-1, or split the sequence",
                                      column="step", sequence=sid)
            rows.append(row)
            lines.append(line)
    except csv.Error as exc:
        raise DemoFormatError(source, reader.line_num, f"the line is not valid CSV ({exc})",
                              "check the quotes on this line") from None
    if header is None:
        raise DemoFormatError(source, 1, "the file is empty",
                              "a file needs a header (sequence,step,input:...,output:...) and data rows")
    if cur_id is None:
        raise DemoFormatError(source, 2, "the file has a header but no data rows", "add one row per sample")
    finish()
    return DemonstrationSet(demos)


# --------------------------------------------------------------------------------- CSV writing
def write_demos_csv(demos, path) -> Path:
    """Write demonstrations as CSV, all-or-nothing, floats as ``repr`` (lossless).

    Columns: ``sequence, step, input:*, output:*, meta:*`` in the set's order.

    Raises
    ------
    DemoFormatError
        The text would not read back (e.g. a sequence id with a comma); nothing is written.
    """
    name = str(path)
    dset = demos if isinstance(demos, DemonstrationSet) else DemonstrationSet(demos)
    header = (list(REQUIRED_COLUMNS) + [f"input:{n}" for n in dset.input_names]
              + [f"output:{n}" for n in dset.output_names] + [f"meta:{n}" for n in dset.meta_names])
    lines = [",".join(header)]
    fmt = float.__repr__
    for d in dset:
        S, A = d.inputs.tolist(), d.outputs.tolist()
        meta = [[_quote(v) for v in d.meta[k].tolist()] for k in dset.meta_names]
        sid = _quote(d.id)
        for t in range(len(d)):
            lines.append(",".join([sid, str(t), *map(fmt, S[t]), *map(fmt, A[t]), *(m[t] for m in meta)]))
    lines.append("")
    text = "\n".join(lines)
    try:
        read_demos_csv_text(text, source=name)
    except DemoFormatError as exc:
        raise DemoFormatError(name, exc.line, exc.rule, exc.fix, column=exc.column, sequence=exc.sequence,
                              writing=True) from None
    try:
        with atomic_open(path, "wb") as fh:
            fh.write(text.encode("utf-8"))
    except FileNotFoundError as exc:
        raise DataError(str(exc)) from None
    except UnicodeEncodeError:
        raise DataError(f"refusing to write {name}: an id or meta value holds a character UTF-8 cannot encode") from None
    return Path(path)


# --------------------------------------------------------------------------------- npz
def save_demos_npz(demos, path) -> Path:
    """Write demonstrations as ``.npz`` (the layout of the module docstring), all-or-nothing."""
    dset = demos if isinstance(demos, DemonstrationSet) else DemonstrationSet(demos)
    arrays = {
        "input_names": np.array(dset.input_names, dtype=str), "output_names": np.array(dset.output_names, dtype=str),
        "S": np.concatenate([d.inputs for d in dset]), "A": np.concatenate([d.outputs for d in dset]),
        "lengths": np.array([len(d) for d in dset], dtype=np.int64), "ids": np.array(dset.ids, dtype=str),
    }
    for k in dset.meta_names:
        arrays[f"meta_{k}"] = np.concatenate([d.meta[k] for d in dset])
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return Path(path)


def load_demos_npz(path) -> DemonstrationSet:
    """Read a demonstration ``.npz`` (also the simulated tasks' ``demonstrations.npz`` / ``rollouts.npz``).

    Raises
    ------
    DataError
        Not a zip of arrays, a missing or mis-shaped array (named), or object arrays.
    """
    name = str(path)
    if Path(path).is_file() and os.access(path, os.R_OK) and not zipfile.is_zipfile(path):
        raise DataError(f"{name} is not a .npz file (not a zip archive of arrays)")
    a = read_npz(path, "a demonstration .npz file")  # damage of any kind: one DataError
    with guarded(name, "a demonstration .npz file"):
        return _demos_from_arrays(a, name)


def _demos_from_arrays(a: dict, name: str) -> DemonstrationSet:
    for key in ("input_names", "output_names", "S", "A", "lengths"):
        if key not in a:
            raise DataError(f"{name}: array {key!r} is missing (a demonstration .npz holds input_names, "
                            "output_names, S, A, lengths)")
    known = set(_FORMAT_ARRAYS) | set(TASK_META_ARRAYS) | set(TASK_RECORD_ARRAYS)
    extra = sorted(k for k in a if k not in known and not k.startswith("meta_"))
    if extra:  # an array added by hand would be dropped without a word: say so instead
        raise DataError(f"{name}: demonstration file holds arrays the format does not read, {extra[:5]}; "
                        "store per-step extra columns as meta_<name> arrays (save_demos_npz writes them)")
    ins, outs = [str(v) for v in a["input_names"].ravel()], [str(v) for v in a["output_names"].ravel()]
    for key in ("S", "A"):
        if a[key].dtype.kind not in "biuf":
            raise DataError(f"{name}: array {key!r} holds {a[key].dtype} values, expected numbers")
    S, A = np.asarray(a["S"], float), np.asarray(a["A"], float)
    lengths = np.asarray(a["lengths"])
    if S.ndim == 1 and len(ins) == 1:
        S = S[:, None]
    if A.ndim == 1 and len(outs) == 1:
        A = A[:, None]
    if lengths.ndim != 1 or not np.issubdtype(lengths.dtype, np.integer) or np.any(lengths < 1):
        raise DataError(f"{name}: 'lengths' must be positive integers, one per demonstration")
    total = int(lengths.sum())
    if S.shape != (total, len(ins)) or A.shape != (total, len(outs)):
        raise DataError(f"{name}: S is {S.shape} and A is {A.shape}, expected ({total}, {len(ins)}) and "
                        f"({total}, {len(outs)}) from lengths and the names")
    M = len(lengths)
    ids = [str(v) for v in a["ids"]] if "ids" in a else [str(i) for i in range(M)]
    if len(ids) != M:
        raise DataError(f"{name}: {len(ids)} ids for {M} demonstrations")
    meta = {k[len("meta_"):]: v for k, v in a.items() if k.startswith("meta_")}
    for k in TASK_META_ARRAYS:
        if k in a and k not in meta:
            v = np.asarray(a[k])
            meta[k] = np.repeat(v, lengths) if v.shape == (M,) else v
    off = np.concatenate([[0], np.cumsum(lengths)])
    demos = []
    for m in range(M):
        sl = slice(off[m], off[m + 1])
        md = {}
        for k, v in meta.items():
            v = np.asarray(v)
            if v.shape != (total,):
                raise DataError(f"{name}: meta array {k!r} has shape {v.shape}, expected ({total},) or ({M},)")
            md[k] = v[sl].astype(str)
        try:
            demos.append(Demonstration(ids[m], S[sl], A[sl], ins, outs, md))
        except DataError as exc:
            raise DataError(f"{name}: {exc}") from None
    return DemonstrationSet(demos)


def read_demos(path) -> DemonstrationSet:
    """A demonstration file by its extension: ``.npz`` (:func:`load_demos_npz`), else CSV."""
    if str(path).lower().endswith(".npz"):
        return load_demos_npz(path)
    return read_demos_csv(path)


def write_demos(demos, path) -> Path:
    """Write by extension: ``.npz`` (:func:`save_demos_npz`), else CSV (:func:`write_demos_csv`)."""
    if str(path).lower().endswith(".npz"):
        return save_demos_npz(demos, path)
    return write_demos_csv(demos, path)
