"""The Gaussian-HMM file format: versioned JSON, validated field by field (no pickle).

Layout (``version`` 2)::

    {"format": "contacthmm-gaussian-hmm", "version": 2,
     "n_states": K, "n_dims": D,
     "hyperparameters": {"reg_covar", "n_init", "max_iter", "tol", "random_state", "normalize",
                         "init_covariance", "pseudo_count", "covariance_type"},
     "scaler": {"kind": "min-max", "data_min": [D], "scale": [D]},
     "initial": {"kind": "categorical", "n_modes": K, "pseudo_count": c, "pi": [K]},
     "transitions": {"kind": "stationary", "n_modes": K, "pseudo_count": c, "T": [K][K]},
     "emission": {"kind": "gaussian", "n_modes": K, "n_dims": D, "reg_covar": r,
                  "covariance_type": "full" | "diag" | "spherical" | "tied",
                  "means": [K][D], "covariances": [K][D][D]},
     "state_weights": [K],
     "training": {"history": [...], "converged": bool, "n_iter": int, "log_likelihood": float | null}}

Means and covariances are in the scaler's normalised units; the covariances are the full
(K, D, D) matrices for every ``covariance_type`` and must have its structure.  Version 2 added
the two ``covariance_type`` fields; version-1 files, which have neither, are still read and hold
full covariances.
:func:`validate` checks every field (rules and tolerances in :mod:`contacthmm.file_schema`) and
builds the parts; it does not know the model class, so
:meth:`contacthmm.lfd.hmm.GaussianHMM.from_dict` imports this module and not the other way
round (``lfd/hmm.py`` registers the format, with :data:`VERSION` and :data:`READ_VERSIONS`,
in :mod:`contacthmm.model_files`).  Files are written and read by
:func:`contacthmm.model_files.save_model` / :func:`~contacthmm.model_files.load_model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contacthmm.file_schema import Fields
from contacthmm.model_files import HMM_FORMAT
from contacthmm.names import INIT_COVARIANCES

VERSION = 2
#: Every version :func:`validate` reads (1: without the ``covariance_type`` fields).
READ_VERSIONS = (1, 2)


#: The constructor arguments a file records (every one, so loading restates no default).
HYPERPARAMETERS = ("reg_covar", "n_init", "max_iter", "tol", "random_state", "normalize", "init_covariance",
                   "pseudo_count", "covariance_type")

#: Fields of version 2 that a version-1 file does not have (their meaning there: "full").
V1_ABSENT = ("covariance_type",)


def _present(fields: tuple, version: int) -> tuple:
    """The ``fields`` a file of ``version`` holds."""
    return tuple(k for k in fields if version >= 2 or k not in V1_ABSENT)


@dataclass
class HMMFile:
    """What a validated Gaussian-HMM file holds: constructor arguments and fitted state."""

    n_states: int
    n_dims: int
    hyperparameters: dict
    scaler: object
    parts: tuple
    state_weights: np.ndarray
    history: list
    converged: bool
    n_iter: int
    log_likelihood: float | None


def to_dict(model) -> dict:
    """The JSON-ready description of a fitted :class:`~contacthmm.lfd.hmm.GaussianHMM`."""
    initial, transitions, emission = model.parts_
    rs = model.random_state
    return {
        "format": HMM_FORMAT,
        "version": VERSION,
        "n_states": int(initial.n_modes),
        "n_dims": int(model.n_dims_),
        "hyperparameters": {
            "reg_covar": float(model.reg_covar), "n_init": int(model.n_init), "max_iter": int(model.max_iter),
            "tol": float(model.tol), "random_state": int(rs) if isinstance(rs, (int, np.integer)) else None,
            "normalize": bool(model.normalize), "init_covariance": str(model.init_covariance),
            "pseudo_count": float(model.pseudo_count), "covariance_type": str(model.covariance_type),
        },
        "scaler": model.scaler_.to_dict(),
        "initial": initial.to_dict(),
        "transitions": transitions.to_dict(),
        "emission": emission.to_dict(),
        "state_weights": np.asarray(model.state_weights_, float).tolist(),
        "training": {
            "history": [float(v) for v in getattr(model, "history_", [])],
            "converged": bool(getattr(model, "converged_", False)),
            "n_iter": int(getattr(model, "n_iter_", 0)),
            "log_likelihood": (float(model.log_likelihood_) if hasattr(model, "log_likelihood_") else None),
        },
    }


def validate(d, source: str = "model file") -> HMMFile:
    """Check every field of a decoded Gaussian-HMM file and build its parts.

    Raises
    ------
    ModelFileError
        Naming the file, the field path and the rule of the first violation.
    """
    from contacthmm.lfd.normalization import MinMaxScaler
    from contacthmm.parts.covariance import COVARIANCE_TYPES, STRUCTURE_RTOL, covariance_model
    from contacthmm.parts.emission_gaussian import GaussianEmission
    from contacthmm.parts.initial import CategoricalInitial
    from contacthmm.parts.transitions_stationary import StationaryTransitions
    from contacthmm.random_state import SEED_MAX

    f = Fields(source)
    if not isinstance(d, dict) or d.get("format") != HMM_FORMAT:
        found = d.get("format") if isinstance(d, dict) else None
        f.fail("format", f"is {found!r}: this is not a contacthmm Gaussian-HMM file (format {HMM_FORMAT!r})")
    f.object(d, "(top level)", ("format", "version", "n_states", "n_dims", "hyperparameters", "scaler", "initial",
                                "transitions", "emission", "state_weights", "training"))
    version = d["version"]
    if isinstance(version, bool) or version not in READ_VERSIONS:
        f.fail("version", f"model file version {version!r} is not supported (this contacthmm reads versions "
                          f"{', '.join(map(str, READ_VERSIONS))}); upgrade contacthmm or re-save the model")
    K = f.integer(d["n_states"], "n_states", 1)
    D = f.integer(d["n_dims"], "n_dims", 1)

    h = f.object(d["hyperparameters"], "hyperparameters", _present(HYPERPARAMETERS, version))
    f.number(h["reg_covar"], "hyperparameters.reg_covar", 0.0)
    f.integer(h["n_init"], "hyperparameters.n_init", 1)
    f.integer(h["max_iter"], "hyperparameters.max_iter", 0)  # 0: initialise only
    f.number(h["tol"], "hyperparameters.tol", 0.0)
    if h["random_state"] is not None:
        f.integer(h["random_state"], "hyperparameters.random_state", 0, SEED_MAX)
    f.boolean(h["normalize"], "hyperparameters.normalize")
    f.string(h["init_covariance"], "hyperparameters.init_covariance", INIT_COVARIANCES)
    f.number(h["pseudo_count"], "hyperparameters.pseudo_count", 0.0)
    ctype = f.string(h.get("covariance_type", "full"), "hyperparameters.covariance_type", COVARIANCE_TYPES)

    s = f.object(d["scaler"], "scaler", ("kind", "data_min", "scale"))
    f.equal(s["kind"], "scaler.kind", "min-max")
    lo = f.array(s["data_min"], "scaler.data_min", (D,))
    sc = f.array(s["scale"], "scaler.scale", (D,), positive=True)

    i = f.object(d["initial"], "initial", ("kind", "n_modes", "pseudo_count", "pi"))
    f.equal(i["kind"], "initial.kind", "categorical")
    f.equal(i["n_modes"], "initial.n_modes", K)
    f.number(i["pseudo_count"], "initial.pseudo_count", 0.0)
    f.simplex(i["pi"], "initial.pi", (K,))
    t = f.object(d["transitions"], "transitions", ("kind", "n_modes", "pseudo_count", "T"))
    f.equal(t["kind"], "transitions.kind", "stationary")
    f.equal(t["n_modes"], "transitions.n_modes", K)
    f.number(t["pseudo_count"], "transitions.pseudo_count", 0.0)
    f.simplex(t["T"], "transitions.T", (K, K))
    e = f.object(d["emission"], "emission", _present(("kind", "n_modes", "n_dims", "reg_covar", "covariance_type",
                                                      "means", "covariances"), version))
    f.equal(e["kind"], "emission.kind", "gaussian")
    f.equal(e["n_modes"], "emission.n_modes", K)
    f.equal(e["n_dims"], "emission.n_dims", D)
    f.number(e["reg_covar"], "emission.reg_covar", 0.0)
    f.array(e["means"], "emission.means", (K, D))
    f.equal(e.get("covariance_type", "full"), "emission.covariance_type", ctype)
    cov = f.covariances(e["covariances"], "emission.covariances", (K, D, D))
    if not covariance_model(ctype).has_structure(cov, STRUCTURE_RTOL):
        f.fail("emission.covariances", f"must be of covariance_type {ctype!r} (the hyperparameter)")
    w = f.simplex(d["state_weights"], "state_weights", (K,))

    r = f.object(d["training"], "training", ("history", "converged", "n_iter", "log_likelihood"))
    history = f.array(r["history"], "training.history", (None,))
    f.boolean(r["converged"], "training.converged")
    f.integer(r["n_iter"], "training.n_iter", 0)
    ll = f.number(r["log_likelihood"], "training.log_likelihood", nullable=True)

    parts = (CategoricalInitial.from_dict(i), StationaryTransitions.from_dict(t), GaussianEmission.from_dict(e))
    return HMMFile(K, D, {**h, "covariance_type": ctype}, MinMaxScaler(lo, sc), parts, w, history.tolist(),
                   r["converged"], r["n_iter"], ll)
