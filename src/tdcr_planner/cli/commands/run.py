"""``tdcr-planner run``: execute a plan in closed loop (UKF + refiner) and log every cycle.

Before it moves, the plan's continuous motion is certified anew against the
scene it will run in (:meth:`Plan.certify <tdcr_planner.planning.plan.Plan.certify>`:
a plan file's own claim is not trusted, and ``--scene`` may differ from the
plan's), and so is the motion the controller is told to track (the plan
resampled at the control period, straight between cycles); a plan that is
not certified collision-free is refused with exit 3 unless ``--force`` is given: on a terminal
the user is asked first (yes runs it, as ``--force`` would), elsewhere the message asks for
``--force``. On a terminal a progress bar counts the cycles (stderr; none with ``--quiet``).

Pre-flight: before the first motion command the start is held for ``--settle-s`` (default
0.5 s) with the estimator running; then, when an obstacle's settled gap lower bound (the
window's mean estimated gap - k sigma, k = Phi^-1(``--confidence``)) is below the scene's
clearance (held on and judged again while its upper bound is above it, up to
``--settle-max-s``, default 4 s, k then keeping the confidence over all the looks), the run is
refused with
exit 3 ("the robot's estimated body at the start is X mm from obstacle #k (required E mm)";
hold and bye sent, nothing moved) unless ``--force``. The bound covers the tip tracker's noise;
``--mocap-registration-mm`` adds its registration accuracy to the robot's base (default 0: the
simulated trackers have none; set it on a real rig).

Exit codes: 0 the run finished and the true body never entered an obstacle
(or the link gives no ground truth); 3 the plan is not certified
collision-free in the scene, or the pre-flight found the start too close (nothing moved);
``EXIT_COLLIDED`` = 4 the simulated robot's true body intersected an obstacle; 2 bad input;
``EXIT_LINK`` = 5 the robot link failed or the robot did not do what it was told (no answer, robot not at
the plan's start, feedback lost for too many periods, robot in its safe state,
or a fault found by :mod:`tdcr_planner.control.watchdog`: the message names it
and the cycle; the robot was told to hold and bye was sent; the log of the
completed cycles is kept); ``EXIT_CLEARANCE`` = 6 could not keep clearance: with the mpc refiner,
an obstacle's gap lower bound stayed below the scene's clearance for ``--recover-s`` (default 2 s)
while the plan's progress was held ("could not keep clearance: ..."; hold and bye sent, the log
kept); 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM
(either way the robot is told to hold, bye is sent, and the log and the
summary of the completed cycles are still written).

With ``--markers s1,...,sK`` (simulated robot only) the log also holds the true body at
those arc lengths each cycle, ``m1_x .. mK_z`` after the usual columns: a calibration
log for ``tdcr-planner calibrate`` (docs/calibration.md).

The log is opened only once the robot answered; an existing log (or its
``.meta.json``) is refused unless ``--overwrite``, and so is a log that would
replace an input file.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from ...control.loop import EXIT_COLLIDED, RunResult, StartNotClearError
from ...control.reference import DEFAULT_SPEED, DEFAULT_TIP_SPEED, Reference
from ...control.replan import ReplanSettings
from ...errors import ClearanceLostError, NotCertifiedError
from ...io.ranges import FLAG_RANGES, flag
from ...link.base import REAL_ROBOT_MARKERS, RobotLink
from .. import (
    CliError,
    add_plan_scene_option,
    add_plant_option,
    add_refiner_option,
    add_shape_model_option,
    check_plan_scene,
    check_refiner,
    make_output_folder,
    obstacles_touched,
    print_scene_hash,
)
from ..progress import add_quiet_option

EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_TERMINATED = 143  # 128 + SIGTERM
EXIT_LINK = 5
EXIT_NOT_CERTIFIED = 3
EXIT_CLEARANCE = 6

if TYPE_CHECKING:
    from ...pipeline import SimulationSettings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a plan in closed loop on the simulated robot and log each cycle",
                       epilog=f"exit codes: 0 safe, {EXIT_NOT_CERTIFIED} plan not certified collision-free "
                              "or start not clear (nothing moved; --force runs it), "
                              f"{EXIT_COLLIDED} collided (true body inside an obstacle), 2 bad input, "
                              f"{EXIT_LINK} robot link failed or robot fault, "
                              f"{EXIT_CLEARANCE} could not keep clearance (held, bye), "
                              f"{EXIT_INTERRUPTED} interrupted (SIGINT), {EXIT_TERMINATED} terminated "
                              "(SIGTERM)")
    p.add_argument("--plan", type=Path, required=True, help="plan file (JSON) from `tdcr-planner plan`")
    p.add_argument("--scene", default=None, metavar="FILE|case1|case2|case3",
                   help="obstacles to run against (default: the plan's scene)")
    add_plan_scene_option(p)
    add_refiner_option(p)
    p.add_argument("--link", default="sim",
                   help="robot link: sim (in-process friction robot, default) or udp://HOST:PORT (a robot "
                        "or `tdcr-planner sim-server` speaking PROTOCOL.md, in real time; it must be at the "
                        "plan's start within 0.5 mm per actuation), or a scheme added to tdcr_planner.LINKS")
    p.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                   help="pre-shared key (hex) of a udp:// robot: speak protocol version 2 (authenticated); "
                        "default: version 1")
    add_plant_option(p)
    add_shape_model_option(p)
    p.add_argument("--log", type=Path, required=True,
                   help="per-cycle CSV log to write (a new file unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --log and its .meta.json")
    p.add_argument("--markers", default=None, metavar="s1,...,sK",
                   help="also log the simulated robot's true body at these arc lengths, mm from the start of "
                        "segment 1 (distinct, each in (0, total length]), as columns m1_x, m1_y, m1_z, ..., "
                        "mK_z: the log is then a calibration log for `tdcr-planner calibrate "
                        "--marker-arc-lengths s1,...,sK` (--link sim only)")
    p.add_argument("--plot", type=Path, default=None, help="also write the run figure: PNG, or vector output "
                   "by the suffix (run.pdf, run.svg)")
    p.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                   help="also record the run as MCAP (ROS 2 messages in CDR: actuation, tip, 3D scene, "
                        "clearance), for Foxglove or ros2 bag (a new file unless --overwrite)")
    p.add_argument("--live", default=None, metavar="[HOST:]PORT",
                   help="serve the same channels live over the Foxglove WebSocket protocol while the loop "
                        "runs (default host 127.0.0.1; off by default)")
    p.add_argument("--seed", type=flag("--seed"),
                   default=0, help="seed of the simulated robot and sensors (default 0)")
    p.add_argument("--rate", type=flag("--rate"), default=None,
                   help="control rate, Hz: the loop, the timed reference and the refiner's steps follow it "
                        f"(default 25, the paper's; {FLAG_RANGES['--rate'].hi:g} at most)")
    p.add_argument("--speed", type=flag("--speed"), default=DEFAULT_SPEED,
                   help="fraction of the actuation rate limits the plan is timed at "
                        f"(default {DEFAULT_SPEED:g})")
    p.add_argument("--tip-speed", type=flag("--tip-speed"), default=DEFAULT_TIP_SPEED,
                   help=f"largest tip and mid speed, mm/s (default {DEFAULT_TIP_SPEED:g})")
    p.add_argument("--hold", type=flag("--hold"),
                   default=1.0, help="time the goal is held after the motion, s")
    p.add_argument("--k-obs", type=flag("--k-obs"), default=None,
                   help="obstacle weight of the mpc refiner (default 1e3)")
    p.add_argument("--tracking-filter-s", type=flag("--tracking-filter-s"), default=None,
                   help="time constant of the mpc refiner's tracking state, the estimated body's offset "
                        "from the model's averaged over it, s (default 0.2; 0: the paper's, the estimate "
                        "as it is)")
    p.add_argument("--confidence", type=flag("--confidence"), default=0.99,
                   help="one-sided confidence of each estimated gap's lower bound, mean - k sigma with "
                        "k = Phi^-1(confidence), the standard normal quantile (default 0.99: k = 2.33); "
                        "the refiner keeps the lower bound clear, and the pre-flight checks it")
    p.add_argument("--settle-s", type=flag("--settle-s"), default=0.5,
                   help="pre-flight: hold the start this long with the estimator running, then refuse to "
                        f"move (exit {EXIT_NOT_CERTIFIED}) when an obstacle's gap lower bound is below the "
                        "scene's clearance (default 0.5 s; 0 skips the check)")
    p.add_argument("--settle-max-s", type=flag("--settle-max-s"), default=4.0,
                   help="pre-flight: while undecided (a lower bound below the clearance, every upper bound "
                        "above it) hold the start and judge it again every --settle-s, up to this long in "
                        "all (default 4 s; at most 4 looks, spaced geometrically over a longer hold; less "
                        "than two windows: one; among moving obstacles always one)")
    p.add_argument("--mocap-registration-mm", type=flag("--mocap-registration-mm"), default=0.0,
                   help="pre-flight: the tip tracker's registration accuracy to the robot's base, mm (one "
                        "sigma), a bias the settling window does not average out (default 0: the "
                        "simulated trackers have none; set it on a real rig)")
    p.add_argument("--recover-s", type=flag("--recover-s"), default=2.0,
                   help="with --refiner mpc: while an obstacle's gap lower bound is below the clearance the "
                        "plan's progress is held as the refiner pushes away; not restored within this long, "
                        f"the robot holds and the run stops with exit {EXIT_CLEARANCE} (default 2 s)")
    _add_moving_options(p)
    p.add_argument("--force", action="store_true",
                   help="run a plan whose motion is not certified collision-free in the scene, or from a "
                        "start the pre-flight finds too close to an obstacle (without it, either is refused; "
                        "an uncertified plan after asking on a terminal)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...link.base import LinkError
    from ...pipeline import DEFAULT_RATE_HZ, simulate
    from ...planning.plan import Plan
    from ...recording.worker import parse_live
    from ...world.scene import load_scene
    from ..progress import progress_bar

    check_refiner(args.refiner)
    _check_link_options(args)
    _refuse_input_as_log(args)
    plan = Plan.load(args.plan)
    from ...estimation.calibrated_model import load_shape_model, make_estimator
    from ...estimation.calibration import parse_arc_lengths

    markers = None if args.markers is None else parse_arc_lengths(args.markers, plan.robot, "--markers")
    shape_model = load_shape_model(args.shape_model)
    scene = plan.scene if args.scene is None else load_scene(args.scene)
    settings = _settings(args, markers)
    link = _link(args, plan)  # opened here with its options (plant, key); simulate takes it as it is
    if markers is not None and link.true_body(markers) is None:
        raise CliError(f"--markers applies to --link sim, not {args.link}: {REAL_ROBOT_MARKERS}")
    check_plan_scene(args.link, args.scene, args.use_plan_scene)
    print_scene_hash(args.link, scene, args.quiet)
    for out in (args.log, args.plot, args.mcap):
        if out is not None:
            make_output_folder(out)
    if args.live is not None:
        host, port = parse_live(args.live)  # a bad address fails before anything is certified
        if not args.quiet:
            where = f"ws://{host}:{port}" if port else f"a free port of {host} (--live PORT names one)"
            print(f"live view: {where} (Foxglove: open connection)", file=sys.stderr)
    # The bar's total: the cycles of the reference simulate times the plan into, with the same settings.
    reference = Reference.from_plan(plan, 1.0 / (DEFAULT_RATE_HZ if args.rate is None else args.rate),
                                    speed=args.speed, tip_speed=args.tip_speed, hold_s=args.hold)
    before = _stamp(args.log)
    cycles_run = [0]

    def attempt(force: bool) -> RunResult:
        with progress_bar(reference.cycles, "run", quiet=args.quiet, unit="cycle") as bar:
            def advance(k: int, row: dict) -> None:
                cycles_run[0] += 1  # motion cycles only: the pre-flight's rows reach no callback
                bar.update(1)

            return simulate(plan, scene, args.refiner, link, args.rate, args.seed, log=args.log,
                            estimator=make_estimator(plan.robot, shape_model), force=force, callback=advance,
                            settings=settings, mcap=args.mcap)

    try:
        with _signals_interrupt() as received:
            try:
                result = attempt(args.force)
            except NotCertifiedError as exc:
                result = attempt(_forced(str(exc).replace("the plan", f"the plan {args.plan}", 1)))
    except ClearanceLostError as exc:
        raise CliError(f"run stopped: {exc}; bye sent (log of the completed cycles: {args.log})",
                       EXIT_CLEARANCE) from None
    except StartNotClearError as exc:
        raise CliError(f"run refused: {exc} (hold and bye sent; --force moves anyway)", EXIT_NOT_CERTIFIED) \
            from None
    except LinkError as exc:
        # Before the robot answered at the start no log was written; from then on (the pre-flight's
        # rows first) it keeps every command that left.
        written = _stamp(args.log) not in (None, before)
        kept = f" (log of the completed cycles: {args.log})" if written else " (no cycle ran)"
        # a robot fault names its cycle; a link error (estop, silence, bye) is named here
        named = getattr(exc, "cycle", None) is not None
        at = "" if named else (f" at cycle {cycles_run[0]}" if cycles_run[0]
                               else " in the pre-flight, holding at the start" if written else "")
        raise CliError(f"run stopped{at}: {exc}{kept}", EXIT_LINK) from None
    _report(result, scene, args)
    if result.interrupted:
        return EXIT_TERMINATED if received == [signal.SIGTERM] else EXIT_INTERRUPTED
    return EXIT_COLLIDED if result.collided else 0


def _settings(args: argparse.Namespace, markers: Iterable[float] | None) -> SimulationSettings:
    """The run's :class:`SimulationSettings` from its flags (``markers``: checked arc lengths or None)."""
    from ...pipeline import SimulationSettings

    replan = ReplanSettings(enabled=not args.no_replan, deadline_ms=args.replan_ms,
                            timeout_s=args.replan_timeout_s)
    return SimulationSettings(speed=args.speed, tip_speed=args.tip_speed, hold_s=args.hold,
                              refiner_options=_refiner_options(args),
                              overwrite=args.overwrite, markers=None if markers is None else tuple(markers),
                              confidence=args.confidence, settle_s=args.settle_s,
                              settle_max_s=args.settle_max_s, recover_s=args.recover_s,
                              settled_sigma_mm=args.mocap_registration_mm,
                              tracker_latency_ms=args.tracker_latency_ms,
                              tracker_noise_mm=args.tracker_noise_mm, replan=replan, live=args.live,
                              progress=None)  # the command draws its own bar


def _refiner_options(args: argparse.Namespace) -> dict[str, float]:
    """The mpc refiner's settings given by flags (``MPCSettings`` fields)."""
    return {name: getattr(args, name) for name in ("k_obs", "tracking_filter_s")
            if getattr(args, name) is not None}


def _add_moving_options(p: argparse.ArgumentParser) -> None:
    """The flags of a run among moving obstacles (a scene with ``motion`` tables)."""
    p.add_argument("--tracker-latency-ms", type=flag("--tracker-latency-ms"), default=40.0,
                   help="with --link sim and a moving scene: the simulated obstacle tracker's latency, ms "
                        "(default 40)")
    p.add_argument("--tracker-noise-mm", type=flag("--tracker-noise-mm"), default=0.5,
                   help="... and the noise of each reported coordinate, mm (default 0.5)")
    p.add_argument("--replan-ms", type=flag("--replan-ms"), default=150.0,
                   help="among moving obstacles: the deadline of a replan of the plan's remainder, ms "
                        "(default 150; the best certified remainder found by then is taken)")
    p.add_argument("--replan-timeout-s", type=flag("--replan-timeout-s"), default=5.0,
                   help="how long progress may hold without a certified remainder before the robot holds "
                        f"and the run stops with exit {EXIT_CLEARANCE} (default 5 s)")
    p.add_argument("--no-replan", action="store_true",
                   help="never check nor replace the plan's remainder among moving obstacles")


def _stamp(path: Path) -> int | None:
    """The modification time of ``path``, ns (None when there is no such file): whether a run wrote it."""
    return path.stat().st_mtime_ns if path.exists() else None


def _check_link_options(args: argparse.Namespace) -> None:
    """CliError for options that do not fit: a key for the simulated robot, ``--k-obs`` or
    ``--tracking-filter-s`` without mpc.

    Whether the link takes ``--plant`` is its factory's to say (:data:`tdcr_planner.LINKS`), and
    whether it can record ``--markers`` its ``true_body``'s (:func:`_link`): a scheme of the
    user's can simulate a robot too."""
    if args.key_file is not None and args.link == "sim":
        raise CliError("--key-file applies to a udp:// link only, not --link sim")
    for name in ("k_obs", "tracking_filter_s"):
        if getattr(args, name) is not None and args.refiner != "mpc":
            raise CliError(f"--{name.replace('_', '-')} applies to the mpc refiner only, not {args.refiner}")


def _link(args: argparse.Namespace, plan) -> RobotLink:
    """The robot link of ``--link`` by its scheme (:data:`tdcr_planner.LINKS`), not yet open."""
    from ...pipeline import DEFAULT_RATE_HZ, open_link

    options = {}
    if args.key_file is not None:
        from ...link.keys import read_key_file

        options["key"] = read_key_file(args.key_file)
    period = 1.0 / (DEFAULT_RATE_HZ if args.rate is None else args.rate)
    return open_link(args.link, plan, seed=args.seed, period=period, plant=args.plant, **options)


def _report(result: RunResult, scene, args: argparse.Namespace) -> None:
    """Print the summary (text or ``--json``) and write the ``--plot``."""
    summary = result.summary()
    if args.plot is not None:
        from ...io.runlog import read_run_log
        from ...viz.run_plots import plot_run

        plot_run(read_run_log(args.log), scene, args.plot,
                 title=f"{args.plan.name}: {result.controller} on {scene.name} ({summary.result})")
    if args.json:
        from ...io.files import to_jsonable

        print(json.dumps(to_jsonable(summary.to_dict())))
    else:
        print(_text(summary, scene, args, known=result.collided is not None))


def _forced(refusal: str) -> bool:
    """True when the user, asked on a terminal, wants a plan run that ``refusal`` says is not certified;
    CliError (exit 3) otherwise, and always when stdin is not a terminal: a script must say ``--force``."""
    if not sys.stdin.isatty():
        raise CliError(f"{refusal}: give --force to run it anyway (stdin is not a terminal to ask on)",
                       EXIT_NOT_CERTIFIED)
    print(f"tdcr-planner: warning: {refusal}. Run it anyway? [y/N] ", end="", file=sys.stderr, flush=True)
    if sys.stdin.readline().strip().lower() not in ("y", "yes"):
        raise CliError(f"{refusal} (answered no; --force runs it without asking)", EXIT_NOT_CERTIFIED)
    return True


def _refuse_input_as_log(args) -> None:
    """CliError when the log, its .meta.json or the MCAP file would replace an input (``--log plan.json``)."""
    from ...io.runlog import meta_path

    inputs = [args.plan] + [Path(p) for p in (args.scene, args.key_file) if p is not None]
    for out in (args.log, meta_path(args.log)):
        for path in inputs:
            if path.exists() and out.exists() and out.resolve() == path.resolve():
                raise CliError(f"--log {args.log} would overwrite the input file {path}: give another --log")
    for path in inputs + [args.log] if args.mcap is not None else []:
        if path.exists() and args.mcap.exists() and args.mcap.resolve() == path.resolve():
            raise CliError(f"--mcap {args.mcap} would overwrite the file {path}: give another --mcap")


@contextmanager
def _signals_interrupt():
    """SIGTERM, like SIGINT, ends the run as an interruption (hold, bye, summary); yields the signals
    received."""
    received: list[int] = []

    def interrupt(signum, frame):
        received.append(signum)
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _text(summary, scene, args, known: bool) -> str:
    s = summary.to_dict()
    estimated = (f"estimated {s['min_est_clearance_mm']:.2f} mm (lower bound "
                 f"{s['min_est_clearance_lower_mm']:.2f} mm at confidence {args.confidence:g}); the plan's "
                 f"certified clearance {s['plan_certified_clearance_mm']:.2f} mm")
    if not known:  # no ground truth over the link: nothing to say about the true body
        truth = [f"  true clearance: unknown (real robot); {estimated}"]
    else:
        truth = [f"  {obstacles_touched(s['intruded_obstacles'], s['margin_violated_obstacles'], scene)}",
                 f"  minimum true clearance {s['min_true_clearance_mm']:.2f} mm, {estimated}"]
    lines = [
        f"{s['result'].upper()}: refiner {s['controller']}, {s['cycles']} cycles"
        f"{' (interrupted)' if s['interrupted'] and s['result'] != 'interrupted' else ''} on {scene.name}",
        *truth,
        f"  final tip error {s['final_tip_error_mm']:.2f} mm",
        f"  compute per cycle: mean {s['compute_ms_mean']:.2f} ms, p99 {s['compute_ms_p99']:.2f} ms "
        f"(estimator {s['estimator_ms_mean']:.2f}, refiner {s['refiner_ms_mean']:.2f}); "
        f"statuses {s['status_counts']}; missing feedback {s['missing_feedback']}",
        f"  log: {args.log}" + (f", plot: {args.plot}" if args.plot else ""),
    ]
    if "link_counters" in s:  # a real-time link
        lines.insert(-1, f"  real time: achieved {s['achieved_rate_hz']:.2f} Hz, missed deadlines "
                         f"{s['missed_deadlines']}; link {s['link_counters']}")
    if "replans" in s:  # among moving obstacles
        kinds = ", ".join(s["replan_kinds"]) or "none"
        lines.insert(-1, f"  replans: {s['replans']} (used {s['replans_used']}: {kinds}), latency p50 "
                         f"{s['replan_ms_p50']:.1f} ms, p99 {s['replan_ms_p99']:.1f} ms; progress held "
                         f"{s['replan_held_cycles']} cycles")
    return "\n".join(lines)


