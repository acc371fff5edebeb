"""W-Space RRT*: cost of an edge check, and search throughput on the built-in cases, in one run.

Prints one JSON line:
* ``edge_ms_jacobian`` vs ``edge_ms_ik_nearest``: following a 10 mm tip segment in 2 mm
  steps by the Jacobian continuation the RRT* edge check uses, against calling the
  project's general IK (``robot.inverse(rule="nearest")``) at every step; both end tip
  errors. The continuation must be the cheaper one (it is why the edge check has its own).
* per case, a 5 s search (seed 0): iterations, tree nodes, motion checks per second, the
  time of the first exact solution and the path length.
"""

from __future__ import annotations

import json
import time

import numpy as np

from tdcr_planner import Robot
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.planning.rrtstar import solve_rrtstar, track_tip_path
from tdcr_planner.world.scene import load_scene


def edge_costs(robot: Robot, q0: np.ndarray, n_edges: int = 20, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    p0 = robot.tip_position(q0)
    ends = p0 + 10.0 * (d := rng.normal(size=(n_edges, 3))) / np.linalg.norm(d, axis=1, keepdims=True)
    t = time.perf_counter()
    err_jac = [float(track_tip_path(robot, q0, [p0, e], step_mm=2.0, tol_mm=0.1).residual_mm[-1])
               for e in ends]
    jac_ms = (time.perf_counter() - t) / n_edges * 1e3
    t = time.perf_counter()
    err_ik = []
    for e in ends[:5]:  # slow: a few edges are enough for its mean
        q = q0
        for s in np.linspace(0.2, 1.0, 5):
            res = robot.inverse(p0 + s * (e - p0), q0=q, rule="nearest")
            q = res.q
        err_ik.append(float(res.residual_mm))
    ik_ms = (time.perf_counter() - t) / 5 * 1e3
    return {"edge_ms_jacobian": jac_ms, "edge_ms_ik_nearest": ik_ms, "speedup": ik_ms / jac_ms,
            "worst_end_error_mm_jacobian": max(err_jac), "worst_end_error_mm_ik_nearest": max(err_ik)}


def main(budget_s: float = 5.0) -> dict:
    robot = Robot.default()
    scene = load_scene("case1")
    q0, _ = endpoints(robot, scene)
    out: dict = {"benchmark": "rrtstar", **edge_costs(robot, q0)}
    for case in ("case1", "case2", "case3"):
        r = solve_rrtstar(robot, load_scene(case), rng=0, time_budget_s=budget_s)
        out[case] = {"iterations": r.nit, "nodes": r.nodes, "exact": r.exact,
                     "motion_checks_per_s": r.counters.get("motion_checks", 0) / r.time_s,
                     "first_exact_s": r.timings["first_exact_s"], "length_mm": r.fun}
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
