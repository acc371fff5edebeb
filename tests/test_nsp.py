"""NSP baseline: the tip follows its path while the null space pushes the body away from obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.control import NSPController, NSPSettings, Reference
from tdcr_planner.control.nsp import repulsive_potential


@pytest.fixture(scope="module")
def case1_plan():
    return via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA)


def run_on_model(robot, ctl, ref):
    """NSP on a perfect constant-curvature robot; per cycle (tip error, minimum gap, potential)."""
    a = ref.actuation[0]
    out = []
    for k in range(ref.cycles):
        pts = robot.body_points(robot.to_configuration(a), ctl.arc_lengths)
        res = ctl.step(a, pts, ref.window(k, 1))
        a = res.command
        pts = robot.body_points(robot.to_configuration(a), ctl.arc_lengths)
        gap = ctl.scene.clearance_of_points(pts, ctl.arc_lengths, 0.5 * robot.outer_diameter).minimum
        out.append((np.linalg.norm(pts[-1] - ref.tip[min(k + 1, ref.cycles - 1)]), gap, res.fun))
    return np.array(out)


def test_nsp_keeps_the_tip_on_its_path_and_uses_the_null_space(robot, case1_plan):
    ref = Reference.from_plan(case1_plan)
    nsp = run_on_model(robot, NSPController(robot, case1_plan.scene), ref)
    assert nsp[:, 0].max() < 0.5  # mm: the tip tracks its path throughout
    assert nsp[-1, 0] < 0.05
    assert nsp[:, 2].max() > 0  # the body came within the influence distance ...
    plan_gap = case1_plan.scene.clearance_of(robot, robot.to_configuration(ref.actuation)).minimum
    assert nsp[:, 1].min() > plan_gap.min() + 0.5  # ... and the null-space motion moved it away


def test_without_obstacle_gain_the_null_space_motion_vanishes(robot, case1_plan):
    ref = Reference.from_plan(case1_plan)
    ctl = NSPController(robot, case1_plan.scene, NSPSettings(null_gain=0.0))
    k = 10
    a = ref.actuation[k]
    res = ctl.step(a, robot.body_points(robot.to_configuration(a), ctl.arc_lengths), ref.window(k, 1))
    # One step of the linearised law: only the model's curvature is left (a few hundredths of a mm).
    np.testing.assert_allclose(robot.tip_position(robot.to_configuration(res.command)), ref.tip[k + 1],
                               atol=0.1)


def test_repulsive_potential_matches_eq45_and_its_derivative():
    d = np.array([1.0, 5.0, 29.0, 30.0, 45.0])
    value, slope = repulsive_potential(d, 200.0, 2.0, 30.0)
    np.testing.assert_allclose(value[:3], 100.0 * (1 / d[:3] - 1 / 30.0) ** 2)
    np.testing.assert_array_equal(value[3:], [0.0, 0.0])
    h = 1e-6
    fd = (repulsive_potential(d[:3] + h)[0] - repulsive_potential(d[:3] - h)[0]) / (2 * h)
    np.testing.assert_allclose(slope[:3], fd, rtol=1e-6)


def test_nsp_settings_are_validated():
    with pytest.raises(ValueError, match=r"^NSPSettings.d_l must be > 0, got -1$"):
        NSPSettings(d_l=-1)
