"""The package's layout: every module imports, and no jaxwheel module imports itself
back through others (no import cycle), deferred imports inside functions included.

The graph is read from the source with `ast` (no module is executed for it): an edge
A -> B for every `import jaxwheel.B`, `from jaxwheel.B import ...` or relative
`from .B import ...` anywhere in A (at module level or inside a function: a deferred
import only hides a cycle from the import machinery, the two modules still need each
other). `from P import name` is an edge to the submodule `P.name` where that is a
module, else to the package `P` itself. The implicit import of a parent package when
a submodule is imported is not an edge (every submodule would be in a cycle with
`jaxwheel/__init__.py`, which imports them all).
"""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest


PACKAGE = Path(__file__).resolve().parent.parent / "jaxwheel"


def _modules(root: Path = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (source path, is a package) for every module under
    `root`."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the jaxwheel modules it imports (anywhere in its source)."""
    modules = _modules(root)
    top = root.name
    graph = {}
    for name, (path, is_package) in modules.items():
        package = name.split(".") if is_package else name.split(".")[:-1]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module
                targets = [
                    f"{module}.{a.name}" if f"{module}.{a.name}" in modules else module
                    for a in node.names
                ]
            else:
                continue
            edges |= {t for t in targets if t.split(".")[0] == top and t in modules}
        graph[name] = edges - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path A -> ... -> A) through each strongly connected component
    of more than one module (Tarjan's algorithm, then a shortest path back)."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(set(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    out = []
    for component in components:
        start = min(component)
        # breadth-first search inside the component from start back to start
        parents, frontier, found = {start: None}, [start], None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & component):
                    if w == start:
                        found = v
                        break
                    if w not in parents:
                        parents[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path, v = [start], found
        while v != start:
            path.insert(1, v)
            v = parents[v]
        out.append(path + [start])
    return out


def test_cycles_are_found():
    # the checker itself: a two-module cycle and a three-module one are reported, a
    # chain is not
    graph = {"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c"}, "f": {"a"}}
    found = sorted(cycles(graph))
    assert found == [["a", "b", "a"], ["c", "d", "e", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_relative_imports_are_resolved(tmp_path):
    # a deferred `from .. import` inside a function, a `from . import module` and an
    # absolute `import pkg.x` all count
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "x.py").write_text("def f():\n    from .sub.y import g\n")
    (pkg / "sub" / "__init__.py").write_text("from . import y\n")
    (pkg / "sub" / "y.py").write_text("import pkg.x\n")
    graph = import_graph(pkg)
    assert graph == {
        "pkg": set(),
        "pkg.x": {"pkg.sub.y"},
        "pkg.sub": {"pkg.sub.y"},
        "pkg.sub.y": {"pkg.x"},
    }
    assert cycles(graph) == [["pkg.sub.y", "pkg.x", "pkg.sub.y"]]


def test_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 40  # the whole package was read
    found = cycles(graph)
    assert not found, "import cycles: " + "; ".join(" -> ".join(c) for c in found)


# jaxwheel.cli.__main__ runs the command line on import (test_python_m_cli runs it)
@pytest.mark.parametrize("name", sorted(set(_modules()) - {"jaxwheel.cli.__main__"}))
def test_every_module_imports(name):
    importlib.import_module(name)


def test_folders_are_layered():
    # the private folders (and plot/, cli/) are layers: seen one level up, no folder
    # imports one that imports it back (README "Architecture" lists them in order);
    # jaxwheel/__init__.py, which re-exports every folder, is not a folder
    folders = {}
    for a, targets in import_graph().items():
        if a == "jaxwheel":
            continue
        here = a.split(".")[1]
        folders.setdefault(here, set())
        folders[here] |= {b.split(".")[1] for b in targets if b != "jaxwheel"} - {here}
    assert {"_misc", "_wheelset", "_engine", "plot", "cli"} <= set(folders)
    found = cycles(folders)
    assert not found, "folder cycles: " + "; ".join(" -> ".join(c) for c in found)


def test_engine_knows_no_wheelset():
    # the engine reaches a model only through the system interface (issue 16):
    # no module of _engine imports one of _wheelset
    graph = import_graph()
    engine = {a: b for a, b in graph.items() if a.startswith("jaxwheel._engine")}
    assert len(engine) >= 6
    found = {
        a: sorted(b)
        for a, b in engine.items()
        if any(t.startswith("jaxwheel._wheelset") for t in b)
    }
    assert not found, found


def test_python_m_cli():
    # `python -m jaxwheel.cli` goes through jaxwheel/cli/__main__.py
    out = subprocess.run(
        [sys.executable, "-m", "jaxwheel.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: jaxwheel")
