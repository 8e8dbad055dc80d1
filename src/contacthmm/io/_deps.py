"""The optional readers' libraries, imported when a reader runs (the ``io`` extra)."""

from __future__ import annotations

import importlib

from contacthmm.errors import ContactHMMError
from contacthmm.extras import install_hint

INSTALL_HINT = install_hint("io")


class MissingDependencyError(ContactHMMError, ImportError):
    """A reader needs a package of the ``io`` extra that is not installed."""


def require(module: str, what: str):
    """Import ``module`` or raise :class:`MissingDependencyError` saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise MissingDependencyError(
            f"reading {what} needs the package {top!r}, which is not installed; {INSTALL_HINT}"
        ) from None
