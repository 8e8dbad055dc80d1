"""The switching-model file format: versioned JSON (no pickle), validated field by field.

A model file is one JSON object::

    {"format": "contacthmm-switching-model", "version": 2,
     "model": "starhmm-ee", "n_modes": 3, "hyper": {..., "covariance_type": "full"},
     "design": {...}, "parts": {"initial": {...}, "transitions": {...}, "emission": {...}},
     "fit": {"log_likelihood": ..., "n_iter": ..., "converged": ..., "history": [...]},
     "sample_rate": 2.0}

``sample_rate`` (version 2) is the training data's sample rate in Hz, null when they had no
times.  Version-1 files (without it) are still read, as models that recorded no rate.

Every part records its ``kind`` and its own fields, which the part's class checks in its
``from_dict`` (the class registered for the kind, :mod:`contacthmm.models.registry`; a kind
not registered is refused with one line, and nothing the file names is ever imported).  A
model whose parts are not all its preset's records what it was given for them in ``hyper``:
``"initial"``, ``"transitions"``, ``"emission"``, each a kind or, for a part instance given to
the constructor, ``{"kind": ..., <its hyper-parameters>}``; absent (every file of a preset)
means the preset's part.  This module checks the top level, the design and what ties the
parts together: the parts' kinds are those the model says, every part's ``n_modes`` is the
model's, ``n_features`` the design's features, the emission's ``n_targets`` and
``n_regressors`` the design's, features present exactly when a part reads them, the two
``covariance_type`` fields (in ``hyper`` and in the emission part; optional, absent meaning
full) equal, and mass settings equal across the parts.  Every violation is a
:class:`~contacthmm.errors.ModelFileError` naming the file, the field path and the rule (the
rules and tolerances are in :mod:`contacthmm.file_schema`).  Files are written and read by
the one pair :func:`contacthmm.model_files.save_model` / :func:`~contacthmm.model_files.load_model`
(re-exported here).
"""

from __future__ import annotations

from contacthmm.errors import ContactHMMError, ModelFileError
from contacthmm.file_schema import Fields
from contacthmm.model_files import SWITCHING_FORMAT as FORMAT
from contacthmm.model_files import load_model, save_model  # noqa: F401  (the one pair, for old imports)

VERSION = 2
#: Every version :func:`model_from_dict` reads (1: without ``sample_rate``).
READ_VERSIONS = (1, 2)
_TOP = ("format", "version", "model", "n_modes", "hyper", "design", "parts", "fit")
_HYPER = ("init", "n_init", "max_iter", "tol", "pseudo_count", "transition_l2", "ridge", "covariance_floor_std",
          "covariance_type")
_ROLES = ("initial", "transitions", "emission")

#: Fields of ``hyper`` a file may leave out: ``covariance_type`` (written by a contacthmm
#: without covariance types: "full") and the three parts (the preset's part).
_OPTIONAL = ("covariance_type",) + _ROLES

#: The part fields, by role, that are sizes of the model or of its design.
_SIZES = {"initial": ("n_modes", "n_features"), "transitions": ("n_modes", "n_features"),
          "emission": ("n_modes", "n_targets", "n_regressors")}


def _present(fields: tuple, d) -> tuple:
    """``fields`` without the :data:`_OPTIONAL` ones ``d`` does not hold."""
    return tuple(k for k in fields if k not in _OPTIONAL or (isinstance(d, dict) and k in d))


def _spec_to_json(spec):
    """What the constructor was given for a part, as the file's ``hyper.<role>``."""
    if spec is None or isinstance(spec, str):
        return spec
    return {"kind": spec.kind, **{h: getattr(spec, h) for h in type(spec).hyper_parameters}}


def model_to_dict(model) -> dict:
    """The JSON-ready description of a fitted :class:`~contacthmm.models.switching.SwitchingModel`."""
    model._check_fitted()
    hyper = {k: getattr(model, k) for k in _HYPER}
    for role in _ROLES:  # only what is not the preset's: a preset's file is as it always was
        spec = getattr(model, role, None)
        if spec is not None:
            hyper[role] = _spec_to_json(spec)
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": model.model,
        "n_modes": int(model.n_modes),
        "hyper": hyper,
        "design": model.design_.to_dict(),
        "parts": {"initial": model.initial_.to_dict(), "transitions": model.transitions_.to_dict(),
                  "emission": model.emission_.to_dict()},
        "fit": {"log_likelihood": float(getattr(model, "log_likelihood_", 0.0)),
                "n_iter": int(model.n_iter_), "converged": bool(model.converged_),
                "history": [float(h) for h in model.history_]},
        "sample_rate": None if getattr(model, "sample_rate_", None) is None else float(model.sample_rate_),
    }


def _top(f: Fields, d) -> int:
    """The top level's keys and version; returns the version."""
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
    return version


def _hyper(f: Fields, d: dict) -> dict:
    from contacthmm.fitting.initialization import INIT_METHODS
    from contacthmm.parts.covariance import COVARIANCE_TYPES

    h = f.object(d["hyper"], "hyper", _present(_HYPER + _ROLES, d["hyper"]))
    f.string(h["init"], "hyper.init", INIT_METHODS)
    f.integer(h["n_init"], "hyper.n_init", 1)
    f.integer(h["max_iter"], "hyper.max_iter", 0)  # 0: initialise only
    f.number(h["tol"], "hyper.tol", 0.0)
    for k in ("pseudo_count", "transition_l2", "ridge", "covariance_floor_std"):
        f.number(h[k], f"hyper.{k}", 0.0, nullable=True)
    f.string(h.get("covariance_type", "full"), "hyper.covariance_type", COVARIANCE_TYPES)
    return h


def _part_class(f: Fields, role: str, kind, path: str):
    from contacthmm.models.registry import part_class

    try:
        return part_class(role, kind)
    except ContactHMMError as exc:  # one line naming the registered kinds
        f.fail(path, str(exc))


def _kinds(f: Fields, name: str, h: dict, parts: dict) -> dict:
    """role -> (the part's class, what the constructor was given for it), checked against the
    kinds the parts record."""
    from contacthmm.models.registry import PRESETS

    out = {}
    for role in _ROLES:
        spec, path = h.get(role), f"hyper.{role}"
        if isinstance(spec, dict):
            f.object(spec, path, ("kind",) + tuple(k for k in spec if k != "kind"))
            f.string(spec["kind"], f"{path}.kind")
            expected = spec["kind"]
        elif spec is not None:
            expected = f.string(spec, path)
        else:
            expected = PRESETS[name][role]
        cls = _part_class(f, role, expected, path if spec is not None else f"parts.{role}.kind")
        if isinstance(spec, dict):
            keys = ("kind",) + tuple(cls.hyper_parameters)
            f.object(spec, path, keys)
        part = parts[role]
        if not isinstance(part, dict):
            f.fail(f"parts.{role}", f"must be an object, got {_short(part)}")
        found = part.get("kind")
        if found != expected:
            _part_class(f, role, found, f"parts.{role}.kind")  # an unknown kind is named as such
            whose = f"a {name} model has" if spec is None else f"hyper.{role} says"
            f.fail(f"parts.{role}.kind", f"a {found!r} {role} part, but {whose} a {expected!r} {role} part")
        out[role] = (cls, spec)
    return out


def _design(f: Fields, d: dict):
    from contacthmm.models.design import EMISSION_INPUTS

    g = f.object(d["design"], "design", ("state_names", "command_names", "action_names", "emission_inputs",
                                         "features"))
    states = f.str_list(g["state_names"], "design.state_names", min_len=1)
    f.str_list(g["command_names"], "design.command_names")
    actions = f.str_list(g["action_names"], "design.action_names")
    inputs = f.str_list(g["emission_inputs"], "design.emission_inputs", EMISSION_INPUTS)
    features = None if g["features"] is None else f.str_list(g["features"], "design.features", min_len=1)
    n_reg = 1 + ("mass" in inputs) + len(actions) * ("actions" in inputs) + len(states) * ("state" in inputs)
    return {"n_targets": len(states), "n_regressors": n_reg, "n_features": 0 if features is None else len(features)}, \
        features is not None


def _fit(f: Fields, d: dict) -> dict:
    r = f.object(d["fit"], "fit", ("log_likelihood", "n_iter", "converged", "history"))
    f.number(r["log_likelihood"], "fit.log_likelihood")
    f.integer(r["n_iter"], "fit.n_iter", 0)
    f.boolean(r["converged"], "fit.converged")
    f.array(r["history"], "fit.history", (None,))
    return r


def model_from_dict(d, where: str, cls):
    """The model of class ``cls`` (:class:`~contacthmm.models.switching.SwitchingModel`) a
    decoded model-file dict describes; a ModelFileError names the first violation."""
    from contacthmm.models.design import Design
    from contacthmm.models.registry import MODEL_NAMES

    f = Fields(where)
    _top(f, d)
    name = f.string(d["model"], "model", MODEL_NAMES)
    K = f.integer(d["n_modes"], "n_modes", 1)
    h = _hyper(f, d)
    sizes, has_features = _design(f, d)
    sizes["n_modes"] = K
    parts = f.object(d["parts"], "parts", _ROLES)
    kinds = _kinds(f, name, h, parts)
    readers = [f"{role} {c.kind!r}" for role, (c, _) in kinds.items() if getattr(c, "needs_features", False)]
    if has_features != bool(readers):
        f.fail("design.features", f"{name} needs transition features (its {', '.join(readers)} part)" if readers
               else f"{name} has no transition features (no part of it reads them)")
    ctype = h.get("covariance_type", "full")
    e = parts["emission"]
    if "covariance_type" in kinds["emission"][0].hyper_parameters and not isinstance(kinds["emission"][1], dict):
        f.equal(e.get("covariance_type", "full"), "parts.emission.covariance_type", ctype)
    for role in _ROLES:  # the model's sizes before each part reads its arrays by its own
        for k in _SIZES[role]:
            if k in parts[role]:
                f.equal(parts[role][k], f"parts.{role}.{k}", sizes[k])
    try:
        built = {}
        for role in sorted(_ROLES, key=lambda r: getattr(kinds[r][0], "tied_to", None) is not None):
            part_cls = kinds[role][0]
            tied = getattr(part_cls, "tied_to", None)
            extra = {} if tied is None else {tied: built[tied]}
            built[role] = part_cls.from_dict(parts[role], f, f"parts.{role}", **extra)
        masses = {role: p.mass_settings_ for role, p in built.items() if hasattr(p, "mass_settings_")}
        if len(masses) > 1:
            first, *others = masses
            for role in others:
                if masses[role].shape != masses[first].shape or (masses[role] != masses[first]).any():
                    f.fail(f"parts.{role}.mass_settings", f"must equal parts.{first}.mass_settings")
        for role, (part_cls, spec) in kinds.items():  # a template's hyper-parameters are the part's own
            if isinstance(spec, dict):
                for k in part_cls.hyper_parameters:
                    if spec[k] != getattr(built[role], k):
                        f.fail(f"hyper.{role}.{k}", f"must equal the {role} part's {k} "
                                                    f"({getattr(built[role], k)!r}), got {spec[k]!r}")
        hyper = {k: h[k] for k in _HYPER if k in h}
        hyper["covariance_type"] = ctype
        for role, (part_cls, spec) in kinds.items():
            if isinstance(spec, dict):
                hyper[role] = part_cls(**{k: spec[k] for k in part_cls.hyper_parameters})
            elif spec is not None:
                hyper[role] = spec
        design = Design.from_dict(d["design"])
        model = cls.from_parts(name, design, built["initial"], built["transitions"], built["emission"], **hyper)
    except ContactHMMError as exc:  # a rule the schema does not state (a part's or the design's own)
        message = str(exc)
        raise ModelFileError(message if message.startswith(f"{where}: ") else f"{where}: {message}") from None
    fit = _fit(f, d)
    model.history_ = [float(h) for h in fit["history"]]
    model.n_iter_ = int(fit["n_iter"])
    model.converged_ = bool(fit["converged"])
    model.log_likelihood_ = float(fit["log_likelihood"])
    rate = d.get("sample_rate")  # absent in version 1
    model.sample_rate_ = None if rate is None else float(rate)
    return model


def _short(v) -> str:
    return type(v).__name__
