"""The simulated friction robot."""

from pathlib import Path

import numpy as np
import pytest

from tdcr_planner.errors import ConfigError
from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.plant import FrictionPlant, PlantParams

ROBOT = Robot.default()
S6 = np.arange(1, 7) * ROBOT.total_length / 6


def _settle(plant, q_a, steps=150):
    for _ in range(steps):
        plant.step(q_a, 0.04)


def test_straight_is_straight():
    plant = FrictionPlant(ROBOT, rng=0, q_a0=[0, 0, 0, 0, 20.0])
    s = [0.0, 40.0, ROBOT.total_length]
    np.testing.assert_allclose(plant.backbone(s), [[0, 0, 160.0], [0, 0, 200.0], [0, 0, 160 + 165.0]],
                               atol=1e-12)
    pos, d = plant.tip_pose()
    np.testing.assert_allclose(d, [0, 0, 1], atol=1e-15)
    assert plant.joint_bending.shape == (2, 21, 2)


def test_frictionless_plant_is_constant_curvature():
    params = PlantParams(friction_coefficient=0.0, wrap_per_vertebra=0.0, tendon_stiffness=1e12,
                         twist=0.0, stiffness_spread=0.0, vertebra_mass_g=0.0)
    q = np.array([1.2, 0.4, 0.8, -1.9, 30.0])
    plant = FrictionPlant(ROBOT, params, q_a0=ROBOT.to_actuation(q))
    # 21 joints per segment: the polygon's vertices lie on the arc's chord polygon (sub-mm).
    err = np.linalg.norm(plant.backbone(S6) - ROBOT.body_points(q, S6), axis=1)
    assert err.max() < 0.5
    np.testing.assert_allclose(plant.tip_pose()[1], ROBOT.tip_direction(q), atol=1e-9)


def test_default_plant_differs_from_constant_curvature_by_a_few_percent():
    plant = FrictionPlant(ROBOT, rng=1)
    q = np.array([1.2, 0.4, 1.0, -1.9, 30.0])
    _settle(plant, ROBOT.to_actuation(q))
    tip_err = np.linalg.norm(plant.tip_pose()[0] - ROBOT.tip_position(q))
    assert 0.01 * ROBOT.total_length < tip_err < 0.08 * ROBOT.total_length


def test_hysteresis_loading_and_unloading_differ():
    q = np.array([0.9, 0.0, 0.0, 0.0, 0.0])
    qa = ROBOT.to_actuation(q)
    loading = FrictionPlant(ROBOT, rng=2)
    _settle(loading, qa)
    unloading = FrictionPlant(ROBOT, rng=2, q_a0=ROBOT.to_actuation([1.5, 0.0, 0.0, 0.0, 0.0]))
    _settle(unloading, qa)
    np.testing.assert_allclose(loading.encoders(), unloading.encoders())
    assert loading.friction_state[0] == pytest.approx(1.0)  # never reversed
    assert unloading.friction_state[0] < -0.99  # 3 mm of release: exp(-6) of loading left
    gap = np.linalg.norm(loading.tip_pose()[0] - unloading.tip_pose()[0])
    assert gap > 1.0
    # Loading: curvature decays distally; unloading: it grows.
    bend_load = np.hypot(*loading.joint_bending[0].T)
    bend_unload = np.hypot(*unloading.joint_bending[0].T)
    assert bend_load[0] > bend_load[-1]
    assert bend_unload[0] < bend_unload[-1]


def test_rate_limit_and_limits():
    plant = FrictionPlant(ROBOT, rng=0)
    plant.step([-5.0, 0, 0, 0, 0], 0.04)
    np.testing.assert_allclose(plant.q_a, [-0.8, 0, 0, 0, 0])  # 20 mm/s for 40 ms
    assert not plant.limit_hit
    plant.step([-50.0, 0, 0, 0, 100.0], 10.0)
    assert plant.limit_hit
    np.testing.assert_allclose(plant.q_a, [-ROBOT.tendon_max, 0, 0, 0, ROBOT.z_max])


def test_deterministic_for_a_seed():
    qa = ROBOT.to_actuation([1.0, 1.0, 0.7, 2.0, 10.0])
    a, b, c = (FrictionPlant(ROBOT, rng=seed) for seed in (7, 7, 8))
    for p in (a, b, c):
        _settle(p, qa, 40)
    np.testing.assert_array_equal(a.backbone(S6), b.backbone(S6))
    assert np.abs(a.backbone(S6) - c.backbone(S6)).max() > 1e-6


def test_backbone_is_continuous_with_unit_speed():
    plant = FrictionPlant(ROBOT, rng=0, q_a0=ROBOT.to_actuation([1.3, 2.0, 1.1, -1.0, 5.0]))
    s = np.linspace(0, ROBOT.total_length, 2001)
    steps = np.linalg.norm(np.diff(plant.backbone(s), axis=0), axis=1)
    # A polygon parametrised by arc length: pieces have unit speed, only a step
    # across a joint is a (slightly shorter) chord.
    ds = s[1] - s[0]
    assert np.all(steps <= ds * (1 + 1e-12)) and np.all(steps > ds * (1 - 1e-3))
    assert np.mean(np.abs(steps - ds) < 1e-9) > 0.9


def test_gravity_bends_a_horizontal_robot_down():
    params = PlantParams(vertebra_mass_g=0.05)
    qa = ROBOT.to_actuation([1.5, 0.0, 0.0, 0.0, 0.0])
    heavy = FrictionPlant(ROBOT, params, rng=0, q_a0=qa)
    light = FrictionPlant(ROBOT, rng=0, q_a0=qa)
    assert heavy.tip_pose()[0][2] < light.tip_pose()[0][2] - 0.5


def test_params_from_robot_table():
    robot = Robot(plant={"friction_coefficient": 0.2, "vertebrae_per_segment": 10})
    params = PlantParams.from_robot(robot)
    assert params.friction_coefficient == 0.2 and params.vertebrae_per_segment == 10
    assert params.twist == PlantParams().twist
    with pytest.raises(ConfigError, match=r"<default> \[plant\]: unknown key 'mu'"):
        PlantParams.from_robot(Robot(plant={"mu": 0.2}))
    with pytest.raises(ConfigError, match=r"friction_coefficient = -0.1 is out of range \(allowed: \[0, 2\]"):
        PlantParams.from_dict({"friction_coefficient": -0.1})
    with pytest.raises(ConfigError, match=r"vertebrae_per_segment = 2.5 is not an integer"):
        PlantParams.from_dict({"vertebrae_per_segment": 2.5})
    with pytest.raises(ConfigError, match=r"tendon_stiffness must be a number in \(0, 1e\+09\] N, got 'x'"):
        PlantParams.from_dict({"tendon_stiffness": "x"})


def test_bad_commands():
    plant = FrictionPlant(ROBOT, rng=0)
    with pytest.raises(ValueError, match="actuation command must be 5 finite numbers"):
        plant.step([0, 0, 0, np.nan, 0], 0.04)
    with pytest.raises(ValueError, match="dt must be > 0, got 0"):
        plant.step(np.zeros(5), 0)


def test_plant_table_from_a_robot_file(tmp_path):
    text = (Path(__file__).resolve().parents[1] / "examples" / "robot.toml").read_text()
    good = tmp_path / "good.toml"
    good.write_text(text + "\n[plant]\nfriction_coefficient = 0.1\ntwist = 0.0\n")
    plant = FrictionPlant(Robot.from_toml(good), rng=0)
    assert plant.params.friction_coefficient == 0.1 and plant.params.twist == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "\n[plant]\njoint_stiffness = 0\n")
    msg = rf"{bad} \[plant\]: joint_stiffness = 0 is out of range \(allowed: \(0, 1e\+06\] N mm/rad\)"
    with pytest.raises(ConfigError, match=msg):
        FrictionPlant(Robot.from_toml(bad))
