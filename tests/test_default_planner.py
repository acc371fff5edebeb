"""The default planner on scenes it was not tuned on: generated families, checked by dense brute force."""

from __future__ import annotations

import numpy as np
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


def test_anytime_rows_hold_the_best_certified_cost_per_generation():
    from tdcr_planner.world.scene import load_scene

    scene = load_scene("case1")
    p = plan(ROBOT, scene, "code", rng=0, preset="paper", maxiter=6, anytime=True)
    rows = p.info["progress"]
    assert len(rows) == sum(a["nit"] for a in p.info["attempts"])  # one row per generation
    assert [r[1] for r in rows] == list(range(1, len(rows) + 1))
    assert all(np.diff([r[0] for r in rows]) > 0) and rows[-1][0] <= p.metrics["time_s"]
    costs = [r[2] for r in rows]
    known = [c for c in costs if c is not None]
    assert costs[len(costs) - len(known):] == known and all(np.diff(known) <= 1e-9)
    if p.ok:  # the last row holds the written plan, certified
        assert known[-1] <= p.metrics["fitness"] + 1e-9
    assert p.info["anytime_certify_s"] >= 0.0
    assert "progress" not in plan(ROBOT, scene, "code", rng=0, preset="paper", maxiter=2).info
