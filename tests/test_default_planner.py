"""The default planner on scenes it was not tuned on: generated families, checked by dense brute force."""

from __future__ import annotations

import pytest

from helpers import dense_min_gap
from tdcr_planner import Robot
from tdcr_planner.campaign.generator import generate_scenes
from tdcr_planner.planning.planner import GOAL_TOLERANCE_MM, plan

ROBOT = Robot.default()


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
        dense = dense_min_gap(ROBOT, scene, p.configurations, 40, 120)
        assert m["min_clearance_mm"] <= dense + 1e-9 and dense >= scene.clearance
