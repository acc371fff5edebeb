"""Endpoints: a scene's start and goal solved for a robot, checked against its limits and obstacles."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from helpers import UNUSUAL_ROBOTS
from tdcr_planner import Robot
from tdcr_planner.errors import ConfigError, UnreachableError
from tdcr_planner.model.robot import PAPER_GOAL, PAPER_START
from tdcr_planner.planning.endpoints import endpoint_configurations, endpoints, resolved_start
from tdcr_planner.world.scene import Scene, load_scene


def raises(exc, text: str):
    return pytest.raises(exc, match=re.escape(text))


def test_unreachable_and_obstructed_endpoints_are_refused(robot):
    s = load_scene("case1")
    with pytest.raises(UnreachableError, match=r"case1: start \[400\.0, 0\.0, 200\.0\] is not reachable"):
        endpoints(robot, s.with_endpoints(start=[400.0, 0.0, 200.0]))
    # Skip the start IK in the goal checks below.
    s = replace(s, start=None, start_configuration=robot.inverse(PAPER_START).q)
    with raises(UnreachableError, "case1: goal [0.0, 0.0, 500.0] is not reachable by the robot"):
        endpoints(robot, s.with_endpoints(goal=[0.0, 0.0, 500.0]))
    inside = s.centers[0] + [0.0, 0.0, 3.0]
    with raises(UnreachableError, "lies inside obstacle 0 (the tip's surface would be 15.00 mm inside it)"):
        endpoints(robot, s.with_endpoints(goal=inside))
    with raises(UnreachableError, "start_configuration [0.0, 0.0, 0.0, 0.0, 99.0] is outside the robot's"):
        endpoints(robot, Scene(start_configuration=[0, 0, 0, 0, 99.0], goal=s.goal, source="s"))
    # A start configuration whose body passes through the obstacle.
    q_hit = robot.inverse(s.centers[0]).q
    blocked = Scene(centers=s.centers, radii=s.radii, clearance=2.0, start_configuration=q_hit, goal=s.goal,
                    source="blocked")
    with pytest.raises(UnreachableError, match=r"blocked: the start configuration intersects obstacle 0"):
        endpoints(robot, blocked)
    with pytest.raises(ConfigError, match="no goal given"):
        endpoints(robot, Scene(source="empty", start=PAPER_START))
    with pytest.raises(ConfigError, match="no start given"):
        endpoints(robot, Scene(source="empty", goal=PAPER_GOAL))


def test_endpoint_configurations_reach_start_and_goal(robot):
    s = load_scene("case2")
    q0, qg = endpoint_configurations(robot, s)
    assert np.linalg.norm(robot.tip_position(q0) - s.start) < 1e-6
    assert np.linalg.norm(robot.tip_position(qg) - s.goal) < 1e-6
    np.testing.assert_array_equal(endpoints(robot, s)[0], q0)


def test_resolved_start_is_the_endpoints_start_and_needs_no_goal(robot):
    s = load_scene("case2")
    np.testing.assert_allclose(resolved_start(robot, s), endpoints(robot, s)[0], atol=1e-9)
    q = np.array([0.4, 1.0, 0.3, -2.0, 12.0])
    np.testing.assert_array_equal(resolved_start(robot, Scene(start_configuration=q, source="s")), q)
    assert resolved_start(robot, Scene(source="s", goal=PAPER_GOAL)) is None
    with raises(UnreachableError, "s: start [400.0, 0.0, 200.0] is not reachable by the robot"):
        resolved_start(robot, Scene(start=[400.0, 0.0, 200.0], source="s"))
    with raises(UnreachableError, "s: start_configuration [0.0, 0.0, 0.0, 0.0, 99.0] is outside the robot's"):
        resolved_start(robot, Scene(start_configuration=[0, 0, 0, 0, 99.0], source="s"))


def test_scene_start_at_the_workspace_boundary_is_accepted():
    robot = Robot(**UNUSUAL_ROBOTS["tight"])
    start = robot.tip_position(np.array([0.2997, 0.0, 0.2997, 0.0, robot.z_max]))
    goal = robot.tip_position(np.array([0.2997, 2.5, 0.297, -1.0, robot.z_min]))
    q0, q_goal = endpoint_configurations(robot, Scene(start=start, goal=goal))
    assert np.linalg.norm(robot.tip_position(q0) - start) < 1e-6
    assert np.linalg.norm(robot.tip_position(q_goal) - goal) < 1e-6
