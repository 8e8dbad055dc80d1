"""The tidy results table: write, read, and summarise over folds (mean and standard error).

Every row is one number: (task, experiment, model, kappa, n_train, fold, emission_mass,
metric, value, horizon).  A summary groups rows over folds:

    mean = (1/F) sum_f v_f,     SE = sd(v_1..v_F; ddof = 1) / sqrt(F),

the error bars of the figures being mean +- 2 SE (the paper's).  With one fold the SE is NaN.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.errors import DataError
from contacthmm.replicate.run_cell import COLUMNS

_INT_COLUMNS = ("kappa", "n_train", "fold")


def _fmt(col: str, v) -> str:
    if v is None:
        return ""
    if col == "emission_mass":
        return "true" if v else "false"
    if col == "value":
        return repr(float(v))  # round-trips exactly, so two runs can be compared bit for bit
    return str(v)


def write_csv(rows, path) -> None:
    """Write tidy rows (dicts with :data:`COLUMNS`) to ``path``, all or nothing."""
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([_fmt(c, r.get(c)) for c in COLUMNS])


def read_csv(path) -> list[dict]:
    """Read a results CSV written by :func:`write_csv` back into rows."""
    with open(path, newline="") as fh:
        rd = csv.DictReader(fh)
        if tuple(rd.fieldnames or ()) != COLUMNS:
            raise DataError(f"{path}: not a replication results table (columns {rd.fieldnames}, expected "
                            f"{', '.join(COLUMNS)})")
        out = []
        for line, r in enumerate(rd, start=2):
            try:
                row = dict(r)
                for c in _INT_COLUMNS:
                    row[c] = int(r[c])
                row["emission_mass"] = r["emission_mass"] == "true"
                row["value"] = float(r["value"])
                row["horizon"] = int(r["horizon"]) if r["horizon"] else None
            except ValueError as exc:
                raise DataError(f"{path}, line {line}: {exc}") from None
            out.append(row)
    return out


@dataclass(frozen=True)
class Stat:
    """Mean and standard error over folds of one grid point."""

    mean: float
    se: float
    n: int
    values: tuple

    @property
    def half_width(self) -> float:
        """2 SE (the error bar's half width); 0 when the SE is undefined (one fold)."""
        return 0.0 if not np.isfinite(self.se) else 2.0 * self.se


def stat(values) -> Stat:
    v = np.asarray(list(values), float)
    if v.size == 0:
        return Stat(math.nan, math.nan, 0, ())
    se = float(np.std(v, ddof=1) / np.sqrt(v.size)) if v.size > 1 else math.nan
    return Stat(float(v.mean()), se, int(v.size), tuple(float(x) for x in v))


def select(rows, **where) -> list[dict]:
    """Rows whose columns equal the given values."""
    return [r for r in rows if all(r.get(k) == v for k, v in where.items())]


def curve(rows, x: str, **where) -> dict:
    """{model: {x value: Stat over folds}} of the rows matching ``where``."""
    groups: dict = defaultdict(lambda: defaultdict(list))
    for r in select(rows, **where):
        groups[r["model"]][r[x]].append(r["value"])
    return {m: {xv: stat(v) for xv, v in sorted(g.items())} for m, g in groups.items()}


def point(rows, **where) -> Stat:
    """Stat over folds of the rows matching ``where`` (one grid point)."""
    return stat(r["value"] for r in select(rows, **where))


def paired_difference(rows, a: dict, b: dict) -> Stat:
    """Stat over folds of (value under ``a``) - (value under ``b``), matched by fold."""
    va = {r["fold"]: r["value"] for r in select(rows, **a)}
    vb = {r["fold"]: r["value"] for r in select(rows, **b)}
    common = sorted(set(va) & set(vb))
    return stat(va[f] - vb[f] for f in common)
