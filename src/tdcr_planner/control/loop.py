"""The closed loop: each period read the robot, estimate the shape, refine, send.

:class:`ClosedLoop` is one session on a robot link, in the shape of scipy's
``DifferentialEvolutionSolver``: :meth:`~ClosedLoop.start`, one :meth:`~ClosedLoop.step` per
control cycle, :meth:`~ClosedLoop.finish` (or :meth:`~ClosedLoop.run` for all three); a
:class:`~tdcr_planner.control.recorder.RunRecorder` records each cycle.
:func:`tdcr_planner.simulate` certifies a plan and runs it through one.

One cycle k (:meth:`ClosedLoop.step`), on any :class:`~tdcr_planner.link.base.RobotLink` (the loop does
not know which one it has):

1. the feedback of this period, checked by :class:`~tdcr_planner.control.watchdog.RobotChecks`
   (a fault stops the run: :class:`~tdcr_planner.control.watchdog.RobotFault`; absurd values
   become missing ones) (encoders and tip pose; None when the link has nothing: the last
   encoders are kept and the UKF only predicts; a tip pose without a unit direction,
   :func:`~tdcr_planner.estimation.ukf.tip_measurement`, is a missing measurement too);
2. UKF ``predict`` and ``update(z or None, encoders)``, then the estimated
   body at the controller's arc lengths and the body of each sigma point, which give per obstacle
   the gap, its sigma and its lower bound (:class:`LoopSettings`) (``estimator_ms``);
3. the controller's command from the reference window, told the uncertainty margin
   (:attr:`Controller.gap_margin`) (``refiner_ms``);
4. the recorder's record of the cycle (the log row, flushed, :mod:`tdcr_planner.io.runlog`), with
   the command as it will go on the wire (``link.limit``) beside the controller's; then
   ``link.send(command)``, so a run killed at any point has logged every command that left;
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

Pre-flight (:meth:`ClosedLoop.start`): before the first motion command the start is held for
``settle_s`` with the estimator running (log rows of negative cycle index and time, status
``"settle"``; they are not cycles of the run), then each obstacle's settled gap lower bound (the
window's mean estimate, its body anchored at the measured tip, whose noise the window averages,
less k of its sigma: :class:`LoopSettings`)
is compared with the scene's clearance: below it, :class:`~tdcr_planner.errors.StartNotClearError`,
after a hold and bye, unless forced; undecided (the lower bound below the clearance, the upper
bound above it), held on and judged again up to ``settle_max_s`` (:func:`settling_looks`,
:func:`sequential_k`). The settling's rows are logged when it ends, numbered back from -1.

The cycle counter and the reference's progress are apart (:attr:`ClosedLoop.cycle`,
:attr:`ClosedLoop.progress`): with ``recover_s`` set and a controller that restores clearance,
progress holds (a stationary reference window) while a gap's lower bound is below the scene's
clearance, and :class:`~tdcr_planner.errors.ClearanceLostError` ends the run when it stays
there longer. An obstacle tracker consulted each cycle
and a replanned remainder spliced into :attr:`ClosedLoop.reference` act on the session between
:meth:`~ClosedLoop.start` and :meth:`~ClosedLoop.finish`, and :class:`LoopSettings` is where
their settings belong.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple, Self

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq
from scipy.stats import multivariate_normal, norm

from ..errors import ClearanceLostError, InputError, StartNotClearError
from ..estimation.ukf import ShapeEstimator, tip_measurement
from ..link.base import RobotLink
from ..link.udp import check_start
from ..sim.truth import true_gaps
from ..world.tracking import PredictionSettings, Tracker, as_tracker
from .base import Controller, RefinerResult
from .cycle import Cycle
from .moving import MovingWorld, ReplanStats
from .recorder import RunRecorder
from .reference import Reference
from .replan import ReplanSettings
from .watchdog import CheckSettings, RobotChecks, RobotFault

if TYPE_CHECKING:
    from ..io.feedback import Feedback, TrueState
    from ..io.runlog import LogRow
    from ..model.robot import Robot
    from ..planning.certify import Certificate
    from ..planning.plan import Plan
    from ..world.scene import Scene

__all__ = ["ClosedLoop", "Cycle", "LoopSettings", "RunRecorder", "RunResult", "RunSummary", "run_closed_loop",
           "EXIT_COLLIDED", "StartNotClearError", "StartNotClearWarning"]

#: Exit code of ``tdcr-planner run`` when the (true) body intersected an obstacle.
EXIT_COLLIDED = 4


class StartNotClearWarning(UserWarning):
    """A start the pre-flight check found too close to an obstacle is being left because it was forced."""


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
        ``"collided"`` (the true body entered an obstacle), ``"interrupted"`` (the run stopped
        early, Ctrl-C or SIGTERM, without that), ``"safe"`` (it finished and the true body
        never entered an obstacle) or ``"unknown"`` (it finished without ground truth: a real
        robot); :attr:`RunResult.verdict`.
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
    min_est_clearance_lower_mm : float
        Smallest lower bound of an estimated gap over the run (``mean - k sigma``,
        :class:`LoopSettings`), mm.
    replan : Mapping or None
        Among moving obstacles, what the replanning did (:meth:`ReplanStats.to_dict
        <tdcr_planner.control.moving.ReplanStats.to_dict>`: ``replans``, ``replans_used``,
        ``replan_ms_p50``, ``replan_ms_p99``, ...), reported at the top level of :meth:`to_dict`;
        None in a still world.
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
    min_est_clearance_lower_mm: float = float("nan")
    replan: Mapping[str, object] | None = None

    def to_dict(self) -> dict[str, object]:
        """The summary as JSON fields (the gaps' lower bound beside the estimated and the true minimum);
        the optional ones only when known."""
        out: dict[str, Any] = {}
        names = [n for n in self.__dataclass_fields__ if n not in ("min_est_clearance_lower_mm", "replan")]
        names.insert(names.index("min_est_clearance_mm") + 1, "min_est_clearance_lower_mm")
        for name in names:
            value = getattr(self, name)
            if value is None and name in ("plan_certified_clearance_mm", "reference_certified_clearance_mm",
                                          "link_counters"):
                continue
            if isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, Mapping):
                value = dict(value)
            out[name] = value
        if self.replan is not None:
            out.update(self.replan)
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
    min_est_clearance_lower_mm : float
        Smallest lower bound of an estimated gap over the run, mm.
    settling_cycles : int
        Periods the pre-flight held the start before the first cycle (each sent a command).
    replan : ReplanStats or None
        What the replanning did among moving obstacles (None in a still world).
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
    min_est_clearance_lower_mm: float = float("nan")
    settling_cycles: int = 0
    replan: ReplanStats | None = None

    @property
    def verdict(self) -> str:
        """``"collided"``, else ``"interrupted"``, else ``"safe"`` or ``"unknown"`` (no ground truth)."""
        if self.collided:
            return "collided"
        if self.interrupted:
            return "interrupted"
        return "unknown" if self.collided is None else "safe"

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
            result=self.verdict,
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
            link_counters=self.link_counters, min_est_clearance_lower_mm=self.min_est_clearance_lower_mm,
            replan=None if self.replan is None else self.replan.to_dict())


class _Estimate(NamedTuple):
    """One estimator cycle (:meth:`ClosedLoop._estimate`): the tip measurement (6,) or None, the
    estimated body (m, 3) mm, per obstacle the gap, its sigma and its lower bound (K,) mm, the
    compute time, ms, per obstacle the part of its sigma from the filter's covariance, mm, and
    the junction's weight (:func:`junction_weight`) at its nearest body point (K,), and the body of
    each sigma point (2 n + 1, m, 3) mm (row 0: the estimated body); in the settling window also
    the accepted measurement's tip less the estimate's (:meth:`ClosedLoop._settle`)."""

    z: np.ndarray | None
    body: np.ndarray
    gaps: np.ndarray
    sigma: np.ndarray
    lower: np.ndarray
    ms: float
    sigma_p: np.ndarray
    junction: np.ndarray
    bodies: np.ndarray
    tip_residual: np.ndarray | None = None  # the settling window's: measured tip less the estimate's (3,) mm


def junction_weight(robot: Robot, s: ArrayLike) -> np.ndarray:
    """Weight (n,) of :attr:`LoopSettings.junction_sigma_mm` at arc lengths ``s`` (n,) mm: 1 over
    the rigid link between the segments, linear to 0 at the base and at the middle of segment 2."""
    g = robot.geometry
    s = np.asarray(s, dtype=float)
    return np.clip(np.minimum(s / g.L1, 1.0 - (s - g.L1 - g.Lmid) / (0.5 * g.L2)), 0.0, 1.0)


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



#: The most looks the pre-flight takes at a held start: a longer ``settle_max_s`` spreads them
#: out rather than adding more (each further look raises the boundary a little and the integral
#: behind it costs seconds past 6).
MAX_SETTLING_WINDOWS = 4
#: The most the first look's k may be above the last's: over a hold more than 4 times the first
#: window the boundary's exponent is lowered from O'Brien and Fleming's 1/2 to keep it
#: (:func:`sequential_k`). Much of the settled sigma, the model error, does not average down, so
#: a first look stricter still would only hold starts that are clear.
FIRST_LOOK_K_RATIO = 2.0


def settling_looks(settings: LoopSettings, period: float, moving: bool = False) -> tuple[int, ...]:
    """When the pre-flight judges a held start: the periods held by each look, increasing (``()``:
    no settling and no check; a ``settle_s`` shorter than a period is one).

    The first look is after ``settle_s``; while undecided, further ones every ``settle_s`` up to
    ``settle_max_s`` (never past it), or, when that would be more than
    :data:`MAX_SETTLING_WINDOWS` looks, that many spaced geometrically from the first to
    ``settle_max_s`` (each a constant factor more estimates than the one before). One look with
    ``settle_max_s`` None, shorter than two windows, or among ``moving`` obstacles (the world does
    not wait). At a control period of ``period`` s.
    """
    n = 0 if settings.settle_s == 0 else max(1, round(settings.settle_s / period))
    if n == 0:
        return ()
    most = 0 if settings.settle_max_s is None or moving else int(settings.settle_max_s / period + 1e-9)
    if most < 2 * n:
        return (n,)
    if most // n <= MAX_SETTLING_WINDOWS:
        return tuple(int(n * i) for i in range(1, most // n + 1))
    # the factor is above 4^(1/3) = 1.59 from at least one period: rounded, the looks stay apart
    return tuple(int(x) for x in np.round(np.geomspace(n, most, MAX_SETTLING_WINDOWS)))


@lru_cache(maxsize=32)
def sequential_k(confidence: float, looks: tuple[int, ...]) -> tuple[float, ...]:
    """The k of the lower bound ``mean - k sigma`` at each look of :func:`settling_looks` (the
    estimates held by then pooled), so that a gap exactly at the limit passes at any of them with
    probability ``1 - confidence`` in all: a group-sequential test's boundary of Wang and
    Tsiatis's family, ``k_i = c (N / n_i)^p`` (``n_i`` the look's estimates, ``N`` the last's;
    the running means correlated by ``sqrt(n_i / n_j)``), with O'Brien and Fleming's ``p = 1/2``
    as long as the first look's k stays within :data:`FIRST_LOOK_K_RATIO` times the last's, and
    the p that keeps it there over a longer hold. It is strict at the early looks, where a start
    far from the clearance passes anyway, and close to ``Phi^-1(confidence)`` at the last, where
    the starts near the clearance are decided: 2.33 for one look; 4.74, 3.35, 2.74, 2.37 for 4
    equal ones at 0.99. (A constant k, Pocock's, is 2.70 at each of 4; 2.33 at each of 4 would
    let such a gap pass with probability 0.027.)
    """
    k1 = float(norm.ppf(confidence))
    if len(looks) <= 1:
        return (k1,) * len(looks)
    n = np.asarray(looks, dtype=float)
    corr = np.sqrt(np.minimum.outer(n, n) / np.maximum.outer(n, n))
    p = min(0.5, np.log(FIRST_LOOK_K_RATIO) / np.log(n[-1] / n[0]))
    shape = (n[-1] / n) ** p
    none_pass = multivariate_normal(np.zeros(len(n)), corr, seed=0)  # seeded: the same k every time
    # c is at least k1 (the last look alone passes it at 1 - confidence) and at most the Bonferroni
    # bound's (which passes it at most that). The bracket starts below k1: there the early looks,
    # strict, add so little that the integral's rounding can take the difference below zero.
    bonferroni = float(norm.ppf(1.0 - (1.0 - confidence) / len(n)))
    c = brentq(lambda c: 1.0 - none_pass.cdf(c * shape) - (1.0 - confidence), k1 - 0.05,
               bonferroni + 0.01, xtol=1e-4)
    return tuple(float(x) for x in max(c, k1) * shape)


def _less_noise(residuals: np.ndarray) -> float:
    """The length of the mean of residuals (n, 3) less what their noise gives it: ``sqrt(max(0,
    |mean|^2 - trace(cov) / n))``, mm (the expected squared length of a mean of pure noise is
    ``trace(cov) / n``)."""
    mean = residuals.mean(axis=0)
    noise = residuals.var(axis=0, ddof=1).sum() / len(residuals)
    return float(np.sqrt(np.maximum(0.0, mean @ mean - noise)))  # NaN stays NaN


@dataclass(frozen=True)
class LoopSettings:
    """How a closed-loop session runs, apart from its robot, plan and algorithms.

    Attributes
    ----------
    max_cycles : int, optional
        Stop after this many cycles (None: when the reference ends).
    checks : CheckSettings
        Tolerances of the checks of each feedback (:class:`RobotChecks`).
    confidence : float
        One-sided confidence of each gap's lower bound, in (0.5, 1): the lower bound is
        ``mean - k sigma`` with ``k = Phi^-1(confidence)``, the standard normal quantile
        (0.99: k = 2.326), the gap's sigma the estimator's covariance pushed through the body
        (:meth:`ShapeEstimator.spread`) combined with ``model_sigma_mm``. The controller keeps
        the lower bound, not the mean, away from the obstacles (:attr:`Controller.gap_margin`).
    model_sigma_mm : float
        The model-error floor: a standard deviation of each gap that the estimator's covariance
        leaves out, because the estimator's model is not the robot's (friction, twist, a body
        between the tip and the base that the tip pose does not see); the gap's sigma is
        ``sqrt(sigma_P^2 + model_sigma_mm^2 + (junction_sigma_mm w)^2)``, mm. The defaults are
        set by the measured coverage of the true gap by the lower bound on simulated robots
        other than the benchmark's (user guide, command-line tour, "Uncertainty and the
        pre-flight").
    junction_sigma_mm : float
        The model error the motion builds up between the segments: friction and hysteresis bend
        the body away from the model most at the junction, which is farthest from both what is
        known (the clamped base) and what is measured (the tip's pose). For an obstacle whose
        nearest point of the estimated body lies at arc length s, it adds ``junction_sigma_mm w(s)``
        in quadrature, with ``w`` 1 over the rigid link between the segments, falling linearly to
        0 at the base and at the middle of segment 2 (:func:`junction_weight`), mm. Not part of
        the pre-flight's bound: a robot holding its start has not moved.
    settled_sigma_mm, settled_junction_sigma_mm, settled_residual_factor : float
        The pre-flight's model error: the robot holds still over the settling window, so the
        window's mean estimated gap is judged, each estimate's body first anchored at the tip
        position it measured (moved by s / L times the measured tip less the estimate's: the
        estimate's tip stays off the measured one at rest, a bias the window does not average out),
        its sigma ``sqrt(sigma_A^2 + settled_sigma_mm^2 + (settled_junction_sigma_mm w)^2 +
        (settled_residual_factor r w)^2 + s_w^2 / n)``: ``sigma_A`` the filter's covariance pushed
        through the anchored body (each sigma point's body anchored at the same measured tip, the
        last estimate's), ``w`` the junction's weight as above, ``r`` the tip residual, mm: the
        length of the window's mean measured tip less the estimate's, less its noise
        (``sqrt(max(0, |mean|^2 - trace(cov) / n))``), what the estimate's shape cannot fit, which
        grows with its error between the segments (on friction robots far from the model, the
        correlation of the two was 0.84), and ``s_w`` the anchored gap's standard deviation over
        the window's n estimates (the cycle-to-cycle noise, of the measured tip where it is
        anchored, that ``model_sigma_mm`` covers in a single estimate). mm, mm and a factor:
        the part of the model error that does not average out at rest, before any motion built
        up hysteresis; set by the measured coverage of the true settled gap by this bound at the
        nearest obstacle, on held starts of simulated robots other than the benchmark's
        (``benchmarks/README.md``, "The pre-flight's refusals of safe starts"): there the
        junction terms and the filter's covariance cover it, and ``settled_sigma_mm`` is 0. The
        bound covers the tracker's noise, not a bias of its registration to the robot's base
        (the simulated trackers have none): where the measured tip locates the body (an obstacle
        beside the tip) such a bias moves the settled gap one to one and only
        ``settled_sigma_mm`` stands for it; on a real rig set it to the tracker's registration
        accuracy (``run --mocap-registration-mm``).
    settle_s : float
        The pre-flight: the start is held this long (whole periods, rounded) with the estimator
        running before the first motion command, and then each obstacle's settled gap lower
        bound (above) must be at least the scene's clearance, else :class:`StartNotClearError`
        and nothing moves.
        0 (the default of a session built by hand, which starts as its caller decides) skips the
        settling and the check; :class:`~tdcr_planner.pipeline.SimulationSettings`, and so
        :func:`tdcr_planner.simulate`, ``run`` and ``move``, settle 0.5 s.
    settle_max_s : float or None
        While the pre-flight is undecided after a look (an obstacle's lower bound below the
        clearance, and every obstacle's upper bound ``mean + k sigma`` above it), the start is held
        and judged again on all its estimates, every ``settle_s`` up to this many seconds in all
        (at most :data:`MAX_SETTLING_WINDOWS` looks, spaced geometrically over a longer hold:
        :func:`settling_looks`); an obstacle whose upper bound is below the clearance refuses at
        once. Each look's lower bound is judged with the k that keeps ``confidence`` over all the
        looks (:func:`sequential_k`; one look: ``Phi^-1(confidence)``). None, or less than two
        windows: one look. Among moving obstacles one look always (the world does not wait).
        :class:`~tdcr_planner.pipeline.SimulationSettings`: 4 s.
    recover_s : float or None
        With a controller that restores clearance (:attr:`Controller.restores_clearance`, the MPC):
        while a gap's lower bound is below the scene's clearance the reference's progress is held
        (the refiner pushes away) and resumes once it is restored; not restored within this many
        seconds, :class:`~tdcr_planner.errors.ClearanceLostError` (hold, bye). None (a session
        built by hand) never holds; ``simulate`` and ``run``: 2 s.
    goal_filter_s : float
        While the reference holds its goal (its final hold), the controller steers from the
        measured tip, filtered with this time constant, s (an exponential average of its offset
        from the model tip of the encoders, started where the controller steered the tip (its
        :attr:`~tdcr_planner.control.base.Controller.tracking_offset`, else the estimate's),
        taking the measurements the estimator accepted), and not from the estimated body's tip.
        At rest the measurement's average is the tip, where the estimate's few shape parameters
        fit position and direction together and leave up to 1-2 mm of position bias, and its
        noise (0.5 mm) steered unfiltered makes the tip wander by as much.
    replan : ReplanSettings
        Checking the reference's remainder among moving obstacles and replacing it
        (:mod:`~tdcr_planner.control.replan`; only when the world moves).
    prediction : PredictionSettings
        How tracked obstacles are predicted (:class:`~tdcr_planner.world.tracking.ObstaclePredictor`).
    """

    max_cycles: int | None = None
    checks: CheckSettings = field(default_factory=CheckSettings)
    confidence: float = 0.99
    settle_s: float = 0.0
    settle_max_s: float | None = None
    recover_s: float | None = None
    model_sigma_mm: float = 0.7
    junction_sigma_mm: float = 1.6
    settled_sigma_mm: float = 0.0
    settled_junction_sigma_mm: float = 0.6
    settled_residual_factor: float = 1.0
    goal_filter_s: float = 0.4
    replan: ReplanSettings = field(default_factory=ReplanSettings)
    prediction: PredictionSettings = field(default_factory=PredictionSettings)

    def __post_init__(self) -> None:
        if self.max_cycles is not None and not (isinstance(self.max_cycles, int | np.integer)
                                                and self.max_cycles >= 0):
            raise InputError(f"max_cycles must be a whole number >= 0, got {self.max_cycles!r}")
        if not (isinstance(self.confidence, int | float) and 0.5 < self.confidence < 1.0):
            raise InputError(f"confidence must be a probability in (0.5, 1), got {self.confidence!r}")
        for name in ("model_sigma_mm", "junction_sigma_mm", "settled_sigma_mm",
                     "settled_junction_sigma_mm", "settled_residual_factor"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= 100.0):
                unit = "" if name == "settled_residual_factor" else " of mm"
                raise InputError(f"{name} must be a number{unit} in [0, 100], got {value!r}")
        if self.recover_s is not None and not (isinstance(self.recover_s, int | float)
                                               and 0.0 < self.recover_s <= 600.0):
            raise InputError(f"recover_s must be None or a number of seconds in (0, 600], "
                             f"got {self.recover_s!r}")
        if not (isinstance(self.goal_filter_s, int | float) and 0.0 < self.goal_filter_s <= 60.0):
            raise InputError(f"goal_filter_s must be a number of seconds in (0, 60], "
                             f"got {self.goal_filter_s!r}")
        if not (isinstance(self.settle_s, int | float) and 0.0 <= self.settle_s <= 60.0):
            raise InputError(f"settle_s must be a number of seconds in [0, 60], got {self.settle_s!r}")
        if self.settle_max_s is not None and not (isinstance(self.settle_max_s, int | float)
                                                  and 0.0 <= self.settle_max_s <= 60.0):
            raise InputError(f"settle_max_s must be None or a number of seconds in [0, 60], "
                             f"got {self.settle_max_s!r}")

    def to_dict(self) -> dict[str, object]:
        """These settings as a run's ``.meta.json`` keeps them (``loop_settings``): every field,
        a subclass's too (:class:`~tdcr_planner.pipeline.SimulationSettings`' timing, simulated
        plant and tracker), a nested settings class or a mapping as a table, a tuple as a list, a
        path as text, a value JSON cannot hold (a callable) by its repr."""
        def plain(value: Any) -> Any:
            if is_dataclass(value) and not isinstance(value, type):
                return {f.name: plain(getattr(value, f.name)) for f in fields(value)}
            if isinstance(value, Mapping):
                return {str(k): plain(v) for k, v in value.items()}
            if isinstance(value, tuple | list):
                return [plain(v) for v in value]
            if isinstance(value, Path):
                return str(value)
            if value is None or isinstance(value, bool | int | float | str):
                return value
            return repr(value)

        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}

    @property
    def k_sigma(self) -> float:
        """k of the gaps' lower bound ``mean - k sigma``: ``Phi^-1(confidence)``."""
        return float(norm.ppf(self.confidence))


class ClosedLoop:
    """One session of the closed loop on a robot link, one control cycle per :meth:`step`.

    :meth:`start` opens the link and checks the robot (its first feedback, at the plan's start),
    :meth:`step` runs one cycle (module docstring) and returns its :class:`Cycle`, :meth:`finish`
    ends the session (bye; a hold first when it ends early) and returns the :class:`RunResult`.
    As a context manager it ends the session on any exception, Ctrl-C included: the robot is told
    to hold, the log is closed and bye is sent. :meth:`run` does all of it.

    >>> with tp.ClosedLoop(plan, link, controller) as loop:   # doctest: +SKIP
    ...     loop.start()
    ...     while not loop.done:
    ...         cycle = loop.step()
    ...     result = loop.finish()

    Parameters
    ----------
    plan : Plan
    link : RobotLink
        Opened by :meth:`start`, closed by :meth:`finish` (or on an exception). Its first encoders
        must be within :data:`~tdcr_planner.link.udp.START_TOLERANCE_MM` of the plan's start,
        else LinkError before any command (:func:`~tdcr_planner.link.udp.check_start`).
    controller : Controller
        Its period must equal ``link.period``.
    estimator : ShapeEstimator, optional
        Default: the paper's UKF for ``plan.robot``.
    reference : Reference, optional
        Default: ``Reference.from_plan(plan, link.period)``.
    scene : Scene, optional
        Obstacles to check against (default: the plan's scene).
    settings : LoopSettings, optional
    recorder : RunRecorder, optional
        Records each cycle (default: a :class:`RunRecorder` without a log).
    force : bool
        Move even when the pre-flight check (``settings.settle_s``) finds the start too close to
        an obstacle, with a :class:`StartNotClearWarning`, instead of :class:`StartNotClearError`.
    tracker : callable or object with ``report(t)``, optional
        Where the obstacles are at run time t (:mod:`tdcr_planner.world.tracking`). Without one,
        a scene with moving obstacles is tracked by what the link reports
        (:meth:`RobotLink.obstacle_report <tdcr_planner.link.base.RobotLink.obstacle_report>`;
        until a report comes, the moving obstacles are where the scene's motion has them).

    Attributes
    ----------
    cycle : int
        Cycles run so far (the index of the next).
    progress : int
        The reference cycle the next cycle tracks.
    feedback : Feedback or None
        The checked feedback the next cycle uses.
    encoders : ndarray, shape (5,)
        The last measured actuation, mm.
    interrupted : bool
        The session ended before the reference did (Ctrl-C, or :meth:`finish` called early).
    missed_deadlines : int
        Realtime cycles that ended after their deadline.
    world : MovingWorld or None
        The tracked obstacles, their prediction and the replanner (None: a still world, no tracker).
    known : Scene
        The scene as the loop knows it this cycle (the tracked obstacles where predicted now).
    k_settled : tuple of float
        The k of the pre-flight's lower bound at each of its looks (:func:`sequential_k`; empty
        without a settling).
    """

    def __init__(self, plan: Plan, link: RobotLink, controller: Controller,
                 estimator: ShapeEstimator | None = None, *, reference: Reference | None = None,
                 scene: Scene | None = None, settings: LoopSettings | None = None,
                 recorder: RunRecorder | None = None, force: bool = False,
                 tracker: Tracker | None = None) -> None:
        if abs(controller.period - link.period) > 1e-12:
            raise InputError(f"controller period {controller.period} s differs from the link's "
                             f"{link.period} s")
        self.plan, self.link, self.controller = plan, link, controller
        self.robot = plan.robot
        self.scene = plan.scene if scene is None else scene
        self.reference = Reference.from_plan(plan, link.period) if reference is None else reference
        self.estimator = ShapeEstimator(self.robot) if estimator is None else estimator
        self.settings = LoopSettings() if settings is None else settings
        self.recorder = RunRecorder() if recorder is None else recorder
        self.checks = RobotChecks(self.robot, self.settings.checks)
        self.force = bool(force)
        self.k_sigma = self.settings.k_sigma
        self.cycle = self.progress = self.missed_deadlines = 0
        self._ticks = 0  # periods since the first feedback: the settling window's, then the cycles'
        self._settled = 0  # the settling window's periods
        self._short = 0  # consecutive cycles whose gap lower bound was below the clearance
        self.feedback: Feedback | None = None
        self.encoders = np.asarray(plan.actuations[0], dtype=float)
        self.pose_encoders = self.encoders  # (5,) mm: what the estimator's update took (_estimate)
        self.interrupted = False
        self._state = "new"  # -> "running" (start) -> "closed" (finish, or an exception)
        self._t_start = self._t_motion = time.monotonic()
        self._elapsed = 0.0
        self._result: RunResult | None = None
        self.known = self.scene
        self._held = False  # this cycle held the reference's progress
        self._tip_offset: np.ndarray | None = None  # at the goal: the filtered measured tip less the model's
        self.world: MovingWorld | None = None
        if tracker is not None or self.scene.moving.any():
            track = None if tracker is None else as_tracker(tracker, self.scene.n_obstacles)
            self.world = MovingWorld(self.scene, self.robot, link, track, self.settings.prediction,
                                     self.settings.replan)
        self._looks = settling_looks(self.settings, link.period, self.world is not None)
        # before the link opens: the boundary's integral takes a fraction of a second the first time
        self.k_settled = sequential_k(self.settings.confidence, self._looks)
        self._settle_rows: list[Cycle] = []  # the pre-flight's, logged when it ends (_log_settling)
        self._settle_end = 0  # ... numbered to end before this cycle

    @property
    def done(self) -> bool:
        """Whether the session has run its cycles: the reference's end, or ``settings.max_cycles``."""
        limit = self.settings.max_cycles
        return self.progress >= self.reference.cycles or (limit is not None and self.cycle >= limit)

    def start(self) -> Feedback:
        """Open the link and check the robot; the first feedback (the robot at the plan's start)."""
        if self._state != "new":
            raise RuntimeError("a ClosedLoop starts once: make a new one for a new session")
        self._state = "running"
        self.controller.reset()
        try:
            fb = self.link.open()
            # Deadlines count from the first feedback: the hand-shake (hello resent each period on a
            # lossy link) must not make the first cycles late and fire them in a burst.
            self._t_start = time.monotonic()
            fb = self.checks.start(fb, self._clock(0), acks=self.link.sent_seq is not None)
            check_start(fb.encoders, self.plan.actuations[0])  # any link's robot, not only one a URL names
            self.feedback, self.encoders = fb, np.asarray(fb.encoders, dtype=float)
            self.recorder.begin(self)
            self._preflight()
            self._t_motion = time.monotonic()
        except BaseException:
            self._close(hold=True)
            raise
        return fb

    def step(self) -> Cycle:
        """One control cycle: estimate, refine, record, command, then wait for the next feedback."""
        if self._state != "running" or self.done:
            raise RuntimeError("step() runs between start() and the end of the session (done)"
                               if self._state == "running" else f"step() on a {self._state} ClosedLoop")
        try:
            cycle = self._cycle()
            self.recorder.record(cycle)
            self.link.send(cycle.result.command)
            seq = self.link.sent_seq
            if seq is not None:
                self.checks.sent(seq, cycle.sent)
            self.recorder.sent(cycle)
            self.cycle += 1
            self.progress += 0 if self._held else 1
            self._next_feedback(self.cycle)
        except BaseException as exc:
            self.interrupted = isinstance(exc, KeyboardInterrupt)
            self._close(hold=True)
            raise
        return cycle

    def finish(self) -> RunResult:
        """End the session and return its result (the same one when called again).

        Before the reference's end (:attr:`done` False), the robot is first told to hold and the
        run counts as interrupted.
        """
        if self._state == "new":
            raise RuntimeError("finish() after start()")
        if self._state == "running":
            if not self.done:
                self.interrupted = True
            if self.interrupted:
                self._close(hold=True)
            else:
                try:
                    true_gap, true_body = self._truth(self.cycle)
                    self.recorder.final(self.feedback, true_gap, true_body)
                except BaseException:
                    self._close(hold=True)
                    raise
                self._close(hold=False)
        elif not self.interrupted and self._result is None:
            raise RuntimeError("the session ended with an error: it has no result")
        if self._result is None:
            self._result = self._summarise()
        return self._result

    def run(self) -> RunResult:
        """:meth:`start`, :meth:`step` until :attr:`done`, :meth:`finish`; Ctrl-C ends it early
        (``interrupted``, the log keeps every completed cycle)."""
        with self:
            self.start()
            try:
                while not self.done:
                    self.step()
            except KeyboardInterrupt:
                self.interrupted = True
            return self.finish()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> Literal[False]:
        if self._state == "running":  # an exception, or a session left without finish()
            self.interrupted = self.interrupted or exc_type is KeyboardInterrupt
            self._close(hold=True)
        return False

    def _estimate(self, cycle: int | None = None) -> _Estimate:
        """The estimator's cycle on the current feedback: predict, update, and the estimated body
        with each obstacle's gap, its sigma and its lower bound (:class:`LoopSettings`); ``cycle``
        names it in a fault's message (default: :attr:`cycle`)."""
        z = None
        fb = self.feedback
        if fb is not None:
            self.encoders = np.asarray(fb.encoders, dtype=float)
            if fb.tip_position is not None and fb.tip_direction is not None:
                # a direction far from unit length is no measurement (prediction only)
                z, _ = tip_measurement(fb.tip_position, fb.tip_direction)
        # a late pose is the body of its own time: the update takes the encoders of then; the body
        # below is the state's at the current encoders
        self.pose_encoders = self.encoders if z is None or fb is None else self.checks.pose_encoders(fb)
        t0 = time.perf_counter()
        self.estimator.predict()
        self.estimator.update(z, self.pose_encoders)
        self.checks.innovation(self.cycle if cycle is None else cycle,
                               None if z is None else self.estimator.mahalanobis)
        bodies = self.estimator.body_sigma_points(self.controller.arc_lengths, self.encoders)
        radius = 0.5 * self.robot.outer_diameter
        geometry = self.known.geometry
        gaps, sigma_p = self.estimator.spread(geometry.gaps(bodies, radius))
        # the model error of each obstacle's gap is that of its nearest point of the estimated body
        nearest = self.controller.arc_lengths[np.argmin(geometry.point_gaps(bodies[0]), axis=0)]
        w = junction_weight(self.robot, nearest)
        model = np.hypot(self.settings.model_sigma_mm, self.settings.junction_sigma_mm * w)
        sigma = np.hypot(sigma_p, model)
        ms = 1e3 * (time.perf_counter() - t0)
        return _Estimate(z, bodies[0], gaps, sigma, gaps - self.k_sigma * sigma, ms, sigma_p, w, bodies)

    def _cycle(self) -> Cycle:
        """Estimate and refine from the current feedback; nothing is sent yet."""
        fb = self.feedback
        self._observe(self.cycle)
        est = self._estimate()
        margin = self.k_sigma * est.sigma  # per obstacle: how far below the estimated gap it may be
        if self.world is not None:  # before the timing: in simulation a due replan runs here
            spliced = self.world.replan(self.cycle, self.progress, self.reference, margin,
                                        lambda: self._deformation(est))
            self.reference = self.reference if spliced is None else spliced
        t1 = time.perf_counter()
        window = self.reference.window(self.progress, self.controller.horizon)
        self._held = self._keep_clearance(est) or (self.world is not None and self.world.blocked)
        if self._held:
            window = window.held()
        self.controller.gap_margin = margin
        self.controller.settled_tip = self._settled_tip(est)
        res = self.controller.step(self.encoders, est.body, window)
        t2 = time.perf_counter()
        true_gap, true_body = self._truth(self.cycle)
        return Cycle(index=self.cycle, progress=self.progress, feedback=fb, measurement=est.z,
                     encoders=self.encoders, pose_encoders=self.pose_encoders, est_body=est.body,
                     window=window, result=res,
                     sent=self.link.limit(res.command), est_gaps=est.gaps, true_body=true_body,
                     true_gaps=true_gap, estimator_ms=est.ms, refiner_ms=1e3 * (t2 - t1),
                     est_gap_sigma=est.sigma, est_gap_lower=est.lower,
                     obstacles=None if self.world is None else self.world.positions.copy())

    def _settled_tip(self, est: _Estimate) -> np.ndarray | None:
        """While the reference holds its goal, the measured tip filtered over
        ``settings.goal_filter_s`` (3,) mm (:class:`LoopSettings`); before it, None."""
        if self.progress < self.reference.motion_cycles:
            self._tip_offset = None
            return None
        model = self.robot.tip_position(self.robot.to_configuration(self.encoders))
        if self._tip_offset is None:  # from where the controller steered the tip: no step at the goal
            steered = self.controller.tracking_offset
            self._tip_offset = est.body[-1] - model if steered is None else steered[:3].copy()
        z = self._accepted(est)
        if z is not None:
            a = min(1.0, self.link.period / self.settings.goal_filter_s)
            at_pose = self.robot.tip_position(self.robot.to_configuration(self.pose_encoders))
            self._tip_offset = self._tip_offset + a * (z[:3] - at_pose - self._tip_offset)
        return model + self._tip_offset

    def _accepted(self, est: _Estimate) -> np.ndarray | None:
        """This cycle's tip measurement (6,) if the estimator accepted it; None: missing or gated."""
        return est.z if self.estimator.last_update_status == "ok" else None

    def _deformation(self, est: _Estimate) -> tuple[np.ndarray, np.ndarray]:
        """The estimated body less the model body of the encoders: arc lengths (m,) and offsets
        (m, 3), mm (what a replanned remainder's body is taken to keep, as the refiner's obstacle
        terms do)."""
        s = self.controller.arc_lengths
        return s, est.body - self.robot.body_points(self.robot.to_configuration(self.encoders), s)

    def _observe(self, index: int) -> None:
        """The scene as known at cycle ``index`` (a moving world's tracked obstacles where they are
        predicted now), for the estimator and the controller (with the obstacles' velocities)."""
        if self.world is None:
            return
        self.known = self.world.observe(index * self.link.period)
        self.controller.scene = self.known
        self.controller.obstacle_velocity = self.world.velocities

    def _truth(self, index: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """True gaps (K,) and backbone of cycle ``index`` (:func:`_true_gaps`), in the simulated world
        then: the scene's obstacles where their motion has them."""
        world = self.scene if self.world is None else self.scene.at(index * self.link.period)
        return _true_gaps(world, self.robot, self.link.truth(), index)

    def _keep_clearance(self, est: _Estimate) -> bool:
        """Whether this cycle holds the reference: a gap's lower bound below the clearance, with a
        controller that restores it and ``recover_s`` set; ClearanceLostError past ``recover_s``."""
        recover, required = self.settings.recover_s, self.scene.clearance
        if recover is None or not self.controller.restores_clearance or not est.lower.size \
                or est.lower.min() >= required:
            self._short = 0
            return False
        self._short += 1
        if self._short * self.link.period > recover + 1e-9:
            j = int(np.argmin(est.lower))
            raise ClearanceLostError(
                f"could not keep clearance: the estimated body's gap lower bound to obstacle #{j} stayed "
                f"below the required {required:g} mm for {recover:g} s ({est.lower[j]:.2f} mm at cycle "
                f"{self.cycle}); the robot was told to hold", j, float(est.lower[j]), required, self.cycle)
        return True

    def _preflight(self) -> None:
        """Hold the start for ``settings.settle_s`` with the estimator running, then check each
        obstacle's settled gap lower bound against the scene's clearance (:class:`StartNotClearError`);
        held on while undecided (``settings.settle_max_s``) and judged again at each look of
        :func:`settling_looks`, with its k of :attr:`k_settled` (:func:`sequential_k`).

        The first window's cycles are numbered -n .. -1 as they run (a moving world's clock, and
        the cycle a fault names) and a further window's each -1 (a fault in it names cycle 0, or
        -1 from the true body); the rows are logged when the settling ends (:meth:`_log_settling`),
        as they ran if it ended in its first window, else numbered to end at -1, or just before
        the cycle a :class:`RobotFault` names.
        """
        if not self._looks:
            return
        n = self._looks[0]
        hold = self.encoders.copy()  # where the robot stands: holding it moves nothing
        window: list[_Estimate] = []
        rows = self._settle_rows
        required = self.scene.clearance
        try:
            for look, k in zip(self._looks, self.k_settled, strict=True):
                while len(window) < look:
                    window.append(self._settle(min(len(rows) - n, -1), hold, rows))
                    self._settled += 1
                gaps, sigma = self._settled_gaps(window)
                lower, upper = gaps - k * sigma, gaps + self.k_sigma * sigma
                go = not lower.size or lower.min() >= required
                if go or upper.min() < required:  # decided either way
                    break
        except RobotFault as fault:
            self._settle_end = fault.cycle
            raise
        if go:
            self._log_settling()
            return
        looks = self._looks.index(len(window)) + 1
        how = f" over {looks} looks" if looks > 1 else " over 1 look"
        refusing = upper < required
        if refusing.any():  # refused on an upper bound: that obstacle, its lower at one look's k
            k, how = self.k_sigma, ", its upper bound below the clearance too"
            lower = gaps - k * sigma
            j = int(np.argmin(np.where(refusing, lower, np.inf)))
        else:
            j = int(np.argmin(lower))
        message = (f"the robot's estimated body at the start is {lower[j]:.2f} mm from obstacle #{j} "
                   f"(required {required:g} mm; the estimated gap {gaps[j]:.2f} mm, its mean over the "
                   f"settling window of {len(rows) * self.link.period:.2f} s with the body anchored at "
                   f"the measured tip, less {k:.2f} sigma of {sigma[j]:.2f} mm, confidence "
                   f"{self.settings.confidence:g}{how})")
        if not self.force:
            raise StartNotClearError(f"{message}; nothing moved", j, lower, gaps, sigma, required)
        warnings.warn(f"moving anyway: {message}", StartNotClearWarning, stacklevel=4)
        self._log_settling()

    def _log_settling(self) -> None:
        """Log the pre-flight's rows (once): as they ran within one window, else numbered to end
        just before ``_settle_end``. After a go the deadlines are counted from now, so that the
        writing does not make the first motion cycles late (on a realtime link)."""
        rows, n = self._settle_rows, self._looks[0] if self._looks else 0
        self._settle_rows = []
        first = self._settle_end - len(rows)
        for i, cycle in enumerate(rows):
            self.recorder.settling(cycle if len(rows) <= n else replace(cycle, index=first + i))
        if rows and self.link.realtime:
            self._t_start = time.monotonic() - self._ticks * self.link.period

    def _settled_gaps(self, window: list[_Estimate]) -> tuple[np.ndarray, np.ndarray]:
        """Each obstacle's gap at the held start and its sigma (K,) mm, from the settling window.

        The robot holds still, so its estimates differ by the estimate's noise alone: their mean,
        with the settled sigma of :class:`LoopSettings` (the last estimate's anchored covariance
        and junction weight, the window's tip residual). The window's estimates are
        :meth:`_settle`'s, their gaps those of the body anchored at the measured tip; those that
        took no measurement (a late tracker's first periods, a dropout, a gated pose: the
        prior's body) are left out, unless none took one. One estimate measures no noise: its
        own gap and sigma.
        """
        window = [e for e in window if e.z is not None] or window[-1:]
        last = window[-1]
        if len(window) < 2:
            return last.gaps, last.sigma
        gaps = np.array([e.gaps for e in window])  # (n, K), each anchored at its measured tip
        noise = gaps.var(axis=0, ddof=1) / len(window)
        settings = self.settings
        residual = _less_noise(np.array([e.tip_residual for e in window]))
        junction = np.hypot(settings.settled_junction_sigma_mm, settings.settled_residual_factor * residual)
        model = np.hypot(settings.settled_sigma_mm, junction * last.junction)
        sigma = np.sqrt(last.sigma_p ** 2 + model ** 2 + noise)
        return gaps.mean(axis=0), sigma

    def _settle(self, index: int, hold: np.ndarray, rows: list[Cycle]) -> _Estimate:
        """One cycle of the settling window (``index`` < 0): estimate, send ``hold`` (5,) mm; the
        cycle is put in ``rows`` before its command leaves, for :meth:`_preflight` to log.

        Returns the estimate with the gaps and covariance of :meth:`_tip_anchored_gaps` and its
        tip residual (the cycle's row keeps the estimate's own), its measurement None unless the
        estimator accepted one."""
        self._observe(index)
        fb, est = self.feedback, self._estimate(index)
        accepted = self._accepted(est)
        anchored, sigma_a, residual = self._tip_anchored_gaps(est, accepted)
        res = RefinerResult(x=np.zeros((1, 5)), fun=0.0, nit=0, status="settle", success=True,
                            message="pre-flight: holding the start", solve_time=0.0, command=hold,
                            rate=np.zeros(5))
        true_gap, true_body = self._truth(index)
        cycle = Cycle(index=index, progress=0, feedback=fb, measurement=est.z, encoders=self.encoders,
                      pose_encoders=self.pose_encoders,
                      est_body=est.body, window=self.reference.window(0, self.controller.horizon), result=res,
                      sent=self.link.limit(hold), est_gaps=est.gaps, true_body=true_body, true_gaps=true_gap,
                      estimator_ms=est.ms, refiner_ms=0.0, est_gap_sigma=est.sigma, est_gap_lower=est.lower,
                      obstacles=None if self.world is None else self.world.positions.copy())
        rows.append(cycle)
        self.link.send(hold)
        seq = self.link.sent_seq
        if seq is not None:
            self.checks.sent(seq, cycle.sent)
        self._next_feedback(index + 1)
        return est._replace(gaps=anchored, z=accepted, sigma_p=sigma_a, tip_residual=residual)

    def _tip_anchored_gaps(self, est: _Estimate, z: np.ndarray | None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Each obstacle's gap (K,) mm of the estimated body moved onto the measured tip of ``z``
        (6,), the measurement the estimator accepted (:meth:`_accepted`), each point at arc
        length s by s / L times the measured tip position less the estimate's (the base is
        clamped; L the backbone's length); the filter's covariance of it (K,) mm, each sigma
        point's body moved onto the same measured tip from its own; and the measured tip less the
        estimate's (3,) mm. Without a measurement (None): the estimate's own gaps and covariance,
        and no residual.

        At rest the estimate's few shape parameters fit the tip's position and direction
        together and leave its tip off the measured one, a bias the settling window does not
        average out, while the measurement's noise does: over the held starts of bench_safety.py's
        seeds 1-30, at the obstacles nearest the tip, the window's mean gap less the true one had
        a standard deviation of 0.20 mm (up to 1.6 mm) from the estimated body, 0.13 mm (up to
        0.35 mm) from this one (user guide, "Uncertainty and the pre-flight").
        """
        if z is None:
            return est.gaps, est.sigma_p, None
        s = np.asarray(self.controller.arc_lengths, dtype=float)
        tips = est.bodies[:, -1]  # each sigma point's tip: a controller's arc lengths end there
        moved = est.bodies + np.clip(s / self.robot.total_length, 0.0, 1.0)[None, :, None] \
            * (z[:3] - tips)[:, None, :]
        gaps, sigma = self.estimator.spread(self.known.geometry.gaps(moved, 0.5 * self.robot.outer_diameter))
        return gaps, sigma, z[:3] - tips[0]

    def _next_feedback(self, cycle: int) -> None:
        """Wait for the next period (on a realtime link) and take its checked feedback; ``cycle``
        names it in a fault's message."""
        self._ticks += 1
        self._wait(self._t_start + self._ticks * self.link.period)
        self.feedback = self.checks.check(cycle, self.link.receive(), self._clock(self._ticks))

    def _wait(self, deadline: float) -> None:
        """On a realtime link, sleep to the period's deadline (a cycle ending after it is missed)."""
        if not self.link.realtime:
            return
        now = time.monotonic()
        if now > deadline:
            self.missed_deadlines += 1
        else:
            time.sleep(deadline - now)

    def _clock(self, ticks: int) -> float:
        """The controller's clock at the feedback ``ticks`` periods after the first, for the
        robot-clock checks, s."""
        return time.monotonic() if self.link.realtime else ticks * self.link.period

    def _close(self, hold: bool) -> None:
        """End the session once: hold (when told), close the log, say bye."""
        if self._state == "closed":
            return
        self._state = "closed"
        if self.world is not None:
            self.world.close()
        try:
            if hold:
                self.link.hold()
        finally:
            self._elapsed = time.monotonic() - self._t_motion
            try:
                self._log_settling()  # a pre-flight ended by an exception: after the hold went out
                self.recorder.close()
            finally:
                self.link.close()

    def _summarise(self) -> RunResult:
        rec, link = self.recorder, self.link
        gaps = rec.gaps
        assert gaps is not None  # the recorder began: the session started
        K = self.scene.n_obstacles
        cycles = len(rec.estimator_ms)
        tip = rec.tip
        rate = cycles / self._elapsed if link.realtime and self._elapsed > 0 else 1.0 / link.period
        return RunResult(
            cycles=cycles, controller=self.controller.name,
            collided=bool(gaps.intruded) if gaps.cycles else None, intruded=gaps.intruded,
            margin_violated=gaps.margin_violated, min_true_clearance_mm=gaps.min_clearance_mm,
            min_est_clearance_mm=rec.min_est_clearance_mm,
            min_est_clearance_lower_mm=rec.min_est_clearance_lower_mm, settling_cycles=self._settled,
            final_tip_error_mm=float(np.linalg.norm(tip - self.plan.tip_path[-1])) if tip is not None
            else float("nan"),
            estimator_ms=np.array(rec.estimator_ms), refiner_ms=np.array(rec.refiner_ms),
            status_counts=dict(rec.status_counts), missing_feedback=rec.missing_feedback,
            missed_deadlines=self.missed_deadlines, achieved_rate_hz=float(rate),
            interrupted=self.interrupted, log_path=rec.log_path,
            true_gaps=np.array(rec.true_gap_rows, dtype=float).reshape(len(rec.true_gap_rows), K),
            link_counters={k: v for k, v in link.counters().items() if v} if link.realtime else None,
            replan=None if self.world is None else self.world.stats)


def run_closed_loop(plan: Plan, link: RobotLink, controller: Controller,
                    estimator: ShapeEstimator | None = None, *, log_path: str | Path | None = None,
                    reference: Reference | None = None, scene: Scene | None = None,
                    callback: Callable[[int, LogRow], None] | None = None,
                    max_cycles: int | None = None, overwrite: bool = True,
                    markers: ArrayLike | None = None) -> RunResult:
    """:meth:`ClosedLoop.run` of a session recorded by a :class:`RunRecorder` of ``log_path``,
    ``overwrite``, ``markers`` and ``callback``, ``max_cycles`` at most (the loop alone:
    :func:`tdcr_planner.simulate` certifies the plan and builds the link, controller and
    reference first)."""
    recorder = RunRecorder(log_path, overwrite=overwrite, markers=markers, callback=callback)
    return ClosedLoop(plan, link, controller, estimator, reference=reference, scene=scene,
                      settings=LoopSettings(max_cycles=max_cycles), recorder=recorder).run()
