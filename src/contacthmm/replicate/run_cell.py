"""One fit cell: build the fold's split, fit the model, evaluate every metric that uses the fit.

A cell re-simulates its data set from the run seed (``push_dataset(seed)`` or
``lift_dataset(seed, mass10=True)``, tens of milliseconds, cached per process; on the MuJoCo
engine it loads the data set the main process cached on disk), so a worker
needs only the :class:`~contacthmm.replicate.grid.Cell` and the
:class:`~contacthmm.replicate.grid.RunSettings`; the result depends on nothing else.

Metrics (``metric`` column of the tidy rows):

- ``prediction_rmse``: sqrt(mean over test trajectories, sampled predictions s = 1..S, steps
  t = 2..N+1 and modelled dimensions d of (s_hat - s)^2), S = ``n_samples`` (Section III-E);
- ``prediction_rmse_by_horizon`` (``horizon`` = h): the same restricted to step h after s_1;
- ``mass_rmse``: sqrt(mean over test trajectories of (m_hat - m)^2), m_hat the MAP among the
  candidate masses with ties averaged (Section III-F);
- ``mass_exact_fraction``: share of test trajectories with |m_hat - m| <= 1e-9 kg;
- ``mode_share_rank{r}``: the r-th largest share of test samples per mode, from the smoothed
  marginals sum_t p(rho_t = k | data) / sum of lengths (Section IV-B's 85.5 % statistic);
- ``mode_purity``: share of test steps whose Viterbi mode's majority simulator mode
  (``meta:mode``) is their own simulator mode (1 = the modes are a refinement of the truth);
- ``em_iterations``, ``em_converged``: what EM did.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from contacthmm.errors import DataError
from contacthmm.replicate.grid import FEATURES, STATE_BASED, Cell, RunSettings, split_seed

#: Columns of the tidy results table, in order.
COLUMNS = ("task", "experiment", "model", "kappa", "n_train", "fold", "emission_mass", "metric", "value", "horizon")

#: An estimate counts as exact when it is this close (kg) to the true mass: the tie rule's
#: average of candidates is exact only up to floating-point rounding.
EXACT_MASS_TOLERANCE = 1e-9

_DATA_CACHE: dict = {}
_SPLIT_CACHE: dict = {}


@dataclass
class CellResult:
    """What one cell returns.

    Attributes
    ----------
    key : str
        The cell's key.
    rows : list of dict
        Tidy rows (keys :data:`COLUMNS`), deterministic given the cell and the settings.
    seconds : float
        Wall time of the cell (not part of the rows: it varies between runs).
    artifacts : dict
        ``"segmentation"``: decoded modes of a few test trajectories (segmentation cells only).
    """

    key: str
    rows: list
    seconds: float
    artifacts: dict = field(default_factory=dict)


def dataset(task: str, seed: int, engine: str = "analytic", *, data_cache=None, jobs: int = 1):
    """The task's simulated data set for a run seed (cached per process).

    ``engine`` "mujoco" simulates on MuJoCo (:mod:`contacthmm.sim.mujoco`, ``jobs`` processes)
    or loads the data set from its disk cache (folder ``data_cache``, None for the default).
    """
    key = (task, int(seed), engine)
    if key not in _DATA_CACHE:
        if engine == "analytic":
            from contacthmm import sim
            opts = {}
        elif engine == "mujoco":
            from contacthmm.sim import mujoco as sim
            opts = {"jobs": jobs, "cache": True if data_cache is None else data_cache}
        else:
            raise DataError(f"unknown engine {engine!r}; choose analytic or mujoco")
        if task == "push":
            _DATA_CACHE[key] = sim.push_dataset(int(seed), **opts)
        elif task == "lift":
            _DATA_CACHE[key] = sim.lift_dataset(int(seed), mass10=True, **opts)
        else:
            raise DataError(f"unknown task {task!r}; choose push or lift")
    return _DATA_CACHE[key]


def fold_split(task: str, n_train: int, fold: int, seed: int, engine: str = "analytic", data_cache=None):
    """(train, test, test_mass10) of one fold; ``test_mass10`` is None for pushing.

    The lifting Mass10 test set adds the Mass10 trajectories of the test height; its training
    set is the main evaluation's (checked).
    """
    key = (task, int(n_train), int(seed), engine)
    if key not in _SPLIT_CACHE:
        from contacthmm.sim import lift_cv_splits, push_cv_splits

        data = dataset(task, seed, engine, data_cache=data_cache)
        s = split_seed(seed, task, n_train)
        if task == "push":
            _SPLIT_CACHE[key] = [(tr, te, None) for tr, te in push_cv_splits(data, n_train, s)]
        else:
            base = lift_cv_splits(data, n_train, s, test_mass10=False)
            m10 = lift_cv_splits(data, n_train, s, test_mass10=True)
            for (tr, _), (tr10, _) in zip(base, m10):
                if tr.ids != tr10.ids:
                    raise DataError("lift_cv_splits gave different training sets with and without Mass10; the "
                                    "Mass10 evaluation must reuse the main training sets")
            _SPLIT_CACHE[key] = [(tr, te, te10) for (tr, te), (_, te10) in zip(base, m10)]
    folds = _SPLIT_CACHE[key]
    if not 0 <= fold < len(folds):
        raise DataError(f"fold {fold} does not exist: the {task} split has {len(folds)} folds")
    return folds[fold]


def build_model(cell: Cell, settings: RunSettings):
    """The unfitted SwitchingModel of a cell."""
    from contacthmm.models.switching import SwitchingModel

    inputs = ("mass", "actions") if cell.emission_mass else ("actions",)
    return SwitchingModel(cell.model, cell.n_modes, features=FEATURES[cell.task] if cell.model in STATE_BASED else None,
                          emission_inputs=inputs, init=settings.init, max_iter=settings.max_iter,
                          random_state=cell.seed(settings.seed))


def mode_shares(marginals: list) -> np.ndarray:
    """Shares of samples per mode, largest first: sort_desc(sum_t gamma_t / T), (K,)."""
    g = np.vstack(marginals)
    return np.sort(g.sum(axis=0) / g.shape[0])[::-1]


def mode_purity(paths: list, truths: list) -> float:
    """sum_k max_j #{t : path_t = k, truth_t = j} / #steps over all trajectories."""
    path = np.concatenate(paths)
    truth = np.concatenate(truths)
    total = 0
    for k in np.unique(path):
        _, counts = np.unique(truth[path == k], return_counts=True)
        total += counts.max()
    return float(total / len(path))


def _true_modes(traj) -> np.ndarray:
    # meta:mode holds the mode of the step from row t to t+1; the model has one mode per step
    return np.asarray(traj.meta["mode"][: traj.n_steps])


def _segmentation_picks(test, n: int) -> list:
    """A few test trajectories spanning the masses: the lightest, the heaviest and between."""
    masses = sorted({t.mass for t in test})
    want = [masses[int(round(i))] for i in np.linspace(0, len(masses) - 1, min(n, len(masses)))]
    picks = []
    for m in want:
        same = [t for t in test if t.mass == m]
        picks.append(same[len(same) // 2])
    return picks


def _segmentation(model, trajs) -> dict:
    paths = model.decode(trajs)
    marg = model.predict_proba(trajs)
    return {
        "ids": [t.id for t in trajs],
        "mass": [float(t.mass) for t in trajs],
        "state_names": list(trajs[0].state_names),
        "command_names": list(trajs[0].command_names),
        "states": [t.states.copy() for t in trajs],
        "commands": [t.commands.copy() for t in trajs],
        "viterbi": [np.asarray(p) for p in paths],
        "marginals": [np.asarray(m) for m in marg],
        "true_modes": [_true_modes(t) for t in trajs],
    }


def _evaluate(model, test, candidates, n_samples: int, pred_seed: int, with_horizon: bool) -> list:
    """Metric rows (metric, value, horizon) of a fitted model on one test set."""
    from contacthmm.inference.mass import estimate_mass
    from contacthmm.inference.prediction import predict, prediction_rmse, rmse_by_horizon

    trajs = list(test)
    preds = predict(model, trajs, n_samples, random_state=pred_seed)
    out = [("prediction_rmse", prediction_rmse(preds, trajs), None)]
    if with_horizon:
        out += [("prediction_rmse_by_horizon", float(v), h + 1) for h, v in enumerate(rmse_by_horizon(preds, trajs))]
    est = estimate_mass(model, trajs, candidates)
    out.append(("mass_rmse", est.rmse, None))
    out.append(("mass_exact_fraction", float(np.mean(np.abs(est.mass_map - est.mass_true) <= EXACT_MASS_TOLERANCE)), None))
    return out


@contextlib.contextmanager
def single_threaded():
    """Run the block with one numba thread and one BLAS/OpenMP thread, then restore.

    Worker processes run one cell each at a time; letting every cell also start threads would
    oversubscribe the cores (joblib with n_jobs = cores)."""
    import numba
    from threadpoolctl import threadpool_limits

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        numba.set_num_threads(before)


def run_cell(cell: Cell, settings: RunSettings) -> CellResult:
    """Fit and evaluate one cell; returns its tidy rows.

    Parameters
    ----------
    cell : Cell
    settings : RunSettings

    Returns
    -------
    CellResult
        Rows for every experiment in ``cell.experiments``: the same fit's metrics repeated per
        experiment so that each experiment's rows are complete on their own; the per-horizon
        rows only under ``horizon``, the Mass10 rows under ``kappa_mass10``.
    """
    t0 = time.perf_counter()
    train, test, test10 = fold_split(cell.task, cell.n_train, cell.fold, settings.seed, settings.engine,
                                     settings.data_cache)
    with warnings.catch_warnings():
        # a fit that stops at max_iter is recorded in the results (em_converged), not warned
        # about once per cell; a decreasing objective still warns
        from contacthmm.fitting.em import ConvergenceWarning

        warnings.filterwarnings("ignore", message="EM stopped at max_iter", category=ConvergenceWarning)
        model = build_model(cell, settings).fit(train)
    seed = cell.seed(settings.seed)
    rng = np.random.default_rng(seed)
    pred_seed, pred_seed10 = (int(s) for s in rng.integers(2**63 - 1, size=2))
    base_masses = sorted({t.mass for t in train})
    metrics = _evaluate(model, test, base_masses, settings.n_samples, pred_seed, cell.horizon)

    post_test = list(test)
    shares = mode_shares(model.predict_proba(post_test))
    purity = mode_purity(model.decode(post_test), [_true_modes(t) for t in post_test])
    common = [(f"mode_share_rank{r + 1}", float(v), None) for r, v in enumerate(shares)]
    common += [("mode_purity", purity, None), ("em_iterations", float(model.n_iter_), None),
               ("em_converged", float(bool(model.converged_)), None)]

    per_exp = {}
    for exp in cell.experiments:
        if exp == "horizon":
            per_exp[exp] = [m for m in metrics if m[0] == "prediction_rmse_by_horizon"]
        elif exp == "kappa_mass10":
            continue
        else:
            per_exp[exp] = [m for m in metrics if m[0] != "prediction_rmse_by_horizon"] + common
    if cell.mass10:
        if test10 is None:
            raise DataError(f"cell {cell.key}: a Mass10 evaluation needs the lifting data set")
        masses10 = sorted({t.mass for t in test10})
        m10 = _evaluate(model, test10, masses10, settings.n_samples, pred_seed10, False)
        per_exp["kappa_mass10"] = m10
    rows = []
    for exp in cell.experiments:
        for metric, value, horizon in per_exp.get(exp, []):
            rows.append({"task": cell.task, "experiment": exp, "model": cell.model, "kappa": cell.n_modes,
                         "n_train": cell.n_train, "fold": cell.fold, "emission_mass": cell.emission_mass,
                         "metric": metric, "value": float(value), "horizon": horizon})
    artifacts = {}
    if cell.segmentation:
        artifacts["segmentation"] = _segmentation(model, _segmentation_picks(list(test), settings.n_segmentation))
    return CellResult(cell.key, rows, time.perf_counter() - t0, artifacts)


def run_cell_task(cell: Cell, settings: RunSettings) -> CellResult:
    """:func:`run_cell` single-threaded: the function every runner calls (serial, joblib, Dask)."""
    with single_threaded():
        return run_cell(cell, settings)
