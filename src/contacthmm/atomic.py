"""Write outputs all-or-nothing, so that a failed command leaves no half-written output.

Three writers, one rule: everything is written under a temporary name beside the target
(``.<name>.<random>.part``, same folder, so the final move is an atomic rename on one file
system) and moved into place only when everything succeeded; on any failure the temporary
files are removed and the target is left as it was.

* :func:`atomic_path` / :func:`atomic_open` -- one file.
* :func:`staged_files` -- several files that belong together (a CSV and its plot).
* :func:`staged_folder` -- a whole output folder (a run of ``lfd`` or ``replicate``): written
  into a fresh temporary folder and moved into place at the end, so a folder never mixes two
  runs and an interrupted run leaves none.

Every ``OSError`` while writing (read-only file system, full disk, permissions) becomes one
:class:`~contacthmm.errors.OutputError` naming the path the caller gave, never the temporary
file, with the operating system's reason.

A temporary name is never longer than the folder allows (a 255-byte target name works: the
name's stem is shortened in the temporary name, which stays hidden and unique), and creating,
moving and removing temporary files are steps no signal splits
(:func:`contacthmm.interrupts.deferred`): SIGINT, SIGTERM and SIGHUP on the command line leave
no temporary file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from contacthmm.errors import MissingFolderError, OutputError
from contacthmm.interrupts import deferred

#: Suffix of every temporary output; ``ls -a`` shows them if a process is killed mid-write.
PART_SUFFIX = ".part"

#: Bytes a file name may have where the file system does not say (NAME_MAX of Linux, the BSDs,
#: macOS and NTFS alike).
DEFAULT_NAME_MAX = 255

#: Random characters ``tempfile.mkstemp`` / ``mkdtemp`` put between prefix and suffix.
_RANDOM_CHARS = 8


def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (AttributeError, OSError, ValueError):
        return DEFAULT_NAME_MAX


def temp_prefix(path: Path, folder: Path, suffix: str) -> str:
    """``.<name>.``, the name shortened so that prefix + random characters + ``suffix`` fit the
    folder's limit on a name's bytes (a target named with the full 255 bytes still works)."""
    budget = _name_max(folder) - 2 - _RANDOM_CHARS - len(os.fsencode(suffix))
    name = path.name
    while name and len(os.fsencode(name)) > budget:  # by characters, so no UTF-8 sequence is cut
        name = name[:-1]
    return f".{name}."


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _relabel(exc: OutputError, tmp: Path, target: Path) -> OutputError:
    """An error about a file under ``tmp`` re-worded for the user's ``target``."""
    try:
        rel = Path(exc.path).relative_to(tmp)
    except ValueError:
        return exc
    return OutputError(target if str(rel) == "." else target / rel, exc.reason)


def _parent(path: Path) -> Path:
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.exists():
        raise MissingFolderError(path, f"folder {folder} does not exist")
    if not folder.is_dir():
        raise OutputError(path, f"{folder} is not a folder")
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path in the target's folder; move it onto ``path`` only on success.

    Use for writers that want a file name (``np.savez``, ``fig.savefig``)::

        with atomic_path("out.png") as tmp:
            fig.savefig(tmp, format="png")

    Raises
    ------
    OutputError
        The folder is missing, or writing or moving failed (the temporary file is removed).
    """
    path = Path(path)
    folder = _parent(path)
    tmp = None
    try:
        with deferred():  # a signal cannot fall between creating the file and knowing its name
            fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path, folder, PART_SUFFIX), suffix=PART_SUFFIX,
                                       dir=folder)
            os.close(fd)
            # mkstemp creates 0600; give the file the permissions a plain open() would
            os.chmod(tmp, 0o666 & ~_umask())
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with deferred(), contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(path, _reason(exc)) from None
        if isinstance(exc, OutputError) and tmp is not None:
            raise _relabel(exc, Path(tmp), path) from None
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs):
    """Open a temporary file for writing; it replaces ``path`` only if the block succeeds."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh


@contextlib.contextmanager
def staged_files(*paths: str | os.PathLike):
    """Yield one temporary path per target; all are moved into place only if the block succeeds.

    ``with staged_files("s.csv", "s.png") as (csv_tmp, png_tmp): ...``: either both files are
    written or neither is touched.
    """
    with contextlib.ExitStack() as stack:
        tmps = [stack.enter_context(atomic_path(p)) for p in paths]
        yield tmps
        # every file is complete: move them all, without a signal between two renames (a failure
        # now can only be a rename in an existing folder)
        with deferred():
            stack.close()


def _matches(name: str, patterns) -> bool:
    from fnmatch import fnmatchcase

    return any(fnmatchcase(name, p) for p in patterns)


def foreign_entries(folder: Path, replaces) -> list[str]:
    """Names in ``folder`` that match none of the glob ``replaces`` patterns (sorted)."""
    return sorted(e.name for e in os.scandir(folder) if not _matches(e.name, replaces))


@contextlib.contextmanager
def staged_folder(path: str | os.PathLike, *, replaces=()):
    """Yield a fresh temporary folder beside ``path``; on success it becomes ``path``.

    Parameters
    ----------
    path : path-like
        The output folder.  Its parent must exist; the folder itself is created only at the end,
        when there is something to put in it.
    replaces : iterable of str
        Glob patterns of the names this command writes.  An existing folder at ``path`` holding
        only such names (an earlier run of the same command, or nothing) is replaced as a whole;
        one holding anything else is refused, so no file the command did not write is ever
        deleted.

    Raises
    ------
    OutputError
        The parent is missing, the existing folder holds other files, or writing failed (the
        temporary folder is removed and an existing folder is left as it was).
    """
    path = Path(path)
    parent = _parent(path)
    replaces = tuple(replaces)
    tmp = None
    try:
        with deferred():
            tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(path, parent, PART_SUFFIX), suffix=PART_SUFFIX,
                                        dir=parent))
            os.chmod(tmp, 0o777 & ~_umask())
    except BaseException as exc:
        if tmp is not None:
            with deferred():
                shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise OutputError(path, _reason(exc)) from None
        raise
    try:
        yield tmp
        with deferred():
            _swap_in(tmp, path, replaces)
    except BaseException as exc:
        with deferred():
            shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            where = Path(exc.filename) if isinstance(exc.filename, str) else tmp
            raise _relabel(OutputError(where, _reason(exc)), tmp, path) from None
        if isinstance(exc, OutputError):
            raise _relabel(exc, tmp, path) from None
        raise


def _swap_in(tmp: Path, path: Path, replaces) -> None:
    if not os.path.lexists(path):
        os.rename(tmp, path)
        return
    if path.is_symlink() or not path.is_dir():
        raise OutputError(path, "it exists and is not a folder")
    foreign = foreign_entries(path, replaces)
    if foreign:
        raise OutputError(path, f"the folder holds files this command did not write ({', '.join(foreign[:3])}"
                                f"{', ...' if len(foreign) > 3 else ''}); give a new or empty folder")
    old = Path(tempfile.mkdtemp(prefix=temp_prefix(path, tmp.parent, ".old"), suffix=".old", dir=tmp.parent))
    os.rename(path, old / "previous")
    try:
        os.rename(tmp, path)
    except BaseException:
        os.rename(old / "previous", path)
        shutil.rmtree(old, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
