"""Hand-made plans for the control tests: straight bending-vector interpolation through one via configuration.

The via configurations were picked so that the plan is collision-free in the
constant-curvature model with a small margin, and the friction robot run
open loop intrudes (see tests/test_loop.py).
"""

from __future__ import annotations

import numpy as np

from tdcr_planner.model import kinematics as kin
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.planning.plan import Plan
from tdcr_planner.world.scene import Scene, load_scene

#: Via configuration of a tight case-1 plan (collision-free with 2.9 mm clearance for the model).
CASE1_TIGHT_VIA = (0.9465, -1.8651, 1.4431, -1.3249, 18.3612)


def via_plan(robot, scene: Scene | str, via, q_start=None, q_goal=None, n: int = 40) -> Plan:
    """Plan start -> via -> goal, linear in bending vectors, 2 n - 1 dense configurations."""
    scene = load_scene(scene) if isinstance(scene, str) else scene
    if q_start is None or q_goal is None:
        q0, goal = endpoints(robot, scene)
        q_start = q0 if q_start is None else q_start
        q_goal = robot.inverse(goal).q if q_goal is None else q_goal
    w0, wv, w1 = (kin.configuration_to_uv(np.asarray(q, float)) for q in (q_start, via, q_goal))
    t = np.linspace(0.0, 1.0, n)[:, None]
    q = kin.uv_to_configuration(np.concatenate([w0 + (wv - w0) * t, wv + (w1 - wv) * t[1:]]))
    return Plan.build("test-via", None, robot, scene, q[[0, n - 1, -1]], q, fitness=0.0, time_s=0.0,
                      evaluations=0)
