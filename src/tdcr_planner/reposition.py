"""Bring a robot to a plan's start (or any actuation) along a certified, rate-limited straight motion.

``run`` starts only where the plan starts (:data:`tdcr_planner.link.udp.START_TOLERANCE_MM`);
:func:`move` gets the robot there. It reads where the robot is from its first feedback and
takes the straight line in actuation from there to the target (straight in bending-vector space
too, which is what :func:`tdcr_planner.certify` certifies between configurations: the whole
continuous motion, not samples of it). When that is not certified collision-free and the target
is a plan's start, it takes the way back along the plan instead: straight to the plan's dense
configuration nearest the robot (after a run, its goal, a tracking error away), then the plan's
configurations in reverse, whose motion the plan was certified for. The route is timed so that
no tendon or translation moves faster than ``max_speed`` (default half the robot file's rate
limits, as ``run --speed 0.5`` times a plan) and certified in the scene, for the robot model.
When no route is certified collision-free, the move is refused
(:class:`~tdcr_planner.errors.NotCertifiedError`) before any command is sent.

By default (``refiner="mpc"``) the route is then run as ``run`` runs a plan: it becomes a plan
of its own (method ``"move"``), timed as :meth:`~tdcr_planner.control.Reference.from_plan`
times one (that timing certified too) and executed by :func:`tdcr_planner.simulate` in a new
session, the shape estimated from the tip pose each cycle and the refiner keeping the estimated
body clear. A real body strays from the model (friction, twist): moved back to the start of
three plans, from their goals and after closed-loop runs of them, on random friction and
Cosserat robots, routes certified 3.8 mm clear, the true body entered an obstacle on 28 of 72
open-loop moves (as deep as 6.5 mm) and on none of the 72 closed-loop ones (4.6 mm clear at
least), which take about twice as long, 5.8-6.4 s against 2.9 s, as their timing also limits
the tip's speed (``benchmarks/bench_move.py``, two seeds).
A third session then brings the encoders onto the target open loop (a short certified straight
motion), as below. A motion that stays within ``tolerance_mm`` of where the robot is always
goes open loop.

With ``refiner="none"`` the route is streamed open loop in the first session, one set point
per control period, each feedback checked as a run checks it
(:class:`~tdcr_planner.control.watchdog.RobotChecks`). Either way the target is held until the
encoders are within the start tolerance of it, and the session ends with bye: the robot holds
where it is (PROTOCOL.md), and the next ``run`` (a new session) starts there.

>>> import tdcr_planner as tp
>>> plan = tp.Plan.load("plan.json")                          # doctest: +SKIP
>>> tp.move(plan, "udp://127.0.0.1:47600").final_error_mm     # doctest: +SKIP
0.04...
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .control.base import Controller
from .control.reference import Reference
from .control.watchdog import RobotChecks
from .errors import InputError, NotCertifiedError
from .link import open_robot_link
from .link.base import LinkError, RobotLink
from .link.udp import START_TOLERANCE_MM
from .model.robot import Robot
from .pipeline import DEFAULT_RATE_HZ, SimulationSettings, check_certificate, check_rate, simulate
from .planning.certify import Certificate, certify
from .planning.plan import Plan

if TYPE_CHECKING:
    from .control.loop import RunResult
    from .estimation.ukf import ShapeEstimator
    from .world.scene import Scene

__all__ = ["Approach", "MoveResult", "plan_approach", "choose_route", "move", "DEFAULT_SPEED_FRACTION"]

#: Fraction of the robot file's rate limits a move runs at unless told (as ``run --speed``'s default).
DEFAULT_SPEED_FRACTION = 0.5
_NAMES = ("q11", "q12", "q21", "q22", "z_T")


@dataclass(frozen=True)
class Approach:
    """A motion in actuation, straight between way points, timed at the control period, and its
    certificate.

    Attributes
    ----------
    route : str
        How the way points were chosen (``"straight"``, ``"back along the plan from its
        configuration i"``).
    waypoints : ndarray, shape (m, 5)
        The corners of the motion, the robot's actuation first and the target last, mm.
    actuations : ndarray, shape (n + 1, 5)
        The set points, one per control period, on the segments between the way points
        (every way point among them), mm; just the start when there is nothing to move.
    period : float
        Control period, s.
    speed : ndarray, shape (5,)
        Largest speed of each actuation it keeps to, mm/s.
    certificate : Certificate
        Of the continuous motion from ``start`` to ``target`` in the scene.
    """

    route: str
    waypoints: np.ndarray
    actuations: np.ndarray
    period: float
    speed: np.ndarray
    certificate: Certificate

    @property
    def start(self) -> np.ndarray:
        """The robot's actuation when the motion begins, (5,) mm."""
        return self.waypoints[0]

    @property
    def target(self) -> np.ndarray:
        """Where the motion ends, (5,) mm."""
        return self.waypoints[-1]

    @property
    def duration_s(self) -> float:
        """Time the motion takes, s."""
        return (len(self.actuations) - 1) * self.period


@dataclass(frozen=True)
class MoveResult:
    """Outcome of :func:`move`.

    Attributes
    ----------
    approach : Approach
        The certified motion (from the robot's configuration when the session started).
    moved : bool
        Whether commands were sent (False for a dry run or when already at the target).
    commands : int
        Commands sent, the closed loop's pre-flight holds and the hold at the target included.
    final_encoders : ndarray, shape (5,)
        The robot's encoders in its last feedback, mm.
    final_error_mm : float
        Largest difference between those encoders and the target, mm.
    time_s : float
        Wall-clock time from the first feedback to the end, s.
    refiner : str
        How the route was run (with ``dry_run``, would be): a refiner's name (closed loop) or
        ``"none"`` (open loop; also a motion that stays within ``tolerance_mm`` of where the robot is).
    run : RunResult or None
        The closed-loop run of the route (its ``summary()`` gives the estimated clearance, and
        the true one on a simulated robot); None open loop or when nothing moved.
    duration_s : float
        The motion's duration as it runs (with ``dry_run``, would run), s: open loop
        ``approach.duration_s``; closed loop its reference's, timed as ``run`` times a plan, the
        hold at the target included (the settling after it not). NaN when nothing was to move.
    """

    approach: Approach
    moved: bool
    commands: int
    final_encoders: np.ndarray
    final_error_mm: float
    time_s: float
    refiner: str = "none"
    run: RunResult | None = None
    duration_s: float = float("nan")


def plan_approach(robot: Robot, scene: Scene, waypoints: ArrayLike, *, period: float = 1.0 / DEFAULT_RATE_HZ,
                  max_speed: float | None = None, route: str = "straight") -> Approach:
    """The motion straight in actuation between ``waypoints`` (m, 5) mm, timed and certified.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        Obstacles and the required clearance the motion is certified against.
    waypoints : array_like, shape (m, 5)
        Actuations q_A = (q11, q12, q21, q22, z_T), mm: where the robot is first, the target last.
    period : float
        Control period, s: one set point per period.
    max_speed : float, optional
        Largest speed of any tendon or of the translation, mm/s; never above the robot file's
        rate limits. Default: :data:`DEFAULT_SPEED_FRACTION` of them.
    route : str
        Its name, for messages.

    Returns
    -------
    Approach
        Its certificate says whether the motion is collision-free; nothing here refuses it.
    """
    corners = np.asarray(waypoints, dtype=float)
    if corners.ndim != 2 or corners.shape[1] != 5 or len(corners) < 2 or not np.all(np.isfinite(corners)):
        raise InputError(f"waypoints must be at least 2 rows of 5 finite actuations q11, q12, q21, q22, z_T "
                         f"(mm), got {corners.tolist()}")
    if not (math.isfinite(period) and period > 0):
        raise InputError(f"period must be a finite number of seconds > 0, got {period!r}")
    if max_speed is None:
        speed = DEFAULT_SPEED_FRACTION * robot.actuation_rate_max
    elif math.isfinite(max_speed) and max_speed > 0:
        speed = np.minimum(float(max_speed), robot.actuation_rate_max)
    else:
        raise InputError(f"max_speed must be a finite number of mm/s > 0, got {max_speed!r}")
    # Each segment in whole periods at the speed limit; its end is a set point, so consecutive set
    # points always share a segment and the motion between them is the segment itself.
    set_points = [corners[:1]]
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        steps = int(math.ceil(float(np.max(np.abs(b - a) / speed)) / period - 1e-9))
        if steps > 0:
            frac = np.arange(1, steps + 1)[:, None] / steps
            set_points.append(a + frac * (b - a))
    # The configurations of the corners: certify takes the actuation linear between them, as it is.
    return Approach(route=route, waypoints=corners, actuations=np.concatenate(set_points),
                    period=float(period), speed=speed,
                    certificate=certify(robot, scene, robot.to_configuration(corners)))


def move(target: Plan | ArrayLike, link: RobotLink | str, *, robot: Robot | None = None,
         scene: Scene | None = None, rate: float | None = None, max_speed: float | None = None,
         key: bytes | None = None, dry_run: bool = False, settle_s: float = 2.0,
         tolerance_mm: float = START_TOLERANCE_MM, refiner: str | Controller = "mpc",
         estimator: ShapeEstimator | None = None,
         callback: Callable[[int, int], None] | None = None) -> MoveResult:
    """Bring the robot on ``link`` to ``target`` along a certified straight motion (module docstring).

    Parameters
    ----------
    target : Plan or array_like, shape (5,)
        A plan (its start, ``plan.actuations[0]``) or an actuation q_A (q11, q12, q21, q22, z_T), mm.
    link : RobotLink or str
        The robot: a URL of :data:`tdcr_planner.LINKS` (``"udp://HOST:PORT"``; ``"sim"``, a new
        simulated robot at rest) or a link instance (opened and closed here, once per session).
    robot : Robot, optional
        Limits and kinematics. Default: the plan's robot, else the built-in robot.
    scene : Scene, optional
        Obstacles the motion is certified against. Default: the plan's scene; required with an
        actuation target.
    rate : float, optional
        Control rate, Hz (default 25; a link instance's own period rules).
    max_speed : float, optional
        Largest tendon and translation speed, mm/s (:func:`plan_approach`). Closed loop, every
        actuation's reference speed is the same fraction of its rate limit, the largest that keeps
        them all at or below ``max_speed`` (default :data:`DEFAULT_SPEED_FRACTION`), and the tip
        at most :data:`~tdcr_planner.control.reference.DEFAULT_TIP_SPEED`, as ``run`` times a plan.
    key : bytes, optional
        Pre-shared key of a ``udp://`` robot: protocol version 2.
    dry_run : bool
        Read where the robot is and certify the motion, then end the session without a command.
    settle_s : float
        Time the target is held, at most, for the encoders to come within ``tolerance_mm`` of it, s.
    tolerance_mm : float
        Largest difference per actuation between the final encoders and the target, mm (by default
        the one ``run`` accepts at a plan's start).
    refiner : str or Controller
        ``"mpc"`` (closed loop, the default), another name of :data:`tdcr_planner.control.CONTROLLERS`
        or a controller instance (its period the link's); ``"none"`` streams the route open loop.
    estimator : ShapeEstimator, optional
        Closed loop: the shape estimator (default: the paper's UKF for ``robot``).
    callback : callable(k, n), optional
        Called after each cycle k of the n of the motion (open loop: set points sent).

    Returns
    -------
    MoveResult

    Raises
    ------
    NotCertifiedError
        The motion is not certified collision-free (no command was sent; the session was ended).
        A robot already within ``tolerance_mm`` of the target stays instead (``moved`` False,
        ``approach.certificate`` the failed one).
    LinkError
        The robot did not answer, faulted (as ``run`` checks it), did not reach the target
        within ``settle_s``, or the closed loop held it short of the target where the motion onto
        it is not certified for the model; it was told to hold where it was going.

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> m = tp.move([-2.0, 0.0, 0.0, 0.0, 10.0], "sim", scene=tp.load_scene("case1"))   # q_A, mm
    >>> m.moved, m.final_error_mm < 0.5, m.refiner, m.run.summary().result
    (True, True, 'mpc', 'safe')
    """
    robot, scene, goal = _target(target, robot, scene)
    _check_options(settle_s, tolerance_mm, rate, refiner, estimator)
    link = _robot_link(link, robot, rate, key, refiner)
    first = _session(link, robot, scene, goal, target if isinstance(target, Plan) else None,
                     max_speed=max_speed, settle_s=settle_s, tolerance_mm=tolerance_mm,
                     closed=refiner != "none", dry_run=dry_run, callback=callback)
    if dry_run or first.route is None:
        return first.outcome(refiner)
    run = _run_closed(first, scene, link, refiner, estimator, callback)
    settle = _settle(goal, link, robot, scene, run, max_speed=max_speed, settle_s=settle_s,
                     tolerance_mm=tolerance_mm)
    return replace(first.outcome(refiner), moved=True, run=run,
                   commands=run.settling_cycles + run.cycles + settle.sent,
                   final_encoders=settle.encoders, final_error_mm=_error(settle.encoders, goal))


@dataclass(frozen=True)
class _Session:
    """What the first session of a move found and did (open loop, it also streamed the route)."""

    motion: Approach
    sent: int
    encoders: np.ndarray
    t_start: float
    duration_s: float
    route: Plan | None = None  # closed loop: the route as a plan, run next as `run` runs one
    speed: float = DEFAULT_SPEED_FRACTION  # its reference's speed fraction
    cycles: int = 0  # its reference's cycles

    def outcome(self, refiner: str | Controller) -> MoveResult:
        """The move's outcome as this session left it (all of it for a dry run or no closed loop)."""
        name = "none" if self.route is None else refiner if isinstance(refiner, str) else refiner.name
        return MoveResult(approach=self.motion, moved=self.sent > 0, commands=self.sent,
                          final_encoders=self.encoders,
                          final_error_mm=_error(self.encoders, self.motion.target),
                          time_s=time.monotonic() - self.t_start, refiner=name, duration_s=self.duration_s)


def _target(target: Plan | ArrayLike, robot: Robot | None,
            scene: Scene | None) -> tuple[Robot, Scene, np.ndarray]:
    """(robot, scene, goal actuation (5,) mm) of a move to ``target``."""
    if isinstance(target, Plan):
        return (target.robot if robot is None else robot), (target.scene if scene is None else scene), \
            target.actuations[0]
    if scene is None:
        raise InputError("move needs a scene to certify the motion against (scene=...)")
    return (Robot.default() if robot is None else robot), scene, np.asarray(target, dtype=float)


def _check_options(settle_s: float, tolerance_mm: float, rate: float | None, refiner: str | Controller,
                   estimator: ShapeEstimator | None) -> None:
    """InputError for a bad option, before the robot is contacted."""
    from .control import CONTROLLERS

    for name, value in (("settle_s", settle_s), ("tolerance_mm", tolerance_mm)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a finite number > 0, got {value!r}")
    check_rate(rate)
    if isinstance(refiner, str):
        CONTROLLERS[refiner]  # an unknown name fails before the robot is contacted
    if refiner == "none" and estimator is not None:
        raise InputError("estimator applies to a closed-loop move, not to refiner='none'")


def _robot_link(link: RobotLink | str, robot: Robot, rate: float | None, key: bytes | None,
                refiner: str | Controller) -> RobotLink:
    """``link`` itself, or the link of a URL by its scheme (:data:`tdcr_planner.LINKS`), not yet open.

    InputError when ``rate`` or a ``refiner`` instance's period is not the link's.
    """
    if isinstance(link, str):
        options: dict[str, Any] = {} if key is None else {"key": key}
        period = 1.0 / (DEFAULT_RATE_HZ if rate is None else rate)
        link = open_robot_link(link, robot, period=period, **options)
    elif rate is not None and abs(rate * link.period - 1.0) > 1e-9:
        raise InputError(f"rate {rate:g} Hz differs from the link's period {link.period:g} s")
    if isinstance(refiner, Controller) and abs(refiner.period - link.period) > 1e-12:
        raise InputError(f"refiner period {refiner.period:g} s differs from the link's {link.period:g} s")
    return link


def choose_route(robot: Robot, scene: Scene, here: np.ndarray, goal: np.ndarray, plan: Plan | None = None,
                 *, period: float = 1.0 / DEFAULT_RATE_HZ,
                 max_speed: float | None = None) -> tuple[Approach, str]:
    """The route from ``here`` to ``goal`` (5,) mm and how a refusal names it.

    Straight in actuation; when that is not certified collision-free and ``goal`` is ``plan``'s
    start, the way back along the plan instead (straight to its configuration nearest ``here``,
    then its configurations in reverse) if its certified clearance is larger or it is
    collision-free. Nothing is refused here: the returned approach's certificate says.
    """
    motion = plan_approach(robot, scene, np.stack([here, goal]), period=period, max_speed=max_speed)
    what = "the motion from the robot's configuration to the target"
    if motion.certificate.collision_free or plan is None:
        return motion, what
    i = int(np.argmin(np.max(np.abs(plan.actuations - here), axis=1)))
    back = plan_approach(robot, scene, np.concatenate([here[None], plan.actuations[i::-1]]), period=period,
                         max_speed=max_speed, route=f"back along the plan from its configuration {i}")
    what += f" (straight, or {back.route}: the better of the two)"
    better = back.certificate.min_clearance_mm > motion.certificate.min_clearance_mm
    return (back if better or back.certificate.collision_free else motion), what


def _session(link: RobotLink, robot: Robot, scene: Scene, goal: np.ndarray, plan: Plan | None, *,
             max_speed: float | None, settle_s: float, tolerance_mm: float, closed: bool, dry_run: bool,
             callback: Callable[[int, int], None] | None) -> _Session:
    """One session on ``link``: read where the robot is, choose and certify the route
    (:func:`choose_route`), and stream it open loop unless it is to run closed loop, it is a dry run
    or the robot stays; bye at the end."""
    checks = RobotChecks(robot)
    with link:
        fb = checks.start(link.open(), _clock(link, 0), acks=link.sent_seq is not None)
        t_start = time.monotonic()
        # Encoders can read a little outside the limits, as the checks allow (ACTUATION_TOL_MM): a
        # robot that a refiner held at its bend limit reads past it by their quantisation. The
        # route starts at their projection onto the limits, where the model can be certified.
        here = robot.clip_actuation(np.asarray(fb.encoders, dtype=float))
        motion, what = choose_route(robot, scene, here, goal, plan, period=link.period, max_speed=max_speed)
        # At the target as `run` accepts a plan's start, where the model's body is not certified clear
        # (a real body strays from the model; a refiner may have held it there): it stays.
        stay = not motion.certificate.collision_free and _error(here, goal) <= tolerance_mm
        if not stay:
            check_certificate(motion.certificate, what, scene)
        # A motion that stays within the start tolerance of where the robot is (already there, but
        # for encoder noise) is streamed: a body cannot stray over it by anything a refiner corrects.
        if closed and not stay and _error(motion.actuations, here) > tolerance_mm:
            # refused now, as the run would refuse it, so that a dry run says what will happen
            route, speed, reference = _closed_route(motion, robot, scene, link.period, max_speed)
            check_certificate(certify(robot, scene, robot.to_configuration(reference.actuation)),
                              f"{what}, timed at the control period for the closed loop,", scene)
            return _Session(motion, 0, np.asarray(fb.encoders, dtype=float), t_start,
                            reference.cycles * link.period, route, speed, reference.cycles)
        sent, encoders = 0, np.asarray(fb.encoders, dtype=float)
        if not (dry_run or stay) and len(motion.actuations) > 1:
            try:
                sent, encoders = _stream(link, checks, motion, settle_s, tolerance_mm, callback)
            except BaseException:
                link.hold()  # then bye (the with block): the robot stops where it was going
                raise
    return _Session(motion, sent, encoders, t_start, float("nan") if stay else motion.duration_s)


def _closed_route(motion: Approach, robot: Robot, scene: Scene, period: float,
                  max_speed: float | None) -> tuple[Plan, float, Reference]:
    """``motion`` as a plan of its own, its speed fraction and its reference as ``simulate`` times it."""
    route = Plan.build("move", None, robot, scene, robot.to_configuration(motion.waypoints),
                       robot.to_configuration(motion.actuations), fitness=float("nan"), time_s=0.0,
                       evaluations=0, info={"route": motion.route}, certificate=motion.certificate)
    speed = DEFAULT_SPEED_FRACTION if max_speed is None else \
        min(1.0, float(max_speed) / float(np.max(robot.actuation_rate_max)))
    return route, speed, Reference.from_plan(route, period, speed=speed)


def _run_closed(first: _Session, scene: Scene, link: RobotLink, refiner: str | Controller,
                estimator: ShapeEstimator | None, callback: Callable[[int, int], None] | None) -> RunResult:
    """Run the route of ``first`` in a new session on ``link``, through :func:`tdcr_planner.simulate`
    (whose loop checks that the robot is still where the route starts); KeyboardInterrupt when the
    run was interrupted."""
    assert first.route is not None  # a closed-loop session
    progress = None
    if callback is not None:
        def progress(k: int, row: dict) -> None:
            callback(k + 1, first.cycles)

    run = simulate(first.route, scene, refiner, link, estimator=estimator, callback=progress,
                   settings=SimulationSettings(speed=first.speed, progress=progress is None))
    if run.interrupted:  # the loop told the robot to hold and said bye: it stays there
        raise KeyboardInterrupt
    return run


def _settle(goal: np.ndarray, link: RobotLink, robot: Robot, scene: Scene, run: RunResult, *,
            max_speed: float | None, settle_s: float, tolerance_mm: float) -> _Session:
    """The encoders onto the target after a closed-loop run, in a session of their own, open loop: the
    refiner's corrections and its tracking lag leave them a little off it, and a plan's run needs them
    within the start tolerance."""
    try:
        return _session(link, robot, scene, goal, None, max_speed=max_speed, settle_s=settle_s,
                        tolerance_mm=tolerance_mm, closed=False, dry_run=False, callback=None)
    except NotCertifiedError as exc:
        # Where the refiner held the robot off the target to keep the estimated body clear, the
        # model's body can be in an obstacle: moved (not refused), but not at the target.
        cert = exc.certificate
        assert isinstance(cert, Certificate)
        raise LinkError(
            f"the closed-loop run ended the route short of the target, the refiner keeping the estimated "
            f"body at least {run.summary().min_est_clearance_mm:.2f} mm clear; the straight motion onto the "
            f"target from there is not certified for the robot model (clearance "
            f"{cert.min_clearance_mm:.3f} mm, required {scene.clearance:g} mm), so the robot holds where "
            "it is") from None


def _clock(link: RobotLink, cycle: int) -> float:
    """The controller's clock at the feedback of ``cycle``, s, as the closed loop's."""
    return time.monotonic() if link.realtime else cycle * link.period


def _stream(link: RobotLink, checks: RobotChecks, motion: Approach, settle_s: float, tolerance_mm: float,
            callback: Callable[[int, int], None] | None) -> tuple[int, np.ndarray]:
    """Send the set points one per period, then hold the target until the encoders are within
    ``tolerance_mm`` of it; (commands sent, last encoders). LinkError when they never are."""
    commands = list(motion.actuations[1:])
    n = len(commands)
    settle_cycles = int(math.ceil(settle_s / link.period))
    encoders = motion.start
    t0 = time.monotonic()  # deadlines count from here: certifying took a moment
    for k in range(n + settle_cycles):
        q = commands[k] if k < n else motion.target
        wire = link.limit(q)
        link.send(q)
        if link.sent_seq is not None:
            checks.sent(link.sent_seq, wire)
        if callback is not None and k < n:
            callback(k + 1, n)
        if link.realtime:
            time.sleep(max(0.0, t0 + (k + 1) * link.period - time.monotonic()))
        fb = checks.check(k + 1, link.receive(), _clock(link, k + 1))
        if fb is not None:
            encoders = np.asarray(fb.encoders, dtype=float)
            if k >= n - 1 and _error(encoders, motion.target) <= tolerance_mm:
                return k + 1, encoders
    diff = np.abs(encoders - motion.target)
    j = int(np.argmax(diff))
    raise LinkError(f"the robot did not reach the target within {settle_s:g} s of holding it: its encoders "
                    f"differ by {diff[j]:.2f} mm on {_NAMES[j]} (tolerance {tolerance_mm:g} mm; encoders "
                    f"{np.round(encoders, 3).tolist()})")


def _error(encoders: np.ndarray, target: np.ndarray) -> float:
    return float(np.max(np.abs(encoders - target)))
