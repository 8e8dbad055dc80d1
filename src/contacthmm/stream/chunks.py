"""Chunked sources: a data set read chunk by chunk, every chunk a ``TrajectorySet`` of whole episodes.

A source is re-iterable (every ``for chunk in source`` reads the data set again, in the same
order) and never holds more than one chunk.  Its episodes are in one global order, the
source's own (LeRobot: episode index; robomimic: demo number; bags and trajectory files: the
order given, a folder's files sorted by name), whatever the chunk size; the chunk size only
decides where that sequence is cut, and it is cut between episodes only:

* ``chunk_frames`` bounds the frames (samples) of a chunk: consecutive episodes are gathered
  until the next one would exceed it; an episode longer than the bound is its own chunk,
  whole, never cut;
* ``max_episode_frames`` (optional) refuses a longer episode with one line naming it, for
  when a chunk must fit a memory budget.

``descriptors()`` lists the chunks as small picklable :class:`ChunkDescriptor` values (the
paths and which episodes, row groups or files), and ``read(descriptor)`` opens one chunk: so
a worker process, given the source and a descriptor, reads its chunk itself from a path it
shares with the others.  The readers are those of ``contacthmm import`` (the same map, the
same checks, the same trajectories).
"""

from __future__ import annotations

import glob
import os
import pickle
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from contacthmm.data.guard import guarded
from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError
from contacthmm.limits import check_count

__all__ = [
    "DEFAULT_CHUNK_FRAMES",
    "FORMATS",
    "ChunkDescriptor",
    "ChunkedSource",
    "LeRobotSource",
    "RobomimicSource",
    "RosbagSource",
    "TrajectoryChunks",
    "TrajectoryFiles",
    "group_episodes",
    "open_source",
]

#: The frames (samples) of a chunk when no bound is given: ~100 MB of float64 numbers for a few
#: columns, small next to a workstation's memory and large enough that a chunk's overhead is noise.
DEFAULT_CHUNK_FRAMES = 1_000_000
#: The largest chunk bound accepted (a count beyond any data set).
MAX_CHUNK_FRAMES = 10**12
#: The formats :func:`open_source` reads.
FORMATS = ("csv", "npz", "lerobot", "robomimic", "rosbag")


@dataclass(frozen=True)
class ChunkDescriptor:
    """Which part of a source one chunk is (small and picklable).

    Attributes
    ----------
    index : int
        The chunk's place in the source's order (0, 1, ...).
    paths : tuple of str
        What the chunk reads: the dataset folder, the file, the bag(s).
    episodes : tuple or range
        Which episodes: LeRobot episode indices (a ``range`` when consecutive), robomimic demo
        names, bag episode names, or for an in-memory set the (start, stop) range of its
        trajectories; empty when the chunk is all of ``paths``.
    row_groups : tuple of (str, tuple of int)
        LeRobot: for a data file (its path inside the dataset), the parquet row groups that
        hold the chunk's frames; a file not listed is read whole.
    frames : int or None
        The chunk's frames when known before reading (LeRobot: exact; robomimic: actions + 1
        per demo, an upper bound), else None.
    """

    index: int
    paths: tuple = ()
    episodes: tuple = ()
    row_groups: tuple = ()
    frames: int | None = None


@runtime_checkable
class ChunkedSource(Protocol):
    """A data set as chunks of whole episodes (see the module docstring)."""

    chunk_frames: int | None
    max_episode_frames: int | None

    def descriptors(self) -> list[ChunkDescriptor]:
        """Every chunk, in the source's order."""

    def read(self, descriptor: ChunkDescriptor) -> TrajectorySet:
        """One chunk's trajectories (in the source's order)."""

    def __iter__(self) -> Iterator[TrajectorySet]:
        """Read every chunk, in order (a new pass each time)."""


def _bound(value, name: str) -> int | None:
    if value is None:
        return None
    return check_count(value, name, MAX_CHUNK_FRAMES, low=2, error=DataError)


def group_episodes(frames: Sequence[int], chunk_frames: int) -> list[tuple[int, int]]:
    """Cut a sequence of episodes of ``frames`` samples each into chunks of at most
    ``chunk_frames`` samples, between episodes only: ``[(start, stop), ...]`` ranges of episode
    positions. An episode longer than the bound is a chunk of its own."""
    out, start, total = [], 0, 0
    for i, f in enumerate(frames):
        if i > start and total + f > chunk_frames:
            out.append((start, i))
            start, total = i, 0
        total += int(f)
    if len(frames) > start:
        out.append((start, len(frames)))
    return out


class _Source(ABC):
    """What every source shares: the bounds, the cached descriptors, iteration, the episode check."""

    kind = "source"

    def __init__(self, chunk_frames, max_episode_frames):
        self.chunk_frames = _bound(chunk_frames, "chunk_frames")
        self.max_episode_frames = _bound(max_episode_frames, "max_episode_frames")
        self._descriptors = None

    def __getstate__(self):
        # what a worker needs is the paths, the map and the bounds: caches are rebuilt there
        state = dict(self.__dict__)
        state["_descriptors"] = None
        return state

    def descriptors(self) -> list[ChunkDescriptor]:
        if self._descriptors is None:
            self._descriptors = self._plan()
            if not self._descriptors:
                raise DataError(f"{self._name()}: the source has no episodes")
        return list(self._descriptors)

    def __iter__(self) -> Iterator[TrajectorySet]:
        for d in self.descriptors():
            yield self.read(d)

    def __len__(self) -> int:
        return len(self.descriptors())

    def read(self, descriptor: ChunkDescriptor) -> TrajectorySet:
        if not isinstance(descriptor, ChunkDescriptor):
            raise DataError(f"read() takes a ChunkDescriptor from descriptors(), got {type(descriptor).__name__}")
        data = self._read(descriptor)
        if not isinstance(data, TrajectorySet):
            data = TrajectorySet(data)
        self._check_lengths([(t.id, len(t)) for t in data], ", ".join(descriptor.paths))
        return data

    def _check_lengths(self, episodes, where: str = "") -> None:
        """One line for the first episode longer than ``max_episode_frames``."""
        if self.max_episode_frames is None:
            return
        for name, frames in episodes:
            if frames > self.max_episode_frames:
                raise DataError(f"{where or self._name()}: episode {name!r} has {frames:,} frames, more than "
                                f"max_episode_frames = {self.max_episode_frames:,}; an episode is never cut: raise "
                                "the bound or drop the episode from the source")

    def _chunks_of(self, frames: Sequence[int]) -> list[tuple[int, int]]:
        return group_episodes(frames, self.chunk_frames or DEFAULT_CHUNK_FRAMES)

    def _name(self) -> str:
        return self.kind

    @abstractmethod
    def _plan(self) -> list[ChunkDescriptor]:
        """The chunks, in order (called once; ``descriptors`` keeps them)."""

    @abstractmethod
    def _read(self, descriptor: ChunkDescriptor) -> TrajectorySet:
        """One chunk's trajectories."""


# -- LeRobot ---------------------------------------------------------------------------------
#: Plans (a dataset's parsed metadata) kept per process, so that a worker reading many chunks
#: of one dataset parses its metadata once (key: folder, map, episode selection, and the size
#: and time of every metadata file).
_PLAN_CACHE: dict = {}
_PLAN_CACHE_SIZE = 4


class LeRobotSource(_Source):
    """A LeRobotDataset folder (v2.1 or v3.0 layout) with an import map, read chunk by chunk.

    Parameters
    ----------
    root : str or path-like
        The dataset's root folder (holding ``meta/`` and ``data/``).
    mapping : str, path-like, dict or ImportMap
        The import map of ``contacthmm import lerobot``.
    chunk_frames : int, optional
        The bound of a chunk's frames (default :data:`DEFAULT_CHUNK_FRAMES`).
    max_episode_frames : int, optional
        Refuse an episode with more frames.
    episodes : sequence of int, optional
        Episode indices to read (default: all, or the map's ``[source] episodes``).

    Each chunk reads only the parquet row groups of a v3.0 data file that hold its episodes
    (from the row groups' ``episode_index`` statistics, which pyarrow writes; a file without
    them is read whole), and of a v2.1 dataset only its episodes' files.
    """

    kind = "lerobot"

    def __init__(self, root, mapping, *, chunk_frames=None, max_episode_frames=None, episodes=None):
        from contacthmm.io.mapping import load_map

        super().__init__(chunk_frames, max_episode_frames)
        self.root = str(root)
        self.map = load_map(mapping)
        self.episodes = None if episodes is None else tuple(int(e) for e in episodes)

    def _name(self) -> str:
        return self.root

    def plan(self):
        """The dataset's metadata pass (:func:`contacthmm.io.lerobot.lerobot_plan`), once per process."""
        from contacthmm.io.lerobot import lerobot_plan

        key = (os.path.abspath(self.root), pickle.dumps(self.map), self.episodes, _meta_stamp(Path(self.root)))
        if key not in _PLAN_CACHE:
            while len(_PLAN_CACHE) >= _PLAN_CACHE_SIZE:
                _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
            _PLAN_CACHE[key] = lerobot_plan(self.root, self.map, episodes=self.episodes)
        return _PLAN_CACHE[key]

    def _plan(self) -> list[ChunkDescriptor]:
        plan = self.plan()
        index, lengths = plan.episode_index, plan.lengths
        if self.max_episode_frames is not None and lengths.size and lengths.max() > self.max_episode_frames:
            e = int(np.argmax(lengths > self.max_episode_frames))
            self._check_lengths([(f"episode_{int(index[e]):06d}", int(lengths[e]))])
        groups = _row_groups(plan) if plan.v3 else {}
        out = []
        for i, (a, b) in enumerate(self._chunks_of(lengths.tolist())):
            eps = _compact(index[a:b])
            by_file: dict = {}
            for e in eps:
                rel = plan.file_of(e)
                if rel in groups:
                    by_file.setdefault(rel, set()).update(groups[rel].get(e, ()))
            out.append(ChunkDescriptor(
                index=i, paths=(self.root,), episodes=eps,
                row_groups=tuple((rel, tuple(sorted(g))) for rel, g in sorted(by_file.items())),
                frames=int(lengths[a:b].sum())))
        return out

    def _read(self, d: ChunkDescriptor) -> TrajectorySet:
        from contacthmm.io.lerobot import read_lerobot_episodes

        return read_lerobot_episodes(self.plan(), d.episodes, dict(d.row_groups))


def _meta_stamp(root: Path) -> tuple:
    """The size and modification time of every metadata file: a dataset changed on disk is planned anew."""
    meta = root / "meta"
    if not meta.is_dir():
        return ()
    return tuple(sorted((p.relative_to(meta).as_posix(), st.st_size, st.st_mtime_ns)
                        for p in meta.rglob("*") if p.is_file() for st in [p.stat()]))


def _compact(index: np.ndarray):
    """Episode indices as a ``range`` when consecutive (a few bytes for any number), else a tuple."""
    if index.size and int(index[-1]) - int(index[0]) == index.size - 1:
        return range(int(index[0]), int(index[-1]) + 1)
    return tuple(int(e) for e in index)


def _row_groups(plan) -> dict:
    """For every v3.0 data file with ``episode_index`` statistics: episode -> the row groups
    holding its frames (from the parquet footers alone, no data read)."""
    from contacthmm.io._deps import require

    pq = require("pyarrow.parquet", "LeRobot datasets")
    root = Path(plan.root)
    out = {}
    wanted: dict = {}
    for e in plan.episode_index.tolist():
        wanted.setdefault(plan.file_of(e), []).append(e)
    for rel, eps in sorted(wanted.items()):
        path = root / rel
        if not path.is_file():
            continue  # the reader reports the missing file when the chunk is read
        with guarded(path, "a parquet data file of a LeRobot dataset"):
            meta = pq.ParquetFile(path).metadata
            names = [meta.schema.column(j).name for j in range(meta.num_columns)]
            if "episode_index" not in names:
                continue
            j = names.index("episode_index")
            spans = []
            for g in range(meta.num_row_groups):
                stats = meta.row_group(g).column(j).statistics
                if stats is None or not stats.has_min_max:
                    spans = None
                    break
                spans.append((int(stats.min), int(stats.max)))
        if spans is None:
            continue
        lo, hi = np.array(spans, dtype=np.int64).reshape(-1, 2).T
        ep = np.asarray(eps, dtype=np.int64)
        # the row groups [first, last] whose episode range meets e (groups are in frame order)
        first = np.searchsorted(hi, ep, side="left")
        last = np.searchsorted(lo, ep, side="right")
        if np.all(np.diff(lo) >= 0) and np.all(np.diff(hi) >= 0):
            out[rel] = {int(e): list(range(int(a), int(b))) for e, a, b in zip(ep, first, last)}
        else:  # frames not in episode order across row groups: test every group
            out[rel] = {int(e): [g for g in range(lo.size) if lo[g] <= e <= hi[g]] for e in ep}
    return out


# -- robomimic -------------------------------------------------------------------------------
class RobomimicSource(_Source):
    """A robomimic-layout HDF5 file with an import map, read demo by demo into chunks.

    Parameters
    ----------
    path : str or path-like
        The ``.hdf5`` file.
    mapping : str, path-like, dict or ImportMap
        The import map of ``contacthmm import robomimic``.
    chunk_frames, max_episode_frames : int, optional
        As for :class:`LeRobotSource`; a demo of N actions counts N + 1 frames.
    filter_key : str, optional
    demos : sequence of str, optional
        As for :func:`contacthmm.io.read_robomimic`.
    """

    kind = "robomimic"

    def __init__(self, path, mapping, *, chunk_frames=None, max_episode_frames=None, filter_key=None, demos=None):
        from contacthmm.io.mapping import load_map

        super().__init__(chunk_frames, max_episode_frames)
        self.path = str(path)
        self.map = load_map(mapping)
        self.filter_key = filter_key
        self.demos = None if demos is None else tuple(str(d) for d in demos)

    def _name(self) -> str:
        return self.path

    def _plan(self) -> list[ChunkDescriptor]:
        from contacthmm.io.robomimic import robomimic_demos

        demos = robomimic_demos(self.path, self.map, filter_key=self.filter_key, demos=self.demos)
        frames = [n + 1 for _, n in demos]
        self._check_lengths([(name, n + 1) for name, n in demos])
        return [ChunkDescriptor(index=i, paths=(self.path,), episodes=tuple(name for name, _ in demos[a:b]),
                                frames=int(sum(frames[a:b])))
                for i, (a, b) in enumerate(self._chunks_of(frames))]

    def _read(self, d: ChunkDescriptor) -> TrajectorySet:
        from contacthmm.io.robomimic import read_robomimic

        return read_robomimic(self.path, self.map, filter_key=self.filter_key, demos=list(d.episodes))


# -- ROS bags --------------------------------------------------------------------------------
class RosbagSource(_Source):
    """ROS bags with an import map, one bag per chunk (its episodes, when the map splits it).

    A bag's samples are known only once it is read (they are the clock's messages inside the
    overlap of the fields), so bags are not gathered: every bag is a chunk, and
    ``max_episode_frames`` is checked when it is read.  Episode ids are those of
    ``contacthmm import rosbag`` on all the bags together.

    Parameters
    ----------
    paths : sequence of path-like
        ROS 1 ``.bag`` files, ROS 2 bag folders, ``.mcap`` files, in the order of the episodes.
    mapping : str, path-like, dict or ImportMap
    msg_path : str or path-like, optional
        A folder of custom message definitions (as ``contacthmm import --msg-path``).
    max_episode_frames : int, optional
    """

    kind = "rosbag"

    def __init__(self, paths, mapping, *, msg_path=None, max_episode_frames=None):
        from contacthmm.io.mapping import load_map
        from contacthmm.io.ros_bags import check_sources

        super().__init__(None, max_episode_frames)
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        self.paths = tuple(str(p) for p in check_sources(paths))
        self.map = load_map(mapping)
        self.msg_path = None if msg_path is None else str(msg_path)

    def _name(self) -> str:
        return ", ".join(self.paths) if len(self.paths) <= 3 else f"{self.paths[0]} ... ({len(self.paths)} bags)"

    def _plan(self) -> list[ChunkDescriptor]:
        from contacthmm.io.rosbag import bag_episode_names

        names = bag_episode_names(self.paths)
        return [ChunkDescriptor(index=i, paths=(p,), episodes=(n,)) for i, (p, n) in enumerate(zip(self.paths, names))]

    def _read(self, d: ChunkDescriptor) -> TrajectorySet:
        from contacthmm.io.rosbag import read_rosbag

        return read_rosbag(list(d.paths), self.map, msg_path=self.msg_path, names=list(d.episodes))


# -- trajectory files ------------------------------------------------------------------------
class TrajectoryFiles(_Source):
    """CSV (the trajectory contract) and ``.npz`` trajectory files, one file per chunk.

    A file is read whole (a CSV file can only be parsed from its start), so it is one chunk:
    write a large data set as many files, each within the memory a chunk may take.

    Parameters
    ----------
    files : str, path-like or sequence of them
        A folder (its ``*.csv`` and ``*.npz`` files, sorted by name), a glob pattern
        (``"runs/*.npz"``, matches sorted by name), or files in the order of their episodes.
    max_episode_frames : int, optional
    """

    kind = "trajectory files"

    def __init__(self, files, *, max_episode_frames=None):
        super().__init__(None, max_episode_frames)
        self.files = tuple(str(p) for p in _trajectory_files(files))

    def _name(self) -> str:
        return self.files[0] if len(self.files) == 1 else f"{self.files[0]} ... ({len(self.files)} files)"

    def _plan(self) -> list[ChunkDescriptor]:
        return [ChunkDescriptor(index=i, paths=(p,)) for i, p in enumerate(self.files)]

    def _read(self, d: ChunkDescriptor) -> TrajectorySet:
        path = d.paths[0]
        if path.lower().endswith(".npz"):
            from contacthmm.data.npz_format import load_npz

            return load_npz(path)
        from contacthmm.data.csv_format import read_csv

        return read_csv(path)


_SUFFIXES = (".csv", ".npz")


def _trajectory_files(files) -> list[Path]:
    if isinstance(files, (str, os.PathLike)):
        text = str(files)
        path = Path(text)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in _SUFFIXES)
            if not found:
                raise DataError(f"{path}: the folder has no .csv or .npz trajectory files")
            return found
        if glob.has_magic(text):
            found = sorted(Path(p) for p in glob.glob(text) if Path(p).is_file())
            if not found:
                raise DataError(f"{text}: no file matches the pattern")
            return found
        files = [text]
    out = []
    for p in files:
        path = Path(p)
        if not path.is_file():
            raise DataError(f"cannot read {path}: no such file")
        if path.suffix.lower() not in _SUFFIXES:
            raise DataError(f"{path}: not a trajectory file (.csv or .npz); import recordings with a LeRobot, "
                            "robomimic or ROS bag source")
        out.append(path)
    if not out:
        raise DataError("no trajectory file given")
    return out


# -- in memory -------------------------------------------------------------------------------
class TrajectoryChunks(_Source):
    """Trajectories already in Python, as a chunked source.

    Parameters
    ----------
    data : TrajectorySet, sequence of Trajectory, or a re-iterable of TrajectorySet chunks
        A set (or list of trajectories) is cut into chunks of at most ``chunk_frames`` frames
        (between trajectories). Anything else is taken as the chunks themselves, in order:
        a list of sets, or an object whose every ``iter()`` starts again (a generator, which
        can be read once, is refused).
    chunk_frames, max_episode_frames : int, optional
    """

    kind = "trajectories"

    def __init__(self, data, *, chunk_frames=None, max_episode_frames=None):
        super().__init__(chunk_frames, max_episode_frames)
        if isinstance(data, Trajectory):
            data = [data]
        if isinstance(data, TrajectorySet) or (isinstance(data, Sequence) and data
                                               and all(isinstance(t, Trajectory) for t in data)):
            self._set = data if isinstance(data, TrajectorySet) else TrajectorySet(data)
            self._chunks = None
        else:
            if not isinstance(data, Iterable) or isinstance(data, (str, bytes)):
                raise DataError(f"TrajectoryChunks takes trajectories or chunks of them, got {type(data).__name__}")
            if iter(data) is data:
                raise DataError("the chunks are an iterator, which can be read only once; give a list of "
                                "TrajectorySet chunks or an object whose __iter__ starts again")
            self._set = None
            self._chunks = data

    def _plan(self) -> list[ChunkDescriptor]:
        if self._set is not None:
            frames = [len(t) for t in self._set]
            return [ChunkDescriptor(index=i, episodes=(a, b), frames=int(sum(frames[a:b])))
                    for i, (a, b) in enumerate(self._chunks_of(frames))]
        return [ChunkDescriptor(index=i) for i, _ in enumerate(self._chunks)]

    def _read(self, d: ChunkDescriptor) -> TrajectorySet:
        if self._set is not None:
            a, b = d.episodes
            return self._set[a:b]
        if isinstance(self._chunks, Sequence):
            chunk = self._chunks[d.index]
        else:
            for i, chunk in enumerate(self._chunks):
                if i == d.index:
                    break
            else:
                raise DataError(f"chunk {d.index} is gone: the chunks' iterable gave fewer chunks than before")
        if isinstance(chunk, TrajectorySet):
            return chunk
        if isinstance(chunk, Iterable) and not isinstance(chunk, (str, bytes)):
            chunk = list(chunk)
            if all(isinstance(t, Trajectory) for t in chunk):
                return TrajectorySet(chunk)
        raise DataError(f"chunk {d.index} is a {type(chunk).__name__}, not a TrajectorySet")


def open_source(fmt: str, source, mapping=None, **options) -> _Source:
    """The chunked source of a format (the formats of ``contacthmm fit`` and ``contacthmm import``).

    Parameters
    ----------
    fmt : {"csv", "npz", "lerobot", "robomimic", "rosbag"}
    source : path-like or sequence of them
        csv / npz: a folder, a glob pattern or files; lerobot: the dataset folder; robomimic:
        the ``.hdf5`` file; rosbag: the bags.
    mapping : str, path-like or dict, optional
        The import map (lerobot, robomimic, rosbag; not for trajectory files).
    **options
        ``chunk_frames``, ``max_episode_frames`` and the source's own (``episodes``,
        ``filter_key``, ``demos``, ``msg_path``).
    """
    if fmt not in FORMATS:
        raise DataError(f"unknown source format {fmt!r}; choose among {', '.join(FORMATS)}")
    if fmt in ("csv", "npz", "rosbag") and options.pop("chunk_frames", None) is not None:
        what = "bag" if fmt == "rosbag" else "file"
        raise DataError(f"a {fmt} source is read one {what} per chunk (its size is known only once read): "
                        "chunk_frames does not apply; split the data into more files to make chunks smaller")
    if fmt in ("csv", "npz"):
        if mapping is not None:
            raise DataError(f"{fmt} files are trajectories already and take no import map; drop the map")
        return TrajectoryFiles(source, **options)
    if mapping is None:
        raise DataError(f"a {fmt} source needs an import map (MAP.toml, see docs/importing.md)")
    if fmt == "rosbag":
        return RosbagSource(source, mapping, **options)
    if not isinstance(source, (str, os.PathLike)):
        source = list(source)
        if len(source) != 1:
            raise DataError(f"{fmt} takes one source, got {len(source)}; only rosbag reads several bags")
        source = source[0]
    cls = LeRobotSource if fmt == "lerobot" else RobomimicSource
    return cls(source, mapping, **options)
