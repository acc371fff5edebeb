"""The hybrid pipeline as library calls: load a robot, and execute a plan in closed loop.

:func:`simulate` is what ``tdcr-planner run``, ``demo`` and ``reproduce
table5`` call: it certifies the plan's continuous motion in the scene it is
to run in (and the same motion timed at the control period, which cuts the
plan's corners a little), builds the link, the controller and the timed
reference, and runs a :class:`~tdcr_planner.control.loop.ClosedLoop` session.

>>> import tdcr_planner as tp
>>> robot, scene = tp.Robot.default(), tp.load_scene("case1")
>>> plan = tp.plan(robot, scene, rng=0)                          # doctest: +SKIP
>>> result = tp.simulate(plan, refiner="mpc", seed=0)            # doctest: +SKIP
>>> result.summary().result                                      # doctest: +SKIP
'safe'
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .control import CONTROLLERS, Controller, Reference
from .control.loop import ClosedLoop, LoopSettings, RunRecorder, RunResult
from .control.reference import DEFAULT_SPEED, DEFAULT_TIP_SPEED
from .errors import InputError, NotCertifiedError
from .estimation.calibration import parse_arc_lengths
from .io.progress import Progress, ProgressOption, reporting
from .link import LINKS, link_scheme, open_robot_link
from .link.base import REAL_ROBOT_MARKERS
from .model.robot import Robot
from .planning.certify import Certificate, certify
from .planning.plan import Plan
from .world.tracking import SimulatedTracker, Tracker

if TYPE_CHECKING:
    import numpy as np

    from .estimation.ukf import ShapeEstimator
    from .io.runlog import LogRow
    from .link.base import RobotLink
    from .world.scene import Scene

__all__ = ["simulate", "SimulationSettings", "load_robot", "open_link", "view", "check_certificate",
           "check_rate", "DEFAULT_RATE_HZ", "UncertifiedMotionWarning"]

#: The paper's control rate, Hz.
DEFAULT_RATE_HZ = 25.0


class UncertifiedMotionWarning(UserWarning):
    """A motion that is not certified collision-free is being run because it was forced."""


@dataclass(frozen=True)
class SimulationSettings(LoopSettings):
    """How :func:`simulate` times, refines, records and simulates a run (besides :class:`LoopSettings`).

    Attributes
    ----------
    speed, tip_speed, hold_s : float
        Timing of the reference (:meth:`Reference.from_plan`): fraction of the actuation rate
        limits, largest tip speed (mm/s), hold at the goal (s).
    refiner_options : Mapping of str to float
        Settings of a named refiner (e.g. ``{"k_obs": 1e3}`` for ``"mpc"``).
    overwrite : bool
        Replace an existing ``log`` (else InputError before anything moves).
    plant : {"friction", "cosserat"}, optional
        Model of the simulated robot a ``"sim"`` link opens (:func:`open_link`).
    markers : tuple of float, optional
        Arc lengths of body markers, mm from the start of segment 1 (distinct, in
        ``(0, robot.total_length]``): each cycle's row (``log``, ``callback``) also holds the
        simulated robot's true body there, columns ``m1_x .. mK_z``, which makes ``log`` a
        calibration log for :func:`tdcr_planner.estimation.calibration.calibrate`. InputError
        for a real robot (its markers come from a motion-capture system, merged into the log).
    settle_s : float
        The pre-flight's settling window, s (:class:`LoopSettings`; here 0.5 by default).
    settle_max_s : float or None
        How long in all the pre-flight may hold an undecided start, s (:class:`LoopSettings`; here
        4 by default).
    recover_s : float or None
        How long a gap's lower bound may stay below the clearance while the reference is held
        (:class:`LoopSettings`; here 2 s by default).
    progress : bool, callable or None
        A ``tqdm.auto`` bar of the cycles in a terminal or a notebook (``True``), none
        (``False``/None), or ``progress(fraction, text)`` called instead (:mod:`tdcr_planner.io.progress`).
    tracker_latency_ms, tracker_noise_mm : float
        The simulated obstacle tracker of a scene with moving obstacles on the simulated robot:
        the age of its reports, ms, and each coordinate's noise, mm (``run --tracker-latency-ms``,
        ``--tracker-noise-mm``).
    live : str, optional
        ``[HOST:]PORT`` of a live Foxglove view of the run (``run --live``; port 0: a free one,
        host 127.0.0.1 unless given), served by a
        :class:`~tdcr_planner.recording.recorder.StreamRecorder`; None (default): no live view.
    """

    speed: float = DEFAULT_SPEED
    tip_speed: float = DEFAULT_TIP_SPEED
    hold_s: float = 1.0
    refiner_options: Mapping[str, float] = field(default_factory=dict)
    overwrite: bool = True
    plant: str | None = None
    markers: tuple[float, ...] | None = None
    settle_s: float = 0.5
    settle_max_s: float | None = 4.0
    recover_s: float | None = 2.0
    tracker_latency_ms: float = 40.0
    tracker_noise_mm: float = 0.5
    progress: ProgressOption = True
    live: str | None = None

    def simulated_tracker(self, scene: Scene, seed: int) -> SimulatedTracker:
        """The tracker of ``scene``'s moving obstacles on the simulated robot, of these settings."""
        return SimulatedTracker(scene, 1e-3 * self.tracker_latency_ms, self.tracker_noise_mm, seed)


def load_robot(path: str | Path | None = None) -> Robot:
    """The robot file at ``path`` (the paper-like built-in robot when None), fully checked.

    Besides what :meth:`Robot.from_toml` checks, the optional ``[plant]`` table
    (the simulated robot's model and parameters, :func:`tdcr_planner.sim.make_plant`)
    is checked here, with the rest of the file: a typo in it would otherwise
    pass ``fk`` and ``plan`` and be copied into every plan file.

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> robot = tp.load_robot()   # the built-in robot; tp.load_robot("my_robot.toml") reads a file
    >>> robot.total_length        # mm, base to tip along the backbone
    165.0
    >>> robot.tip_position([0.0, 0.0, 0.0, 0.0, 0.0]).tolist()   # straight, stage at 0: on the axis
    [0.0, 0.0, 305.0]
    """
    from .sim.factory import check_plant

    robot = Robot.default() if path is None else Robot.from_toml(path)
    check_plant(robot)
    return robot


def check_rate(rate: float | None) -> None:
    """InputError naming ``rate`` unless it is None or a finite number of Hz > 0."""
    if rate is not None and not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
        raise InputError(f"rate must be a finite number of Hz > 0, got {rate!r}")


def open_link(spec: str, plan: Plan, *, seed: int = 0, period: float = 1.0 / DEFAULT_RATE_HZ,
              plant: str | None = None, **options: Any) -> RobotLink:
    """The robot link ``spec`` by its URL scheme (:data:`tdcr_planner.LINKS`), at the plan's start.

    Parameters
    ----------
    spec : str
        ``"sim"`` (the in-process simulated robot, placed at the start), ``"udp://HOST:PORT"``
        (a robot or ``tdcr-planner sim-server`` speaking PROTOCOL.md, checked to be at the
        start when the link opens) or a URL of a scheme you registered.
    plan : Plan
    seed : int
        Seed of the simulated robot and its sensors.
    period : float
        Control period, s.
    plant : {"friction", "cosserat"}, optional
        The simulated robot's model (default: the robot file's ``[plant] model``, else the
        friction robot); an option of ``"sim"``.
    **options
        The link's own (e.g. ``key`` of a UDP link).
    """
    if plant is not None:
        options["plant"] = plant
    return open_robot_link(spec, plan.robot, period=period, start=plan.actuations[0], seed=seed, **options)


def check_certificate(cert: Certificate, what: str, scene: Scene, force: bool = False,
                      stacklevel: int = 3) -> None:
    """NotCertifiedError when ``cert`` is not collision-free, unless ``force`` (then a warning).

    ``what`` names the motion in the message ("the plan", ...); the message says nothing moved.
    ``stacklevel``: the warning's, so that it points at the user's call (the caller's caller).
    """
    if cert.collision_free:
        return
    why = "a configuration is outside the robot's limits"
    if cert.within_limits:
        why = (f"certified clearance {cert.min_clearance_mm:.3f} mm at step {cert.interval}, required "
               f"{scene.clearance:g} mm")
    if not force:
        raise NotCertifiedError(f"{what} is not certified collision-free in {scene.name} ({why}); nothing "
                                "moved", cert)
    warnings.warn(f"running {what}, which is not certified collision-free ({why})", UncertifiedMotionWarning,
                  stacklevel=stacklevel)


def simulate(plan: Plan, scene: Scene | None = None, refiner: str | Controller = "mpc",
             link: RobotLink | str | None = None, rate: float | None = None, seed: int = 0, *,
             log: str | Path | RunRecorder | None = None, estimator: ShapeEstimator | None = None,
             force: bool = False, callback: Callable[[int, LogRow], None] | None = None,
             settings: SimulationSettings | None = None, mcap: str | Path | None = None,
             tracker: Tracker | None = None) -> RunResult:
    """Execute ``plan`` in closed loop (UKF shape estimate + refiner) on a simulated or real robot.

    Certifies the plan's motion in ``scene`` and timed at the control period, then runs a
    :class:`~tdcr_planner.control.loop.ClosedLoop` session; the result holds both certificates.

    Parameters
    ----------
    plan : Plan
    scene : Scene, optional
        Obstacles to run against (default: the plan's scene).
    refiner : str or Controller
        A name of :data:`tdcr_planner.control.CONTROLLERS` (``"mpc"``, the paper's MPC/SQP refiner;
        ``"nsp"``, the null-space baseline; ``"none"``, open loop) or a controller instance.
    link : RobotLink or str, optional
        The robot: a link instance, or a URL for :func:`open_link` (``"sim"``,
        ``"udp://HOST:PORT"``, a scheme of :data:`tdcr_planner.LINKS`). Default: the in-process
        simulated friction robot seeded with ``seed``, at the plan's start.
    rate : float, optional
        Control rate, Hz (default 25, the paper's; a link instance's period rules).
    seed : int
        Seed of the simulated robot, sensors and obstacle tracker.
    log : path or RunRecorder, optional
        CSV run log (:mod:`tdcr_planner.io.runlog`) with its ``.meta.json``; or a recorder of
        your own (then ``callback``, ``settings.markers`` and ``settings.overwrite`` are its).
    estimator : ShapeEstimator, optional
        Default: the paper's UKF for ``plan.robot``.
    force : bool
        Run a plan whose motion is not certified collision-free in ``scene`` (with an
        :class:`UncertifiedMotionWarning`) instead of raising :class:`~tdcr_planner.errors.NotCertifiedError`.
    callback : callable(k, row), optional
        Called after each cycle with its run-log row.
    settings : SimulationSettings, optional
        Reference timing, refiner options, cycles, simulated plant, markers, live view (``live``).
    mcap : path, optional
        An MCAP recording of the run (:class:`~tdcr_planner.recording.recorder.StreamRecorder`).
    tracker : callable(t) or object with ``report(t)``, optional
        Where the obstacles are at run time t (:mod:`tdcr_planner.world.tracking`); default: the
        scene's ``SimulatedTracker`` on an in-process robot, else the link's reports.

    Returns
    -------
    RunResult

    Raises
    ------
    NotCertifiedError
        The motion is not certified collision-free (nothing moved, no link opened).
    LinkError
        The robot link failed (the log keeps the completed cycles).
    SafetyError
        The start is not clear, or the run could not keep clearance (the robot holds; bye sent).

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> plan = tp.plan(tp.load_robot(), tp.load_scene("case1"), rng=0, time_budget_s=1.0)
    >>> run = tp.simulate(plan, refiner="mpc", seed=0, settings=tp.SimulationSettings(max_cycles=10))  # 0.4 s
    >>> run.cycles, run.summary().result
    (10, 'safe')
    """
    settings, scene = settings or SimulationSettings(), plan.scene if scene is None else scene
    period = _check_inputs(plan, refiner, link, rate, log, callback, settings)
    markers = None if settings.markers is None else parse_arc_lengths(settings.markers, plan.robot, "markers")
    still = scene.at(0.0)  # a moving world as it stands at t = 0, which the plan was made for
    plan_cert, reference, ref_cert = _certified_reference(plan, still, period, settings, force)
    controller = CONTROLLERS[refiner](plan.robot, still, period, **dict(settings.refiner_options)) \
        if isinstance(refiner, str) else refiner
    link, tracker = _link_and_tracker(link, tracker, plan, scene, seed, period, settings, markers)
    with reporting(settings.progress, "simulate") as report:
        recorder = _recorder(log, settings.overwrite, markers, _reported(callback, report, reference.cycles),
                             mcap, settings.live)
        result = ClosedLoop(plan, link, controller, estimator, reference=reference, scene=scene,
                            settings=settings, recorder=recorder, force=force, tracker=tracker).run()
    return dataclasses.replace(result, plan_certificate=plan_cert, reference_certificate=ref_cert)


def _certified_reference(plan: Plan, scene: Scene, period: float, settings: SimulationSettings,
                         force: bool) -> tuple[Certificate, Reference, Certificate]:
    """:func:`simulate`'s checks of the motion: (the plan's certificate in ``scene``, the plan timed
    at the control period ``period`` s as the reference to track, the reference's certificate).
    Among moving obstacles ``scene`` is the world at t = 0; the loop checks the remainder against
    the tracked motion as it goes (:mod:`tdcr_planner.control.replan`).

    Certified before anything moves and before the link is opened: a plan file's own claim is not
    trusted, and the scene may differ from the plan's. NotCertifiedError unless ``force``.
    """
    plan_cert = plan.certify(scene)
    check_certificate(plan_cert, "the plan", scene, force, stacklevel=4)
    reference = Reference.from_plan(plan, period, speed=settings.speed, tip_speed=settings.tip_speed,
                                    hold_s=settings.hold_s)
    # What the controller is told to track: the plan resampled at the control period, straight between
    # cycles, which cuts the plan's corners a little; certified too, so the corners are covered.
    ref_cert = certify(plan.robot, scene, plan.robot.to_configuration(reference.actuation))
    if plan_cert.collision_free:
        check_certificate(ref_cert, "the plan timed at the control period", scene, force, stacklevel=4)
    return plan_cert, reference, ref_cert


def _link_and_tracker(link: RobotLink | str | None, tracker: Tracker | None, plan: Plan, scene: Scene,
                      seed: int, period: float, settings: SimulationSettings,
                      markers: np.ndarray | None) -> tuple[RobotLink, Tracker | None]:
    """:func:`simulate`'s link (``link`` opened when it is a URL or None) and tracker (``tracker``, or
    among moving obstacles on an in-process, not real-time, robot the scene's simulated one)."""
    if link is None or isinstance(link, str):
        link = _open(link or "sim", plan, seed, period, settings.plant, markers)
    if tracker is None and scene.moving.any() and not link.realtime:
        tracker = settings.simulated_tracker(scene, seed)
    return link, tracker


def _reported(callback: Callable[[int, LogRow], None] | None, report: Progress | None,
              cycles: int) -> Callable[[int, LogRow], None] | None:
    """``callback`` (k, row) that also reports cycle k + 1 of ``cycles`` to ``report`` (none: itself)."""
    if report is None:
        return callback

    def both(k: int, row: LogRow) -> None:
        report(min(1.0, (k + 1) / cycles), f"cycle {k + 1}")  # a replanned reference may run longer
        if callback is not None:
            callback(k, row)

    return both


def _recorder(log: str | Path | RunRecorder | None, overwrite: bool, markers: np.ndarray | None,
              callback: Callable[..., None] | None, mcap: str | Path | None, live: str | None) -> RunRecorder:
    """:func:`simulate`'s recorder: ``log`` when it is one, else of the CSV log, MCAP file and live view."""
    if isinstance(log, RunRecorder):
        if mcap is not None or live is not None:
            raise InputError("mcap and settings.live apply to the log simulate records, not to a recorder "
                             "instance: give them to a StreamRecorder")
        return log
    if mcap is None and live is None:
        return RunRecorder(log, overwrite=overwrite, markers=markers, callback=callback)
    # Imported here: the MCAP and Foxglove libraries load only for a run that records or serves.
    from .recording.recorder import StreamRecorder

    return StreamRecorder(log, mcap=mcap, live=live, overwrite=overwrite, markers=markers, callback=callback)


def _open(url: str, plan: Plan, seed: int, period: float, plant: str | None,
          markers: np.ndarray | None) -> RobotLink:
    """:func:`open_link` of ``url``; InputError when ``markers`` are asked of a robot without a true body."""
    link = open_link(url, plan, seed=seed, period=period, plant=plant)
    if markers is not None and link.true_body(markers) is None:
        raise InputError(f"markers need a simulated robot, not link {url!r}: {REAL_ROBOT_MARKERS}")
    return link


def _check_inputs(plan: Plan, refiner: str | Controller, link: RobotLink | str | None, rate: float | None,
                  log: str | Path | RunRecorder | None, callback: Callable[..., None] | None,
                  settings: SimulationSettings) -> float:
    """:func:`simulate`'s checks before anything is certified or opened; the control period, s."""
    if isinstance(refiner, str):
        CONTROLLERS[refiner]  # an unknown name fails first
    elif settings.refiner_options:
        raise InputError("refiner_options apply to a named refiner, not to a controller instance")
    if isinstance(link, str):
        LINKS[link_scheme(link)]  # so does an unknown link
    if settings.plant is not None:
        from .sim.models import plant_model

        plant_model(plan.robot, settings.plant)
        if link is not None and not isinstance(link, str):
            raise InputError("plant applies to a link simulate opens, not to a link instance")
    check_rate(rate)
    if isinstance(log, RunRecorder) and (callback is not None or settings.markers is not None
                                         or not settings.overwrite):
        raise InputError("callback, markers and overwrite apply to the log simulate records, not to a "
                         "recorder instance: give them to the recorder")
    if link is None or isinstance(link, str):
        return 1.0 / (DEFAULT_RATE_HZ if rate is None else rate)
    if rate is not None and abs(rate * link.period - 1.0) > 1e-9:
        raise InputError(f"rate {rate:g} Hz differs from the link's period {link.period:g} s")
    return link.period


def view(source: Plan | RunResult | str | Path, out: str | Path, max_frames: int = 200,
         progress: Callable[[float, str], None] | None = None) -> Path:
    """Write the interactive 3D page (self-contained HTML, works offline) of a plan or a run.

    Parameters
    ----------
    source : Plan, RunResult or path
        A plan, a plan file (``.json``), a run's result (its log is shown, so it
        must have been run with ``log=``) or a run log (``.csv``).
    out : path
        HTML file to write.
    max_frames : int
        Animation frames at most (>= 2).
    progress : callable, optional
        ``progress(fraction, text)`` as the page's frames are built.

    Returns
    -------
    Path
        ``out``.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import tdcr_planner as tp
    >>> plan = tp.plan(tp.load_robot(), tp.load_scene("case1"), rng=0, time_budget_s=1.0)
    >>> page = tp.view(plan, Path(tempfile.mkdtemp()) / "plan.html")   # or a RunResult, a run.csv
    >>> page.name, "plotly" in page.read_text()[:5000].lower()
    ('plan.html', True)
    """
    from .viz.interactive import write_html
    from .viz.views import plan_view, view_data

    if max_frames < 2:
        raise InputError(f"max_frames must be >= 2, got {max_frames}")
    if isinstance(source, Plan):
        data = plan_view(source)
    elif isinstance(source, RunResult):
        if source.log_path is None:
            raise InputError("this run kept no log (simulate(..., log=PATH) writes one): nothing to view")
        data = view_data(source.log_path)
    else:
        if not Path(source).exists():
            raise InputError(f"{source}: file not found")
        data = view_data(Path(source))
    write_html(data, out, max_frames, progress)
    return Path(out)
