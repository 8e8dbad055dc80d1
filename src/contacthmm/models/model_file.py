"""Save and load fitted switching models as versioned JSON (no pickle).

A model file is one JSON object::

    {"format": "contacthmm-switching-model", "version": 1,
     "model": "starhmm-ee", "n_modes": 3, "hyper": {...},
     "design": {...}, "parts": {"initial": {...}, "transitions": {...}, "emission": {...}},
     "fit": {"log_likelihood": ..., "n_iter": ..., "converged": ..., "history": [...]}}

Loading checks the format name, the version, every field's presence, shape and finiteness,
and that the covariances are positive definite; anything else is a ``ModelFileError``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from contacthmm.atomic import atomic_open
from contacthmm.errors import ContactHMMError, ModelFileError

FORMAT = "contacthmm-switching-model"
VERSION = 1
_HYPER = ("init", "n_init", "max_iter", "tol", "pseudo_count", "transition_l2", "ridge", "covariance_floor_std")


def _clean(value):
    """JSON cannot hold inf/NaN: -inf log probabilities are saved as probabilities (0.0)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ModelFileError("refusing to save a non-finite number in a model file")
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def model_to_dict(model) -> dict:
    model._check_fitted()
    return _clean({
        "format": FORMAT,
        "version": VERSION,
        "model": model.model,
        "n_modes": int(model.n_modes),
        "hyper": {k: getattr(model, k) for k in _HYPER},
        "design": model.design_.to_dict(),
        "parts": {"initial": model.initial_.to_dict(), "transitions": model.transitions_.to_dict(),
                  "emission": model.emission_.to_dict()},
        "fit": {"log_likelihood": float(getattr(model, "log_likelihood_", 0.0)),
                "n_iter": int(model.n_iter_), "converged": bool(model.converged_),
                "history": [float(h) for h in model.history_]},
    })


def save_model(model, path) -> None:
    """Write a fitted SwitchingModel to ``path`` (JSON), all-or-nothing."""
    text = json.dumps(model_to_dict(model), indent=1)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def model_from_dict(d: dict, where: str = "model file"):
    from contacthmm.models.design import Design
    from contacthmm.models.registry import part_class
    from contacthmm.models.switching import SwitchingModel

    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ModelFileError(f"{where}: not a contacthmm switching-model file (format {d.get('format') if isinstance(d, dict) else None!r})")
    if d.get("version") != VERSION:
        raise ModelFileError(f"{where}: model file version {d.get('version')!r} is not supported (this contacthmm reads "
                             f"version {VERSION}); refit the model or use the contacthmm that wrote it")
    try:
        design = Design.from_dict(d["design"])
        parts = d["parts"]
        trans = part_class("transitions", parts["transitions"]["kind"]).from_dict(parts["transitions"])
        ikind = parts["initial"]["kind"]
        if ikind == "shared-initiation":
            initial = part_class("initial", ikind).from_transitions(trans)
        else:
            initial = part_class("initial", ikind).from_dict(parts["initial"])
        emission = part_class("emission", parts["emission"]["kind"]).from_dict(parts["emission"])
        hyper = {k: v for k, v in d.get("hyper", {}).items() if k in _HYPER}
        model = SwitchingModel.from_parts(d["model"], design, initial, trans, emission, **hyper)
    except ModelFileError as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    except (KeyError, TypeError, ValueError, ContactHMMError) as exc:
        raise ModelFileError(f"{where}: malformed model ({type(exc).__name__}: {exc})") from None
    if emission.n_modes != int(d.get("n_modes", -1)) or emission.n_targets != design.n_targets \
            or emission.n_regressors != design.n_regressors:
        raise ModelFileError(f"{where}: the emission's shape does not match the model's modes and design")
    fit = d.get("fit", {})
    model.history_ = [float(h) for h in fit.get("history", [])]
    model.n_iter_ = int(fit.get("n_iter", 0))
    model.converged_ = bool(fit.get("converged", False))
    model.log_likelihood_ = float(fit.get("log_likelihood", float("nan")))
    return model


def load_model(path):
    """Read a SwitchingModel written by :func:`save_model`; validated, else ModelFileError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ModelFileError(f"{path}: not a text (JSON) model file") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    return model_from_dict(d, str(path))
