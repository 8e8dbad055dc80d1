"""One-command replication of the ARHMM paper's Section IV on the built-in simulated data.

The data come from the analytic simulators (:mod:`contacthmm.sim`) or, with ``engine="mujoco"``,
from the MuJoCo scenes (:mod:`contacthmm.sim.mujoco`); a MuJoCo run also fits the same cells on
the analytic data, so its report sets the paper's, the analytic and the MuJoCo figures side by
side (the analytic rows in ``results-analytic.csv``).

:func:`replicate` builds the grid of fit cells (:mod:`.grid`), runs them serially, on local
processes or on a Dask cluster (:mod:`.runners`; each cell in :mod:`.run_cell`), and writes
into an output folder:

- ``results.csv``: the tidy table of every raw result (:mod:`.results`);
- ``timings.csv``: wall time per cell;
- ``fig3_push_prediction.png``, ``fig4_push_mass.png``, ``fig5_push_modes.png``,
  ``fig6_lift.png`` (:mod:`.figures`);
- ``REPORT.md``: settings, wall time, a table per figure, the paper's headline numbers beside
  ours (:mod:`.report`).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, replace
from pathlib import Path

from contacthmm.replicate.grid import FULL, QUICK, Cell, GridSpec, RunSettings, build_cells, stable_seed

__all__ = ["replicate", "OUTPUT_NAMES", "ReplicationResult", "Cell", "GridSpec", "RunSettings", "build_cells", "stable_seed",
           "FULL", "QUICK"]


@dataclass
class ReplicationResult:
    """What :func:`replicate` did: the rows, the per-cell results, the files and the wall time."""

    rows: list
    cells: list
    results: list
    files: list
    wall_seconds: float


#: Glob patterns of every file :func:`replicate` writes: an existing output folder holding only
#: such names (an earlier run) is replaced as a whole; one holding anything else is refused.
OUTPUT_NAMES = ("results.csv", "results-analytic.csv", "timings.csv", "fig*.png", "REPORT.md")


def _collect_segmentations(cells, results) -> dict:
    from contacthmm.replicate.figures import LABELS

    segs = {}
    for c, r in zip(cells, results):
        seg = r.artifacts.get("segmentation")
        if seg is not None and c.task not in segs:
            seg = dict(seg, title=f"{LABELS[c.model]}, κ = {c.n_modes}, fold {c.fold}")
            segs[c.task] = seg
    return segs


def _write_timings(path: Path, results) -> None:
    from contacthmm.atomic import atomic_open

    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["cell", "seconds"])
        for r in results:
            w.writerow([r.key, f"{r.seconds:.3f}"])


def replicate(tasks=("push", "lift"), out=".", *, quick: bool = False, jobs: int = 1, seed: int = 0,
              scheduler=None, progress: bool = False, init: str = "spectral", spec: GridSpec | None = None,
              command: str = "", max_iter: int = 100, engine: str = "analytic", data_cache=None,
              compare_analytic: bool = True) -> ReplicationResult:
    """Run the replication and write its files into ``out``.

    Parameters
    ----------
    tasks : sequence of {"push", "lift"}
    out : path
        Output folder.  Its parent must exist; the files are written into a fresh temporary
        folder beside it that becomes ``out`` only when everything is written
        (:func:`contacthmm.atomic.staged_folder`), so a run that fails (an unreachable scheduler,
        a full disk) leaves no folder; an existing ``out`` holding only :data:`OUTPUT_NAMES`
        (an earlier run) is replaced as a whole, one holding other files is refused.
    quick : bool
        The reduced grid :data:`~contacthmm.replicate.grid.QUICK` instead of the full one.
    jobs : int
        Local worker processes (joblib/loky); 1 runs serially in this process.
    seed : int
        Run seed (data sets, splits, cells).
    scheduler : str or distributed.Client, optional
        Run on a Dask distributed cluster instead.
    progress : bool
        Show a progress bar on stderr.
    init : str
        EM initialisation of every fit.
    spec : GridSpec, optional
        An explicit grid (overrides ``quick``).
    command : str
        The command line, for the report.
    max_iter : int
        EM iterations per fit.
    engine : {"analytic", "mujoco"}
        The simulator of the data sets.  "mujoco" simulates them first (on ``jobs`` processes) and
        caches them on disk, where the workers find them.
    data_cache : path, optional
        Cache folder of the MuJoCo data sets (default: :mod:`contacthmm.sim.mujoco.cache`).
    compare_analytic : bool, default True
        With the MuJoCo engine, also fit the same cells on the analytic data and show those
        figures beside the MuJoCo ones in the report (``results-analytic.csv``).

    Returns
    -------
    ReplicationResult
    """
    from contacthmm.replicate.figures import write_figures
    from contacthmm.replicate.report import write_report
    from contacthmm.replicate.results import write_csv
    from contacthmm.replicate.runners import run_cells

    from contacthmm.atomic import staged_folder

    t0 = time.perf_counter()
    final = Path(out)
    base = spec if spec is not None else (QUICK if quick else FULL)
    spec = base.with_tasks(tuple(t for t in ("push", "lift") if t in set(tasks))).validate()
    from contacthmm.replicate.grid import ENGINES
    from contacthmm.errors import DataError

    if engine not in ENGINES:
        raise DataError(f"unknown engine {engine!r}; choose among {', '.join(ENGINES)}")
    settings = RunSettings(seed=int(seed), n_samples=spec.n_samples, init=init, max_iter=int(max_iter),
                           engine=engine, data_cache=None if data_cache is None else str(data_cache))
    cells = build_cells(spec)
    analytic_rows = None
    if engine == "mujoco":
        from contacthmm.replicate.run_cell import dataset

        for task in spec.tasks:  # simulated once here, in parallel, and cached for the workers
            dataset(task, settings.seed, engine, data_cache=settings.data_cache, jobs=jobs)
        if compare_analytic:
            base = run_cells(cells, replace(settings, engine="analytic"), jobs=jobs, scheduler=scheduler,
                             progress=progress)
            analytic_rows = [row for r in base for row in r.rows]
    results = run_cells(cells, settings, jobs=jobs, scheduler=scheduler, progress=progress)
    rows = [row for r in results for row in r.rows]
    with staged_folder(final, replaces=OUTPUT_NAMES) as out:
        files = [out / "results.csv", out / "timings.csv"]
        write_csv(rows, files[0])
        _write_timings(files[1], results)
        if analytic_rows is not None:
            files.append(out / "results-analytic.csv")
            write_csv(analytic_rows, files[-1])
        figs = write_figures(rows, _collect_segmentations(cells, results), out, spec.tasks)
        files += figs
        if scheduler is not None:
            runner = f"Dask distributed at {scheduler if isinstance(scheduler, str) else 'a given client'}"
        elif jobs > 1:
            runner = f"joblib (loky), {jobs} processes"
        else:
            runner = "serial, one process"
        wall = time.perf_counter() - t0
        write_report(out / "REPORT.md", rows, results, spec=spec, settings=settings, runner=runner,
                     wall_seconds=wall, command=command or f"contacthmm replicate {'/'.join(spec.tasks)}",
                     figures=figs, analytic_rows=analytic_rows)
        files.append(out / "REPORT.md")
    files = [final / f.relative_to(out) for f in files]
    return ReplicationResult(rows, cells, results, files, time.perf_counter() - t0)
