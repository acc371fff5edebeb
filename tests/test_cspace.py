"""Configuration-space OMPL baselines: certified straight bending-vector edges, an IK goal region."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import assert_each_planner_exits_quietly
from tdcr_planner import Robot
from tdcr_planner.errors import InputError
from tdcr_planner.model import kinematics as kin
from tdcr_planner.planning.certify import certify
from tdcr_planner.planning.cspace import (
    CSPACE_PLANNERS,
    _CSpaceChecks,
    goal_configurations,
    solve_cspace,
)
from tdcr_planner.planning.endpoints import endpoint_configurations
from tdcr_planner.planning.plan import GOAL_TOLERANCE_MM
from tdcr_planner.planning.planner import METHODS, plan
from tdcr_planner.world.scene import load_scene

ROBOT = Robot.default()


def test_the_methods_are_registered():
    for name in CSPACE_PLANNERS:
        assert name in METHODS and METHODS[name].__module__ == "tdcr_planner.planning.cspace"


def test_goal_region_samples_reach_the_goal_tip_and_keep_the_clearance():
    scene = load_scene("case3")
    _, q_goal = endpoint_configurations(ROBOT, scene)
    goals = goal_configurations(ROBOT, scene, q_goal)
    assert len(goals) >= 5
    err = np.linalg.norm(ROBOT.tip_position(goals) - scene.goal, axis=-1)
    assert np.all(err <= GOAL_TOLERANCE_MM) and np.all(err <= 1e-3)
    assert np.all(scene.collision_free(ROBOT, goals)) and np.all(ROBOT.within_limits(goals))


def _straight_in_bending_vectors(p) -> None:
    """Every dense configuration lies on a straight bending-vector segment between consecutive key frames."""
    w = kin.configuration_to_uv(np.asarray(p.configurations))
    keys = kin.configuration_to_uv(np.asarray(p.key_frames))
    a, d = keys[:-1], np.diff(keys, axis=0)  # (K-1, 5)
    t = np.clip(np.einsum("mki,ki->mk", w[:, None] - a, d) / np.einsum("ki,ki->k", d, d), 0.0, 1.0)
    off = np.linalg.norm(a + t[..., None] * d - w[:, None], axis=-1).min(axis=1)
    assert np.all(off <= 1e-7)


@pytest.mark.parametrize("name", ["cspace-rrtconnect", "cspace-bitstar"])
def test_a_cspace_plan_on_case3_certifies_and_reaches_the_goal(name):
    scene = load_scene("case3")
    p = plan(ROBOT, scene, name, rng=1, time_budget_s=6.0, simplify_s=0.5)
    assert p.ok, p.failure_reason
    assert p.info["exact"] and p.metrics["goal_error_mm"] <= 1e-3
    # Recertified from scratch: the plan's own clearance is a true lower bound above the scene's.
    cert = certify(ROBOT, scene, p.configurations)
    assert cert.collision_free and cert.min_clearance_mm >= scene.clearance
    assert np.allclose(p.configurations[[0, -1]], p.key_frames[[0, -1]])
    _straight_in_bending_vectors(p)
    assert p.info["counters"]["edge_certified"] > 0


def test_edges_are_refused_by_the_certificate_not_only_by_samples():
    scene = load_scene("case3")
    q0, q_goal = endpoint_configurations(ROBOT, scene)
    goals = goal_configurations(ROBOT, scene, q_goal)
    opts = {"margin_mm": 0.1, "certify_tolerance_mm": 0.1, "motion_samples": 1, "points_per_segment": 12}
    checks = _CSpaceChecks(ROBOT, scene, q0, goals, opts)
    x0 = np.array(checks.start_key)
    rng = np.random.default_rng(0)
    verdicts = []
    for _ in range(60):
        x1 = x0 + rng.normal(scale=0.3, size=5) * np.array([1, 1, 1, 1, 0.2])
        if not checks.state_valid(x1):
            continue
        ok = checks.check_motion(x0, x1)
        cert = certify(ROBOT, scene, [checks.configuration(tuple(x0)), checks.configuration(tuple(x1))])
        verdicts.append(ok)
        if ok:  # what the validator kept, the plan's certificate keeps too
            assert cert.collision_free and cert.min_clearance_mm >= scene.clearance
    assert any(verdicts) and checks.counters["motion_checks"] == len(verdicts)


def test_bad_options_are_named():
    scene = load_scene("case3")
    with pytest.raises(InputError, match="unknown option 'goal_bias' of cspace-bitstar"):
        solve_cspace(ROBOT, scene, "cspace-bitstar", goal_bias=0.1)
    with pytest.raises(InputError, match="margin_mm must exceed"):
        solve_cspace(ROBOT, scene, "cspace-rrtconnect", margin_mm=0.01)
    with pytest.raises(InputError, match="simplify_s"):
        solve_cspace(ROBOT, scene, "cspace-rrtconnect", time_budget_s=1.0, simplify_s=2.0)
    with pytest.raises(InputError, match="max_iterations does not apply"):
        solve_cspace(ROBOT, scene, "cspace-rrtconnect", max_iterations=3)


def test_same_seed_same_path_for_an_iteration_capped_search():
    scene = load_scene("case3")
    a, b = (solve_cspace(ROBOT, scene, "cspace-rrtstar", rng=3, time_budget_s=60.0, max_iterations=30,
                         simplify_s=0.0) for _ in range(2))
    assert np.array_equal(a.x, b.x) and a.nit == b.nit == 30


def test_the_plan_command_writes_a_cspace_plan_that_loads(tmp_path):
    from tdcr_planner.cli import main
    from tdcr_planner.planning.plan import Plan

    out = tmp_path / "cs.json"
    assert main(["plan", "--scene", "case1", "--method", "cspace-rrtconnect", "--seed", "1",
                 "--time-budget", "4", "--out", str(out)]) == 0
    p = Plan.load(out)
    assert p.method == "cspace-rrtconnect" and p.ok and p.certify().collision_free
    assert p.info["progress"] and p.info["progress"][-1][2] is not None


@pytest.mark.slow
def test_no_leak_warnings_at_interpreter_exit():
    # The goal region and the simplifier are OMPL objects too: nanobind reports any that outlive
    # the search on stderr when the interpreter exits.
    assert_each_planner_exits_quietly("tdcr_planner.planning.cspace", "CSPACE_PLANNERS", "plan_cspace",
                                      "time_budget_s=2.0, simplify_s=0.5", len(CSPACE_PLANNERS))
