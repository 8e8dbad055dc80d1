"""The chunk cache of a streamed fit: every chunk's prepared arrays on disk, memory-mapped by every later pass.

Reading and decoding a chunk (parquet columns into ``Trajectory`` objects, then
``Design.batch``) costs far more than the EM kernels on it.  A streamed fit therefore builds a
chunk's prepared arrays once -- in the pre-pass, which reads every chunk anyway -- writes them
as ``.npy`` files into a cache folder, and every later pass memory-maps them
(``np.load(mmap_mode="c")``: copy-on-write, so the arrays are the writeable float64 arrays the
compiled kernels take, and nothing can change the files) instead of reading the source.

What is cached, per chunk (one entry, a folder of ``.npy`` files):

* ``batch``: the ``Batch`` fields every pass reads -- ``targets`` (T, Dy), ``regressors``
  (T, R), ``features`` (T, F) when the model has transition features, the time step ``dt``
  (T,) of every model step (mapped), and ``lengths``, ``mass``, ``ids``, ``has_times`` (one
  value per sequence, loaded); the initialisation's sequences are assembled from these rows
  (:func:`cached_sequences`), so the source is read once;
* ``lanes``, for the ARHMMs (whose E-step is the dense fused kernel): the chunk's lane layout
  (:class:`~contacthmm.engine.em_stats.LaneLayout`: the lane-major copy ``z`` (R + Dy, rows x
  LANES) mapped, its small index arrays loaded), which an in-memory fit also builds once.

Not cached, recomputed per pass from the cached arrays: what depends on the current
parameters (every E-step statistic, and the Newton passes' per-step weights), and the STARHMMs'
standardised design matrices (one subtraction and division per number).  An entry is named by
the chunk's index and a SHA-256 digest of what its arrays depend on: the source (its class,
paths, map and bounds, and the size and modification time of every file under its paths), the
chunk's descriptor, the design (``Design.to_dict``) and, for a layout, the lane width and
padding rule.  So a changed data set or design is a different name, never a stale entry, and
a kept folder (``cache=PATH``) is reused by a later fit with the same source and design: when
it holds every chunk's entries, that fit reads only its first chunk (for the design) and takes
the pre-pass's findings from the entries (:func:`kept_summary`).  Data
given in Python (``TrajectoryChunks``) have no files to identify them: their entries live in a
per-fit subfolder that is removed when the fit ends, whatever ``cache`` says.

An entry is written into a temporary folder beside it and renamed into place when complete,
so a reader never sees half an entry (two Dask workers writing one entry of a shared folder:
the first rename wins, the other copy is dropped).  Arrays are stored and mapped exactly, so
a fit gives the same numbers with and without the cache, to the bit.

Disk: 8 bytes per number, per model step ``8 * (Dy + R + F + 1)`` for the batch and, for the ARHMMs,
``8 * (Dy + R) * (1 + padding)`` for the layout (padding at most ``LANE_MAX_PADDING``, typically
a few tenths).  :func:`bytes_per_step` gives the bound used by the free-space check.
"""

from __future__ import annotations

import atexit
import errno
import hashlib
import json
import os
import pickle
import secrets
import shutil
import tempfile
from pathlib import Path

import numpy as np

from contacthmm.errors import OutputError
from contacthmm.parts.base import Batch

__all__ = ["CACHE_FORMAT", "CacheFill", "CachedChunk", "ChunkCache", "assemble_rows", "bytes_per_step",
           "cached_sequences", "check_folder", "chunk_batch", "chunk_layout", "chunk_rows", "kept_summary", "open_cache", "remove_cache"]

#: Version of the entries' layout, part of every digest: entries of another version are never read.
CACHE_FORMAT = 1
#: Prefix of the temporary folders the cache makes (``tempfile.gettempdir()``) and of an entry's staging folder.
TEMP_PREFIX = "contacthmm-cache-"
_STAGING = ".staging-"

#: Per process: the local temporary folder of every fit's cache token (a Dask worker's own).
_LOCAL: dict = {}


def _remove_local(token: str) -> None:
    folder = _LOCAL.pop(token, None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def _remove_all_local() -> None:
    for token in list(_LOCAL):
        _remove_local(token)


atexit.register(_remove_all_local)   # a worker process that ends leaves no temporary folder


def _file_stamps(paths) -> list:
    """(path, size, mtime_ns) of every file at or under ``paths``: a data set changed on disk
    gives other digests."""
    out = []
    for p in sorted(set(paths)):
        path = Path(p)
        if path.is_file():
            st = path.stat()
            out.append((os.path.abspath(p), st.st_size, st.st_mtime_ns))
        elif path.is_dir():
            for dirpath, dirnames, filenames in os.walk(path):
                dirnames.sort()
                for name in sorted(filenames):
                    st = os.stat(os.path.join(dirpath, name))
                    out.append((os.path.relpath(os.path.join(dirpath, name), path), st.st_size, st.st_mtime_ns))
    return out


def _source_key(source, descriptors) -> str | None:
    """A digest of what identifies a file source's data; None for data given in Python."""
    paths = [p for d in descriptors for p in d.paths]
    if not paths:
        return None
    state = {k: v for k, v in vars(source).items() if not k.startswith("_")}
    material = (type(source).__module__, type(source).__qualname__, pickle.dumps(state, protocol=4),
                _file_stamps(paths))
    return hashlib.sha256(pickle.dumps(material, protocol=4)).hexdigest()


def bytes_per_step(design, lanes: bool) -> int:
    """The most disk a chunk's entries take per model step: the batch's numbers and, with
    ``lanes``, the layout's at the largest padding the layout accepts."""
    from contacthmm.engine.em_stats import LANE_MAX_PADDING

    numbers = design.n_targets + design.n_regressors + design.n_features + 1     # + dt
    if lanes:
        numbers += (design.n_targets + design.n_regressors) * (1.0 + LANE_MAX_PADDING)
    return int(np.ceil(8 * numbers))


class ChunkCache:
    """Where a fit's chunk entries live (picklable: it travels to Dask workers).

    Parameters
    ----------
    path : path or None
        A folder the entries are kept in (shared by every process); None: each process its own
        temporary folder under ``tempfile.gettempdir()``, removed by :meth:`release`.
    source_key : str
        The digest of the source (:func:`open_cache`).
    token : str
        This fit's name for its temporary folders.
    """

    def __init__(self, path, source_key: str, token: str):
        self.path = None if path is None else str(path)
        self.source_key, self.token = source_key, token

    def folder(self) -> Path:
        if self.path is not None:
            return Path(self.path)
        if self.token not in _LOCAL:
            _LOCAL[self.token] = tempfile.mkdtemp(prefix=TEMP_PREFIX)
        return Path(_LOCAL[self.token])

    def release(self) -> None:
        """Remove this process's temporary folder of the fit (a kept ``path`` stays)."""
        _remove_local(self.token)

    def name(self, descriptor, what: str, depends) -> str:
        material = json.dumps([CACHE_FORMAT, self.source_key, repr(descriptor), what, depends], sort_keys=True,
                              default=repr)
        return f"chunk-{descriptor.index:06d}-{what}-{hashlib.sha256(material.encode()).hexdigest()[:24]}"

    def load(self, name: str, mapped: tuple) -> dict | None:
        """The arrays of entry ``name`` (those in ``mapped`` memory-mapped), or None when absent
        or unreadable (then it is built again)."""
        entry = self.folder() / name
        if not entry.is_dir():
            return None
        out = {}
        try:
            for f in entry.iterdir():
                if f.suffix == ".npy":
                    key = f.stem
                    a = np.load(f, mmap_mode="c" if key in mapped else None, allow_pickle=False)
                    out[key] = np.asarray(a)      # a plain array over the map (unmapped with its last view)
        except (OSError, ValueError):
            return None
        return out

    def store(self, name: str, arrays: dict) -> None:
        """Write an entry all at once: staged beside it, renamed into place when complete."""
        folder = self.folder()
        try:
            folder.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=_STAGING, dir=folder))
        except OSError as exc:
            raise OutputError(folder, f"{exc.strerror or exc} (the chunk cache's folder); give another folder "
                              "(cache=PATH, --cache-dir) or no cache (cache=False, --no-cache)") from None
        try:
            for key, a in arrays.items():
                if a is not None:
                    np.save(staging / f"{key}.npy", np.asarray(a), allow_pickle=False)
            try:
                os.rename(staging, folder / name)
            except OSError:
                if not (folder / name).is_dir():   # else another process wrote the entry first
                    raise
        except OSError as exc:
            full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
            why = "the disk is full" if full else (exc.strerror or str(exc))
            raise OutputError(folder, f"{why} (the chunk cache's folder); give a folder with more room "
                              "(cache=PATH, --cache-dir) or no cache (cache=False, --no-cache)") from None
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def chunk(self, source, descriptor) -> "CachedChunk":
        return CachedChunk(source, descriptor, self)


class CachedChunk:
    """One chunk of a source seen through the cache: its batch and lane layout mapped from the
    cache when there, else built from the source (read once, here) and stored.

    The per-chunk functions of a streamed fit take it where they took a ``TrajectorySet``
    (:func:`chunk_batch`, :func:`chunk_layout`).  It holds no array itself: every array it
    hands out is dropped with the batch that holds it, so a pass maps one chunk at a time.
    """

    def __init__(self, source, descriptor, cache: ChunkCache, trajectories=None):
        self.source, self.descriptor, self.cache = source, descriptor, cache
        self._trajectories = trajectories

    def trajectories(self):
        if self._trajectories is not None:
            return self._trajectories
        return self.source.read(self.descriptor)

    def entry(self, design) -> dict:
        """The chunk's batch entry: the batch's fields, and the time steps t_i+1 - t_i of every
        model step (``dt``, NaN for a trajectory without times; ``has_times`` per sequence)."""
        name = self.cache.name(self.descriptor, "batch", design.to_dict())
        got = self.cache.load(name, ("targets", "regressors", "features", "dt"))
        if got is not None:
            return got
        trajectories = self.trajectories()
        batch = design.batch(trajectories)
        has_times = np.array([t.times is not None for t in trajectories], dtype=bool)
        dt = np.full(int(np.sum(batch.lengths)), np.nan)
        if has_times.any():
            rows = np.repeat(has_times, batch.lengths)
            dt[rows] = np.concatenate([np.diff(t.times) for t in trajectories if t.times is not None])
        fields = {"lengths": batch.lengths, "mass": batch.mass, "ids": np.array(batch.ids, dtype=str),
                  "targets": batch.targets, "regressors": batch.regressors, "features": batch.features,
                  "dt": dt, "has_times": has_times}
        self.cache.store(name, fields)
        return fields

    def batch(self, design) -> Batch:
        got = self.entry(design)
        return Batch(lengths=got["lengths"], targets=got["targets"], regressors=got["regressors"],
                     features=got.get("features"), mass=got["mass"], ids=got["ids"].tolist())

    def layout(self, parts, batch, design):
        """The lane layout of the chunk for ``parts`` (as :func:`contacthmm.engine.dispatch.lane_layout`:
        None where the parts cannot use the lane kernel)."""
        from contacthmm.engine import dispatch

        if not dispatch.uses_lanes(parts, batch):
            return None
        return self.lanes(batch, design)

    def lanes(self, batch, design):
        """The lane layout of the chunk's targets and regressors, mapped or built and stored."""
        from contacthmm.engine import em_stats, kernels_lanes

        name = self.cache.name(self.descriptor, "lanes",
                               [design.to_dict(), kernels_lanes.LANES, em_stats.LANE_MAX_PADDING])
        got = self.cache.load(name, ("z",))
        if got is None:
            # what dispatch.lane_layout builds from the residual emission's (y, X)
            layout = em_stats.LaneLayout.build(np.ascontiguousarray(batch.targets, dtype=float),
                                               np.ascontiguousarray(batch.regressors, dtype=float), batch.lengths)
            fields = {"lengths": layout.lengths}
            if layout.uses_lanes:
                fields.update(lane_sequence=layout.lane_sequence, block_offsets=layout.block_offsets, z=layout.z,
                              lane_length=layout.lane_length, n_regressors=np.array(layout.n_regressors))
            self.cache.store(name, fields)
            return layout
        if "z" not in got:
            return em_stats.LaneLayout(got["lengths"])
        return em_stats.LaneLayout(got["lengths"], got["lane_sequence"], got["block_offsets"], got["z"],
                                   got["lane_length"], int(got["n_regressors"]))


def kept_summary(cache: ChunkCache, source, design, lanes: bool):
    """What the pre-pass finds -- the model steps and mass of every sequence and the sequences
    of every chunk -- from a kept folder that holds every chunk's entries, or None.

    The entries of a chunk are written only after the pre-pass checked it (its layout, its ids
    against the chunks before), and their names carry the source's file stamps and the design:
    a folder holding all of them was filled by a pre-pass of this very data that passed, so
    the later fit need not read the source again.
    """
    from contacthmm.engine import em_stats, kernels_lanes

    if cache.path is None:
        return None
    folder = cache.folder()
    steps, mass, sizes = [], [], []
    for d in source.descriptors():
        batch = folder / cache.name(d, "batch", design.to_dict())
        if lanes and not (folder / cache.name(d, "lanes", [design.to_dict(), kernels_lanes.LANES,
                                                          em_stats.LANE_MAX_PADDING])).is_dir():
            return None
        try:
            lengths = np.load(batch / "lengths.npy", allow_pickle=False)
            masses = np.load(batch / "mass.npy", allow_pickle=False)
        except (OSError, ValueError):
            return None
        steps.append(lengths)
        mass.append(masses)
        sizes.append(len(lengths))
    return np.concatenate(steps).astype(np.int64), np.concatenate(mass).astype(float), np.array(sizes)


class CacheFill:
    """Pre-pass accumulator (:func:`contacthmm.stream.prepass.prepass`): every chunk's entries
    built from the chunk the pre-pass read (no second read), or found in a kept folder.

    Parameters
    ----------
    cache : ChunkCache
    source : ChunkedSource
    design : Design
    lanes : bool
        Also the lane layout (the ARHMMs: their E-step is the dense fused kernel).
    """

    def __init__(self, cache: ChunkCache, source, design, lanes: bool):
        self.cache, self.source, self.design, self.lanes = cache, source, design, lanes
        self.descriptors = source.descriptors()

    def add(self, chunk, index: int) -> None:
        cached = CachedChunk(self.source, self.descriptors[index], self.cache, trajectories=chunk)
        batch = cached.batch(self.design)
        if self.lanes:
            cached.lanes(batch, self.design)

    def result(self):
        return None


_ROW_FIELDS = ("targets", "regressors", "features", "dt")
_SEQUENCE_FIELDS = ("lengths", "mass", "ids", "has_times")


def _picked(index: int, chosen, chunk_sizes):
    """The chosen sequences of chunk ``index``, as positions in the chunk (None: none chosen there)."""
    sizes = np.asarray(chunk_sizes, dtype=np.int64)
    start, stop = int(np.sum(sizes[:index])), int(np.sum(sizes[:index + 1]))
    if chosen is None:
        return np.arange(stop - start)
    lo, hi = np.searchsorted(chosen, [start, stop])
    return None if lo == hi else np.asarray(chosen[lo:hi], dtype=np.int64) - start


def _rows(got: dict, pick: np.ndarray) -> dict:
    """The rows of the sequences ``pick`` of a chunk's entry, copied (the entry's map is dropped)."""
    lengths = np.asarray(got["lengths"], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)])[pick]
    n = lengths[pick]
    rows = np.repeat(starts - np.concatenate([[0], np.cumsum(n)[:-1]]), n) + np.arange(int(n.sum()))
    out = {key: got[key][rows] for key in _ROW_FIELDS if got.get(key) is not None}
    out.update({key: np.asarray(got[key])[pick] for key in _SEQUENCE_FIELDS})
    return out


def chunk_rows(chunk, design, chosen, chunk_sizes):
    """A chunk's part of the initialisation's sequences (:func:`assemble_rows`), where the chunk
    is processed (a Dask worker's cache): its chosen sequences' rows, or None."""
    pick = _picked(chunk.descriptor.index, chosen, chunk_sizes)
    return None if pick is None else _rows(chunk.entry(design), pick)


def assemble_rows(parts) -> tuple:
    """The batch and the sample rate of the sequences whose rows are ``parts`` (in order)."""
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    batch = Batch(lengths=cat["lengths"], targets=cat["targets"], regressors=cat["regressors"],
                  features=cat.get("features"), mass=cat["mass"], ids=cat["ids"].tolist())
    has = cat["has_times"]
    rate = float(1.0 / np.median(cat["dt"][np.repeat(has, cat["lengths"])])) if has.any() else None
    return batch, rate


def cached_sequences(cache: ChunkCache, source, design, chosen, chunk_sizes) -> tuple:
    """The batch of the sequences ``chosen`` (global indices, sorted; None: all) assembled from
    their chunks' cached rows, and their sample rate (as
    :func:`contacthmm.data.sample_rate.sample_rate` of those trajectories), without reading the
    source.  Every array of a batch is computed row by row from its own trajectory, so this is
    ``design.batch`` of the chosen trajectories.

    Parameters
    ----------
    cache : ChunkCache
    source : ChunkedSource
    design : Design
    chosen : int array or None
    chunk_sizes : int array (n_chunks,)
        The sequences of every chunk (the pre-pass).
    """
    parts = []
    for d in source.descriptors():
        pick = _picked(d.index, chosen, chunk_sizes)
        if pick is not None:
            parts.append(_rows(CachedChunk(source, d, cache).entry(design), pick))
    return assemble_rows(parts)


def chunk_batch(chunk, design) -> Batch:
    """The batch of a chunk: a ``TrajectorySet`` prepared by the design, a :class:`CachedChunk`
    mapped from (or written to) the cache."""
    if isinstance(chunk, CachedChunk):
        return chunk.batch(design)
    return design.batch(chunk)


def chunk_layout(chunk, parts, batch, design):
    """The lane layout of a chunk's batch for ``parts`` (None where the dense fused kernel does
    not serve them), from the cache for a :class:`CachedChunk`."""
    if isinstance(chunk, CachedChunk):
        return chunk.layout(parts, batch, design)
    from contacthmm.engine import dispatch

    return dispatch.lane_layout(parts, batch)


def open_cache(cache, source, *, estimate_bytes: int | None = None):
    """The cache of a fit over ``source``, or None.

    Parameters
    ----------
    cache : None, "auto", False, or a path
        None / ``"auto"``: per-process temporary folders, removed when the fit ends; a path: a
        folder kept after the fit, reused by a later fit of the same source and design; False:
        no cache (every pass reads the source).
    source : ChunkedSource or re-iterable of chunks
        Only a source with ``descriptors()`` is cached (a plain iterable is read every pass).
    estimate_bytes : int, optional
        The disk the entries may take: refused up front when the folder's disk has less free.

    Returns
    -------
    ChunkCache or None
        Removed (its temporary folders, or the per-fit subfolder of data given in Python) by
        :func:`remove_cache` when the fit ends.

    Raises
    ------
    OutputError
        The folder cannot be created or written, or its disk has less free space than
        ``estimate_bytes``.
    """
    if cache is False or not hasattr(source, "descriptors"):
        return None
    if cache is not None and not isinstance(cache, (str, os.PathLike)):
        raise OutputError(repr(cache), "cache must be None, 'auto', False or a folder")
    token = secrets.token_hex(8)
    key = _source_key(source, source.descriptors())
    path = None if cache is None or (isinstance(cache, str) and cache == "auto") else Path(cache)
    if path is not None:
        inside = [p for p in sorted({p for d in source.descriptors() for p in d.paths})
                  if Path(p).is_dir() and Path(p).resolve() in [path.resolve(), *path.resolve().parents]]
        if inside:   # its entries would change the data's own stamps (and write into an input)
            raise OutputError(path, f"the folder is inside the data {inside[0]}; give a cache folder elsewhere")
        if key is None:    # data in Python: nothing identifies them to a later fit
            path = path / f".fit-{token}"
        check_folder(path, estimate_bytes)
    else:
        check_folder(Path(tempfile.gettempdir()), estimate_bytes, make=False)
    return ChunkCache(path, key or token, token)


def check_folder(path, estimate_bytes: int | None = None, make: bool = True) -> None:
    """Refuse a cache folder that cannot be created or written, or whose disk has less free
    space than ``estimate_bytes`` (one :class:`~contacthmm.errors.OutputError`)."""
    path = Path(path)
    how = "give another folder (cache=PATH, --cache-dir) or no cache (cache=False, --no-cache)"
    try:
        if make:
            path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=_STAGING):
            pass
    except OSError as exc:
        raise OutputError(path, f"{exc.strerror or exc} (the chunk cache's folder); {how}") from None
    if estimate_bytes:
        free = shutil.disk_usage(path).free
        if estimate_bytes > free:
            raise OutputError(path, f"the chunk cache may take {estimate_bytes / 2**30:.1f} GiB, more than the "
                              f"{free / 2**30:.1f} GiB free there; {how}")


def remove_cache(cache: ChunkCache | None, chunks=None) -> None:
    """At the end of a fit: remove this process's temporary folder and, on Dask, every
    worker's; a per-fit subfolder of a kept path too."""
    if cache is None:
        return
    cache.release()
    client = getattr(chunks, "client", None)
    if client is not None and cache.path is None:
        try:
            client.run(_remove_local, cache.token)
        except Exception:   # a cluster already gone: its workers' atexit removes their folders
            pass
    if cache.path is not None and Path(cache.path).name.startswith(".fit-"):
        shutil.rmtree(cache.path, ignore_errors=True)
