"""One ``save_model`` / ``load_model`` pair over one registry of model-file formats.

A model file is versioned JSON (never a pickle) whose ``format`` field says what it holds.
Each format is registered once, by the module of the model class it holds, with
:func:`register_format`: the format string (the class's ``file_format`` attribute), the
version it writes, the versions it reads, the class, and its reader (the class's
``from_dict(d, source)``, which validates every field).  Writing is the model's ``to_dict()``.
The package's formats (their versions: :func:`registered_formats`, ``docs/safety.md``):

=================================  ==========================================================
``format``                         model class (registered in its module)
=================================  ==========================================================
``contacthmm-switching-model``     :class:`contacthmm.models.switching.SwitchingModel`
``contacthmm-gaussian-hmm``        :class:`contacthmm.lfd.hmm.GaussianHMM`
``contacthmm-lfd-policy``          :class:`contacthmm.lfd.policy_file.LfDPolicy`
=================================  ==========================================================

A model file never names code to import: its ``format`` is only looked up in the registry.
The package's own formats register when their class's module is imported; a file of one of
them read before that imports the module named for it in :data:`BUILTIN_MODULES` (a fixed
table of this package's modules, written here, never taken from a file).  Any other format
must have been registered by the program before its file is loaded, else the file is refused.

This module sits at the bottom of the package (it imports only ``errors`` and, when a file is
read or written, ``file_schema``): the model modules import it to register, never the other
way round.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from contacthmm.errors import ModelError, ModelFileError

SWITCHING_FORMAT = "contacthmm-switching-model"
HMM_FORMAT = "contacthmm-gaussian-hmm"
POLICY_FORMAT = "contacthmm-lfd-policy"

#: The module of this package that registers each of the package's formats, imported by
#: :func:`load_model` for a file whose format is not registered yet.
BUILTIN_MODULES = {SWITCHING_FORMAT: "contacthmm.models.switching",
                   HMM_FORMAT: "contacthmm.lfd.hmm",
                   POLICY_FORMAT: "contacthmm.lfd.policy_file"}


@dataclass(frozen=True)
class FileFormat:
    """One registered model-file format.

    Attributes
    ----------
    format : str
        The file's ``format`` field.
    version : int
        The version :meth:`model_class.to_dict` writes.
    read_versions : tuple of int
        Every version the reader accepts.
    model_class : type
        The class a file of this format loads as.
    reader : callable ``(d, source) -> model``
        Validates a decoded file and builds the model (``model_class.from_dict``).
    holds : str
        What such a file holds, in words, for messages ("a Gaussian HMM of ...").
    """

    format: str
    version: int
    read_versions: tuple
    model_class: type
    reader: Callable
    holds: str


_REGISTRY: dict[str, FileFormat] = {}


def register_format(model_class: type, *, version: int, read_versions, holds: str) -> FileFormat:
    """Register the file format of ``model_class`` (its ``file_format`` attribute).

    The class must have a method ``to_dict()`` returning the file's JSON-ready dict (with
    ``format`` and ``version``) and a classmethod ``from_dict(d, source)`` that validates a
    decoded file and returns the model.  Registering the same class again (a re-imported
    module) replaces its entry; another class claiming a registered format is refused.

    Raises
    ------
    ModelError
        No ``file_format`` string, no ``to_dict`` / ``from_dict``, ``version`` not among
        ``read_versions``, or the format already belongs to another class.
    """
    fmt = getattr(model_class, "file_format", None)
    name = getattr(model_class, "__qualname__", repr(model_class))
    if not isinstance(fmt, str) or not fmt:
        raise ModelError(f"cannot register {name}: it needs a class attribute file_format, the string its "
                         "files carry in their 'format' field")
    for method in ("to_dict", "from_dict"):
        if not callable(getattr(model_class, method, None)):
            raise ModelError(f"cannot register {name}: a model class with a file format needs {method}()")
    read_versions = tuple(read_versions)
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in read_versions) or version not in read_versions:
        raise ModelError(f"cannot register {name}: version {version!r} must be one of the integer read_versions "
                         f"{read_versions}")
    old = _REGISTRY.get(fmt)
    if old is not None and (old.model_class.__module__, old.model_class.__qualname__) != (model_class.__module__,
                                                                                         name):
        raise ModelError(f"cannot register {name} for format {fmt!r}: it is the format of "
                         f"{old.model_class.__module__}.{old.model_class.__qualname__}; choose another format string")
    entry = FileFormat(fmt, int(version), read_versions, model_class, model_class.from_dict, str(holds))
    _REGISTRY[fmt] = entry
    return entry


def registered_formats() -> tuple:
    """Every registered :class:`FileFormat` (the package's own formats first imported), by format."""
    for fmt in BUILTIN_MODULES:
        _lookup(fmt)
    return tuple(_REGISTRY[f] for f in sorted(_REGISTRY))


def _lookup(fmt) -> FileFormat | None:
    if isinstance(fmt, str) and fmt not in _REGISTRY and fmt in BUILTIN_MODULES:
        importlib.import_module(BUILTIN_MODULES[fmt])  # a name from the table above, never from a file
    return _REGISTRY.get(fmt) if isinstance(fmt, str) else None


def file_format(fmt: str, source: str = "model file") -> FileFormat:
    """The registered format ``fmt``, or a ModelFileError naming the registered ones."""
    entry = _lookup(fmt)
    if entry is None:
        known = ", ".join(map(repr, sorted(set(BUILTIN_MODULES) | set(_REGISTRY))))  # named, not imported
        raise ModelFileError(f"{source}: field format: {fmt!r} is not a contacthmm model file format (those "
                             f"registered: {known}); a format of your own is registered by your code "
                             "(register_format) before its files load")
    return entry


def _format_of(model) -> FileFormat:
    entry = _REGISTRY.get(getattr(type(model), "file_format", None))
    if entry is None or not issubclass(type(model), entry.model_class):
        known = ", ".join(e.model_class.__qualname__ for e in _REGISTRY.values())
        raise ModelFileError(f"cannot save a {type(model).__name__}: save_model writes the model classes with a "
                             f"registered file format ({known})")
    return entry


def model_to_dict(model) -> dict:
    """The JSON-ready dict of a model of a registered format (its ``to_dict()``).

    Raises
    ------
    ModelFileError
        The model's class has no registered format.
    """
    entry = _format_of(model)
    d = model.to_dict()
    if not isinstance(d, dict) or d.get("format") != entry.format or d.get("version") != entry.version:
        raise ModelFileError(f"{type(model).__name__}.to_dict() must return a dict with format {entry.format!r} "
                             f"and version {entry.version} (its registration)")
    return d


def model_from_dict(d: dict, source: str = "model file", *, expect: str | None = None):
    """The model a decoded model-file dict describes, validated by its format's reader.

    Parameters
    ----------
    d : dict
        The decoded JSON object.
    source : str
        How messages name the file.
    expect : str, optional
        A format string: a file of another format is refused, with what it holds.

    Raises
    ------
    ModelFileError
        An unregistered format, another format than ``expect``, or any field the reader refuses.
    """
    fmt = d.get("format") if isinstance(d, dict) else None
    if expect is not None:
        want = file_format(expect, source)
        if fmt != expect:
            other = _lookup(fmt)
            found = f"holds {other.holds}" if other is not None else f"has format {fmt!r}"
            raise ModelFileError(f"{source}: expected {want.holds} (format {expect!r}), but the file {found}")
    return file_format(fmt, source).reader(d, source)


def save_model(model, path) -> None:
    """Write a fitted model of a registered format to ``path`` as versioned JSON, all-or-nothing.

    Raises
    ------
    ModelFileError
        The model's class has no registered format, or the model holds a non-finite number
        (nothing is written).
    OutputError
        The file cannot be written (the old file, if any, is left as it was).
    """
    from contacthmm.file_schema import write_json

    write_json(model_to_dict(model), path)


def load_model(path, *, expect: str | None = None):
    """Read and validate a model file written by :func:`save_model`.

    Parameters
    ----------
    path : path-like
    expect : str, optional
        A format string (``SWITCHING_FORMAT``, ``HMM_FORMAT``, ``POLICY_FORMAT`` or one
        registered by the program): refuse a file of another format, saying what it holds.

    Returns
    -------
    The model, an instance of the format's registered class (``SwitchingModel``,
    ``GaussianHMM``, ``LfDPolicy``, ...).

    Raises
    ------
    ModelFileError
        Missing, not JSON, of an unregistered or another format or version, or any field
        breaking its schema.
    """
    from contacthmm.file_schema import read_json

    d, source = read_json(path)
    return model_from_dict(d, source, expect=expect)


def save_hmm(model, path) -> None:
    """:func:`save_model` for a GaussianHMM (the LfD package's name for it)."""
    save_model(model, path)


def load_hmm(path):
    """:func:`load_model` of a Gaussian-HMM file (another format is refused)."""
    return load_model(path, expect=HMM_FORMAT)
