"""The records of a campaign: a row of its results database, and the statistics of its report.

Typed dictionaries, so the values stay the plain dicts that are written to
``summary.json`` and ``anytime.json`` and read from SQLite, key for key:
:class:`RunRow` (:meth:`ResultsDB.rows <tdcr_planner.campaign.database.ResultsDB.rows>`),
:class:`Estimate` and :class:`MethodSummary`
(:func:`~tdcr_planner.campaign.summary.summarise`), :class:`AnytimeCurves`
(:func:`~tdcr_planner.campaign.summary.anytime_curves`) and :class:`CampaignReport`
(:func:`~tdcr_planner.campaign.report.write_report`). Lengths mm, times s.
"""

from __future__ import annotations

from typing import TypedDict

__all__ = ["RunRow", "Estimate", "MethodSummary", "AnytimeCurves", "CampaignReport"]


class RunRow(TypedDict):
    """One run of the database: its ``runs`` row with its planner configuration's and scene's names.

    Every column is present; None where it is NULL (not measured, or NaN and
    infinities, which the database stores as NULL). BOOLEAN and ENUM columns
    are SQLite integers (``solved`` 0 or 1, ``status`` a
    :class:`~tdcr_planner.campaign.worker.PlannerStatus` value). The database
    module's docstring says what each column means.
    """

    #: ``runs.id``, the key of its ``progress`` rows.
    id: int
    experimentid: int
    plannerid: int
    #: Name of the planner configuration (``code:preset=paper``), ``plannerConfigs.name``.
    planner: str
    #: Name of the scene, ``experiments.name``.
    scene: str
    #: Wall time of the run, s.
    time: float | None
    memory: float | None
    status: int | None
    solved: int | None
    valid_segment_fraction: float | None
    approximate_solution: int | None
    #: Goal error, mm.
    solution_difference: float | None
    #: Tip path length, mm.
    solution_length: float | None
    solution_smoothness: float | None
    #: Certified clearance, mm.
    solution_clearance: float | None
    solution_segments: int | None
    correct_solution: int | None
    correct_solution_strict: int | None
    graph_states: int | None
    #: Certified clearance, mm.
    certified_clearance: float | None
    #: Curvature std of the tip path, 1/mm.
    gamma: float | None
    #: Distance of the final tip to the goal, mm.
    goal_error: float | None
    plan_path: str | None
    fitness: float | None
    seed: int | None
    run_key: str | None
    attempts: int | None
    error: str | None
    host: str | None


class Estimate(TypedDict):
    """A statistic with its bootstrap interval (``low``, ``high`` None for fewer than two values)."""

    value: float
    low: float | None
    high: float | None


class MethodSummary(TypedDict):
    """One planner configuration's statistics (``summary.json``: planner name -> this).

    ``runs``, ``successes``, ``crashes`` and ``timeouts`` count runs,
    ``scenes`` distinct scenes; each estimate is None without values:
    ``success_rate`` (fraction in [0, 1]), ``median_length_mm`` (tip path,
    mm) and ``median_gamma_per_mm`` (1/mm) of the successful runs,
    ``median_time_s`` (s) of the runs that returned.
    """

    runs: int
    successes: int
    scenes: int
    crashes: int
    timeouts: int
    success_rate: Estimate | None
    median_length_mm: Estimate | None
    median_gamma_per_mm: Estimate | None
    median_time_s: Estimate | None


class AnytimeCurves(TypedDict):
    """One planner configuration's curves against time (``anytime.json``: planner name -> this), each (T,).

    ``time_s`` the grid, s; ``success_rate`` the fraction of its runs that
    succeeded with their first solution by then; ``median_best_cost`` the
    median best cost (the method's own objective) over the runs with a
    solution by then, None where none has one; ``runs_with_cost`` how many.
    """

    time_s: list[float]
    success_rate: list[float]
    median_best_cost: list[float | None]
    runs_with_cost: list[int]


class CampaignReport(TypedDict):
    """What :func:`~tdcr_planner.campaign.report.write_report` wrote: the summary and the files' paths."""

    summary: dict[str, MethodSummary]
    files: list[str]
