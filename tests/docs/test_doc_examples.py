"""Every code block of README.md and docs/*.md runs, as a reader would run it.

The collector reads the Markdown fences of each page (README.md and every ``docs/*.md``, found
by glob, so a new page is tested as soon as it exists) and runs them in document order in one
fresh, empty temporary folder per page:

* ```python blocks share one namespace (as if pasted in order into one script): a module of
  its own, registered in ``sys.modules`` under the page's name while the page runs (as a
  script is ``__main__``), so a class or function a page defines pickles and unpickles by
  reference the way it would in a user's script;
* ```bash blocks run line by line, each line one shell command (a line ending in ``\\`` is
  joined with the next; blank and ``#`` lines are skipped).  A command starting with
  ``contacthmm`` or ``python`` runs with the interpreter running the tests
  (``sys.executable -m contacthmm`` / ``sys.executable``) and the same ``contacthmm`` package
  on ``PYTHONPATH``, so the examples test the code under test, installed or not.  A plain
  ``contacthmm ...`` line (no pipe, redirection or other shell syntax) is run in this process
  by ``contacthmm.cli.main.main`` -- the function ``python -m contacthmm`` calls -- with its
  own output captured and the environment restored after it: the same command without
  starting an interpreter and loading the compiled kernels again for every line (about two
  seconds each, most of the docs' test time);
* every other fence (```text, ```console, ```toml, ...) is shown, not run.

A page opts out of execution only with the marker ``<!-- docs-test: not-executed -->`` on a
line of its own, and must then say why on the same page (``PAGE_OPT_OUT`` below).  A command
failing, or a Python block raising, fails the page's test with the page, the line of the fence
and the command's output.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import subprocess
import sys
import types
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

import contacthmm

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXECUTED = {"python", "bash"}
PAGE_OPT_OUT = "<!-- docs-test: not-executed -->"
#: Wall-time limit of one shell command of a page (a hung example fails instead of hanging CI).
COMMAND_TIMEOUT_S = 120

_FENCE = re.compile(r"^(`{3,}|~{3,})\s*([\w+-]*)")


@dataclass
class Block:
    language: str
    line: int  # 1-based line of the opening fence
    text: str


def fenced_blocks(markdown: str) -> list[Block]:
    """The fenced code blocks of a page, in order (indented fences inside lists included)."""
    blocks, lines, i = [], markdown.splitlines(), 0
    while i < len(lines):
        m = _FENCE.match(lines[i].lstrip())
        if not m:
            i += 1
            continue
        fence, language, start = m.group(1), m.group(2).lower(), i
        indent = len(lines[i]) - len(lines[i].lstrip())
        body, i = [], i + 1
        while i < len(lines) and not lines[i].lstrip().startswith(fence):
            body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i])
            i += 1
        if i == len(lines):
            raise ValueError(f"line {start + 1}: the fence {fence!r} is never closed")
        blocks.append(Block(language, start + 1, "\n".join(body) + "\n"))
        i += 1
    return blocks


def shell_commands(text: str) -> list[str]:
    """One command per line; trailing-backslash continuations joined; blanks and comments dropped."""
    commands, current = [], ""
    for raw in text.splitlines():
        line = raw.rstrip()
        if line.endswith("\\"):
            current += line[:-1] + " "
            continue
        current += line
        if current.strip() and not current.lstrip().startswith("#"):
            commands.append(current.strip())
        current = ""
    if current.strip():
        commands.append(current.strip())
    return commands


def _with_this_python(command: str) -> str:
    """``contacthmm ...`` / ``python ...`` -> the test interpreter (same package)."""
    exe = shlex.quote(sys.executable)
    if re.match(r"contacthmm(\s|$)", command):
        return f"{exe} -m contacthmm" + command[len("contacthmm"):]
    if re.match(r"python3?(\s|$)", command):
        return exe + command[command.index("python") + len(command.split()[0]):]
    return command


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(contacthmm.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    env["MPLBACKEND"] = "Agg"
    return env


#: A command the harness runs in its own process: ``contacthmm`` and arguments, no shell syntax.
_PLAIN_CLI = re.compile(r"contacthmm(\s+[^|&;<>$`*?(){}\[\]!~\\]+)?")


def _run_cli_in_process(argv: list[str], env: dict[str, str]) -> tuple[int, str, str]:
    """``contacthmm ARGV`` by the command line's own entry point, in this process, with the
    page's environment; returns (exit status, stdout, stderr) and leaves ``os.environ`` as it was."""
    import io

    from contacthmm.cli.main import main

    saved = dict(os.environ)
    out, err = io.StringIO(), io.StringIO()
    os.environ.update(env)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # --help, --version and usage errors
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return int(code or 0), out.getvalue(), err.getvalue()


def page_module_name(page: Path) -> str:
    """The module name a page's Python blocks run under (``docs_page_<stem>``)."""
    return "docs_page_" + re.sub(r"\W", "_", page.stem.lower())


@contextlib.contextmanager
def page_module(page: Path):
    """A fresh module for ``page``'s namespace, in ``sys.modules`` until the page is done.

    pickle finds a class by ``sys.modules[cls.__module__]``: a plain dict namespace would make
    every class a page defines unpicklable, which a user's script is not.
    """
    name = page_module_name(page)
    if name in sys.modules:
        raise RuntimeError(f"a module named {name} is already loaded: pages must not share a namespace")
    module = types.ModuleType(name, f"the Python blocks of {page.name}")
    sys.modules[name] = module
    try:
        yield module
    finally:
        sys.modules.pop(name, None)


def run_page(page: Path, folder: Path) -> None:
    """Run every executable block of ``page`` in ``folder`` (the current directory is changed)."""
    text = page.read_text(encoding="utf-8")
    if PAGE_OPT_OUT in text:
        return
    # the warning filters a page sets end with it too (as with a user's script), also when
    # pytest's own warnings plugin is off
    with page_module(page) as module, registries_restored(), warnings.catch_warnings():
        _run_blocks(page, text, folder, module.__dict__)


@contextlib.contextmanager
def registries_restored():
    """The part registry as it was before the page: what a page registers (its own part) ends
    with the page, as it would with the user's script, and does not reach the other tests."""
    from contacthmm.models import registry

    saved = dict(registry._PARTS)
    try:
        yield
    finally:
        registry._PARTS.clear()
        registry._PARTS.update(saved)


def _run_blocks(page: Path, text: str, folder: Path, namespace: dict) -> None:
    env = _environment()
    os.chdir(folder)
    for block in fenced_blocks(text):
        where = f"{page.relative_to(ROOT)}, block at line {block.line}"
        if block.language == "python":
            # padded so that tracebacks point at the page's own lines
            code = compile("\n" * block.line + block.text, str(page), "exec")
            exec(code, namespace)  # noqa: S102 - the page's own example code
        elif block.language == "bash":
            for command in shell_commands(block.text):
                if _PLAIN_CLI.fullmatch(command):
                    code, out, err = _run_cli_in_process(shlex.split(command, comments=True)[1:], env)
                    if code != 0:
                        pytest.fail(f"{where}: `{command}` exited with {code}\n"
                                    f"stdout:\n{out[-3000:]}\nstderr:\n{err[-3000:]}")
                    continue
                done = subprocess.run(["bash", "-c", "set -eo pipefail; " + _with_this_python(command)],
                                      cwd=folder, env=env, capture_output=True, text=True,
                                      timeout=COMMAND_TIMEOUT_S)
                if done.returncode != 0:
                    pytest.fail(f"{where}: `{command}` exited with {done.returncode}\n"
                                f"stdout:\n{done.stdout[-3000:]}\nstderr:\n{done.stderr[-3000:]}")


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_page_examples_run(page, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    import matplotlib

    matplotlib.use("Agg")
    run_page(page, tmp_path)


def test_a_page_that_opts_out_says_why():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        if PAGE_OPT_OUT in text:
            assert "why" in text.lower() or "because" in text.lower(), f"{page.name} opts out without a reason"


# -- the collector itself ------------------------------------------------------------------
def test_fences_are_found_with_language_and_line():
    md = "x\n```python\na = 1\n```\n\n  ```bash\n  echo hi \\\n    there\n  ```\n```text\nno\n```\n"
    blocks = fenced_blocks(md)
    assert [(b.language, b.line) for b in blocks] == [("python", 2), ("bash", 6), ("text", 10)]
    assert blocks[0].text == "a = 1\n"
    assert shell_commands(blocks[1].text) == ["echo hi    there"]


def test_unclosed_fence_is_an_error():
    with pytest.raises(ValueError, match="line 1"):
        fenced_blocks("```python\nx = 1\n")


def test_shell_lines_comments_and_interpreter_rewrite():
    assert shell_commands("# c\n\nls -l\n  pwd  \n") == ["ls -l", "pwd"]
    exe = shlex.quote(sys.executable)
    assert _with_this_python("contacthmm demo --seed 1") == f"{exe} -m contacthmm demo --seed 1"
    assert _with_this_python("python -c 'print(1)'") == f"{exe} -c 'print(1)'"
    assert _with_this_python("contacthmmx") == "contacthmmx"
    assert _with_this_python("ls python") == "ls python"


def test_plain_commands_run_in_process_and_shell_syntax_in_a_shell():
    assert _PLAIN_CLI.fullmatch('contacthmm fit a.csv --features "box-hand,mass" --out m.json')
    assert _PLAIN_CLI.fullmatch("contacthmm")
    for shell in ("contacthmm info m.json | head -3", "contacthmm info m.json > x", "contacthmm info $M",
                  "contacthmm fit runs/*.csv", "contacthmm info a; ls", "contacthmmx info"):
        assert not _PLAIN_CLI.fullmatch(shell), shell
    before = dict(os.environ)
    code, out, err = _run_cli_in_process(["info", "no-such-model.json"], {"CONTACTHMM_DOCS_PROBE": "1"})
    assert code == 2 and out == "" and err.startswith("contacthmm info: error: ") and "no-such-model.json" in err
    assert dict(os.environ) == before
    code, out, _ = _run_cli_in_process(["--version"], {})
    assert code == 0 and out.strip().endswith(contacthmm.__version__)


def test_a_failing_block_fails_the_page(tmp_path):
    page = tmp_path / "docs" / "bad.md"
    page.parent.mkdir()
    page.write_text("```bash\ntrue\nfalse\n```\n")
    cwd = os.getcwd()
    try:
        with pytest.raises(pytest.fail.Exception, match="`false` exited with 1"):
            _run_outside_root(page, tmp_path)
        page.write_text("```python\nx = 1\n```\n```python\nassert x == 2\n```\n")
        with pytest.raises(AssertionError):
            _run_outside_root(page, tmp_path)
    finally:
        os.chdir(cwd)


def test_harness_a_class_defined_on_a_page_pickles_as_in_a_script(tmp_path):
    """A page that defines a class (and a function) and pickles an instance round-trips, as a
    user's script does; the page's module is gone afterwards and the next page starts fresh."""
    page = tmp_path / "docs" / "pickling.md"
    page.parent.mkdir()
    page.write_text(
        "```python\n"
        "import pickle\n"
        "class Laplace:\n"
        "    def __init__(self, scale):\n"
        "        self.scale = scale\n"
        "def double(x):\n"
        "    return 2 * x\n"
        "```\n"
        "Text between the blocks.\n"
        "```python\n"
        "back = pickle.loads(pickle.dumps([Laplace(0.5), double]))\n"
        "assert type(back[0]) is Laplace and back[0].scale == 0.5 and back[1](3) == 6\n"
        "assert Laplace.__module__ == __name__ == 'docs_page_pickling'\n"
        "import sys\n"
        "assert sys.modules[__name__].Laplace is Laplace\n"
        "```\n")
    cwd = os.getcwd()
    try:
        _run_outside_root(page, tmp_path)
        assert page_module_name(page) not in sys.modules
        page.write_text("```python\nassert 'Laplace' not in globals()\n```\n")  # a fresh namespace
        _run_outside_root(page, tmp_path)
        page.write_text("```python\nraise ValueError('boom')\n```\n")
        with pytest.raises(ValueError, match="boom"):
            _run_outside_root(page, tmp_path)
        assert page_module_name(page) not in sys.modules  # removed when a block fails too
    finally:
        os.chdir(cwd)


def _run_outside_root(page: Path, folder: Path) -> None:
    global ROOT
    saved, ROOT = ROOT, page.parents[1]
    try:
        run_page(page, folder)
    finally:
        ROOT = saved


def test_quick_start_is_the_two_commands_ci_runs():
    """The README's quick start stays two commands, and CI runs exactly its test command."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Quick start"):]
    first = fenced_blocks(section)[0]
    assert shell_commands(first.text) == ["pip install '.[io]' && contacthmm demo",
                                          "pip install -e '.[test]' && python -m pytest"]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert "pip install -e '.[test]' && python -m pytest" in ci


_LINK = re.compile(r"\]\(([^)\s#]+)(#[^)\s]*)?\)")


def test_relative_links_point_at_files_of_the_repository():
    for page in PAGES:
        # links live in the prose; a fenced block's `x["a"](b)` is code, not a link
        prose = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
        for target, _anchor in _LINK.findall(prose):
            if re.match(r"[a-z]+://", target):
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)} links to missing {target}"
