"""Reproductions of the paper's tables and figures, one module per table.

``TABLES`` (a :class:`~tdcr_planner.registry.Registry`) maps a name to the
table's ``run`` function, imported only when the table is run. It has the
signature ``run(out_dir: Path, runs: int | None, quick: bool, progress, engine=None) -> dict``:
it writes its Markdown, JSON and figures into ``out_dir`` and returns a summary
with the paper's numbers beside ours and a one-sentence ``"verdict"``.
``progress`` is True (the default: a progress bar in a terminal or a notebook,
:mod:`tdcr_planner.io.progress`), False, or ``progress(fraction: float, text: str)``;
``engine`` (a :class:`~tdcr_planner.campaign.engine.Engine`, default in
process) is where its runs execute (``reproduce --workers``, ``--scheduler``).

A table module's ``OUTPUTS`` lists the files it writes (globs relative to
``out_dir``); :func:`earlier_results` finds them, so that ``reproduce`` refuses a
folder an earlier run wrote into instead of mixing that run's files with its own.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from ..io.progress import Progress, ProgressOption, reporting
from ..registry import Registry

if TYPE_CHECKING:
    from ..campaign.engine import Engine

__all__ = ["TABLES", "get_table", "earlier_results", "REPORT_OUTPUTS", "reports_progress"]

#: The reproduced tables by name (``reproduce TABLE``).
TABLES: Registry[Callable[..., dict[str, Any]]] = Registry("table")
for _name in ("table2", "table3", "table4", "table5"):
    TABLES.add(_name, f"tdcr_planner.experiments.{_name}:run")


def get_table(name: str) -> Callable[..., dict[str, Any]]:
    """The ``run`` function of a table; InputError listing the valid names otherwise."""
    return TABLES[name]


def _quiet(fraction: float, text: str = "") -> None:
    """The progress report of a caller that wants none."""


#: What a table's ``run`` returns (its summary).
_Summary = TypeVar("_Summary")


def reports_progress(desc: str) -> Callable[[Callable[..., _Summary]], Callable[..., _Summary]]:
    """Decorate a table's ``run(out_dir, runs, quick, progress, engine, **options)`` whose body calls
    ``progress(fraction, text)``: the decorated one takes a :data:`~tdcr_planner.io.progress.ProgressOption`
    (default True: a bar in a terminal or a notebook) and hands the body a callback (a no-op for none)."""

    def wrap(func: Callable[..., _Summary]) -> Callable[..., _Summary]:
        @functools.wraps(func)
        def run(out_dir: str | Path, runs: int | None = None, quick: bool = False,
                progress: ProgressOption = True, engine: Engine | None = None,
                **options: str | None) -> _Summary:
            with reporting(progress, desc) as report:
                callback: Progress = report if report is not None else _quiet
                return func(Path(out_dir), runs, quick, callback, engine, **options)

        return run

    return wrap


#: What ``reproduce all`` writes beside the tables' folders.
REPORT_OUTPUTS = ("REPORT.md", "summary.json")


def earlier_results(name: str, out_dir: str | Path) -> dict[str, list[Path]]:
    """The files of an earlier run of table ``name`` (or ``"all"``) in ``out_dir``, by glob.

    Parameters
    ----------
    name : str
        A key of :data:`TABLES`, or ``"all"`` (``REPORT.md``, ``summary.json`` and each table's
        files in its sub-folder ``out_dir/<table>``).
    out_dir : path
        The folder the table would write into.

    Returns
    -------
    dict
        Glob relative to ``out_dir`` (``"plans/*.json"``, ``"table3/fig8_*.png"``) -> the
        existing files it matches, sorted; only globs that match. A table module without
        ``OUTPUTS`` is taken to write ``<name>.*``.
    """
    out_dir = Path(out_dir)
    if name == "all":
        found = {f: [out_dir / f] for f in REPORT_OUTPUTS if (out_dir / f).is_file()}
        for table in sorted(TABLES):
            found |= {f"{table}/{g}": files for g, files in earlier_results(table, out_dir / table).items()}
        return found
    module = sys.modules.get(get_table(name).__module__)
    globs = getattr(module, "OUTPUTS", (f"{name}.*",))
    matches = {g: sorted(p for p in out_dir.glob(g) if p.is_file()) for g in globs}
    return {g: files for g, files in matches.items() if files}
