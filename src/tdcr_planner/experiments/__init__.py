"""Reproductions of the paper's tables and figures, one module per table.

``TABLES`` maps a name to ``"module:function"``; the function has the signature
``run(out_dir: Path, runs: int | None, quick: bool, progress) -> dict``: it
writes its Markdown, JSON and figures into ``out_dir`` and returns a summary
with the paper's numbers beside ours and a one-sentence ``"verdict"``.
``progress(fraction: float, text: str)`` reports progress (may be a no-op).
Modules are imported only when their table is run.
"""

from __future__ import annotations

from collections.abc import Callable

from .._registry import resolve

__all__ = ["TABLES", "get_table"]

TABLES: dict[str, str] = {
    "table2": "tdcr_planner.experiments.table2:run",
    "table3": "tdcr_planner.experiments.table3:run",
    "table4": "tdcr_planner.experiments.table4:run",
    "table5": "tdcr_planner.experiments.table5:run",
}


def get_table(name: str) -> Callable:
    """The ``run`` function of a table; ValueError listing the valid names otherwise."""
    return resolve(TABLES, name, "table")
