"""SIGTERM and SIGHUP handled like Ctrl-C (SIGINT), and the few steps a signal must not split.

``kill``, ``timeout``, CI cancellation and a closed terminal stop a program with SIGTERM or
SIGHUP, whose default action ends the process at once: no ``finally`` block runs, so temporary
files would stay.  While :func:`handling_signals` is active (the command line's ``main``), the
three signals raise :class:`Interrupted`, a ``KeyboardInterrupt``: the stack unwinds exactly as
after Ctrl-C, so the writers of :mod:`contacthmm.atomic` remove their temporary files, joblib
stops its worker processes and a Dask client is closed, and ``main`` exits with 128 + the
signal's number, as a shell reports a program stopped by that signal.

Once one signal has stopped the run, further signals are ignored until the command has cleaned
up (a second Ctrl-C does not cut the removal of temporary files short; SIGKILL still ends it).

A few steps must not be split by a signal: creating a temporary file and registering it for
removal, moving several finished files into place, removing temporary files.  Inside
:func:`deferred` a signal is recorded and raised only when the block ends.
"""

from __future__ import annotations

import contextlib
import signal
import threading

#: The signals turned into :class:`Interrupted` (SIGHUP does not exist on Windows).
SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) arrived; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """128 + the signal's number, what a shell reports for a program stopped by it."""
        return 128 + self.signum


_pending: list = []   # signals that arrived inside a deferred() block, oldest first
_depth = [0]          # nesting of deferred() blocks on the main thread
_arrived = [False]    # a signal arrived: the run is being stopped


def _handler(signum, frame):
    if _arrived[0]:  # already stopping: a second Ctrl-C or SIGTERM must not cut the clean-up short
        return
    _arrived[0] = True
    if _depth[0] > 0:
        _pending.append(signum)
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def handling_signals():
    """Within the block SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread.

    The previous handlers are restored afterwards.  Outside the main thread (where Python cannot
    set handlers) the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    hook = threading.excepthook

    def quiet_after_a_signal(args):
        # a library's helper thread torn down by the stop (loky's queue manager, a Dask client's
        # loop) may fail on its way out: after a signal that traceback says nothing to the user
        if not _arrived[0]:
            hook(args)

    _arrived[0] = False
    threading.excepthook = quiet_after_a_signal
    try:
        for s in SIGNALS:
            previous[s] = signal.signal(s, _handler)
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if not _arrived[0]:  # after a signal the process is ending: its helper threads stay quiet
            threading.excepthook = hook
        _pending.clear()


@contextlib.contextmanager
def deferred():
    """A block that a signal does not split: one arriving inside is raised when it ends.

    Nests; only the outermost block raises.  Used by :mod:`contacthmm.atomic` around creating,
    moving and removing temporary files.  Off the main thread (where no signal handler runs) it
    does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1
        if _depth[0] == 0 and _pending:
            signum = _pending[0]
            _pending.clear()
            raise Interrupted(signum)
