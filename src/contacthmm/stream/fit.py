"""Streamed EM: a ``SwitchingModel`` fitted over a chunked source, on the package's one EM driver.

The driver (:mod:`contacthmm.fitting.driver`) runs restarts, convergence and warnings exactly
as in memory; this module supplies it a streamed configuration (an ``EMProblem``):

* ``initialize``: the in-memory rule on the data set's sequence lengths
  (:func:`~contacthmm.fitting.initialization.init_sequences`): every sequence when the data
  set has at most :data:`~contacthmm.fitting.initialization.INIT_MAX_STEPS` steps, else a
  seeded subsample of whole sequences; those sequences are read from the source into one
  batch and initialised as in memory, so both fits start from the same parameters;
* ``e_step``: one pass over the chunks, every chunk's statistics from the kernel an in-memory
  fit runs (:func:`contacthmm.stream.statistics.switching_chunk_statistics`), per-sequence
  values kept in the global order and sums added with compensation
  (:class:`~contacthmm.stream.statistics.SummedStatistics`);
* the M-steps: the parts' own, from the summed statistics; what they read of the batch besides
  (the mass of every sequence) is kept from the pre-pass, one number per sequence.  The
  STARHMMs' transition M-steps run their Newton passes over the chunks
  (:mod:`contacthmm.stream.newton`: the per-step weights recomputed per chunk and pass);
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
from contacthmm.stream.prepass import LayoutCheck, prepass
from contacthmm.stream.statistics import _Sums, switching_chunk_statistics

__all__ = ["StreamedSwitchingEM", "fit_stream", "log_likelihood_stream", "score_stream"]

#: ``init_rate`` before the initialisation read any sequence (every part held).
_NOT_READ = object()


class _SequenceTable:
    """Pre-pass accumulator: model steps and mass of every sequence, in the global order, and
    the number of sequences of every chunk."""

    def __init__(self):
        self.steps, self.mass = [], []

    def add(self, chunk: TrajectorySet, index: int) -> None:
        self.steps.append(np.array([t.n_steps for t in chunk], dtype=np.int64))
        self.mass.append(np.asarray(chunk.masses, dtype=float))

    def result(self):
        return np.concatenate(self.steps), np.concatenate(self.mass), np.array([len(a) for a in self.steps])


def _chunk_bar(enabled: bool, n_chunks: int):
    from contacthmm.io.progress import progress_bar

    return progress_bar(enabled, n_chunks, "E-step", "chunk")


def streamed_kinds(parts) -> dict:
    """How each part of a switching model streams (its M-step from summed statistics, or the
    streamed Newton passes); a part of another class is refused.

    Raises
    ------
    ModelError
        A part whose M-step reads per-step statistics this module does not stream (e.g. a
        Student-t emission, a part of one's own).
    """
    from contacthmm.parts.emission_residual import ResidualGaussianEmission
    from contacthmm.parts.initial import CategoricalInitial, MassDependentInitial
    from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions
    from contacthmm.parts.transitions_softmax import SoftmaxInitial, SoftmaxTransitions
    from contacthmm.parts.transitions_stationary import MassDependentTransitions, StationaryTransitions

    known = {"initial": {CategoricalInitial: "sums", MassDependentInitial: "sums", EntryExitInitial: "tied",
                         SoftmaxInitial: "softmax"},
             "transitions": {StationaryTransitions: "sums", MassDependentTransitions: "sums",
                             EntryExitTransitions: "entry-exit", SoftmaxTransitions: "softmax"},
             "emission": {ResidualGaussianEmission: "sums"}}
    out = {}
    for role, part in zip(("initial", "transitions", "emission"), parts):
        kind = known[role].get(type(part))   # the class itself: a subclass may read other statistics
        if kind is None:
            raise ModelError(f"a streamed fit does not support the {role} part {type(part).__name__}: it streams the "
                             "four models' parts with the Gaussian residual emission; fit this model in memory")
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
        # the parts' classes decide the M-steps (built empty: nothing is read)
        self.kinds = streamed_kinds(model._new_parts(design))
        self.init_trajectories = None
        self._e_parts = self._info = None

    def init_batch(self, rng: np.random.Generator):
        from contacthmm.fitting.initialization import init_sequences

        # the in-memory rule on the same lengths: the same sequences, from the chunk cache's
        # rows when this process has them, else read from the source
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

        self.init_trajectories = read_sequences(self.source, chosen, self.chunk_sizes)
        self.init_rate = sample_rate(self.init_trajectories)
        return self.design.batch(self.init_trajectories)

    def prepare(self, starts) -> None:
        """Nothing: every E-step reads the chunks and lays them out anew."""

    def e_step(self, parts):
        if self.kinds["transitions"] in ("entry-exit", "softmax"):
            # the transition M-step's Newton passes recompute the weights from these parameters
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


def chunk_e_step(chunk, parts, design):
    """One chunk's E-step statistics, reduced to what is summed or kept per sequence (no per-step
    array, so that a worker sends back only these): log p(x_s), p(rho_1 | data) and the length of
    every sequence; the expected transition counts per matrix (the ARHMMs); the posterior-weighted
    Gram matrices sum_t gamma_t(k) z_t z_t^T of z_t = [x_t, y_t] and weights sum_t gamma_t(k).
    A posterior (STARHMM-STD) gets its Gram matrices computed on the chunk, as the in-memory
    emission M-step computes them from the whole posterior."""
    from types import SimpleNamespace

    from contacthmm.engine.messages import Posterior
    from contacthmm.parts import _residual_kernels as kern
    from contacthmm.stream.cache import chunk_batch, chunk_layout

    batch = chunk_batch(chunk, design)
    stats = switching_chunk_statistics(parts, batch, layout=chunk_layout(chunk, parts, batch, design))
    if isinstance(stats, Posterior):
        gamma = np.ascontiguousarray(stats.gamma, dtype=float)
        starts = np.concatenate([[0], np.cumsum(stats.lengths)[:-1]]).astype(np.int64)
        first, counts = gamma[starts], None
        gram, weight = kern.weighted_gram_serial(gamma, np.hstack([batch.regressors, batch.targets])), gamma.sum(0)
    else:
        first, gram, weight = stats.first_gamma, stats.gram, stats.weight
        counts = getattr(stats, "counts", None)
    return SimpleNamespace(log_likelihood=np.asarray(stats.log_likelihood), lengths=np.asarray(stats.lengths),
                           first_gamma=np.asarray(first), counts=None if counts is None else np.asarray(counts),
                           gram=gram, weight=np.asarray(weight))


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
        Read once for the pre-pass (layout, sequence lengths and masses; not even that with a
        kept ``cache`` folder filled by an earlier fit of the same data); without a cache also
        once for the initialisation's sequences (only the chunks holding them) and once per
        E-step and Newton pass.
    chunk_progress : bool
        A progress bar (stderr) over the chunks of every E-step.
    dask : str or distributed.Client, optional
        Process the chunks on Dask workers (:func:`contacthmm.stream.executor.chunk_map`):
        ``"local:N"`` a LocalCluster of N processes, ``"tcp://host:port"`` a running scheduler,
        or a client.  The workers read their chunks from the source's paths; the pre-pass is
        read here, and the initialisation's sequences too without a cache (with one they come
        back from the workers' caches).  The result equals the serial fit's.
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
    from contacthmm.models.design import Design
    from contacthmm.models.switching import PART_NAMES
    from contacthmm.stream.cache import CacheFill, bytes_per_step, kept_summary, open_cache, remove_cache
    from contacthmm.stream.executor import chunk_map

    model._check_params()
    if (cache is not False and not hasattr(source, "descriptors") and isinstance(source, Sequence) and source
            and all(isinstance(c, TrajectorySet) for c in source)):
        from contacthmm.stream.chunks import TrajectoryChunks

        source = TrajectoryChunks(source)     # a list of chunks: by index, so that it can be cached
    first = next(iter(source))
    design = Design.from_trajectories(first[:1], model.emission_inputs, model.features)
    fixed = model._fixed_set()
    design, start = model._starting_parts(design, fixed)
    # the ARHMMs' E-step is the dense fused kernel: their chunks' lane layouts are cached too
    lanes = streamed_kinds(model._new_parts(design))["transitions"] == "sums"
    estimate = None
    if cache is not False and hasattr(source, "descriptors"):
        frames = [d.frames for d in source.descriptors()]
        if all(f is not None for f in frames):
            estimate = sum(frames) * bytes_per_step(design, lanes)
    store = open_cache(cache, source, estimate_bytes=estimate)
    chunks = None
    try:
        # the cache is filled from the pre-pass's own read; on Dask with temporary folders the
        # workers fill theirs (their first pass, below)
        fill = [] if store is None or (dask is not None and store.path is None) else [
            CacheFill(store, source, design, lanes)]
        kept = kept_summary(store, source, design, lanes) if fill else None
        if kept is not None:   # a kept folder filled by a pre-pass of this data: not read again
            steps, mass, sizes = kept
            n_chunks = len(sizes)
        else:
            layout, (steps, mass, sizes), *_ = prepass(_reading_first_once(source, first), LayoutCheck(),
                                                       _SequenceTable(), *fill)
            n_chunks = layout.n_chunks
        n_steps = int(np.sum(steps))
        if model.n_modes > n_steps:
            raise ModelError(f"{n_steps} samples cannot initialise {model.n_modes} modes: use fewer modes or "
                             "more data")
        chunks = chunk_map(source, dask, numba_threads=numba_threads, cache=store)
        if store is not None and not fill:
            for _ in chunks(fill_chunk, design, lanes):
                pass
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
