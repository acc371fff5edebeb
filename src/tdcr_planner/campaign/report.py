"""Rebuild a campaign's summary and figures from its database alone."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from ..errors import ConfigError
from ..io.campaign_records import CampaignReport
from ..io.files import atomic_write_text, write_json
from .database import ResultsDB
from .summary import anytime_curves, markdown_summary, summarise

__all__ = ["write_report", "FIGURES"]

#: Box-plot figures: file stem -> (runs column, axis label, log scale); over the successful runs but time's.
FIGURES: dict[str, tuple[Literal["solution_length", "gamma", "time"], str, bool]] = {
    "length": ("solution_length", "tip path length (mm)", False),
    "gamma": ("gamma", "gamma, curvature std of the tip path (1/mm)", True),
    "time": ("time", "wall time (s)", False)}


def write_report(db: str | Path, out_dir: str | Path) -> CampaignReport:
    """Write ``summary.md``, ``summary.json`` and the figures of the campaign in ``db`` into ``out_dir``.

    Figures: ``length.png``, ``gamma.png`` (successful runs) and ``time.png``
    (every run that returned), a box per method; ``success.png``, success
    rates with their bootstrap 95 % intervals; from the progress table
    (:func:`~.summary.anytime_curves`, as Planner Arena draws them)
    ``anytime.json``, ``success_time.png`` (success rate vs time) and
    ``cost_time.png`` (median best cost vs time). Returns a
    :class:`~tdcr_planner.io.campaign_records.CampaignReport`, ``{"summary":
    ..., "files": [...]}``. ConfigError when ``db`` is missing or holds no run.
    """
    from ..viz.campaign_plots import plot_anytime, plot_boxes, plot_success

    db, out_dir = Path(db), Path(out_dir)
    if not db.is_file():
        raise ConfigError(f"--report {db}: no such database file")
    with ResultsDB(db) as results:
        rows = results.rows()
        progress = results.progress()
    if not rows:
        raise ConfigError(f"--report {db}: the database holds no run")
    summary = summarise(rows)
    title = f"Campaign summary: {db.name}"
    files = [atomic_write_text(out_dir / "summary.md", markdown_summary(summary, title)),
             write_json(out_dir / "summary.json", summary)]
    for stem, (column, label, log) in FIGURES.items():
        values = {name: [v for r in rows if r["planner"] == name and (column == "time" or r["solved"])
                         and (v := r[column]) is not None] for name in summary}
        files.append(plot_boxes(values, out_dir / f"{stem}.png", label, f"{stem} per method ({db.name})",
                                log))
    files.append(plot_success(summary, out_dir / "success.png", f"success per method ({db.name})"))
    curves = anytime_curves(rows, progress)
    files += [write_json(out_dir / "anytime.json", curves),
              plot_anytime(curves, "success_rate", out_dir / "success_time.png", "success rate (%)",
                           f"success vs time ({db.name})", scale=100.0),
              plot_anytime(curves, "median_best_cost", out_dir / "cost_time.png",
                           "median best cost (each method's own objective)", f"cost vs time ({db.name})")]
    return {"summary": summary, "files": [str(f) for f in files]}
