"""Helpers shared by the tests (import as ``from helpers import ...``)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.model import kinematics as kin


def random_configurations(robot: Robot, n: int, rng) -> np.ndarray:
    """n configurations uniformly within the joint limits, (n, 5)."""
    rng = np.random.default_rng(rng)
    return np.column_stack([
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(robot.z_min, robot.z_max, n),
    ])


def dense_min_gap(robot: Robot, scene, q, steps: int = 240, points: int = 240) -> float:
    """Smallest gap (mm) over a grid of instants and body points of the motion through q (M, 5).

    An upper bound of the true minimum (while the body is outside the obstacles), written without the
    certificate's pieces: the motion is linear in bending vectors (actuation) between rows, the body
    the set of balls around backbone points, each gap a point's signed distance to the shape.
    """
    w = kin.configuration_to_uv(q)
    t = np.linspace(0.0, 1.0, steps)[:, None, None]
    wt = (w[:-1] + t * (w[1:] - w[:-1])).reshape(-1, 5)
    pts = kin.body_points(robot.geometry, wt, np.linspace(0.0, robot.total_length, points))
    return float(np.min(scene.geometry.point_gaps(pts)) - 0.5 * robot.outer_diameter)


#: The smallest `plan` budget that still plans: for tests of the command, not of the planner.
QUICK_PLAN = ["--iterations", "3", "--popsize", "4", "--seed", "0"]

#: Robots unlike the default: short and thin, long with a bend limit past 90 degrees and a negative
#: z_T range, a tight bend limit.
UNUSUAL_ROBOTS = {
    "short": dict(base_length=50.0, segment1_length=40.0, link_length=5.0, segment2_length=40.0,
                  tip_length=2.0, outer_diameter=6.0, tendon_radius=2.5, bend_max=1.2, z_min=0.0,
                  z_max=20.0, tendon_rate_max=5.0, translation_rate_max=5.0),
    "long": dict(base_length=300.0, segment1_length=200.0, link_length=20.0, segment2_length=200.0,
                 tip_length=15.0, outer_diameter=20.0, tendon_radius=8.0, bend_max=2.5, z_min=-50.0,
                 z_max=100.0, tendon_rate_max=50.0, translation_rate_max=50.0),
    "tight": dict(base_length=140.0, segment1_length=75.0, link_length=10.0, segment2_length=75.0,
                  tip_length=5.0, outer_diameter=12.0, tendon_radius=5.0, bend_max=0.3, z_min=10.0,
                  z_max=30.0, tendon_rate_max=20.0, translation_rate_max=20.0),
}


def robot_toml(values: dict, extra: str = "") -> str:
    geo = ("base_length", "segment1_length", "link_length", "segment2_length", "tip_length",
           "outer_diameter", "tendon_radius")
    lines = ['format = "tdcr-robot"', "version = 1", "[geometry]"]
    lines += [f"{k} = {values[k]!r}" for k in geo]
    lines.append("[limits]")
    lines += [f"{k} = {v!r}" for k, v in values.items() if k not in geo]
    return "\n".join(lines) + "\n" + extra


def scene_toml(clearance=2.0, start=None, goal=None, start_configuration=None, obstacles=()) -> str:
    lines = ['format = "tdcr-scene"', "version = 1", f"clearance = {clearance!r}"]
    for key, v in (("start", start), ("goal", goal), ("start_configuration", start_configuration)):
        if v is not None:
            lines.append(f"{key} = {[float(x) for x in v]}")
    for c, r in obstacles:
        lines += ["[[obstacle]]", 'type = "sphere"', f"center = {[float(x) for x in c]}", f"radius = {r!r}"]
    return "\n".join(lines) + "\n"


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def error_line(message: str) -> str:
    """The stderr line of a refusal: a sub-command's bad argument as argparse's ``PROG: error: ...``
    (``message`` given whole), anything else after ``tdcr-planner: error: ``."""
    return message if message.startswith("tdcr-planner") else f"tdcr-planner: error: {message}"


def one_line_error(err: str, *names: str) -> None:
    """A user error: one line on stderr, naming each of ``names``, no traceback."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])


def assert_each_planner_exits_quietly(module: str, registry: str, solve: str, options: str,
                                      count: int) -> None:
    """Run ``solve(robot, case1, name, rng=1, options)`` for each of the ``count`` names of
    ``module.registry`` in a fresh interpreter: it must exit cleanly with nothing on stderr
    (nanobind reports OMPL objects that outlive a search there, when the interpreter exits)."""
    code = ("from tdcr_planner import Robot\nfrom tdcr_planner.world.scene import load_scene\n"
            f"from {module} import {registry}, {solve}\n"
            f"for name in {registry}:\n"
            f"    p = {solve}(Robot.default(), load_scene('case1'), name, rng=1, {options})\n"
            "    print(name, p.ok)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.splitlines()) == count
    assert out.stderr == ""
