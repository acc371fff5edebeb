"""Per-method statistics of a campaign, with bootstrap 95 % intervals, and their Markdown table.

Success rate over every run; median tip path length and gamma over the
successful runs (a failed plan's length says nothing about the method's
paths); median wall time over the runs that returned. Intervals are
percentile bootstrap intervals (:func:`scipy.stats.bootstrap`, 2000
resamples, a fixed seed, so the same database gives the same table); a
statistic of fewer than two values has none.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.stats import bootstrap

from ..io.campaign_records import AnytimeCurves, Estimate, MethodSummary, RunRow
from .worker import PlannerStatus

__all__ = ["summarise", "markdown_summary", "anytime_curves", "CONFIDENCE"]

CONFIDENCE = 0.95
#: One run's progress rows: (time s, iterations or None, best cost or None).
ProgressRows = list[tuple[float, int | None, float | None]]
_RESAMPLES = 2000


def _estimate(values: list[float | None], statistic: Callable[..., np.ndarray]) -> Estimate | None:
    """``{"value", "low", "high"}`` of ``statistic`` (np.mean or np.median) of values; None without values."""
    x = np.asarray([v for v in values if v is not None], float)
    if x.size == 0:
        return None
    value = float(statistic(x))
    if x.size < 2:
        return {"value": value, "low": None, "high": None}
    ci = bootstrap((x,), statistic, confidence_level=CONFIDENCE, n_resamples=_RESAMPLES, method="percentile",
                   rng=np.random.default_rng(0), vectorized=True).confidence_interval
    return {"value": value, "low": float(ci.low), "high": float(ci.high)}


def summarise(rows: list[RunRow]) -> dict[str, MethodSummary]:
    """Statistics per planner configuration, in the order the rows first name them.

    Parameters
    ----------
    rows : list of RunRow
        Runs as :meth:`ResultsDB.rows <tdcr_planner.campaign.database.ResultsDB.rows>` gives them.

    Returns
    -------
    dict of str to MethodSummary
        planner name -> ``runs``, ``successes``, ``crashes``, ``timeouts``,
        ``scenes`` and the estimates ``success_rate``, ``median_length_mm``,
        ``median_gamma_per_mm``, ``median_time_s`` (each ``{"value", "low",
        "high"}`` or None).
    """
    out: dict[str, MethodSummary] = {}
    for name in dict.fromkeys(r["planner"] for r in rows):
        mine = [r for r in rows if r["planner"] == name]
        ok = [r for r in mine if r["solved"]]
        out[name] = {
            "runs": len(mine), "successes": len(ok), "scenes": len({r["scene"] for r in mine}),
            "crashes": sum(r["status"] == PlannerStatus.CRASH for r in mine),
            "timeouts": sum(r["status"] == PlannerStatus.TIMEOUT for r in mine),
            "success_rate": _estimate([float(bool(r["solved"])) for r in mine], np.mean),
            "median_length_mm": _estimate([r["solution_length"] for r in ok], np.median),
            "median_gamma_per_mm": _estimate([r["gamma"] for r in ok], np.median),
            "median_time_s": _estimate([r["time"] for r in mine], np.median),
        }
    return out


def _first_solution_s(run: RunRow, rows: ProgressRows) -> float | None:
    """When a successful run had its first solution (its first progress row with a cost, else its
    wall time), s; None for a run that did not succeed."""
    if not run["solved"]:
        return None
    costed = [t for t, _, cost in rows if cost is not None]
    return costed[0] if costed else run["time"]


def anytime_curves(rows: list[RunRow], progress: Mapping[int, ProgressRows],
                   points: int = 60) -> dict[str, AnytimeCurves]:
    """Success rate and median best cost against time per planner configuration, as Planner Arena plots.

    Parameters
    ----------
    rows : list of RunRow
        Runs as :meth:`ResultsDB.rows <tdcr_planner.campaign.database.ResultsDB.rows>` gives them.
    progress : Mapping
        :meth:`ResultsDB.progress <tdcr_planner.campaign.database.ResultsDB.progress>`.
    points : int
        Times on the grid, from 0 to the longest run.

    Returns
    -------
    dict of str to AnytimeCurves
        planner -> ``time_s`` (T,), ``success_rate`` (T,): the share of its
        runs that succeeded with their first solution by then (a success's
        final plan is certified; the time is that of the first solution the
        search found), ``median_best_cost`` (T,): the median over the runs
        with a solution by then of their best cost (None where none has one),
        ``runs_with_cost`` (T,).
    """
    longest = max((r["time"] or 0.0 for r in rows), default=0.0)
    grid = np.linspace(0.0, longest, points)
    out: dict[str, AnytimeCurves] = {}
    for name in dict.fromkeys(r["planner"] for r in rows):
        mine = [r for r in rows if r["planner"] == name]
        first = [_first_solution_s(r, progress.get(r["id"], [])) for r in mine]
        curves: AnytimeCurves = {"time_s": grid.tolist(), "success_rate": [], "median_best_cost": [],
                                 "runs_with_cost": []}
        for t in grid:
            curves["success_rate"].append(sum(f is not None and f <= t for f in first) / len(mine))
            costs = [c for c in (_cost_at(progress.get(r["id"], []), t) for r in mine) if c is not None]
            curves["median_best_cost"].append(float(np.median(costs)) if costs else None)
            curves["runs_with_cost"].append(len(costs))
        out[name] = curves
    return out


def _cost_at(rows: ProgressRows, t: float) -> float | None:
    """The best cost of a run's progress rows up to time t, or None."""
    costs = [c for s, _, c in rows if s <= t and c is not None]
    return min(costs) if costs else None


def _cell(est: Estimate | None, fmt: str, scale: float = 1.0) -> str:
    if est is None:
        return "–"
    text = f"{est['value'] * scale:{fmt}}"
    low, high = est["low"], est["high"]
    if low is not None and high is not None:
        text += f" [{low * scale:{fmt}}, {high * scale:{fmt}}]"
    return text


def markdown_summary(summary: Mapping[str, MethodSummary], title: str = "Campaign summary") -> str:
    """The summary (:func:`summarise`'s) as a Markdown table, one row per planner configuration."""
    lines = [f"# {title}", "",
             "Success: certified collision-free over the whole continuous motion, goal within 0.5 mm, "
             "valid by the method's own verdict. Medians of tip path length and gamma (curvature std of "
             "the tip path) over the successful runs, of wall time over every run that returned. "
             f"Brackets: bootstrap {CONFIDENCE:.0%} intervals (percentile, {_RESAMPLES} resamples).", "",
             "| method | scenes | runs | success rate (%) | median tip path (mm) | median gamma (1/mm) "
             "| median time (s) | crashed | timed out |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(f"| `{name}` | {s['scenes']} | {s['runs']} | {_cell(s['success_rate'], '.0f', 100.0)} "
                     f"| {_cell(s['median_length_mm'], '.1f')} | {_cell(s['median_gamma_per_mm'], '.2e')} "
                     f"| {_cell(s['median_time_s'], '.2f')} | {s['crashes']} | {s['timeouts']} |")
    return "\n".join(lines) + "\n"
