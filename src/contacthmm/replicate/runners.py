"""Run fit cells serially, on local processes (joblib/loky) or on a Dask distributed cluster.

All three call :func:`~contacthmm.replicate.run_cell.run_cell_task` (or the ``task`` given, e.g.
``contacthmm.selection``'s fits) on the same (cell, settings) pairs; a cell draws every random number from its own seed, so the results are the
same cell for cell whatever the runner, the number of workers or the completion order.
Results come back in the grid's order.

Cells are submitted longest first (an estimate of each cell's cost) so that two workers finish
together; the progress bar advances by the same estimates, which keeps its ETA honest.
"""

from __future__ import annotations

import sys

from contacthmm.errors import ContactHMMError
from contacthmm.replicate.grid import Cell, RunSettings

#: Relative cost of one EM iteration per training sample and mode pair, by model (measured on
#: the pushing set; only the order of magnitude matters: it orders the cells and weights the ETA).
_MODEL_COST = {"arhmm-massindep": 1.0, "arhmm-massdep": 1.0, "starhmm-std": 6.0, "starhmm-ee": 4.0}

#: Seconds to wait for a Dask scheduler before giving up with a one-line error.
CONNECT_TIMEOUT = 10

#: Fixed cost of a cell (data split, prediction sampling, mass estimation) in the same units.
_CELL_OVERHEAD = 40.0


class DistributedMissing(ContactHMMError):
    """``--scheduler`` was given but the ``distributed`` package is not installed."""


def estimated_cost(cell: Cell) -> float:
    """A rough relative cost of a cell: overhead + model factor * n_train * kappa^2 (or the
    cell's own ``cost`` when it has one)."""
    own = getattr(cell, "cost", None)
    if own is not None:
        return float(own)
    steps = cell.n_train * (100 if cell.task == "push" else 30)
    return _CELL_OVERHEAD + _MODEL_COST.get(cell.model, 1.0) * steps * cell.n_modes ** 2 / 100.0


class _Progress:
    """tqdm over the cells, weighted by estimated cost; the text names the cell and counts cells."""

    def __init__(self, cells, enabled: bool, parallel: bool):
        self.n = len(cells)
        self.done = 0
        self.parallel = parallel
        self.bar = None
        if enabled:
            from tqdm import tqdm

            total = sum(estimated_cost(c) for c in cells)
            # the description goes last: it holds the changing cell key
            self.bar = tqdm(total=total, file=sys.stderr, dynamic_ncols=True, leave=True,
                            bar_format="{percentage:3.0f}%|{bar}| [{elapsed}<{remaining}] {desc}")
            self._text("")

    def _text(self, what: str, refresh: bool = True) -> None:
        self.bar.set_description_str(f"cells {self.done}/{self.n}" + (f", {what}" if what else ""), refresh=refresh)

    def start(self, cell: Cell) -> None:
        if self.bar is not None:
            self._text(f"running {cell.key}")

    def finish(self, cell: Cell) -> None:
        self.done += 1
        if self.bar is not None:
            self._text(f"done {cell.key}" if self.parallel else "", refresh=False)
            self.bar.update(estimated_cost(cell))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _ordered(cells):
    """Indices of the cells, most expensive first (ties in grid order)."""
    return sorted(range(len(cells)), key=lambda i: (-estimated_cost(cells[i]), i))


def run_serial(cells, settings: RunSettings, *, progress: bool = False, task=None) -> list:
    """Run the cells one after the other in this process (``task(cell, settings)``, default
    ``run_cell_task``)."""
    from contacthmm.replicate.run_cell import run_cell_task

    run_cell_task = task or run_cell_task

    bar = _Progress(cells, progress, parallel=False)
    out = [None] * len(cells)
    try:
        for i in range(len(cells)):
            bar.start(cells[i])
            out[i] = run_cell_task(cells[i], settings)
            bar.finish(cells[i])
    finally:
        bar.close()
    return out


def run_joblib(cells, settings: RunSettings, n_jobs: int, *, progress: bool = False, task=None) -> list:
    """Run the cells on ``n_jobs`` local worker processes (joblib, loky backend)."""
    from joblib import Parallel, delayed

    from contacthmm.replicate.run_cell import run_cell_task

    run_cell_task = task or run_cell_task

    order = _ordered(cells)
    bar = _Progress(cells, progress, parallel=True)
    out = [None] * len(cells)
    try:
        par = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered", batch_size=1,
                       pre_dispatch="all")
        for i, res in par(delayed(_indexed)(i, cells[i], settings, run_cell_task) for i in order):
            out[i] = res
            bar.finish(cells[i])
    finally:
        bar.close()
    return out


def _indexed(i, cell, settings, fn):
    return i, fn(cell, settings)


def run_dask(cells, settings: RunSettings, address, *, progress: bool = False, task=None) -> list:
    """Run the cells on a Dask distributed cluster.

    Parameters
    ----------
    address : str or distributed.Client
        The scheduler's address (``tcp://host:8786``) or an existing client.
    """
    try:
        import distributed
    except ImportError:
        from contacthmm.extras import install_hint

        raise DistributedMissing("--scheduler needs the 'distributed' package: install the 'distributed' extra: "
                                 + install_hint("distributed")) from None
    from contacthmm.replicate.run_cell import run_cell_task

    run_cell_task = task or run_cell_task
    own = not isinstance(address, distributed.Client)
    try:
        client = distributed.Client(address, set_as_default=False, timeout=CONNECT_TIMEOUT) if own else address
    except (OSError, TimeoutError, ValueError) as exc:
        raise ContactHMMError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None
    order = _ordered(cells)
    bar = _Progress(cells, progress, parallel=True)
    out = [None] * len(cells)
    futures = {}
    try:
        for i in order:
            # pure=False: each cell is its own task even if two cells compared equal
            fut = client.submit(run_cell_task, cells[i], settings, pure=False, key=f"cell-{i}-{cells[i].key}")
            futures[fut] = i
        for fut in distributed.as_completed(list(futures), loop=client.loop):
            i = futures[fut]
            out[i] = fut.result()
            bar.finish(cells[i])
    except BaseException:
        # stopped (a failed cell, Ctrl-C, SIGTERM): the cluster stops computing this run's cells
        try:
            client.cancel(list(futures), force=True)
        except Exception:  # the scheduler may be gone already; there is nothing left to stop then
            pass
        raise
    finally:
        bar.close()
        if own:
            client.close()
    return out


def run_cells(cells, settings: RunSettings, *, jobs: int = 1, scheduler=None, progress: bool = False,
              task=None) -> list:
    """Run every cell with the chosen runner; results in the order of ``cells``.

    ``scheduler`` (an address or a Client) selects Dask; otherwise ``jobs`` > 1 selects joblib
    with that many processes and ``jobs`` == 1 runs serially in this process.
    """
    cells = list(cells)
    if scheduler is not None:
        return run_dask(cells, settings, scheduler, progress=progress, task=task)
    if jobs > 1 and len(cells) > 1:
        return run_joblib(cells, settings, min(jobs, len(cells)), progress=progress, task=task)
    return run_serial(cells, settings, progress=progress, task=task)

