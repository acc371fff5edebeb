"""The shape UKF takes its model: a user-written EstimatorModel runs through it, a model that lacks a
member is refused, and both built-in models are EstimatorModels."""

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.estimation.csvlog import LogChunk
from tdcr_planner.estimation.offline import estimate_chunks

ROBOT = tp.Robot.default()
OFFSET = np.array([2.0, -1.0, 3.0])  # mm
S = np.array([40.0, 120.0, ROBOT.total_length])


class BaseOffsetModel:
    """A user's model: the constant-curvature body of the encoders, shifted by an unknown base offset
    ``d`` (3,) mm (a robot mounted off its nominal base), ``d`` a random walk."""

    dim_x = 3
    state_names = ("dx", "dy", "dz")
    forgets_start = True

    def __init__(self, robot):
        self.robot = robot
        self.x0, self.P0 = np.zeros(3), 25.0 * np.eye(3)
        self.Q, self.R = 1e-4 * np.eye(3), np.array([0.09] * 3 + [1e-5] * 3)

    def transition(self, x, P, Q):
        return x, P + Q

    def measure(self, encoders, states):
        q = self.robot.to_configuration(np.asarray(encoders, dtype=float))
        direction = np.broadcast_to(self.robot.tip_direction(q), states.shape)
        return np.concatenate([self.robot.tip_position(q) + states, direction], axis=1)

    def body_points(self, encoders, states, s):
        q = self.robot.to_configuration(np.asarray(encoders, dtype=float))
        return self.robot.body_points(q, s) + states[:, None, :]

    def parameters(self, encoders, states):
        return np.array(states, dtype=float)


def _sequence(n, seed=0):
    """Encoders moving through the workspace and noisy tip poses of the offset body."""
    rng = np.random.default_rng(seed)
    q0, q1 = np.array([0.4, 0.5, 0.3, -1.0, 5.0]), np.array([1.3, 1.5, 1.1, 0.5, 40.0])
    encoders, z = [], []
    for k in range(n):
        q = q0 + (q1 - q0) * k / (n - 1)
        encoders.append(ROBOT.to_actuation(q))
        tip = ROBOT.tip_position(q) + OFFSET + rng.normal(0, 0.3, 3)
        z.append(np.concatenate([tip, ROBOT.tip_direction(q)]))
    return np.array(encoders), np.array(z)


def test_a_user_written_model_runs_through_the_one_filter():
    model = BaseOffsetModel(ROBOT)
    assert isinstance(model, tp.EstimatorModel)
    est = tp.ShapeEstimator(ROBOT, model=model)
    assert est.model is model and est.dim_x == 3 and est.state_names == ("dx", "dy", "dz")
    np.testing.assert_array_equal(est.P, model.P0)  # the model's defaults are the filter's
    encoders, z = _sequence(60)
    for enc, zk in zip(encoders, z, strict=True):
        est.step(zk, enc)
    np.testing.assert_allclose(est.x, OFFSET, atol=0.3)
    np.testing.assert_array_equal(est.shape_parameters, est.x)
    q = ROBOT.to_configuration(encoders[-1])
    np.testing.assert_allclose(est.backbone(S), ROBOT.body_points(q, S) + est.x, atol=1e-12)
    np.testing.assert_allclose(est.tip_pose()[0], ROBOT.tip_position(q) + est.x, atol=1e-12)
    # the filter's own arguments replace the model's defaults
    assert np.array_equal(tp.ShapeEstimator(ROBOT, P0=np.ones(3), model=model).P, np.eye(3))


def test_a_user_written_model_is_filtered_in_lanes_as_serially():
    encoders, z = _sequence(48, seed=1)
    z[5] = np.nan  # a missing measurement
    chunk = LogChunk(line=np.arange(48), t=0.04 * np.arange(48), encoders=encoders, z=z, problems=[])
    est = tp.ShapeEstimator(ROBOT, model=BaseOffsetModel(ROBOT))
    lanes = np.concatenate([b.numbers for b in estimate_chunks(ROBOT, [chunk], S, est, lane_rows=16,
                                                               burn_in=8)])
    serial = tp.ShapeEstimator(ROBOT, model=BaseOffsetModel(ROBOT))
    for k in range(48):
        serial.step(None if k == 5 else z[k], encoders[k])
        np.testing.assert_allclose(lanes[k, :3], serial.shape_parameters, atol=1e-6)
        np.testing.assert_allclose(lanes[k, 3:12], serial.backbone(S).ravel(), atol=1e-6)


def test_a_model_without_a_required_member_is_refused_naming_it():
    members = {k: v for k, v in vars(BaseOffsetModel).items() if k != "measure"}
    model = type("NoMeasure", (), members)(ROBOT)
    assert not isinstance(model, tp.EstimatorModel)
    with pytest.raises(TypeError, match=r"model NoMeasure is not an EstimatorModel: it lacks measure \("):
        tp.ShapeEstimator(ROBOT, model=model)

    class NoNoise:
        dim_x, state_names, forgets_start = 3, ("a", "b", "c"), True
        x0, P0 = np.zeros(3), np.eye(3)

    with pytest.raises(TypeError, match=r"lacks Q, R, transition, measure, body_points, parameters \("):
        tp.ShapeEstimator(ROBOT, model=NoNoise())


def test_a_model_with_a_bad_state_size_is_refused():
    model = BaseOffsetModel(ROBOT)
    model.dim_x = 0
    with pytest.raises(tp.InputError, match="BaseOffsetModel: dim_x must be a positive integer, got 0"):
        tp.ShapeEstimator(ROBOT, model=model)
    model = BaseOffsetModel(ROBOT)
    model.x0 = np.zeros(4)
    with pytest.raises(tp.InputError, match=r"x0 must have the model's dim_x = 3 numbers, got shape \(4,\)"):
        tp.ShapeEstimator(ROBOT, model=model)


def test_the_built_in_models_are_estimator_models():
    est = tp.ShapeEstimator(ROBOT)
    assert type(est.model) is tp.VariableCurvatureModel and isinstance(est.model, tp.EstimatorModel)
    assert est.dim_x == 4 and est.state_names == ("eta1", "sigma1", "eta2", "sigma2") and est.forgets_start
    rng = np.random.default_rng(0)
    shape_model = tp.ShapeModel(degree=1, ridge=0.01, feature_mean=np.zeros(6), feature_scale=np.ones(6),
                                intercept=np.zeros(12), coefficients=rng.normal(0, 0.02, (6, 12)), decay=0.9,
                                P0=1e-3 * np.eye(12), Q=1.9e-4 * np.eye(12),
                                R=np.array([0.3] * 3 + [3e-5] * 3))
    cal = tp.CalibratedEstimator(ROBOT, shape_model)
    assert type(cal.model) is tp.CalibratedModel and isinstance(cal.model, tp.EstimatorModel)
    assert cal.model.shape_model is shape_model and cal.dim_x == 17 and not cal.forgets_start
    # the calibrated estimator is the one filter with that model: it overrides nothing but __init__
    assert isinstance(cal, tp.ShapeEstimator)
    assert {k for k, v in vars(tp.CalibratedEstimator).items() if callable(v)} == {"__init__"}
