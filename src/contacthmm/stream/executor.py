"""Where the chunks of a streamed fit are processed: in this process, or on Dask workers.

A streamed fit applies a per-chunk function (a chunk's E-step statistics, a chunk's Newton
pass) to every chunk and adds the results in the source's global order.  :class:`SerialMap`
reads the chunks here; :class:`DaskMap` sends each worker the source (its paths, map and
bounds: no data), a chunk descriptor, the function and the current parameters, and the worker
reads its chunk itself.  Only parameters go out and only reduced statistics come back (sums
over the chunk's sequences and one row per sequence, never per-step arrays), and the client adds
them in the chunk order, whichever worker finished first: so a Dask fit gives the serial fit's
numbers.

A task that fails raises its error here (a worker lost mid-task is retried by Dask on another
worker, up to its ``allowed-failures``; past that the fit stops with one error); no sum is ever
made of part of the chunks.
"""

from __future__ import annotations

import uuid

from contacthmm.errors import ContactHMMError

__all__ = ["DaskMap", "SerialMap", "chunk_map", "parse_dask"]

#: Seconds to wait for a Dask scheduler (or a LocalCluster's workers) before one error.
CONNECT_TIMEOUT = 30


class SerialMap:
    """``fn(chunk, *args)`` for every chunk of ``source``, in order, in this process; with a
    chunk ``cache`` (:class:`contacthmm.stream.cache.ChunkCache`) ``chunk`` is the
    :class:`~contacthmm.stream.cache.CachedChunk` of each descriptor, read only on a miss."""

    def __init__(self, source, cache=None):
        self.source, self.cache = source, cache

    def __call__(self, fn, *args):
        if self.cache is None:
            for chunk in self.source:
                yield fn(chunk, *args)
        else:
            for d in self.source.descriptors():
                yield fn(self.cache.chunk(self.source, d), *args)

    def close(self) -> None:
        pass


def _on_chunk(source, descriptor, fn, args, cache=None):
    # on a worker: the worker opens its chunk from the shared path (or maps it from its cache)
    return fn(source.read(descriptor) if cache is None else cache.chunk(source, descriptor), *args)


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
    """

    def __init__(self, source, client, own: bool = False, cluster=None, cache=None):
        if not hasattr(source, "descriptors"):
            raise ContactHMMError("a Dask fit needs a chunked source whose workers read their chunks themselves "
                                  "(LeRobotSource, RobomimicSource, RosbagSource, TrajectoryFiles, TrajectoryChunks)")
        self.source, self.client, self.own, self.cluster = source, client, own, cluster
        self.descriptors = source.descriptors()
        self._source = client.scatter([source], broadcast=True, hash=False)[0]
        self._round = 0
        # the tasks' keys name this map: a later fit on the same client never gets the result of
        # an earlier fit's task of the same round and chunk that the scheduler still holds
        self._name = uuid.uuid4().hex[:12]
        self.cache, self._placement = cache, {}

    def _workers(self) -> list:
        """Chunk i's worker, kept from pass to pass; a chunk whose worker left gets one of the others."""
        present = sorted(self.client.scheduler_info()["workers"])
        if not present:
            return [None] * len(self.descriptors)
        for i in range(len(self.descriptors)):
            if self._placement.get(i) not in present:
                self._placement[i] = present[i % len(present)]
        return [self._placement[i] for i in range(len(self.descriptors))]

    def __call__(self, fn, *args):
        import distributed

        self._round += 1
        params = self.client.scatter([args], broadcast=True, hash=False)[0]
        if self.cache is None:
            futures = [self.client.submit(_on_chunk, self._source, d, fn, params, pure=False,
                                          key=f"contacthmm-chunk-{self._name}-{self._round}-{i}")
                       for i, d in enumerate(self.descriptors)]
        else:
            futures = [self.client.submit(_on_chunk, self._source, d, fn, params, self.cache, pure=False,
                                          key=f"contacthmm-chunk-{self._name}-{self._round}-{i}",
                                          workers=None if w is None else [w], allow_other_workers=True)
                       for i, (d, w) in enumerate(zip(self.descriptors, self._workers()))]
        try:
            for fut in futures:   # in the global order, whichever finished first
                try:
                    yield fut.result()
                except distributed.client.FutureCancelledError:
                    raise ContactHMMError("a chunk's task was cancelled on the Dask cluster; no partial sum is "
                                          "used: run the fit again") from None
                except distributed.scheduler.KilledWorker as exc:
                    raise ContactHMMError(f"Dask workers died while processing a chunk ({exc}); no partial sum "
                                          "is used: check the workers' memory and logs, then run again") from None
                except (ContactHMMError, MemoryError, OSError):
                    raise                 # the worker's own error (a bad chunk, a missing file), as it is
                except Exception as exc:  # anything else a worker raised: one line naming it
                    raise ContactHMMError(f"a chunk failed on a Dask worker: {type(exc).__name__}: {exc}") from None
                finally:
                    fut.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()], force=True)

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


def chunk_map(source, dask=None, *, numba_threads: int = 1, cache=None):
    """The map of a streamed fit: serial (``dask`` None), or on Dask: ``"local:N"`` starts a
    LocalCluster of N worker processes (one thread each, ``numba_threads`` numba threads each),
    an address (``tcp://host:port``) connects to a running scheduler, a ``distributed.Client``
    is used as it is.  ``cache``: the fit's chunk cache (:mod:`contacthmm.stream.cache`), or None.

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
    if isinstance(dask, distributed.Client):
        return DaskMap(source, dask, cache=cache)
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
    return DaskMap(source, client, own=True, cluster=cluster, cache=cache)
