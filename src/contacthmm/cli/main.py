"""Entry point of the ``contacthmm`` command.

Each subcommand is a module ``contacthmm.cli.<module>`` with two functions:
``add_parser(subparsers)`` (stdlib only, so that ``--help`` stays fast) and ``run(args)``
(which may import numpy, numba, ...).  Errors that are the user's to fix end with one line on
stderr and exit status 2.

A closed pipe (``contacthmm info m.json | head -1``) is not an error: what is printed after
the reader went away is dropped, the command still finishes its work and its files, and the
exit status is 141 (128 + SIGPIPE), what a shell reports for a Unix tool stopped by the pipe.

SIGTERM and SIGHUP (``kill``, ``timeout``, CI cancellation, a closed terminal) stop a command
exactly as Ctrl-C (SIGINT) does (:mod:`contacthmm.interrupts`): the stack unwinds, temporary
files are removed, worker processes stopped, one line is printed and the exit status is
128 + the signal's number (130, 143, 129).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import io
import os
import re
import signal
import sys
import warnings

# subcommand name -> module under contacthmm.cli
COMMANDS = {
    "demo": "demo",
    "fit": "fit",
    "estimate-mass": "estimate_mass",
    "predict": "predict",
    "info": "info",
    "simulate": "simulate",
    "plot": "plot",
    "replicate": "replicate",
    "lfd": "lfd",
    "import": "import_data",
    "segment": "segment",
    "select": "select",
    "warm": "warm",
}

#: Exit status after the reader of standard output went away (128 + SIGPIPE, as shells report).
EXIT_CLOSED_PIPE = 141

# A value that starts with '-' and is made of number characters (-1, -.5, -1e3, -1,0.6) is a
# value, not an option: argparse's own pattern knows only -1 and -.5, so `--masses -1,0.6`
# would be read as an unknown option.  No contacthmm option looks like a number.
_NEGATIVE_NUMBERS = re.compile(r"^-(?:\d|\.\d)[0-9eE.,+-]*$")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBERS

    def error(self, message):  # one line, exit 2, as argparse does, but without the usage dump
        if "expected one argument" in message:
            message += " (a value starting with '-' may be written --option=VALUE)"
        sys.stderr.write(f"contacthmm: error: {message} (see '{self.prog} --help')\n")
        sys.exit(2)


class _PipeSafe(io.TextIOBase):
    """A text stream that drops writes once its reader has closed the pipe, instead of raising.

    Progress output must never stop the work: after a ``BrokenPipeError`` the stream records
    ``broken`` and swallows every later write and flush.
    """

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _guard(self, fn, *args):
        if self.broken:
            return None
        try:
            return fn(*args)
        except BrokenPipeError:
            self.broken = True
        except OSError as exc:
            if exc.errno not in (errno.EPIPE, errno.EINVAL):
                raise
            self.broken = True
        return None

    def write(self, text):
        self._guard(self._stream.write, text)
        return len(text)

    def flush(self):
        self._guard(self._stream.flush)

    def isatty(self):
        try:
            return (not self.broken) and bool(self._stream.isatty())
        except (AttributeError, ValueError):  # no isatty, or closed (a library may keep this wrapper)
            return False

    def writable(self):
        return True

    def fileno(self):
        return self._stream.fileno()

    @property
    def encoding(self):
        return getattr(self._stream, "encoding", "utf-8")

    def __getattr__(self, name):  # buffer, errors, ... of the real stream
        return getattr(self._stream, name)


def _silence_fd(fd: int) -> None:
    """Point ``fd`` at /dev/null so that the interpreter's last flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    except OSError:
        pass


def build_parser() -> argparse.ArgumentParser:
    from contacthmm import __version__

    parser = _Parser(
        prog="contacthmm",
        description="Switching contact-mode models for contact-rich manipulation.",
    )
    parser.add_argument("--version", action="version", version=f"contacthmm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, module in COMMANDS.items():
        mod = importlib.import_module(f"contacthmm.cli.{module}")
        p = mod.add_parser(sub, name)
        p.set_defaults(_run=mod.run)
    return parser


def _error(command: str, message: str) -> int:
    sys.stderr.write(f"contacthmm {command}: error: {message}\n")
    return 2


def _run(args) -> int:
    from contacthmm.cli._common import CLIError, link_problem
    from contacthmm.errors import ContactHMMError

    try:
        _check_links(args)
        return int(args._run(args) or 0)
    except (ContactHMMError, CLIError) as exc:
        return _error(args.command, " ".join(str(exc).split("\n")))
    except FileNotFoundError as exc:
        return _error(args.command, link_problem(exc.filename) or f"file not found: {exc.filename or exc}")
    except IsADirectoryError as exc:
        return _error(args.command, f"{exc.filename} is a folder, expected a file")
    except PermissionError as exc:
        return _error(args.command, f"permission denied: {exc.filename}")
    except MemoryError:
        return _error(args.command, "out of memory; use less data or fewer samples")
    except OSError as exc:
        if isinstance(exc, BrokenPipeError) or exc.errno == errno.EPIPE:
            raise
        if exc.errno == errno.ELOOP and exc.filename:
            return _error(args.command, link_problem(exc.filename) or f"{exc.filename}: a symbolic link loop")
        where = f"{exc.filename}: " if exc.filename else ""
        return _error(args.command, f"{where}{exc.strerror or exc}")
    except RuntimeError as exc:  # pathlib's resolve() reports a link loop so (Python < 3.13)
        if not str(exc).startswith("Symlink loop"):
            raise
        return _error(args.command, f"{str(exc).split(' from ', 1)[-1].strip(chr(39))}: a symbolic link loop "
                                    "(a link that leads back to itself); fix or remove the link")


def _check_links(args) -> None:
    """Refuse any path argument that is (or passes through) a link loop or a dangling link, in
    one line before the command starts, whatever reader or writer would meet it first."""
    from contacthmm.cli._common import CLIError, link_problem

    for dest, value in vars(args).items():
        if dest.startswith("_"):
            continue
        for v in value if isinstance(value, list) else [value]:
            problem = link_problem(v) if isinstance(v, str) and v else None
            if problem:
                raise CLIError(problem)


#: What the worker processes of ``--jobs`` inherit: loky's resource tracker, a process that
#: outlives a command stopped by a signal, would otherwise warn about the stopped workers'
#: semaphores on stderr after the command's own one line (the semaphores go with the processes).
_QUIET_TRACKER = "ignore::UserWarning:joblib.externals.loky.backend.resource_tracker"


def main(argv: list[str] | None = None) -> int:
    import os

    from contacthmm.interrupts import handling_signals

    rules = os.environ.get("PYTHONWARNINGS", "")
    if _QUIET_TRACKER not in rules:
        os.environ["PYTHONWARNINGS"] = f"{rules},{_QUIET_TRACKER}" if rules else _QUIET_TRACKER
    with handling_signals():
        return _main(argv)


def _main(argv) -> int:
    out, err = sys.stdout, sys.stderr
    guard = _PipeSafe(out)
    sys.stdout, sys.stderr = guard, _PipeSafe(err)
    command = ""
    try:
        try:
            args = build_parser().parse_args(argv)   # --help, --version and usage errors exit here
        except SystemExit as exc:
            guard.flush()
            if guard.broken and exc.code in (0, None):
                raise SystemExit(_closed_pipe_exit(out)) from None
            raise
        command = args.command
        from contacthmm.cli._compile_notice import compile_notice

        with warnings.catch_warnings(), compile_notice(args.command):
            warnings.showwarning = _one_line_warning(args.command)
            rc = _run(args)
        guard.flush()
    except BrokenPipeError:
        guard.broken = True
        rc = 0
    except KeyboardInterrupt as exc:  # Ctrl-C, and SIGTERM / SIGHUP (contacthmm.interrupts.Interrupted)
        signum = getattr(exc, "signum", signal.SIGINT)
        sys.stderr.write(f"contacthmm{' ' + command if command else ''}: interrupted by "
                         f"{signal.Signals(signum).name}; no partial output was left\n")
        rc = 128 + signum
    finally:
        sys.stdout, sys.stderr = out, err
    if guard.broken:
        return _closed_pipe_exit(out) if rc == 0 else rc
    return rc


def _one_line_warning(command: str):
    """Warnings as one line each (``contacthmm fit: warning: ...``), like the errors, not Python's
    two-line form with a source line the user cannot act on."""

    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        (file or sys.stderr).write(f"contacthmm {command}: warning: {text}\n")

    return show


def _closed_pipe_exit(out) -> int:
    if out is sys.__stdout__:
        _silence_fd(1)
    return EXIT_CLOSED_PIPE


if __name__ == "__main__":
    sys.exit(main())
