"""The whole-data passes of a fit, streamed: one pass over the chunks, equal to the in-memory results.

Each pass is an accumulator with ``add(chunk, index)`` and ``result()``, and ``add`` is
``merge(summary(chunk, index), index)``: a chunk's small summary, computed where the chunk is
read (here or on a Dask worker), merged in the chunk order.  :func:`prepass` feeds every chunk
of a source to several of them in one read of the data, serial or over a chunk map.

* :class:`LayoutCheck`: every chunk has the first chunk's state, command and action names, and
  no trajectory id is repeated across chunks (the rule of one ``TrajectorySet``);
* :class:`FeatureMoments`: the per-column mean and scale with which the STARHMM parts
  standardise their transition features (:func:`contacthmm.parts.logistic.standardization`);
* :class:`MinMaxRange`: the LfD paper's min-max scaler (:class:`contacthmm.lfd.normalization.MinMaxScaler`);
* :class:`MassSettings`: the discrete mass settings of ARHMM-MassDep
  (:func:`contacthmm.parts.base.mass_settings_of`).

The moments are combined exactly as a parallel variance (Chan, Golub & LeVeque): chunk c
contributes its count n_c, its mean m_c and its centred sum of squares M2_c = sum (x - m_c)^2,
computed inside the chunk in two passes; two partial results combine as

    n = n_a + n_b,   d = m_b - m_a,   M2 = M2_a + M2_b + d^2 n_a n_b / n,

and the total sum_c n_c m_c is added with Neumaier's compensated summation, so the mean and the
standard deviation sqrt(M2 / n) equal the in-memory ``x.mean(axis=0)`` and ``x.std(axis=0)`` to
rounding (relative 1e-12 and better), whatever the number of chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import DataError, ModelError

__all__ = ["CompensatedSum", "FeatureMoments", "Layout", "LayoutCheck", "MassSettings", "MinMaxRange", "prepass"]



def demonstration_arrays(chunk, index: int) -> list:
    """A chunk of demonstrations (one (T, D) array, or a sequence of them) as float arrays, each
    checked: two-dimensional, at least one sample, finite."""
    arrays = [chunk] if isinstance(chunk, np.ndarray) else list(chunk)
    out = []
    for a in arrays:
        a = np.asarray(a, dtype=float)
        if a.ndim != 2 or a.shape[0] < 1:
            raise DataError(f"chunk {index}: a demonstration must be a (T, D) array of samples, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise DataError(f"chunk {index}: a demonstration holds NaN or inf values; clean or drop them")
        out.append(a)
    return out

class CompensatedSum:
    """A running sum of arrays of one shape with Neumaier's compensation: the result carries the
    rounding error of the additions, so it does not depend (beyond the last bit) on how the
    summands were grouped into chunks."""

    def __init__(self):
        self.total = None
        self.error = None

    def add(self, value) -> None:
        value = np.asarray(value, dtype=float)
        if self.total is None:
            self.total = value.copy()
            self.error = np.zeros_like(self.total)
            return
        if value.shape != self.total.shape:
            raise ModelError(f"cannot add statistics of shape {value.shape} to a sum of shape {self.total.shape}")
        t = self.total + value
        big = np.abs(self.total) >= np.abs(value)
        self.error += np.where(big, (self.total - t) + value, (value - t) + self.total)
        self.total = t

    def result(self) -> np.ndarray:
        if self.total is None:
            raise ModelError("nothing was added to the sum")
        return self.total + self.error


@dataclass(frozen=True)
class Layout:
    """What :class:`LayoutCheck` found: the common layout and the size of the data set."""

    state_names: tuple
    command_names: tuple
    action_names: tuple
    n_chunks: int
    n_trajectories: int
    n_frames: int
    n_steps: int


class LayoutCheck:
    """Every chunk has the layout of the first (names of states, commands, actions) and every
    trajectory id is new; a chunk that breaks either is named in one line."""

    def __init__(self):
        self._names = None
        self._ids: dict[str, int] = {}
        self._counts = [0, 0, 0, 0]

    def add(self, chunk: TrajectorySet, index: int) -> None:
        self.merge(self.summary(chunk, index), index)

    @staticmethod
    def summary(chunk: TrajectorySet, index: int):
        """What :meth:`merge` reads of a chunk (on a worker): its names, its trajectories' ids and
        the sizes of its first trajectory and of the chunk."""
        if not len(chunk):
            raise DataError(f"chunk {index} holds no trajectories; a chunk is at least one episode")
        return ((chunk.state_names, chunk.command_names, chunk.action_names), [t.id for t in chunk],
                (1, len(chunk), sum(len(t) for t in chunk), sum(t.n_steps for t in chunk)))

    def merge(self, summary, index: int) -> None:
        """Add a chunk's :meth:`summary`, in the chunk order."""
        names, ids, counts = summary
        where = f"chunk {index} (from trajectory {ids[0]!r})"
        if self._names is None:
            self._names = names
        else:
            for what, have, want in zip(("states", "commands", "actions"), names, self._names):
                if have != want:
                    raise DataError(f"{where} has {what} {list(have)}, but the chunks before have "
                                    f"{list(want)}: a data set needs one layout; import every part with the same map")
        for i in ids:
            if i in self._ids:
                raise DataError(f"{where}: trajectory id {i!r} is already in chunk "
                                f"{self._ids[i]}; every trajectory needs its own id")
            self._ids[i] = index
        self._counts = [a + b for a, b in zip(self._counts, counts)]

    def result(self) -> Layout:
        if self._names is None:
            raise DataError("the source gave no chunks")
        return Layout(*self._names, *self._counts)


class FeatureMoments:
    """The transition features' standardisation (mean, scale), streamed.

    Equal to :func:`contacthmm.parts.logistic.standardization` of the whole data's features
    (the rows s_t of every model step, as ``Design.batch`` builds them): the mean, the
    population standard deviation, and scale 1 for a column whose standard deviation is at most
    ``CONSTANT_FEATURE_RTOL`` times its largest absolute value.

    Parameters
    ----------
    design : Design, optional
        How chunks of trajectories become features (``add``); not needed for ``add_array``.
    """

    def __init__(self, design=None):
        self.design = design
        self.n = 0
        self.mean = None
        self.m2 = None
        self.absmax = None
        self._sum = CompensatedSum()

    def add(self, chunk: TrajectorySet, index: int = 0) -> None:
        self.merge(self.summary(chunk, index), index)

    def summary(self, chunk: TrajectorySet, index: int = 0):
        """A chunk's count, mean, centred sum of squares, largest |x| and sum per column (on a
        worker), or None for no rows."""
        if self.design is None:
            raise ModelError("FeatureMoments.add needs the design that makes features of trajectories")
        return self.array_summary(self.design.batch(chunk).features)

    @staticmethod
    def array_summary(features):
        """:meth:`summary` of a (n, F) array of raw features."""
        if features is None:
            raise ModelError("the design has no transition features; standardisation needs them")
        x = np.asarray(features, dtype=float)
        if x.ndim != 2:
            raise ModelError(f"transition features must be a (samples, F) array, got {x.shape}")
        if x.shape[0] == 0:
            return None
        m_b = x.mean(axis=0)
        return x.shape[0], m_b, np.sum(np.square(x - m_b), axis=0), np.abs(x).max(axis=0), x.sum(axis=0)

    def add_array(self, features) -> None:
        """Add the rows of a (n, F) array of raw features."""
        self.merge(self.array_summary(features))

    def merge(self, summary, index: int = 0) -> None:
        """Add a chunk's :meth:`summary` (Chan's combination), in the chunk order."""
        if summary is None:
            return
        n_b, m_b, m2_b, absmax_b, sum_b = summary
        self._sum.add(sum_b)
        if self.mean is None:
            self.n, self.mean, self.m2, self.absmax = n_b, m_b, m2_b, absmax_b
            return
        if m_b.shape != self.mean.shape:
            raise ModelError(f"features of {m_b.size} columns added to moments of {self.mean.size}")
        n = self.n + n_b
        d = m_b - self.mean
        self.m2 = self.m2 + m2_b + d * d * (self.n * n_b / n)
        self.mean = self.mean + d * (n_b / n)
        self.n = n
        self.absmax = np.maximum(self.absmax, absmax_b)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, scale), (F,) each."""
        from contacthmm.parts.logistic import CONSTANT_FEATURE_RTOL

        if self.n == 0:
            raise ModelError("transition features must be a non-empty (samples, F) array: no samples were added")
        mean = self._sum.result() / self.n
        sd = np.sqrt(self.m2 / self.n)
        constant = sd <= CONSTANT_FEATURE_RTOL * self.absmax
        return mean, np.where(constant, 1.0, sd)


class MinMaxRange:
    """The LfD min-max scaler, streamed: equal to ``MinMaxScaler().fit(all samples)``.

    ``add`` takes a chunk of samples: a (n, D) array or a sequence of (T_i, D) arrays.
    """

    def __init__(self):
        self.lo = None
        self.hi = None

    def add(self, chunk, index: int = 0) -> None:
        self.merge(self.summary(chunk, index), index)

    @staticmethod
    def summary(chunk, index: int = 0):
        """Every array's (lo, hi) per column, in order (on a worker)."""
        return [(a.min(axis=0), a.max(axis=0)) for a in demonstration_arrays(chunk, index)]

    def merge(self, summary, index: int = 0) -> None:
        """Add a chunk's :meth:`summary`, in the chunk order."""
        for lo, hi in summary:
            if self.lo is None:
                self.lo, self.hi = lo, hi
                continue
            if lo.shape != self.lo.shape:
                raise DataError(f"chunk {index} has samples of {lo.size} dimensions, the chunks before "
                                f"{self.lo.size}; every demonstration needs the same columns")
            self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)

    def result(self):
        from contacthmm.lfd.normalization import CONSTANT_COLUMN_RTOL, MinMaxScaler

        if self.lo is None:
            raise DataError("the scaler needs (n, D) arrays of samples: no samples were added")
        rng = self.hi - self.lo
        constant = rng <= CONSTANT_COLUMN_RTOL * np.maximum(np.abs(self.lo), np.abs(self.hi))
        return MinMaxScaler(self.lo, np.where(constant, 1.0, rng))


#: The decimals to which a mass setting is rounded, those of ``mass_settings_of`` (a test compares them).
MASS_DECIMALS = 9


class MassSettings:
    """The discrete mass settings (the sorted distinct masses, rounded as
    :func:`contacthmm.parts.base.mass_settings_of` rounds them), streamed."""

    def __init__(self):
        self._settings: set = set()
        self._unknown = None

    def add(self, chunk: TrajectorySet, index: int = 0) -> None:
        self.merge(self.summary(chunk, index), index)

    @staticmethod
    def summary(chunk: TrajectorySet, index: int = 0):
        """The chunk's rounded masses and the id of its first trajectory without one (on a worker)."""
        m = np.asarray(chunk.masses, dtype=float)
        bad = np.flatnonzero(~np.isfinite(m))
        return (set(np.round(m[np.isfinite(m)], MASS_DECIMALS).tolist()),
                chunk[int(bad[0])].id if bad.size else None)

    def merge(self, summary, index: int = 0) -> None:
        """Add a chunk's :meth:`summary`, in the chunk order."""
        settings, unknown = summary
        if unknown is not None and self._unknown is None:
            self._unknown = f"{unknown!r} in chunk {index}"
        self._settings.update(settings)

    def result(self) -> np.ndarray:
        if self._unknown is not None:
            raise ModelError("ARHMM-MassDep is trained per mass setting: every training trajectory needs a mass "
                             f"(trajectory {self._unknown} has none)")
        return np.array(sorted(self._settings), dtype=float)


def chunk_summaries(chunk, index: int, accumulators) -> list:
    """Every accumulator's ``summary`` of one chunk (what a worker sends back)."""
    return [acc.summary(chunk, index) for acc in accumulators]


def prepass(source, *accumulators, chunks=None):
    """Feed every chunk of ``source`` (in order) to every accumulator, in one read of the data.

    Parameters
    ----------
    source : ChunkedSource or iterable of chunks
    *accumulators : objects with ``add(chunk, index)``; for ``chunks``, also ``summary(chunk,
        index)`` (small and picklable, computed where the chunk is read) and ``merge(summary,
        index)`` (``add`` is ``merge(summary(...))``)
    chunks : SerialMap or DaskMap, optional
        Where the chunks are read (:mod:`contacthmm.stream.executor`): on Dask the workers read
        their chunks and send back only the summaries, which are merged here in the chunk order,
        so the results are the serial ones.

    Returns
    -------
    list
        ``result()`` of every accumulator, in the order given.
    """
    if chunks is None:
        for index, chunk in enumerate(source):
            for acc in accumulators:
                acc.add(chunk, index)
    else:
        for index, summaries in enumerate(chunks(chunk_summaries, accumulators, with_index=True)):
            for acc, summary in zip(accumulators, summaries):
                acc.merge(summary, index)
    return [acc.result() for acc in accumulators]
