"""contacthmm: switching contact-mode models for contact-rich robot manipulation.

Heavy submodules are imported lazily so that ``contacthmm --help`` stays fast.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "Trajectory": "contacthmm.data.trajectory",
    "TrajectorySet": "contacthmm.data.trajectory",
    "read_csv": "contacthmm.data.csv_format",
    "write_csv": "contacthmm.data.csv_format",
    "load_npz": "contacthmm.data.npz_format",
    "save_npz": "contacthmm.data.npz_format",
    "SwitchingModel": "contacthmm.models.switching",
    "register_part": "contacthmm.models.registry",
    "FeatureSet": "contacthmm.data.feature_expressions",
    "estimate_mass": "contacthmm.inference.mass",
    "OnlineMassEstimator": "contacthmm.inference.mass",
    "OnlineModeFilter": "contacthmm.inference.mode_filter",
    "predict": "contacthmm.inference.prediction",
    "load_model": "contacthmm.model_files",
    "save_model": "contacthmm.model_files",
    "GaussianHMM": "contacthmm.lfd.hmm",
    "select_modes": "contacthmm.selection",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'contacthmm' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
