"""Inverse kinematics: round trips, the paper's closed forms and Gaussian fit, failures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import UNUSUAL_ROBOTS, random_configurations
from tdcr_planner import PAPER_GOAL, PAPER_START, Robot
from tdcr_planner.model.ik import STATUS, GaussianSurfaceFit, segment1_from_mid

ROBOT = Robot.default()


@given(st.lists(st.floats(0, 1), min_size=5, max_size=5))
def test_mid_tip_round_trip_property(u):
    r = ROBOT
    q = np.array([u[0] * r.bend_max, (2 * u[1] - 1) * np.pi, u[2] * r.bend_max, (2 * u[3] - 1) * np.pi,
                  r.z_min + u[4] * (r.z_max - r.z_min)])
    res = r.inverse(r.tip_position(q), r.mid_position(q))
    assert res.success, res.message
    assert res.residual_mm < 1e-6 and res.mid_residual_mm < 1e-6
    assert np.allclose(r.backbone(res.q, 6), r.backbone(q, 6), atol=1e-5)


def test_batched_round_trip_and_shapes(robot):
    q = random_configurations(robot, 2000, 11).reshape(40, 50, 5)
    res = robot.inverse(robot.tip_position(q), robot.mid_position(q))
    assert res.q.shape == (40, 50, 5) and res.success.shape == (40, 50)
    assert res.success.all(), res.message
    assert res.residual_mm.max() < 1e-6 and res.mid_residual_mm.max() < 1e-6
    assert res.message == "all 2000 targets solved"


def test_exact_theta1_closed_form_agrees_with_the_monotone_solve(robot):
    q = random_configurations(robot, 300, 12)
    mid = robot.mid_position(q)
    th1, ph1, z, status = segment1_from_mid(robot, mid)
    assert (status == 0).all()
    R = np.hypot(mid[:, 0], mid[:, 1])
    closed = 2 * np.arctan(R / (mid[:, 2] - robot.base_length - q[:, 4] + 0.5 * robot.link_length))
    assert np.abs(closed - q[:, 0]).max() < 1e-9
    assert np.abs(th1 - q[:, 0]).max() < 1e-9 and np.abs(z - q[:, 4]).max() < 1e-8


def test_gaussian_fit_error_is_reported_and_small(robot):
    """The paper's eq. (14) fit of p_z(R): its own error and the IK error it causes."""
    fit = GaussianSurfaceFit(robot.geometry, robot.bend_max)
    assert fit.params.shape == (5, 3)
    assert fit.max_error_mm < 5e-3  # measured: 2.5e-3 mm for the default robot
    q = random_configurations(robot, 500, 13)
    res = robot.inverse(robot.tip_position(q), robot.mid_position(q), segment1="gaussian")
    # The fit's z_T error moves the whole robot; the tip then misses by about the same.
    assert res.mid_residual_mm.max() < 5e-3 and res.residual_mm.max() < 5e-3
    assert np.abs(res.q[:, 4] - q[:, 4]).max() < 5e-3
    # Success is judged against the fit's own accuracy: a reachable target is not "unreachable".
    assert res.success.all(), res.message
    far = robot.inverse(robot.tip_position(q[:3]) + [0.0, 0.0, 0.1], robot.mid_position(q[:3]),
                        segment1="gaussian")
    assert not far.success.any()  # 0.1 mm off the reachable tip is still a miss


def test_tip_only_reaches_random_targets_with_least_bending(robot):
    q = random_configurations(robot, 60, 14)
    res = robot.inverse(robot.tip_position(q))
    assert res.success.all(), res.message
    assert res.residual_mm.max() < 1e-6
    assert robot.within_limits(res.q).all()
    bend = res.q[:, 0] ** 2 + res.q[:, 2] ** 2
    # The generating configuration is one feasible solution: least bending is never worse
    # (allowing for a rare local minimum of the descent).
    assert np.mean(bend <= q[:, 0] ** 2 + q[:, 2] ** 2 + 1e-9) > 0.9


def test_tip_only_on_the_axis_is_straight(robot):
    res = robot.inverse([0.0, 0.0, 330.0])
    assert res.success and np.allclose(res.q[[0, 2]], 0, atol=1e-6) and np.isclose(res.q[4], 25.0)


def test_paper_test_points_are_reachable(robot):
    res = robot.inverse(np.stack([PAPER_START, PAPER_GOAL]))
    assert res.success.all() and res.residual_mm.max() < 1e-6


def test_nearest_rule_stays_near_q0(robot):
    q = random_configurations(robot, 20, 15)
    q0 = q + np.array([0.02, 0.02, -0.02, 0.02, 0.5])
    q0 = robot.clip_configuration(q0)
    res = robot.inverse(robot.tip_position(q), q0=q0, rule="nearest")
    assert res.success.all()
    assert np.abs(robot.backbone(res.q, 4) - robot.backbone(q, 4)).max() < 5.0


def test_unreachable_targets_fail_cleanly(robot):
    tips = np.array([[1000.0, 0, 0], [np.nan, 0, 0], [0, 0, 100.0]])
    res = robot.inverse(tips)
    assert not res.success.any()
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.residual_mm[[0, 2]]))
    assert list(res.status) == [5, 6, 5]
    assert res.message == STATUS[5] + " (3 of 3 failed; first at flat index 0)"


def test_mid_tip_failure_codes(robot):
    tip = robot.tip_position(np.zeros(5))
    cases = {
        2: [200.0, 0.0, 200.0],  # radially beyond segment 1
        3: [0.0, 0.0, 400.0],  # would need z_T beyond z_max
    }
    for code, mid in cases.items():
        res = robot.inverse(tip, mid)
        assert not res.success and res.status == code and res.message == STATUS[code]
    # A mid position that is fine, with a tip too far from it.
    res = robot.inverse([0.0, 0.0, 500.0], robot.mid_position(np.zeros(5)))
    assert res.status == 4 and np.isfinite(res.residual_mm)


def test_bad_arguments_raise(robot):
    with pytest.raises(ValueError, match=r"tip must have shape \(\.\.\., 3\), got \(2,\)"):
        robot.inverse([1.0, 2.0])
    with pytest.raises(ValueError, match="unknown rule 'shortest'"):
        robot.inverse([0, 0, 300.0], rule="shortest")
    with pytest.raises(ValueError, match="unknown segment-1 method 'fit'"):
        robot.inverse([0, 0, 300.0], [0, 0, 220.0], segment1="fit")


@pytest.mark.parametrize("name", ["default", "short", "long", "tight"])
def test_tip_ik_reaches_targets_that_need_a_segment_at_its_bend_limit(name):
    """FK of configurations with both bends near bend_max (and z_T at a bound) is reachable by
    construction; the least-bending IK used to stall on the limit short of such targets and the
    planner then refused a reachable start or goal."""
    robot = Robot.default() if name == "default" else Robot(**UNUSUAL_ROBOTS[name])
    rng = np.random.default_rng(0)
    n = 120
    q = np.column_stack([robot.bend_max * rng.uniform(0.9, 1.0, n), rng.uniform(-np.pi, np.pi, n),
                         robot.bend_max * rng.uniform(0.9, 1.0, n), rng.uniform(-np.pi, np.pi, n),
                         np.where(rng.uniform(size=n) < 0.5, robot.z_min, robot.z_max)])
    tip = robot.tip_position(q)
    res = robot.inverse(tip)
    assert res.success.all(), res.residual_mm.max()
    assert np.all(robot.within_limits(res.q))
    assert np.max(np.linalg.norm(robot.tip_position(res.q) - tip, axis=-1)) < 1e-6


def test_unreachable_tip_still_fails_cleanly():
    robot = Robot(**UNUSUAL_ROBOTS["long"])
    res = robot.inverse(np.array([[5000.0, 0.0, 0.0], [0.0, 0.0, -2000.0]]))
    assert not res.success.any()
    assert np.all(np.isfinite(res.q)) and np.all(robot.within_limits(res.q))
