"""The package's module-level import graph has no cycle (data flows forward only).

The graph is built from the source with ``ast``: every ``import`` and ``from ... import`` at module
level, including those inside ``try``/``if`` blocks, but not those under ``if TYPE_CHECKING:``
(annotations only) nor imports inside functions (deferred on purpose, e.g. for optional
dependencies). ``from package import name`` counts as an import of ``package.name`` when that is a
module, otherwise of ``package`` itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import longcomp_bench

PACKAGE_ROOT = Path(longcomp_bench.__file__).parent
PACKAGE = "longcomp_bench"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _module_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found.append(node)
            elif isinstance(node, ast.If):
                if not _is_type_checking(node.test):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                for block in (node.body, *(h.body for h in node.handlers), node.orelse, node.finalbody):
                    visit(block)
            elif isinstance(node, ast.With):
                visit(node.body)

    visit(tree.body)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module name -> the package modules it imports at module level."""
    files = {_module_name(p): p for p in PACKAGE_ROOT.rglob("*.py")}
    packages = {_module_name(p) for p in PACKAGE_ROOT.rglob("__init__.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        edges: set[str] = set()
        base = name if name in packages else name.rpartition(".")[0]
        for node in _module_level_imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                if node.level:
                    anchor = base.split(".")
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    source = ".".join(anchor + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets = [
                    f"{source}.{a.name}" if f"{source}.{a.name}" in files else source for a in node.names
                ]
            for target in targets:
                # "import a.b.c" also runs a and a.b: the nearest known module stands for it.
                while target and target not in files:
                    target = target.rpartition(".")[0]
                if target.startswith(PACKAGE) and target != name:
                    edges.add(target)
        graph[name] = edges
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = 0

    def strongconnect(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strongconnect(w)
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
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return cycles


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 100 and "longcomp_bench.io.scenarionet" in graph
    assert find_cycles(graph) == []


def test_the_graph_sees_the_edges_that_matter():
    graph = import_graph()
    # A plain module-level import.
    assert "longcomp_bench.io.validate" in graph["longcomp_bench.io.scenarionet"]
    # An annotations-only import is not an edge.
    assert "longcomp_bench.evaluation.submission" not in graph["longcomp_bench.evaluation.validation"]


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert find_cycles(graph) == [["a", "b", "c"]]


def test_type_checking_and_function_imports_are_left_out():
    tree = ast.parse(
        "import os\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    import json\n"
        "try:\n    import numpy\nexcept ImportError:\n    numpy = None\n"
        "def f():\n    import pathlib\n"
    )
    names = [a.name for n in _module_level_imports(tree) for a in n.names]
    assert names == ["os", "TYPE_CHECKING", "numpy"]
