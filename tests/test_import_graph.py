"""No import cycle inside the package, counting imports inside functions too.

A function-level import is how a low module reaches a higher one without a module-level
cycle; two modules that each import the other (at any level) are one idea split in two, and
the order in which they first load decides whether a name exists yet.  The graph is built from
the source with ``ast`` (nothing is imported): every ``import`` and ``from ... import``
anywhere in a module, relative ones resolved, ``from pkg import name`` counted as an import of
the submodule ``pkg.name`` when that is a module, and ``from contacthmm import Name`` of one of
the package's lazily loaded names as an import of the module that defines it; imports under
``if TYPE_CHECKING:`` do not run and are left out.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "contacthmm"

#: Edges left out of the cycle check (none today); an entry whose edge is gone fails the test.
ALLOWED_EDGES: set = set()


def module_files(src: Path = SRC, package: str = PACKAGE) -> dict:
    """Module name -> source file, for every module of the package (``pkg/__init__.py`` is ``pkg``)."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _runtime_imports(tree: ast.AST):
    """The Import / ImportFrom nodes of ``tree``, leaving out ``if TYPE_CHECKING:`` bodies."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def import_graph(modules: dict, package: str = PACKAGE, lazy: dict | None = None) -> dict:
    """Module -> the set of the package's modules it imports anywhere in its source.

    ``lazy`` maps a name the top-level package loads on first use (its ``__getattr__``) to
    the module that defines it.
    """
    lazy = {} if lazy is None else lazy
    graph = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        edges = set()
        for node in _runtime_imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:  # relative: from the module's package, one level up per extra dot
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in modules
                           else lazy.get(a.name, origin) if origin == package else origin for a in node.names]
                targets = [t.lstrip(".") for t in targets]
            for target in targets:
                # ``import a.b.c`` where a.b.c is not a module of ours: the deepest one that is
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name and (target == package or target.startswith(package + ".")):
                    edges.add(target)
        graph[name] = edges
    return graph


def cycles(graph: dict) -> list:
    """One cycle (a list of modules, first repeated last) through every strongly connected
    component of more than one module (Tarjan's algorithm, iterative)."""
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        comps.append(comp)
    return [_cycle_in(graph, comp) for comp in comps]


def _cycle_in(graph: dict, comp: set) -> list:
    """A shortest cycle through the component's first module (breadth-first back to it)."""
    start = min(comp)
    parent, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while parent[path[-1]] is not None:
                        path.append(parent[path[-1]])
                    return path[::-1] + [start]
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{sorted(comp)} is not strongly connected")


def test_the_package_has_no_import_cycle():
    import contacthmm

    graph = import_graph(module_files(), lazy=contacthmm._LAZY)
    gone = sorted(e for e in ALLOWED_EDGES if e[1] not in graph.get(e[0], ()))
    assert not gone, f"allowed import edges that no longer exist (remove them from ALLOWED_EDGES): {gone}"
    for a, b in ALLOWED_EDGES:
        graph[a] = graph[a] - {b}
    found = cycles(graph)
    assert not found, "import cycles (module-level or inside functions; one cycle per group of modules " \
        "that reach each other):\n" + "\n".join(" -> ".join(c) for c in found)


def _tree(tmp_path, files: dict, lazy=None) -> dict:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return import_graph(module_files(tmp_path, "pkg"), "pkg", lazy)


def test_the_graph_sees_function_level_relative_and_submodule_imports(tmp_path):
    graph = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "def f():\n    from .sub import b\n",           # relative, inside a function, a submodule
        "pkg/sub/__init__.py": "from pkg.sub.b import X\n",
        "pkg/sub/b.py": "import pkg.c\nX = 1\n",
        "pkg/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\nimport numpy\n",
        "pkg/d.py": "from pkg.sub import X\n",  # a name defined by a package: its __init__
        "pkg/e.py": "def f():\n    from pkg import Lazy\n",  # loaded by pkg.__getattr__ from pkg.c
    }, lazy={"Lazy": "pkg.c"})
    assert graph == {"pkg": set(), "pkg.a": {"pkg.sub.b"}, "pkg.sub": {"pkg.sub.b"}, "pkg.sub.b": {"pkg.c"},
                     "pkg.c": set(), "pkg.d": {"pkg.sub"}, "pkg.e": {"pkg.c"}}
    assert cycles(graph) == []


def test_a_cycle_is_found_and_named(tmp_path):
    graph = _tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg import b\n",
        "pkg/b.py": "def g():\n    from . import c\n",
        "pkg/c.py": "def h():\n    import pkg.a\n",
        "pkg/d.py": "from pkg import a\n",
    })
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]
