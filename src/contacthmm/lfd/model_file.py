"""Gaussian-HMM model files: versioned JSON, validated on load, written all-or-nothing.

Layout (``version`` 1)::

    {"format": "contacthmm-gaussian-hmm", "version": 1,
     "n_states": K, "n_dims": D,
     "hyperparameters": {"reg_covar", "n_init", "max_iter", "tol", "random_state", "normalize",
                         "init_covariance", "pseudo_count"},
     "scaler": {"kind": "min-max", "data_min": [D], "scale": [D]},
     "initial": {"kind": "categorical", "pi": [K], ...},
     "transitions": {"kind": "stationary", "T": [K][K], ...},
     "emission": {"kind": "gaussian", "means": [K][D], "covariances": [K][D][D], ...},
     "state_weights": [K],
     "training": {"history": [...], "converged": bool, "n_iter": int, "log_likelihood": float | null}}

Means and covariances are in the scaler's normalised units.  No pickle.
"""

from __future__ import annotations

import json
import os

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.errors import ContactHMMError, ModelFileError
from contacthmm.parts.base import as_array

FORMAT = "contacthmm-gaussian-hmm"
VERSION = 1

#: pi, the rows of A and the state weights must sum to 1 within this in a model file.
FILE_PROBABILITY_ATOL = 1e-6


def to_dict(model) -> dict:
    """The JSON-ready description of a fitted :class:`~contacthmm.lfd.hmm.GaussianHMM`."""
    initial, transitions, emission = model.parts_
    rs = model.random_state
    return {
        "format": FORMAT,
        "version": VERSION,
        "n_states": int(initial.n_modes),
        "n_dims": int(model.n_dims_),
        "hyperparameters": {
            "reg_covar": float(model.reg_covar), "n_init": int(model.n_init), "max_iter": int(model.max_iter),
            "tol": float(model.tol), "random_state": int(rs) if isinstance(rs, (int, np.integer)) else None,
            "normalize": bool(model.normalize), "init_covariance": str(model.init_covariance),
            "pseudo_count": float(model.pseudo_count),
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


def save_hmm(model, path) -> None:
    """Write ``model`` to ``path`` as JSON (the old file survives if writing fails)."""
    d = to_dict(model)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        json.dump(d, fh, indent=1, allow_nan=False)
        fh.write("\n")


def _probabilities(arr: np.ndarray, what: str) -> None:
    if np.any(arr < 0) or np.any(np.abs(arr.sum(axis=-1) - 1.0) > FILE_PROBABILITY_ATOL):
        raise ModelFileError(f"model file: {what} must be non-negative and sum to 1 (per row)")


def _int_field(d: dict, key: str) -> int:
    v = d.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ModelFileError(f"model file: field {key!r} must be a positive integer, got {v!r}")
    return v


def from_dict(d: dict, source: str = "model file"):
    """Rebuild a :class:`~contacthmm.lfd.hmm.GaussianHMM` from :func:`to_dict`'s output, validating it."""
    from contacthmm.lfd.hmm import GaussianHMM
    from contacthmm.lfd.normalization import MinMaxScaler
    from contacthmm.parts.emission_gaussian import GaussianEmission
    from contacthmm.parts.initial import CategoricalInitial
    from contacthmm.parts.transitions_stationary import StationaryTransitions

    if not isinstance(d, dict):
        raise ModelFileError(f"{source}: not a JSON object")
    if d.get("format") != FORMAT:
        raise ModelFileError(f"{source}: format is {d.get('format')!r}, expected {FORMAT!r} "
                             "(is this a Gaussian-HMM file written by contacthmm?)")
    if d.get("version") != VERSION:
        raise ModelFileError(f"{source}: version {d.get('version')!r} is not supported (this contacthmm reads "
                             f"version {VERSION}); upgrade contacthmm or re-save the model")
    K = _int_field(d, "n_states")
    D = _int_field(d, "n_dims")
    for role, kind in (("initial", "categorical"), ("transitions", "stationary"), ("emission", "gaussian")):
        part = d.get(role)
        if not isinstance(part, dict) or part.get("kind") != kind:
            raise ModelFileError(f"{source}: the {role} part must be an object of kind {kind!r}")
        if part.get("n_modes") != K:
            raise ModelFileError(f"{source}: the {role} part has {part.get('n_modes')!r} states, the model {K}")
    if d["emission"].get("n_dims") != D:
        raise ModelFileError(f"{source}: the emission has {d['emission'].get('n_dims')!r} dimensions, the model {D}")
    hyper = d.get("hyperparameters")
    if not isinstance(hyper, dict):
        raise ModelFileError(f"{source}: missing object 'hyperparameters'")
    pi = as_array(d["initial"], "pi", (K,), "initial part")
    T = as_array(d["transitions"], "T", (K, K), "transition part")
    w = as_array(d, "state_weights", (K,), source)
    _probabilities(pi, "pi")
    _probabilities(T, "the rows of the transition matrix")
    _probabilities(w, "state_weights")
    try:
        emission = GaussianEmission.from_dict(d["emission"])
        scaler = MinMaxScaler.from_dict(d.get("scaler") or {}, D)
        initial = CategoricalInitial.from_dict(d["initial"])
        transitions = StationaryTransitions.from_dict(d["transitions"])
        model = GaussianHMM(
            K, reg_covar=float(hyper.get("reg_covar", emission.reg_covar)), n_init=int(hyper.get("n_init", 1)),
            max_iter=int(hyper.get("max_iter", 100)), tol=float(hyper.get("tol", 1e-4)),
            random_state=hyper.get("random_state"), normalize=bool(hyper.get("normalize", True)),
            init_covariance=str(hyper.get("init_covariance", "kmeans")),
            pseudo_count=float(hyper.get("pseudo_count", 0.0)),
        )
        model._check_params()
    except ModelFileError:
        raise
    except (ContactHMMError, KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    model._parts = (initial, transitions, emission)
    model.scaler_ = scaler
    model.n_dims_ = D
    model.state_weights_ = w
    tr = d.get("training") or {}
    model.history_ = [float(v) for v in tr.get("history", [])]
    model.converged_ = bool(tr.get("converged", False))
    model.n_iter_ = int(tr.get("n_iter", 0))
    if tr.get("log_likelihood") is not None:
        model.log_likelihood_ = float(tr["log_likelihood"])
    return model


def load_hmm(path):
    """Read and validate a Gaussian-HMM model file.

    Raises
    ------
    ModelFileError
        If the file is missing, not JSON, of another format or version, or holds parameters of
        wrong shapes, probabilities that do not sum to 1, or covariances that are not positive
        definite.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise ModelFileError(f"model file {path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"model file {path} is not valid JSON ({exc})") from None
    return from_dict(d, f"model file {path}")
