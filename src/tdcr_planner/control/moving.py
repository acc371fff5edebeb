"""The closed loop's view of a world that moves: tracked obstacles, their prediction, replanning.

:class:`~tdcr_planner.control.loop.ClosedLoop` keeps one :class:`MovingWorld` when its scene has
moving obstacles (a ``motion`` table, :mod:`tdcr_planner.world.motion`) or it was given a tracker.
Each cycle :meth:`MovingWorld.observe` takes the tracker's report (or the link's, ``obstacles``
datagrams) into an :class:`~tdcr_planner.world.tracking.ObstaclePredictor` and gives the scene as
known now: the moving obstacles where the prediction has them at this cycle's time (the report is
late by the tracker's latency), the others where the scene has them. The estimator's gaps and the
controller see that scene, and the controller also each obstacle's velocity, which the MPC
refiner uses to move it over its horizon. :meth:`MovingWorld.replan` runs the remainder's checks
and replans (:mod:`.replan`) and says when the reference's progress must hold.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ClearanceLostError
from ..world.tracking import ObstaclePredictor, ObstacleReport, PredictedBalls, PredictionSettings
from .replan import Replanner, ReplanOutcome, ReplanRequest, ReplanSettings

if TYPE_CHECKING:
    from ..link.base import RobotLink
    from ..model.robot import Robot
    from ..world.scene import Scene
    from .reference import Reference

__all__ = ["MovingWorld", "ReplanStats"]

#: A still obstacle (no motion table) whose report lies farther than this from where the scene has
#: it is taken as moving from then on, mm (a tracker's noise is well below it).
STILL_TOLERANCE_MM = 3.0


@dataclass
class ReplanStats:
    """What the replanning did over a run.

    Attributes
    ----------
    checks : int
        Remainder checks answered.
    replans : int
        Checks that found the remainder no longer certified (each looked for another).
    used : int
        Remainders spliced in.
    cut_off : int
        Replans still running at their deadline.
    latencies_ms : list of float
        Compute time of each replan (checks that found the remainder certified are not counted), ms.
    held_cycles : int
        Cycles progress was held for want of a certified remainder.
    kinds : list of str
        What each spliced remainder was (``"wait 1.2 s"``, ...).
    """

    checks: int = 0
    replans: int = 0
    used: int = 0
    cut_off: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    held_cycles: int = 0
    kinds: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        """The JSON fields ``run --json`` reports (``replan_ms_p50``/``p99`` NaN without replans)."""
        lat = np.array([x for x in self.latencies_ms if math.isfinite(x)])
        pct = (lambda q: float(np.percentile(lat, q))) if lat.size else (lambda q: float("nan"))
        return {"replans": self.replans, "replans_used": self.used, "replan_ms_p50": pct(50),
                "replan_ms_p99": pct(99), "replan_checks": self.checks, "replans_cut_off": self.cut_off,
                "replan_held_cycles": self.held_cycles, "replan_kinds": list(self.kinds)}


class MovingWorld:
    """Tracked obstacles, their prediction and the replanner of one closed-loop session.

    Parameters
    ----------
    scene : Scene
        The run's scene (its obstacles' t = 0 poses are the prediction's start).
    robot : Robot
    link : RobotLink
        Asked for obstacle reports when there is no ``tracker``.
    tracker : callable(t) -> ObstacleReport or None, optional
        Checked already (:func:`~tdcr_planner.world.tracking.as_tracker`).
    prediction : PredictionSettings
    replan : ReplanSettings
    """

    def __init__(self, scene: Scene, robot: Robot, link: RobotLink,
                 tracker: Callable[[float], ObstacleReport | None] | None, prediction: PredictionSettings,
                 replan: ReplanSettings) -> None:
        self.scene, self.robot, self.link, self.tracker = scene, robot, link, tracker
        self.moving = scene.moving.copy()
        start = scene.at(0.0)
        self._home = np.array([ob.position for ob in start.obstacles]).reshape(-1, 3)
        self.predictor = ObstaclePredictor(self._home, prediction)
        self.known = start
        self.positions = self._home.copy()
        self.settings = replan
        self.replanner = Replanner(replan, link.realtime) if replan.enabled else None
        self.stats = ReplanStats()
        self._blocked_since: int | None = None
        self._lag = max(1, math.ceil(replan.deadline_ms * 1e-3 / link.period - 1e-9))

    @property
    def blocked(self) -> bool:
        """No certified remainder is known: the reference's progress holds."""
        return self._blocked_since is not None

    def observe(self, t: float) -> Scene:
        """Take the newest report and return the scene as known at run time ``t`` (s)."""
        report = self.tracker(t) if self.tracker is not None else self.link.obstacle_report()
        if report is not None:
            self.predictor.update(report)
            seen = np.isfinite(report.positions).all(axis=1)
            off = np.linalg.norm(np.where(seen[:, None], report.positions, self._home) - self._home, axis=1)
            self.moving |= seen & (off > STILL_TOLERANCE_MM) & ~self.scene.moving
        now = np.where((self.moving & self.predictor.seen)[:, None], self.predictor.predict(t), self._home)
        for k in np.flatnonzero(self.scene.moving & ~self.predictor.seen):  # no report of it yet
            now[k] = self.scene.obstacles[k].at(t).position
        self.positions = now
        self.known = self.scene.placed(now)
        return self.known

    @property
    def velocities(self) -> np.ndarray:
        """Predicted velocity of each obstacle (zero for the still ones), (K, 3) mm/s."""
        return np.where(self.moving[:, None], self.predictor.velocity, 0.0)

    def replan(self, cycle: int, progress: int, reference: Reference, margin_mm: np.ndarray,
               deformation: Callable[[], tuple[np.ndarray, np.ndarray]]) -> Reference | None:
        """One cycle of replanning: take a due answer (:class:`~tdcr_planner.control.replan.Replanner`),
        then ask again, for a remainder whose body (the model's plus the estimated deformation,
        arc lengths (m,) and offsets (m, 3) mm, which ``deformation()`` computes when a request is
        made) keeps the clearance from each moving obstacle plus its ``margin_mm`` (K,) (the
        uncertainty of the estimated gap to it, mm).

        Returns the spliced reference when a new remainder was taken (its progress is
        ``progress``), else None. ClearanceLostError when no certified remainder has been found for
        ``timeout_s``.
        """
        if self.replanner is None or not self.moving.any():
            return None
        out = self.replanner.outcome(cycle)
        spliced = None if out is None else self._take(out, cycle, progress, reference)
        if self._blocked_since is not None:
            self.stats.held_cycles += 1
            if (cycle - self._blocked_since) * self.link.period > self.settings.timeout_s + 1e-9:
                self._give_up(cycle, out)
        if not self.replanner.busy and (self.blocked or cycle % self.settings.check_every == 0):
            self._ask(cycle, progress, spliced or reference, margin_mm, deformation)
        return spliced

    def _ask(self, cycle: int, progress: int, reference: Reference, margin_mm: np.ndarray,
             deformation: Callable[[], tuple[np.ndarray, np.ndarray]]) -> None:
        period = self.link.period
        ahead = progress if self.blocked else min(progress + self._lag, reference.cycles - 1)
        balls = PredictedBalls(self.predictor.frozen(), self.scene, self.moving, margin_mm)
        deadline = time.monotonic() + 1e-3 * self.settings.deadline_ms
        self.replanner.submit(ReplanRequest(  # type: ignore[union-attr]
            cycle=cycle, apply_cycle=cycle + self._lag, t_apply=(cycle + self._lag) * period,
            progress=ahead, reference=reference, robot=self.robot, balls=balls,
            clearance_mm=self.scene.clearance, deadline=deadline, deformation=deformation()))

    def _take(self, out: ReplanOutcome, cycle: int, progress: int, reference: Reference) -> Reference | None:
        self.stats.checks += 1
        if out.answer is None:
            self.stats.cut_off += 1
        if out.request.progress != progress or out.request.reference is not reference:
            return None  # it answered for another progress (the loop held meanwhile): ask again
        if out.certified:
            self._blocked_since = None
            return None
        self.stats.replans += 1
        self.stats.latencies_ms.append(out.latency_ms)
        candidate = None if out.answer is None else out.answer.candidate
        if candidate is None:
            if self._blocked_since is None:
                self._blocked_since = cycle
            return None
        self._blocked_since = None
        self.stats.used += 1
        self.stats.kinds.append(candidate.kind)
        added = len(candidate.indices) - (reference.cycles - progress)
        return reference.spliced(progress, candidate.indices, added)

    def _give_up(self, cycle: int, out: ReplanOutcome | None) -> None:
        answer = None if out is None else out.answer
        j = -1 if answer is None else answer.obstacle
        gap = math.nan if answer is None else answer.remainder_mm
        raise ClearanceLostError(
            f"could not keep clearance: no certified remainder of the plan among the moving obstacles "
            f"for {self.settings.timeout_s:g} s (cycle {cycle}; the remainder's certified gap "
            f"{gap:.2f} mm to obstacle #{j}, required {self.scene.clearance:g} mm); the robot was told "
            "to hold", j, gap, self.scene.clearance, cycle)

    def close(self) -> None:
        """Stop the replanner's thread (a running planner is not waited for)."""
        if self.replanner is not None:
            self.replanner.close()
