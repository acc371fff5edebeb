"""The package's import graph: no cycles between modules or packages, no private names across packages.

Read from the source with :mod:`ast` (every runtime import, those inside
functions included; ``if TYPE_CHECKING:`` blocks are type-only and skipped).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "src" / "tdcr_planner"
PACKAGE = "tdcr_planner"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in ROOT.rglob("*.py")}


def _package_of(module: str) -> str:
    """The package a module's relative imports start from."""
    return module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]


def _imports(module: str) -> list[tuple[str, str | None]]:
    """(imported tdcr_planner module, imported name or None) for every runtime import of ``module``."""
    tree = ast.parse(MODULES[module].read_text())
    type_only = {id(n) for node in ast.walk(tree)
                 if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
                 for n in ast.walk(node)}
    out = []
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.split(".")[0] == PACKAGE]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(module).split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != PACKAGE:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.append((sub, None) if sub in MODULES else (target, alias.name))
    return out


def _graph(unit) -> dict[str, set[str]]:
    """Edges between ``unit(module)`` nodes, the package's own ``__init__`` left out (it re-exports)."""
    graph: dict[str, set[str]] = {}
    for module in MODULES:
        if module == PACKAGE:
            continue
        for target, _ in _imports(module):
            if target != PACKAGE and target in MODULES and unit(target) != unit(module):
                graph.setdefault(unit(module), set()).add(unit(target))
    return graph


def _a_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path, or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_walk_sees_the_imports_it_must():
    # Guards the checks below against reading nothing: known edges of each kind are found.
    pipeline = _imports("tdcr_planner.pipeline")
    assert ("tdcr_planner.planning.certify", "certify") in pipeline
    assert ("tdcr_planner.sim.factory", "check_plant") in pipeline  # inside load_robot
    assert ("tdcr_planner.errors", "InputError") in _imports("tdcr_planner.registry")
    # from . import kinematics
    assert ("tdcr_planner.model.kinematics", None) in _imports("tdcr_planner.model.reach")

    assert _a_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _a_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("level", ["module", "package"])
def test_no_import_cycles(level):
    def unit(module: str) -> str:
        return module if level == "module" else ".".join(module.split(".")[:2])

    cycle = _a_cycle(_graph(unit))
    assert cycle is None, f"import cycle between {level}s: {' -> '.join(cycle)}"


def test_no_private_names_imported_from_another_package():
    offenders = []
    for module in MODULES:
        for target, name in _imports(module):
            private_module = any(part.startswith("_") for part in target.split(".")[1:])
            private_name = name is not None and name.startswith("_") and name != "__version__"
            same_package = target.rpartition(".")[0] == _package_of(module) or target == _package_of(module)
            # A private module of the package root (_toml) is the whole package's shared helper.
            if private_name and not same_package:
                offenders.append(f"{module} imports {target}.{name}")
            elif private_module and target.count(".") > 1 and not same_package:
                offenders.append(f"{module} imports {target}")
    assert not offenders, "; ".join(offenders)
