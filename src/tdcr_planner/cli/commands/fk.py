"""``tdcr-planner fk``: forward kinematics of one configuration, as JSON."""

from __future__ import annotations

import argparse
import json

from ...io.files import to_jsonable
from ...io.ranges import flag
from .. import add_robot_option, load_robot, parse_vector


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fk", help="forward kinematics of a configuration (JSON out)")
    p.add_argument("--q", required=True, metavar="θ1,φ1,θ2,φ2,z_T",
                   help="configuration: rad, rad, rad, rad, mm")
    add_robot_option(p)
    p.add_argument("--points", type=flag("--points", "fk"), default=0, metavar="N",
                   help="also print the backbone with N points per segment")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    q = parse_vector(args.q, 5, "--q")
    out = {
        "q": q,
        "within_limits": bool(robot.within_limits(q)),
        "tip_position_mm": robot.tip_position(q),
        "tip_direction": robot.tip_direction(q),
        "mid_position_mm": robot.mid_position(q),
        "actuation_mm": robot.to_actuation(q),
    }
    if args.points:
        out["backbone_mm"] = robot.backbone(q, args.points)
    print(json.dumps(to_jsonable(out)))
    return 0
