"""Constant-curvature kinematics against hand-derived values, eq. (5), finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import random_configurations
from tdcr_planner.model import kinematics as kin

Q90 = np.pi / 2
ARC90 = 2 * 75.0 / np.pi  # chord components of a 75 mm quarter circle


def test_straight_robot(robot):
    q = np.array([0, 0.3, 0, -2.0, 12.0])
    assert np.allclose(robot.tip_position(q), [0, 0, 140 + 12 + 165])
    assert np.allclose(robot.mid_position(q), [0, 0, 140 + 12 + 75 + 5])
    assert np.allclose(robot.tip_direction(q), [0, 0, 1])
    bb = robot.backbone(q, 5)
    assert bb.shape == (11, 3)
    assert np.allclose(bb[0], [0, 0, 152]) and np.allclose(bb[-1], [0, 0, 317])


@pytest.mark.parametrize("q, tip, direction", [
    # Segment 1 bent 90 deg towards +x: the rest of the body lies along +x.
    ([Q90, 0, 0, 0, 0], [ARC90 + 90, 0, 140 + ARC90], [1, 0, 0]),
    # The same bend towards +y (phi1 = 90 deg).
    ([Q90, Q90, 0, 0, 0], [0, ARC90 + 90, 140 + ARC90], [0, 1, 0]),
    # Only segment 2 bent 90 deg towards +x.
    ([0, 0, Q90, 0, 0], [ARC90 + 5, 0, 225 + ARC90], [1, 0, 0]),
    # Both bent 90 deg in the same plane: the tip points down.
    ([Q90, 0, Q90, 0, 0], [2 * ARC90 + 10, 0, 140 - 5], [0, 0, -1]),
])
def test_planar_bends(robot, q, tip, direction):
    assert np.allclose(robot.tip_position(q), tip, atol=1e-9)
    assert np.allclose(robot.tip_direction(q), direction, atol=1e-12)


def test_mid_position_equals_paper_eq5(robot):
    q = random_configurations(robot, 200, 1)
    th, ph, z = q[:, 0], q[:, 1], q[:, 4]
    L0, L1, Lm = 140.0, 75.0, 10.0
    radial = L1 * (1 - np.cos(th)) / th + 0.5 * Lm * np.sin(th)
    expected = np.column_stack([np.cos(ph) * radial, np.sin(ph) * radial,
                                L0 + z + L1 * np.sin(th) / th + 0.5 * Lm * np.cos(th)])
    assert np.abs(robot.mid_position(q) - expected).max() < 1e-10


def test_batch_shapes(robot):
    q = random_configurations(robot, 12, 2).reshape(3, 4, 5)
    assert robot.tip_position(q).shape == (3, 4, 3)
    assert robot.tip_jacobian(q).shape == (3, 4, 3, 5)
    assert robot.backbone(q, 7).shape == (3, 4, 15, 3)
    assert robot.body_points(q, [0.0, 10.0]).shape == (3, 4, 2, 3)
    assert np.allclose(robot.tip_position(q)[1, 2], robot.tip_position(q[1, 2]))


def test_azimuth_rotates_the_body_about_z(robot):
    q = random_configurations(robot, 20, 3)
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    q2 = q.copy()
    q2[:, [1, 3]] += a
    assert np.allclose(robot.backbone(q2, 6), robot.backbone(q, 6) @ rot.T, atol=1e-10)


def test_tip_direction_is_the_backbone_tangent(robot):
    q = random_configurations(robot, 20, 4)
    L = robot.total_length
    tangent = (robot.body_points(q, [L])[:, 0] - robot.body_points(q, [L - 1e-6])[:, 0]) / 1e-6
    assert np.allclose(tangent, robot.tip_direction(q), atol=1e-6)
    assert np.allclose(np.linalg.norm(robot.tip_direction(q), axis=-1), 1.0)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-8, 1e-4, 9.999e-3, 1.0001e-2, 0.3])
def test_values_near_straight_are_finite_and_continuous(robot, theta):
    q = np.array([theta, 0.4, theta, -1.1, 5.0])
    with np.errstate(all="raise"):
        tip = robot.tip_position(q)
        J = robot.tip_jacobian(q)
    assert np.all(np.isfinite(tip)) and np.all(np.isfinite(J))
    # A nudge of 1e-9 rad moves the tip by about 1e-9 * 165 mm: no jump anywhere.
    nudged = robot.tip_position(np.array([theta + 1e-9, 0.4, theta + 1e-9, -1.1, 5.0]))
    assert np.linalg.norm(nudged - tip) < 1e-6
    assert np.allclose(robot.tip_jacobian(np.array([theta + 1e-9, 0.4, theta + 1e-9, -1.1, 5.0])), J,
                       atol=1e-6)


def test_even_functions_are_continuous_across_the_series_cutoff():
    t = kin._SERIES_CUTOFF
    below = np.array(kin.even_functions(np.array([(t * (1 - 1e-9)) ** 2]), derivatives=True))
    above = np.array(kin.even_functions(np.array([(t * (1 + 1e-9)) ** 2]), derivatives=True))
    assert np.allclose(below, above, rtol=1e-9, atol=1e-12)


def _fd(fun, x, h=1e-6):
    cols = [(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(x.shape[-1])]
    return np.stack(cols, axis=-1)


def test_bending_rotations_are_the_arc_rotation_for_either_sign_of_theta():
    rng = np.random.default_rng(3)
    theta = np.concatenate([rng.uniform(-3.0, 3.0, 200), [0.0, 1e-9, -1e-9, 0.19, 0.21]])
    phi = rng.uniform(-np.pi, np.pi, theta.shape)
    u, v = theta * np.cos(phi), theta * np.sin(phi)
    _, R = kin.arc(u, v, 1.0)
    np.testing.assert_allclose(kin.bending_rotation(theta, phi), R, rtol=0, atol=1e-14)
    np.testing.assert_allclose(kin.bending_rotation_uv(u, v), R, rtol=0, atol=1e-14)


def test_configuration_jacobians_match_finite_differences(robot):
    q = random_configurations(robot, 50, 5)
    assert np.abs(robot.tip_jacobian(q) - _fd(robot.tip_position, q)).max() < 1e-6
    assert np.abs(robot.mid_jacobian(q) - _fd(robot.mid_position, q)).max() < 1e-6


def test_body_jacobian_anywhere_on_the_body(robot):
    q = random_configurations(robot, 10, 6)
    s = np.array([0.0, 13.0, 75.0, 80.0, 85.0, 120.0, 160.0, 165.0])
    _, J = robot.body_jacobian(q, s)
    assert np.abs(J - _fd(lambda x: robot.body_points(x, s), q)).max() < 1e-6


@pytest.mark.parametrize("coupled", [False, True])
def test_actuation_jacobian_matches_finite_differences_even_when_straight(robot, coupled):
    q = np.vstack([random_configurations(robot, 20, 7), [[0, 0, 0, 0, 10.0]], [[0, 1, 0.2, 1, 3.0]]])
    qa = robot.to_actuation(q, coupled=coupled)
    s = [robot.mid_arc_length, robot.total_length]
    _, J = robot.actuation_jacobian(qa, s, coupled=coupled)
    fd = _fd(lambda x: robot.body_points(robot.to_configuration(x, coupled=coupled), s), qa)
    assert np.all(np.isfinite(J))
    assert np.abs(J - fd).max() < 1e-6
    assert np.allclose(robot.tip_jacobian_actuation(qa, coupled), J[:, 1])


def test_actuation_map_values_and_round_trip(robot):
    qa = robot.to_actuation([0.5, 0.0, 0.2, np.pi / 2, 7.0])
    # q_k,i = -r theta cos(phi - beta_i), r = 5, beta = (0, pi/2).
    assert np.allclose(qa, [-2.5, 0.0, 0.0, -1.0, 7.0], atol=1e-12)
    q = random_configurations(robot, 100, 8)
    for coupled in (False, True):
        back = robot.to_configuration(robot.to_actuation(q, coupled), coupled)
        assert np.allclose(robot.backbone(back, 5), robot.backbone(q, 5), atol=1e-9)
    coupled = robot.to_actuation(q, coupled=True)
    plain = robot.to_actuation(q)
    assert np.allclose(coupled[:, 2:4], plain[:, 2:4] + plain[:, 0:2])
    assert np.allclose(robot.to_configuration([0, 0, 0, 0, 1.0]), [0, 0, 0, 0, 1.0])


def test_limits_helpers(robot):
    q = np.array([[2.0, 0.1, -0.3, 0.2, 80.0]])
    assert not robot.within_limits(q)[0]
    c = robot.clip_configuration(q)
    assert robot.within_limits(c)[0]
    assert np.isclose(c[0, 0], robot.bend_max) and np.isclose(c[0, 4], 60.0)
    # A negative bending angle is the same bend in the opposite azimuth.
    assert np.isclose(c[0, 2], 0.3) and np.isclose(c[0, 3], 0.2 - np.pi)
    qa = robot.clip_actuation([[-20.0, 0, 1.0, 0, -5.0]])
    assert np.isclose(qa[0, 0], -robot.tendon_max) and qa[0, 4] == 0.0
