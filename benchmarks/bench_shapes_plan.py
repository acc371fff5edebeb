"""A default ``plan`` on the mesh example against the same scene made of spheres, and on every example.

``phantom`` (a 5,120-triangle mesh, a cylinder and a capsule) is compared with ``phantom as
spheres``: each shape replaced by a sphere at its position (the mesh by the radius-12 sphere it
ripples around, the cylinder and the capsule by spheres of their radius): the same difficulty,
the sphere fast path. Goal: the mesh plan's wall time (including building the signed-distance
grid, once per scene) at most 2.5x the spheres', certified collision-free by exact coal
distances. Also the shelf and elbow-pipe examples. Seeds 0-2; prints one JSON line.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

from tdcr_planner.model.robot import Robot
from tdcr_planner.planning.planner import plan
from tdcr_planner.world.obstacles import Sphere
from tdcr_planner.world.scene import Scene, load_scene

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
SEEDS = (0, 1, 2)


def _as_spheres(scene: Scene) -> Scene:
    radii = [12.0] + [float(ob.radius) for ob in scene.obstacles[1:]]
    spheres = [Sphere(ob.position, radius=r) for ob, r in zip(scene.obstacles, radii, strict=True)]
    return Scene(obstacles=spheres, clearance=scene.clearance, start=scene.start, goal=scene.goal,
                 name="phantom as spheres")


def _run(robot: Robot, make) -> dict[str, object]:
    times, certified, clearance = [], 0, []
    for seed in SEEDS:
        scene = make()  # a fresh scene each run: the grid is built inside the timed plan
        t = time.perf_counter()
        p = plan(robot, scene, "code", rng=seed)
        times.append(time.perf_counter() - t)
        certified += bool(p.certificate.collision_free)
        clearance.append(p.certificate.min_clearance_mm)
    return {"wall_s_median": statistics.median(times), "wall_s": times,
            "certified": f"{certified}/{len(SEEDS)}", "min_certified_clearance_mm": min(clearance)}


def main() -> None:
    robot = Robot.default()
    load = os.getloadavg()[0]
    out: dict[str, object] = {"benchmark": "shapes_plan", "seeds": list(SEEDS)}
    out["phantom"] = _run(robot, lambda: load_scene(EXAMPLES / "phantom.toml"))
    out["phantom_as_spheres"] = _run(robot, lambda: _as_spheres(load_scene(EXAMPLES / "phantom.toml")))
    mesh, spheres = out["phantom"], out["phantom_as_spheres"]
    out["ratio_mesh_to_spheres"] = mesh["wall_s_median"] / spheres["wall_s_median"]
    for name in ("shelf", "elbow_pipe"):
        out[name] = _run(robot, lambda name=name: load_scene(EXAMPLES / f"{name}.toml"))
    out["load_1min"] = [load, os.getloadavg()[0]]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
