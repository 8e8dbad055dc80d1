"""The on-disk cache of MuJoCo data sets, keyed by seed, parameters and MuJoCo version.

A data set is one ``.npz`` file (:func:`contacthmm.data.npz_format.save_npz`, lossless and
written atomically) named by the SHA-256 of everything that determines it: the task, the seed,
every parameter, the MuJoCo version and :data:`~contacthmm.sim.mujoco.scenes.SCENE_VERSION`.
So replication workers, or a second run, load the simulated data instead of simulating again;
any change of a parameter or of MuJoCo makes a new key.

The folder is, first found: the ``cache_dir`` argument, the environment variable
``CONTACTHMM_CACHE_DIR``, ``$XDG_CACHE_HOME/contacthmm``, ``~/.cache/contacthmm``; the files
live in its ``mujoco`` subfolder.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

from contacthmm.errors import ContactHMMError, ContactHMMWarning

__all__ = ["CACHE_ENV", "default_cache_dir", "cache_key", "cache_path", "load_cached", "store_cached"]

#: Environment variable naming the cache folder.
CACHE_ENV = "CONTACTHMM_CACHE_DIR"


def default_cache_dir() -> Path:
    """The cache folder when none is given (see the module docstring)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "contacthmm"


def cache_key(task: str, params: dict) -> str:
    """SHA-256 (hex, first 24 digits) of the task and its parameters as canonical JSON."""
    text = json.dumps({"task": task, **params}, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def cache_path(task: str, params: dict, cache_dir=None) -> Path:
    """Where the data set of ``task`` with ``params`` is cached."""
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return folder / "mujoco" / f"{task}-{cache_key(task, params)}.npz"


def load_cached(path: Path):
    """The cached TrajectorySet at ``path``, or None when there is none (or it is unreadable)."""
    from contacthmm.data.npz_format import load_npz

    if not path.is_file():
        return None
    try:
        return load_npz(path)
    except (ContactHMMError, OSError, ValueError):
        return None  # a damaged file is simulated again and replaced


def store_cached(data, path: Path) -> bool:
    """Write ``data`` to ``path`` (atomically); warn and return False when the folder is not writable."""
    from contacthmm.data.npz_format import save_npz

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_npz(data, path)
    except (ContactHMMError, OSError) as exc:
        warnings.warn(f"could not cache the simulated data in {path.parent}: {exc}; set {CACHE_ENV} to a "
                      "writable folder", ContactHMMWarning, stacklevel=3)
        return False
    return True
