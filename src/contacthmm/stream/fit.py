"""Streamed EM: a ``SwitchingModel`` fitted over a chunked source, on the package's one EM driver.

The driver (:mod:`contacthmm.fitting.driver`) runs restarts, convergence and warnings exactly
as in memory; this module supplies it a streamed configuration (an ``EMProblem``):

* ``initialize``: the in-memory rule on the data set's sequence lengths
  (:func:`~contacthmm.fitting.initialization.init_sequences`): every sequence when the data
  set has at most :data:`~contacthmm.fitting.initialization.INIT_MAX_STEPS` steps, else a
  seeded subsample of whole sequences; those sequences are read where the chunks are read (on
  Dask the chunks holding them send back only those) into one batch and initialised as in
  memory, so both fits start from the same parameters;
* ``e_step``: one pass over the chunks, every chunk's statistics from the kernel an in-memory
  fit runs (:func:`contacthmm.stream.statistics.switching_chunk_statistics`), per-sequence
  values kept in the global order and sums added with compensation
  (:class:`~contacthmm.stream.statistics.SummedStatistics`);
* the M-steps: the parts' own, from the summed statistics; what they read of the batch besides
  (the mass of every sequence) is kept from the pre-pass, one number per sequence.  The
  STARHMMs' transition M-steps run their Newton passes over the chunks
  (:mod:`contacthmm.stream.newton`: the per-step weights recomputed per chunk and pass).  The
  Student-t emission solves A_k, Sigma_k from its scale-weighted Gram sums and runs its ECME
  step for nu with every evaluation of the equation a pass over the chunks
  (:func:`student_t_dof_step`);
* the pre-pass (layout, lengths, masses) runs where the chunks are read too
  (:func:`contacthmm.stream.prepass.prepass` over the chunk map);
* where: :mod:`contacthmm.stream.executor` processes the chunks here or on Dask workers that
  read them themselves, the results added in the chunk order either way.
* the chunk cache (:mod:`contacthmm.stream.cache`): the pre-pass writes every chunk's prepared
  arrays (the batch, the ARHMMs' lane layout) to disk and every later pass memory-maps them
  instead of reading the source (on Dask, each worker its own, filled by one pass of the
  workers); ``cache=False`` reads the source in every pass.  The numbers are the same.

On data that fit in memory the streamed fit equals the in-memory fit (same data, same seed) to
rounding in every parameter and the log-likelihood.  Memory: one chunk and its statistics, the
initialisation's batch (at most ``INIT_MAX_STEPS`` steps), and a few numbers per sequence;
disk: the chunk cache, :func:`contacthmm.stream.cache.bytes_per_step` per model step at most.
"""

from __future__ import annotations

import copy

import numpy as np

from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import ModelError
from contacthmm.models.switching import _SwitchingEM
from contacthmm.parts.base import Batch
from contacthmm.stream.prepass import CompensatedSum, LayoutCheck, prepass
from contacthmm.stream.statistics import _Sums, student_t_dof_sums, student_t_gram, switching_chunk_statistics

__all__ = ["StreamedSwitchingEM", "fit_stream", "log_likelihood_stream", "score_stream"]

#: ``init_rate`` before the initialisation read any sequence (every part held).
_NOT_READ = object()


class _SequenceTable:
    """Pre-pass accumulator: model steps and mass of every sequence, in the global order, and
    the first chunk's first trajectory (the design's layout, a sample rate); ``result()`` also
    gives the number of sequences of every chunk."""

    def __init__(self):
        self.steps, self.mass, self.first = [], [], None

    @staticmethod
    def summary(chunk: TrajectorySet, index: int):
        return (np.array([t.n_steps for t in chunk], dtype=np.int64), np.asarray(chunk.masses, dtype=float),
                chunk[:1] if index == 0 else None)

    def merge(self, summary, index: int) -> None:
        steps, mass, first = summary
        self.steps.append(steps)
        self.mass.append(mass)
        if index == 0:
            self.first = first

    def add(self, chunk: TrajectorySet, index: int) -> None:
        self.merge(self.summary(chunk, index), index)

    def result(self):
        """(steps (S,), masses (S,), sequences per chunk, the first trajectory as a set)."""
        return (np.concatenate(self.steps), np.concatenate(self.mass),
                np.array([len(s) for s in self.steps], dtype=np.int64), self.first)


def _chunk_bar(enabled: bool, n_chunks: int):
    from contacthmm.io.progress import progress_bar

    return progress_bar(enabled, n_chunks, "E-step", "chunk")


def streamed_kinds(parts) -> dict:
    """How each part of a switching model streams (its M-step from summed statistics, or the
    streamed Newton passes); a part of another class is refused.

    Raises
    ------
    ModelError
        A part whose M-step reads per-step statistics this module does not stream (a part of
        one's own, or a subclass of the package's).
    """
    from contacthmm.parts.emission_residual import ResidualGaussianEmission
    from contacthmm.parts.emission_student_t import StudentTResidualEmission
    from contacthmm.parts.initial import CategoricalInitial, MassDependentInitial
    from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions
    from contacthmm.parts.transitions_softmax import SoftmaxInitial, SoftmaxTransitions
    from contacthmm.parts.transitions_stationary import MassDependentTransitions, StationaryTransitions

    known = {"initial": {CategoricalInitial: "sums", MassDependentInitial: "sums", EntryExitInitial: "tied",
                         SoftmaxInitial: "softmax"},
             "transitions": {StationaryTransitions: "sums", MassDependentTransitions: "sums",
                             EntryExitTransitions: "entry-exit", SoftmaxTransitions: "softmax"},
             "emission": {ResidualGaussianEmission: "sums", StudentTResidualEmission: "student-t"}}
    out = {}
    for role, part in zip(("initial", "transitions", "emission"), parts):
        kind = known[role].get(type(part))   # the class itself: a subclass may read other statistics
        if kind is None:
            raise ModelError(f"a streamed fit does not support the {role} part {type(part).__name__}: it streams the "
                             "four models' parts with the Gaussian or Student-t residual emission; fit this model in "
                             "memory")
        out[role] = kind
    return out


class StreamedSwitchingEM(_SwitchingEM):
    """A SwitchingModel's streamed configuration of the EM driver (see the module docstring):
    the in-memory configuration's parts, M-steps, priors and words, with a streamed E-step and
    initialisation.  Its ``batch`` holds what the M-steps read besides the statistics: the
    steps and mass of every sequence.

    Parameters
    ----------
    model : SwitchingModel
    design : Design
    source : ChunkedSource or re-iterable of TrajectorySet chunks
    start : dict
        Parts held from the model (warm start, fixed parts), as in memory.
    steps, mass : arrays (S,)
        Model steps and mass of every sequence (the pre-pass).
    n_chunks : int
    chunk_progress : bool
        A progress bar over the chunks of every E-step.
    chunks : SerialMap or DaskMap, optional
        Where the chunks are processed (:mod:`contacthmm.stream.executor`; default here).
    """

    def __init__(self, model, design, source, start: dict, steps: np.ndarray, mass: np.ndarray, n_chunks: int,
                 chunk_progress: bool = False, chunks=None, chunk_sizes=None, cache=None,
                 workers_cache: bool = False):
        from contacthmm.stream.executor import SerialMap

        super().__init__(model, design, Batch(lengths=steps, mass=mass), start)
        self.source, self.n_chunks, self.chunk_progress = source, n_chunks, chunk_progress
        self.chunk_sizes, self.cache, self.workers_cache = chunk_sizes, cache, workers_cache
        self.init_rate = _NOT_READ
        self.chunks = SerialMap(source) if chunks is None else chunks
        self.chunk_sizes = chunk_sizes
        # the parts' classes decide the M-steps (built empty: nothing is read)
        self.kinds = streamed_kinds(model._new_parts(design))
        self.init_trajectories = None
        self._e_parts = self._info = None

    def init_batch(self, rng: np.random.Generator):
        from contacthmm.fitting.initialization import init_sequences

        # the in-memory rule on the same lengths: the same sequences, from the chunk cache's
        # rows when this process has them (or the Dask workers' caches), else read where the
        # chunks are read
        chosen = init_sequences(self.batch.lengths, rng)
        if self.cache is not None:
            from contacthmm.stream.cache import cached_sequences

            batch, self.init_rate = cached_sequences(self.cache, self.source, self.design, chosen, self.chunk_sizes)
            return batch
        if self.workers_cache:   # the Dask workers' own caches: each sends back its chunks' chosen rows
            from contacthmm.stream.cache import assemble_rows, chunk_rows

            parts = [p for p in self.chunks(chunk_rows, self.design, chosen, self.chunk_sizes) if p is not None]
            batch, self.init_rate = assemble_rows(parts)
            return batch
        from contacthmm.data.sample_rate import sample_rate

        if self.chunk_sizes is None:
            self.init_trajectories = read_sequences(self.source, chosen)
        else:
            self.init_trajectories = gather_sequences(self.chunks, self.chunk_sizes, chosen)
        self.init_rate = sample_rate(self.init_trajectories)
        return self.design.batch(self.init_trajectories)

    def prepare(self, starts) -> None:
        """Nothing: every E-step reads the chunks and lays them out anew."""

    def e_step(self, parts):
        if self.kinds["transitions"] in ("entry-exit", "softmax") or self.kinds["emission"] == "student-t":
            # the transition M-step's Newton passes and the Student-t's nu passes recompute the
            # posteriors from these parameters
            self._e_parts = copy.deepcopy(tuple(parts))
        return streamed_statistics(parts, self.design, self.chunks, n_chunks=self.n_chunks,
                                   progress=self.chunk_progress)

    def m_steps(self, free: frozenset):
        swap = {}
        if self.kinds["transitions"] == "entry-exit":
            swap["transitions"] = self._ee_transitions
        elif self.kinds["transitions"] == "softmax":
            swap["transitions"] = self._std_transitions
        if self.kinds["initial"] == "softmax":
            swap["initial"] = self._std_initial
        if self.kinds["emission"] == "student-t":
            swap["emission"] = self._student_t_emission
        return [(name, swap.get(name, step)) for name, step in super().m_steps(free)]

    def _design_info(self, transitions) -> dict:
        key = (transitions.feature_mean_.tobytes(), transitions.feature_scale_.tobytes())
        if self._info is None or self._info[0] != key:   # once per standardisation (per restart)
            from contacthmm.stream.newton import design_pass

            self._info = (key, design_pass(transitions, self.design, self.chunks))
        return self._info[1]

    def _ee_transitions(self, parts, statistics) -> None:
        from contacthmm.stream.newton import ee_transition_m_step

        ee_transition_m_step(parts[1], self._e_parts, self.design, self.chunks, self._design_info(parts[1]))

    def _std_transitions(self, parts, statistics) -> None:
        from contacthmm.stream.newton import std_transition_m_step

        std_transition_m_step(parts[1], self._e_parts, self.design, self.chunks, self._design_info(parts[1]))

    def _std_initial(self, parts, statistics) -> None:
        from contacthmm.parts.logistic import NEWTON_STEPS_PER_EM_ITERATION

        # one design row per sequence: the in-memory M-step on those rows, the same columns in order
        first = self._design_info(parts[1])["first"]
        batch = Batch(lengths=np.ones(len(first), dtype=np.int64), features=first)
        parts[0]._fit(batch, statistics.first_gamma, NEWTON_STEPS_PER_EM_ITERATION)

    def _student_t_emission(self, parts, statistics) -> None:
        # A_k, Sigma_k from the scale-weighted Gram sums of the E-step; then nu by ECME at them
        emission = parts[2]
        emission._fit_gram(statistics.gram, statistics.weight)
        if emission.fit_dof:
            student_t_dof_step(emission, self._e_parts, self.design, self.chunks, statistics.weight)

    def data_numbers(self):
        n_steps, dims = int(np.sum(self.batch.lengths)), self.design.n_targets
        return n_steps * dims, f"{n_steps} steps x {dims} state dimensions"


def read_sequences(source, chosen: np.ndarray | None, chunk_sizes=None) -> TrajectorySet:
    """The sequences ``chosen`` (global indices, sorted; None: all) of ``source``, in one set;
    with the sequences per chunk (``chunk_sizes``) of a source with descriptors, only the chunks
    that hold chosen sequences are read."""
    if chosen is not None and chunk_sizes is not None and hasattr(source, "descriptors"):
        ends = np.cumsum(chunk_sizes)
        wanted = np.unique(np.searchsorted(ends, chosen, side="right"))
        descriptors = source.descriptors()
        chunks = ((int(ends[i] - chunk_sizes[i]), source.read(descriptors[i])) for i in wanted)
    else:
        chunks = None
    if chunks is not None:
        out = []
        for offset, chunk in chunks:
            lo, hi = np.searchsorted(chosen, [offset, offset + len(chunk)])
            out.extend(chunk[int(i - offset)] for i in chosen[lo:hi])
        return TrajectorySet(out)
    out, offset = [], 0
    for chunk in source:
        n = len(chunk)
        if chosen is None:
            out.extend(chunk)
        else:
            lo, hi = np.searchsorted(chosen, [offset, offset + n])
            out.extend(chunk[int(i - offset)] for i in chosen[lo:hi])
        offset += n
    return TrajectorySet(out)


def chunk_sequences(chunk, positions) -> list:
    """The trajectories of a chunk at ``positions`` (indices inside the chunk)."""
    return [chunk[int(i)] for i in positions]


def gather_sequences(chunks, sizes: np.ndarray, chosen: np.ndarray | None) -> TrajectorySet:
    """The sequences ``chosen`` (global indices, sorted; None: all), read where the chunks are
    read (``chunks``, a chunk map; ``sizes``: sequences per chunk): only the chunks that hold
    some are read, and each sends back only those."""
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    if chosen is None:
        per_chunk = [np.arange(n) for n in sizes]
    else:
        cut = np.searchsorted(chosen, offsets)
        per_chunk = [chosen[cut[c]:cut[c + 1]] - offsets[c] for c in range(len(sizes))]
    positions = {c: p for c, p in enumerate(per_chunk) if len(p)}
    out = []
    for part in chunks(chunk_sequences, each=positions):   # each chunk is sent its own positions only
        out.extend(part)
    return TrajectorySet(out)


def chunk_e_step(chunk, parts, design):
    """One chunk's E-step statistics, reduced to what is summed or kept per sequence (no per-step
    array, so that a worker sends back only these): log p(x_s), p(rho_1 | data) and the length of
    every sequence; the expected transition counts per matrix (the ARHMMs); the posterior-weighted
    Gram matrices sum_t gamma_t(k) z_t z_t^T of z_t = [x_t, y_t] and weights sum_t gamma_t(k).
    Fused statistics come with their Gram matrices (for a Student-t emission over dense or
    entry-exit transitions, the generated kernel's scale-weighted ones, sum_t gamma_t(k)
    E[u_t | y_t, k] z_t z_t^T).  A posterior (STARHMM-STD) gets its Gram
    matrices computed on the chunk, as the in-memory emission M-step computes them from the
    whole posterior (for the Student-t the scales' E-step at the chunk's parameters,
    :func:`~contacthmm.stream.statistics.student_t_gram`); its expected transition counts per
    matrix (the ARHMMs' dense transitions) are summed too."""
    from types import SimpleNamespace

    from contacthmm.engine.messages import Posterior
    from contacthmm.parts import _residual_kernels as kern
    from contacthmm.stream.cache import chunk_batch, chunk_layout

    batch = chunk_batch(chunk, design)
    stats = switching_chunk_statistics(parts, batch, layout=chunk_layout(chunk, parts, batch, design))
    if isinstance(stats, Posterior):
        gamma = np.ascontiguousarray(stats.gamma, dtype=float)
        starts = np.concatenate([[0], np.cumsum(stats.lengths)[:-1]]).astype(np.int64)
        kinds = streamed_kinds(parts)
        # per-slot counts of dense transitions are summed; a softmax's per-transition ones are
        # read by its Newton passes instead
        first, counts = gamma[starts], (stats.counts if kinds["transitions"] == "sums" else None)
        if kinds["emission"] == "student-t":
            gram, weight = student_t_gram(parts[2], batch, gamma)
        else:
            gram, weight = kern.weighted_gram_serial(gamma, np.hstack([batch.regressors, batch.targets])), gamma.sum(0)
    else:
        first, gram, weight = stats.first_gamma, stats.gram, stats.weight
        counts = getattr(stats, "counts", None)
    return SimpleNamespace(log_likelihood=np.asarray(stats.log_likelihood), lengths=np.asarray(stats.lengths),
                           first_gamma=np.asarray(first), counts=None if counts is None else np.asarray(counts),
                           gram=gram, weight=np.asarray(weight))


def chunk_dof_sums(chunk, e_parts, design, emission, nus, tied: bool):
    """One chunk's sums of the Student-t's nu equation at ``nus``: the posteriors recomputed from
    the E-step's parts ``e_parts``, the distances at ``emission``'s new A_k and Sigma_k
    (:func:`~contacthmm.stream.statistics.student_t_dof_sums`)."""
    from contacthmm.stream.cache import chunk_batch

    batch = chunk_batch(chunk, design)
    # the posterior's gamma, or the fused kernel's (kept for an emission that fits nu)
    gamma = switching_chunk_statistics(e_parts, batch).gamma
    return student_t_dof_sums(emission, batch, gamma, nus, tied)


def student_t_dof_step(emission, e_parts, design, chunks, weight: np.ndarray) -> int:
    """The Student-t emission's ECME step for nu over the chunks, in place (``dof_``): the
    in-memory rule (:func:`~contacthmm.parts.emission_student_t.choose_dof`, one nu for all
    modes with ``tied_dof``, else one per mode) on sums added over the chunks in order.  Its
    equation is not linear in the data's sums, so every evaluation is a pass over the chunks
    (the posteriors recomputed per chunk from the E-step's parts ``e_parts``); the modes' own
    searches (``tied_dof=False``) run side by side, one pass serving every mode's next
    evaluation.  ``weight`` is sum_t gamma_t(k) of the E-step.  Returns the passes made."""
    from contacthmm.parts.emission_student_t import choose_dof

    tied, D = emission.tied_dof, emission.n_targets
    passes = [0]

    def evaluate(requests: dict) -> dict:
        # one pass for every search's degrees of freedom; the sums of (nu, mode) do not depend
        # on what else the pass computes, so each search sees what it would alone
        order = sorted(requests)
        nus = [nu for i in order for nu in requests[i]]
        log1p, score = CompensatedSum(), CompensatedSum()
        for a, b in chunks(chunk_dof_sums, e_parts, design, emission, nus, tied):
            log1p.add(a)
            score.add(b)
        passes[0] += 1
        log1p, score = log1p.result(), score.result()
        out, row = {}, 0
        for i in order:
            rows = slice(row, row + len(requests[i]))
            out[i] = (log1p[rows, 0 if tied else i], score[rows, 0 if tied else i])
            row = rows.stop
        return out

    if tied:
        nu = choose_dof(lambda nus: evaluate({0: list(nus)})[0], float(np.sum(weight)), D, emission.dof_[0])
        emission.dof_ = np.full(emission.n_modes, nu)
    else:
        searches = [lambda sums, k=k: choose_dof(sums, float(weight[k]), D, emission.dof_[k])
                    for k in range(emission.n_modes)]
        emission.dof_ = np.array(side_by_side(searches, evaluate))
    return passes[0]


class _Stopped(Exception):
    """Ends a search's thread when the pass it waits for failed."""


def side_by_side(searches, evaluate) -> list:
    """Run searches side by side, each ``search(sums)`` in its own thread, its every
    ``sums(nus)`` a request: a round waits for every live search to ask (or end) and serves all
    of their requests with one ``evaluate({search index: nus})`` call (here: one pass over the
    chunks), so the rounds are those of the longest search, not their sum.  The searches are
    deterministic functions of their answers, so the results do not depend on the threads'
    timing.  An error of ``evaluate`` (a failed chunk, an interrupt) or of a search is raised
    here, once every thread has ended."""
    import threading

    n = len(searches)
    cond = threading.Condition()
    asked, answers, done, results, errors = {}, {}, set(), [None] * n, []
    stop = []

    def run(i):
        def sums(nus):
            with cond:
                asked[i] = list(nus)
                cond.notify_all()
                while i not in answers and not stop:
                    cond.wait()
                if stop:
                    raise _Stopped
                return answers.pop(i)

        try:
            results[i] = searches[i](sums)
        except _Stopped:
            pass
        except BaseException as exc:   # noqa: BLE001 -- raised again by the caller's thread
            errors.append(exc)
        finally:
            with cond:
                done.add(i)
                cond.notify_all()

    threads = [threading.Thread(target=run, args=(i,), name=f"contacthmm-search-{i}", daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    try:
        while True:
            with cond:
                while len(asked) + len(done) < n:
                    cond.wait()
                if errors or not asked:
                    break
                requests = dict(asked)
                asked.clear()
            values = evaluate(requests)
            with cond:
                answers.update(values)
                cond.notify_all()
    finally:
        with cond:
            stop.append(True)
            cond.notify_all()
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
    return results


def streamed_statistics(parts, design, chunks, *, n_chunks: int | None = None, progress: bool = False):
    """The E-step statistics of ``parts`` over the chunks of ``chunks`` (a chunk map, or a
    source), added in the global order (:class:`~contacthmm.stream.statistics.SummedStatistics`),
    with an optional bar over the chunks."""
    from contacthmm.stream.executor import SerialMap

    if not callable(chunks):
        chunks = SerialMap(chunks)
    acc = _Sums()
    bar = _chunk_bar(progress, n_chunks or 0)
    try:
        for stats in chunks(chunk_e_step, parts, design):
            acc.add(stats)
            bar.update(1)
    finally:
        bar.close()
    return acc.result()


def fit_stream(model, source, *, chunk_progress: bool = False, dask=None, numba_threads: int = 1, cache=None):
    """Fit ``model`` (a :class:`~contacthmm.models.switching.SwitchingModel`) by EM over a
    chunked source, holding one chunk at a time.

    Parameters
    ----------
    model : SwitchingModel
        Its hyper-parameters as for ``fit`` (restarts, ``max_iter``, ``tol``, ``random_state``,
        ``warm_start``, ``fixed``, ...); all four models.
    source : ChunkedSource or re-iterable of TrajectorySet chunks
        Read once for the pre-pass (layout, sequence lengths and masses; in one process not even
        that with a kept ``cache`` folder filled by an earlier fit of the same data); without a cache also
        the chunks holding the initialisation's sequences once, and every chunk once per E-step
        (more for the STARHMMs' Newton passes and the Student-t's nu step).
    chunk_progress : bool
        A progress bar (stderr) over the chunks of every E-step.
    dask : str or distributed.Client, optional
        Process the chunks on Dask workers (:func:`contacthmm.stream.executor.chunk_map`):
        ``"local:N"`` a LocalCluster of N processes, ``"tcp://host:port"`` a running scheduler,
        or a client.  The workers read their chunks from the source's paths, for the pre-pass
        too (they send back its per-chunk summaries), and fill their chunk caches; the
        initialisation's sequences come back from their caches (without a cache: from the
        chunks that hold them, at most ``INIT_MAX_STEPS`` steps in all).  The result equals the
        serial fit's.
    numba_threads : int
        numba threads of each LocalCluster worker.
    cache : None, "auto", path or False
        The chunk cache (:mod:`contacthmm.stream.cache`): every chunk's prepared arrays
        written to disk by the pre-pass and memory-mapped by every later pass instead of
        reading the source.  None or ``"auto"``: a temporary folder under
        ``tempfile.gettempdir()`` (on Dask: every worker its own), removed when the fit ends,
        also on an error or an interrupt; a path: a folder kept after the fit, whose entries a
        later fit of the same source and design reuses (a Dask cluster's workers share it when
        it is on a file system they all see, else each fills its own copy at that path);
        False: no cache, every pass reads the source.  The result is the same either way, to
        the bit.  A plain iterable of chunks (no ``descriptors``) is read every pass.

    Returns
    -------
    model
        Fitted, with the attributes ``fit`` sets; equal (to rounding) to ``model.fit`` on the
        same data with the same seed.  ``sample_rate_`` is that of the initialisation's
        sequences (all of them up to ``INIT_MAX_STEPS`` steps; the first chunk's when every
        part is held).

    Raises
    ------
    OutputError
        The cache folder cannot be written, or its disk has less room than the cache may take
        (:func:`contacthmm.stream.cache.bytes_per_step` per step, checked up front when the
        source knows its frames).
    """
    from collections.abc import Sequence

    from contacthmm.data.sample_rate import sample_rate
    from contacthmm.fitting.driver import fit_em, record_fit
    from contacthmm.models.switching import PART_NAMES
    from contacthmm.stream.cache import CacheFill, kept_summary, open_cache, remove_cache
    from contacthmm.stream.executor import chunk_map

    model._check_params()
    if (cache is not False and not hasattr(source, "descriptors") and isinstance(source, Sequence) and source
            and all(isinstance(c, TrajectorySet) for c in source)):
        from contacthmm.stream.chunks import TrajectoryChunks

        source = TrajectoryChunks(source)     # a list of chunks: by index, so that it can be cached
    chunks = store = None
    try:
        if dask is None:
            # the design from the first chunk, then the pre-pass fills the cache from its own read
            first_chunk = next(iter(source))
            first = first_chunk[:1]
            design, start, lanes = _design_start(model, first)
            store = open_cache(cache, source, estimate_bytes=_cache_estimate(cache, source, design, lanes))
            fill = [] if store is None else [CacheFill(store, source, design, lanes)]
            kept = kept_summary(store, source, design, lanes) if fill else None
            if kept is not None:   # a kept folder filled by a pre-pass of this data: not read again
                steps, mass, sizes = kept
                n_chunks = len(sizes)
            else:
                layout, (steps, mass, sizes, _), *_ = prepass(_reading_first_once(source, first_chunk), LayoutCheck(),
                                                              _SequenceTable(), *fill)
                n_chunks = layout.n_chunks
            chunks = chunk_map(source, None, cache=store)
        else:
            # on Dask the pre-pass is read by the workers (each sends back its chunks' summaries),
            # then the workers fill their chunk caches in a pass of their own
            chunks = chunk_map(source, dask, numba_threads=numba_threads)
            layout, (steps, mass, sizes, first) = prepass(source, LayoutCheck(), _SequenceTable(), chunks=chunks)
            n_chunks = layout.n_chunks
            design, start, lanes = _design_start(model, first)
            store = open_cache(cache, source, estimate_bytes=_cache_estimate(cache, source, design, lanes))
            fill = []
            if store is not None:
                chunks.cache = store
                for _ in chunks(fill_chunk, design, lanes):
                    pass
        n_steps = int(np.sum(steps))
        if model.n_modes > n_steps:
            raise ModelError(f"{n_steps} samples cannot initialise {model.n_modes} modes: use fewer modes or "
                             "more data")
        fixed = model._fixed_set()
        # the initialisation's sequences come from the cache: this process's where it filled it,
        # else the Dask workers' own
        problem = StreamedSwitchingEM(model, design, source, start, steps, mass, n_chunks, chunk_progress,
                                      chunks=chunks, chunk_sizes=sizes, cache=store if fill else None,
                                      workers_cache=store is not None and not fill)
        result = fit_em(problem, model, fixed, n_runs=1 if len(start) == len(PART_NAMES) else None)
        parts = result.parts
        log_likelihood = problem.e_step(parts).total_log_likelihood
    finally:
        try:
            remove_cache(store, chunks)
        finally:
            if chunks is not None:
                chunks.close()
    model.design_ = design
    model.initial_, model.transitions_, model.emission_ = parts
    record_fit(model, result)
    model.log_likelihood_ = log_likelihood
    model._fitted_model = model.model
    model._parts_given = False
    model._set_input_names(design)
    # every part held: no sequences were read for the initialisation; the first chunk's rate
    model.sample_rate_ = sample_rate(first) if problem.init_rate is _NOT_READ else problem.init_rate
    return model


def _design_start(model, first: TrajectorySet):
    """The design from the first trajectory, the fit's starting parts and whether the chunks'
    lane layouts are cached too (the ARHMMs' E-step is the dense fused kernel)."""
    from contacthmm.models.design import Design

    design = Design.from_trajectories(first, model.emission_inputs, model.features)
    design, start = model._starting_parts(design, model._fixed_set())
    return design, start, streamed_kinds(model._new_parts(design))["transitions"] == "sums"


def _cache_estimate(cache, source, design, lanes: bool) -> int | None:
    """The bytes a chunk cache may take, when the source knows its frames (None: unknown)."""
    from contacthmm.stream.cache import bytes_per_step

    if cache is False or not hasattr(source, "descriptors"):
        return None
    frames = [d.frames for d in source.descriptors()]
    return sum(frames) * bytes_per_step(design, lanes) if all(f is not None for f in frames) else None


def _reading_first_once(source, first):
    """The chunks of ``source`` in order, its first chunk (read already, for the design) not read again."""
    if not (hasattr(source, "descriptors") and hasattr(source, "read")):
        yield from source
        return
    descriptors = source.descriptors()
    yield first
    for d in descriptors[1:]:
        yield source.read(d)


def fill_chunk(chunk, design, lanes: bool) -> None:
    """A chunk's cache entries (:class:`~contacthmm.stream.cache.CachedChunk`), made where the
    chunk is processed: a Dask worker's own folder."""
    from contacthmm.stream.cache import CachedChunk, chunk_batch

    batch = chunk_batch(chunk, design)
    if lanes and isinstance(chunk, CachedChunk):
        chunk.lanes(batch, design)


def chunk_log_likelihood(chunk, model) -> np.ndarray:
    """log p of every trajectory of one chunk under a fitted model, (S_chunk,)."""
    return model._log_likelihood(chunk)


def log_likelihood_stream(model, source, *, dask=None) -> np.ndarray:
    """``model.log_likelihood`` of every trajectory of a chunked source, in its order, (S,):
    chunk by chunk, here or on Dask workers (``dask`` as for :func:`fit_stream`).  Every
    trajectory's mass is its own (no ``mass=`` override); no sample-rate check is made."""
    from contacthmm.stream.executor import chunk_map

    model._check_fitted()
    chunks = chunk_map(source, dask)
    try:
        return np.concatenate([np.asarray(v, dtype=float) for v in chunks(chunk_log_likelihood, model)])
    finally:
        chunks.close()


def score_stream(model, source, *, dask=None) -> float:
    """``model.score`` over a chunked source: the total log-likelihood (:func:`log_likelihood_stream`)."""
    return float(np.sum(log_likelihood_stream(model, source, dask=dask)))
