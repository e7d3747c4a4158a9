"""The project's modules form layers: no import cycle, and the leaf modules import nothing of ours.

Every import counts, function-level ones included (they are not a way round a cycle here).
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("relayswarm", "agent", "worldserver", "common")
LEAVES = ("relayswarm.errors", "relayswarm.lifecycle", "worldserver.maperror")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def import_graph() -> nx.DiGraph:
    """module -> each project module it imports (a `from a.b import c` names a.b.c if a module)."""
    modules = _modules()

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = nx.DiGraph()
    for name, path in modules.items():
        graph.add_node(name)
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            else:
                continue
            for target in targets:
                found = owner(target)
                if found is not None and found != name:
                    graph.add_edge(name, found)
    return graph


def test_no_module_of_the_project_is_in_an_import_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 50 and graph.has_edge("relayswarm.cli", "relayswarm.launcher")
    cycles = [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]
    assert cycles == [], f"import cycles: {cycles}"


def test_the_leaf_modules_import_nothing_of_ours() -> None:
    graph = import_graph()
    for leaf in LEAVES:
        assert list(graph.successors(leaf)) == [], leaf


def test_the_checker_sees_a_cycle_through_a_function_level_import() -> None:
    """The walk must see imports inside functions, or the first test could never fail."""
    tree = ast.parse("def f():\n    from relayswarm.cli import main\n")
    seen = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert seen == ["relayswarm.cli"]
    graph = import_graph()
    graph.add_edge("relayswarm.errors", "relayswarm.cli")  # as if errors imported the CLI
    assert any(len(c) > 1 for c in nx.strongly_connected_components(graph))


MAX_FUNCTION_LINES = 60


def long_functions(tree: ast.AST, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    """(name, lines) of every function (methods and nested ones too) longer than ``limit``."""
    return [
        (n.name, n.end_lineno - n.lineno + 1)
        for n in ast.walk(tree)
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
        and n.end_lineno is not None
        and n.end_lineno - n.lineno + 1 > limit
    ]


def test_no_function_in_the_launcher_package_is_over_60_lines() -> None:
    found = {
        f"{path.relative_to(ROOT)}:{name}": lines
        for path in sorted((ROOT / "relayswarm").rglob("*.py"))
        for name, lines in long_functions(ast.parse(path.read_text(), str(path)))
    }
    assert found == {}, f"functions over {MAX_FUNCTION_LINES} lines: {found}"


def test_the_length_check_sees_a_long_method() -> None:
    body = "\n".join(f"        x{k} = {k}" for k in range(60))
    tree = ast.parse(f"class A:\n    def m(self):\n{body}\n")
    assert long_functions(tree) == [("m", 61)]
    assert long_functions(tree, 61) == []
