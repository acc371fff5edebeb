"""The README: short, its links resolve, and every command in it runs (its Python example: test_api)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from tdcr_planner.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _shell_blocks() -> list[list[str]]:
    """The README's ```sh blocks, as lists of commands (comments and blank lines dropped)."""
    blocks = re.findall(r"```sh\n(.*?)```", README, re.S)
    return [[line.split("  #")[0].strip() for line in b.splitlines() if line.strip()] for b in blocks]


def _cli_example() -> list[str]:
    """The commands of the ```sh block under "## Command line"."""
    section = README[README.index("## Command line"):]
    return [line.split("  #")[0].strip() for line in re.search(r"```sh\n(.*?)```", section, re.S).group(1)
            .splitlines() if line.strip()]


def test_the_readme_is_short():
    assert len(README.splitlines()) <= 150


def test_every_command_in_the_readme_is_one_the_tests_run():
    """Two blocks: the set-up (``make test`` is CI itself; ``make demo`` is ``tdcr-planner demo``,
    tested with the CLI) and the CLI example, which the test below runs line by line."""
    assert _shell_blocks() == [["make test", "make demo"], _cli_example()]
    assert len(_cli_example()) <= 5 and all(c.startswith("tdcr-planner ") for c in _cli_example())


def test_the_readmes_links_resolve():
    targets = [t for t in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README) if "://" not in t]
    assert targets, "the README links into the documentation"
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert not missing, f"README links to missing files: {missing}"


@pytest.mark.slow
def test_the_readmes_cli_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for command in _cli_example():
        argv = shlex.split(command)[1:]
        assert main(argv) == 0, command
        out = capsys.readouterr().out
        if "--json" in argv or argv[0] in ("ik", "plan"):
            json.loads(out.strip().splitlines()[-1])  # the result, as one JSON object
    for name in ("plan.json", "plan.png", "run.csv", "run.png", "run.html", "run.gif"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_the_make_targets_and_install_the_readme_names_exist():
    """``make docs``, ``make bench`` and ``pip install -e .`` in the README's prose: the Makefile has
    the targets (``make test`` runs the docs build) and installs the package the same way."""
    makefile = (ROOT / "Makefile").read_text()
    for target in ("test", "demo", "docs", "bench"):
        assert re.search(rf"^{target}:", makefile, re.M), target
    assert re.search(r"pip install .*-e", makefile)
    for name in re.findall(r"`make (\w+)`", README):
        assert re.search(rf"^{name}:", makefile, re.M), name


def test_every_benchmark_make_bench_runs_imports(monkeypatch):
    """``make bench`` runs every ``benchmarks/bench_*.py``: each one imports (what a refactor of the
    package breaks first) without running (its work is under ``__main__``)."""
    import importlib.util
    import sys

    scripts = sorted((ROOT / "benchmarks").glob("bench_*.py"))
    assert len(scripts) >= 10
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # as a script's own folder is, some import others
    for script in scripts:
        name = f"_bench_{script.stem}"
        spec = importlib.util.spec_from_file_location(name, script)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up there
        try:
            spec.loader.exec_module(module)
        finally:
            del sys.modules[name]
        assert callable(getattr(module, "main", None)) or "__main__" in script.read_text(), script.name
