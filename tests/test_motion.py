"""Moving obstacles in scene files: each motion's offset over time, its exact box, bad tables."""

import tomllib

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.errors import ConfigError
from tdcr_planner.world.motion import LinearMotion, PeriodicMotion, WaypointMotion, motion_from_dict
from tdcr_planner.world.scene import Scene

HEAD = 'format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n'


def _scene(motion: str, shape: str = 'type = "sphere"\ncenter = [40.0, -30.0, 250.0]\nradius = 8.0') -> Scene:
    return Scene.from_dict(tomllib.loads(f"{HEAD}[[obstacle]]\n{shape}\n[obstacle.motion]\n{motion}\n"))


def test_linear_motion_starts_stops_and_holds():
    scene = _scene('type = "linear"\nvelocity = [0.0, 12.0, 0.0]\nstart_s = 1.5\nstop_s = 6.0')
    y = [scene.at(t).obstacles[0].position[1] for t in (0.0, 1.5, 2.5, 6.0, 60.0)]
    np.testing.assert_allclose(y, [-30.0, -30.0, -18.0, 24.0, 24.0])
    assert scene.moving.tolist() == [True]
    assert scene.at(2.5).moving.tolist() == [False]  # a scene at a time is still


def test_linear_motion_defaults_move_from_zero_forever():
    m = LinearMotion(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(m.offset(np.array([-1.0, 0.0, 1e4]))[:, 0], [0.0, 0.0, 1e4])


def test_waypoints_interpolate_and_hold_after_the_last():
    m = WaypointMotion(np.array([1.0, 3.0]), np.array([[0.0, 0.0, 0.0], [10.0, -4.0, 2.0]]))
    np.testing.assert_allclose(m.offset(0.0), [0.0, 0.0, 0.0])  # held at the first before it
    np.testing.assert_allclose(m.offset(2.0), [5.0, -2.0, 1.0])
    np.testing.assert_allclose(m.offset(99.0), [10.0, -4.0, 2.0])


def test_periodic_motion_is_a_sinusoid_with_its_phase():
    m = PeriodicMotion(np.array([0.0, 0.0, 5.0]), period_s=4.0, phase_deg=90.0)
    z = m.offset(np.array([0.0, 1.0, 2.0, 4.0]))[:, 2]
    np.testing.assert_allclose(z, [5.0, 0.0, -5.0, 5.0], atol=1e-12)
    assert m.max_speed() == pytest.approx(2 * np.pi / 4.0 * 5.0)


@pytest.mark.parametrize("motion", [
    LinearMotion(np.array([3.0, -2.0, 1.0]), start_s=0.5, stop_s=2.0),
    WaypointMotion(np.array([0.2, 0.7, 1.1, 2.5]),
                   np.array([[0, 0, 0], [4, -3, 1], [-2, 5, 0], [1, 1, 1.0]])),
    PeriodicMotion(np.array([4.0, -1.0, 2.0]), period_s=1.3, phase_deg=-40.0),
])
def test_box_is_the_exact_range_of_the_offset(motion):
    rng = np.random.default_rng(0)
    t0 = rng.uniform(-0.5, 3.0, 200)
    t1 = t0 + rng.uniform(0.0, 2.0, 200)
    lo, hi = motion.box(t0, t1)
    dense = motion.offset(t0[:, None] + (t1 - t0)[:, None] * np.linspace(0.0, 1.0, 2001))  # (200, 2001, 3)
    assert np.all(dense >= lo[:, None] - 1e-9) and np.all(dense <= hi[:, None] + 1e-9)
    np.testing.assert_allclose(dense.min(axis=1), lo, atol=5e-3)  # and no wider than it
    np.testing.assert_allclose(dense.max(axis=1), hi, atol=5e-3)


def test_a_scene_with_motion_writes_and_reads_back_the_same_motion():
    scene = _scene('type = "waypoints"\ntimes_s = [1.0, 2.0]\noffsets = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]',
                   'type = "capsule"\nposition = [0.0, -50.0, 200.0]\nradius = 3.0\nlength = 10.0')
    back = Scene.from_dict(tomllib.loads(scene.to_toml()))
    for t in (0.0, 1.5, 9.0):
        np.testing.assert_array_equal(back.at(t).obstacles[0].position, scene.at(t).obstacles[0].position)
    assert back.obstacles[0].to_dict() == scene.obstacles[0].to_dict()


def test_a_moved_obstacle_keeps_its_shape_and_clearance_moves_with_it():
    robot = tp.load_robot()
    scene = _scene('type = "linear"\nvelocity = [0.0, 0.0, -10.0]',
                   'type = "box"\nposition = [0.0, 0.0, 330.0]\nsize = [20.0, 20.0, 4.0]')
    q = np.zeros(5)
    gaps = [float(scene.at(t).clearance_of(robot, q).minimum) for t in (0.0, 1.0)]
    assert gaps[0] - gaps[1] == pytest.approx(10.0, abs=1e-6)


def test_static_scenes_are_unchanged():
    scene = tp.load_scene("case3")
    assert not scene.moving.any() and scene.at(5.0) is scene
    assert "motion" not in scene.to_toml()


@pytest.mark.parametrize("motion, needle", [
    ('type = "orbit"', "type must be one of"),
    ('velocity = [0.0, 1.0, 0.0]', "type"),
    ('type = "linear"', "velocity"),
    ('type = "linear"\nvelocity = [0.0, 1.0]', "velocity"),
    ('type = "linear"\nvelocity = [0.0, 1e9, 0.0]', "velocity"),
    ('type = "linear"\nvelocity = [0.0, 1.0, 0.0]\nstart_s = 3.0\nstop_s = 2.0', "stop_s"),
    ('type = "linear"\nvelocity = [0.0, 1.0, 0.0]\nstart_s = -1.0', "start_s"),
    ('type = "linear"\nvelocity = [0.0, 1.0, 0.0]\nspeed = 3.0', "unknown key 'speed'"),
    ('type = "waypoints"\ntimes_s = [1.0, 2.0]\noffsets = [[0.0, 0.0, 0.0]]', "offsets"),
    ('type = "waypoints"\ntimes_s = [2.0, 1.0]\noffsets = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]', "increasing"),
    ('type = "waypoints"\ntimes_s = [1.0]\noffsets = [[0.0, 0.0]]', "offsets[0]"),
    ('type = "waypoints"\noffsets = [[0.0, 0.0, 0.0]]', "times_s"),
    ('type = "periodic"\namplitude = [0.0, 0.0, 1.0]\nperiod_s = 0.0', "period_s"),
    ('type = "periodic"\namplitude = [0.0, 0.0, 1.0]', "period_s"),
    ('type = "periodic"\namplitude = [0.0, 0.0, 1.0]\nperiod_s = 2.0\nphase_deg = 1000.0', "phase_deg"),
])
def test_bad_motion_tables_are_refused_naming_the_field(motion, needle):
    with pytest.raises(ConfigError, match="obstacle\\[0\\] motion") as err:
        _scene(motion)
    assert needle in str(err.value)


def test_motion_must_be_a_table():
    with pytest.raises(ConfigError, match="motion"):
        motion_from_dict(3.0, "scene obstacle[0] motion")
