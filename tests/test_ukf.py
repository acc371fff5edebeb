"""Shape UKF: equality with filterpy, convergence, missing and outlier measurements."""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from tdcr_planner.estimation.shape_model import shape_tip_pose
from tdcr_planner.estimation.ukf import PAPER_Q, PAPER_R, ShapeEstimator
from tdcr_planner.link.sim import SimLink
from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.sensors import SensorParams, Sensors

ROBOT = Robot.default()
S6 = np.arange(1, 7) * ROBOT.total_length / 6
PSI_TRUE = np.array([-0.3, 0.05, -0.2, -0.08])


def _sequence(n, seed=0):
    """Encoders moving through the workspace and noisy tip poses of a known psi."""
    rng = np.random.default_rng(seed)
    q0, q1 = np.array([0.4, 0.5, 0.3, -1.0, 5.0]), np.array([1.3, 1.5, 1.1, 0.5, 40.0])
    for k in range(n):
        enc = ROBOT.to_actuation(q0 + (q1 - q0) * k / max(n - 1, 1))
        pos, d = shape_tip_pose(ROBOT, enc, PSI_TRUE)
        z = np.concatenate([pos + rng.normal(0, 0.3, 3), d + rng.normal(0, 0.003, 3)])
        yield enc, (None if k % 7 == 3 else z)


def test_equals_filterpy_on_the_same_sequence():
    ours = ShapeEstimator(ROBOT, gate=None)
    points = MerweScaledSigmaPoints(4, alpha=0.01, beta=2.0, kappa=0.0)
    ref = UnscentedKalmanFilter(dim_x=4, dim_z=6, dt=0.04, fx=lambda x, dt: x,
                                hx=lambda x, enc: np.concatenate(shape_tip_pose(ROBOT, enc, x)),
                                points=points)
    ref.x, ref.P, ref.Q, ref.R = np.zeros(4), 0.1 * np.eye(4), PAPER_Q.copy(), PAPER_R.copy()
    for enc, z in _sequence(40):
        ours.predict()
        ref.predict()
        np.testing.assert_allclose(ours.x_prior, ref.x_prior, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.P_prior, ref.P_prior, atol=1e-9, rtol=0)
        ours.update(z, enc)
        ref.update(z, enc=enc)
        np.testing.assert_allclose(ours.x, ref.x, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.P, ref.P, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.x_post, ref.x_post, atol=1e-9, rtol=0)
    assert abs(ours.x).max() > 0.05  # the sequence did move the state


def test_converges_to_the_generating_psi():
    est = ShapeEstimator(ROBOT)
    for enc, z in _sequence(120, seed=1):
        est.step(z, enc)
    np.testing.assert_allclose(est.x, PSI_TRUE, atol=0.03)
    assert np.all(np.linalg.eigvalsh(est.P) > 0)
    np.testing.assert_allclose(est.P, est.P.T, atol=0)


def test_estimates_the_simulated_robot_better_than_constant_curvature():
    link = SimLink(ROBOT, rng=4)
    est = ShapeEstimator(ROBOT)
    link.open()
    target = ROBOT.to_actuation([1.2, 0.8, 1.0, -2.0, 20.0])
    for _ in range(80):
        link.send(target)
        fb = link.receive()
        est.step(np.concatenate([fb.tip_position, fb.tip_direction]), fb.encoders)
    true = link.plant.backbone(S6)
    ukf_err = np.linalg.norm(est.backbone(S6) - true, axis=1).mean()
    cc_err = np.linalg.norm(ROBOT.body_points(ROBOT.to_configuration(fb.encoders), S6) - true, axis=1).mean()
    assert ukf_err < 0.012 * ROBOT.total_length
    assert ukf_err < cc_err / 2


def test_missing_measurement_is_prediction_only():
    est = ShapeEstimator(ROBOT)
    x0, P0 = est.x.copy(), est.P.copy()
    est.predict()
    est.update(None, np.ones(5))
    assert est.last_update_status == "missing"
    np.testing.assert_allclose(est.x, x0, atol=1e-12)
    np.testing.assert_allclose(est.P, P0 + PAPER_Q, atol=1e-12)
    np.testing.assert_array_equal(est.encoders, np.ones(5))


def test_outlier_is_gated_then_reacquired():
    est = ShapeEstimator(ROBOT, max_gated=3)
    enc = ROBOT.to_actuation([1.0, 0.3, 0.8, 1.0, 10.0])
    pos, d = shape_tip_pose(ROBOT, enc, np.zeros(4))
    for _ in range(10):
        est.step(np.concatenate([pos, d]), enc)
    x_before = est.x.copy()
    bad = np.concatenate([pos + [20.0, 0, 0], d])
    est.step(bad, enc)
    assert est.last_update_status == "outlier-gated"
    assert est.mahalanobis > 10
    np.testing.assert_allclose(est.x, x_before, atol=1e-9)
    est.step(np.concatenate([pos, d]), enc)
    assert est.last_update_status == "ok"
    statuses = []
    for _ in range(4):  # a persistent jump is taken after max_gated rejections
        est.step(bad, enc)
        statuses.append(est.last_update_status)
    assert statuses == ["outlier-gated"] * 3 + ["accepted-after-gating"]


def test_outliers_from_the_sensors_do_not_spoil_the_estimate():
    sensors = Sensors(SensorParams(outlier_prob=0.1, dropout_prob=0.1), rng=2)
    link = SimLink(ROBOT, sensors=sensors, rng=4)
    est = ShapeEstimator(ROBOT)
    link.open()
    target = ROBOT.to_actuation([1.2, 0.8, 1.0, -2.0, 20.0])
    statuses = set()
    for _ in range(80):
        link.send(target)
        fb = link.receive()
        z = None if fb.tip_position is None else np.concatenate([fb.tip_position, fb.tip_direction])
        est.step(z, fb.encoders)
        statuses.add(est.last_update_status)
    assert {"missing", "outlier-gated", "ok"} <= statuses
    true = link.plant.backbone(S6)
    assert np.linalg.norm(est.backbone(S6) - true, axis=1).mean() < 0.012 * ROBOT.total_length


def test_bad_arguments():
    with pytest.raises(ValueError, match="Q must be symmetric positive definite"):
        ShapeEstimator(ROBOT, Q=-np.eye(4))
    msg = r"R must be a finite \(6, 6\) matrix or \(6,\) diagonal, got shape \(5,\)"
    with pytest.raises(ValueError, match=msg):
        ShapeEstimator(ROBOT, R=np.ones(5))
    with pytest.raises(ValueError, match=r"gate must be a probability in \(0, 1\) or None, got 1.5"):
        ShapeEstimator(ROBOT, gate=1.5)
    est = ShapeEstimator(ROBOT)
    with pytest.raises(ValueError, match="measurement must be 6 finite numbers"):
        est.update(np.full(6, np.nan), np.zeros(5))


def test_covariance_stays_symmetric_positive_definite():
    est = ShapeEstimator(ROBOT)
    for _ in range(5):
        est.step(None, np.zeros(5))
    np.testing.assert_allclose(est.P, 0.1 * np.eye(4) + 5 * PAPER_Q, atol=1e-12)
    # Round-off that makes P indefinite is repaired by lifting the eigenvalues.
    bad = np.diag([1.0, 1.0, 1.0, -1e-15])
    fixed = est._keep_positive(bad)
    np.testing.assert_allclose(fixed, np.diag([1.0, 1.0, 1.0, 1e-12]), atol=1e-15)
    np.linalg.cholesky(fixed)
