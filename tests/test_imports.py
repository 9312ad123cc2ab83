"""The package's import graph, read with ``ast`` (nothing is imported): no cycles, counting imports
inside functions too, models and data never import each other, and the pure modules stay pure."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "mbw"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the mbw modules it imports anywhere in its body (``from X import Y`` counts as
    ``X.Y`` when that is a module of the package, else as ``X``)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name in files}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                for a in node.names:
                    target = f"{base}.{a.name}"
                    if target in files:
                        edges.add(target)
                    elif base in files:
                        edges.add(base)
        edges.discard(name)
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_graph_is_read_correctly() -> None:
    graph = import_graph()
    assert "mbw.models.flow" in graph["mbw.bootstrap.stages"]  # a function-level import counts
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


@pytest.mark.parametrize(("side", "other"), [("mbw.models", "mbw.datamodules"), ("mbw.datamodules", "mbw.models")])
def test_models_and_data_never_import_each_other(side: str, other: str) -> None:
    bad = {m: sorted(e for e in edges if e == other or e.startswith(other + "."))
           for m, edges in import_graph().items() if m == side or m.startswith(side + ".")}
    assert not {m: e for m, e in bad.items() if e}, "the neutral home is mbw.codecs"


@pytest.mark.parametrize("module", ["mbw.tracking", "mbw.geometry", "mbw.metrics", "mbw.codecs.heatmaps",
                                    "mbw.codecs.crops", "mbw.boxes", "mbw.likelihood", "mbw.nanstats"])
def test_pure_modules_import_no_other_stage(module: str) -> None:
    """Pure functions: they may use errors and other pure modules, never a model, a DataModule,
    the loop, or I/O."""
    allowed = {"mbw.errors", "mbw.geometry", "mbw.metrics", "mbw.boxes", "mbw.skeleton", "mbw.codecs",
               "mbw.codecs.heatmaps", "mbw.codecs.crops", "mbw.nanstats"}
    assert import_graph()[module] <= allowed


def imported_top_packages(path: Path) -> set[str]:
    """The top-level names a file imports anywhere in its body (``import a.b`` and
    ``from a.b import c`` count as ``a``; relative imports are left out)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.partition(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.partition(".")[0])
    return names


def test_tests_never_import_the_benchmarks() -> None:
    """benchmarks/ holds scripts that print tables, not library code: a test that needs something
    from there tests a script, or the thing belongs in mbw/."""
    tests = ROOT.parent / "tests"
    bad = sorted(str(p.relative_to(tests)) for p in tests.rglob("*.py") if "benchmarks" in imported_top_packages(p))
    assert not bad, f"tests import benchmarks/: {bad}"
    probe = tests / "test_imports.py"  # the reader sees both forms of import
    assert {"ast", "pathlib", "pytest", "__future__"} <= imported_top_packages(probe)
