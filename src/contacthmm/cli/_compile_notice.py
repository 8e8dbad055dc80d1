"""A one-line notice on stderr when a command starts compiling numba kernels (a cold cache).

The kernels are compiled on their first use after installing and cached on disk (numba's
``cache=True``); until then a command is silent for tens of seconds.  numba announces every
compilation it cannot serve from its cache as a ``"numba:compile"`` event (public API,
:mod:`numba.core.event`; a kernel loaded from the cache raises none), so the notice is printed
exactly when compiling starts, once per command, and never on a warm cache.

``CONTACTHMM_COMPILE_NOTICE=0`` in the environment turns the notice off (scripts that read
stderr line by line, the test suite).
"""

from __future__ import annotations

import contextlib
import os
import sys

#: Commands that run numba kernels (the others never import numba, and stay fast).
COMPUTING_COMMANDS = frozenset({"demo", "fit", "estimate-mass", "predict", "replicate", "lfd", "segment", "select"})

#: What a user waits for the first time, in seconds (``benchmarks/bench_compile.py`` on 2 cores,
#: an empty numba cache, wall time; the same code measured 21-32 s for the demo on this shared
#: machine): ``contacthmm demo`` 20-30 s; the first fit of one model 10-30 s (GaussianHMM and
#: the ARHMMs 11-16 s, STARHMM-STD 15-18 s, STARHMM-EE 20-28 s).  A command compiles the kernels
#: of the models it fits or uses, so its wait is that range per kind of model (``replicate`` fits
#: all four).
DEMO_COMPILE_SECONDS = "20-30"
MODEL_COMPILE_SECONDS = "10-30"


def notice_text(command: str) -> str:
    """The one line printed when ``command`` starts compiling."""
    wait = f"about {DEMO_COMPILE_SECONDS} s" if command == "demo" else \
        f"about {MODEL_COMPILE_SECONDS} s per kind of model"
    return (f"contacthmm {command}: compiling the numba kernels for their first use (once, {wait}; later "
            f"runs load them from the cache on disk; 'contacthmm warm' compiles them ahead)")


@contextlib.contextmanager
def compile_notice(command: str, stream=None):
    """Print :func:`notice_text` on ``stream`` (default: the current ``sys.stderr``) when the first
    kernel compilation of the block starts; nothing when every kernel comes from the cache.

    Yields the listener (``.fired`` says whether the notice was printed), or None for a command
    that runs no kernels.
    """
    if command not in COMPUTING_COMMANDS or os.environ.get("CONTACTHMM_COMPILE_NOTICE", "1") == "0":
        yield None
        return
    from numba.core import event

    class FirstCompile(event.Listener):
        fired = False

        def on_start(self, ev):
            if not self.fired:
                self.fired = True
                out = sys.stderr if stream is None else stream
                out.write(notice_text(command) + "\n")
                out.flush()

        def on_end(self, ev):
            pass

    listener = FirstCompile()
    event.register("numba:compile", listener)
    try:
        yield listener
    finally:
        event.unregister("numba:compile", listener)
