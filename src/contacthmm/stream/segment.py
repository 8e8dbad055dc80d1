"""Streamed segmentation: a fitted switching model's modes over a chunked source, written chunk
by chunk.

:func:`segment_stream` writes what ``contacthmm segment`` writes (the per-step table, the
phases, the plot) and counts what it prints, holding one chunk at a time:

* every chunk is segmented on its own (``SwitchingModel.segment``: a trajectory's Viterbi path
  and posteriors depend on that trajectory only), here or on a Dask worker that reads the chunk
  itself (:mod:`contacthmm.stream.executor`), and sends back its formatted rows; the client
  writes them in the source's order, whichever worker finished first, with at most
  ``IN_FLIGHT_PER_WORKER`` chunks per worker out at once (so the rows waiting to be written
  stay a few chunks' worth, however large the data set);
* the whole-data summaries come from running counts: the steps in each Viterbi mode (the mode
  shares), the confusion counts of modes against the true labels, from which the best matching
  (Hungarian) and the agreement are computed once all chunks are in, as in memory;
* what needs that matching is kept on disk until it is known, in anonymous temporary files in
  the output's folder: the phase rows (their ``matched_label``) and the per-trajectory summary
  lines (their agreement);
* the columns of the whole data set (a ``time`` column when some trajectory has times, a
  ``true_mode`` column when every one has true modes) are taken from the first chunk; a later
  chunk that changes them (a first trajectory with times, or one without true modes) restarts
  the pass with the wider columns, at most twice, so the files equal the in-memory ones;
* the plot shows the trajectories an in-memory ``segment`` plots by default (one per mass, at
  most six): the pass keeps the index of the first trajectory of every mass, and those few
  trajectories are read again and drawn at the end.

On data that fit in memory the files and the counts equal those of the in-memory ``segment``
byte for byte.  Every output is staged and moved into place only when all chunks are written
(:func:`contacthmm.atomic.staged_files`): an error or Ctrl-C leaves none.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contacthmm.errors import DataError
from contacthmm.inference.segmentation import TRUE_MODE_COLUMN

__all__ = ["Columns", "StreamedSegmentation", "chunk_segment", "segment_stream"]

#: Trajectories whose estimated mass is named in :attr:`StreamedSegmentation.estimated`.
SHOWN_ESTIMATES = 10
#: On Dask, chunks submitted and not yet written, per worker: two keep a worker busy while the
#: client writes the chunk before.
IN_FLIGHT_PER_WORKER = 2


@dataclass(frozen=True)
class Columns:
    """The whole-data columns of the tables: ``times`` (some trajectory has times: a ``time``
    column, blank for the others) and ``true_modes`` (every trajectory has true modes: a
    ``true_mode`` column, the agreement, ``matched_label``)."""

    times: bool
    true_modes: bool

    @classmethod
    def of(cls, trajectories, true_mode_column: str | None) -> Columns:
        trajs = list(trajectories)
        return cls(any(t.times is not None for t in trajs),
                   true_mode_column is not None and all(true_mode_column in t.meta for t in trajs))

    def covers(self, other: Columns) -> bool:
        """Whether a chunk with the columns ``other`` can be written with these."""
        return (self.times or not other.times) and (other.true_modes or not self.true_modes)

    def widened(self, other: Columns) -> Columns:
        return Columns(self.times or other.times, self.true_modes and other.true_modes)


@dataclass
class ChunkSegments:
    """What one chunk's segmentation sends back: its formatted rows and its counts.

    Attributes
    ----------
    columns : Columns
        The chunk's own columns.
    fits : bool
        False when the chunk cannot be written with the columns asked for (nothing else is set).
    rows : str
        The per-step rows, each ending in a newline.
    phases : list of (int, str)
        (mode, phase row without ``matched_label``).
    lines : list of (str, list or None, int)
        Per trajectory: its summary line without the agreement, its (mode, label, count) pairs
        (with true modes), its steps.
    mode_counts : int array (K,)
    confusion : dict str -> int array (K,)
        Steps per mode of every true label.
    estimated : list of (str, float)
        The first trajectories whose mass was estimated, and that mass.
    n_estimated : int
    first_of_mass : dict float -> int
        The index (in the chunk) of the first trajectory of every mass.
    caught : list of (type, str)
        The warnings raised while segmenting, re-issued by the client.
    """

    columns: Columns
    fits: bool = True
    rows: str = ""
    phases: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    n_trajectories: int = 0
    n_steps: int = 0
    mode_counts: np.ndarray | None = None
    confusion: dict = field(default_factory=dict)
    estimated: list = field(default_factory=list)
    n_estimated: int = 0
    first_of_mass: dict = field(default_factory=dict)
    caught: list = field(default_factory=list)


def chunk_masses(model, trajectories, candidates):
    """The mass to segment every trajectory of a chunk at (None: their own) and the estimated ones,
    by the rule of ``contacthmm segment --masses``: a trajectory without a mass, for a model that
    uses the mass, at its MAP mass among ``candidates``.

    Raises
    ------
    DataError
        A trajectory has no mass, the model uses the mass and no candidates are given.
    """
    missing = [t.id for t in trajectories if t.mass is None]
    if not missing or not model.design_.uses_mass:
        return None, []
    if candidates is None:
        raise DataError(f"trajectory {missing[0]!r} has no mass, and this model uses the mass: give candidate "
                        "masses (--masses M1,M2,... on the command line); each trajectory without a mass is "
                        "segmented at its MAP mass among them")
    from contacthmm.inference.mass import plug_in_masses

    masses, estimated = plug_in_masses(model, trajectories, candidates)
    return masses, [(t.id, float(m)) for t, m, e in zip(trajectories, masses, estimated) if e]


def chunk_segment(chunk, model, candidates, columns: Columns, true_mode_column: str | None, lines: bool,
                  ) -> ChunkSegments:
    """Segment one chunk (here, or on a Dask worker) and format its rows with ``columns``.

    Parameters
    ----------
    chunk : TrajectorySet
    model : SwitchingModel (fitted)
    candidates : list of float or None
        Candidate masses for trajectories without one (:func:`chunk_masses`).
    columns : Columns
        The whole data set's columns, as far as known.
    true_mode_column : str or None
    lines : bool
        Also the per-trajectory summary lines.

    Returns
    -------
    ChunkSegments
        ``fits`` False when the chunk needs wider columns (then nothing is computed).
    """
    from contacthmm.data.csv_format import check_model_range
    from contacthmm.inference.segmentation import segment_trajectories, sequence_line

    trajs = list(chunk)
    own = Columns.of(trajs, true_mode_column)
    if not columns.covers(own):
        return ChunkSegments(own, fits=False)
    check_model_range(trajs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        masses, estimated = chunk_masses(model, trajs, candidates)
        seg = segment_trajectories(model, trajs, masses, true_mode_column if columns.true_modes else None)
    K = seg.n_modes
    out = ChunkSegments(own, n_trajectories=len(seg), n_steps=seg.n_steps,
                        estimated=estimated[:SHOWN_ESTIMATES], n_estimated=len(estimated),
                        caught=[(w.category, str(w.message)) for w in caught])
    out.rows = seg.csv_rows(times=columns.times, true_modes=columns.true_modes)
    out.phases = [row for i in range(len(seg)) for row in seg.phase_rows(i, times=columns.times)]
    path = np.concatenate(seg.viterbi) if len(seg) else np.zeros(0, dtype=np.int64)
    out.mode_counts = np.bincount(path, minlength=K)
    labels, cells = np.zeros(0, dtype=str), np.zeros(0, dtype=np.int64)
    if columns.true_modes and len(seg):
        labels, index = np.unique(np.concatenate(seg.true_modes), return_inverse=True)
        cells = path * len(labels) + index.ravel()       # (mode, label) of every step, as one number
        counts = np.bincount(cells, minlength=K * len(labels)).reshape(K, len(labels))
        out.confusion = {str(lab): counts[:, j] for j, lab in enumerate(labels)}
    if lines:
        ends = np.cumsum([len(v) for v in seg.viterbi])
        for i, sid in enumerate(seg.ids):
            pairs = None
            if columns.true_modes:
                # this trajectory's confusion counts, for its agreement once the matching is known
                hit, n = np.unique(cells[ends[i] - len(seg.viterbi[i]):ends[i]], return_counts=True)
                pairs = [[int(c // len(labels)), str(labels[c % len(labels)]), int(k)] for c, k in zip(hit, n)]
            out.lines.append((sequence_line(sid, seg.phases(i), None), pairs, len(seg.viterbi[i])))
    for i, t in enumerate(trajs):
        if t.mass is not None:
            out.first_of_mass.setdefault(float(t.mass), i)
    return out


class StreamedSegmentation:
    """What a streamed segmentation counted (the files are written by then).

    Attributes
    ----------
    n_modes : int
    n_trajectories, n_steps, n_chunks : int
    mode_counts : int array (K,)
        Steps in each Viterbi mode.
    columns : Columns
        The tables' whole-data columns.
    mapping : dict int -> str or None
        Mode -> true label after the best matching (None without true modes).
    agreement : float or None
        Fraction of all steps whose mode matches the true label after the matching.
    estimated : list of (str, float)
        The first :data:`SHOWN_ESTIMATES` trajectories segmented at an estimated mass, and that mass.
    n_estimated : int
        How many trajectories were.
    """

    def __init__(self, n_modes, totals, columns, n_chunks, mapping, agreement, spool):
        self.n_modes, self.columns, self.n_chunks = int(n_modes), columns, int(n_chunks)
        self.n_trajectories, self.n_steps = totals.n_trajectories, totals.n_steps
        self.mode_counts = totals.mode_counts
        self.estimated, self.n_estimated = totals.estimated, totals.n_estimated
        self.mapping, self.agreement = mapping, agreement
        self._spool = spool

    def __len__(self) -> int:
        return self.n_trajectories

    def mode_shares(self) -> np.ndarray:
        """Fraction of all steps in each Viterbi mode, (K,)."""
        return self.mode_counts / max(self.mode_counts.sum(), 1)

    def summary_lines(self):
        """The lines of :meth:`Segmentation.summary_lines
        <contacthmm.inference.segmentation.Segmentation.summary_lines>`, read back from disk: one
        per trajectory (when ``lines`` was asked for), then the agreement (with true modes)."""
        from contacthmm.inference.segmentation import agreement_line

        if self._spool is not None:
            self._spool.seek(0)
            for record in self._spool:
                text, pairs, n = json.loads(record)
                if pairs is not None:
                    hits = sum(c for k, lab, c in pairs if self.mapping.get(k, "") == lab)
                    text += f"  (agreement {hits / n if n else float('nan'):.3f})"
                yield text
        if self.agreement is not None:
            yield agreement_line(self.mapping, self.agreement, self.n_steps)

    def close(self) -> None:
        """Drop the summary lines kept on disk."""
        if self._spool is not None:
            self._spool.close()
            self._spool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        extra = "" if self.agreement is None else f", agreement={self.agreement:.3f}"
        return (f"StreamedSegmentation({self.n_trajectories} sequences, {self.n_steps} steps, {self.n_modes} modes, "
                f"{self.n_chunks} chunks{extra})")


class _Totals:
    """The running counts of one pass."""

    def __init__(self, n_modes: int):
        self.n_trajectories = self.n_steps = self.n_estimated = 0
        self.mode_counts = np.zeros(n_modes, dtype=np.int64)
        self.confusion: dict = {}
        self.estimated: list = []
        self.first_of_mass: dict = {}
        self.chunk_sizes: list = []
        self.caught: dict = {}

    def add(self, part: ChunkSegments) -> None:
        offset = self.n_trajectories
        self.n_trajectories += part.n_trajectories
        self.n_steps += part.n_steps
        self.mode_counts += part.mode_counts
        for lab, counts in part.confusion.items():
            self.confusion[lab] = self.confusion.get(lab, 0) + counts
        self.estimated.extend(part.estimated[:SHOWN_ESTIMATES - len(self.estimated)])
        self.n_estimated += part.n_estimated
        for m, i in part.first_of_mass.items():
            self.first_of_mass.setdefault(m, offset + i)
        self.chunk_sizes.append(part.n_trajectories)
        for category, message in part.caught:
            self.caught.setdefault((category, message), None)

    def matching(self):
        """The best matching and the agreement from the summed confusion counts."""
        from contacthmm.inference.segmentation import match_confusion

        labels = np.unique(np.array(list(self.confusion), dtype=str))
        K = len(self.mode_counts)
        confusion = np.zeros((K, len(labels)))
        for j, lab in enumerate(labels):
            confusion[:, j] = self.confusion[str(lab)]
        return match_confusion(confusion, labels, self.n_steps)


class _Widen(Exception):
    def __init__(self, columns: Columns):
        self.columns = columns


def _spool(folder: Path):
    # anonymous (unlinked at once), beside the outputs: as large as the phases, not in memory
    return tempfile.TemporaryFile("w+", encoding="utf-8", newline="", dir=folder)


def _pass(chunks, model, candidates, columns, true_mode_column, id_column, files, lines, bar):
    """One pass over the chunks, the rows written into ``files`` (out, phases spool, lines spool)."""
    from contacthmm.inference.segmentation import step_columns

    out, phases, spool = files
    totals = _Totals(model.n_modes)
    header = step_columns(model.n_modes, times=columns.times, true_modes=columns.true_modes)
    header[0] = id_column
    if out is not None:
        out.write(",".join(header) + "\n")
    results = chunks(chunk_segment, model, candidates, columns, true_mode_column, lines)
    try:
        for part in results:
            if not part.fits:
                raise _Widen(columns.widened(part.columns))
            if out is not None:
                out.write(part.rows)
            if phases is not None:
                for mode, row in part.phases:
                    phases.write(json.dumps([mode, row]) + "\n")
            if spool is not None:
                for record in part.lines:
                    spool.write(json.dumps(record) + "\n")
            totals.add(part)
            bar.update(1)
    finally:
        results.close()   # on Dask: the chunks not yet done are cancelled
    return totals


def _write_phases(spool, path, columns, mapping, id_column) -> None:
    from contacthmm.inference.segmentation import csv_field, phase_columns

    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(phase_columns(id_column=id_column, times=columns.times, labels=columns.true_modes)) + "\n")
        spool.seek(0)
        for record in spool:
            mode, row = json.loads(record)
            fh.write(row + ("," + csv_field(mapping.get(mode, "")) if mapping is not None else "") + "\n")


def _read_trajectories(source, chunk_sizes, indices):
    """The trajectories of global ``indices``, in that order, reading only the chunks that hold them."""
    offsets = np.concatenate([[0], np.cumsum(chunk_sizes)])
    where = {i: int(np.searchsorted(offsets, i, side="right") - 1) for i in indices}
    wanted = sorted(set(where.values()))
    chunks = {}
    if hasattr(source, "descriptors") and hasattr(source, "read"):
        descriptors = source.descriptors()
        chunks = {c: source.read(descriptors[c]) for c in wanted}
    else:
        for c, chunk in enumerate(source):
            if c in wanted:
                chunks[c] = chunk
            if c >= wanted[-1]:
                break
    return [chunks[where[i]][int(i - offsets[where[i]])] for i in indices]


def _plot(path, model, source, totals, columns, candidates, true_mode_column, mapping, agreement) -> None:
    """The in-memory default plot (one trajectory per mass, at most six), from the few trajectories
    it shows, read again."""
    from contacthmm.data.trajectory import TrajectorySet
    from contacthmm.inference.segmentation import segment_trajectories
    from contacthmm.inference.segmentation_plot import pick_indices, plot_segmentation, save_figure

    indices = pick_indices(totals.first_of_mass, totals.n_trajectories)
    shown = TrajectorySet(_read_trajectories(source, totals.chunk_sizes, indices))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # said once already, by the pass
        masses, _ = chunk_masses(model, shown, candidates)
        seg = segment_trajectories(model, shown, masses, true_mode_column if columns.true_modes else None)
    seg.mapping, seg.agreement = mapping, agreement   # the whole data set's matching
    save_figure(plot_segmentation(seg, shown, indices=range(len(shown))), path)


def segment_stream(model, source, out=None, *, phases=None, plot=None, candidates=None,
                   true_mode_column: str | None = TRUE_MODE_COLUMN, id_column: str = "trajectory",
                   lines: bool = True, dask=None, chunk_progress: bool = False, numba_threads: int = 1,
                   ) -> StreamedSegmentation:
    """Segment every trajectory of a chunked source with a fitted switching model, writing the
    tables chunk by chunk (see the module docstring).

    Parameters
    ----------
    model : SwitchingModel (fitted)
    source : ChunkedSource or re-iterable of TrajectorySet chunks
        Read once (a first chunk again for the columns, and again when a chunk widens them;
        with ``plot``, the chunks of the plotted trajectories once more).
    out : path, optional
        The per-step table, :meth:`Segmentation.to_csv
        <contacthmm.inference.segmentation.Segmentation.to_csv>`'s rows:
        ``trajectory,step[,time],mode,posterior:<k>...,filtered:<k>...[,true_mode]``.
    phases : path, optional
        The phases, :meth:`~contacthmm.inference.segmentation.Segmentation.phases_to_csv`'s rows.
    plot : path, optional
        PNG of the default trajectories (one per mass, at most six), as ``contacthmm segment --plot``.
    candidates : list of float, optional
        Candidate masses: a trajectory without a mass (for a model that uses the mass) is
        segmented at its MAP mass among them.
    true_mode_column : str or None
        Meta column of the true modes (default ``"mode"``), used when every trajectory has it.
    id_column : str
        Name of the tables' first column.
    lines : bool
        Keep the per-trajectory summary lines (on disk) for :meth:`StreamedSegmentation.summary_lines`.
    dask : str or distributed.Client, optional
        Segment the chunks on Dask workers (``"local:N"``, ``"tcp://host:port"`` or a client; see
        :func:`contacthmm.stream.executor.chunk_map`); the client writes the rows in order.
    chunk_progress : bool
        A progress bar (stderr) over the chunks.
    numba_threads : int
        numba threads of each LocalCluster worker.

    Returns
    -------
    StreamedSegmentation
        The counts (trajectories, steps, mode shares, matching and agreement) and the summary
        lines, equal to those of the in-memory :class:`~contacthmm.inference.segmentation.Segmentation`.

    Raises
    ------
    DataError
        A chunk cannot be read or segmented (nothing is written).

    Notes
    -----
    The sample-rate check (``SampleRateWarning``) is made per chunk, and a warning is given
    once; in memory it is made once over all steps.
    """
    from contacthmm.atomic import staged_files
    from contacthmm.io.progress import progress_bar
    from contacthmm.stream.executor import chunk_map

    model._check_fitted()
    outputs = {name: p for name, p in (("out", out), ("phases", phases), ("plot", plot)) if p is not None}
    folder = Path(next(iter(outputs.values()))).parent if outputs else Path(tempfile.gettempdir())
    # a bad --dask is refused before any read; the chunks' rows wait on the workers until written
    # in order, so a few per worker are out at once
    chunks = chunk_map(source, dask, numba_threads=numba_threads, in_flight_per_worker=IN_FLIGHT_PER_WORKER)
    try:
        first = next(iter(source), None)
        if first is None:
            raise DataError("the source has no chunks: nothing to segment")
        columns = Columns.of(first, true_mode_column)
        del first   # one chunk in memory at a time
        n_chunks = len(source.descriptors()) if hasattr(source, "descriptors") else 0
        with staged_files(*outputs.values()) as tmps, contextlib.ExitStack() as kept:
            tmp = dict(zip(outputs, tmps))
            while True:   # at most three passes: the columns widen at most twice, never back
                with contextlib.ExitStack() as this_pass:
                    spool = this_pass.enter_context(_spool(folder)) if lines else None
                    phase_spool = this_pass.enter_context(_spool(folder)) if "phases" in tmp else None
                    fh = this_pass.enter_context(open(tmp["out"], "w", encoding="utf-8", newline="")
                                                 ) if "out" in tmp else None
                    bar = progress_bar(chunk_progress, n_chunks, "segment", "chunk")
                    this_pass.callback(bar.close)
                    try:
                        totals = _pass(chunks, model, candidates, columns, true_mode_column, id_column,
                                       (fh, phase_spool, spool), lines, bar)
                    except _Widen as widen:
                        columns = widen.columns
                        continue
                    bar.close()
                    kept.push(this_pass.pop_all())   # the spools outlive the pass
                    break
            if fh is not None:
                fh.close()
            mapping, agreement = totals.matching() if columns.true_modes else (None, None)
            if phase_spool is not None:
                _write_phases(phase_spool, tmp["phases"], columns, mapping, id_column)
                phase_spool.close()
            if "plot" in tmp:
                _plot(tmp["plot"], model, source, totals, columns, candidates, true_mode_column, mapping, agreement)
            if spool is not None:
                kept.pop_all()    # the summary lines' spool goes to the result, which closes it
    finally:
        chunks.close()
    for category, message in totals.caught:
        warnings.warn(message, category, stacklevel=2)
    return StreamedSegmentation(model.n_modes, totals, columns, len(totals.chunk_sizes), mapping, agreement, spool)
