"""Reproductions of the paper's tables and figures, one module per table.

``TABLES`` (a :class:`~tdcr_planner.registry.Registry`) maps a name to the
table's ``run`` function, imported only when the table is run. It has the
signature ``run(out_dir: Path, runs: int | None, quick: bool, progress, engine=None) -> dict``:
it writes its Markdown, JSON and figures into ``out_dir`` and returns a summary
(:data:`TableSummary`) with the paper's numbers beside ours and a ``"verdict"``.
``progress(fraction: float, text: str)`` reports progress (may be a no-op);
``engine`` (a :class:`~tdcr_planner.campaign.engine.Engine`, default in
process) is where its runs execute (``reproduce --workers``, ``--scheduler``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from ..registry import Registry

__all__ = ["TABLES", "TableSummary", "get_table"]

#: What a table's ``run`` returns: its own JSON fields (what ``reproduce`` prints and ``summary.json``
#: keeps), different for every table; each has ``verdict`` and ``outcome``, the others are the table's.
TableSummary = Mapping[str, object]

#: The reproduced tables by name (``reproduce TABLE``).
TABLES: Registry[Callable[..., TableSummary]] = Registry("table")
for _name in ("table2", "table3", "table4", "table5"):
    TABLES.add(_name, f"tdcr_planner.experiments.{_name}:run")


def get_table(name: str) -> Callable[..., TableSummary]:
    """The ``run`` function of a table; InputError listing the valid names otherwise."""
    return TABLES[name]
