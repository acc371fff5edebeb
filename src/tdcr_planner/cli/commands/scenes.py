"""``tdcr-planner scenes``: generate random scenes that are feasible by construction, one TOML file each."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ...io.ranges import flag
from .. import CliError, add_robot_option, load_robot, make_output_folder
from ..progress import add_quiet_option, fraction_progress

#: Exit code when the family cannot be generated for the robot (too small for the clearance asked).
EXIT_NOT_GENERATED = 3


def register(sub: argparse._SubParsersAction) -> None:
    from ...campaign.generator import FAMILIES

    p = sub.add_parser("scenes", help="generate random scenes feasible by construction (TOML files)")
    p.add_argument("--family", required=True, metavar="|".join(FAMILIES),
                   help="how the spheres are placed: "
                        + ", ".join(f"{name} ({k} spheres)" if name != "moving" else
                                    f"{name} ({k} still spheres and 1-3 moving ones)"
                                    for name, k in FAMILIES.items()))
    p.add_argument("--count", type=flag("--count"),
                   required=True, metavar="N", help="number of scenes (>= 1)")
    p.add_argument("--seed", type=flag("--seed"), required=True, metavar="S",
                   help="seed (the same seed gives the same scenes)")
    add_robot_option(p)
    p.add_argument("--obstacles", type=flag("--obstacles"), default=None, metavar="K",
                   help="spheres per scene (default: the family's; moving: the still ones)")
    p.add_argument("--clearance", type=flag("--clearance"), default=2.0, metavar="MM",
                   help="the scenes' required clearance, mm (default 2)")
    p.add_argument("--shapes", action="store_true",
                   help="mix shapes: replace each sphere by a box, cylinder or capsule inscribed in it "
                        "(random kind and orientation; the scene stays feasible by the same motion)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder to write <name>.toml into (created if missing)")
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...campaign.generator import FAMILIES, generate_scenes, write_scene_toml
    from ...errors import GenerationError

    if args.family not in FAMILIES:
        raise CliError(f"--family must be one of {', '.join(FAMILIES)}, got {args.family!r}")
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out} is a file, not a folder")
    robot = load_robot(args.robot)  # before the work: a bad robot file is refused at once
    try:
        with fraction_progress(f"scenes {args.family}", quiet=args.quiet) as progress:
            scenes = generate_scenes(robot, args.family, args.count, rng=args.seed, obstacles=args.obstacles,
                                     clearance=args.clearance, shapes=args.shapes, progress=progress)
    except GenerationError as exc:  # only this: any other RuntimeError is a bug, reported as one
        raise CliError(str(exc), code=EXIT_NOT_GENERATED) from None
    # Written only once every scene exists: a failed set leaves no partial folder behind.
    created = not args.out.exists()
    make_output_folder(args.out, folder=True)
    files = [str(write_scene_toml(scene, args.out / f"{scene.name}.toml")) for scene in scenes]
    print(json.dumps({"family": args.family, "seed": args.seed, "count": len(files),
                      "obstacles": scenes[0].n_obstacles, "clearance_mm": args.clearance,
                      "out": str(args.out), "created_out": created, "files": files}))
    return 0
