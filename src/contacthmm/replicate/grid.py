"""The evaluation grid of the ARHMM paper (Section IV) as independent fit cells.

One :class:`Cell` is one model fitted on one cross-validation fold; it produces every metric
that uses that fit (prediction RMSE, the per-horizon curve, mass RMSE, mode shares).  The
paper's experiments are views of these cells:

============  ==============  ===================================================  ======
task          experiment      varied (fixed)                                       figure
============  ==============  ===================================================  ======
push          kappa           kappa 1..7 (n_train 15, mass in the emission)        3a, 4a
push          n_train         n_train 5, 10, ... (kappa 3)                         3b, 4b
push          horizon         prediction step (kappa 3, n_train 15)                3c
push          kappa_no_mass   kappa 1..7, mass left out of the emission            4c
lift          kappa           kappa 1..5 (n_train 15, five candidate masses)       6a, 6b
lift          kappa_mass10    the STARHMMs' fits tested on 10 masses (Mass10)      6a, 6b
============  ==============  ===================================================  ======

The push (kappa 3, n_train 15) fit belongs to the ``kappa``, ``n_train`` and ``horizon``
experiments at once and is fitted once.  Every cell has a seed derived from the run seed and
the cell's key by SHA-256, so a cell's result does not depend on the order in which, or the
process in which, it runs.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

from contacthmm.errors import DataError
from contacthmm.names import MODEL_NAMES as MODELS, STATE_BASED

TASKS = ("push", "lift")

#: Transition features phi of the STARHMMs per task (Sections IV-A and IV-C).
FEATURES = {"push": "box-hand, desired-hand, mass", "lift": "desired-hand, mass"}

#: Folds of the paper's cross-validations (pushing five-fold, lifting one fold per height).
PAPER_FOLDS = {"push": 5, "lift": 4}

#: The simulators a replication can run on.
ENGINES = ("analytic", "mujoco")

#: Training trajectories per fold that the splits allow at most (pushing: 20 positions x 5
#: masses outside the test positions; lifting: the 45 base trajectories of the other heights).
MAX_TRAIN = {"push": 100, "lift": 45}


def stable_seed(run_seed: int, text: str) -> int:
    """A seed in [0, 2**63) from the run seed and a text, by SHA-256 (stable across processes,
    Python versions and machines, unlike ``hash()``)."""
    digest = hashlib.sha256(f"{int(run_seed)}|{text}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


@dataclass(frozen=True)
class Cell:
    """One model fitted on one fold, with the experiments its metrics belong to.

    Attributes
    ----------
    task : {"push", "lift"}
    experiments : tuple of str
        The experiments (see the module table) whose rows this fit produces; not part of the key.
    model : str
        One of :data:`MODELS`.
    n_modes : int
        kappa.
    n_train : int
        Training trajectories (equal numbers per mass setting).
    fold : int
        Index of the cross-validation fold.
    emission_mass : bool
        Whether the mass is a regressor of the emission (False for Fig. 4c).
    horizon : bool
        Also emit the per-horizon prediction RMSE (the ``horizon`` experiment).
    mass10 : bool
        Also evaluate on the Mass10 test set with ten candidate masses (lifting STARHMMs).
    segmentation : bool
        Return the decoded modes of a few test trajectories for the figures.
    """

    task: str
    experiments: tuple
    model: str
    n_modes: int
    n_train: int
    fold: int
    emission_mass: bool = True
    horizon: bool = False
    mass10: bool = False
    segmentation: bool = False

    @property
    def key(self) -> str:
        """Stable identity of the fit, e.g. ``push/starhmm-ee/k3/n15/f0/mass``."""
        return (f"{self.task}/{self.model}/k{self.n_modes}/n{self.n_train}/f{self.fold}/"
                f"{'mass' if self.emission_mass else 'nomass'}")

    def seed(self, run_seed: int) -> int:
        """The cell's own seed (EM initialisation, prediction samples)."""
        return stable_seed(run_seed, self.key)


def split_seed(run_seed: int, task: str, n_train: int) -> int:
    """Seed of the training draws of a (task, n_train) split: shared by every model and kappa so
    that all models are compared on the same training sets."""
    return stable_seed(run_seed, f"split/{task}/n{int(n_train)}")


@dataclass(frozen=True)
class GridSpec:
    """What to run: the grids of Section IV, or a reduced one.

    Attributes
    ----------
    tasks : tuple of {"push", "lift"}
    models : tuple of str
    push_kappas : tuple of int
        kappa of the pushing kappa sweeps (with and without mass in the emission).
    push_sizes : tuple of int
        Training sizes of the pushing training-size sweep.
    push_kappa : int
        The fixed kappa of the training-size sweep and of the horizon curve (paper: 3).
    push_n_train : int
        The fixed training size of the kappa sweeps and of the horizon curve (paper: 15).
    lift_kappas : tuple of int
    lift_n_train : int
        Lifting training size (paper: 15, three per mass setting).
    push_folds, lift_folds : int
        Folds used (the first ones of the paper's splits).
    n_samples : int
        Sampled predictions per test trajectory (paper: 50).
    segmentation_push, segmentation_lift : (model, kappa)
        The fits whose decoded modes are drawn (Fig. 5, Fig. 6c), on fold 0.
    """

    tasks: tuple = TASKS
    models: tuple = MODELS
    push_kappas: tuple = (1, 2, 3, 4, 5, 6, 7)
    push_sizes: tuple = (5, 10, 15, 20, 25, 50, 100)
    push_kappa: int = 3
    push_n_train: int = 15
    lift_kappas: tuple = (1, 2, 3, 4, 5)
    lift_n_train: int = 15
    push_folds: int = PAPER_FOLDS["push"]
    lift_folds: int = PAPER_FOLDS["lift"]
    n_samples: int = 50
    segmentation_push: tuple = ("starhmm-std", 3)
    segmentation_lift: tuple = ("starhmm-ee", 2)

    def validate(self) -> "GridSpec":
        bad = [t for t in self.tasks if t not in TASKS]
        if bad or not self.tasks:
            raise DataError(f"unknown task {bad[0] if bad else '(none)'!r}; choose among {', '.join(TASKS)}")
        bad = [m for m in self.models if m not in MODELS]
        if bad or not self.models:
            raise DataError(f"unknown model {bad[0] if bad else '(none)'!r}; choose among {', '.join(MODELS)}")
        for name in ("push_kappas", "lift_kappas"):
            if not getattr(self, name) or any(int(k) < 1 for k in getattr(self, name)):
                raise DataError(f"{name} must be positive integers, got {getattr(self, name)!r}")
        for n in self.push_sizes + (self.push_n_train,):
            if n < 5 or n % 5 or n > MAX_TRAIN["push"]:
                raise DataError(f"pushing training size {n} is not possible: a multiple of 5 between 5 and "
                                f"{MAX_TRAIN['push']} (equal numbers per mass setting)")
        if self.lift_n_train < 5 or self.lift_n_train % 5 or self.lift_n_train > MAX_TRAIN["lift"]:
            raise DataError(f"lifting training size {self.lift_n_train} is not possible: a multiple of 5 between 5 "
                            f"and {MAX_TRAIN['lift']}")
        if not 1 <= self.push_folds <= PAPER_FOLDS["push"] or not 1 <= self.lift_folds <= PAPER_FOLDS["lift"]:
            raise DataError(f"folds must be 1..{PAPER_FOLDS['push']} (pushing) and 1..{PAPER_FOLDS['lift']} "
                            "(lifting)")
        if self.n_samples < 1:
            raise DataError(f"n_samples must be >= 1, got {self.n_samples}")
        return self

    def with_tasks(self, tasks) -> "GridSpec":
        return replace(self, tasks=tuple(tasks))


#: The full grid (the paper's, with the training sizes that fit the time budget).
FULL = GridSpec()

#: The reduced grid of ``--quick`` (same code path, about a minute on two cores).
QUICK = GridSpec(push_kappas=(1, 3), push_sizes=(5, 15), lift_kappas=(1, 2), push_folds=2, lift_folds=2,
                 n_samples=10)


def build_cells(spec: GridSpec) -> list[Cell]:
    """Every fit cell of the grid, each once, in a fixed order (task, experiment, model, ...)."""
    spec.validate()
    cells: dict[str, Cell] = {}
    order: list[str] = []

    def add(task, experiments, model, k, n, fold, mass=True, **flags):
        experiments = (experiments,) if isinstance(experiments, str) else tuple(experiments)
        c = Cell(task, experiments, model, int(k), int(n), int(fold), bool(mass))
        key = c.key
        if key in cells:
            old = cells[key]
            exps = old.experiments + tuple(e for e in experiments if e not in old.experiments)
            merged = {f: getattr(old, f) or flags.get(f, False) for f in ("horizon", "mass10", "segmentation")}
            cells[key] = replace(old, experiments=exps, **merged)
        else:
            cells[key] = replace(c, **flags)
            order.append(key)

    if "push" in spec.tasks:
        seg_model, seg_k = spec.segmentation_push
        for model in spec.models:
            for k in spec.push_kappas:
                for f in range(spec.push_folds):
                    add("push", "kappa", model, k, spec.push_n_train, f,
                        segmentation=(model, k, f) == (seg_model, seg_k, 0))
            for n in spec.push_sizes:
                for f in range(spec.push_folds):
                    add("push", "n_train", model, spec.push_kappa, n, f)
            for f in range(spec.push_folds):
                add("push", "horizon", model, spec.push_kappa, spec.push_n_train, f, horizon=True)
            for k in spec.push_kappas:
                for f in range(spec.push_folds):
                    add("push", "kappa_no_mass", model, k, spec.push_n_train, f, mass=False)
    if "lift" in spec.tasks:
        seg_model, seg_k = spec.segmentation_lift
        for model in spec.models:
            for k in spec.lift_kappas:
                for f in range(spec.lift_folds):
                    m10 = model in STATE_BASED
                    add("lift", ("kappa", "kappa_mass10") if m10 else "kappa", model, k, spec.lift_n_train, f,
                        mass10=m10, segmentation=(model, k, f) == (seg_model, seg_k, 0))
    return [cells[k] for k in order]


@dataclass(frozen=True)
class RunSettings:
    """Run-wide settings every cell needs (shipped to the workers with the cell).

    Attributes
    ----------
    seed : int
        Run seed: data sets (``push_dataset(seed)``, ``lift_dataset(seed, mass10=True)``),
        split seeds and cell seeds derive from it.
    n_samples : int
        Sampled predictions per test trajectory.
    init : {"spectral", "kmeans", "random"}
        EM initialisation.
    max_iter : int
        EM iterations per fit.
    n_segmentation : int
        Test trajectories whose decoded modes a segmentation cell returns.
    engine : {"analytic", "mujoco"}
        Which simulator makes the data sets: the quasi-static closed forms of :mod:`contacthmm.sim`
        or the MuJoCo scenes of :mod:`contacthmm.sim.mujoco`.
    data_cache : str, optional
        Cache folder of the MuJoCo data sets (None: the default, see
        :mod:`contacthmm.sim.mujoco.cache`); the workers load the data the main process cached.
    """

    seed: int = 0
    n_samples: int = 50
    init: str = "spectral"
    max_iter: int = 100
    n_segmentation: int = 3
    engine: str = "analytic"
    data_cache: str | None = None
