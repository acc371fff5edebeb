"""The closed loop: each period read the robot, estimate the shape, refine, send.

One cycle k, on any :class:`~tdcr_planner.link.base.RobotLink` (the loop does
not know which one it has):

1. the feedback of this period, checked by :class:`~tdcr_planner.control.watchdog.RobotChecks`
   (a fault stops the run: :class:`~tdcr_planner.control.watchdog.RobotFault`; absurd values
   become missing ones) (encoders and tip pose; None when the link has nothing: the last
   encoders are kept and the UKF only predicts; a tip pose without a unit direction,
   :func:`~tdcr_planner.estimation.ukf.tip_measurement`, is a missing measurement too);
2. UKF ``predict`` and ``update(z or None, encoders)``, then the estimated
   body at the controller's arc lengths (``estimator_ms``);
3. the controller's command from the reference window (``refiner_ms``);
4. one log row, flushed (:mod:`tdcr_planner.io.runlog`), with the command as it will go on the
   wire (``link.limit``) beside the controller's; then ``link.send(command)``, so a run killed
   at any point has logged every command that left;
5. on a ``realtime`` link, sleep to the period's deadline (a cycle that ends
   after it counts as a missed deadline); then ``link.receive()``.

Ground truth (``link.truth()``, simulation only) is used for the log and the
summary, never for control (and so are the body markers, ``link.true_body`` at
their arc lengths, logged for a calibration); a true body that is not finite (a simulation gone
wrong) stops the run as a fault. The log is opened only once the link is up. A
KeyboardInterrupt ends the run early with ``interrupted = True`` (the log keeps
every completed cycle); any other exception closes the log and the link and
propagates. Either way the link is asked to hold (``link.hold()``) before it
says bye.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..estimation.ukf import ShapeEstimator, tip_measurement
from ..io.runlog import BODY_POINTS, CycleRecord, RunLog, check_new_log, log_columns, log_row, write_meta
from ..link.base import REAL_ROBOT_MARKERS, RobotLink
from ..link.udp import check_start
from ..sim.truth import GapRecord, true_gaps
from .base import Controller
from .reference import Reference
from .watchdog import RobotChecks, RobotFault

if TYPE_CHECKING:
    from ..io.feedback import Feedback, TrueState
    from ..model.robot import Robot
    from ..planning.certify import Certificate
    from ..planning.plan import Plan
    from ..world.scene import Scene

__all__ = ["RunResult", "RunSummary", "run_closed_loop", "EXIT_COLLIDED"]

#: Exit code of ``tdcr-planner run`` when the (true) body intersected an obstacle.
EXIT_COLLIDED = 4


def _mean(a: np.ndarray) -> float:
    return float(np.mean(a)) if a.size else float("nan")


@dataclass(frozen=True)
class RunSummary:
    """The plain numbers of a run, as ``run --json`` prints them (:meth:`to_dict`).

    Attributes
    ----------
    controller : str
    cycles : int
    result : str
        ``"safe"``, ``"collided"`` (the true body entered an obstacle) or
        ``"unknown"`` (no ground truth: a real robot).
    intruded_obstacles, margin_violated_obstacles : tuple of int
        Obstacles the true body entered; obstacles whose true gap fell below the scene's clearance.
    min_true_clearance_mm, min_est_clearance_mm : float
        Smallest true and estimated gap over the run (NaN when unknown), mm.
    final_tip_error_mm : float
    compute_ms_mean, compute_ms_p99, estimator_ms_mean, refiner_ms_mean : float
        Compute per cycle (estimator + controller), ms.
    status_counts : Mapping of str to int
        Controller status -> cycles.
    missing_feedback, missed_deadlines : int
    achieved_rate_hz : float
    interrupted : bool
    log : str or None
        Path of the run log.
    plan_certified_clearance_mm, reference_certified_clearance_mm : float or None
        Certified clearance of the plan's motion and of the motion timed at the
        control period, in the run's scene (None when the run was not certified
        first, e.g. :func:`run_closed_loop` called directly).
    link_counters : Mapping of str to int or None
        Non-zero drop counters of a real-time link (None for the simulation).
    """

    controller: str
    cycles: int
    result: str
    intruded_obstacles: tuple[int, ...]
    margin_violated_obstacles: tuple[int, ...]
    min_true_clearance_mm: float
    min_est_clearance_mm: float
    final_tip_error_mm: float
    compute_ms_mean: float
    compute_ms_p99: float
    estimator_ms_mean: float
    refiner_ms_mean: float
    status_counts: Mapping[str, int]
    missing_feedback: int
    missed_deadlines: int
    achieved_rate_hz: float
    interrupted: bool
    log: str | None
    plan_certified_clearance_mm: float | None = None
    reference_certified_clearance_mm: float | None = None
    link_counters: Mapping[str, int] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON fields; the optional ones only when known."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if value is None and name in ("plan_certified_clearance_mm", "reference_certified_clearance_mm",
                                          "link_counters"):
                continue
            if isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, Mapping):
                value = dict(value)
            out[name] = value
        return out


@dataclass(frozen=True)
class RunResult:
    """Outcome of one closed-loop run.

    Attributes
    ----------
    cycles : int
        Completed control cycles.
    controller : str
    collided : bool or None
        Whether the true body intersected an obstacle (gap < 0) in any cycle;
        None without ground truth (a real robot).
    intruded : tuple of int
        Obstacles the true body intersected.
    margin_violated : tuple of int
        Obstacles whose true gap fell below the scene's clearance.
    min_true_clearance_mm, min_est_clearance_mm : float
        Smallest gap over the run (NaN when unknown).
    final_tip_error_mm : float
        Distance of the final tip (true, else measured) to the plan's final tip.
    estimator_ms, refiner_ms : ndarray, shape (cycles,)
    status_counts : Mapping of str to int
        Controller status -> cycles.
    missing_feedback : int
        Cycles without feedback or without a tip pose.
    missed_deadlines : int
        Realtime cycles that ended after their deadline.
    achieved_rate_hz : float
        Cycles per wall-clock second (realtime links), else the nominal rate.
    interrupted : bool
    log_path : Path or None
    true_gaps : ndarray, shape (cycles + 1, K)
        True gap to every obstacle per cycle (empty without ground truth).
    link_counters : Mapping of str to int or None
        Non-zero drop counters of a real-time link.
    plan_certificate, reference_certificate : Certificate or None
        The certificates :func:`tdcr_planner.simulate` checked before moving.
    """

    cycles: int
    controller: str
    collided: bool | None
    intruded: tuple[int, ...]
    margin_violated: tuple[int, ...]
    min_true_clearance_mm: float
    min_est_clearance_mm: float
    final_tip_error_mm: float
    estimator_ms: np.ndarray
    refiner_ms: np.ndarray
    status_counts: Mapping[str, int]
    missing_feedback: int
    missed_deadlines: int
    achieved_rate_hz: float
    interrupted: bool
    log_path: Path | None = None
    true_gaps: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    link_counters: Mapping[str, int] | None = None
    plan_certificate: Certificate | None = field(default=None, repr=False)
    reference_certificate: Certificate | None = field(default=None, repr=False)

    @property
    def safe(self) -> bool:
        """The run finished and the true body never entered an obstacle (False when unknown)."""
        return self.collided is False and not self.interrupted

    def summary(self) -> RunSummary:
        """The run's plain numbers (:meth:`RunSummary.to_dict` for JSON)."""
        total = self.estimator_ms + self.refiner_ms
        certs = self.plan_certificate, self.reference_certificate
        return RunSummary(
            controller=self.controller, cycles=self.cycles,
            result="unknown" if self.collided is None else ("collided" if self.collided else "safe"),
            intruded_obstacles=tuple(self.intruded), margin_violated_obstacles=tuple(self.margin_violated),
            min_true_clearance_mm=self.min_true_clearance_mm, min_est_clearance_mm=self.min_est_clearance_mm,
            final_tip_error_mm=self.final_tip_error_mm, compute_ms_mean=_mean(total),
            compute_ms_p99=float(np.percentile(total, 99)) if total.size else float("nan"),
            estimator_ms_mean=_mean(self.estimator_ms), refiner_ms_mean=_mean(self.refiner_ms),
            status_counts=dict(self.status_counts), missing_feedback=self.missing_feedback,
            missed_deadlines=self.missed_deadlines, achieved_rate_hz=self.achieved_rate_hz,
            interrupted=self.interrupted, log=None if self.log_path is None else str(self.log_path),
            plan_certified_clearance_mm=None if certs[0] is None else certs[0].min_clearance_mm,
            reference_certified_clearance_mm=None if certs[1] is None else certs[1].min_clearance_mm,
            link_counters=self.link_counters)


def _true_gaps(
    scene: Scene, robot: Robot, truth: TrueState | None, cycle: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """True gaps (K,) and true backbone (m, 3) of a link's ground truth; (None, None) without it.

    RobotFault when the true body is not finite: its gaps would compare false with everything,
    and the run would be called safe.
    """
    if truth is None:
        return None, None
    pts = np.asarray(truth.backbone, dtype=float)
    if not np.all(np.isfinite(pts)):
        raise RobotFault("nonphysical", cycle, "the simulated robot's true body is not finite (its "
                                               "parameters or state are out of any physical range)")
    return true_gaps(scene, robot, pts), pts


def run_closed_loop(plan: Plan, link: RobotLink, controller: Controller,
                    estimator: ShapeEstimator | None = None, *, log_path: str | Path | None = None,
                    reference: Reference | None = None, scene: Scene | None = None,
                    callback: Callable[[int, dict[str, Any]], None] | None = None,
                    max_cycles: int | None = None, checks: RobotChecks | None = None,
                    overwrite: bool = True, markers: ArrayLike | None = None) -> RunResult:
    """Run the plan on ``link`` with ``controller``; see the module docstring.

    This is the loop alone: :func:`tdcr_planner.simulate` certifies the plan,
    builds the link, controller and reference and calls it.

    Parameters
    ----------
    plan : Plan
    link : RobotLink
        Opened and closed by this function. Its first encoders must be within
        :data:`~tdcr_planner.link.udp.START_TOLERANCE_MM` of the plan's start, else LinkError
        before any command (:func:`~tdcr_planner.link.udp.check_start`).
    controller : Controller
        Its period should equal ``link.period``.
    estimator : ShapeEstimator, optional
        Default: the paper's UKF for ``plan.robot``.
    log_path : path, optional
        CSV run log (:func:`tdcr_planner.io.runlog.log_columns`), one flushed row per cycle.
    reference : Reference, optional
        Default: ``Reference.from_plan(plan, link.period)``.
    scene : Scene, optional
        Obstacles to check against (default: the plan's scene).
    callback : callable(k, row), optional
        Called after each logged cycle; an exception it raises ends the run.
    max_cycles : int, optional
        Stop after this many cycles.
    checks : RobotChecks, optional
        The checks of each feedback (default: :class:`RobotChecks` with its default tolerances).
    overwrite : bool
        Replace an existing log (else InputError before the link is opened).
    markers : array_like, shape (K,), optional
        Arc lengths of body markers, mm from the start of segment 1 (trusted: checked by
        :func:`tdcr_planner.simulate`): each cycle's log row also holds the link's true body
        there (:meth:`RobotLink.true_body`, columns ``m1_x .. mK_z``). InputError, once the link
        is open and before the log is, when the link has no true body (a real robot).
    """
    robot = plan.robot
    scene = plan.scene if scene is None else scene
    if abs(controller.period - link.period) > 1e-12:
        raise InputError(f"controller period {controller.period} s differs from the link's {link.period} s")
    reference = Reference.from_plan(plan, link.period) if reference is None else reference
    estimator = ShapeEstimator(robot) if estimator is None else estimator
    controller.reset()
    n_cycles = reference.cycles if max_cycles is None else min(reference.cycles, int(max_cycles))
    K = scene.n_obstacles
    body_r = 0.5 * robot.outer_diameter
    arc = controller.arc_lengths
    est_ms, ref_ms, true_gap_rows = [], [], []
    record = GapRecord(K, scene.clearance)
    statuses: Counter = Counter()
    missing = missed = 0
    min_est = np.inf
    interrupted = False
    if log_path is not None and not overwrite:
        check_new_log(log_path)  # before anything moves
    checks = RobotChecks(robot) if checks is None else checks
    # A link written before limit, sent_seq and hold (not subclassing RobotLink) gets their defaults.
    limit = link.limit if hasattr(link, "limit") else partial(RobotLink.limit, link)
    hold = link.hold if hasattr(link, "hold") else partial(RobotLink.hold, link)
    body_at = link.true_body if hasattr(link, "true_body") else partial(RobotLink.true_body, link)
    marker_s = None if markers is None else np.asarray(markers, dtype=float).reshape(-1)
    log = None
    t_start = time.monotonic()
    last_truth_tip = last_meas_tip = None
    k = 0

    def robot_clock(cycle: int) -> float:
        """The controller's clock at the feedback of ``cycle``, for the robot-clock checks, s."""
        return time.monotonic() if link.realtime else cycle * link.period

    try:
        fb: Feedback | None = link.open()
        # Deadlines count from the first feedback: the hand-shake (hello resent each period on a
        # lossy link) must not make the first cycles late and fire them in a burst.
        t_start = time.monotonic()
        fb = checks.start(fb, robot_clock(0), acks=getattr(link, "sent_seq", None) is not None)
        check_start(fb.encoders, plan.actuations[0])  # any link's robot, not only one a URL names
        if marker_s is not None and body_at(marker_s) is None:
            raise InputError(f"markers: the robot link gives no true body; {REAL_ROBOT_MARKERS}")
        # Opened only now: a link that fails to start must not have cost an earlier log its content.
        if log_path is not None:
            log = RunLog(log_path, log_columns(K, 0 if marker_s is None else len(marker_s)),
                         overwrite=overwrite)
            marked = {} if marker_s is None else {"marker_arc_lengths_mm": marker_s.tolist()}
            write_meta(log_path, {"controller": controller.name, "period_s": link.period,
                                  "realtime_link": link.realtime, "plan_method": plan.method,
                                  "plan_seed": plan.seed, "plan_metrics": plan.metrics.to_dict(),
                                  "robot": robot.to_dict(), "scene": scene.to_dict(),
                                  "body_points": BODY_POINTS, **marked})
        for k in range(n_cycles):
            deadline = t_start + (k + 1) * link.period
            z = None
            if fb is not None:
                encoders = np.asarray(fb.encoders, dtype=float)
                if fb.tip_position is not None and fb.tip_direction is not None:
                    # a direction far from unit length is no measurement (prediction only)
                    z, _ = tip_measurement(fb.tip_position, fb.tip_direction)
                    if z is not None:
                        last_meas_tip = z[:3]
            if z is None:
                missing += 1
            t0 = time.perf_counter()
            estimator.predict()
            estimator.update(z, encoders)
            points = estimator.backbone(arc, encoders)
            t1 = time.perf_counter()
            window = reference.window(k, controller.horizon)
            res = controller.step(encoders, points, window)
            t2 = time.perf_counter()
            wire = limit(res.command)
            est_ms.append(1e3 * (t1 - t0))
            ref_ms.append(1e3 * (t2 - t1))
            statuses[res.status] += 1
            est_gap = scene.geometry.gaps(points, body_r)
            true_gap, true_body = _true_gaps(scene, robot, link.truth(), k)
            if true_gap is not None and true_body is not None:  # both or neither
                true_gap_rows.append(true_gap)
                record.add(true_gap)
                last_truth_tip = true_body[-1]
            min_est = min(min_est, float(est_gap.min()) if K else np.inf)
            row = None
            if log is not None or callback is not None:
                x_est = controller.shape_state(points)
                kk = min(k, reference.cycles - 1)
                row = log_row(CycleRecord(
                    cycle=k, t=k * reference.period, feedback=fb, status=res.status,
                    message=None if res.success else res.message, sqp_iterations=res.nit,
                    encoders=encoders, command=res.command, sent=wire, reference=window.actuation[0],
                    ukf_status=estimator.last_update_status, psi=estimator.x, est_body=points,
                    est_tip=x_est[:3], est_mid=x_est[3:], ref_tip=reference.tip[kk],
                    ref_mid=reference.mid[kk],
                    est_gaps=est_gap, true_body=true_body, true_gaps=true_gap,
                    estimator_ms=1e3 * (t1 - t0), refiner_ms=1e3 * (t2 - t1),
                    markers=None if marker_s is None else body_at(marker_s)))
                if log is not None:
                    log.write(row)
            link.send(res.command)
            seq = getattr(link, "sent_seq", None)
            if seq is not None:
                checks.sent(seq, wire)
            if callback is not None and row is not None:  # a row is made whenever there is a callback
                callback(k, row)
            if link.realtime:
                now = time.monotonic()
                if now > deadline:
                    missed += 1
                else:
                    time.sleep(deadline - now)
            fb = checks.check(k + 1, link.receive(), robot_clock(k + 1))
        k = n_cycles
        true_gap, true_body = _true_gaps(scene, robot, link.truth(), k)
        if true_gap is not None and true_body is not None:
            true_gap_rows.append(true_gap)
            record.add(true_gap)
            last_truth_tip = true_body[-1]
        if fb is not None and fb.tip_position is not None:
            last_meas_tip = np.asarray(fb.tip_position, float)
    except KeyboardInterrupt:
        interrupted = True
        hold()
    except BaseException:
        hold()
        raise
    finally:
        elapsed = time.monotonic() - t_start
        if log is not None:
            log.close()
        link.close()
    cycles = len(est_ms)
    gaps = np.array(true_gap_rows, dtype=float).reshape(len(true_gap_rows), K)
    intruded, margin = record.intruded, record.margin_violated
    collided = bool(intruded) if record.cycles else None
    tip = last_truth_tip if last_truth_tip is not None else last_meas_tip
    final_err = float(np.linalg.norm(tip - plan.tip_path[-1])) if tip is not None else float("nan")
    rate = cycles / elapsed if link.realtime and elapsed > 0 else 1.0 / link.period
    counters = {k: v for k, v in link.counters().items() if v} if link.realtime else None
    return RunResult(
        cycles=cycles, controller=controller.name, collided=collided, intruded=intruded,
        margin_violated=margin, min_true_clearance_mm=record.min_clearance_mm,
        min_est_clearance_mm=float(min_est) if K else float("inf"),
        final_tip_error_mm=final_err, estimator_ms=np.array(est_ms), refiner_ms=np.array(ref_ms),
        status_counts=dict(statuses), missing_feedback=missing, missed_deadlines=missed,
        achieved_rate_hz=float(rate), interrupted=interrupted,
        log_path=None if log_path is None else Path(log_path), true_gaps=gaps, link_counters=counters)
