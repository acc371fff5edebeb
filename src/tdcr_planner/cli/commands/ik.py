"""``tdcr-planner ik``: inverse kinematics of a tip (and optional mid) target, as JSON."""

from __future__ import annotations

import argparse
import json

from ...io.files import to_jsonable
from ...io.ranges import flag
from .. import add_robot_option, load_robot, parse_vector

EXIT_UNREACHABLE = 3
#: Default --tol-mm: far below a tracker's noise (0.5 mm), far above the rounding of printed points.
DEFAULT_TOL_MM = 0.1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ik", help="inverse kinematics of a tip (and mid) position (JSON out)")
    p.add_argument("--tip", required=True, metavar="x,y,z", help="tip position, mm")
    p.add_argument("--mid", metavar="x,y,z", help="mid position, mm (the paper's two-point IK)")
    p.add_argument("--segment1", choices=("exact", "gaussian"), default="exact",
                   help="segment-1 solution from the mid position (default: exact)")
    p.add_argument("--tol-mm", type=flag("--tol-mm"), default=DEFAULT_TOL_MM,
                   help="largest tip (and mid) residual that counts as reached, mm (default "
                        f"{DEFAULT_TOL_MM:g}: measured points are rounded and noisy, and a tip and a mid "
                        "are six equations for five unknowns, solved in the least-squares sense)")
    add_robot_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    tip = parse_vector(args.tip, 3, "--tip")
    mid = None if args.mid is None else parse_vector(args.mid, 3, "--mid")
    res = robot.inverse(tip, mid, segment1=args.segment1, tol=args.tol_mm)
    out = {
        "success": bool(res.success),
        "message": res.message,
        "q": res.q,
        "tip_residual_mm": res.residual_mm,
        "iterations": res.iterations,
        "tol_mm": args.tol_mm,
        "tip_position_mm": robot.tip_position(res.q),
        "mid_position_mm": robot.mid_position(res.q),
    }
    if mid is not None:
        out["mid_residual_mm"] = res.mid_residual_mm
    print(json.dumps(to_jsonable(out)))
    # An unreachable target is an answer, not a usage error: JSON out and its own exit code.
    return 0 if res.success else EXIT_UNREACHABLE
