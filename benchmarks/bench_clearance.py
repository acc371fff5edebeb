"""Batched whole-body clearance of 10,000 configurations: ours against direct per-capsule coal calls.

Three scenes: (a) the 5 spheres of case3, (b) 5 mixed primitives (2 boxes, 2 cylinders, a capsule)
at the same places, (c) the 5,120-triangle phantom mesh of ``examples/scenes/phantom.toml``. The
body is the capsule chain of :meth:`Scene.clearance_of` (12 points per segment, radius 6 mm).

- ``ours_fast``: what the planner's search uses (``ObstacleSet.gaps(exact=False)``: the closed form
  for spheres, the signed-distance grid for the other shapes), all 10,000 configurations in one call;
- ``ours_exact``: the exact path (``ObstacleSet.gaps()``: closed form for spheres, coal on the
  chords that can hold the minimum);
- ``coal_direct``: one ``coal.distance`` call per capsule and obstacle (radius-6 capsules), the
  straightforward use of the library, on the first ``DIRECT`` configurations (it is slow).

Per scene: configurations per second of each, the largest difference between ours (exact) and
coal direct where both are apart (coal direct has no inside for a mesh), and the largest error of
the fast path against coal direct with the range the grid's stated bound gives (the fast path
reads the grid's value minus its bound e at samples at most 2 h apart: between -2 e - h and h of
the exact gap). Prints one JSON line.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import coal
import numpy as np

from tdcr_planner.model.robot import Robot
from tdcr_planner.world.obstacles import Box, Capsule, Cylinder
from tdcr_planner.world.scene import Scene, load_scene

N = 10_000
DIRECT = 300
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "scenes"


def _scenes() -> dict[str, Scene]:
    spheres = load_scene("case3")
    c = spheres.centers
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, 0.7071067811865476, -0.7071067811865476],
                     [0.0, 0.7071067811865476, 0.7071067811865476]])
    mixed = [Box(c[0], tilt, size=[16.0, 16.0, 16.0]), Cylinder(c[1], radius=7.0, length=16.0),
             Cylinder(c[2], tilt, radius=6.0, length=20.0), Box(c[3], size=[12.0, 10.0, 14.0]),
             Capsule(c[4], tilt, radius=5.0, length=10.0)]
    phantom = load_scene(EXAMPLES / "phantom.toml")
    return {"spheres": spheres, "mixed": Scene(obstacles=mixed, clearance=2.0),
            "mesh": Scene(obstacles=phantom.obstacles[:1], clearance=2.0)}


def _configurations(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    return np.column_stack([rng.uniform(0, robot.bend_max, N), rng.uniform(-np.pi, np.pi, N),
                            rng.uniform(0, robot.bend_max, N), rng.uniform(-np.pi, np.pi, N),
                            rng.uniform(robot.z_min, robot.z_max, N)])


def _coal_direct(scene: Scene, pts: np.ndarray, radius: float) -> np.ndarray:
    """(n, K) gaps by one coal call per capsule and obstacle."""
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    out = np.empty((len(pts), scene.n_obstacles))
    for i, chain in enumerate(pts):
        for k, ob in enumerate(scene.obstacles):
            best = np.inf
            for a, b in zip(chain[:-1], chain[1:], strict=True):
                ab = b - a
                length = float(np.linalg.norm(ab))
                z = ab / length
                x = np.cross([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0], z)
                x /= np.linalg.norm(x)
                tf = coal.Transform3s(np.column_stack([x, np.cross(z, x), z]), 0.5 * (a + b))
                d = coal.distance(ob.geometry, ob.transform, coal.Capsule(radius, length), tf, req,
                                  coal.DistanceResult())
                best = min(best, d)
            out[i, k] = best
    return out


def main() -> None:
    robot = Robot.default()
    q = _configurations(robot, np.random.default_rng(0))
    s = robot.backbone_arc_lengths(12)
    pts = robot.body_points(q, s)
    r = 0.5 * robot.outer_diameter
    result: dict[str, object] = {"benchmark": "clearance", "configurations": N,
                                 "direct_configurations": DIRECT, "chords_per_body": int(pts.shape[1] - 1),
                                 "load_1min": os.getloadavg()[0]}
    for name, scene in _scenes().items():
        geometry = scene.geometry
        t = time.perf_counter()
        built = geometry.grid is not None  # built once per scene, outside the timed queries
        build_s = time.perf_counter() - t
        t = time.perf_counter()
        fast = geometry.gaps(pts, r, exact=False)
        fast_s = time.perf_counter() - t
        t = time.perf_counter()
        exact = geometry.gaps(pts, r)
        exact_s = time.perf_counter() - t
        t = time.perf_counter()
        direct = _coal_direct(scene, pts[:DIRECT], r)
        direct_s = time.perf_counter() - t
        apart = (direct > 0) & (exact[:DIRECT] > 0)
        entry = {
            "ours_fast_per_s": N / fast_s, "ours_exact_per_s": N / exact_s,
            "coal_direct_per_s": DIRECT / direct_s,
            "speedup_fast": (N / fast_s) / (DIRECT / direct_s),
            "speedup_exact": (N / exact_s) / (DIRECT / direct_s),
            "max_diff_exact_vs_coal_mm": float(np.max(np.abs(exact[:DIRECT] - direct)[apart])),
            "min_gap_mm": float(exact.min()),
        }
        if built:
            near = direct < geometry.grid.band - geometry.grid.error_bound_mm - r
            entry.update({
                "grid_build_s": build_s, "grid_nodes": int(np.prod(geometry.grid.shape)),
                "grid_resolution_mm": geometry.grid.h,
                # fast = grid value - bound at samples <= 2 h apart: within [-2 bound - h, h - 0] of exact
                "fast_minus_exact_mm": [float(np.min((fast[:DIRECT] - direct)[near & apart])),
                                        float(np.max((fast[:DIRECT] - direct)[near & apart]))],
                "fast_stated_range_mm": [-2 * geometry.grid.error_bound_mm - geometry.grid.h,
                                         geometry.grid.h],
            })
        result[name] = entry
    print(json.dumps(result))


if __name__ == "__main__":
    main()
