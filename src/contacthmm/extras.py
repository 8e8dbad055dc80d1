"""How to install an optional extra, said so that it works from a package index and from a clone.

``pip install 'contacthmm[io]'`` asks an index for contacthmm; in a clone of the repository the
same extra is ``pip install '.[io]'`` (the folder holding ``pyproject.toml``).  Every hint names
both (stdlib only: the command line's error paths import it).
"""

from __future__ import annotations


def install_hint(extra: str) -> str:
    """The install command of an extra, from an index and from a clone."""
    return f"pip install 'contacthmm[{extra}]' (from a clone of the repository: pip install '.[{extra}]')"
