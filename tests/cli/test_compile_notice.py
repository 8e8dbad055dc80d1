"""The first-run notice: printed once when numba starts compiling, never on a warm cache."""

import io

import pytest
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from contacthmm.cli._compile_notice import COMPUTING_COMMANDS, compile_notice, notice_text
from contacthmm.cli.main import COMMANDS


@pytest.fixture(autouse=True)
def notice_on(monkeypatch):
    monkeypatch.setenv("CONTACTHMM_COMPILE_NOTICE", "1")   # the suite turns it off (tests/conftest.py)


def test_notice_once_per_block_and_only_when_compiling():
    from numba import njit

    @njit(cache=False)
    def add(a, b):
        return a + b

    add(1, 2)                                  # compiled before the block: no notice
    out = io.StringIO()
    with compile_notice("fit", stream=out) as listener:
        add(3, 4)                              # already compiled for ints
        assert not listener.fired and out.getvalue() == ""
        add(1.5, 2.5)                          # a new signature: numba compiles
        add(1j, 2j)                            # and again: still one line
    assert listener.fired
    assert out.getvalue() == notice_text("fit") + "\n"
    assert "compiling the numba kernels" in notice_text("fit") and " s" in notice_text("fit")
    add(True, False)                           # compiled after the block: the listener is gone
    assert out.getvalue() == notice_text("fit") + "\n"


def test_commands_without_kernels_get_no_listener():
    assert COMPUTING_COMMANDS <= set(COMMANDS)
    for cmd in ("info", "plot", "simulate", "import"):
        with compile_notice(cmd) as listener:
            assert listener is None


def test_a_kernel_loaded_from_the_disk_cache_gives_no_notice(tmp_path):
    """Two fresh processes on one numba cache: the first compiles (notice), the second loads (none)."""
    (tmp_path / "kern.py").write_text(textwrap.dedent("""
        from numba import njit

        @njit(cache=True)
        def twice(x):
            return 2.0 * x
    """))
    script = textwrap.dedent("""
        import sys
        from contacthmm.cli._compile_notice import compile_notice
        with compile_notice("fit", stream=sys.stdout):
            import kern
            kern.twice(3.0)
    """)
    src = str(Path(__file__).resolve().parents[2] / "src")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, str(tmp_path)]),
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
            for _ in range(2)]
    assert [r.returncode for r in runs] == [0, 0], runs[0].stderr + runs[1].stderr
    assert runs[0].stdout == notice_text("fit") + "\n"
    assert runs[1].stdout == ""


def test_the_environment_turns_the_notice_off(monkeypatch):
    monkeypatch.setenv("CONTACTHMM_COMPILE_NOTICE", "0")
    with compile_notice("fit") as listener:
        assert listener is None


def test_the_notice_quotes_the_measured_first_run():
    """The waits the notice names hold the figures of benchmarks/bench_compile.py (cold cache,
    wall seconds): the demo's, and every model's first fit."""
    import json
    import re

    from contacthmm.cli import _compile_notice as notice

    figures = json.loads((Path(__file__).resolve().parents[2] / "benchmarks" / "results" /
                          "bench_compile.json").read_text())["figures"]

    def span(text):
        lo, hi = re.search(r"about (\d+)-(\d+) s", text).groups()
        return int(lo), int(hi)

    lo, hi = span(notice_text("demo"))
    assert lo <= figures["cold_cache_demo_s"] <= hi
    lo, hi = span(notice_text("fit"))
    assert (lo, hi) == span(f"about {notice.MODEL_COMPILE_SECONDS} s")
    fits = [v for k, v in figures.items() if k.startswith("cold_cache_first_fit_s_")]
    assert len(fits) == 4 and all(lo <= v <= hi for v in fits), fits
