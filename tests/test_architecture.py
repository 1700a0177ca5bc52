"""The architecture, checked (issue 14): no import circle in ``backend/changecal`` or ``sim``,
no module of ``backend/changecal`` over 500 lines, and a method core that imports neither the
web framework nor the database layer.

The import graph is read from the source with :mod:`ast`, not by importing it: every
``import`` and ``from … import`` anywhere in a module counts (at the top, inside a function,
under ``if TYPE_CHECKING:``), since a lazy import is a circle put off, not taken away. An edge
goes to the module named: ``from changecal.schemas.common import X`` to
``changecal.schemas.common``; ``from changecal import repository`` to ``changecal.repository``
when that is a module or package, else to ``changecal``; relative imports likewise, resolved
against the importing module's package. A circle is a strongly connected component (Tarjan)
of more than one module, or a module that imports itself.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BACKEND = ROOT / "backend"

#: No module of backend/changecal is longer (issue 14, "Done when").
MAX_LINES = 500
#: Generated modules the line limit does not apply to, relative to backend/changecal. None
#: today: the browser app's generated types live in frontend/, the migrations in migrations/.
GENERATED: frozenset[str] = frozenset()
#: What the method core (backend/changecal/method) must not import, directly or through the
#: changecal modules it imports.
NOT_IN_METHOD = ("fastapi", "sqlalchemy")

# ----------------------------------------------------------------------------- the graph


@dataclass(frozen=True)
class Edge:
    """One import: the module it names, where, and whether it is inside a function or class
    (lazy) rather than at the module's top level or under an ``if``."""

    target: str
    line: int
    lazy: bool


@dataclass
class ImportGraph:
    modules: dict[str, Path]            # dotted name -> file
    edges: dict[str, list[Edge]]        # internal imports per module
    external: dict[str, set[str]]       # top-level names of other packages imported per module

    def successors(self, module: str) -> set[str]:
        return {e.target for e in self.edges.get(module, ())}


def module_names(src: Path, package: str) -> dict[str, Path]:
    """Every module of ``src/package`` (a package directory under ``src``) by dotted name; a
    package's ``__init__.py`` is the package itself."""
    out: dict[str, Path] = {}
    for path in sorted((src / package).rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _imports(tree: ast.AST) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement of a module, and whether it sits inside a function or class."""
    found: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def walk(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                found.append((child, lazy))
            walk(child, lazy or isinstance(
                child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda))

    walk(tree, False)
    return found


def _base(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The module a ``from … import`` names, relative imports resolved."""
    if not node.level:
        return node.module or ""
    parts = module.split(".") if is_package else module.split(".")[:-1]
    up = node.level - 1
    if up > len(parts) - 1:
        raise ValueError(f"{module}: relative import beyond the top-level package "
                         f"(line {node.lineno})")
    parts = parts[:len(parts) - up] if up else parts
    return ".".join([*parts, *([node.module] if node.module else [])])


def build_graph(src: Path, package: str) -> ImportGraph:
    """The import graph of ``src/package``: edges between its own modules, and the other
    packages each module imports."""
    modules = module_names(src, package)
    edges: dict[str, list[Edge]] = {m: [] for m in modules}
    external: dict[str, set[str]] = {m: set() for m in modules}

    def add(module: str, named: str, line: int, lazy: bool) -> None:
        if named in modules:
            if Edge(named, line, lazy) not in edges[module]:  # one per statement
                edges[module].append(Edge(named, line, lazy))
        elif named.split(".")[0] != package:
            external[module].add(named.split(".")[0])
        else:  # names a module of the package that does not exist: the longest that does
            parts = named.split(".")
            while parts and ".".join(parts) not in modules:
                parts.pop()
            if parts:
                add(module, ".".join(parts), line, lazy)

    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, lazy in _imports(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(module, alias.name, node.lineno, lazy)
                continue
            base = _base(module, is_package, node)
            for alias in node.names:
                sub = f"{base}.{alias.name}" if base else alias.name
                add(module, sub if sub in modules else base, node.lineno, lazy)
    return ImportGraph(modules, edges, external)


def strongly_connected(nodes: list[str], successors: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iteratively: no recursion limit), each sorted,
    in the order Tarjan completes them."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work: list[tuple[str, list[str]]] = []
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        work.append((root, sorted(successors.get(root, ()))))
        while work:
            node, todo = work[-1]
            if todo:
                nxt = todo.pop(0)
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, sorted(successors.get(nxt, ()))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component: list[str] = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    component.append(m)
                    if m == node:
                        break
                out.append(sorted(component))
    return out


def circles(graph: ImportGraph) -> list[list[str]]:
    """The import circles: components of more than one module, and modules importing
    themselves."""
    succ = {m: graph.successors(m) for m in graph.modules}
    return sorted(c for c in strongly_connected(sorted(graph.modules), succ)
                  if len(c) > 1 or c[0] in succ[c[0]])


def describe(graph: ImportGraph, circle: list[str]) -> str:
    """A circle's modules and the imports between them, for a failure message."""
    members = set(circle)
    lines = [" <-> ".join(circle)]
    for m in circle:
        for e in graph.edges[m]:
            if e.target in members:
                how = "lazy, " if e.lazy else ""
                lines.append(f"    {m} -> {e.target} ({how}{graph.modules[m].name}:{e.line})")
    return "\n".join(lines)


def assert_no_circles(graph: ImportGraph) -> None:
    found = circles(graph)
    assert not found, "import circles:\n" + "\n".join(describe(graph, c) for c in found)


def reachable(graph: ImportGraph, start: list[str]) -> set[str]:
    seen: set[str] = set()
    todo = list(start)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph.successors(m))
    return seen


# ----------------------------------------------------------------------------- the project


def test_sim_has_no_import_circle() -> None:
    assert_no_circles(build_graph(ROOT, "sim"))


def test_backend_has_no_import_circle() -> None:
    assert_no_circles(build_graph(BACKEND, "changecal"))


def test_no_backend_module_is_over_500_lines() -> None:
    too_long = {}
    for path in sorted((BACKEND / "changecal").rglob("*.py")):
        rel = path.relative_to(BACKEND / "changecal").as_posix()
        if rel in GENERATED or "__pycache__" in path.parts:
            continue
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES:
            too_long[rel] = n
    assert not too_long, f"modules over {MAX_LINES} lines: {too_long}"


def test_the_method_core_imports_neither_the_web_nor_the_database() -> None:
    graph = build_graph(BACKEND, "changecal")
    method = [m for m in graph.modules if m == "changecal.method"
              or m.startswith("changecal.method.")]
    assert method
    bad = {m: sorted(graph.external[m] & set(NOT_IN_METHOD))
           for m in sorted(reachable(graph, method)) if graph.external[m] & set(NOT_IN_METHOD)}
    assert not bad, f"the method core reaches {NOT_IN_METHOD}: {bad}"
    outside = sorted(m for m in reachable(graph, method) if m not in method)
    assert not outside, f"the method core imports changecal modules outside it: {outside}"


# ----------------------------------------------------------------------------- the helper


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_a_circle_through_a_lazy_import_is_found(tmp_path: Path) -> None:
    src = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from . import b\n",
        "pkg/b.py": "def f():\n    from .a import X\n    return X\n",
        "pkg/c.py": "import pkg.a\n",
    })
    graph = build_graph(src, "pkg")
    assert graph.edges["pkg.b"] == [Edge("pkg.a", 2, True)]
    assert circles(graph) == [["pkg.a", "pkg.b"]]
    with pytest.raises(AssertionError, match=r"pkg\.a <-> pkg\.b") as exc:
        assert_no_circles(graph)
    assert "pkg.b -> pkg.a (lazy, b.py:2)" in str(exc.value)


def test_a_type_checking_import_counts(tmp_path: Path) -> None:
    src = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/c.py": ("from typing import TYPE_CHECKING\n"
                     "if TYPE_CHECKING:\n    from pkg.d import T\n"),
        "pkg/d.py": "import pkg.c\nT = int\n",
    })
    graph = build_graph(src, "pkg")
    assert graph.edges["pkg.c"] == [Edge("pkg.d", 3, False)]
    assert graph.external["pkg.c"] == {"typing"}
    assert circles(graph) == [["pkg.c", "pkg.d"]]


def test_no_circle_passes(tmp_path: Path) -> None:
    src = _package(tmp_path, {
        "pkg/__init__.py": "from .top import run\n",
        "pkg/top.py": "from .sub import low\nfrom .sub.low import f\nimport numpy\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/low.py": "import json\ndef f():\n    return json\n",
    })
    graph = build_graph(src, "pkg")
    assert graph.successors("pkg") == {"pkg.top"}
    assert graph.successors("pkg.top") == {"pkg.sub.low"}
    assert graph.external["pkg.top"] == {"numpy"}
    assert circles(graph) == []
    assert_no_circles(graph)


def test_edges_go_to_the_module_named(tmp_path: Path) -> None:
    """``from pkg import x``: to ``pkg.x`` if it is a module or package, else to ``pkg``;
    relative imports from a package's ``__init__`` and from a module of a subpackage."""
    src = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/repo.py": "",
        "pkg/schemas/__init__.py": "from . import common\nfrom .common import X\n",
        "pkg/schemas/common.py": "X = 1\n",
        "pkg/schemas/more.py": "from .. import repo, NAME\nfrom ..schemas import common\n",
        "pkg/user.py": "from pkg import schemas\nfrom pkg.schemas.common import X\n",
    })
    graph = build_graph(src, "pkg")
    assert graph.successors("pkg.schemas") == {"pkg.schemas.common"}
    assert graph.successors("pkg.schemas.more") == {"pkg.repo", "pkg", "pkg.schemas.common"}
    assert graph.successors("pkg.user") == {"pkg.schemas", "pkg.schemas.common"}
    assert circles(graph) == []


def test_a_module_importing_itself_is_a_circle(tmp_path: Path) -> None:
    src = _package(tmp_path, {"pkg/__init__.py": "from . import VERSION\n", "pkg/a.py": ""})
    graph = build_graph(src, "pkg")
    assert circles(graph) == [["pkg"]]


def test_a_longer_circle_is_one_component(tmp_path: Path) -> None:
    src = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from . import b\n",
        "pkg/b.py": "from . import c\n",
        "pkg/c.py": "class K:\n    def m(self):\n        from . import a\n",
        "pkg/d.py": "from . import a, e\n",
        "pkg/e.py": "from . import d\n",
    })
    assert circles(build_graph(src, "pkg")) == [["pkg.a", "pkg.b", "pkg.c"], ["pkg.d", "pkg.e"]]
