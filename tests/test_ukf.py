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


# A segment 2 passing through straight between two updates (a Cosserat run's encoders, mm).
_BEFORE = np.array([3.262, 4.375, 0.128, 0.022, 7.381])
_AFTER = np.array([3.332, 4.367, -0.158, -0.023, 7.534])
_PSI = np.array([-0.169, -0.034, 0.237, -0.307])


def test_the_state_is_carried_across_a_straight_crossing():
    est = ShapeEstimator(Robot.default())
    model = est.model
    x, P = model.carry(_BEFORE[None], _AFTER[None], _PSI[None], np.diag([1.0, 2, 3, 4])[None] + 0.1)
    assert x[0].tolist() == [-0.169, -0.034, -0.237, -0.307]  # eta2 flips, nothing else
    assert P[0, 2, 2] == 3.1 and P[0, 2, 0] == -0.1 and P[0, 1, 0] == 0.1
    # the same shape deviation: the tip moves about as the nominal one (1.1 mm), instead of 8 mm
    before = model.measure(_BEFORE, _PSI[None])[0, :3]
    carried = np.linalg.norm(model.measure(_AFTER, x)[0, :3] - before)
    kept = np.linalg.norm(model.measure(_AFTER, _PSI[None])[0, :3] - before)
    assert carried < 2.0 and kept > 4.0 * carried
    states = _PSI[None]
    assert model.carry(_BEFORE[None], _BEFORE[None] + 0.1, states, P)[0] is states  # no turn: as it was
    # the online filter carries before its update; the first encoders have nothing to carry from
    est.x = _PSI.copy()
    est.update(None, _BEFORE)
    assert est.x[2] == pytest.approx(0.237)
    est.update(None, _AFTER)
    assert est.x[2] == pytest.approx(-0.237)


def test_an_implausible_state_restarts_and_a_plausible_one_never_does():
    robot = Robot.default()
    enc = np.array([2.0, -1.0, 1.5, 0.5, 20.0])
    truth = np.array([0.05, -0.1, -0.1, 0.02])
    z = np.concatenate(shape_tip_pose(robot, enc, truth))
    est = ShapeEstimator(robot)
    est.x = np.array([-1.3, -3.3, -0.3, 0.0])  # the runaway: segment 1's azimuth drifting half a turn
    est.P = 1e-4 * np.eye(4)
    est.step(z, enc)
    assert est.restarts == 1 and est.model.plausible(est.x[None])[0]
    assert np.abs(est.x - truth).max() < 0.1
    assert est.mahalanobis > 3.0  # the measurement's distance from the filter as it was
    plausible = ShapeEstimator(robot)
    plausible.x, plausible.P = np.array([0.4, 1.5, -0.4, -1.5]), 1e-4 * np.eye(4)
    for _ in range(5):
        plausible.step(z, enc)
    assert plausible.restarts == 0
    never = ShapeEstimator(robot, restart=None)
    never.x, never.P = np.array([-1.3, -3.3, -0.3, 0.0]), 1e-4 * np.eye(4)
    never.step(z, enc)
    assert never.restarts == 0 and never.x[1] < -3.0
    for bad in (0.0, 1.5):
        with pytest.raises(Exception, match="restart must be a ratio in"):
            ShapeEstimator(robot, restart=bad)


def test_the_body_at_other_encoders_is_the_state_carried_there():
    # The update takes a late tip pose's encoders; the body is drawn at the current ones. Where a
    # segment passes through straight between the two, its azimuth turns by pi and eta's sign
    # with it: drawn uncarried, the deviation lands on the other side (5.7 mm here at eta1 0.05).
    robot = Robot.default()
    pose = np.array([0.06, 0.03, -1.0, -0.8, 15.0])  # segment 1 just before straight
    now = np.array([-0.06, -0.03, -1.0, -0.8, 15.0])  # just after
    est = ShapeEstimator(robot)
    est.update(None, pose)
    est.x = np.array([0.05, 0.0, 0.0, 0.0])
    s = np.linspace(0.0, robot.total_length, 11)
    moved = ShapeEstimator(robot)
    moved.update(None, pose)
    moved.x = est.x.copy()
    moved.update(None, now)  # the filter's own carry, as at the next update
    np.testing.assert_allclose(est.backbone(s, now), moved.backbone(s), atol=1e-9)
    np.testing.assert_allclose(est.body_sigma_points(s, now)[0], moved.backbone(s), atol=1e-9)
    np.testing.assert_allclose(est.tip_pose(now)[0], moved.tip_pose()[0], atol=1e-9)
    uncarried = est.model.body_points(now, est.x[None], s)[0]
    assert np.linalg.norm(uncarried - moved.backbone(s), axis=1).max() > 3.0
    np.testing.assert_allclose(est.states_at(est.x[None], pose[None], now[None])[0], moved.x)
    np.testing.assert_array_equal(est.x, [0.05, 0.0, 0.0, 0.0])  # the filter itself is not changed
