"""Structure of ``template_descriptor.mapping``: no import cycles, no imports hidden in functions."""

from __future__ import annotations

import ast
from pathlib import Path

import template_descriptor.mapping as mapping

PKG_DIR = Path(mapping.__file__).resolve().parent
MODULES = sorted(p.stem for p in PKG_DIR.glob("*.py"))


def _package_imports(tree: ast.AST) -> set[str]:
    """Sibling modules (``from . import x`` / ``from .x import y``) imported anywhere in a module."""
    deps = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                deps.add(node.module.split(".")[0])
            else:
                deps.update(a.name for a in node.names)
    return deps & set(MODULES)


def _graph() -> dict[str, set[str]]:
    return {m: _package_imports(ast.parse((PKG_DIR / f"{m}.py").read_text())) - {m} for m in MODULES}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the directed graph as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                found = visit(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state:
            found = visit(u)
            if found:
                return found
    return None


def test_cycle_finder_finds_a_cycle():
    """The checker itself can fail: a planted two-module cycle is reported."""
    assert _find_cycle({"a": {"b"}, "b": {"a"}, "c": set()}) == ["a", "b", "a"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_mapping_import_graph_has_no_cycle():
    graph = _graph()
    assert {"mean_value", "_bvh", "_prepared", "_mvc_kernels"} <= set(graph)
    cycle = _find_cycle(graph)
    assert cycle is None, f"import cycle in template_descriptor.mapping: {' -> '.join(cycle)}"


def test_no_package_imports_inside_functions():
    """Sibling modules are imported at module level (a function-level import is how a cycle hides)."""
    hidden = []
    for m in MODULES:
        tree = ast.parse((PKG_DIR / f"{m}.py").read_text())
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                hidden += [f"{m}.{fn.name}" for node in ast.walk(fn)
                           if isinstance(node, ast.ImportFrom) and node.level >= 1]
    assert not hidden, f"relative imports inside functions: {hidden}"


def test_mean_value_reexports_the_shared_constants_and_cache():
    """mean_value's public constants and mesh cache are the shared ones (one object, not copies)."""
    from template_descriptor.mapping import _prepared, mean_value

    for name in ("EPS_VERTEX", "EPS_SNAP", "EPS_DEGENERATE", "EXACT_CHUNK_FACES"):
        assert getattr(mean_value, name) == getattr(_prepared, name)
    assert mean_value._cache is _prepared._cache
