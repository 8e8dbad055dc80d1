"""Reading, writing and validating JSON model files: the rules every model-file format shares.

A model file is read by :func:`read_json` (any failure, including nesting too deep for the
parser, is a :class:`~contacthmm.errors.ModelFileError`) and then checked field by field with a
:class:`Fields` reader, whose every complaint names the file, the field path (``parts.emission
.Sigma[1]``) and the rule broken.  The rules, with their tolerances:

* objects have exactly their documented keys (a missing or unknown key is an error);
* integers are JSON integers (not ``true``, not ``2.0``), within stated bounds;
* numbers are finite and at most ``MAX_ABS_VALUE`` (1e100, the data files' range) in
  magnitude, within stated bounds;
* arrays have the stated shape and only numbers;
* probability vectors (and rows) are non-negative and sum to 1 within
  :data:`PROBABILITY_ATOL`;
* covariances are symmetric within :data:`SYMMETRY_RTOL` (relative to their largest entry)
  and positive definite (a Cholesky factorisation exists).
"""

from __future__ import annotations

import codecs
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from contacthmm.data.csv_format import MAX_ABS_VALUE  # one representable range for data and model files
from contacthmm.errors import ModelFileError

#: Probabilities in a model file must sum to 1 within this (files are written with 17
#: significant digits; a hand edit must be normalised to this precision).
PROBABILITY_ATOL = 1e-6

#: |C - C^T| must be at most this times max|C| for a covariance read from a file.
SYMMETRY_RTOL = 1e-9


#: Deepest nesting of a valid model file is 4 (a list of K D x D matrices inside a part);
#: anything deeper than this is refused before it is walked.
MAX_DEPTH = 32


def read_json(path) -> tuple[dict, str]:
    """The JSON object in ``path`` and the source name for messages, or a ModelFileError."""
    name = os.fspath(path)
    try:
        # an editor's UTF-8 byte-order mark is not part of the JSON text
        text = Path(path).read_bytes().removeprefix(codecs.BOM_UTF8).decode("utf-8")
    except FileNotFoundError:
        raise ModelFileError(f"model file {name} does not exist") from None
    except IsADirectoryError:
        raise ModelFileError(f"model file {name} is a folder, expected a file") from None
    except UnicodeDecodeError:
        raise ModelFileError(f"model file {name} is not a text (JSON) file") from None
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {name}: {exc.strerror or exc}") from None
    try:
        d = json.loads(text, parse_constant=_no_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"model file {name} is not valid JSON (line {exc.lineno}, column {exc.colno}: "
                             f"{exc.msg})") from None
    except ValueError as exc:  # parse_constant: NaN, Infinity; a repeated key; an integer too long to convert
        if "integer string conversion" in str(exc):
            raise ModelFileError(f"model file {name} holds an integer of more than {sys.get_int_max_str_digits()} "
                                 "digits, which no model field is (a damaged file)") from None
        raise ModelFileError(f"model file {name}: {exc}") from None
    except RecursionError:
        raise ModelFileError(f"model file {name} is nested too deeply to be a model file") from None
    if not isinstance(d, dict):
        raise ModelFileError(f"model file {name} holds a JSON {type(d).__name__}, expected a JSON object")
    return d, f"model file {name}"


def _unique_keys(pairs):
    d = dict(pairs)
    if len(d) < len(pairs):
        seen = set()
        key = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise ValueError(f"the key {key!r} appears twice in one object (which one holds?); keep one")
    return d


def _no_constant(text: str):
    raise ValueError(f"{text} is not allowed (numbers must be finite)")


def write_json(d: dict, path) -> None:
    """Write ``d`` as JSON to ``path`` all-or-nothing; a non-finite number is refused first."""
    from contacthmm.atomic import atomic_open

    try:
        text = json.dumps(d, indent=1, allow_nan=False)
    except ValueError:
        raise ModelFileError(f"refusing to write {path}: the model holds a non-finite number (NaN or inf)") from None
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")


def _depth(value, limit: int) -> int:
    stack = [(value, 1)]
    deepest = 0
    while stack:
        v, d = stack.pop()
        deepest = max(deepest, d)
        if d > limit:
            return d
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
    return deepest


class Fields:
    """Checks the fields of a decoded JSON model file; every failure names file, field and rule."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, rule: str):
        raise ModelFileError(f"{self.source}: field {path}: {rule}")

    # -- containers ---------------------------------------------------------------------
    def object(self, value, path: str, keys) -> dict:
        """``value`` must be an object with exactly ``keys``."""
        if not isinstance(value, dict):
            self.fail(path, f"must be an object, got {_kind(value)}")
        if path == "(top level)" and _depth(value, MAX_DEPTH) > MAX_DEPTH:
            self.fail(path, f"nested deeper than {MAX_DEPTH} levels")
        keys = tuple(keys)
        missing = [k for k in keys if k not in value]
        if missing:
            where = "" if path == "(top level)" else f" in {path}"
            raise ModelFileError(f"{self.source}: missing field {missing[0]!r}{where}")
        extra = sorted(k for k in value if k not in keys)
        if extra:
            self.fail(_join(path, extra[0]), "is not a field of this format (remove it)")
        return value

    def str_list(self, value, path: str, choices=None, min_len: int = 0) -> list:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            self.fail(path, f"must be a list of strings, got {_kind(value)}")
        if len(value) < min_len:
            self.fail(path, f"must hold at least {min_len} name(s)")
        if choices is not None:
            for i, v in enumerate(value):
                if v not in choices:
                    self.fail(f"{path}[{i}]", f"must be one of {', '.join(choices)}, got {v!r}")
        if len(set(value)) != len(value):
            self.fail(path, "names must be distinct")
        return value

    # -- scalars ------------------------------------------------------------------------
    def integer(self, value, path: str, low: int | None = None, high: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(path, f"must be {_integer_range(low, high)}, got {_kind(value)}")
        if (low is not None and value < low) or (high is not None and value > high):
            self.fail(path, f"must be {_integer_range(low, high)}, got {value}")
        return value

    def number(self, value, path: str, low: float | None = None, *, positive: bool = False,
               nullable: bool = False) -> float | None:
        if value is None and nullable:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(path, f"must be a number{' or null' if nullable else ''}, got {_kind(value)}")
        v = float(value)
        if not math.isfinite(v) or abs(v) > MAX_ABS_VALUE:
            self.fail(path, f"must be finite with |x| <= {MAX_ABS_VALUE:g}, got {value!r}")
        if low is not None and v < low:
            self.fail(path, f"must be >= {low:g}, got {v!r}")
        if positive and v <= 0:
            self.fail(path, f"must be > 0, got {v!r}")
        return v

    def boolean(self, value, path: str) -> bool:
        if not isinstance(value, bool):
            self.fail(path, f"must be true or false, got {_kind(value)}")
        return value

    def string(self, value, path: str, choices=None) -> str:
        if not isinstance(value, str):
            self.fail(path, f"must be a string, got {_kind(value)}")
        if choices is not None and value not in choices:
            self.fail(path, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def equal(self, value, path: str, expected) -> None:
        if type(value) is not type(expected) or value != expected:
            self.fail(path, f"must be {expected!r}, got {value!r}")

    # -- arrays -------------------------------------------------------------------------
    def array(self, value, path: str, shape: tuple, *, positive: bool = False, low: float | None = None) -> np.ndarray:
        """A float array of ``shape`` (None = any length), numbers only, finite and representable."""
        arr = self._numbers(value, path, len(shape))
        want = tuple(arr.shape[i] if s is None else s for i, s in enumerate(shape))
        if arr.shape != want:
            self.fail(path, f"must have shape {_shape(shape)}, got {arr.shape}")
        bad = ~np.isfinite(arr) | (np.abs(arr) > MAX_ABS_VALUE)
        if np.any(bad):
            self.fail(_at(path, bad), f"must be finite with |x| <= {MAX_ABS_VALUE:g}")
        if positive and np.any(arr <= 0):
            self.fail(_at(path, arr <= 0), "must be > 0")
        if low is not None and np.any(arr < low):
            self.fail(_at(path, arr < low), f"must be >= {low:g}")
        return arr

    def _numbers(self, value, path: str, ndim: int) -> np.ndarray:
        def walk(v, depth, where):
            if depth == ndim:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    self.fail(where, f"must be numeric (a number), got {_kind(v)}")
                return
            if not isinstance(v, list):
                self.fail(where, f"must be a list ({ndim - depth}-dimensional array), got {_kind(v)}")
            for i, x in enumerate(v):
                walk(x, depth + 1, f"{where}[{i}]")

        walk(value, 0, path)
        try:
            return np.asarray(value, dtype=float)
        except ValueError:  # ragged
            self.fail(path, "rows must all have the same length")
        except OverflowError:  # an integer beyond float64
            self.fail(path, f"must be finite with |x| <= {MAX_ABS_VALUE:g}")

    def simplex(self, value, path: str, shape: tuple) -> np.ndarray:
        """Probabilities of ``shape``, non-negative, summing to 1 over the last axis within PROBABILITY_ATOL."""
        p = self.array(value, path, shape)
        if np.any(p < 0):
            self.fail(_at(path, p < 0), "is a probability and must be >= 0")
        off = np.abs(p.sum(axis=-1) - 1.0) > PROBABILITY_ATOL
        if np.any(off):
            self.fail(_at(path, off), f"probabilities must sum to 1 (within {PROBABILITY_ATOL:g}), "
                                      f"they sum to {float(p.sum(axis=-1)[off].flat[0])!r}")
        return p

    def covariances(self, value, path: str, shape: tuple) -> np.ndarray:
        """Covariance matrices (..., D, D): symmetric within SYMMETRY_RTOL, positive definite."""
        C = self.array(value, path, shape)
        for idx in np.ndindex(C.shape[:-2]):
            M = C[idx]
            where = path + "".join(f"[{i}]" for i in idx)
            scale = float(np.max(np.abs(M))) if M.size else 0.0
            if np.any(np.abs(M - M.T) > SYMMETRY_RTOL * scale):
                self.fail(where, f"a covariance must be symmetric (within {SYMMETRY_RTOL:g} relative)")
            try:
                np.linalg.cholesky(M)
            except np.linalg.LinAlgError:
                self.fail(where, "a covariance must be positive definite")
        return C

    def increasing(self, arr: np.ndarray, path: str) -> None:
        if np.any(np.diff(arr) <= 0):
            self.fail(path, "must be strictly increasing")


def _kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    return "an object"


def _join(path: str, key: str) -> str:
    return key if path in ("", "(top level)") else f"{path}.{key}"


def _at(path: str, mask: np.ndarray) -> str:
    idx = np.argwhere(np.atleast_1d(mask))[0]
    return path + ("".join(f"[{int(i)}]" for i in idx) if np.ndim(mask) else "")


def _shape(shape) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _integer_range(low, high) -> str:
    if low == 1 and high is None:
        return "a positive integer"
    if high is None:
        return "an integer" if low is None else f"an integer >= {low}"
    return f"an integer from {low} to {high}"
