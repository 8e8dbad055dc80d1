"""The README's examples need no more than the quick start's first command installs, and its
Python blocks paste into the interactive interpreter as they stand."""

from __future__ import annotations

import ast
import codeop
import re
import sys
import tomllib
from importlib.metadata import packages_distributions

import pytest

from tests.docs.test_doc_examples import ROOT, fenced_blocks, shell_commands


def _readme():
    return (ROOT / "README.md").read_text(encoding="utf-8")


def _requirement_name(req: str) -> str:
    return re.split(r"[\s<>=!~;\[]", req, maxsplit=1)[0].lower().replace("_", "-")


def _quick_start_extras() -> set[str]:
    text = _readme()
    first = shell_commands(fenced_blocks(text[text.index("## Quick start"):])[0].text)[0]
    m = re.match(r"pip install '?\.(\[([a-z,]+)\])?'? ", first)
    assert m, f"the quick start's first command is not 'pip install .[...]': {first!r}"
    return set(filter(None, (m.group(2) or "").split(",")))


def _installed_by_quick_start() -> set[str]:
    """Distributions the first command installs: the dependencies and those of its extras."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    names = {_requirement_name(r) for r in project["dependencies"]}
    for extra in _quick_start_extras():
        names |= {_requirement_name(r) for r in project["optional-dependencies"][extra]}
    return names


def _top_level_imports(code: str) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_readme_imports_are_installed_by_the_quick_start():
    installed = _installed_by_quick_start()
    dists = packages_distributions()
    missing = []
    for block in fenced_blocks(_readme()):
        if block.language != "python":
            continue
        for module in sorted(_top_level_imports(block.text)):
            if module in sys.stdlib_module_names or module == "contacthmm":
                continue
            provided = {d.lower().replace("_", "-") for d in dists.get(module, [module])}
            if not provided & installed:
                missing.append(f"line {block.line}: {module} ({', '.join(sorted(provided))})")
    assert not missing, "README imports not installed by the quick start: " + "; ".join(missing)


def test_readme_importers_come_with_the_quick_start():
    """`contacthmm import` needs the io extra's readers: the quick start installs them."""
    uses_import = any(cmd.startswith("contacthmm import ") for b in fenced_blocks(_readme()) if b.language == "bash"
                      for cmd in shell_commands(b.text))
    assert uses_import and "io" in _quick_start_extras()


def paste_errors(code: str) -> list[str]:
    """What the interactive interpreter would reject when ``code`` is pasted line by line.

    The interpreter compiles one statement at a time (mode "single"): a compound statement ends
    only at a blank line, so a statement right after an indented block is a syntax error, and
    a blank line inside a block ends it early.
    """
    errors, buffer = [], []
    compile_single = codeop.CommandCompiler()
    for n, line in enumerate(code.splitlines() + [""], 1):
        if not buffer and not line.strip():
            continue
        buffer.append(line)
        try:
            done = compile_single("\n".join(buffer), "<paste>", "single")
        except SyntaxError as exc:
            errors.append(f"line {n}: {exc.msg}: {line.strip()!r}")
            buffer = []
            continue
        if done is not None:
            buffer = []
    return errors


def test_paste_errors_detects_what_the_repl_refuses():
    assert paste_errors("for i in range(2):\n    x = i\nprint(x)\n")
    assert paste_errors("def f():\n    a = 1\n\n    return a\n")
    assert not paste_errors("for i in range(2):\n    x = i\n\nprint(x)\n")
    assert not paste_errors("x = (1,\n     2)\ny = [v for v in x]   # comment\n")


@pytest.mark.parametrize("block", [b for b in fenced_blocks(_readme()) if b.language == "python"],
                         ids=lambda b: f"line{b.line}")
def test_readme_python_blocks_paste_into_the_repl(block):
    assert paste_errors(block.text) == []
