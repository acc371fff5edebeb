"""``tdcr-planner move``: bring a robot to a plan's start along a certified, rate-limited motion.

The logic is :func:`tdcr_planner.move` (:mod:`tdcr_planner.reposition`: read it for what is
certified and how the motion is run: closed loop by default, as ``run`` runs a plan, or open loop
with ``--refiner none``); this module parses the options and prints the outcome.

Exit codes: 0 at the target (or, with ``--dry-run``, the motion is certified); 3 the motion is
not certified collision-free in the scene (no command was sent); 2 bad input; 5 the robot link
failed, the robot faulted or did not reach the target (it was told to hold, bye was sent);
130 interrupted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...io.ranges import FLAG_RANGES, flag
from .. import (
    CliError,
    add_plan_scene_option,
    add_refiner_option,
    add_robot_option,
    add_shape_model_option,
    check_plan_scene,
    check_refiner,
    load_robot,
    parse_vector,
    print_scene_hash,
)
from ..progress import add_quiet_option
from .run import EXIT_CLEARANCE, EXIT_LINK, EXIT_NOT_CERTIFIED

if TYPE_CHECKING:
    from ...reposition import MoveResult
    from ...world.scene import Scene


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("move", help="bring a robot over UDP to a plan's start (or an actuation) along a "
                                    "certified, rate-limited straight motion",
                       epilog=f"exit codes: 0 at the target (--dry-run: certified), {EXIT_NOT_CERTIFIED} the "
                              "motion is not certified collision-free or the closed loop's pre-flight "
                              "found the start too close (nothing moved), 2 bad input, "
                              f"{EXIT_LINK} robot link failed or robot fault, {EXIT_CLEARANCE} the closed "
                              "loop could not keep clearance, 130 interrupted")
    p.add_argument("--link", required=True, metavar="udp://HOST:PORT|sim|URL",
                   help="the robot or `tdcr-planner sim-server` (PROTOCOL.md); or sim (a new simulated "
                        "robot at rest), or a scheme added to tdcr_planner.LINKS")
    p.add_argument("--to", required=True, metavar="PLAN.json|Q11,Q12,Q21,Q22,Z_T",
                   help="a plan file (move to its start) or an actuation q11,q12,q21,q22,z_T in mm (the "
                        "protocol's order, what the encoders read)")
    p.add_argument("--scene", default=None, metavar="FILE|case1|case2|case3",
                   help="obstacles the motion is certified against (default: the plan's; required with an "
                        "actuation)")
    add_plan_scene_option(p)
    add_robot_option(p)
    p.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                   help="pre-shared key (hex): speak protocol version 2 (authenticated); default: version 1")
    p.add_argument("--rate", type=flag("--rate"), default=None,
                   help="control rate, Hz: one set point per period "
                        f"(default 25; {FLAG_RANGES['--rate'].hi:g} at most)")
    p.add_argument("--max-speed", type=flag("--max-speed"), default=None, metavar="MM_S",
                   help="largest tendon and translation speed, mm/s (default: half the robot file's rate "
                        "limits, as `run --speed 0.5`; never above them)")
    add_refiner_option(p, ", closed loop as `run`; none streams the motion open loop")
    add_shape_model_option(p)
    p.add_argument("--dry-run", action="store_true",
                   help="read where the robot is, certify the motion and print it; send no command")
    p.add_argument("--json", action="store_true", help="print the outcome as one JSON object")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...errors import ClearanceLostError, NotCertifiedError, StartNotClearError
    from ...link.base import LinkError
    from ...planning.plan import Plan
    from ...reposition import move
    from ...world.scene import load_scene
    from ..progress import progress_bar

    check_refiner(args.refiner)
    if args.refiner == "none" and args.shape_model != "paper":
        raise CliError("--shape-model applies to a closed-loop move, not --refiner none")
    target: Plan | np.ndarray
    if "," in args.to:
        target = parse_vector(args.to, 5, "--to")
        if args.scene is None:
            raise CliError("--to an actuation needs --scene: the motion is certified against its obstacles")
        robot = load_robot(args.robot)
        what = f"q_A {np.round(target, 3).tolist()} mm"
    else:
        if args.robot is not None:
            raise CliError("--robot applies to --to an actuation; a plan carries its robot")
        target = Plan.load(Path(args.to))
        check_plan_scene(args.link, args.scene, args.use_plan_scene)
        robot = target.robot
        what = f"the start of {args.to}"
    scene = target.scene if isinstance(target, Plan) and args.scene is None else load_scene(args.scene)
    print_scene_hash(args.link, scene, args.quiet)
    estimator = None
    if args.refiner != "none":
        from ...estimation.calibrated_model import make_estimator

        estimator = make_estimator(robot, args.shape_model)
    key = None
    if args.key_file is not None:
        from ...link.keys import read_key_file

        key = read_key_file(args.key_file)
    with progress_bar(None, "move", quiet=args.quiet, unit="cycle") as bar:
        def advance(k: int, n: int) -> None:
            bar.total = n
            bar.update(k - bar.n)

        try:
            result = move(target, args.link, robot=robot, scene=scene, rate=args.rate,
                          max_speed=args.max_speed, key=key, dry_run=args.dry_run, refiner=args.refiner,
                          estimator=estimator, callback=advance)
        except (NotCertifiedError, StartNotClearError) as exc:
            raise CliError(f"move to {what} refused: {exc}", EXIT_NOT_CERTIFIED) from None
        except ClearanceLostError as exc:
            raise CliError(f"move stopped: {exc}", EXIT_CLEARANCE) from None
        except LinkError as exc:
            raise CliError(f"move stopped: {exc}", EXIT_LINK) from None
    _report(result, scene, what, args)
    return 0


def _report(result: MoveResult, scene: Scene, what: str, args: argparse.Namespace) -> None:
    """Print the outcome: one JSON object (``--json``) or a sentence."""
    from ...io.files import to_jsonable

    a, cert = result.approach, result.approach.certificate
    run_summary = None if result.run is None else result.run.summary()
    if args.json:
        print(json.dumps(to_jsonable({
            "dry_run": args.dry_run, "moved": result.moved, "refiner": result.refiner, "route": a.route,
            "waypoints": a.waypoints, "duration_s": result.duration_s, "commands": result.commands,
            "final_encoders": result.final_encoders,
            "final_error_mm": result.final_error_mm, "scene": scene.name,
            "certificate": cert.to_dict(),
            "run": None if run_summary is None else run_summary.to_dict()})))
        return
    if result.refiner == "none":
        timing = f" ({a.duration_s:.2f} s, at most {np.round(a.speed, 2).tolist()} mm/s)"
        how = "streamed open loop: a real body can stray from the model by more than that"
    else:  # timed as `run` times a plan
        timing = f" ({result.duration_s:.2f} s, the hold at the target included)"
        how = (f"run in closed loop ({result.refiner} refiner on the estimated shape) to keep a real body, "
               "which strays from the model, clear")
    motion = (f"the motion from q_A {np.round(a.start, 3).tolist()} to {np.round(a.target, 3).tolist()} mm, "
              f"{a.route}{timing}, is certified collision-free in {scene.name}: clearance >= "
              f"{cert.min_clearance_mm:.2f} mm (required {cert.required_mm:g} mm) for the robot model; {how}")
    if run_summary is not None:
        true = "" if run_summary.result == "unknown" else \
            f", true {run_summary.min_true_clearance_mm:.2f} mm ({run_summary.result})"
        motion += f"; estimated clearance >= {run_summary.min_est_clearance_mm:.2f} mm{true}"
    if not cert.collision_free:  # within the start tolerance already, so it stayed
        print(f"ALREADY THERE: the robot is at {what} (within {result.final_error_mm:.3f} mm); the motion "
              f"onto it is not certified collision-free for the robot model (clearance >= "
              f"{cert.min_clearance_mm:.2f} mm, required {cert.required_mm:g} mm), so nothing moved")
    elif args.dry_run:
        print(f"DRY RUN, nothing moved: {motion}")
    elif not result.moved:
        print(f"ALREADY THERE: the robot is at {what} (within {result.final_error_mm:.3f} mm); nothing moved")
    else:
        print(f"MOVED to {what}: {motion}; {result.commands} command{'' if result.commands == 1 else 's'}, "
              f"final encoders within {result.final_error_mm:.3f} mm of the target; the robot holds there")
