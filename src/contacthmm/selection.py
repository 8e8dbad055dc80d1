"""Choosing the number of modes kappa: held-out likelihood, BIC, AIC, held-out mass and prediction error.

For every kappa in ``modes``:

* **held-out log-likelihood per step** by F-fold cross-validation over trajectories: the
  trajectories (or the groups of a ``meta:`` column, so that all trajectories of a group land in
  the same fold) are shuffled with the run seed and split into F folds of nearly equal size; for
  fold f the model is fitted on the other folds and scores the held-out trajectories,

      x_f = sum_{s in fold f} log p(s) / sum_{s in fold f} N_s            (nats per observed step),

  reported as the mean of x_f over the folds with its standard error sd(x_f) / sqrt(F);
* **held-out mass RMSE** (``criterion="mass-rmse"``): on the same folds, the MAP mass of every
  held-out trajectory among the candidate masses (:func:`contacthmm.inference.mass.estimate_mass`;
  by default the distinct masses of the fold's training trajectories, as the ARHMM paper's
  evaluation does) and r_f = sqrt(mean over the fold of (m_hat - m)^2);
* **held-out prediction RMSE** (``criterion="prediction-rmse"``): trajectories sampled from each
  held-out trajectory's s_1, mass and actions (:func:`contacthmm.inference.prediction.predict`,
  ``n_samples`` each) and r_f = :func:`~contacthmm.inference.prediction.prediction_rmse` over the
  fold; both RMSEs are reported as the mean of r_f over the folds with its standard error;
* **BIC** = -2 log L + p log n and **AIC** = -2 log L + 2 p of the fit on all trajectories, with
  p = ``SwitchingModel.n_parameters()`` and n the number of observed trajectory-steps;
* **seconds**: wall time of the fit on all trajectories.

The chosen kappa depends on ``criterion``:

* ``"loglik"`` (the default): the one-standard-error rule, the smallest kappa whose mean held-out
  log-likelihood per step is at least  best - SE(best),  "best" the kappa with the highest mean;
* ``"mass-rmse"``, ``"prediction-rmse"``: the same rule on the error, the smallest kappa whose
  mean RMSE is at most  best + SE(best),  "best" the kappa with the lowest mean;
* ``"bic"``, ``"aic"``: the kappa with the lowest value.

A chosen kappa at the largest kappa tried (or at the smallest, when that is above 1) may lie at
the edge of a range too narrow: :class:`KappaAtEdgeWarning` says so and suggests widening it.

Every fit is a cell run by the replication runners (serial, joblib, Dask;
:mod:`contacthmm.replicate.runners`); a cell's seed is derived from the run seed and the cell's
key by SHA-256 (:func:`contacthmm.replicate.grid.stable_seed`), so the results do not depend on
the runner or the number of workers.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from contacthmm.errors import ContactHMMWarning, DataError, ModelError
from contacthmm.limits import MAX_FOLDS, MAX_JOBS, MAX_MODES, check_count

#: The criteria ``criterion`` (and ``contacthmm select --criterion``) accepts.
CRITERIA = ("loglik", "bic", "aic", "mass-rmse", "prediction-rmse")

#: Column order of ``selection.csv`` (the held-out RMSE columns follow when computed).
COLUMNS = ("kappa", "heldout_loglik_per_step", "heldout_se", "bic", "aic", "seconds")

#: The held-out error columns of each RMSE criterion: (mean, standard error).
RMSE_COLUMNS = {"mass-rmse": ("heldout_mass_rmse", "heldout_mass_rmse_se"),
                "prediction-rmse": ("heldout_prediction_rmse", "heldout_prediction_rmse_se")}

#: Sampled predictions per held-out trajectory for ``criterion="prediction-rmse"`` (fewer than
#: the paper's 50: the fold's RMSE pools every step of every sample, so 20 already fix it to a
#: few per cent of the differences between kappas).
DEFAULT_SELECTION_SAMPLES = 20


#: Relative tolerance of the one-standard-error rule's comparison (:func:`one_se_choice`): rounding
#: of the fold sums only, far below any difference between two kappas' means.
ONE_SE_RTOL = 1e-12


class KappaAtEdgeWarning(ContactHMMWarning):
    """The chosen kappa is the largest kappa tried (or the smallest, above 1): widen the range."""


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
    """What every cell needs: the data, the folds, the model's hyper-parameters and the held-out
    errors to compute (``metrics``: names of :data:`RMSE_COLUMNS`)."""

    trajectories: list
    test_folds: list
    model: str
    model_kwargs: dict
    random_state: int
    metrics: tuple = ()
    candidates: tuple | None = None
    n_samples: int = DEFAULT_SELECTION_SAMPLES


def _heldout_errors(model, train, test, settings: SelectionSettings, seed: int) -> dict:
    """The held-out mass and prediction RMSE of one fold (those asked for in ``settings.metrics``)."""
    out = {}
    if "mass-rmse" in settings.metrics:
        from contacthmm.inference.mass import estimate_mass

        cands = settings.candidates
        if cands is None:  # the paper's evaluation: the mass settings the model was trained on
            cands = sorted({float(t.mass) for t in train})
        out["mass-rmse"] = estimate_mass(model, test, cands).rmse
    if "prediction-rmse" in settings.metrics:
        from contacthmm.inference.prediction import predict, prediction_rmse

        preds = predict(model, test, settings.n_samples, random_state=seed)
        out["prediction-rmse"] = prediction_rmse(preds, test)
    return out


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
            out["errors"] = _heldout_errors(model, train, test, settings,
                                            stable_seed(settings.random_state,
                                                        f"select/{settings.model}/{cell.key}/predict"))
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
        By ``criterion``'s rule (module docstring).
    criterion : str
        One of :data:`CRITERIA`.
    heldout_errors : dict name -> (mean (n,), se (n,), folds (n, F))
        The held-out RMSEs computed (``"mass-rmse"`` in kg, ``"prediction-rmse"`` in the
        state's units): the criterion's and those of ``report``.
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
    criterion: str = "loglik"
    heldout_errors: dict = field(default_factory=dict)

    @property
    def columns(self) -> tuple:
        """The columns of :meth:`rows` and ``selection.csv``."""
        return COLUMNS + tuple(c for name in RMSE_COLUMNS if name in self.heldout_errors
                               for c in RMSE_COLUMNS[name])

    def rows(self) -> list[dict]:
        out = []
        for i, k in enumerate(self.kappas):
            r = dict(zip(COLUMNS, (int(k), float(self.heldout[i]), float(self.heldout_se[i]), float(self.bic[i]),
                                   float(self.aic[i]), float(self.seconds[i]))))
            for name, (mean, se, _) in self.heldout_errors.items():
                c_mean, c_se = RMSE_COLUMNS[name]
                r[c_mean], r[c_se] = float(mean[i]), float(se[i])
            out.append({c: r[c] for c in self.columns})
        return out

    def table_lines(self) -> list[str]:
        """The table as aligned text (what ``contacthmm select`` prints)."""
        extra = [c for c in self.columns if c not in COLUMNS]
        out = [f"{'kappa':>5s} {'heldout_loglik_per_step':>24s} {'heldout_se':>11s} {'bic':>14s} {'aic':>14s} "
               f"{'seconds':>8s}" + "".join(f" {c:>{max(len(c), 10)}s}" for c in extra)]
        for r in self.rows():
            out.append(f"{r['kappa']:5d} {r['heldout_loglik_per_step']:24.5f} {r['heldout_se']:11.5f} "
                       f"{r['bic']:14.2f} {r['aic']:14.2f} {r['seconds']:8.2f}"
                       + "".join(f" {r[c]:{max(len(c), 10)}.5f}" for c in extra))
        return out

    def to_csv(self, path) -> None:
        """``selection.csv``: columns :attr:`columns`, one row per kappa (all-or-nothing)."""
        from contacthmm.atomic import atomic_open

        cols = self.columns
        lines = [",".join(cols)]
        for r in self.rows():
            lines.append(",".join([str(r["kappa"])] + [repr(r[c]) for c in cols[1:]]))
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines) + "\n")

    def folds_to_csv(self, path) -> None:
        """Per-fold values: ``kappa,fold,heldout_loglik_per_step`` (+ the held-out RMSEs computed)."""
        from contacthmm.atomic import atomic_open

        names = [n for n in RMSE_COLUMNS if n in self.heldout_errors]
        lines = [",".join(["kappa", "fold", "heldout_loglik_per_step"] + [RMSE_COLUMNS[n][0] for n in names])]
        for i, (k, row) in enumerate(zip(self.kappas, self.heldout_folds)):
            for f, v in enumerate(row.tolist()):
                vals = [repr(v)] + [repr(float(self.heldout_errors[n][2][i, f])) for n in names]
                lines.append(",".join([str(int(k)), str(f)] + vals))
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines) + "\n")

    def plot(self):
        """Held-out log-likelihood per step (error bars: one SE), BIC/AIC and the held-out RMSEs against kappa.

        Returns
        -------
        matplotlib.figure.Figure
            First axes: the held-out curve as an errorbar container; second: one line for BIC,
            one for AIC; then, in a second row, one axes per held-out RMSE computed (an errorbar
            container; prediction errors in the states' unit, metres in the data format).  The
            chosen kappa is a vertical dotted line on the axes of the criterion.
        """
        from matplotlib.figure import Figure

        names = [n for n in RMSE_COLUMNS if n in self.heldout_errors]
        rows = 1 if not names else 2  # the error panels in a second row
        fig = Figure(figsize=(9, 3.6 * rows), layout="constrained")
        axes = list(fig.subplots(rows, 2).ravel())
        if len(names) == 1:
            fig.delaxes(axes.pop())
        left, right = axes[0], axes[1]
        left.errorbar(self.kappas, self.heldout, yerr=self.heldout_se, fmt="o-", capsize=3, label="held-out")
        best = int(np.argmax(self.heldout))
        left.axhline(self.heldout[best] - self.heldout_se[best], color="grey", lw=0.8, ls="--",
                     label="best - 1 SE")
        left.set_ylabel("held-out log-likelihood per step")
        right.plot(self.kappas, self.bic, "s-", label="BIC")
        right.plot(self.kappas, self.aic, "^-", label="AIC")
        right.set_ylabel("criterion (lower is better)")
        where = {"loglik": left, "bic": right, "aic": right}
        for ax, name in zip(axes[2:], names):
            mean, se, _ = self.heldout_errors[name]
            ax.errorbar(self.kappas, mean, yerr=se, fmt="o-", capsize=3, label="held-out")
            b = int(np.argmin(mean))
            ax.axhline(mean[b] + se[b], color="grey", lw=0.8, ls="--", label="best + 1 SE")
            ax.set_ylabel("held-out mass RMSE (kg)" if name == "mass-rmse" else "held-out prediction RMSE (m)")
            where[name] = ax
        where[self.criterion].axvline(self.chosen, color="k", ls=":",
                                      label=f"chosen kappa = {self.chosen} ({self.criterion})")
        for ax in axes:
            ax.set_xlabel("kappa (modes)")
            ax.set_xticks(self.kappas)
            ax.legend(fontsize=8)
        fig.suptitle(f"choosing the number of modes ({self.model}, {self.heldout_folds.shape[1]}-fold CV)",
                     fontsize=10)
        return fig


def one_se_choice(kappas, mean, se) -> int:
    """The smallest kappa whose mean is at least max(mean) - se[argmax(mean)].

    A mean that equals the threshold up to :data:`ONE_SE_RTOL` counts as reaching it: a mass
    RMSE takes few distinct values (the fraction of wrong candidates), and a mean that equals
    best - SE in exact arithmetic must not fall either side by the rounding of the sums.
    """
    kappas, mean, se = np.asarray(kappas), np.asarray(mean, float), np.asarray(se, float)
    best = int(np.argmax(mean))
    threshold = mean[best] - se[best]
    ok = mean >= threshold - ONE_SE_RTOL * max(abs(threshold), abs(mean[best]))
    return int(np.min(kappas[ok]))


def choose_kappa(result: SelectionResult, criterion: str) -> int:
    """The kappa ``criterion`` chooses from ``result`` (the rules of the module docstring)."""
    if criterion == "loglik":
        return one_se_choice(result.kappas, result.heldout, result.heldout_se)
    if criterion in ("bic", "aic"):
        return int(result.kappas[int(np.argmin(getattr(result, criterion)))])
    if criterion not in result.heldout_errors:
        raise ModelError(f"the held-out {criterion} was not computed: run select_modes with criterion={criterion!r}")
    mean, se, _ = result.heldout_errors[criterion]
    return one_se_choice(result.kappas, -np.asarray(mean), se)  # lower error is better


def edge_message(kappas, chosen: int, criterion: str) -> str | None:
    """What to say when ``chosen`` sits at an end of the kappas tried that could be widened, else None.

    Kappa 1 is the smallest possible number of modes, so a choice of 1 is never at an edge.
    """
    ks = sorted(int(k) for k in kappas)
    if len(ks) < 2:
        return None
    if chosen == ks[-1]:
        hint = "" if criterion in RMSE_COLUMNS else (
            "; the held-out likelihood and BIC/AIC often keep improving with every extra mode (extra linear modes "
            "fit the noise): the task's error (mass-rmse, prediction-rmse) may choose fewer")
        return (f"{criterion} chose kappa {chosen}, the largest kappa tried ({ks[0]}-{ks[-1]}): the best may lie "
                f"above it; widen the range (e.g. kappas {ks[0]}-{ks[-1] + 2}){hint}")
    if chosen == ks[0] and chosen > 1:
        return (f"{criterion} chose kappa {chosen}, the smallest kappa tried ({ks[0]}-{ks[-1]}): the best may lie "
                f"below it; widen the range (e.g. kappas 1-{ks[-1]})")
    return None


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


def _check_criterion(criterion, report, trajs, masses, n_samples):
    """The held-out errors to compute and the candidate masses (None: each fold's training masses)."""
    if criterion not in CRITERIA:
        raise ModelError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    report = [report] if isinstance(report, str) else list(report)
    bad = [r for r in report if r not in RMSE_COLUMNS]
    if bad:
        raise ModelError(f"report takes held-out errors among {', '.join(RMSE_COLUMNS)}, got {bad[0]!r}")
    metrics = tuple(n for n in RMSE_COLUMNS if n == criterion or n in report)
    if not isinstance(n_samples, (int, np.integer)) or isinstance(n_samples, bool) or n_samples < 1:
        raise ModelError(f"n_samples must be a positive integer, got {n_samples!r}")
    unknown = [t.id for t in trajs if t.mass is None]
    if unknown and "mass-rmse" in metrics:
        raise DataError(f"the held-out mass RMSE needs the true mass of every trajectory; {unknown[0]!r}"
                        f"{f' and {len(unknown) - 1} more' if len(unknown) > 1 else ''} have none: give "
                        "the masses (a mass column) or choose by loglik or prediction-rmse")
    if masses is None:
        return metrics, None
    c = np.asarray(masses, float).ravel()
    if c.size == 0 or np.any(~np.isfinite(c)) or np.any(c < 0) or len(set(c.tolist())) != c.size:
        raise DataError(f"masses must be distinct, finite and non-negative candidate masses (kg), got {masses!r}")
    return metrics, tuple(float(v) for v in c)


def select_modes(trajectories, model: str = "starhmm-ee", modes=range(1, 8), features=None, folds: int = 5,
                 groups=None, n_jobs: int = 1, scheduler=None, random_state: int = 0, progress: bool = False,
                 criterion: str = "loglik", report=(), masses=None, n_samples: int = DEFAULT_SELECTION_SAMPLES,
                 **model_kwargs) -> SelectionResult:
    """Cross-validated held-out likelihood (or held-out mass or prediction error), BIC and AIC for
    every number of modes, and the kappa the criterion chooses.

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
    random_state : int or numpy RandomState
        Run seed: the folds, every fit's seed and the prediction samples derive from it (a
        RandomState gives one seed, drawn from it).
    criterion : {"loglik", "bic", "aic", "mass-rmse", "prediction-rmse"}
        What chooses kappa (module docstring).  ``"mass-rmse"`` needs every trajectory's mass.
    report : sequence of {"mass-rmse", "prediction-rmse"}
        Held-out errors to compute as well, to compare what each criterion would choose
        (:func:`choose_kappa`); the criterion's own is always computed.
    masses : sequence of float, optional
        Candidate masses (kg) of ``"mass-rmse"``; default: each fold's distinct training masses.
    n_samples : int
        Sampled predictions per held-out trajectory of ``"prediction-rmse"``.
    **model_kwargs
        Passed to :class:`~contacthmm.models.switching.SwitchingModel` (``emission_inputs``,
        ``init``, ``n_init``, ``max_iter``, ``tol``, ...).

    Returns
    -------
    SelectionResult

    Warns
    -----
    KappaAtEdgeWarning
        The chosen kappa is the largest kappa tried, or the smallest when that is above 1.
    """
    from contacthmm.models.registry import check_model_name
    from contacthmm.data.trajectory import trajectory_list
    from contacthmm.replicate.grid import stable_seed
    from contacthmm.random_state import SEED_MAX, check_random_state
    from contacthmm.replicate.runners import run_cells

    check_model_name(model)
    trajs = trajectory_list(trajectories)
    ks = _modes_list(modes)
    check_count(folds, "folds", MAX_FOLDS, low=2, error=ModelError)
    check_count(n_jobs, "n_jobs", MAX_JOBS, error=ModelError)
    if isinstance(random_state, np.random.RandomState):   # scikit-learn's convention: draw the run seed
        random_state = int(check_random_state(random_state).integers(SEED_MAX))
    if not isinstance(random_state, (int, np.integer)) or isinstance(random_state, bool) or random_state < 0:
        raise ModelError(f"random_state must be an integer >= 0 (the run seed), got {random_state!r}")
    metrics, candidates = _check_criterion(criterion, report, trajs, masses, n_samples)
    if features is not None:
        model_kwargs["features"] = features
    test_folds = make_folds(_groups_of(trajs, groups), int(folds),
                            np.random.default_rng(stable_seed(int(random_state), "select/folds")))
    settings = SelectionSettings(trajs, test_folds, model, model_kwargs, int(random_state), metrics, candidates,
                                 int(n_samples))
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
    errors = {}
    for name in metrics:
        ef = np.array([[by[k, f]["errors"][name] for f in range(folds)] for k in ks])
        errors[name] = (ef.mean(axis=1), ef.std(axis=1, ddof=1) / np.sqrt(folds), ef)
    full = [by[k, -1] for k in ks]
    ll = np.array([r["log_likelihood"] for r in full])
    p = np.array([r["n_parameters"] for r in full])
    n = full[0]["n_observations"]
    mean = hf.mean(axis=1)
    se = hf.std(axis=1, ddof=1) / np.sqrt(folds)
    res = SelectionResult(
        kappas=np.array(ks), heldout=mean, heldout_se=se, heldout_folds=hf,
        bic=-2 * ll + p * np.log(n), aic=-2 * ll + 2 * p, seconds=np.array([r["seconds"] for r in full]),
        log_likelihood=ll, n_parameters=p, n_observations=int(n), chosen=0,
        model=model, fold_sizes=[len(f) for f in test_folds], criterion=criterion, heldout_errors=errors)
    res.chosen = choose_kappa(res, criterion)
    msg = edge_message(ks, res.chosen, criterion)
    if msg is not None:
        warnings.warn(msg, KappaAtEdgeWarning, stacklevel=2)
    return res
