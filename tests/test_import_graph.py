"""The package's import graph: no cycles between modules or packages, no private names across packages.

Read from the source with :mod:`ast`. Every import counts, those inside
functions and those in ``if TYPE_CHECKING:`` blocks included: a function-level
import only defers a cycle to the first call, and a type-only import is still
a dependency (the module is written against the other's classes), so a circle
through either is a circle of the design. A private name counts whether it is
imported (``from .kinematics import _x``) or reached through an imported module
(``kin._x``).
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


def _target(module: str, node: ast.ImportFrom) -> str:
    """The absolute module an ``import from`` of ``module`` reads from."""
    if not node.level:
        return node.module or ""
    base = _package_of(module).split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, str | None]]:
    """(imported tdcr_planner module, imported name or None) for every import of ``module``."""
    out = []
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.split(".")[0] == PACKAGE]
        elif isinstance(node, ast.ImportFrom):
            target = _target(module, node)
            if target.split(".")[0] != PACKAGE:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.append((sub, None) if sub in MODULES else (target, alias.name))
    return out


def _attribute_uses(module: str, source: str | None = None) -> list[tuple[str, str]]:
    """(tdcr_planner module, attribute) for every ``alias.attribute``, ``alias`` an imported module.

    ``source`` stands in for the module's text (the test of the walk itself).
    The aliases are collected from the whole module (a module imported in one
    function and used in another is rare, and counting it errs on the side of
    reporting).
    """
    tree = ast.parse(MODULES[module].read_text() if source is None else source)
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == PACKAGE:
                    # `import tdcr_planner.x as y` binds y to x; without `as`, the name is the package.
                    aliases[a.asname or PACKAGE] = a.name if a.asname else PACKAGE
        elif isinstance(node, ast.ImportFrom):
            target = _target(module, node)
            for a in node.names:
                if f"{target}.{a.name}" in MODULES:
                    aliases[a.asname or a.name] = f"{target}.{a.name}"
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        chain, value = [node.attr], node.value
        while isinstance(value, ast.Attribute):
            chain.insert(0, value.attr)
            value = value.value
        if not isinstance(value, ast.Name) or value.id not in aliases:
            continue
        # `tdcr_planner.model.kinematics._x`: the longest dotted prefix that is a module owns the attribute.
        owner = aliases[value.id]
        for part in chain[:-1]:
            if f"{owner}.{part}" not in MODULES:
                break
            owner = f"{owner}.{part}"
        else:
            out.append((owner, node.attr))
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
    # `from . import kinematics`, and an import under TYPE_CHECKING:
    assert ("tdcr_planner.model.kinematics", None) in _imports("tdcr_planner.model.reach")
    assert ("tdcr_planner.model.robot", "Robot") in _imports("tdcr_planner.world.scene")
    uses = _attribute_uses("tdcr_planner.estimation.ukf", source=(
        "from ..model import kinematics as kin\nimport tdcr_planner.planning.certify\n"
        "import tdcr_planner.model.ik as ik\n"
        "def f(g):\n    kin._a(g); tdcr_planner.planning.certify._b; ik.Result._c; g.kin._d\n"))
    assert sorted(uses) == [("tdcr_planner", "planning"), ("tdcr_planner.model.ik", "Result"),
                            ("tdcr_planner.model.kinematics", "_a"), ("tdcr_planner.planning", "certify"),
                            ("tdcr_planner.planning.certify", "_b")]

    assert _a_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _a_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("level", ["module", "package"])
def test_no_import_cycles(level):
    def unit(module: str) -> str:
        return module if level == "module" else ".".join(module.split(".")[:2])

    cycle = _a_cycle(_graph(unit))
    assert cycle is None, f"import cycle between {level}s: {' -> '.join(cycle)}"


def _same_package(module: str, target: str) -> bool:
    return target.rpartition(".")[0] == _package_of(module) or target == _package_of(module)


def test_no_private_names_used_from_another_package():
    offenders = []
    for module in MODULES:
        for target, name in _imports(module):
            private_module = any(part.startswith("_") for part in target.split(".")[1:])
            private_name = name is not None and name.startswith("_") and name != "__version__"
            # A private module of the package root (_toml) is the whole package's shared helper.
            if private_name and not _same_package(module, target):
                offenders.append(f"{module} imports {target}.{name}")
            elif private_module and target.count(".") > 1 and not _same_package(module, target):
                offenders.append(f"{module} imports {target}")
        for target, name in _attribute_uses(module):
            if name.startswith("_") and not name.startswith("__") and not _same_package(module, target):
                offenders.append(f"{module} uses {target}.{name}")
    assert not offenders, "; ".join(sorted(set(offenders)))


#: The packages that run the robot or search for a plan: viz only draws their results.
RUNNING = ("control", "estimation", "sim", "link", "planning.planner", "planning.code", "planning.de",
           "planning.rrtstar", "planning.ompl_planners", "planning.cspace", "campaign", "experiments",
           "pipeline", "reposition", "cli")


def _in(module: str, names: tuple[str, ...]) -> bool:
    return any(module == f"{PACKAGE}.{n}" or module.startswith(f"{PACKAGE}.{n}.") for n in names)


def test_viz_and_the_running_system_keep_apart():
    # The data path runs one way: plans, runs and logs are drawn by viz, which reads their data
    # (plan and scene files, run logs) and none of the machinery that made them; the solvers and
    # the loop never import viz (its package docstring).
    offenders = []
    for module in MODULES:
        for target, _ in _imports(module):
            if _in(module, ("viz",)) and _in(target, RUNNING):
                offenders.append(f"{module} imports {target}")
            if _in(module, ("control", "estimation", "sim", "link", "planning")) and _in(target, ("viz",)):
                offenders.append(f"{module} imports {target}")
    assert not offenders, "; ".join(sorted(set(offenders)))


#: The layers, lowest first, as the user guide's Development page lists them: a package imports
#: only from the layers before it (and errors/registry from nothing of ours).
LAYERS = ("errors", "registry", "io", "model", "world", "planning", "estimation", "sim", "link", "viz",
          "control", "recording", "pipeline", "reposition", "campaign", "experiments", "cli")


def test_packages_import_only_lower_layers():
    top = _graph(lambda m: ".".join(m.split(".")[:2]))
    rank = {f"{PACKAGE}.{name}": i for i, name in enumerate(LAYERS)}
    assert set(top) <= set(rank), f"packages not in LAYERS: {sorted(set(top) - set(rank))}"
    upward = [f"{a} -> {b}" for a, targets in top.items() for b in targets if rank[b] >= rank[a] and a != b]
    assert not upward, "; ".join(sorted(upward))
