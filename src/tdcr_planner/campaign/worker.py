"""One campaign run, as a worker executes it: rebuild robot and scene from their values, plan, judge.

:func:`execute_run` never raises for a failing run: an exception of the
planner (an unreachable goal, a bad option) becomes a recorded outcome with
the OMPL status ``CRASH`` and the error's text, so one bad scene costs one
row, not the campaign.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

from ..model.robot import Robot

# At the top, not in execute_run: a worker pays for these imports when it unpickles the task, before
# the run's timeout starts.
from ..planning.plan import Plan
from ..planning.planner import plan
from ..world.scene import Scene
from .spec import RunSpec

__all__ = ["PlannerStatus", "RunOutcome", "execute_run"]

#: Methods that record their certified progress rows when asked (``anytime``).
_WITH_GENERATIONS = ("code", "de")


class PlannerStatus(IntEnum):
    """OMPL's ``ompl::base::PlannerStatus::StatusType`` (the ``status`` enum of its benchmark database)."""

    UNKNOWN = 0
    INVALID_START = 1
    INVALID_GOAL = 2
    UNRECOGNIZED_GOAL_TYPE = 3
    TIMEOUT = 4
    APPROXIMATE_SOLUTION = 5
    EXACT_SOLUTION = 6
    CRASH = 7
    ABORT = 8
    INFEASIBLE = 9


@dataclass
class RunOutcome:
    """What a run produced.

    Attributes
    ----------
    key : str
        The run's :attr:`RunSpec.key`.
    status : PlannerStatus
        ``EXACT_SOLUTION`` for a success, ``APPROXIMATE_SOLUTION`` for a plan
        that is not one, ``CRASH`` for an exception or a dead worker,
        ``TIMEOUT`` for a run stopped by the campaign's run timeout.
    solved : bool
        :attr:`Plan.ok <tdcr_planner.planning.plan.Plan.ok>`: certified
        collision-free, within the goal tolerance, not rejected by its method.
    time_s : float
        Wall time of the ``plan()`` call, s (0 when it never returned).
    plan : Plan or None
    error : str
        The exception (type and message) or why the run was stopped; empty otherwise.
    host : str
        Host name of the machine that ran it.
    progress : list of (float, int or None, float or None)
        The plan's ``info["progress"]``: CoDE/DE per generation, (time since
        the run's start s, generation of the current search, the best
        certified cost so far or None: ``anytime`` of
        :func:`~tdcr_planner.planning.planner.plan_evolutionary`); the OMPL
        methods' :attr:`~tdcr_planner.planning.ompl_driver.RRTStarResult.progress`.
    """

    key: str
    status: PlannerStatus
    solved: bool
    time_s: float
    plan: Plan | None = None
    error: str = ""
    host: str = ""
    progress: list[tuple[float, int | None, float | None]] = field(default_factory=list)

    @property
    def metrics(self) -> Mapping[str, object]:
        """The plan's metrics (:class:`~tdcr_planner.planning.plan.PlanMetrics`, lengths mm, times s);
        empty without a plan."""
        return {} if self.plan is None else self.plan.metrics


def execute_run(spec: RunSpec) -> RunOutcome:
    """Run ``spec``'s plan and judge it; exceptions of the planner become a ``CRASH`` outcome."""
    host = socket.gethostname()
    options: dict[str, Any] = dict(spec.options)  # plus the anytime flag
    t0 = time.perf_counter()
    if spec.method.method in _WITH_GENERATIONS:
        options["anytime"] = True  # the certified progress rows, in the plan's info as the OMPL methods'
    try:
        robot = Robot.from_dict(spec.robot, where="<campaign robot>")
        scene = Scene.from_dict(spec.scene, where=f"scene {spec.scene.get('name', '?')}",
                                name=spec.scene.get("name", "scene"))
        result = plan(robot, scene, spec.method.method, rng=spec.seed, progress=None, **options)
    except Exception as exc:  # a failing run is data: recorded, never fatal to the campaign
        return RunOutcome(spec.key, PlannerStatus.CRASH, False, time.perf_counter() - t0,
                          error=f"{type(exc).__name__}: {exc}", host=host)
    # The anytime rows' certificates are made after the searches, outside the planner's time.
    wall = time.perf_counter() - t0 - float(result.info.get("anytime_certify_s", 0.0))
    progress = [(float(t), n, c) for t, n, c in result.info.get("progress", [])]
    status = PlannerStatus.EXACT_SOLUTION if result.ok else PlannerStatus.APPROXIMATE_SOLUTION
    return RunOutcome(spec.key, status, result.ok, wall, result, result.failure_reason or "", host, progress)

