"""No import circles: the package's module-level imports, read from the sources, form no cycle.

An import inside a function runs when the function is called (after every module has loaded),
so only module-level ``import`` and ``from ... import`` statements are edges (those under
``if TYPE_CHECKING:`` are not run either). ``from pkg import name`` is an edge to the module
``pkg.name`` when that is a module, else to ``pkg``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import nonholo

ROOT = Path(nonholo.__file__).parent


def _module(path: Path) -> str:
    parts = ["nonholo", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _top_level_imports(tree: ast.Module, name: str, package: bool) -> set[str]:
    modules = {_module(p) for p in ROOT.rglob("*.py")}
    here = name if package else name.rpartition(".")[0]
    out: set[str] = set()
    stack: list[ast.stmt] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and not _is_type_checking(node):
            stack += node.body + node.orelse
        elif isinstance(node, ast.Try):
            stack += node.body + node.orelse + node.finalbody
            for h in node.handlers:
                stack += h.body
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")[: len(here.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                target = f"{base}.{a.name}"
                if target in modules:
                    out.add(target)
                elif base in modules:
                    out.add(base)
    out.discard(name)
    return out


def _graph() -> dict[str, set[str]]:
    graph = {}
    for path in ROOT.rglob("*.py"):
        name = _module(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        graph[name] = _top_level_imports(tree, name, path.name == "__init__.py")
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_walk_sees_a_known_edge_and_finds_a_planted_cycle() -> None:
    graph = _graph()
    assert "nonholo.results" in graph["nonholo.simulate"]
    assert "nonholo.manipulator.model" in graph["nonholo.scenario"]
    planted = {**graph, "nonholo.results": graph["nonholo.results"] | {"nonholo.simulate"}}
    assert any("nonholo.simulate" in c and "nonholo.results" in c for c in _cycles(planted))


def test_the_package_has_no_import_circle() -> None:
    assert _cycles(_graph()) == []
