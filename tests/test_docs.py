"""The documentation site: every public name is in the API reference, and the site builds with -W."""

from __future__ import annotations

import argparse
import doctest
import inspect
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import tdcr_planner as tp
from tdcr_planner.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def _reference_entries() -> set[str]:
    """The names listed in the API reference's autosummary tables (``docs/api/*.rst``)."""
    entries: set[str] = set()
    for page in API.glob("*.rst"):
        in_table = False
        for line in page.read_text().splitlines():
            if line.startswith(".. autosummary::"):
                in_table = True
            elif in_table and re.fullmatch(r"   [\w.]+", line):
                entries.add(line.strip())
            elif in_table and line and not line.startswith(" "):
                in_table = False
    return entries


def test_every_public_name_is_in_the_reference():
    missing = sorted(set(tp.__all__) - _reference_entries())
    assert not missing, f"names in tdcr_planner.__all__ missing from docs/api/index.rst: {missing}"


def test_the_extension_points_are_in_the_reference():
    entries = _reference_entries()
    for name in ("tdcr_planner.registry.Registry", "Controller", "base.RobotLink", "Obstacle", "Mesh",
                 "models.PlantModel", "plan_evolutionary"):
        assert name in entries, name


@pytest.mark.slow
def test_the_docs_build_without_warnings(tmp_path):
    """The whole site with -W; the gallery's scripts are not run here (``make docs`` runs them)."""
    pytest.importorskip("sphinx", reason="sphinx is not installed (pip install -e '.[docs]')")
    pytest.importorskip("sphinx_gallery", reason="sphinx-gallery is not installed (pip install -e '.[docs]')")
    # A copy, so that the stubs and gallery pages it generates do not touch the work tree.
    shutil.copytree(ROOT / "docs", tmp_path / "docs",
                    ignore=shutil.ignore_patterns("_build", "generated", "auto_examples"))
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    out = tmp_path / "html"
    done = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           "-D", "plot_gallery=0", str(tmp_path / "docs"), str(out)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-4000:]
    # docutils' messages from sphinx-argparse's help texts reach stderr without failing -W.
    assert "WARNING" not in done.stderr, done.stderr[-4000:]
    assert (out / "api" / "generated" / "tdcr_planner.simulate.html").is_file()
    assert (out / "method.html").is_file() and (out / "PROTOCOL.html").is_file()
    cli = (out / "guide" / "cli.html").read_text()
    subcommands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = [name for name in subcommands.choices if f'id="tdcr-planner-{name}"' not in cli]
    assert not missing, f"subcommands missing from the CLI reference: {missing}"


#: Public functions whose docstrings carry an Examples section (run below as doctests).
WITH_EXAMPLES = ["load_robot", "load_scene", "plan", "certify", "simulate", "move", "view",
                 "load_shape_model"]


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_public_examples_run(name):
    obj = getattr(tp, name)
    assert "Examples\n    --------" in (obj.__doc__ or ""), f"{name} has no Examples section"
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in finder.find(obj, name, globs={}):
        runner.run(test)
    assert runner.failures == 0 and runner.tries > 0, f"{name}: {runner.failures} of {runner.tries} failed"


def test_every_docstring_example_of_the_public_names_runs():
    """The examples already in the public names' docstrings (``# doctest: +SKIP`` ones aside)."""
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in finder.find(tp, "tdcr_planner", globs={}):
        runner.run(test)
    for name in tp.__all__:
        obj = getattr(tp, name)
        if name not in WITH_EXAMPLES and (inspect.isclass(obj) or inspect.isfunction(obj)):
            for test in finder.find(obj, name, globs={}):
                runner.run(test)
    assert runner.failures == 0
