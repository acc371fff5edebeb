"""``tdcr-planner plan``: plan a collision-free motion for a scene and write the plan file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ...io.files import check_output_path, to_jsonable
from ...io.ranges import MUTATION, flag
from ...planning.trajectory import DEFAULT_SAMPLES
from .. import CliError, add_robot_option, load_robot, make_output_folder, parse_vector
from ..progress import add_quiet_option, fraction_progress

#: Exit code when the plan was written but is not collision-free.
EXIT_NOT_COLLISION_FREE = 3


def register(sub: argparse._SubParsersAction) -> None:
    from ...planning.planner import METHODS

    p = sub.add_parser("plan", help="plan a collision-free motion (CoDE, DE, ...) and write plan.json")
    p.add_argument("--scene", required=True, metavar="FILE|case1|case2|case3",
                   help="scene TOML file or built-in scene name")
    p.add_argument("--start", metavar="x,y,z", help="tip start, mm (overrides the scene's)")
    p.add_argument("--goal", metavar="x,y,z", help="tip goal, mm (overrides the scene's)")
    p.add_argument("--method", default="code", help=f"one of: {', '.join(sorted(METHODS))} (default: code)")
    p.add_argument("--seed", type=flag("--seed"), default=None,
                   help="random seed (default: drawn from the OS and stored in the plan)")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="settings of code/de (default: default): default (robust: warm starts, graded "
                   "penalty, restarts "
                   "within the time budget) or paper (Table 1 exactly, one search); the flags below "
                   "override single settings")
    p.add_argument("--iterations", type=flag("--iterations"), default=None, metavar="G",
                   help="generations of code/de per search (default: Table 1, 150)")
    p.add_argument("--popsize", type=flag("--popsize"), default=None, metavar="N",
                   help="population of code (per sub-population, default 20) or de (default 40)")
    p.add_argument("--strategy", choices=("rand1bin", "best1bin"), default=None,
                   help="DE mutation of code/de: the paper's rand1bin (default), or best1bin "
                   "(with F dithered in [0.5, 1] unless --mutation is given)")
    p.add_argument("--mutation", default=None, metavar="F|LO,HI",
                   help="F of code/de, or a range it is drawn from every generation "
                   "(default preset 0.5; paper preset: Table 1, 1)")
    p.add_argument("--recombination", type=flag("--recombination"), default=None, metavar="CR",
                   help="crossover probability of code/de (default: Table 1, 0.8)")
    p.add_argument("--key-frames", type=flag("--key-frames"), default=None, metavar="N",
                   help="key frames of code/de, start and goal included, for every search (default "
                   "preset: 4, restarts 6, 5, 8; paper preset: 6)")
    p.add_argument("--time-budget", type=flag("--time-budget"), default=None, metavar="S",
                   help="wall time of the search, s (code/de default preset: 5, restarts stop when it "
                   "runs out; paper preset: none; the OMPL methods, rrtstar, bitstar, ...: 10)")
    p.add_argument("--out", type=Path, required=True, help="plan file to write (JSON)")
    p.add_argument("--plot", type=Path, default=None,
                   help="also write the plan figure: PNG, or vector output by its suffix (plan.pdf, .svg)")
    add_robot_option(p)
    add_quiet_option(p)
    p.set_defaults(func=run)


#: Options of the evolutionary methods: flag attribute -> plan() keyword (ranges: tdcr_planner.io.ranges).
_EVOLUTION_FLAGS = {"preset": "preset", "iterations": "maxiter", "popsize": "popsize",
                    "key_frames": "key_frames", "strategy": "strategy", "mutation": "mutation",
                    "recombination": "recombination"}


def _mutation(text: str):
    """--mutation: ``F`` or ``LO,HI``, every value in its range and LO <= HI."""
    allowed = MUTATION
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(parts) not in (1, 2) or len(values) != len(parts) \
            or any(allowed.outside(v) for v in values) or values != sorted(values):
        raise CliError(f"--mutation must be F or LO,HI with LO <= HI, each in {allowed}, got {text!r}")
    return values[0] if len(values) == 1 else tuple(values)


def _evolution_options(args) -> dict:
    """plan() keywords of the code/de flags given; CliError for a bad value or another method."""
    from ...planning.planner import PRESETS

    options = {}
    for name, key in _EVOLUTION_FLAGS.items():
        value = getattr(args, name)
        if value is None:
            continue
        flag = "--" + name.replace("_", "-")
        if args.method not in ("code", "de"):
            raise CliError(f"{flag} applies to code and de only, not {args.method}")
        if name == "preset" and value not in PRESETS:
            raise CliError(f"unknown --preset {value!r} (valid: {', '.join(PRESETS)})")
        if name == "key_frames" and value > DEFAULT_SAMPLES:
            raise CliError(f"--key-frames must be <= {DEFAULT_SAMPLES} (the dense samples), got {value}")
        options[key] = _mutation(value) if name == "mutation" else value
    if options.get("strategy") == "best1bin" and "mutation" not in options:
        options["mutation"] = (0.5, 1.0)  # scipy's dithering, with which best1bin is usually run
    return options


def run(args: argparse.Namespace) -> int:
    from ...planning.planner import METHODS, plan
    from ...world.scene import load_scene

    if args.method not in METHODS:
        raise CliError(f"unknown method {args.method!r} (valid: {', '.join(sorted(METHODS))})")
    options = _evolution_options(args)
    if args.time_budget is not None:  # every registered method takes one
        options["time_budget_s"] = args.time_budget
    check_output_path(make_output_folder(args.out))  # before planning: a bad output must not cost the plan
    if args.plot is not None:
        from ...viz.figures import check_figure_path

        check_figure_path(make_output_folder(args.plot))
    robot = load_robot(args.robot)
    scene = load_scene(args.scene)
    start = None if args.start is None else parse_vector(args.start, 3, "--start")
    goal = None if args.goal is None else parse_vector(args.goal, 3, "--goal")
    scene = scene.with_endpoints(start, goal)
    moving = int(scene.moving.sum())
    if moving:  # plan() plans for the t = 0 snapshot; the plan file keeps the motion for runs
        print(f"tdcr-planner: {moving} of the scene's {scene.n_obstacles} obstacles move: planning for "
              "where they are at t = 0 (the plan keeps their motion)", file=sys.stderr)
    if args.seed is not None:
        seed = args.seed
    else:
        entropy = np.random.SeedSequence().entropy
        assert isinstance(entropy, int)  # drawn from the OS: an int when none is given
        seed = entropy % 2**32
    with fraction_progress(f"plan {args.method}", quiet=args.quiet) as progress:
        result = plan(robot, scene, args.method, rng=seed, progress=progress, **options)
    result.save(args.out)
    written = [str(args.out)]
    if args.plot is not None:
        from ...viz.plan_plots import plot_plan

        plot_plan(result, args.plot)
        written.append(str(args.plot))
    m = result.metrics
    print(json.dumps(to_jsonable({"wrote": written, "method": result.method, "seed": seed,
                                  "scene": scene.name, **m})))
    if result.ok:
        return 0
    if m.collision_free or (result.verdict is not None and not result.verdict.valid):
        # The OMPL methods' own verdict comes first: it names every failure (goal not reached, IK
        # continuation missed, certified clearance), where the clearance alone would hide a missed goal.
        print(f"tdcr-planner: the {result.method} plan is not valid ({result.failure_reason}); "
              "the plan was written anyway", file=sys.stderr)
    else:
        print(f"tdcr-planner: no collision-free plan found (certified min clearance "
              f"{m.min_clearance_mm:.3f} mm over the whole motion, required {scene.clearance:g} mm); "
              "the plan was written anyway", file=sys.stderr)
    return EXIT_NOT_COLLISION_FREE
