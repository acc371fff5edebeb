"""Start and goal of a planning problem: a scene's endpoints solved for a robot.

A scene holds its start (a tip position or a configuration) and its goal
tip as data; these functions solve them for a robot (least-bending inverse
kinematics, :func:`tdcr_planner.model.ik.inverse`) and check them against the
robot's limits and the scene's obstacles, with errors that name the scene.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError, UnreachableError
from ..model.ik import STATUS, IKResult

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["endpoints", "endpoint_configurations", "resolved_start"]


def endpoints(robot: Robot, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Start configuration (5,) and goal tip (3,) of ``scene``, checked against robot and obstacles.

    The start configuration is ``scene.start_configuration`` or the
    least-bending IK of ``scene.start``. Raises UnreachableError for an
    unreachable or obstructed start or goal, ConfigError when either is missing.
    """
    q0, _ = endpoint_configurations(robot, scene)
    assert scene.goal is not None  # endpoint_configurations raised ConfigError otherwise
    return q0, scene.goal


def resolved_start(robot: Robot, scene: Scene) -> np.ndarray | None:
    """The start configuration (5,), resolved as :func:`endpoints` does; None without a start.

    Only the robot's limits and reach are checked (no goal needed, obstacles
    not consulted): what a robot placed at the start needs.
    """
    if scene.start_configuration is None and scene.start is None:
        return None
    start = scene.start  # not None when start_configuration is (checked above)
    ik = None if scene.start_configuration is not None or start is None else robot.inverse(start[None])
    return _checked_start(robot, scene, ik)


def _checked_start(robot: Robot, scene: Scene, res: IKResult | None) -> np.ndarray:
    """``start_configuration`` within the limits, or the IK of ``start`` from row 0 of ``res``."""
    if scene.start_configuration is not None:
        q0 = scene.start_configuration
        if not robot.within_limits(q0):
            raise UnreachableError(f"{scene.source}: start_configuration {q0.tolist()} is outside the "
                                   "robot's joint limits")
        return q0
    assert res is not None and scene.start is not None  # a tip start was solved by the caller
    if not res.success[0]:
        raise UnreachableError(f"{scene.source}: start {scene.start.tolist()} is not reachable by the "
                               f"robot ({STATUS[int(res.status[0])]}; residual "
                               f"{float(res.residual_mm[0]):.2f} mm)")
    return res.q[0]


def endpoint_configurations(robot: Robot, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Start configuration (5,) and the least-bending IK configuration of the goal (5,).

    Same checks and errors as :func:`endpoints` (which it serves).
    """
    if scene.goal is None:
        raise ConfigError(f"{scene.source}: no goal given (scene key 'goal' or --goal)")
    if scene.start_configuration is None and scene.start is None:
        raise ConfigError(f"{scene.source}: no start given (scene key 'start' or 'start_configuration',"
                          " or --start)")
    goal = scene.goal
    # Start and goal in one batch: the least-bending IK costs the same for two targets as for one.
    targets = [goal] if scene.start is None or scene.start_configuration is not None else [scene.start, goal]
    res = robot.inverse(np.stack(targets))
    q0 = _checked_start(robot, scene, res)
    if not res.success[-1]:
        raise UnreachableError(f"{scene.source}: goal {goal.tolist()} is not reachable by the robot "
                               f"({STATUS[int(res.status[-1])]}; residual "
                               f"{float(res.residual_mm[-1]):.2f} mm)")
    goal_q = res.q[-1]
    if scene.n_obstacles:
        c0 = scene.clearance_of(robot, q0)
        if c0.minimum < 0:
            k = int(c0.nearest_obstacle)
            raise UnreachableError(f"{scene.source}: the start configuration intersects obstacle {k} "
                                   f"(gap {float(c0.minimum):.2f} mm)")
        tip_gap = scene.geometry.point_gaps(goal) - 0.5 * robot.outer_diameter
        if np.any(tip_gap < 0):
            k = int(np.argmin(tip_gap))
            raise UnreachableError(f"{scene.source}: the goal {goal.tolist()} lies inside obstacle "
                                   f"{k} (the tip's surface would be {-tip_gap[k]:.2f} mm inside it)")
    return q0, goal_q
