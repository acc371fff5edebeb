"""The default planner on scenes it was not tuned on: generated families, checked by dense brute force."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner import kinematics as kin
from tdcr_planner.planning.planner import GOAL_TOLERANCE_MM, plan
from tdcr_planner.scene_gen import generate_scenes

ROBOT = Robot.default()


def _dense_min_gap(robot, scene, q, steps: int = 40, points: int = 120) -> float:
    """Smallest point-to-sphere gap over instants and body points of the actuation-linear motion."""
    w = kin.configuration_to_uv(q)
    t = np.linspace(0.0, 1.0, steps)[:, None, None]
    wt = (w[:-1] + t * (w[1:] - w[:-1])).reshape(-1, 5)
    pts = kin.body_points(robot.geometry, wt, np.linspace(0.0, robot.total_length, points))
    d = np.linalg.norm(pts[:, :, None, :] - scene.centers, axis=-1).min(axis=(0, 1))
    return float(np.min(d - 0.5 * robot.outer_diameter - scene.radii))


@pytest.mark.slow
@pytest.mark.parametrize("family", ["dense", "narrow"])
def test_default_planner_succeeds_on_generated_scenes(family):
    for scene in generate_scenes(ROBOT, family, 2, rng=11):
        p = plan(ROBOT, scene, "code", rng=0)
        m = p.metrics
        assert m["collision_free"], (scene.name, p.info["attempts"])
        assert m["goal_error_mm"] <= GOAL_TOLERANCE_MM
        assert p.info["settings"]["preset"] == "default"
        # The certified bound is below what the motion reaches, and the motion keeps the clearance.
        dense = _dense_min_gap(ROBOT, scene, p.configurations)
        assert m["min_clearance_mm"] <= dense + 1e-9 and dense >= scene.clearance
