"""The switching-model file format: versioned JSON (no pickle), validated field by field.

A model file is one JSON object::

    {"format": "contacthmm-switching-model", "version": 2,
     "model": "starhmm-ee", "n_modes": 3, "hyper": {..., "covariance_type": "full"},
     "design": {...}, "parts": {"initial": {...}, "transitions": {...}, "emission": {...}},
     "fit": {"log_likelihood": ..., "n_iter": ..., "converged": ..., "history": [...]},
     "sample_rate": 2.0}

``sample_rate`` (version 2) is the training data's sample rate in Hz, null when they had no
times.  Version-1 files (without it) are still read, as models that recorded no rate.

:func:`validate` checks every field against the schema (types, shapes, finiteness, probability
simplices, symmetric positive-definite covariances of the ``covariance_type``'s structure, and
that the model name, its parts and the design agree; the two ``covariance_type`` fields (in
``hyper`` and in the emission part) are optional, absent meaning full covariances; the rules
and tolerances are in :mod:`contacthmm.file_schema`); every violation is a
:class:`~contacthmm.errors.ModelFileError` naming the file, the field path and the rule.
Files are written and read by the one pair :func:`contacthmm.model_files.save_model` /
:func:`~contacthmm.model_files.load_model` (re-exported here).
"""

from __future__ import annotations

from contacthmm.errors import ContactHMMError, ModelFileError
from contacthmm.file_schema import Fields
from contacthmm.model_files import SWITCHING_FORMAT as FORMAT

VERSION = 2
#: Every version :func:`validate` reads (1: without ``sample_rate``).
READ_VERSIONS = (1, 2)
_TOP = ("format", "version", "model", "n_modes", "hyper", "design", "parts", "fit")
_HYPER = ("init", "n_init", "max_iter", "tol", "pseudo_count", "transition_l2", "ridge", "covariance_floor_std",
          "covariance_type")

#: Fields a file may leave out (written by a contacthmm without covariance types): absent means
#: "full".
_OPTIONAL = ("covariance_type",)


def _present(fields: tuple, d) -> tuple:
    """``fields`` without the :data:`_OPTIONAL` ones ``d`` does not hold."""
    return tuple(k for k in fields if k not in _OPTIONAL or (isinstance(d, dict) and k in d))

#: The parts each named model is made of: (initial kind, transition kind); the emission is
#: always ``residual-gaussian``.
MODEL_PARTS = {
    "arhmm-massindep": ("categorical", "stationary"),
    "arhmm-massdep": ("mass-dependent", "mass-dependent"),
    "starhmm-std": ("softmax", "softmax"),
    "starhmm-ee": ("shared-initiation", "entry-exit"),
}
_ENTRY_EXIT_SIGNS = "p(eps=1 | mode i, phi) = 1 / (1 + exp(theta_term[i] . phi))"


def model_to_dict(model) -> dict:
    """The JSON-ready description of a fitted :class:`~contacthmm.models.switching.SwitchingModel`."""
    model._check_fitted()
    return {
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
        "sample_rate": None if getattr(model, "sample_rate_", None) is None else float(model.sample_rate_),
    }


def validate(d, source: str = "model file") -> None:
    """Check every field of a decoded switching-model file; a ModelFileError names the first violation."""
    from contacthmm.fitting.initialization import INIT_METHODS
    from contacthmm.models.design import EMISSION_INPUTS
    from contacthmm.models.registry import PART_CLASSES
    from contacthmm.parts.covariance import COVARIANCE_TYPES, STRUCTURE_RTOL, covariance_model

    f = Fields(source)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        found = d.get("format") if isinstance(d, dict) else None
        f.fail("format", f"is {found!r}: this is not a contacthmm switching-model file (format {FORMAT!r})")
    version = d.get("version")
    known = not isinstance(version, bool) and version in READ_VERSIONS
    # another version may have other fields: only the common ones are required before its version is refused
    f.object(d, "(top level)", _TOP + (("sample_rate",) if version == 2 else ()) if known
             else _TOP + tuple(k for k in d if k not in _TOP))
    if not known:
        f.fail("version", f"model file version {version!r} is not supported (this contacthmm reads versions "
                          f"{', '.join(map(str, READ_VERSIONS))}); refit the model or use the contacthmm that wrote it")
    if version >= 2:
        f.number(d["sample_rate"], "sample_rate", positive=True, nullable=True)
    name = f.string(d["model"], "model", tuple(MODEL_PARTS))
    K = f.integer(d["n_modes"], "n_modes", 1)

    h = f.object(d["hyper"], "hyper", _present(_HYPER, d["hyper"]))
    f.string(h["init"], "hyper.init", INIT_METHODS)
    f.integer(h["n_init"], "hyper.n_init", 1)
    f.integer(h["max_iter"], "hyper.max_iter", 0)  # 0: initialise only
    f.number(h["tol"], "hyper.tol", 0.0)
    for k in ("pseudo_count", "transition_l2", "ridge", "covariance_floor_std"):
        f.number(h[k], f"hyper.{k}", 0.0, nullable=True)
    ctype = f.string(h.get("covariance_type", "full"), "hyper.covariance_type", COVARIANCE_TYPES)

    g = f.object(d["design"], "design", ("state_names", "command_names", "action_names", "emission_inputs",
                                         "features"))
    states = f.str_list(g["state_names"], "design.state_names", min_len=1)
    f.str_list(g["command_names"], "design.command_names")
    actions = f.str_list(g["action_names"], "design.action_names")
    inputs = f.str_list(g["emission_inputs"], "design.emission_inputs", EMISSION_INPUTS)
    features = None if g["features"] is None else f.str_list(g["features"], "design.features", min_len=1)
    n_reg = 1 + ("mass" in inputs) + len(actions) * ("actions" in inputs) + len(states) * ("state" in inputs)

    parts = f.object(d["parts"], "parts", ("initial", "transitions", "emission"))
    ikind, tkind = MODEL_PARTS[name]
    for role, kind in (("initial", ikind), ("transitions", tkind), ("emission", "residual-gaussian")):
        part = parts[role]
        if not isinstance(part, dict):
            f.fail(f"parts.{role}", f"must be an object, got {_short(part)}")
        if part.get("kind") != kind:
            found = part.get("kind")
            known = {k for (r, k) in PART_CLASSES if r == role}
            what = f"unknown {role} part kind {found!r}" if found not in known else f"a {found!r} {role} part"
            f.fail(f"parts.{role}.kind", f"{what}, but a {name} model has a {kind!r} {role} part")
    if (features is None) == (name in ("starhmm-std", "starhmm-ee")):
        f.fail("design.features", f"{name} {'needs' if features is None else 'has no'} transition features")
    F = 0 if features is None else len(features)
    _initial(f, parts["initial"], "parts.initial", ikind, K, F)
    _transitions(f, parts["transitions"], "parts.transitions", tkind, K, F)
    if ikind == "mass-dependent" and parts["initial"]["mass_settings"] != parts["transitions"]["mass_settings"]:
        f.fail("parts.transitions.mass_settings", "must equal parts.initial.mass_settings")
    emission_fields = ("kind", "n_modes", "n_targets", "n_regressors", "ridge", "covariance_floor_std",
                       "covariance_type", "A", "Sigma")
    e = f.object(parts["emission"], "parts.emission", _present(emission_fields, parts["emission"]))
    f.equal(e["n_modes"], "parts.emission.n_modes", K)
    f.equal(e["n_targets"], "parts.emission.n_targets", len(states))
    f.equal(e["n_regressors"], "parts.emission.n_regressors", n_reg)
    f.number(e["ridge"], "parts.emission.ridge", 0.0)
    f.number(e["covariance_floor_std"], "parts.emission.covariance_floor_std", 0.0)
    f.array(e["A"], "parts.emission.A", (K, len(states), n_reg))
    f.equal(e.get("covariance_type", "full"), "parts.emission.covariance_type", ctype)
    sigma = f.covariances(e["Sigma"], "parts.emission.Sigma", (K, len(states), len(states)))
    if not covariance_model(ctype).has_structure(sigma, STRUCTURE_RTOL):
        f.fail("parts.emission.Sigma", f"must be of covariance_type {ctype!r} (the hyper-parameter)")

    r = f.object(d["fit"], "fit", ("log_likelihood", "n_iter", "converged", "history"))
    f.number(r["log_likelihood"], "fit.log_likelihood")
    f.integer(r["n_iter"], "fit.n_iter", 0)
    f.boolean(r["converged"], "fit.converged")
    f.array(r["history"], "fit.history", (None,))


def _short(v) -> str:
    return type(v).__name__


def _initial(f: Fields, p: dict, path: str, kind: str, K: int, F: int) -> None:
    if kind == "shared-initiation":  # its parameters are the entry-exit part's initiation
        f.object(p, path, ("kind",))
    elif kind == "categorical":
        f.object(p, path, ("kind", "n_modes", "pseudo_count", "pi"))
        f.equal(p["n_modes"], f"{path}.n_modes", K)
        f.number(p["pseudo_count"], f"{path}.pseudo_count", 0.0)
        f.simplex(p["pi"], f"{path}.pi", (K,))
    elif kind == "mass-dependent":
        f.object(p, path, ("kind", "n_modes", "pseudo_count", "mass_settings", "pi"))
        f.equal(p["n_modes"], f"{path}.n_modes", K)
        f.number(p["pseudo_count"], f"{path}.pseudo_count", 0.0)
        m = f.array(p["mass_settings"], f"{path}.mass_settings", (None,), low=0.0)
        if m.size == 0:
            f.fail(f"{path}.mass_settings", "must hold at least one mass")
        f.increasing(m, f"{path}.mass_settings")
        f.simplex(p["pi"], f"{path}.pi", (m.size, K))
    else:  # softmax
        _standardized(f, p, path, ("theta",), K, F)
        f.array(p["theta"], f"{path}.theta", (K, F + 1))


def _transitions(f: Fields, p: dict, path: str, kind: str, K: int, F: int) -> None:
    if kind == "stationary":
        f.object(p, path, ("kind", "n_modes", "pseudo_count", "T"))
        f.equal(p["n_modes"], f"{path}.n_modes", K)
        f.number(p["pseudo_count"], f"{path}.pseudo_count", 0.0)
        f.simplex(p["T"], f"{path}.T", (K, K))
    elif kind == "mass-dependent":
        f.object(p, path, ("kind", "n_modes", "pseudo_count", "mass_settings", "T"))
        f.equal(p["n_modes"], f"{path}.n_modes", K)
        f.number(p["pseudo_count"], f"{path}.pseudo_count", 0.0)
        m = f.array(p["mass_settings"], f"{path}.mass_settings", (None,), low=0.0)
        f.simplex(p["T"], f"{path}.T", (m.size, K, K))
    elif kind == "softmax":
        _standardized(f, p, path, ("theta",), K, F)
        f.array(p["theta"], f"{path}.theta", (K, K, F + 1))
    else:  # entry-exit
        _standardized(f, p, path, ("sign_convention", "theta_term", "theta_init"), K, F)
        f.equal(p["sign_convention"], f"{path}.sign_convention", _ENTRY_EXIT_SIGNS)
        f.array(p["theta_term"], f"{path}.theta_term", (K, F + 1))
        f.array(p["theta_init"], f"{path}.theta_init", (K, F + 1))


def _standardized(f: Fields, p: dict, path: str, own: tuple, K: int, F: int) -> None:
    f.object(p, path, ("kind", "n_modes", "n_features", "l2", "feature_mean", "feature_scale") + own)
    f.equal(p["n_modes"], f"{path}.n_modes", K)
    f.equal(p["n_features"], f"{path}.n_features", F)
    f.number(p["l2"], f"{path}.l2", 0.0)
    f.array(p["feature_mean"], f"{path}.feature_mean", (F,))
    f.array(p["feature_scale"], f"{path}.feature_scale", (F,), positive=True)


def model_from_dict(d: dict, where: str = "model file"):
    """Rebuild a :class:`~contacthmm.models.switching.SwitchingModel` from a validated model-file dict."""
    from contacthmm.models.design import Design
    from contacthmm.models.registry import part_class
    from contacthmm.models.switching import SwitchingModel

    validate(d, where)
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
        hyper = {**d["hyper"], "covariance_type": d["hyper"].get("covariance_type", "full")}
        model = SwitchingModel.from_parts(d["model"], design, initial, trans, emission, **hyper)
    except ContactHMMError as exc:  # a rule the schema does not state (a part's or the design's own)
        raise ModelFileError(f"{where}: {exc}") from None
    fit = d["fit"]
    model.history_ = [float(h) for h in fit["history"]]
    model.n_iter_ = int(fit["n_iter"])
    model.converged_ = bool(fit["converged"])
    model.log_likelihood_ = float(fit["log_likelihood"])
    rate = d.get("sample_rate")  # absent in version 1
    model.sample_rate_ = None if rate is None else float(rate)
    return model
