"""LeRobotDataset (codebase v2.x and v3.x) on disk, read with pyarrow alone.

The two layouts, as LeRobot writes them:

* v2.1: ``meta/info.json`` (``codebase_version``, ``features``, ``chunks_size``, ``data_path``
  = ``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet``),
  ``meta/episodes.jsonl`` (one JSON object per episode: ``episode_index``, ``tasks``,
  ``length``, ...), one parquet file per episode, with ``episode_chunk = episode_index //
  chunks_size``.
* v3.0: the same ``info.json`` with ``data_path`` =
  ``data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet``; a data file holds several
  episodes; ``meta/episodes/chunk-XXX/file-XXX.parquet`` has one row per episode with
  ``episode_index``, ``length``, ``tasks``, ``data/chunk_index``, ``data/file_index`` and
  ``dataset_from_index`` / ``dataset_to_index`` (global frame indices, the ``index``
  column of the data).

Every data file has one row per frame with ``episode_index``, ``frame_index``,
``timestamp``, ``index``, ``task_index`` and one column per feature (a scalar for shape
``[1]``, a fixed-size list for shape ``[n]``).  Frames are ordered by (episode, frame) and an
episode must have frames 0 ... length-1, as many as its metadata says.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from contacthmm.data.guard import check_size, guarded, integer
from contacthmm.errors import DataError
from contacthmm.io._deps import require
from contacthmm.io.assemble import assemble, source_path
from contacthmm.io.mapping import Field, describe, load_map, sanitize_name
from contacthmm.io.progress import closes_bars, progress_bar

__all__ = ["LeRobotPlan", "lerobot_plan", "read_lerobot", "read_lerobot_episodes"]

SUPPORTED_MAJOR = ("2", "3")
_NON_NUMERIC = ("video", "image", "string")
SOURCE_OPTIONS = {"episodes": list}
#: The data files' column of each frame's time in seconds (LeRobot writes frame_index / fps).
TIMESTAMP = "timestamp"


@closes_bars
def read_lerobot(root, mapping, *, episodes=None, progress=False):
    """Read a LeRobotDataset folder (v2.1 or v3.0 layout) into trajectories.

    Parameters
    ----------
    root : str or path-like
        The dataset's root folder (holding ``meta/`` and ``data/``).
    mapping : str, path-like or dict
        The import map (``MAP.toml``, see :mod:`contacthmm.io.mapping`).  Fields are feature
        names of ``meta/info.json``, ``"<feature>[<i>]"`` for one dimension of a list-valued
        feature; ``"episode:<key>"`` meta entries and ``[mass] episode`` read the episode
        metadata (``episodes.jsonl`` / ``meta/episodes/``).  ``[source] episodes = [...]``
        selects episodes by index.
    episodes : sequence of int, optional
        Episode indices to read (default: all, or the map's ``[source] episodes``).
    progress : bool, default False
        Show a progress bar over the data files on stderr (after a second).

    Returns
    -------
    TrajectorySet
        One trajectory per episode, id ``episode_<index:06d>``, in episode order; an episode of
        L frames gives L samples and L - 1 actions; the ``timestamp`` column (seconds since the
        episode's start) is the trajectories' ``times`` when the data files have it.

    Raises
    ------
    DataError
        A malformed dataset or a map that does not fit it (the message names the file, the
        field and the fix); :class:`~contacthmm.io.mapping.MapError` for a malformed map;
        :class:`~contacthmm.io._deps.MissingDependencyError` without pyarrow.
    """
    pa = require("pyarrow", "LeRobot datasets")
    pq = require("pyarrow.parquet", "LeRobot datasets")
    m = load_map(mapping)
    # whatever a damaged dataset makes pyarrow, json or numpy raise: one DataError naming the file
    with guarded(root, "a LeRobot dataset (meta/info.json, meta/episodes, data/*.parquet)") as r:
        plan = _plan(root, m, episodes, pq, r)
        return _read_episodes(plan, plan.meta_rows, pa, pq, r, progress)


class LeRobotPlan:
    """What :func:`read_lerobot` learns from a dataset's metadata before reading frames: the
    episodes selected (``meta_rows``, in episode order), the data file of each episode
    (``files``), the layout and the map checked against ``info.json``'s features.  Picklable,
    so that a reader of some episodes (:func:`read_lerobot_episodes`) need not parse the
    metadata again; :meth:`compact` keeps the rows by column (a few bytes per episode instead
    of a dict each), for data sets of millions of episodes."""

    def __init__(self, root, m, info_path, features, v3, meta_rows, files, read):
        self.root, self.m, self.info_path, self.features = root, m, info_path, features
        self.v3, self.meta_rows, self.files, self.read = v3, meta_rows, files, read
        self._table = None

    def compact(self) -> LeRobotPlan:
        """Hold the episode rows and their files by column; ``meta_rows`` and ``files`` are
        dropped (:meth:`row_of`, :meth:`file_of`, :attr:`episode_index`, :attr:`lengths` serve
        them).  Returns self."""
        if self._table is None:
            self._table = _EpisodeTable(self.meta_rows, self.files)
            self.meta_rows = self.files = None
        return self

    def _rows(self) -> _EpisodeTable:
        return self.compact()._table

    @property
    def episode_index(self) -> np.ndarray:
        """The selected episodes' indices, increasing."""
        return self._rows().index

    @property
    def lengths(self) -> np.ndarray:
        """Frames of every selected episode."""
        return self._rows().column("length")

    def row_of(self, episode: int) -> dict:
        """The metadata row of an episode (KeyError for one not selected)."""
        return self._rows().row(episode)

    def file_of(self, episode: int) -> str:
        """The data file of an episode, a path inside the dataset."""
        return self.files[episode] if self.files is not None else self._table.file(episode)


_ABSENT = object()


def _frozen(v):
    """A hashable stand-in of a metadata value (lists and dicts of hashables), for sharing equal ones."""
    if isinstance(v, list):
        return ("list", tuple(_frozen(x) for x in v))
    if isinstance(v, dict):
        return ("dict", tuple((k, _frozen(x)) for k, x in v.items()))
    hash(v)
    return (type(v), v)


class _EpisodeTable:
    """Episode metadata rows by column: whole-number columns as int64 arrays, others as lists of
    shared objects (the task lists of a million episodes are a handful of distinct values)."""

    def __init__(self, rows, files):
        self.index = np.array([row["episode_index"] for row in rows], dtype=np.int64)
        self.columns: dict = {}
        for key in dict.fromkeys(k for row in rows for k in row):
            values = [row.get(key, _ABSENT) for row in rows]
            if all(type(v) is int for v in values):
                self.columns[key] = np.array(values, dtype=np.int64)
                continue
            shared: dict = {}
            out = []
            for v in values:
                try:
                    out.append(shared.setdefault(_frozen(v), v))
                except TypeError:  # an unhashable value: kept as it is
                    out.append(v)
            self.columns[key] = out
        names = sorted({files[int(e)] for e in self.index})
        self.file_names = names
        number = {n: i for i, n in enumerate(names)}
        self.file_ids = np.array([number[files[int(e)]] for e in self.index], dtype=np.int64)

    def position(self, episode: int) -> int:
        i = int(np.searchsorted(self.index, episode))
        if i >= self.index.size or self.index[i] != episode:
            raise KeyError(episode)
        return i

    def column(self, key) -> np.ndarray:
        return np.asarray(self.columns[key])

    def row(self, episode: int) -> dict:
        i = self.position(episode)
        out = {}
        for key, col in self.columns.items():
            v = col[i]
            if v is _ABSENT:
                continue
            out[key] = int(v) if isinstance(col, np.ndarray) else v
        return out

    def file(self, episode: int) -> str:
        return self.file_names[int(self.file_ids[self.position(episode)])]


def lerobot_plan(root, mapping, *, episodes=None) -> LeRobotPlan:
    """The metadata pass of :func:`read_lerobot` alone (same arguments, same checks), compact."""
    require("pyarrow", "LeRobot datasets")
    pq = require("pyarrow.parquet", "LeRobot datasets")
    m = load_map(mapping)
    with guarded(root, "a LeRobot dataset (meta/info.json, meta/episodes, data/*.parquet)") as r:
        return _plan(root, m, episodes, pq, r).compact()


def read_lerobot_episodes(plan: LeRobotPlan, episodes, row_groups=None):
    """Some episodes of a planned dataset, exactly as :func:`read_lerobot` reads them.

    Parameters
    ----------
    plan : LeRobotPlan
    episodes : sequence of int
        Episode indices among the plan's (``plan.episode_index``).
    row_groups : dict str -> sequence of int, optional
        For a data file (its path inside the dataset), the only parquet row groups to read
        (those holding the episodes' frames); other files are read whole.
    """
    pa = require("pyarrow", "LeRobot datasets")
    pq = require("pyarrow.parquet", "LeRobot datasets")
    try:
        rows = [plan.row_of(e) for e in sorted({int(e) for e in episodes})]
    except KeyError as exc:
        raise DataError(f"{plan.root}: episode {exc.args[0]} is not among the planned episodes; read episodes the "
                        "plan selected") from None
    with guarded(plan.root, "a LeRobot dataset (meta/info.json, meta/episodes, data/*.parquet)") as r:
        return _read_episodes(plan, rows, pa, pq, r, False, row_groups)


def _plan(root, m, episodes, pq, r) -> LeRobotPlan:
    opts = m.check_source_options(SOURCE_OPTIONS, "LeRobot")
    if episodes is None:
        episodes = opts.get("episodes")
        if episodes is not None and not all(isinstance(e, int) and not isinstance(e, bool) and e >= 0
                                            for e in episodes):
            raise m.error("[source] episodes", f"is {episodes!r}", "list episode indices, e.g. episodes = [0, 3, 7]")
    root = source_path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DataError(f"{root}: not a LeRobot dataset (no {info_path}); give the dataset's root folder, the one "
                        "holding meta/ and data/")
    info = _json(info_path)
    r.at("meta/info.json", "a JSON object with codebase_version, features, data_path")
    if not isinstance(info, dict):
        raise r.error(f"a JSON {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if version.lstrip("v").split(".")[0] not in SUPPORTED_MAJOR:
        raise DataError(f"{info_path}: codebase_version {version or 'missing'!r} is not supported (this reader "
                        "knows the v2.x and v3.x layouts); convert the dataset with LeRobot's conversion script")
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        raise DataError(f"{info_path}: no 'features' table; the file is not a LeRobot info.json")
    if "data_path" not in info:
        raise DataError(f"{info_path}: no 'data_path' template; the file is not a LeRobot info.json")
    if not isinstance(info["data_path"], str):
        raise r.at("meta/info.json: data_path").error(f"a JSON {type(info['data_path']).__name__}",
                                                   "a text template such as 'data/chunk-{chunk_index:03d}/...'")
    _check_features(features, info_path, r)
    r.at("meta/info.json")
    v3 = version.lstrip("v").startswith("3")
    meta_rows, files = (_episodes_v3 if v3 else _episodes_v2)(root, info, info_path, pq, r)
    if episodes is not None:
        wanted = [int(e) for e in episodes]
        have = {row["episode_index"]: row for row in meta_rows}
        missing = [e for e in wanted if e not in have]
        if missing:
            raise DataError(f"{root}: episode {missing[0]} is not in the dataset (it has {len(have)} episodes, "
                            f"indices {min(have)}..{max(have)}); select existing episodes")
        meta_rows = [have[e] for e in sorted(set(wanted))]
    if not meta_rows:
        raise DataError(f"{root}: the dataset has no episodes")

    cols = _LeRobotColumns(root, info_path, features, meta_rows)
    needed = {f.name for _, f in m.fields()} | {feat for names in m.expand.values() for feat in names}
    for where, f in m.fields():
        cols.check(f, describe(where, f))
    for section, names in m.expand.items():
        for feat in names:
            cols.check(Field(feat, feat), f"[{section}] * = {feat!r}", whole=True)
    read = sorted(needed | {"episode_index", "frame_index"})
    return LeRobotPlan(root, m, info_path, features, v3, meta_rows, files, read)


def _read_episodes(plan: LeRobotPlan, meta_rows, pa, pq, r, progress, row_groups=None):
    root, m, info_path, v3, read = plan.root, plan.m, plan.info_path, plan.v3, plan.read
    cols = _LeRobotColumns(root, info_path, plan.features, meta_rows)
    row_groups = row_groups or {}
    optional = [TIMESTAMP]  # read when the data files have it
    selected = {r["episode_index"] for r in meta_rows}
    wanted_files = sorted({plan.file_of(e) for e in selected})
    tables = []
    bar = progress_bar(progress, len(wanted_files), "reading data files", "file")
    for rel in wanted_files:
        path = root / rel
        if not path.is_file():
            raise DataError(f"{path}: data file missing (named by {info_path.name}'s data_path and the episode "
                            "metadata); download the complete dataset")
        try:
            pf = pq.ParquetFile(path)
            absent = [c for c in read if c not in pf.schema_arrow.names]
            if absent:
                raise DataError(f"{path}: no column {absent[0]!r} (info.json lists the feature, the data file does "
                                "not have it); the dataset is damaged")
            extra = [c for c in optional if c not in read and c in pf.schema_arrow.names]
            # a damaged footer can claim any row count: refuse before pyarrow allocates for it
            width = sum(cols.width_of(c) for c in read) + len(extra)
            groups = row_groups.get(rel)
            if groups is None:
                check_size(r.at(_rel(root, path)), (pf.metadata.num_rows, width), 8)
                tables.append(pf.read(columns=read + extra))
            else:
                n_rows = sum(pf.metadata.row_group(g).num_rows for g in groups)
                check_size(r.at(_rel(root, path)), (n_rows, width), 8)
                tables.append(pf.read_row_groups(list(groups), columns=read + extra))
        except (OSError, pa.ArrowException) as exc:
            raise DataError(f"{path}: not a readable parquet file ({exc})") from None
        bar.update(1)
    r.at("the data files (data/*.parquet)", "columns of the types info.json's features give")
    if len({tuple(t.column_names) for t in tables}) > 1:  # some files with a timestamp, some without
        tables = [t.select(read) for t in tables]
    table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    ep = _plain(table, "episode_index", root)
    fr = _plain(table, "frame_index", root)
    rows = np.isin(ep, np.fromiter(selected, dtype=np.int64)) if v3 else np.ones(ep.size, dtype=bool)
    order = np.lexsort((fr, ep))
    order = order[rows[order]]
    ep, fr = ep[order], fr[order]
    lengths = np.array([row["length"] for row in meta_rows], dtype=np.int64)
    index = np.array([row["episode_index"] for row in meta_rows], dtype=np.int64)
    pos = np.minimum(np.searchsorted(index, ep), index.size - 1)
    stray = np.flatnonzero(index[pos] != ep)
    if stray.size:
        raise DataError(f"{root}: the data files hold frames of episode {int(ep[stray[0]])}, which the episode "
                        "metadata does not list; the dataset is damaged")
    counts = np.bincount(pos, minlength=index.size)
    bad = np.flatnonzero(counts != lengths)
    if bad.size:
        e = int(bad[0])
        raise DataError(f"{root}: episode {int(index[e])} has {int(counts[e])} frames in the data files but its "
                        f"metadata says length {int(lengths[e])}; the dataset is incomplete or damaged")
    expected = np.arange(ep.size) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    wrong = np.flatnonzero(fr != expected)
    if wrong.size:
        i = int(wrong[0])
        raise DataError(f"{root}: episode {int(ep[i])} has frame_index {int(fr[i])} where {int(expected[i])} was "
                        "expected (frames must be 0 ... length-1 without gaps or repeats); the dataset is damaged")
    cols.load(table, order)
    ids = [f"episode_{int(i):06d}" for i in index]
    return assemble(m, cols, lengths, ids)


def _json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc}); the dataset's metadata is damaged") from None


def _check_features(features: dict, info_path: Path, r) -> None:
    """Every feature is an object whose ``shape`` (when given) is a list of whole numbers."""
    for name, spec in features.items():
        r.at(f"meta/info.json: features.{name}", "an object with dtype and shape (a list of integers >= 1)")
        if not isinstance(spec, dict):
            raise r.error(f"a JSON {type(spec).__name__} ({str(spec)[:40]!r})")
        shape = spec.get("shape")
        if shape is None:
            continue
        if not isinstance(shape, list):
            raise r.error(f"shape is a JSON {type(shape).__name__}")
        dims = [integer(r, d, f"shape[{i}]", lo=1) for i, d in enumerate(shape)]
        check_size(r, dims, 8)


def _rel(root: Path, path: Path) -> str:
    """A file of the dataset as a path inside it, for messages that already name the dataset."""
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _text(path: Path, r, root: Path) -> str:
    r.at(_rel(root, path), "UTF-8 text")
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise r.error(f"byte 0x{data[exc.start]:02x} on line {line} is not UTF-8") from None


def _episodes_v2(root: Path, info: dict, info_path: Path, pq, r):
    path = root / "meta" / "episodes.jsonl"
    if not path.is_file():
        raise DataError(f"{root}: no {path} (a v2.x dataset lists its episodes there); download the complete dataset")
    rows = []
    for n, line in enumerate(_text(path, r, root).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DataError(f"{path}, line {n}: not valid JSON ({exc}); the episode list is damaged") from None
        if not isinstance(row, dict) or "episode_index" not in row or "length" not in row:
            raise DataError(f"{path}, line {n}: an episode needs 'episode_index' and 'length'; the list is damaged")
        r.at(f"{_rel(root, path)}, line {n}")
        row["episode_index"] = integer(r, row["episode_index"], "episode_index")
        row["length"] = integer(r, row["length"], "length")
        rows.append(row)
    rows.sort(key=lambda row: row["episode_index"])
    chunks = integer(r.at("meta/info.json"), info.get("chunks_size", 1000), "chunks_size", lo=1)
    template = info["data_path"]
    files = {}
    for row in rows:
        e = row["episode_index"]
        try:
            files[e] = template.format(episode_chunk=e // chunks, episode_index=e, chunk_index=e // chunks)
        except (KeyError, IndexError, ValueError) as exc:
            raise DataError(f"{info_path}: data_path {template!r} does not fit the v2 layout ({exc}); "
                            "the dataset is damaged") from None
    return rows, files


def _episodes_v3(root: Path, info: dict, info_path: Path, pq, r):
    folder = root / "meta" / "episodes"
    paths = sorted(folder.glob("chunk-*/file-*.parquet"))
    if not paths:
        raise DataError(f"{root}: no episode metadata in {folder}/chunk-XXX/file-XXX.parquet (a v3.x dataset keeps "
                        "it there); download the complete dataset")
    need = ("episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
            "dataset_to_index")
    rows = []
    for path in paths:
        r.at(_rel(root, path), "a parquet table of one row per episode")
        schema = pq.read_schema(path)
        absent = [c for c in need if c not in schema.names]
        if absent:
            raise DataError(f"{path}: no column {absent[0]!r}; the episode metadata is damaged")
        keep = [c for c in schema.names if not c.startswith("stats/")]
        check_size(r, (pq.ParquetFile(path).metadata.num_rows, len(keep)), 8)
        for n, row in enumerate(pq.read_table(path, columns=keep).to_pylist()):
            r.at(f"{_rel(root, path)}, row {n}")
            for c in need:
                row[c] = integer(r, row[c], c)
            rows.append(row)
    rows.sort(key=lambda row: row["episode_index"])
    template = info["data_path"]
    files = {}
    for row in rows:
        e = row["episode_index"]
        if row["dataset_to_index"] - row["dataset_from_index"] != row["length"]:
            raise DataError(f"{folder}: episode {e} spans dataset indices {row['dataset_from_index']}.."
                            f"{row['dataset_to_index']} but has length {row['length']}; the metadata is damaged")
        try:
            files[e] = template.format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        except (KeyError, IndexError, ValueError) as exc:
            raise DataError(f"{info_path}: data_path {template!r} does not fit the v3 layout ({exc}); "
                            "the dataset is damaged") from None
    return rows, files


def _plain(table, name: str, root) -> np.ndarray:
    column = table.column(name)
    if column.null_count:
        raise DataError(f"{root}: column {name!r} has missing values; the dataset is damaged")
    return column.to_numpy().astype(np.int64)


def _dim_names(feature: str, spec: dict) -> list[str]:
    """Column names of a list-valued feature: info.json's ``names`` (a list, or a dict of lists
    such as ``{"motors": [...]}``) sanitised to the CSV name rule, when they give one distinct
    name per dimension; else ``<feature>_<i>`` sanitised (``observation_state_0``)."""
    shape = spec.get("shape") or [1]
    n = int(np.prod(shape))
    names = spec.get("names")
    flat: list = []

    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)
        elif x is not None:
            flat.append(str(x))

    walk(names)
    clean = [sanitize_name(x) for x in flat]
    if len(clean) != n or len(set(clean)) != n:  # e.g. LIBERO's ["gripper", "gripper"]
        clean = [sanitize_name(f"{feature}_{i}") for i in range(n)]
    return clean


class _LeRobotColumns:
    def __init__(self, root, info_path, features, meta_rows):
        self.source = str(root)
        self.info_path = info_path
        self.features = features
        self.meta_rows = meta_rows
        self.arrays: dict[str, np.ndarray] = {}

    def _width(self, name: str) -> int:
        shape = self.features[name].get("shape") or [1]
        return int(np.prod(shape))

    def width_of(self, column: str) -> int:
        """Values per row of a column (1 for the index columns info.json may not list)."""
        return self._width(column) if column in self.features else 1

    def check(self, f: Field, where: str, whole: bool = False) -> None:
        """The field exists, is numeric, and its index fits (``whole``: every dimension is taken)."""
        if f.name not in self.features:
            numeric = [k for k, v in self.features.items() if v.get("dtype") not in _NON_NUMERIC]
            raise DataError(f"{self.source}: {where}: no feature {f.name!r} in {self.info_path.name}; the numeric "
                            f"features are {numeric}; fix the map")
        spec = self.features[f.name]
        if spec.get("dtype") in ("video", "image"):
            raise DataError(f"{self.source}: {where}: feature {f.name!r} is a {spec['dtype']}; only numeric "
                            "features can become columns; fix the map")
        n = self._width(f.name)
        if f.index is not None and f.index >= n:
            raise DataError(f"{self.source}: {where}: index {f.index} is out of range, feature {f.name!r} has "
                            f"{n} dimension(s) (0..{n - 1}); fix the index in the map")
        if f.index is None and n > 1 and not whole:
            raise DataError(f"{self.source}: {where}: feature {f.name!r} has {n} dimensions; name one as "
                            f"'{f.name}[i]', or list the feature under \"*\" to take all")

    def load(self, table, order):
        for name in table.column_names:
            col = table.column(name).combine_chunks()
            if col.null_count:
                raise DataError(f"{self.source}: column {name!r} has {col.null_count} missing values; the "
                                "dataset is damaged")
            if hasattr(col, "flatten") and hasattr(col.type, "value_type"):
                flat = col.flatten().to_numpy(zero_copy_only=False)
                width = self._width(name) if name in self.features else flat.size // max(len(col), 1)
                if flat.size != len(col) * width:
                    raise DataError(f"{self.source}: column {name!r} does not have {width} values on every row "
                                    f"(as info.json's shape says); the dataset is damaged")
                arr = flat.reshape(len(col), width)
            else:
                arr = col.to_numpy(zero_copy_only=False)[:, None]
            self.arrays[name] = arr[order]

    def times(self) -> np.ndarray | None:
        arr = self.arrays.get(TIMESTAMP)
        if arr is None:
            return None
        col = arr[:, 0]
        if col.dtype == np.float32:
            # LeRobot stores float32 seconds (1/30 s is 0.033333335f): widen through the shortest
            # decimal text, the time the writer meant
            return col.astype(str).astype(np.float64)
        return col.astype(np.float64)

    def values(self, f: Field, where: str) -> np.ndarray:
        arr = self.arrays[f.name]
        return arr[:, 0 if f.index is None else f.index]

    def expand(self, name: str, where: str):
        return [(dim, Field(f"{name}[{i}]", name, i)) for i, dim in enumerate(_dim_names(name, self.features[name]))]

    def episode_values(self, key: str, where: str) -> list:
        absent = [r["episode_index"] for r in self.meta_rows if key not in r]
        if absent:
            have = sorted(k for k in self.meta_rows[0] if not k.startswith("stats/"))
            raise DataError(f"{self.source}: {where}: episode {absent[0]} has no metadata field {key!r}; the episode "
                            f"metadata has {have}; fix the map")
        return [r[key] for r in self.meta_rows]
