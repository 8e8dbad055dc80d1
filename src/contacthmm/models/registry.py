"""The four named models of the ARHMM paper as compositions of an initial-mode and a transition part.

| name              | p(rho_1)                       | p(rho_t+1 | rho_t, ...)                      |
|-------------------|--------------------------------|------------------------------------------|
| arhmm-massindep   | categorical                    | one stationary matrix                    |
| arhmm-massdep     | categorical per mass setting   | one matrix per mass setting              |
| starhmm-std       | softmax on phi_1               | softmax_j(theta_ij . phi_t+1) per row i  |
| starhmm-ee        | shared initiation on phi_1     | termination logistic + shared initiation |

All four share the residual linear-Gaussian emission.
"""

from __future__ import annotations

import importlib

from contacthmm.errors import ModelError, ModelFileError

from contacthmm.names import MODEL_NAMES, STATE_BASED

# part kind (as saved in a model file) -> "module:Class"
PART_CLASSES = {
    ("initial", "categorical"): "contacthmm.parts.initial:CategoricalInitial",
    ("initial", "mass-dependent"): "contacthmm.parts.initial:MassDependentInitial",
    ("initial", "softmax"): "contacthmm.parts.transitions_softmax:SoftmaxInitial",
    ("initial", "shared-initiation"): "contacthmm.parts.transitions_entry_exit:EntryExitInitial",
    ("transitions", "stationary"): "contacthmm.parts.transitions_stationary:StationaryTransitions",
    ("transitions", "mass-dependent"): "contacthmm.parts.transitions_stationary:MassDependentTransitions",
    ("transitions", "softmax"): "contacthmm.parts.transitions_softmax:SoftmaxTransitions",
    ("transitions", "entry-exit"): "contacthmm.parts.transitions_entry_exit:EntryExitTransitions",
    ("emission", "residual-gaussian"): "contacthmm.parts.emission_residual:ResidualGaussianEmission",
    ("emission", "student-t"): "contacthmm.parts.emission_student_t:StudentTResidualEmission",
}


def part_class(role: str, kind: str):
    """The class of a part from its role and kind (as written in model files)."""
    key = (role, kind)
    if key not in PART_CLASSES:
        raise ModelFileError(f"model file: unknown {role} part kind {kind!r}")
    module, cls = PART_CLASSES[key].split(":")
    return getattr(importlib.import_module(module), cls)


def check_model_name(name: str) -> str:
    if name not in MODEL_NAMES:
        raise ModelError(f"unknown model {name!r}; choose among {', '.join(MODEL_NAMES)}")
    return name


def build_mode_parts(name: str, n_modes: int, n_features: int, hyper: dict):
    """(initial part, transition part) of a named model.

    ``hyper`` may hold ``pseudo_count`` (ARHMMs) and ``transition_l2`` (STARHMMs).
    """
    check_model_name(name)
    K = int(n_modes)
    if name in STATE_BASED and n_features < 1:
        raise ModelError(
            f"{name} switches modes on the observed state: give transition features, e.g. "
            "--features 'box-hand,desired-hand,mass'"
        )
    if name == "arhmm-massindep":
        from contacthmm.parts.initial import CategoricalInitial
        from contacthmm.parts.transitions_stationary import StationaryTransitions

        kw = {k: hyper[k] for k in ("pseudo_count",) if hyper.get(k) is not None}
        return CategoricalInitial(K, **kw), StationaryTransitions(K, **kw)
    if name == "arhmm-massdep":
        from contacthmm.parts.initial import MassDependentInitial
        from contacthmm.parts.transitions_stationary import MassDependentTransitions

        kw = {k: hyper[k] for k in ("pseudo_count",) if hyper.get(k) is not None}
        return MassDependentInitial(K, **kw), MassDependentTransitions(K, **kw)
    kw = {"l2": hyper["transition_l2"]} if hyper.get("transition_l2") is not None else {}
    if name == "starhmm-std":
        from contacthmm.parts.transitions_softmax import SoftmaxInitial, SoftmaxTransitions

        return SoftmaxInitial(K, n_features, **kw), SoftmaxTransitions(K, n_features, **kw)
    from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions

    trans = EntryExitTransitions(K, n_features, **kw)
    return EntryExitInitial(trans), trans
