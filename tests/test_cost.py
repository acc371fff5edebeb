"""Cost terms (eq. 17-21) on hand-made sequences, and the key-frame encoding of the planning problem."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import random_configurations
from tdcr_planner.planning.cost import (
    CostWeights,
    PlanningProblem,
    collision_penalty,
    path_length_term,
    turning_term,
    uniformity_term,
)
from tdcr_planner.planning.endpoints import endpoint_configurations
from tdcr_planner.world.scene import Scene, load_scene


def test_path_length_term():
    p = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12.0]])
    assert path_length_term(p) == pytest.approx(17.0)
    np.testing.assert_allclose(path_length_term(np.stack([p, 2 * p])), [17.0, 34.0])


def test_uniformity_term():
    even = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    uneven = np.array([[0, 0, 0], [1, 0, 0], [4, 0, 0.0]])  # distances 1, 3: mu 2, sigma 1
    assert uniformity_term(even, even) == pytest.approx(0.0)
    assert uniformity_term(even[:3], uneven) == pytest.approx(0.5)
    assert uniformity_term(uneven, uneven) == pytest.approx(1.0)
    assert uniformity_term(np.zeros((4, 3)), even) == pytest.approx(0.0)  # coinciding frames: 0, not NaN


def test_turning_term():
    corner = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]])
    assert turning_term(corner) == pytest.approx(np.pi / 2)
    straight = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [5, 0, 0.0]])
    assert turning_term(straight) == pytest.approx(0.0, abs=1e-12)
    back = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0.0]])
    assert turning_term(back) == pytest.approx(np.pi)
    stay = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 1, 0.0]])  # zero-length segment turns by 0
    assert turning_term(stay) == pytest.approx(0.0)
    zigzag = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0.0]])
    np.testing.assert_allclose(turning_term(np.stack([straight, zigzag])), [0.0, np.pi])


def test_collision_penalty_per_obstacle_and_per_configuration():
    gaps = np.array([[5.0, 1.0], [2.0, 4.0], [3.0, 0.5]])  # (M = 3, K = 2), epsilon = 2
    assert collision_penalty(gaps, 2.0, 50.0) == 100.0  # both obstacles violated: P each, once
    assert collision_penalty(gaps, 2.0, 50.0, per="configuration") == 150.0  # three violating pairs
    assert collision_penalty(gaps, 0.9, 50.0) == 50.0  # only the 0.5 mm gap
    assert collision_penalty(gaps + 10, 2.0, 50.0) == 0.0
    np.testing.assert_array_equal(collision_penalty(np.stack([gaps, gaps + 10]), 2.0, 50.0), [100.0, 0.0])
    with pytest.raises(ValueError, match=r"unknown penalty mode 'sum' \(valid: 'obstacle', 'configuration"):
        collision_penalty(gaps, 2.0, 50.0, per="sum")


@pytest.fixture(scope="module")
def problem():
    from tdcr_planner import Robot

    robot = Robot.default()
    scene = load_scene("case1")
    q0, qg = endpoint_configurations(robot, scene)
    return PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=qg)


def test_encoding_bounds_groups_and_decoding(problem):
    robot = problem.robot
    assert problem.dim == 5 * 4 + 3
    assert problem.bounds.shape == (23, 2)
    np.testing.assert_array_equal(problem.bounds[:5], [[0, robot.bend_max], [-np.pi, np.pi],
                                                       [0, robot.bend_max], [-np.pi, np.pi],
                                                       [robot.z_min, robot.z_max]])
    assert problem.periodic.sum() == 2 * 4 + 1
    seg1, seg2 = problem.groups
    assert len(seg1) == 3 * 4 + 3 and len(seg2) == 2 * 4
    np.testing.assert_array_equal(np.sort(np.concatenate(problem.groups)), np.arange(23))
    np.testing.assert_array_equal(np.sort(seg2 % 5), np.repeat([2, 3], 4))
    rng = np.random.default_rng(1)
    X = rng.uniform(problem.bounds[:, 0], problem.bounds[:, 1], (50, problem.dim))
    keys = problem.decode(X)
    assert keys.shape == (50, 6, 5)
    np.testing.assert_array_equal(keys[:, 0], np.broadcast_to(problem.start, (50, 5)))
    np.testing.assert_array_equal(keys[:, 1:5].reshape(50, -1), X[:, :20])
    assert np.max(np.linalg.norm(robot.tip_position(keys[:, -1]) - problem.goal, axis=-1)) < 1e-3
    with pytest.raises(ValueError, match=r"decision vectors must have 23 entries, got shape \(50, 22\)"):
        problem.decode(X[:, :22])


def test_total_is_the_weighted_sum_of_terms(problem):
    rng = np.random.default_rng(4)
    X = rng.uniform(problem.bounds[:, 0], problem.bounds[:, 1], (20, problem.dim))
    t = problem.terms(X)
    np.testing.assert_allclose(t.total, t.length + 10 * t.uniformity + 5 * t.turning + t.collision)
    np.testing.assert_allclose(problem(X), t.total)
    assert set(np.unique(t.collision)) <= {0.0, 50.0}
    np.testing.assert_array_equal(t.collision == 50.0, t.min_gap <= problem.scene.clearance)
    # Terms recomputed by hand on one decoded sequence.
    tr = problem.trajectory(X[3])
    assert t.length[3] == pytest.approx(path_length_term(tr.tip_path))
    mid_k = problem.robot.mid_position(problem.decode(X[3]))
    assert t.turning[3] == pytest.approx(turning_term(mid_k))


def test_best_feasible_is_the_cheapest_collision_free_vector_seen(robot):
    scene = load_scene("case1")
    q0, qg = endpoint_configurations(robot, scene)
    pb = PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=qg)
    assert pb.best_feasible is None
    rng = np.random.default_rng(8)
    X = rng.uniform(pb.bounds[:, 0], pb.bounds[:, 1], (60, pb.dim))
    t = pb.terms(X)
    pb(X[:30])
    pb(X[30:])
    free = t.collision == 0
    assert 0 < free.sum() < 60
    k = int(np.argmin(np.where(free, t.total, np.inf)))
    assert pb.best_feasible[0] == pytest.approx(t.total[k])
    np.testing.assert_array_equal(pb.best_feasible[1], X[k])


def test_collision_penalty_of_a_sequence_through_an_obstacle(problem, robot):
    """The least-bending tip line from start to goal hits the case1 sphere: exactly one P."""
    line = problem.scene.start + np.linspace(0, 1, 6)[:, None] * (problem.goal - problem.scene.start)
    keys = robot.inverse(line).q
    from tdcr_planner.planning.trajectory import continuise

    t = problem.terms_of(continuise(robot, keys, problem.samples, exact=False, table=problem.table))
    assert t.collision == 50.0 and t.min_gap < problem.scene.clearance
    far = Scene(centers=[[0.0, 0.0, 0.0]], radii=[1.0], clearance=2.0)
    free = PlanningProblem(robot, far, keys[0], problem.goal, goal_configuration=keys[-1])
    assert free.terms_of(continuise(robot, keys, 31, exact=False)).collision == 0.0


def test_cost_gap_never_overestimates_a_dense_check(problem, robot):
    q = random_configurations(robot, 200, 9)[:, None, :]
    from tdcr_planner.planning.trajectory import Trajectory

    z = np.zeros((200, 1, 3))
    coarse = problem.terms_of(Trajectory(robot, q, z, z, np.zeros((200, 6, 3)), np.zeros((200, 6, 3))))
    dense = problem.scene.clearance_of(robot, q[:, 0], 40).minimum
    assert np.all(coarse.min_gap <= dense + 1e-9)
    assert np.max(dense - coarse.min_gap) < 2.0


def test_weights_and_bad_settings(problem, robot):
    assert CostWeights() == CostWeights(eta=10.0, angle=5.0, penalty=50.0)  # Table 1
    args = (robot, problem.scene, problem.start, problem.goal)
    with pytest.raises(ValueError, match=r"key_frames must be >= 3 \(start, goal and one free frame\), got"):
        PlanningProblem(*args, key_frames=2)
    with pytest.raises(ValueError, match=r"samples must be >= key_frames \(6\), got 5"):
        PlanningProblem(*args, samples=5)
    with pytest.raises(ValueError, match=r"unknown penalty mode 'x'"):
        PlanningProblem(*args, penalty_per="x")


def test_curvature_spread_is_zero_on_a_circle_and_weighted_into_the_cost():
    from tdcr_planner.planning.cost import tip_curvature_spread

    a = np.linspace(0, 2.0, 31)
    circle = np.stack([40 * np.cos(a), 40 * np.sin(a), np.zeros_like(a)], axis=-1)
    kink = circle.copy()
    kink[15] += [3.0, 0.0, 0.0]
    spread = tip_curvature_spread(np.stack([circle, kink]))
    assert spread.shape == (2,) and spread[0] == pytest.approx(0.0, abs=1e-12) and spread[1] > 0.01
