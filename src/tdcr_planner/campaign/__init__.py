"""Planning campaigns: many scenes x methods x seeds on a Dask cluster, results in OMPL's benchmark database.

* :mod:`.generator`: random scene families, feasible by construction;
* :mod:`.spec`: what runs (``--scenes``, ``--methods``, run keys);
* :mod:`.engine`: where (in process, a LocalCluster, or a running cluster);
* :mod:`.worker`: one run on a worker; :mod:`.runner`: the campaign loop;
* :mod:`.database`: the SQLite results (OMPL's schema plus our columns);
* :mod:`.summary`, :mod:`.report`: statistics with bootstrap intervals, figures;
* the records they read and return (:class:`RunRow`, :class:`MethodSummary`, :class:`Estimate`,
  :class:`AnytimeCurves`, :class:`CampaignReport`), typed dicts of
  :mod:`tdcr_planner.io.campaign_records`.
"""

from __future__ import annotations

from ..io.campaign_records import AnytimeCurves, CampaignReport, Estimate, MethodSummary, RunRow
from .database import ResultsDB
from .engine import Engine, TaskFailed, TaskResult
from .report import write_report
from .runner import DEFAULT_RUN_TIMEOUT_S, CampaignResult, run_campaign
from .spec import MethodConfig, OptionValue, RunSpec, build_runs, parse_methods, parse_scenes
from .summary import markdown_summary, summarise
from .worker import PlannerStatus, RunOutcome, execute_run

__all__ = ["run_campaign", "CampaignResult", "DEFAULT_RUN_TIMEOUT_S", "Engine", "TaskFailed", "TaskResult",
           "ResultsDB", "write_report", "MethodConfig", "RunSpec", "build_runs", "parse_methods",
           "parse_scenes",
           "markdown_summary", "summarise", "PlannerStatus", "RunOutcome", "execute_run", "OptionValue",
           "RunRow", "Estimate", "MethodSummary", "AnytimeCurves", "CampaignReport"]
