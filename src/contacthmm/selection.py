"""Choosing the number of modes kappa: cross-validated held-out likelihood, BIC and AIC.

For every kappa in ``modes``:

* **held-out log-likelihood per step** by F-fold cross-validation over trajectories: the
  trajectories (or the groups of a ``meta:`` column, so that all trajectories of a group land in
  the same fold) are shuffled with the run seed and split into F folds of nearly equal size; for
  fold f the model is fitted on the other folds and scores the held-out trajectories,

      x_f = sum_{s in fold f} log p(s) / sum_{s in fold f} N_s            (nats per observed step),

  reported as the mean of x_f over the folds with its standard error sd(x_f) / sqrt(F);
* **BIC** = -2 log L + p log n and **AIC** = -2 log L + 2 p of the fit on all trajectories, with
  p = ``SwitchingModel.n_parameters()`` and n the number of observed trajectory-steps;
* **seconds**: wall time of the fit on all trajectories.

The chosen kappa follows the one-standard-error rule: the smallest kappa whose mean held-out
log-likelihood per step is at least  best - SE(best),  where "best" is the kappa with the highest
mean.

Every fit is a cell run by the replication runners (serial, joblib, Dask;
:mod:`contacthmm.replicate.runners`); a cell's seed is derived from the run seed and the cell's
key by SHA-256 (:func:`contacthmm.replicate.grid.stable_seed`), so the results do not depend on
the runner or the number of workers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from contacthmm.errors import DataError, ModelError
from contacthmm.limits import MAX_FOLDS, MAX_JOBS, MAX_MODES, check_count

#: Column order of ``selection.csv``.
COLUMNS = ("kappa", "heldout_loglik_per_step", "heldout_se", "bic", "aic", "seconds")


@dataclass(frozen=True)
class SelectionCell:
    """One fit: kappa, and the held-out fold (``fold = -1``: the fit on all trajectories)."""

    kappa: int
    fold: int
    cost: float

    @property
    def key(self) -> str:
        return f"kappa{self.kappa}/" + ("full" if self.fold < 0 else f"fold{self.fold}")


@dataclass(frozen=True)
class SelectionSettings:
    """What every cell needs: the data, the folds and the model's hyper-parameters."""

    trajectories: list
    test_folds: list
    model: str
    model_kwargs: dict
    random_state: int


def fit_selection_cell(cell: SelectionCell, settings: SelectionSettings) -> dict:
    """Fit one cell (single-threaded) and score it: the task the runners call."""
    from contacthmm.models.switching import SwitchingModel
    from contacthmm.replicate.grid import stable_seed
    from contacthmm.replicate.run_cell import single_threaded

    trajs = settings.trajectories
    if cell.fold < 0:
        train, test = trajs, []
    else:
        held = set(settings.test_folds[cell.fold].tolist())
        train = [t for i, t in enumerate(trajs) if i not in held]
        test = [trajs[i] for i in sorted(held)]
    seed = stable_seed(settings.random_state, f"select/{settings.model}/{cell.key}")
    with single_threaded():
        t0 = time.perf_counter()
        model = SwitchingModel(settings.model, cell.kappa, random_state=seed, **settings.model_kwargs).fit(train)
        seconds = time.perf_counter() - t0
        out = {"kappa": cell.kappa, "fold": cell.fold, "seconds": seconds}
        if cell.fold < 0:
            out.update(log_likelihood=model.score(train), n_parameters=model.n_parameters(),
                       n_observations=model.n_observations(train))
        else:
            out.update(heldout=model.score(test), heldout_steps=int(sum(t.n_steps for t in test)))
    return out


@dataclass
class SelectionResult:
    """Criteria per kappa and the chosen kappa.

    Attributes
    ----------
    kappas : int array (n,)
    heldout : array (n,)
        Mean held-out log-likelihood per step over the folds.
    heldout_se : array (n,)
        Its standard error.
    heldout_folds : array (n, F)
        Per-fold held-out log-likelihood per step x_f.
    bic, aic, seconds, log_likelihood : arrays (n,)
        Of the fit on all trajectories.
    n_parameters : int array (n,)
    n_observations : int
        BIC's n (observed trajectory-steps).
    chosen : int
        By the one-standard-error rule (module docstring).
    """

    kappas: np.ndarray
    heldout: np.ndarray
    heldout_se: np.ndarray
    heldout_folds: np.ndarray
    bic: np.ndarray
    aic: np.ndarray
    seconds: np.ndarray
    log_likelihood: np.ndarray
    n_parameters: np.ndarray
    n_observations: int
    chosen: int
    model: str = ""
    fold_sizes: list = field(default_factory=list)

    def rows(self) -> list[dict]:
        return [dict(zip(COLUMNS, (int(k), float(h), float(s), float(b), float(a), float(t))))
                for k, h, s, b, a, t in zip(self.kappas, self.heldout, self.heldout_se, self.bic, self.aic,
                                            self.seconds)]

    def table_lines(self) -> list[str]:
        """The table as aligned text (what ``contacthmm select`` prints)."""
        out = [f"{'kappa':>5s} {'heldout_loglik_per_step':>24s} {'heldout_se':>11s} {'bic':>14s} {'aic':>14s} "
               f"{'seconds':>8s}"]
        for r in self.rows():
            out.append(f"{r['kappa']:5d} {r['heldout_loglik_per_step']:24.5f} {r['heldout_se']:11.5f} "
                       f"{r['bic']:14.2f} {r['aic']:14.2f} {r['seconds']:8.2f}")
        return out

    def to_csv(self, path) -> None:
        """``selection.csv``: columns :data:`COLUMNS`, one row per kappa (all-or-nothing)."""
        from contacthmm.atomic import atomic_open

        lines = [",".join(COLUMNS)]
        for r in self.rows():
            lines.append(",".join([str(r["kappa"])] + [repr(r[c]) for c in COLUMNS[1:]]))
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines) + "\n")

    def folds_to_csv(self, path) -> None:
        """Per-fold values: ``kappa,fold,heldout_loglik_per_step``."""
        from contacthmm.atomic import atomic_open

        lines = ["kappa,fold,heldout_loglik_per_step"]
        for k, row in zip(self.kappas, self.heldout_folds):
            lines += [f"{int(k)},{f},{v!r}" for f, v in enumerate(row.tolist())]
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines) + "\n")

    def plot(self):
        """Held-out log-likelihood per step (error bars: one SE) and BIC/AIC against kappa.

        Returns
        -------
        matplotlib.figure.Figure
            Left axes: the held-out curve as an errorbar container, the chosen kappa as a
            vertical line; right axes: one line for BIC, one for AIC.
        """
        from matplotlib.figure import Figure

        fig = Figure(figsize=(9, 3.6), layout="constrained")
        left, right = fig.subplots(1, 2)
        left.errorbar(self.kappas, self.heldout, yerr=self.heldout_se, fmt="o-", capsize=3, label="held-out")
        left.axvline(self.chosen, color="k", ls=":", label=f"chosen kappa = {self.chosen}")
        best = int(np.argmax(self.heldout))
        left.axhline(self.heldout[best] - self.heldout_se[best], color="grey", lw=0.8, ls="--",
                     label="best - 1 SE")
        left.set_xlabel("kappa (modes)")
        left.set_ylabel("held-out log-likelihood per step")
        left.legend(fontsize=8)
        right.plot(self.kappas, self.bic, "s-", label="BIC")
        right.plot(self.kappas, self.aic, "^-", label="AIC")
        right.set_xlabel("kappa (modes)")
        right.set_ylabel("criterion (lower is better)")
        right.legend(fontsize=8)
        for ax in (left, right):
            ax.set_xticks(self.kappas)
        fig.suptitle(f"choosing the number of modes ({self.model}, {self.heldout_folds.shape[1]}-fold CV)",
                     fontsize=10)
        return fig


def one_se_choice(kappas, mean, se) -> int:
    """The smallest kappa whose mean is at least max(mean) - se[argmax(mean)]."""
    kappas, mean, se = np.asarray(kappas), np.asarray(mean, float), np.asarray(se, float)
    best = int(np.argmax(mean))
    ok = mean >= mean[best] - se[best]
    return int(np.min(kappas[ok]))


def make_folds(groups: list, n_folds: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Trajectory indices of each fold: the distinct groups shuffled and split into ``n_folds``
    nearly equal parts (every trajectory of a group in the same fold)."""
    names = list(dict.fromkeys(groups))
    if len(names) < n_folds:
        raise DataError(f"{n_folds} folds need at least {n_folds} trajectories (or groups), got {len(names)}: "
                        "use fewer folds")
    order = rng.permutation(len(names))
    where = {names[g]: f for f, part in enumerate(np.array_split(order, n_folds)) for g in part}
    return [np.flatnonzero([where[g] == f for g in groups]) for f in range(n_folds)]


def _groups_of(trajs, groups) -> list:
    if groups is None:
        return [t.id for t in trajs]
    if isinstance(groups, str):
        if not groups.startswith("meta:"):
            raise DataError(f"groups must name a meta column as 'meta:<name>', got {groups!r}")
        col = groups[len("meta:"):]
        return [t.meta_value(col) for t in trajs]
    g = list(groups)
    if len(g) != len(trajs):
        raise DataError(f"groups has {len(g)} entries for {len(trajs)} trajectories")
    return [str(v) for v in g]


def _modes_list(modes) -> list[int]:
    import itertools

    try:  # distinct kappas from 1 to MAX_MODES: more than MAX_MODES of them is refused unread
        ks = [int(k) for k in itertools.islice(modes, MAX_MODES + 1)]
    except (TypeError, ValueError):
        raise ModelError(f"modes must be a sequence of positive integers, got {modes!r}") from None
    if len(ks) > MAX_MODES:
        raise ModelError(f"modes gives more than {MAX_MODES:,} kappas (the limit on modes is {MAX_MODES:,})")
    if not ks or min(ks) < 1 or len(set(ks)) != len(ks):
        raise ModelError(f"modes must be distinct positive integers, got {ks}")
    if max(ks) > MAX_MODES:
        raise ModelError(f"modes must be integers from 1 to {MAX_MODES:,} (contacthmm's limit), got {max(ks):,}")
    return sorted(ks)


def select_modes(trajectories, model: str = "starhmm-ee", modes=range(1, 8), features=None, folds: int = 5,
                 groups=None, n_jobs: int = 1, scheduler=None, random_state: int = 0, progress: bool = False,
                 **model_kwargs) -> SelectionResult:
    """Cross-validated held-out likelihood, BIC and AIC for every number of modes.

    Parameters
    ----------
    trajectories : TrajectorySet or list of Trajectory
    model : str
        One of the four registry names.
    modes : iterable of int
        The kappas to compare.
    features : str, optional
        Transition features of the STARHMMs.
    folds : int
        Number of cross-validation folds F >= 2 (folds by trajectory).
    groups : None, "meta:<col>" or sequence (S,)
        Keep every trajectory of a group in one fold (e.g. all runs of one object).
    n_jobs : int
        Worker processes (joblib); 1 = serial.  Results do not depend on it.
    scheduler : str or distributed.Client, optional
        Run the fits on a Dask cluster instead.
    random_state : int
        Run seed: the folds and every fit's seed derive from it.
    **model_kwargs
        Passed to :class:`~contacthmm.models.switching.SwitchingModel` (``emission_inputs``,
        ``init``, ``n_init``, ``max_iter``, ``tol``, ...).

    Returns
    -------
    SelectionResult
    """
    from contacthmm.models.registry import check_model_name
    from contacthmm.data.trajectory import trajectory_list
    from contacthmm.replicate.grid import stable_seed
    from contacthmm.replicate.runners import run_cells

    check_model_name(model)
    trajs = trajectory_list(trajectories)
    ks = _modes_list(modes)
    check_count(folds, "folds", MAX_FOLDS, low=2, error=ModelError)
    check_count(n_jobs, "n_jobs", MAX_JOBS, error=ModelError)
    if not isinstance(random_state, (int, np.integer)) or isinstance(random_state, bool) or random_state < 0:
        raise ModelError(f"random_state must be an integer >= 0 (the run seed), got {random_state!r}")
    if features is not None:
        model_kwargs["features"] = features
    test_folds = make_folds(_groups_of(trajs, groups), int(folds),
                            np.random.default_rng(stable_seed(int(random_state), "select/folds")))
    settings = SelectionSettings(trajs, test_folds, model, model_kwargs, int(random_state))
    n_steps = sum(t.n_steps for t in trajs)
    from contacthmm.models.switching import check_fit_size

    check_fit_size(model, max(ks), n_steps)  # before any fold is made or worker started
    cells = [SelectionCell(k, f, float(k * k * n_steps)) for k in ks for f in range(-1, int(folds))]
    results = run_cells(cells, settings, jobs=int(n_jobs), scheduler=scheduler, progress=progress,
                        task=fit_selection_cell)
    by = {(r["kappa"], r["fold"]): r for r in results}
    hf = np.array([[by[k, f]["heldout"] / by[k, f]["heldout_steps"] for f in range(folds)] for k in ks])
    if not np.all(np.isfinite(hf)):
        k, f = np.argwhere(~np.isfinite(hf))[0]
        raise ModelError(f"kappa {ks[k]}, fold {f}: the held-out log-likelihood is not finite (a held-out "
                         "trajectory no mode can explain); check for outliers or use more training data")
    full = [by[k, -1] for k in ks]
    ll = np.array([r["log_likelihood"] for r in full])
    p = np.array([r["n_parameters"] for r in full])
    n = full[0]["n_observations"]
    mean = hf.mean(axis=1)
    se = hf.std(axis=1, ddof=1) / np.sqrt(folds)
    return SelectionResult(
        kappas=np.array(ks), heldout=mean, heldout_se=se, heldout_folds=hf,
        bic=-2 * ll + p * np.log(n), aic=-2 * ll + 2 * p, seconds=np.array([r["seconds"] for r in full]),
        log_likelihood=ll, n_parameters=p, n_observations=int(n), chosen=one_se_choice(ks, mean, se),
        model=model, fold_sizes=[len(f) for f in test_folds])
