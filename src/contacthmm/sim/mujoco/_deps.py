"""The ``mujoco`` package, imported only when a MuJoCo simulation runs (the ``mujoco`` extra)."""

from __future__ import annotations

import importlib

from contacthmm.errors import ContactHMMError

INSTALL_HINT = "pip install 'contacthmm[mujoco]' (or pip install mujoco)"


class MujocoMissingError(ContactHMMError, ImportError):
    """The MuJoCo engine was asked for but the ``mujoco`` package is not installed."""


def require_mujoco():
    """The ``mujoco`` module, or :class:`MujocoMissingError` saying how to install it."""
    try:
        return importlib.import_module("mujoco")
    except ImportError:
        raise MujocoMissingError(
            f"the MuJoCo engine needs the package 'mujoco', which is not installed; {INSTALL_HINT}"
        ) from None


def mujoco_version() -> str:
    """The installed MuJoCo version (recorded in every simulated trajectory's ``meta:mujoco``)."""
    return str(require_mujoco().__version__)
