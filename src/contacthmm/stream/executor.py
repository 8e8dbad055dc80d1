"""Where the chunks of a streamed fit are processed: in this process, or on Dask workers.

A streamed fit applies a per-chunk function (a chunk's E-step statistics, a chunk's Newton
pass) to every chunk and adds the results in the source's global order.  :class:`SerialMap`
reads the chunks here; :class:`DaskMap` sends each worker the source (its paths, map and
bounds: no data), a chunk descriptor, the function and the current parameters, and the worker
reads its chunk itself.  Only parameters go out and only reduced statistics come back (sums
over the chunk's sequences and one row per sequence, never per-step arrays), and the client adds
them in the chunk order, whichever worker finished first: so a Dask fit gives the serial fit's
numbers.

A map may bound the tasks it has out at once (``max_in_flight``): then the next chunk is submitted
as each result is used, so at most that many finished results wait on the workers for the client
to take them in order.  The streamed segmentation bounds them (its results hold a chunk's per-step
rows); a fit does not (its results are sums and one row per sequence).

A task that fails raises its error here, the worker's own (a file it cannot read names the file)
or one line naming the chunk.  A worker lost mid-task (killed, out of memory, its machine gone) is
replaced and the chunk run again on another worker by Dask's scheduler, up to its
``distributed.scheduler.allowed-failures``: a chunk that kills every worker it runs on stops the
fit with one error naming it (:class:`~contacthmm.errors.ContactHMMError`).  No sum is ever made
of part of the chunks: the results are used in the chunk order, and the first that fails ends the
map (the tasks not done are cancelled).
"""

from __future__ import annotations

import pickle
import uuid

from contacthmm.errors import ContactHMMError

__all__ = ["DaskMap", "SerialMap", "chunk_map", "parse_dask"]

#: Seconds to wait for a Dask scheduler (or a LocalCluster's workers) before one error.
CONNECT_TIMEOUT = 30

#: A source that pickles to more bytes than this (chunks held in Python) is scattered to the
#: workers once; a smaller one (paths, a map, bounds) travels with every task, so that a task
#: Dask runs again on another worker never needs data that died with a worker.
SCATTER_MIN_BYTES = 1 << 20


def _lead(index: int, with_index: bool, each) -> tuple:
    """The arguments of a chunk's call before ``*args``: its index, its own value of ``each``."""
    return ((index,) if with_index else ()) + (() if each is None else (each[index],))


class SerialMap:
    """``fn(chunk, *args)`` for every chunk of ``source``, in order, in this process.

    ``with_index``: ``fn(chunk, index, *args)``, index the chunk's place in the source's order.
    ``each``: a dict {chunk index: value}: only those chunks, each called with its own value
    (``fn(chunk, value, *args)``; after the index with ``with_index``), in the chunk order; the
    others are not read when the source reads a chunk by its descriptor (else passed over).
    With a chunk ``cache`` (:class:`contacthmm.stream.cache.ChunkCache`) ``chunk`` is the
    :class:`~contacthmm.stream.cache.CachedChunk` of each descriptor, read only on a miss.
    """

    def __init__(self, source, cache=None):
        self.source, self.cache = source, cache

    def __call__(self, fn, *args, with_index: bool = False, each: dict | None = None):
        if self.cache is not None or (each is not None and hasattr(self.source, "descriptors")):
            descriptors = self.source.descriptors()
            for index in (range(len(descriptors)) if each is None else sorted(each)):
                d = descriptors[index]
                chunk = self.source.read(d) if self.cache is None else self.cache.chunk(self.source, d)
                yield fn(chunk, *_lead(index, with_index, each), *args)
            return
        for index, chunk in enumerate(self.source):
            if each is None or index in each:
                yield fn(chunk, *_lead(index, with_index, each), *args)

    def close(self) -> None:
        pass


def _on_chunk(source, descriptor, fn, lead, args, cache=None):
    # on a worker: the worker opens its chunk from the shared path (or maps it from its cache)
    return fn(source.read(descriptor) if cache is None else cache.chunk(source, descriptor), *lead, *args)


class DaskMap:
    """``fn(chunk, *args)`` for every chunk of ``source`` on a Dask cluster, results in order.

    Parameters
    ----------
    source : ChunkedSource
        With ``descriptors()`` and ``read(descriptor)``; pickled to the workers once.
    client : distributed.Client
    own : bool
        Close the client (and its LocalCluster) on :meth:`close`.
    cache : ChunkCache, optional
        The fit's chunk cache; then chunk i goes to the same worker in every pass (so that its
        cache is hit) while that worker is there, and may run elsewhere when it is busy or gone.
    max_in_flight : int, optional
        At most this many chunks submitted and not yet used by the client (the next one is
        submitted as each result is used, in the chunk order); None submits every chunk of a
        pass at once.
    """

    def __init__(self, source, client, own: bool = False, cluster=None, cache=None, max_in_flight: int | None = None):
        if not hasattr(source, "descriptors"):
            raise ContactHMMError("a Dask fit needs a chunked source whose workers read their chunks themselves "
                                  "(LeRobotSource, RobomimicSource, RosbagSource, TrajectoryFiles, TrajectoryChunks; "
                                  "for a GaussianHMM DemonstrationFiles or DemonstrationChunks)")
        self.source, self.client, self.own, self.cluster = source, client, own, cluster
        self.descriptors = source.descriptors()
        small = len(pickle.dumps(source, protocol=pickle.HIGHEST_PROTOCOL)) <= SCATTER_MIN_BYTES
        self._source = source if small else client.scatter([source], broadcast=True, hash=False)[0]
        self._round = 0
        # task keys unique to this map: a key the cluster still holds from another fit's map
        # would be answered with that fit's result
        self._token = uuid.uuid4().hex
        self.cache, self._placement = cache, {}
        if max_in_flight is not None and (isinstance(max_in_flight, bool) or int(max_in_flight) != max_in_flight
                                          or max_in_flight < 1):
            raise ValueError(f"max_in_flight must be a positive integer or None, got {max_in_flight!r}")
        self.max_in_flight = None if max_in_flight is None else int(max_in_flight)

    def _workers(self) -> list:
        """Chunk i's worker, kept from pass to pass; a chunk whose worker left gets one of the others."""
        present = sorted(self.client.scheduler_info()["workers"])
        if not present:
            return [None] * len(self.descriptors)
        for i in range(len(self.descriptors)):
            if self._placement.get(i) not in present:
                self._placement[i] = present[i % len(present)]
        return [self._placement[i] for i in range(len(self.descriptors))]

    def __call__(self, fn, *args, with_index: bool = False, each: dict | None = None):
        """As :meth:`SerialMap.__call__`: the results in the chunk order."""
        import distributed

        self._round += 1
        # the parameters travel with every task (they are small): a task run again after its
        # worker died finds everything it needs in itself
        indices = list(range(len(self.descriptors)) if each is None else sorted(each))
        where = self._workers() if self.cache is not None else [None] * len(self.descriptors)

        def submit(i):
            return self.client.submit(_on_chunk, self._source, self.descriptors[i], fn, _lead(i, with_index, each),
                                      args, self.cache, pure=False,
                                      key=f"contacthmm-chunk-{self._token}-{self._round}-{i}",
                                      workers=None if where[i] is None else [where[i]],
                                      allow_other_workers=where[i] is not None)

        window = len(indices) if self.max_in_flight is None else self.max_in_flight
        pending = {i: submit(i) for i in indices[:window]}
        try:
            for n, i in enumerate(indices):   # in the global order, whichever finished first
                fut = pending.pop(i)
                try:
                    yield fut.result()
                except distributed.client.FutureCancelledError:
                    raise ContactHMMError(f"{self._name(i)}: its task was cancelled on the Dask cluster (a source "
                                          "held in Python is lost with the workers that held it); no partial "
                                          "sum is used: run the fit again") from None
                except distributed.scheduler.KilledWorker:
                    # Dask ran the chunk again on other workers until allowed-failures: it is the chunk
                    raise ContactHMMError(
                        f"{self._name(i)} killed every Dask worker that processed it (Dask ran it again up to its "
                        "distributed.scheduler.allowed-failures); no partial sum is used: check that chunk's size "
                        "against the workers' memory and their logs, then run again") from None
                except (ContactHMMError, MemoryError, OSError):
                    raise                 # the worker's own error (a bad chunk, a missing file), as it is
                except Exception as exc:  # anything else a worker raised: one line naming it
                    raise ContactHMMError(f"{self._name(i)} failed on a Dask worker: {type(exc).__name__}: "
                                          f"{exc}") from None
                finally:
                    fut.release()
                if n + window < len(indices):   # (after the result is used: the bound holds)
                    pending[indices[n + window]] = submit(indices[n + window])
        finally:
            self.client.cancel([f for f in pending.values() if not f.done()], force=True)

    def _name(self, index: int) -> str:
        paths = getattr(self.descriptors[index], "paths", ())
        return f"chunk {index}" + (f" ({', '.join(str(p) for p in paths)})" if paths else "")

    def close(self) -> None:
        if self.own:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def parse_dask(spec: str) -> tuple[str, int | str]:
    """``"local:N"`` -> ("local", N); ``"tcp://host:port"`` (or another scheduler address) ->
    ("address", spec).

    Raises
    ------
    ContactHMMError
        ``local:`` without a positive worker count, or an empty address.
    """
    spec = str(spec).strip()
    if spec.startswith("local:"):
        n = spec[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ContactHMMError(f"--dask local:N needs a positive number of workers, got {spec!r}")
        return "local", int(n)
    if not spec or "://" not in spec:
        raise ContactHMMError(f"--dask takes local:N or a scheduler address such as tcp://host:8786, got {spec!r}")
    return "address", spec


def chunk_map(source, dask=None, *, numba_threads: int = 1, cache=None, in_flight_per_worker: int | None = None):
    """The map of a streamed fit: serial (``dask`` None), or on Dask: ``"local:N"`` starts a
    LocalCluster of N worker processes (one thread each, ``numba_threads`` numba threads each),
    an address (``tcp://host:port``) connects to a running scheduler, a ``distributed.Client``
    is used as it is.  ``cache``: the fit's chunk cache (:mod:`contacthmm.stream.cache`), or None.
    ``in_flight_per_worker``: on Dask, at most this many chunks out per worker present when the
    map is made (:class:`DaskMap`'s ``max_in_flight``; at least one chunk); None: no bound.

    Raises
    ------
    ContactHMMError
        The ``distributed`` package is missing, or the scheduler cannot be reached.
    """
    if dask is None:
        return SerialMap(source, cache)
    try:
        import distributed
    except ImportError:
        from contacthmm.extras import install_hint

        raise ContactHMMError("--dask needs the 'distributed' package: install the 'distributed' extra: "
                              + install_hint("distributed")) from None
    def bound(client):
        if in_flight_per_worker is None:
            return None
        return max(1, int(in_flight_per_worker) * len(client.scheduler_info()["workers"]))

    if isinstance(dask, distributed.Client):
        return DaskMap(source, dask, cache=cache, max_in_flight=bound(dask))
    kind, value = parse_dask(dask)
    cluster = None
    try:
        if kind == "local":
            threads = str(int(numba_threads))
            cluster = distributed.LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                               dashboard_address=None,
                                               env={"NUMBA_NUM_THREADS": threads, "OMP_NUM_THREADS": threads})
            client = distributed.Client(cluster, set_as_default=False, timeout=CONNECT_TIMEOUT)
        else:
            client = distributed.Client(value, set_as_default=False, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise ContactHMMError(f"cannot reach the Dask scheduler at {dask}: {exc}") from None
    try:
        max_in_flight = bound(client)
    except BaseException:
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return DaskMap(source, client, own=True, cluster=cluster, cache=cache, max_in_flight=max_in_flight)
