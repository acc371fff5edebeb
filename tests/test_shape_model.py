"""Variable-curvature shape model (eq. 24-29)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tdcr_planner.estimation.shape_model import shape_frames, shape_points, shape_tip_pose
from tdcr_planner.model.robot import Robot

ROBOT = Robot.default()
Q = np.array([1.1, 0.7, 0.9, -2.3, 25.0])
QA = ROBOT.to_actuation(Q)
S = np.linspace(0.0, ROBOT.total_length, 17)


def test_zero_psi_is_constant_curvature():
    np.testing.assert_allclose(shape_points(ROBOT, QA, np.zeros(4), S), ROBOT.body_points(Q, S), atol=1e-10)
    pos, direction = shape_tip_pose(ROBOT, QA, np.zeros(4))
    np.testing.assert_allclose(pos, ROBOT.tip_position(Q), atol=1e-10)
    np.testing.assert_allclose(direction, ROBOT.tip_direction(Q), atol=1e-12)


def test_zero_psi_straight():
    pts = shape_points(ROBOT, [0, 0, 0, 0, 10.0], np.zeros(4), [0.0, ROBOT.total_length])
    np.testing.assert_allclose(pts, [[0, 0, 150.0], [0, 0, 150.0 + ROBOT.total_length]], atol=1e-12)


def _reference_segment(theta_bar, phi_bar, eta, sigma, length, t_end, n=20000):
    """Composite Simpson integral of eq. 26 on [0, t_end] (n even intervals)."""
    t = np.linspace(0.0, t_end, n + 1)
    th = theta_bar * t + 0.5 * eta * t**2
    ph = phi_bar - sigma * t
    f = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    w = np.ones(n + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return length * (t_end / n) / 3.0 * (w @ f)


@pytest.mark.parametrize("psi", [[-0.4, 0.2, 0.5, -0.3], [0.8, -0.5, -0.9, 0.6]])
def test_integration_accuracy_against_fine_reference(psi):
    th1, ph1, th2, ph2, z = ROBOT.to_configuration(QA)
    g = ROBOT.geometry
    # Points inside segment 1 are the segment-local integral shifted to its base.
    for t in (0.3, 0.77, 1.0):
        ref = _reference_segment(th1, ph1, psi[0], psi[1], g.L1, t) + [0, 0, g.L0 + z]
        got = shape_points(ROBOT, QA, psi, [t * g.L1])[0]
        assert np.abs(got - ref).max() < 1e-6
    # The tip: segment 1 end frame, link, segment 2 in that frame, tip length.
    pts, R_tip = shape_frames(ROBOT, QA, psi, [g.L1])
    th_e, ph_e = th1 + 0.5 * psi[0], ph1 - psi[1]
    c, s, cp, sp = np.cos(th_e), np.sin(th_e), np.cos(ph_e), np.sin(ph_e)
    R1 = np.array([[cp * cp * c + sp * sp, cp * sp * (c - 1), cp * s],
                   [cp * sp * (c - 1), sp * sp * c + cp * cp, sp * s], [-cp * s, -sp * s, c]])
    p2 = _reference_segment(th2, ph2, psi[2], psi[3], g.L2, 1.0)
    tip_dir = shape_tip_pose(ROBOT, QA, psi)[1]
    ref_tip = pts[0] + R1 @ (np.array([0, 0, g.Lmid]) + p2) + g.Ltip * tip_dir
    assert np.abs(shape_tip_pose(ROBOT, QA, psi)[0] - ref_tip).max() < 1e-6


def test_batched_over_psi_matches_single():
    psi = np.random.default_rng(0).normal(0.0, 0.3, (9, 4))
    batch = shape_points(ROBOT, QA, psi, S)
    assert batch.shape == (9, 17, 3)
    for k in (0, 4, 8):
        np.testing.assert_allclose(batch[k], shape_points(ROBOT, QA, psi[k], S), atol=1e-12)
    pos, direction = shape_tip_pose(ROBOT, QA, psi)
    assert pos.shape == direction.shape == (9, 3)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pos, batch[:, -1], atol=1e-12)


def test_batched_over_encoders_and_psi_matches_single():
    rng = np.random.default_rng(1)
    psi = rng.normal(0.0, 0.3, (5, 4))
    qa = ROBOT.to_actuation(np.array([1.2, 0.5, 0.9, -2.0, 20.0]) + rng.normal(0.0, 0.2, (5, 5)))
    pts, R = shape_frames(ROBOT, qa, psi, S)
    assert pts.shape == (5, 17, 3) and R.shape == (5, 3, 3)
    for k in range(5):
        one, R_one = shape_frames(ROBOT, qa[k], psi[k], S)
        np.testing.assert_allclose(pts[k], one, atol=1e-12)
        np.testing.assert_allclose(R[k], R_one, atol=1e-14)


def test_eta_reduces_end_bending():
    # Negative eta: the segment's end angle is theta_bar + eta / 2 (normalised arc length).
    qa = ROBOT.to_actuation([1.0, 0.0, 0.0, 0.0, 0.0])
    d = shape_tip_pose(ROBOT, qa, [-0.4, 0.0, 0.0, 0.0])[1]
    assert np.arccos(d[2]) == pytest.approx(0.8, abs=1e-12)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"psi must have shape \(4,\) or \(n, 4\), got \(3,\)"):
        shape_points(ROBOT, QA, [0, 0, 0], S)
    msg = r"q_a must have shape \(5,\) or, for psi \(n, 4\), \(n, 5\), got \(4,\)"
    with pytest.raises(ValueError, match=msg):
        shape_points(ROBOT, QA[:4], np.zeros(4), S)
    with pytest.raises(ValueError, match=r"got \(3, 5\)"):  # one encoder row per psi row
        shape_points(ROBOT, np.tile(QA, (3, 1)), np.zeros((2, 4)), S)


@given(th1=st.floats(0, 1.5), ph1=st.floats(-3.1, 3.1), th2=st.floats(0, 1.5), ph2=st.floats(-3.1, 3.1),
       z=st.floats(0, 60))
def test_property_zero_psi_matches_constant_curvature_everywhere(th1, ph1, th2, ph2, z):
    q = np.array([th1, ph1, th2, ph2, z])
    qa = ROBOT.to_actuation(q)
    np.testing.assert_allclose(shape_points(ROBOT, qa, np.zeros(4), S), ROBOT.body_points(q, S), atol=1e-9)
