"""The package's floor plan: imports point one way, errors are the library's, the public names are complete.

The import graph is read from the sources (``ast``), so it sees every import: module level, inside
functions, and under ``if TYPE_CHECKING:``.
"""

from __future__ import annotations

import ast
import builtins
import inspect
from pathlib import Path

import pytest

import template_descriptor
from template_descriptor import errors

PKG = Path(template_descriptor.__file__).resolve().parent
NAME = "template_descriptor"


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        parts = list(f.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports(module: str) -> set[str]:
    """The package's modules that ``module`` imports, anywhere in its source."""
    f = MODULES[module]
    base = module.split(".") if f.name == "__init__.py" else module.split(".")[:-1]
    deps = set()
    for node in ast.walk(ast.parse(f.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                root = base[: len(base) - (node.level - 1)]
                target = ".".join(root + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                deps.add(sub if sub in MODULES else target)
        elif isinstance(node, ast.Import):
            deps.update(a.name for a in node.names)
    return {d for d in deps if d in MODULES and d != module}


def _graph() -> dict[str, set[str]]:
    """The import graph, with the families table's modules as edges of the one module that imports them by name
    (``descriptor.family_blocks``, through ``importlib``), so the cycle check sees them too."""
    from template_descriptor.families import FAMILIES

    g = {m: _imports(m) for m in MODULES}
    g[f"{NAME}.descriptor"] |= {f"{NAME}.families.{f.module}" for f in FAMILIES}
    return g


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of a directed graph as a list of nodes (first == last), or None."""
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
    """The checker itself can fail: planted cycles are reported, a chain is not."""
    assert find_cycle({"a": {"b"}, "b": {"a"}, "c": set()}) == ["a", "b", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_sees_imports_inside_functions_and_under_type_checking():
    g = _graph()
    assert f"{NAME}.descriptor" in g[f"{NAME}.pipeline"]  # module level
    assert f"{NAME}.estimator" in g[f"{NAME}.cli.describe"]  # inside a command function
    assert f"{NAME}.cluster" in g[f"{NAME}.batch"]  # inside describe_blocks_batch
    assert len(g) >= 40


def test_the_package_import_graph_has_no_cycle():
    cycle = find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(m.removeprefix(f"{NAME}.") for m in cycle)


@pytest.mark.parametrize("module, allowed", [
    ("errors", set()),
    ("params", {"errors"}),
    ("families", {"errors", "params"}),  # the table; its modules are imported by descriptor alone
    ("storage", {"", "errors"}),  # "": the package, for __version__
    ("mesh", {"errors", "_compile", "_kernels"}),
])
def test_the_lowest_rooms_import_only_what_lies_below(module, allowed):
    got = {m.removeprefix(NAME).removeprefix(".") for m in _imports(f"{NAME}.{module}")}
    assert got <= allowed, f"{module} imports {sorted(got - allowed)}"


def test_nothing_imports_the_command_line():
    users = [m for m, deps in _graph().items() if any(d.startswith(f"{NAME}.cli") for d in deps)
             and not m.startswith((f"{NAME}.cli", f"{NAME}.__main__"))]
    assert users == []


# ------------------------------------------------------------------ errors

_BUILTIN_ERRORS = {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, Exception)}


def _raised_builtins(tree: ast.AST) -> list[tuple[int, str]]:
    """``raise ValueError(...)`` and the like outside ``try`` bodies (inside one, a handler turns them into
    the library's errors)."""
    in_try = {id(sub) for node in ast.walk(tree) if isinstance(node, ast.Try)
              for stmt in node.body for sub in ast.walk(stmt)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None and id(node) not in in_try:
            e = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(e, ast.Name) and e.id in _BUILTIN_ERRORS:
                out.append((node.lineno, e.id))
    return out


def test_the_scan_sees_a_builtin_raise():
    tree = ast.parse("def f(x):\n    if x:\n        raise ValueError('no')\n    try:\n        raise KeyError(1)\n"
                     "    except KeyError:\n        pass\n")
    assert _raised_builtins(tree) == [(3, "ValueError")]


def test_every_deliberate_error_is_the_librarys():
    """Every raise of the package is a TemplateDescriptorError (AttributeError of a module's __getattr__ aside)."""
    found = []
    for module, f in MODULES.items():
        for line, name in _raised_builtins(ast.parse(f.read_text())):
            if name == "AttributeError" and module == NAME:
                continue  # the module __getattr__ protocol
            found.append(f"{f.relative_to(PKG.parent)}:{line}: {name}")
    assert found == []


def test_every_exception_type_lives_in_errors():
    defined = []
    for module, f in MODULES.items():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, ast.Name) and (b.id.endswith("Error") or b.id == "Exception") for b in node.bases):
                defined.append(f"{module}.{node.name}")
    assert all(d.startswith(f"{NAME}.errors.") for d in defined), defined
    classes = [v for v in vars(errors).values() if inspect.isclass(v) and issubclass(v, Exception)]
    assert all(issubclass(c, errors.TemplateDescriptorError) for c in classes)
    assert sorted(errors.__all__) == sorted(c.__name__ for c in classes)


# ------------------------------------------------------------------ public names


def test_all_and_dir_list_every_public_name():
    names = set(template_descriptor.__all__)
    assert {"TemplateDescriptor", "Template", "describe", "ShapeIndex", "Mesh", "load_mesh"} <= names
    assert names <= set(dir(template_descriptor))
    for n in names:
        assert getattr(template_descriptor, n) is not None, n
    from template_descriptor.estimator import TemplateDescriptor
    from template_descriptor.index import ShapeIndex

    assert template_descriptor.TemplateDescriptor is TemplateDescriptor
    assert template_descriptor.ShapeIndex is ShapeIndex


@pytest.mark.parametrize("module", sorted(m for m in MODULES if not m.rsplit(".", 1)[-1].startswith("_")
                                          and "sample" not in m and "templates" not in m))
def test_each_modules_all_names_what_it_defines(module):
    import importlib

    mod = importlib.import_module(module)
    for n in getattr(mod, "__all__", []):
        assert hasattr(mod, n), f"{module}.__all__ names {n!r}, which it does not define"
