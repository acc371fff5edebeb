"""Rebuild a campaign's summary and figures from its database alone."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..io.files import atomic_write_text, write_json
from .database import ResultsDB
from .summary import markdown_summary, summarise

__all__ = ["write_report", "FIGURES"]

#: Box-plot figures: file stem -> (runs column, axis label, log scale); over the successful runs but time's.
FIGURES = {"length": ("solution_length", "tip path length (mm)", False),
           "gamma": ("gamma", "gamma, curvature std of the tip path (1/mm)", True),
           "time": ("time", "wall time (s)", False)}


def write_report(db: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Write ``summary.md``, ``summary.json`` and the figures of the campaign in ``db`` into ``out_dir``.

    Figures: ``length.png``, ``gamma.png`` (successful runs) and ``time.png``
    (every run that returned), a box per method; ``success.png``, success
    rates with their bootstrap 95 % intervals. Returns ``{"summary": ...,
    "files": [...]}``. ConfigError when ``db`` is missing or holds no run.
    """
    from ..viz.campaign_plots import plot_boxes, plot_success

    db, out_dir = Path(db), Path(out_dir)
    if not db.is_file():
        raise ConfigError(f"--report {db}: no such database file")
    with ResultsDB(db) as results:
        rows = results.rows()
    if not rows:
        raise ConfigError(f"--report {db}: the database holds no run")
    summary = summarise(rows)
    title = f"Campaign summary: {db.name}"
    files = [atomic_write_text(out_dir / "summary.md", markdown_summary(summary, title)),
             write_json(out_dir / "summary.json", summary)]
    for stem, (column, label, log) in FIGURES.items():
        values = {name: [r[column] for r in rows if r["planner"] == name and r[column] is not None
                         and (column == "time" or r["solved"])] for name in summary}
        files.append(plot_boxes(values, out_dir / f"{stem}.png", label, f"{stem} per method ({db.name})",
                                log))
    files.append(plot_success(summary, out_dir / "success.png", f"success per method ({db.name})"))
    return {"summary": summary, "files": [str(f) for f in files]}
