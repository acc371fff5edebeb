"""Continuisation: spline matrix, table IK against robot.inverse, goal frames, dense sequences."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import random_configurations
from tdcr_planner.model.robot import PAPER_GOAL
from tdcr_planner.planning.trajectory import (
    DEFAULT_SAMPLES,
    GoalFrames,
    MidTipTable,
    continuise,
    spline_matrix,
)


def test_spline_matrix_interpolates_and_reproduces_cubics():
    W = spline_matrix(6, 31)
    assert W.shape == (31, 6)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(W[::6], np.eye(6), atol=1e-12)  # knots at every 6th sample
    t_key, t = np.linspace(0, 1, 6), np.linspace(0, 1, 31)
    cubic = lambda x: 2 - x + 3 * x**2 - 5 * x**3  # noqa: E731 - not-a-knot splines are exact on cubics
    np.testing.assert_allclose(W @ cubic(t_key), cubic(t), atol=1e-12)
    with pytest.raises(ValueError, match="need at least 2 key frames, got 1"):
        spline_matrix(1, 10)
    with pytest.raises(ValueError, match="need at least 2 dense samples, got 1"):
        spline_matrix(4, 1)


def test_table_ik_matches_robot_inverse_on_reachable_pairs(robot):
    q = random_configurations(robot, 400, 3)
    tip, mid = robot.tip_position(q), robot.mid_position(q)
    fast = MidTipTable(robot)(tip, mid)
    assert np.max(np.linalg.norm(robot.tip_position(fast) - tip, axis=-1)) < 1e-3
    assert np.max(np.linalg.norm(robot.mid_position(fast) - mid, axis=-1)) < 1e-3
    exact = robot.inverse(tip, mid).q
    # Same configuration as the foundation's IK (phi is meaningless at theta = 0, compare bending vectors).
    from tdcr_planner.model.kinematics import configuration_to_uv

    np.testing.assert_allclose(configuration_to_uv(fast), configuration_to_uv(exact), atol=1e-4)
    assert np.all(robot.within_limits(fast))


def test_table_ik_clips_unreachable_targets_to_valid_configurations(robot):
    tip = np.array([[300.0, 0.0, 100.0], [0.0, 0.0, 400.0]])
    mid = np.array([[200.0, 0.0, 150.0], [0.0, 0.0, 400.0]])
    q = MidTipTable(robot)(tip, mid)
    assert np.all(np.isfinite(q)) and np.all(robot.within_limits(q))
    assert q[1, 4] == robot.z_max  # too high: translation at its limit


def test_reach_with_segment1_puts_the_tip_on_target(robot):
    q = random_configurations(robot, 300, 5)
    table = MidTipTable(robot)
    got, err = table.reach_with_segment1(q[:, 0], q[:, 1], q[:, 4], robot.tip_position(q))
    np.testing.assert_allclose(got[:, 0], q[:, 0])  # segment 1 kept
    ok = err < 1e-3
    assert ok.mean() > 0.97  # the rest: near-tangent roots the z_T grid does not bracket
    np.testing.assert_allclose(np.linalg.norm(robot.tip_position(got) - robot.tip_position(q), axis=-1), err,
                               atol=1e-9)


def test_goal_frames_always_end_on_the_goal(robot):
    table = MidTipTable(robot)
    frames = GoalFrames(table, PAPER_GOAL, fallback=robot.inverse(PAPER_GOAL).q)
    assert len(frames.configurations) > 20
    rng = np.random.default_rng(0)
    q = frames(rng.uniform(0, robot.bend_max, 200), rng.uniform(-np.pi, np.pi, 200),
               rng.uniform(robot.z_min, robot.z_max, 200))
    assert np.max(np.linalg.norm(robot.tip_position(q) - PAPER_GOAL, axis=-1)) < 1e-3
    assert np.all(robot.within_limits(q))
    with pytest.raises(ValueError, match=r"no configuration of the robot reaches the goal \[0.0, 0.0, 900"):
        GoalFrames(table, [0.0, 0.0, 900.0])


def test_continuise_goal_error_and_smooth_sequence(robot):
    """Key frames on the goal give a dense sequence ending on the goal (< 0.5 mm), IK on the splines."""
    rng = np.random.default_rng(2)
    start = robot.inverse([48.5, 65.0, 292.8]).q
    goal = robot.inverse(PAPER_GOAL).q
    mids = start + np.linspace(0, 1, 6)[1:-1, None] * (goal - start) + rng.normal(0, 0.05, (4, 5))
    keys = np.vstack([start, mids, goal])
    for exact in (True, False):
        tr = continuise(robot, keys, exact=exact)
        q = tr.configurations
        assert q.shape == (DEFAULT_SAMPLES, 5)
        np.testing.assert_array_equal(q[0], start)
        np.testing.assert_array_equal(q[-1], goal)
        assert np.linalg.norm(tr.tip_path[-1] - PAPER_GOAL) < 0.5
        # Interpolated (mid, tip) pairs between key frames are only nearly consistent: small IK misses.
        assert tr.ik_error < 1.0
        np.testing.assert_allclose(tr.tip_spline[::6], robot.tip_position(keys), atol=1e-9)
        assert np.max(np.linalg.norm(np.diff(tr.tip_path, axis=0), axis=-1)) < 15.0
    batch = continuise(robot, np.stack([keys, keys]), 11, exact=False)
    assert batch.configurations.shape == (2, 11, 5)
    with pytest.raises(ValueError, match=r"key_frames must have shape \(\.\.\., N, 5\), got \(6, 4\)"):
        continuise(robot, keys[:, :4])
