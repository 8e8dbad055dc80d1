"""Helpers shared by the subcommands (stdlib only at import time).

Output safety lives here, in one place every subcommand calls:

* :func:`prepare_output` -- check an ``--out`` path before any work (not an input, folder
  exists and is writable, file vs folder, an existing folder replaceable);
* :func:`contacthmm.atomic.atomic_path` / :func:`~contacthmm.atomic.staged_files` /
  :func:`~contacthmm.atomic.staged_folder` -- then write all-or-nothing.

See ``docs/safety.md`` for the promise these keep.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
from pathlib import Path


class CLIError(Exception):
    """A usage error detected after parsing (bad option value, inconsistent options)."""


def load_data(path: str, *, for_model: bool = True):
    """Read trajectories from a CSV file (the data format) or a contacthmm .npz file.

    With ``for_model`` (every command that fits or uses a model) values beyond the range a
    model can compute with are refused (:func:`contacthmm.data.csv_format.check_model_range`).
    """
    from contacthmm.data.csv_format import check_model_range

    data = _read_data(path)
    if for_model:
        check_model_range(data, str(path))
    return data


def _read_data(path: str):
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(2, "No such file", str(p))
    if p.is_dir():
        raise IsADirectoryError(21, "Is a directory", str(p))
    if p.suffix.lower() == ".npz":
        from contacthmm.data.npz_format import load_npz

        return load_npz(p)
    from contacthmm.data.csv_format import read_csv

    return read_csv(p)


def load_switching_model(path: str):
    """A switching model from a model file (a Gaussian-HMM file is refused with a hint)."""
    from contacthmm.model_files import SWITCHING_FORMAT, load_model

    return load_model(path, expect=SWITCHING_FORMAT)


def float_list(text: str, what: str, *, non_negative: bool = False, distinct: bool = False) -> list[float]:
    """Parse '0.1,0.6,1.1' into floats, or raise a CLIError naming the option.

    Every number must be finite and within the representable range
    (:data:`contacthmm.data.csv_format.MAX_ABS_VALUE`); ``non_negative`` requires >= 0, ``distinct``
    refuses a number given twice.
    """
    from contacthmm.data.csv_format import MAX_ABS_VALUE

    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise CLIError(f"{what} needs at least one number")
    for v in vals:
        if not math.isfinite(v) or abs(v) > MAX_ABS_VALUE:
            raise CLIError(f"{what}: {v!r} is outside the representable range (finite, |x| <= {MAX_ABS_VALUE:g})")
        if non_negative and v < 0:
            raise CLIError(f"{what}: {v:g} is negative; masses are in kg, >= 0")
    if distinct and len(set(vals)) != len(vals):
        dup = next(v for v in vals if vals.count(v) > 1)
        raise CLIError(f"{what}: {dup:g} is given twice; give every candidate once")
    return vals


def link_problem(path) -> str | None:
    """One sentence when ``path`` is, or passes through, a symbolic link loop or a dangling link.

    None for any other path (also a plainly missing one).  Checked from the top folder down, so
    the first broken link on the way is named.
    """
    try:
        p = Path(os.path.abspath(os.fspath(path)))
    except TypeError:  # a file descriptor, not a path
        return None
    for q in list(reversed(p.parents))[1:] + [p]:
        if not os.path.islink(q):
            if not os.path.lexists(q):
                return None
            continue
        where = str(path) if q == p else f"{path}: {q}"
        try:
            q.resolve(strict=True)
        except RuntimeError:  # Python < 3.13 reports a loop so
            return f"{where} is a symbolic link loop (a link that leads back to itself); fix or remove the link"
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                return f"{where} is a symbolic link loop (a link that leads back to itself); fix or remove the link"
            if isinstance(exc, FileNotFoundError):
                return (f"{where} is a symbolic link to {os.readlink(q)}, which does not exist (a dangling link); "
                        "fix or remove the link")
            return None
    return None


def _resolved(path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser())).resolve()


def _same_file(a: Path, b: Path) -> bool:
    if a == b:
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist: they cannot be one file
        return False


def prepare_output(path, *, inputs=(), kind: str = "file", replaces=(), option: str = "--out") -> Path:
    """Check an output path before any work is done; return it as a Path.

    Parameters
    ----------
    path : str or path-like
        What the user gave.
    inputs : iterable of path-like
        Files (or folders) the command reads: the output may be none of them (compared as
        resolved paths and with ``os.path.samefile``, so links count), may not lie inside an
        input folder and, for a folder output, may not contain any of them.
    kind : {"file", "folder"}
        A file must not be an existing folder or a special file; a folder must not be an
        existing file.
    replaces : iterable of str
        For ``kind="folder"``: glob patterns of the names the command writes.  An existing
        folder holding anything else is refused (see :func:`contacthmm.atomic.staged_folder`).
    option : str
        The option's name, for the messages.

    Raises
    ------
    CLIError
        With one line saying what is wrong and what to do.
    """
    if kind not in ("file", "folder"):
        raise ValueError(f"kind must be 'file' or 'folder', got {kind!r}")
    if path is None or str(path).strip() == "":
        raise CLIError(f"{option} needs a path")
    p = Path(path)
    problem = link_problem(p)
    if problem:  # writing would replace the link itself, not create what it names
        raise CLIError(f"{option} {problem}")
    for inp in inputs:
        problem = None if inp is None else link_problem(inp)
        if problem:
            raise CLIError(problem)
    target = _resolved(p)
    for inp in inputs:
        if inp is None:
            continue
        src = _resolved(inp)
        if _same_file(target, src):
            raise CLIError(f"{option} {path} is also an input ({inp}): refusing to overwrite an input; "
                           "write the output under another name")
        if src.is_dir() and src in target.parents:
            raise CLIError(f"{option} {path} is inside the input folder {inp}: refusing to change an input; "
                           "write the output elsewhere")
        if kind == "folder" and (target in src.parents):
            raise CLIError(f"{option} {path} contains the input {inp}; the folder is replaced as a whole, so this "
                           "would overwrite the input: write the output into another folder")
    parent = target.parent
    if not parent.exists():
        raise CLIError(f"cannot write {path}: folder {parent} does not exist (create it first)")
    if not parent.is_dir():
        raise CLIError(f"cannot write {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CLIError(f"cannot write {path}: folder {parent} is not writable "
                       "(read-only file system or no permission)")
    if kind == "file":
        if target.is_dir():
            raise CLIError(f"cannot write {path}: it is a folder; give a file name, e.g. {Path(path) / 'out'}")
        if target.exists() and not target.is_file():
            raise CLIError(f"cannot write {path}: it exists and is not a regular file")
    else:
        if target.exists() and not target.is_dir():
            raise CLIError(f"cannot write into {path}: it is a file, not a folder")
        if target.is_dir():
            cwd = _resolved(".")
            if target == cwd or target in cwd.parents:
                raise CLIError(f"cannot write into {path}: it is (or holds) the current folder, and an output "
                               "folder is replaced as a whole; give a new folder name")
            from contacthmm.atomic import foreign_entries

            foreign = foreign_entries(target, replaces)
            if foreign:
                raise CLIError(f"cannot write into {path}: the folder holds files this command does not write "
                               f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}); an output "
                               "folder is replaced as a whole, so give a new or empty folder")
    return p


def prepare_outputs(outputs: dict, *, inputs=()) -> dict:
    """:func:`prepare_output` for each output of a command that writes several files.

    Parameters
    ----------
    outputs : dict option -> path or None
        ``{"--out": "modes.csv", "--plot": None}``; None = not asked for (skipped).
    inputs : iterable of path-like
        What the command reads (see :func:`prepare_output`).

    Returns
    -------
    dict option -> Path
        The outputs asked for, in the given order (write them with
        :func:`contacthmm.atomic.staged_files`, all or none).

    Raises
    ------
    CLIError
        An output fails :func:`prepare_output`, or two options name the same file.
    """
    checked: dict = {}
    for opt, path in outputs.items():
        if path is None:
            continue
        p = prepare_output(path, inputs=inputs, option=opt)
        for other, q in checked.items():
            if _same_file(_resolved(p), _resolved(q)):
                raise CLIError(f"{opt} and {other} name the same file {path}: give each output its own name")
        checked[opt] = p
    return checked


#: Characters of a refused value quoted back in a message (a pasted megabyte is not echoed).
_QUOTED_CHARS = 40


def quoted(text: str) -> str:
    """``repr(text)``, cut after :data:`_QUOTED_CHARS` characters, for messages."""
    return repr(text) if len(text) <= _QUOTED_CHARS else repr(text[:_QUOTED_CHARS]) + "..."


def _int_in(text: str, low: int, high: int | None, what: str) -> int:
    try:
        v = int(text)
    except ValueError:  # also a number of more than 4,300 digits, which int() refuses
        raise argparse.ArgumentTypeError(f"expected {what}, got {quoted(text)}") from None
    if v < low or (high is not None and v > high):
        shown = str(v) if len(str(v)) <= _QUOTED_CHARS else f"a number of {len(str(v))} digits"
        raise argparse.ArgumentTypeError(f"expected {what}, got {shown}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_in(text, 1, None, "a positive integer")


def count(high: int, what: str):
    """argparse type of a count option: an integer from 1 to ``high``, checked while parsing.

    ``what`` names the bound in the message, e.g. ``count(MAX_MODES, "modes")`` refuses
    ``--modes 1000000`` with "expected a positive integer up to 1,000 (the limit on modes), got 1000000".
    The limits are in :mod:`contacthmm.limits`.
    """
    def parse(text: str) -> int:
        return _int_in(text, 1, high, f"a positive integer up to {high:,} (the limit on {what})")

    parse.__name__ = f"count of {what}"  # argparse names the type in some messages
    return parse


#: Same bound as :data:`contacthmm.random_state.SEED_MAX` (kept here so ``--help`` imports no numpy).
SEED_MAX = 2**63 - 1


def seed_int(text: str) -> int:
    """argparse type of every ``--seed``: an integer from 0 to 2**63 - 1."""
    return _int_in(text, 0, SEED_MAX, "a seed (an integer from 0 to 2**63 - 1)")


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0 (a tolerance)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v
