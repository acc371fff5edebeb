"""Simulated sensors."""

import numpy as np
import pytest

from tdcr_planner.link.base import STATUS_LIMIT, STATUS_SENSOR_INVALID
from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import SensorParams, Sensors

ROBOT = Robot.default()


@pytest.fixture
def plant():
    return FrictionPlant(ROBOT, rng=0, q_a0=ROBOT.to_actuation([1.0, 0.5, 0.8, -1.0, 10.0]))


def test_noise_statistics(plant):
    sensors = Sensors(rng=1)
    tip, d = plant.tip_pose()
    samples = [sensors.measure(plant, 0.0) for _ in range(4000)]
    pos = np.array([f.tip_position for f in samples])
    dirs = np.array([f.tip_direction for f in samples])
    assert np.std(pos - tip, axis=0) == pytest.approx([0.5, 0.5, 0.5], rel=0.06)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    angle = np.arccos(np.clip(dirs @ d, -1, 1))
    # Two normal axes with sigma 0.005 rad each: the angle is Rayleigh, rms = sqrt(2) sigma.
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(0.005 * np.sqrt(2), rel=0.06)
    assert all(f.status == 0 for f in samples)


def test_encoder_quantisation(plant):
    plant.q_a = np.array([0.12345, -1.00049, 2.0, 0.0, 3.33333])
    f = Sensors(SensorParams(encoder_resolution_mm=0.01), rng=0).measure(plant, 1.5)
    np.testing.assert_allclose(f.encoders, [0.12, -1.0, 2.0, 0.0, 3.33], atol=1e-12)
    assert f.t == 1.5


def test_dropouts_and_outliers(plant):
    sensors = Sensors(SensorParams(dropout_prob=0.2, outlier_prob=0.1, outlier_mm=20.0), rng=3)
    tip = plant.tip_pose()[0]
    samples = [sensors.measure(plant, 0.0) for _ in range(2000)]
    dropped = [f for f in samples if f.tip_position is None]
    assert len(dropped) / 2000 == pytest.approx(0.2, abs=0.03)
    assert all(f.tip_direction is None and f.status & STATUS_SENSOR_INVALID for f in dropped)
    err = np.array([np.linalg.norm(f.tip_position - tip) for f in samples if f.tip_position is not None])
    assert np.mean(err > 10) == pytest.approx(0.1, abs=0.025)


def test_limit_status(plant):
    plant.step([-50.0, 0, 0, 0, 0], 0.04)
    assert Sensors(rng=0).measure(plant, 0.0).status & STATUS_LIMIT


def test_same_seed_same_measurements(plant):
    a = [Sensors(rng=5).measure(plant, 0.0).tip_position for _ in range(1)]
    b = [Sensors(rng=5).measure(plant, 0.0).tip_position for _ in range(1)]
    np.testing.assert_array_equal(a, b)


def test_bad_params():
    with pytest.raises(ValueError, match=r"SensorParams.dropout_prob must be in \[0, 1\], got 1.5"):
        SensorParams(dropout_prob=1.5)
    with pytest.raises(ValueError, match="SensorParams.mocap_sigma_mm must be a finite number >= 0, got -1"):
        SensorParams(mocap_sigma_mm=-1)


def test_a_late_tracker_delivers_each_pose_later_with_its_own_stamp(plant):
    # 80 ms of latency at 25 Hz: each feedback carries the pose of two samples before, stamped then.
    now, late = Sensors(rng=4), Sensors(SensorParams(mocap_latency_s=0.08), rng=4)
    poses, delivered = [], []
    for k in range(6):
        plant.step(plant.q_a + 0.2, 0.04)
        poses.append(now.measure(plant, 0.04 * k))
        delivered.append(late.measure(plant, 0.04 * k))
    assert all(f.tip_position is None and f.status & STATUS_SENSOR_INVALID for f in delivered[:2])
    for k in range(2, 6):
        np.testing.assert_array_equal(delivered[k].tip_position, poses[k - 2].tip_position)
        np.testing.assert_array_equal(delivered[k].encoders, poses[k].encoders)
        assert delivered[k].tip_t == pytest.approx(0.04 * (k - 2))
        assert delivered[k].t == pytest.approx(0.04 * k)
    assert poses[-1].tip_t is None
    with pytest.raises(ValueError, match=r"SensorParams.mocap_latency_s must be in \[0, 10\] s, got -0.1"):
        SensorParams(mocap_latency_s=-0.1)


def test_a_late_trackers_dropout_is_no_pose_and_reset_forgets_the_samples(plant):
    # A sample the tracker lost is a feedback without a pose when it falls due, not the previous
    # pose again; reset() (a new session) forgets the samples not yet delivered.
    late = Sensors(SensorParams(mocap_latency_s=0.04, dropout_prob=0.5), rng=7)
    fbs = [late.measure(plant, 0.04 * k) for k in range(40)]
    stamps = [f.tip_t for f in fbs if f.tip_position is not None]
    assert 5 < len(stamps) < 35 and len(set(stamps)) == len(stamps)  # each pose delivered once
    late.reset()
    assert late.measure(plant, 10.0).tip_position is None  # nothing from before the reset


def test_sim_link_cycle():
    from tdcr_planner.link.base import LinkError
    from tdcr_planner.link.sim import SimLink

    link = SimLink(ROBOT, rng=0)
    with pytest.raises(LinkError, match=r"receive\(\) before open\(\)"):
        link.receive()
    first = link.open()
    assert first.t == 0.0 and first.ack_seq == -1
    np.testing.assert_allclose(first.encoders, [0, 0, 0, 0, ROBOT.z_min], atol=1e-12)
    link.send([-2.0, 0, 0, 0, 10.0])
    fb = link.receive()
    assert fb.t == pytest.approx(0.04) and fb.ack_seq == 0
    np.testing.assert_allclose(fb.encoders, [-0.8, 0, 0, 0, 0.8], atol=1e-12)  # 20 mm/s for 40 ms
    truth = link.truth().backbone
    assert truth.shape == (41, 3)
    np.testing.assert_allclose(truth, link.plant.backbone(ROBOT.backbone_arc_lengths(20)))
    # Same seed, same run.
    other = SimLink(ROBOT, rng=0)
    other.open()
    other.send([-2.0, 0, 0, 0, 10.0])
    np.testing.assert_array_equal(other.receive().tip_position, fb.tip_position)
