"""The closed loop: each period read the robot, estimate the shape, refine, send.

One cycle k, on any :class:`~tdcr_planner.link.base.RobotLink` (the loop does
not know which one it has):

1. the feedback of this period (encoders and tip pose; None when the link
   has nothing: the last encoders are kept and the UKF only predicts; a tip
   pose without a unit direction, :func:`~tdcr_planner.estimation.ukf.tip_measurement`,
   is a missing measurement too);
2. UKF ``predict`` and ``update(z or None, encoders)``, then the estimated
   body at the controller's arc lengths (``estimator_ms``);
3. the controller's command from the reference window (``refiner_ms``);
4. ``link.send(command)``; one log row, flushed (:mod:`.runlog`);
5. on a ``realtime`` link, sleep to the period's deadline (a cycle that ends
   after it counts as a missed deadline); then ``link.receive()``.

Ground truth (``link.truth()``, simulation only) is used for the log and the
summary, never for control. A KeyboardInterrupt ends the run early with
``interrupted = True`` (the log keeps every completed cycle); any other
exception closes the log and the link and propagates.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._toml import check_header
from ..errors import ConfigError, InputError
from ..estimation.ukf import ShapeEstimator, tip_measurement
from ..io import read_json, write_json
from ..scene import capsule_gaps
from .base import Controller
from .reference import Reference
from .runlog import ACTUATION_COLUMNS, RunLog

__all__ = ["RunResult", "run_closed_loop", "log_columns", "meta_path", "read_meta", "EXIT_COLLIDED",
           "BODY_POINTS"]

#: Exit code of ``tdcr-planner run`` when the (true) body intersected an obstacle.
EXIT_COLLIDED = 4

_ACT = ACTUATION_COLUMNS
_XYZ = ("x", "y", "z")
#: Body points logged per cycle for the estimated and the true shape (evenly along the body).
BODY_POINTS = 11


def log_columns(n_obstacles: int) -> list[str]:
    """Header of the run log for a scene with ``n_obstacles`` obstacles."""
    cols = ["cycle", "t", "status", "message", "measured", "link_status", "ukf_status",
            "est_min_clearance_mm", "true_min_clearance_mm", "estimator_ms", "refiner_ms", "sqp_iterations"]
    # Measured encoders under their bare names: the run-log contract `tdcr-planner estimate` reads.
    cols += list(_ACT) + [f"cmd_{a}" for a in _ACT] + [f"ref_{a}" for a in _ACT]
    cols += [f"tip_{c}" for c in _XYZ] + [f"dir_{c}" for c in _XYZ]
    cols += ["psi_eta1", "psi_sigma1", "psi_eta2", "psi_sigma2"]
    for name in ("est_tip", "est_mid", "ref_tip", "ref_mid", "true_tip"):
        cols += [f"{name}_{c}" for c in _XYZ]
    cols += [f"est_gap_{j}" for j in range(n_obstacles)] + [f"true_gap_{j}" for j in range(n_obstacles)]
    for name in ("est_body", "true_body"):
        cols += [f"{name}_{i}_{c}" for i in range(BODY_POINTS) for c in _XYZ]
    return cols


def meta_path(log_path: str | Path) -> Path:
    """The run's description beside its log: ``run.csv`` -> ``run.meta.json``."""
    return Path(log_path).with_suffix(".meta.json")


def _write_meta(log_path, plan, scene, controller, link) -> None:
    """Robot, scene and settings of a run, so a log can be viewed and replayed on its own."""
    write_json(meta_path(log_path), {
        "format": "tdcr-run", "version": 1, "log": Path(log_path).name, "controller": controller.name,
        "period_s": link.period, "realtime_link": link.realtime, "plan_method": plan.method,
        "plan_seed": plan.seed, "plan_metrics": plan.metrics, "robot": plan.robot.to_dict(),
        "scene": scene.to_dict(), "body_points": BODY_POINTS,
    })


def read_meta(path: str | Path) -> dict:
    """The ``run.meta.json`` written beside a run log, checked; ConfigError naming what is wrong."""
    path = Path(path)
    meta = read_json(path, "JSON run description")
    check_header(meta, "tdcr-run", 1, str(path))
    for key in ("robot", "scene"):
        if key not in meta:
            raise ConfigError(f"{path}: missing field {key!r}")
    return meta


def _even(points: np.ndarray) -> np.ndarray:
    """BODY_POINTS rows evenly spread over a (m, 3) polyline's points."""
    return points[np.linspace(0, len(points) - 1, BODY_POINTS).round().astype(int)]


@dataclass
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
    intruded : list of int
        Obstacles the true body intersected.
    margin_violated : list of int
        Obstacles whose true gap fell below the scene's clearance.
    min_true_clearance_mm, min_est_clearance_mm : float
        Smallest gap over the run (NaN when unknown).
    final_tip_error_mm : float
        Distance of the final tip (true, else measured) to the plan's final tip.
    estimator_ms, refiner_ms : ndarray, shape (cycles,)
    status_counts : dict
        Controller status -> cycles.
    missing_feedback : int
        Cycles without feedback or without a tip pose.
    missed_deadlines : int
        Realtime cycles that ended after their deadline.
    achieved_rate_hz : float
        Cycles per wall-clock second (realtime links), else the nominal rate.
    interrupted : bool
    log_path : Path or None
    """

    cycles: int
    controller: str
    collided: bool | None
    intruded: list
    margin_violated: list
    min_true_clearance_mm: float
    min_est_clearance_mm: float
    final_tip_error_mm: float
    estimator_ms: np.ndarray
    refiner_ms: np.ndarray
    status_counts: dict
    missing_feedback: int
    missed_deadlines: int
    achieved_rate_hz: float
    interrupted: bool
    log_path: Path | None = None
    true_gaps: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)

    def summary(self) -> dict:
        """Plain numbers for printing and JSON."""
        total = self.estimator_ms + self.refiner_ms
        return {
            "controller": self.controller, "cycles": self.cycles,
            "result": "unknown" if self.collided is None else ("collided" if self.collided else "safe"),
            "intruded_obstacles": self.intruded, "margin_violated_obstacles": self.margin_violated,
            "min_true_clearance_mm": self.min_true_clearance_mm,
            "min_est_clearance_mm": self.min_est_clearance_mm,
            "final_tip_error_mm": self.final_tip_error_mm,
            "compute_ms_mean": float(np.mean(total)) if total.size else float("nan"),
            "compute_ms_p99": float(np.percentile(total, 99)) if total.size else float("nan"),
            "estimator_ms_mean": float(np.mean(self.estimator_ms)) if total.size else float("nan"),
            "refiner_ms_mean": float(np.mean(self.refiner_ms)) if total.size else float("nan"),
            "status_counts": dict(self.status_counts), "missing_feedback": self.missing_feedback,
            "missed_deadlines": self.missed_deadlines, "achieved_rate_hz": self.achieved_rate_hz,
            "interrupted": self.interrupted,
            "log": None if self.log_path is None else str(self.log_path),
        }


def _true_gaps(scene, robot, truth):
    if truth is None:
        return None, None
    pts = np.asarray(truth.backbone, dtype=float)
    return capsule_gaps(pts, scene.centers, scene.radii, 0.5 * robot.outer_diameter), pts[-1]


def run_closed_loop(plan, link, controller: Controller, estimator: ShapeEstimator | None = None, *,
                    log_path: str | Path | None = None, reference: Reference | None = None,
                    scene=None, callback: Callable[[int, dict], None] | None = None,
                    max_cycles: int | None = None) -> RunResult:
    """Run the plan on ``link`` with ``controller``; see the module docstring.

    Parameters
    ----------
    plan : Plan
    link : RobotLink
        Opened and closed by this function.
    controller : Controller
        Its period should equal ``link.period``.
    estimator : ShapeEstimator, optional
        Default: the paper's UKF for ``plan.robot``.
    log_path : path, optional
        CSV run log (:func:`log_columns`), one flushed row per cycle.
    reference : Reference, optional
        Default: ``Reference.from_plan(plan, link.period)``.
    scene : Scene, optional
        Obstacles to check against (default: the plan's scene).
    callback : callable(k, row), optional
        Called after each logged cycle; an exception it raises ends the run.
    max_cycles : int, optional
        Stop after this many cycles.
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
    statuses: Counter = Counter()
    missing = missed = 0
    min_est = np.inf
    interrupted = False
    log = RunLog(log_path, log_columns(K)) if log_path is not None else None
    if log_path is not None:
        _write_meta(log_path, plan, scene, controller, link)
    t_start = time.monotonic()
    last_truth_tip = last_meas_tip = None
    k = 0
    try:
        fb = link.open()
        # Deadlines count from the first feedback: the hand-shake (hello resent each period on a
        # lossy link) must not make the first cycles late and fire them in a burst.
        t_start = time.monotonic()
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
            link.send(res.command)
            est_ms.append(1e3 * (t1 - t0))
            ref_ms.append(1e3 * (t2 - t1))
            statuses[res.status] += 1
            est_gap = capsule_gaps(points, scene.centers, scene.radii, body_r)
            truth = link.truth()
            true_gap, true_tip = _true_gaps(scene, robot, truth)
            if true_gap is not None:
                true_gap_rows.append(true_gap)
                last_truth_tip = true_tip
            min_est = min(min_est, float(est_gap.min()) if K else np.inf)
            if log is not None or callback is not None:
                row = _row(k, fb, res, encoders, estimator, controller, points, window, reference,
                           est_gap, true_gap, true_tip, 1e3 * (t1 - t0), 1e3 * (t2 - t1), truth)
                if log is not None:
                    log.write(row)
                if callback is not None:
                    callback(k, row)
            if link.realtime:
                now = time.monotonic()
                if now > deadline:
                    missed += 1
                else:
                    time.sleep(deadline - now)
            fb = link.receive()
        k = n_cycles
        true_gap, true_tip = _true_gaps(scene, robot, link.truth())
        if true_gap is not None:
            true_gap_rows.append(true_gap)
            last_truth_tip = true_tip
        if fb is not None and fb.tip_position is not None:
            last_meas_tip = np.asarray(fb.tip_position, float)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        elapsed = time.monotonic() - t_start
        if log is not None:
            log.close()
        link.close()
    cycles = len(est_ms)
    gaps = np.array(true_gap_rows, dtype=float).reshape(len(true_gap_rows), K)
    if true_gap_rows:
        intruded = [int(j) for j in np.nonzero(np.any(gaps < 0, axis=0))[0]]
        margin = [int(j) for j in np.nonzero(np.any(gaps < scene.clearance, axis=0))[0]]
        collided: bool | None = bool(intruded)
        min_true = float(gaps.min()) if gaps.size else float("inf")
    else:
        intruded, margin, collided, min_true = [], [], None, float("nan")
    tip = last_truth_tip if last_truth_tip is not None else last_meas_tip
    final_err = float(np.linalg.norm(tip - plan.tip_path[-1])) if tip is not None else float("nan")
    rate = cycles / elapsed if link.realtime and elapsed > 0 else 1.0 / link.period
    return RunResult(cycles, controller.name, collided, intruded, margin, min_true,
                     float(min_est) if K else float("inf"), final_err, np.array(est_ms), np.array(ref_ms),
                     dict(statuses), missing, missed, float(rate), interrupted,
                     None if log_path is None else Path(log_path), gaps)


def _row(k, fb, res, encoders, estimator, controller, points, window, reference, est_gap, true_gap,
         true_tip, est_ms, ref_ms, truth) -> dict:
    row = {"cycle": k, "t": k * reference.period, "status": res.status,
           "message": None if res.success else res.message, "measured": fb is not None,
           "link_status": None if fb is None else int(fb.status), "ukf_status": estimator.last_update_status,
           "est_min_clearance_mm": float(est_gap.min()) if est_gap.size else None,
           "true_min_clearance_mm": None if true_gap is None or not true_gap.size else float(true_gap.min()),
           "estimator_ms": est_ms, "refiner_ms": ref_ms, "sqp_iterations": res.nit}
    row.update({a: float(v) for a, v in zip(_ACT, encoders, strict=True)})
    for name, values in (("cmd", res.command), ("ref", window.actuation[0])):
        row.update({f"{name}_{a}": float(v) for a, v in zip(_ACT, values, strict=True)})
    tip = None if fb is None else fb.tip_position
    direction = None if fb is None else fb.tip_direction
    for name, values in (("tip", tip), ("dir", direction)):
        if values is not None:
            row.update({f"{name}_{c}": float(v) for c, v in zip(_XYZ, values, strict=True)})
    row.update(dict(zip(("psi_eta1", "psi_sigma1", "psi_eta2", "psi_sigma2"), map(float, estimator.x),
                        strict=True)))
    x_est = controller.shape_state(points)
    kk = min(k, reference.cycles - 1)
    for name, values in (("est_tip", x_est[:3]), ("est_mid", x_est[3:]), ("ref_tip", reference.tip[kk]),
                         ("ref_mid", reference.mid[kk]), ("true_tip", true_tip)):
        if values is not None:
            row.update({f"{name}_{c}": float(v) for c, v in zip(_XYZ, values, strict=True)})
    row.update({f"est_gap_{j}": float(g) for j, g in enumerate(est_gap)})
    if true_gap is not None:
        row.update({f"true_gap_{j}": float(g) for j, g in enumerate(true_gap)})
    bodies = [("est_body", points)] + ([] if truth is None else [("true_body", np.asarray(truth.backbone))])
    for name, pts in bodies:
        row.update({f"{name}_{i}_{c}": float(v) for i, p in enumerate(_even(pts))
                    for c, v in zip(_XYZ, p, strict=True)})
    return row
