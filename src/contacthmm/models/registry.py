"""The one registry of model parts, and the ARHMM paper's four models as presets over it.

A part is registered once, by role and kind, as a class (:func:`register_part`): the package's
own parts below (one line each) and a user's parts from the user's code.  The kind is the name
a user passes (``SwitchingModel(emission="residual-gaussian")``, ``contacthmm fit --emission``)
and the name a model file records for the part; loading a file looks the kind up here and
never imports or runs anything the file names, so a user's part must be registered by the
user's code before its file loads.

The four presets (Kroemer & Peters 2017, Table I):

| name              | initial: p(rho_1)                        | transitions: p(rho_t+1 \\| rho_t, ...)       |
|-------------------|------------------------------------------|---------------------------------------------|
| arhmm-massindep   | ``categorical``                          | ``stationary``: one matrix                  |
| arhmm-massdep     | ``mass-dependent``: one per mass setting | ``mass-dependent``: one matrix per setting  |
| starhmm-std       | ``softmax`` on phi_1                     | ``softmax``: softmax_j(theta_ij . phi_t+1)   |
| starhmm-ee        | ``shared-initiation`` on phi_1           | ``entry-exit``: termination + initiation    |

and all four the emission ``residual-gaussian``: s_t+1 - s_t ~ N(A_k x_t, Sigma_k).

**How a part is built.**  Every registered class has

* ``kind`` (str), ``hyper_parameters`` (the names of its constructor's keyword
  hyper-parameters, stored as attributes of the same names), ``needs_features`` (bool: it
  reads the transition features phi);
* a constructor that takes the hyper-parameters alone (sizes omitted): a *template*, sized later;
* the classmethod ``build(n_modes, design, **hyper)``: a sized part, its sizes from K and the
  :class:`~contacthmm.models.design.Design` (``n_targets``, ``n_regressors``, ``n_features``);
* optionally ``tied_to = "transitions"``: the part is built from the model's transition part
  (``build(..., transitions=part)``, ``from_dict(d, ..., transitions=part)``), as STARHMM-EE's
  initial part, which evaluates the transition part's initiation softmax.

:func:`build_part` is the one way a part is made from what a user gave: None (the preset's
kind), a kind name, or a part instance used as a template (a fresh part of its class with its
own hyper-parameters; the instance itself is never changed).
"""

from __future__ import annotations

from contacthmm.errors import ModelError
from contacthmm.names import MODEL_NAMES, STATE_BASED  # noqa: F401  (STATE_BASED: the presets that need features)
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.emission_student_t import StudentTResidualEmission
from contacthmm.parts.initial import CategoricalInitial, MassDependentInitial
from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions
from contacthmm.parts.transitions_softmax import SoftmaxInitial, SoftmaxTransitions
from contacthmm.parts.transitions_stationary import MassDependentTransitions, StationaryTransitions

#: The three roles of a switching model's parts, in the order of ``SwitchingModel.parts_``.
ROLES = ("initial", "transitions", "emission")

_PARTS: dict[tuple[str, str], type] = {}

#: What each named model is made of: role -> kind.
PRESETS = {
    "arhmm-massindep": {"initial": "categorical", "transitions": "stationary", "emission": "residual-gaussian"},
    "arhmm-massdep": {"initial": "mass-dependent", "transitions": "mass-dependent", "emission": "residual-gaussian"},
    "starhmm-std": {"initial": "softmax", "transitions": "softmax", "emission": "residual-gaussian"},
    "starhmm-ee": {"initial": "shared-initiation", "transitions": "entry-exit", "emission": "residual-gaussian"},
}

#: ``SwitchingModel``'s own hyper-parameters and where each goes: (the roles whose part receives
#: it, the part's name for it, its value meaning "not given").  A value other than "not given"
#: is passed to every part of those roles that takes it; if none does, it is a ModelError.
MODEL_HYPER = {
    "pseudo_count": (("initial", "transitions"), "pseudo_count", None),
    "transition_l2": (("initial", "transitions"), "l2", None),
    "ridge": (("emission",), "ridge", None),
    "covariance_floor_std": (("emission",), "covariance_floor_std", None),
    "covariance_type": (("emission",), "covariance_type", "full"),
}


def _check_role(role) -> str:
    if role not in ROLES:
        raise ModelError(f"unknown part role {role!r}; the roles are {', '.join(ROLES)}")
    return role


def register_part(role: str, kind: str, cls: type) -> type:
    """Register the part class ``cls`` as the ``kind`` of ``role`` ("initial", "transitions" or
    "emission"); returns ``cls`` (so it also works as a decorator's body).

    The class must have ``kind == kind``, ``hyper_parameters``, ``needs_features`` and the
    classmethods ``build`` and ``from_dict`` (:class:`contacthmm.parts.base.BuildablePart`; the
    module docstring says what they take), besides its role's contract.  Registering the
    same kind again with a class of the same module and name (a script or notebook run twice)
    replaces it; another class under a kind already taken is refused.

    Raises
    ------
    ModelError
        The role is unknown, the class lacks what a part needs, or the kind is taken.
    """
    _check_role(role)
    if not isinstance(kind, str) or not kind:
        raise ModelError(f"a part kind is a non-empty string, got {kind!r}")
    if not isinstance(cls, type):
        raise ModelError(f"register_part takes the part's class, got {type(cls).__name__}")
    if getattr(cls, "kind", None) != kind:
        raise ModelError(f"{cls.__name__}.kind is {getattr(cls, 'kind', None)!r}, but it is registered as {kind!r}: "
                         "the kind is what its to_dict writes and a model file names, so they must agree")
    missing = [a for a in ("hyper_parameters", "needs_features", "build", "from_dict", "to_dict")
               if not hasattr(cls, a)]
    if missing:
        raise ModelError(f"{cls.__name__} cannot be a {role} part: it has no {', '.join(missing)} "
                         "(see contacthmm.models.registry)")
    old = _PARTS.get((role, kind))
    if old is not None and old is not cls and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ModelError(f"the {role} part kind {kind!r} is already registered to {old.__module__}.{old.__qualname__}; "
                         "choose another kind")
    _PARTS[(role, kind)] = cls
    return cls


def part_kinds(role: str) -> tuple[str, ...]:
    """The registered kinds of ``role``, in the order they were registered."""
    _check_role(role)
    return tuple(k for (r, k) in _PARTS if r == role)


def part_class(role: str, kind) -> type:
    """The class registered as ``kind`` of ``role``.

    Raises
    ------
    ModelError
        ``kind`` is not registered (the message names the registered kinds).
    """
    cls = _PARTS.get((_check_role(role), kind)) if isinstance(kind, str) else None
    if cls is None:
        raise ModelError(f"unknown {role} part kind {kind!r}; registered {role} kinds: {', '.join(part_kinds(role))} "
                         "(a part of your own is registered with contacthmm.models.registry.register_part)")
    return cls


def registered_parts() -> list[tuple[str, str, type]]:
    """Every registered (role, kind, class)."""
    return [(r, k, c) for (r, k), c in _PARTS.items()]


def check_model_name(name: str) -> str:
    if name not in MODEL_NAMES:
        raise ModelError(f"unknown model {name!r}; choose among {', '.join(MODEL_NAMES)}")
    return name


def spec_class(role: str, spec, model: str) -> type:
    """The class a part given as ``spec`` (None: the preset ``model``'s, a kind name, or an
    instance of a registered class) is of."""
    if spec is None:
        return part_class(role, PRESETS[check_model_name(model)][role])
    if isinstance(spec, str):
        return part_class(role, spec)
    kind = getattr(spec, "kind", None)
    if isinstance(spec, type) or not isinstance(kind, str):
        raise ModelError(f"{role} must be None, a registered kind ({', '.join(part_kinds(role))}) or a part instance, "
                         f"got {spec!r}")
    if _PARTS.get((role, kind)) is not type(spec):
        raise ModelError(f"the {role} part {type(spec).__name__} (kind {kind!r}) is not registered for the {role} "
                         f"role: register it first, contacthmm.models.registry.register_part({role!r}, {kind!r}, "
                         f"{type(spec).__name__}), so that its model files can be read")
    return type(spec)


def part_hyper(role: str, spec, cls: type, model_hyper: dict) -> dict:
    """The hyper-parameters the part of ``role`` is built with.

    A kind name (or None) takes the model-level ones routed to it by :data:`MODEL_HYPER` (the
    ones it takes; :func:`check_model_hyper` refuses one that no part of its roles takes); an
    instance takes its own.

    Raises
    ------
    ModelError
        A model-level hyper-parameter that the part instance takes is given on the model too.
    """
    own = set(cls.hyper_parameters)
    instance = spec is not None and not isinstance(spec, str)
    out = {}
    for name, (roles, part_name, unset) in MODEL_HYPER.items():
        value = model_hyper.get(name, unset)
        if role not in roles or value == unset or part_name not in own:
            continue
        if instance:
            raise ModelError(f"{name}={value!r} is given on the model, and the {role} part is an instance, which "
                             f"carries its own {part_name}: give it to {type(spec).__name__}(...) instead")
        out[part_name] = value
    if instance:
        out = {h: getattr(spec, h) for h in cls.hyper_parameters}
    return out


def check_model_hyper(classes: dict, model_hyper: dict) -> None:
    """Every model-level hyper-parameter given is taken by one of the parts of its roles."""
    for name, (roles, part_name, unset) in MODEL_HYPER.items():
        value = model_hyper.get(name, unset)
        if value == unset:
            continue
        if not any(part_name in classes[r].hyper_parameters for r in roles):
            kinds = ", ".join(f"{r} {classes[r].kind!r}" for r in roles)
            raise ModelError(f"{name}={value!r} is a hyper-parameter of the {' and '.join(roles)} part"
                             f"{'s' if len(roles) > 1 else ''}, and this model's ({kinds}) do not take it; "
                             f"leave it out")


def build_part(role: str, spec, cls: type, n_modes: int, design, hyper: dict, built: dict):
    """A fresh sized part of ``role``: ``cls.build(n_modes, design, **hyper)``, with the part it
    is tied to (``cls.tied_to``) from ``built``."""
    tied = getattr(cls, "tied_to", None)
    extra = {} if tied is None else {tied: built[tied]}
    return cls.build(int(n_modes), design, **hyper, **extra)


def build_parts(specs: dict, model: str, n_modes: int, design, model_hyper: dict) -> tuple:
    """(initial, transitions, emission), fresh and sized, from the user's ``specs`` (role ->
    None, kind or template instance), the preset ``model`` and the model-level hyper-parameters."""
    classes = {role: spec_class(role, specs.get(role), model) for role in ROLES}
    check_model_hyper(classes, model_hyper)
    built = {}
    # a tied part after the part it is tied to
    for role in sorted(ROLES, key=lambda r: getattr(classes[r], "tied_to", None) is not None):
        spec = specs.get(role)
        built[role] = build_part(role, spec, classes[role], n_modes, design,
                                 part_hyper(role, spec, classes[role], model_hyper), built)
    return tuple(built[role] for role in ROLES)


# -- the package's own parts: one line each ----------------------------------------------------
register_part("initial", "categorical", CategoricalInitial)
register_part("initial", "mass-dependent", MassDependentInitial)
register_part("initial", "softmax", SoftmaxInitial)
register_part("initial", "shared-initiation", EntryExitInitial)
register_part("transitions", "stationary", StationaryTransitions)
register_part("transitions", "mass-dependent", MassDependentTransitions)
register_part("transitions", "softmax", SoftmaxTransitions)
register_part("transitions", "entry-exit", EntryExitTransitions)
register_part("emission", "residual-gaussian", ResidualGaussianEmission)
register_part("emission", "student-t", StudentTResidualEmission)
