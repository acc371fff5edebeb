"""``run_campaign``: every (scene, method, seed) run on the engine, written to the database as it finishes."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from ..io.progress import ProgressOption, reporting
from ..model.robot import Robot
from ..world.scene import Scene
from .database import ResultsDB
from .engine import Engine, TaskResult
from .spec import MethodConfig, RunSpec, build_runs
from .worker import PlannerStatus, RunOutcome, execute_run

__all__ = ["run_campaign", "CampaignResult", "DEFAULT_RUN_TIMEOUT_S"]

#: Longest a run may take on a cluster before it is stopped, s (the default preset plans in ~2.5 s).
DEFAULT_RUN_TIMEOUT_S = 300.0


@dataclass
class CampaignResult:
    """What a campaign did.

    Attributes
    ----------
    db : Path
    total : int
        Runs of the campaign (distinct keys).
    skipped : int
        Runs already in the database (``resume``).
    ran : int
        Runs done now.
    failed : int
        Runs done now that are not a success (crashes and timeouts included).
    crashed : int
        Of those, the runs that produced no plan: an exception, a dead worker or the run timeout
        (status ``CRASH`` or ``TIMEOUT``), after their retry.
    retried : int
        Attempts that a worker death or a timeout ended and that were run again.
    wall_s : float
        Wall time of the campaign, s.
    engine : str
        Where the runs ran.
    """

    db: Path
    total: int
    skipped: int
    ran: int
    failed: int
    retried: int
    wall_s: float
    engine: str
    crashed: int = 0


def _stopped(spec: RunSpec, res: TaskResult) -> RunOutcome:
    """The outcome of a run whose retry was ended by a worker death or the timeout too."""
    status = PlannerStatus.TIMEOUT if res.failure == "timeout" else PlannerStatus.CRASH
    return RunOutcome(spec.key, status, False, float("nan"), error=res.message)


def _record(results: ResultsDB, spec: RunSpec, res: TaskResult, ids: tuple[int, int],
            plans_dir: Path) -> RunOutcome | None:
    """Write one task's result into ``results`` (its plan file into ``plans_dir``); its outcome, or
    None for an attempt a worker death or the timeout ended that is run again."""
    experiment, planner = ids
    if res.failure and not res.final:
        status = PlannerStatus.TIMEOUT if res.failure == "timeout" else PlannerStatus.CRASH
        results.record_failed_attempt(spec, experiment, planner, res.attempt, status, res.message)
        return None
    outcome = _stopped(spec, res) if res.failure else res.value
    path = None
    if outcome.plan is not None:
        file = outcome.plan.save(plans_dir / f"{spec.key[:16]}.json")
        path = os.path.relpath(file, results.path.parent)
    results.record(spec, outcome, experiment, planner, res.attempt, path)
    return outcome


def _pending(results: ResultsDB, unique: list[RunSpec], runs: int, resume: bool,
             db: Path) -> tuple[list[RunSpec], list[tuple[int, int]]]:
    """The runs of ``unique`` not yet in ``results`` and their (experiment, planner) ids; ConfigError
    for a database that holds runs when not ``resume``: two campaigns never mix by accident."""
    done = results.finished_keys()
    if done and not resume:
        raise ConfigError(f"--db {db}: holds {results.count_runs()} runs already; pass --resume to "
                          "continue that campaign or give another --db")
    todo = [s for s in unique if s.key not in done]
    return todo, [(results.experiment_id(s, runs), results.planner_id(s)) for s in todo]


def run_campaign(robot: Robot, scenes: Sequence[Scene], methods: Sequence[MethodConfig], db: str | Path, *,
                 runs: int = 1, time_budget_s: float | None = None, seed: int = 0,
                 engine: Engine | None = None, resume: bool = False, plans_dir: str | Path | None = None,
                 on_start: Callable[[int, int], None] | None = None,
                 on_run: Callable[[RunSpec, RunOutcome], None] | None = None,
                 progress: ProgressOption = True) -> CampaignResult:
    """Plan every scene with every method configuration, for the seeds ``seed`` to ``seed + runs - 1``.

    Parameters
    ----------
    robot : Robot
    scenes : sequence of Scene
    methods : sequence of MethodConfig
        (:func:`~tdcr_planner.campaign.spec.parse_methods`).
    db : path
        SQLite results database in OMPL's schema
        (:mod:`~tdcr_planner.campaign.database`); created when missing.
    runs : int
        Seeds per scene and method.
    time_budget_s : float, optional
        Every method's ``time_budget_s`` (None: its default) but the paper preset's, the paper's one
        full search (:attr:`MethodConfig.full_search <tdcr_planner.campaign.spec.MethodConfig.full_search>`).
    seed : int
        First seed.
    engine : Engine, optional
        Where runs execute (default ``Engine()``: a LocalCluster of this machine's cores).
    resume : bool
        Skip runs whose key is already in ``db``. Without it, a database that
        holds runs is refused (ConfigError), so two campaigns never mix by accident.
    plans_dir : path, optional
        Folder of the plan files (default: beside ``db``, ``<db stem>_plans``).
    on_start : callable, optional
        ``on_start(to_run, skipped)`` once the runs to do are known.
    on_run : callable, optional
        ``on_run(spec, outcome)`` after each run is written (the CLI's progress bar).
    progress : bool or callable
        True: a progress bar of the runs in a terminal or a notebook (none in a log or a pipe);
        False: none; a callable: ``progress(fraction, text)`` after each run instead
        (:mod:`tdcr_planner.io.progress`).

    Returns
    -------
    CampaignResult
        Every run is in ``db``; a run's failure (a bad scene, a dead worker,
        a timeout) is a row there, not an exception.

    Examples
    --------
    Two methods on 10 sparse scenes (minutes: not a doctest; test_campaign runs small ones):

    >>> scenes = generate_scenes(robot, "sparse", 10, rng=0)  # doctest: +SKIP
    >>> out = tp.run_campaign(robot, scenes, parse_methods("default,rrtstar"), "r.db")  # doctest: +SKIP
    """
    t0 = time.perf_counter()
    db = Path(db)
    plans_dir = Path(plans_dir) if plans_dir is not None else db.with_name(f"{db.stem}_plans")
    specs = build_runs(robot, list(scenes), list(methods), runs, time_budget_s, seed)
    unique = list({s.key: s for s in specs}.values())  # a scene given twice is one scene
    engine = engine if engine is not None else Engine()
    with ResultsDB(db) as results:
        todo, ids = _pending(results, unique, runs, resume, db)
        ran = failed = retried = crashed = 0
        if on_start is not None:
            on_start(len(todo), len(unique) - len(todo))
        with engine, reporting(progress, "campaign") as report:
            for res in engine.run(execute_run, todo):
                spec = todo[res.index]
                outcome = _record(results, spec, res, ids[res.index], plans_dir)
                if outcome is None:
                    retried += 1
                    continue
                ran += 1
                failed += not outcome.solved
                crashed += outcome.status in (PlannerStatus.CRASH, PlannerStatus.TIMEOUT)
                if on_run is not None:
                    on_run(spec, outcome)
                if report is not None:
                    report(ran / max(len(todo), 1), f"{ran}/{len(todo)} runs, {failed} failed")
    return CampaignResult(db, len(unique), len(unique) - len(todo), ran, failed, retried,
                          time.perf_counter() - t0, engine.describe(), crashed)
