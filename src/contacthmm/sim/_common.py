"""Small helpers shared by the pushing and lifting simulators."""

from __future__ import annotations

import math
import numbers

import numpy as np

from contacthmm.errors import DataError


def as_rng(rng) -> np.random.Generator:
    """A Generator from a Generator, an int seed (or a sequence of ints), or None (fresh OS entropy)."""
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise DataError(f"seed must be a whole number >= 0, got {seed!r}")
    return int(seed)


def check_number(value, name: str, *, low: float | None = None, strict: bool = False) -> float:
    """``value`` as a finite float, >= low (or > low when ``strict``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DataError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise DataError(f"{name} must be finite, got {value!r}")
    if low is not None and (v <= low if strict else v < low):
        raise DataError(f"{name} must be {'>' if strict else '>='} {low:g}, got {value!r}")
    return v


def check_steps(n_steps, name: str = "n_steps") -> int:
    if isinstance(n_steps, bool) or not isinstance(n_steps, numbers.Integral) or n_steps < 1:
        raise DataError(f"{name} must be a whole number >= 1 (the number of actions), got {n_steps!r}")
    return int(n_steps)


def fmt(x: float) -> str:
    """A meta value for a nominal setting: short, and the same text for the same setting."""
    return f"{float(x):.10g}"


def mode_labels(moving: np.ndarray, contact: np.ndarray, names: tuple[str, str, str] | tuple[str, str]) -> np.ndarray:
    """Per-row mode strings, shape (N+1,), from per-step flags of shape (N,).

    ``names`` = (free, stuck, moving) or (stuck, moving).  Row t gets the mode of step t -> t+1;
    the last row repeats the previous row's mode.
    """
    if len(names) == 3:
        free, stuck, move = names
        modes = np.where(moving, move, np.where(contact, stuck, free))
    else:
        stuck, move = names
        modes = np.where(moving, move, stuck)
    return np.append(modes, modes[-1]).astype(str)


def lift_trials(heights, masses, reps: int, mass10: bool, mass10_offset: float):
    """The lifting protocol's trials in the data set's order, one engine or another.

    Yields ``(height_index, height, mass, mass_index, repetition, is_mass10, id, meta)``:
    by height, then mass (a Mass10 mass, ``mass + mass10_offset``, one repetition per height, in
    its place between the base masses), then repetition.  A trial's random stream is seeded by
    ``[seed, is_mass10, height_index, mass_index, repetition]`` in both simulators.
    """
    for hi, h in enumerate(heights):
        rows = [(m, mi, r, 0) for mi, m in enumerate(masses) for r in range(reps)]
        if mass10:
            rows += [(round(m + mass10_offset, 10), mi, 0, 1) for mi, m in enumerate(masses)]
        rows.sort(key=lambda row: (row[0], row[2]))
        for m, mi, r, x in rows:
            yield (hi, h, m, mi, r, x, f"lift-m{m:g}-h{h:g}-r{r}",
                   {"mass_index": str(mi), "repetition": str(r), "mass10": str(x)})
