"""Every public function and method of the package is annotated: each parameter and the return type.

Read from the source with :mod:`ast`. Public: a name without a leading underscore (``__init__``
included, other dunders not) at module level or in a public class. ``__init__`` needs no return
annotation (mypy takes it as None once a parameter is annotated). mypy (``make typecheck``)
checks that the annotations are right; this test that they are there.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "tdcr_planner"


def _public(body: list[ast.stmt], prefix: str = ""):
    """(qualified name, node) of every public function and method in ``body`` (``__init__`` included)."""
    for node in body:
        if isinstance(node, ast.ClassDef):
            if not node.name.startswith("_"):
                yield from _public(node.body, f"{prefix}{node.name}.")
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            if not node.name.startswith("_") or node.name == "__init__":
                yield f"{prefix}{node.name}", node


def _missing(source: str, where: str) -> list[str]:
    """``where:line: name: what is missing`` for every public function of ``source`` lacking an annotation."""
    out: list[str] = []
    for name, node in _public(ast.parse(source).body):
        a = node.args
        params = a.posonlyargs + a.args + a.kwonlyargs
        if "." in name and params and params[0].arg in ("self", "cls") and not _is_static(node):
            params = params[1:]
        bad = [p.arg for p in params if p.annotation is None]
        bad += [f"*{v.arg}" for v in (a.vararg,) if v is not None and v.annotation is None]
        bad += [f"**{v.arg}" for v in (a.kwarg,) if v is not None and v.annotation is None]
        if node.returns is None and node.name != "__init__":
            bad.append("return")
        if bad:
            out.append(f"{where}:{node.lineno}: {name}: {', '.join(bad)}")
    return out


def _str_any(source: str, where: str) -> list[str]:
    """``where: name`` of every public function of ``source`` whose signature holds a ``[str, Any]``."""
    out: list[str] = []
    for name, node in _public(ast.parse(source).body):
        a = node.args
        args = [*a.posonlyargs, *a.args, *a.kwonlyargs, a.vararg, a.kwarg]
        annotations = [x.annotation for x in args if x is not None and x.annotation is not None]
        if any("[str, Any]" in ast.unparse(x) for x in [*annotations, node.returns] if x is not None):
            out.append(f"{where}: {name}")
    return out


def _is_static(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in node.decorator_list)


def test_the_check_finds_what_is_missing():
    # Guards the test below against passing by reading nothing.
    source = '''
def public(a, b: int, *args, c=1, **kw):
    pass

def _private(a):
    pass

def typed(a: int) -> int:
    return a

class Thing:
    def __init__(self, x):
        pass

    def method(self) -> None:
        pass

    def untyped(self, y) -> None:
        pass

    @staticmethod
    def static(self):
        pass

    def __repr__(self):
        return ""

class _Hidden:
    def method(self, z):
        pass
'''
    assert _missing(source, "m.py") == [
        "m.py:2: public: a, c, *args, **kw, return",
        "m.py:12: Thing.__init__: x",
        "m.py:18: Thing.untyped: y",
        "m.py:22: Thing.static: self, return",
    ]


def test_every_public_function_is_annotated():
    modules = sorted(ROOT.rglob("*.py"))
    assert len(modules) > 50  # the package itself, not an empty folder
    missing = [m for path in modules for m in _missing(path.read_text(), str(path.relative_to(ROOT.parent)))]
    assert not missing, f"{len(missing)} public function(s) lack annotations:\n" + "\n".join(missing)


#: The public signatures that may take ``[str, Any]``: a file's free-form ``info``.
FREE_FORM = {"tdcr_planner/planning/plan.py: Plan.build"}


def test_no_public_signature_takes_or_gives_str_to_any_but_a_files_info():
    source = "def f(a: dict[str, Any]) -> int: ...\nclass C:\n    def g(self) -> Mapping[str, Any]: ..."
    assert _str_any(source, "m.py") == ["m.py: f", "m.py: C.g"]
    found = {m for path in sorted(ROOT.rglob("*.py"))
             for m in _str_any(path.read_text(), str(path.relative_to(ROOT.parent)))}
    assert found == FREE_FORM, f"typed records (TypedDict, dataclass) wanted for: {sorted(found - FREE_FORM)}"
