"""A world that moves: the certificate among moving obstacles, tracking, replanning in the loop."""

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.replan import Answer, Replanner, ReplanRequest, ReplanSettings, _remainders
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.planning.certify import certify_moving
from tdcr_planner.world.motion import LinearMotion, PeriodicMotion
from tdcr_planner.world.obstacles import Box, Sphere
from tdcr_planner.world.scene import Scene
from tdcr_planner.world.tracking import (
    ObstaclePredictor,
    ObstacleReport,
    ScheduledBalls,
    SimulatedTracker,
    as_tracker,
)

PLAN = "tests/data/case3_plan_seed1.json"


@pytest.fixture(scope="module")
def plan():
    return tp.Plan.load(PLAN)


def _crossing(plan, fraction=0.6, radius=11.0, speed=25.0):
    """case 3 plus a sphere that crosses the reference's tip path where the robot is at ``fraction`` of
    its motion, moving horizontally across the path at ``speed`` mm/s for 7 s, then still."""
    ref = Reference.from_plan(plan, 0.04)
    k = int(fraction * ref.motion_cycles)
    tc, p = k * 0.04, ref.tip[k]
    across = np.cross(ref.tip[k + 1] - ref.tip[k - 1], [0.0, 0.0, 1.0])
    v = speed * across / np.linalg.norm(across)
    mover = Sphere(p - 2.0 * v, radius=radius, motion=LinearMotion(v, start_s=tc - 2.0, stop_s=tc + 5.0))
    return replace(plan.scene, obstacles=plan.scene.obstacles + (mover,))


# ------------------------------------------------------------------ the certificate among moving obstacles
def test_certify_moving_bounds_the_gap_to_a_moving_sphere_from_below(robot):
    q = np.linspace([0.0, 0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0, 20.0], 41)
    times = np.linspace(0.0, 4.0, 41)
    scene = Scene(obstacles=[Sphere(np.array([-60.0, 0.0, 250.0]), radius=5.0,
                                    motion=LinearMotion(np.array([20.0, 0.0, 0.0])))])
    res = certify_moving(robot, ScheduledBalls(scene), [(q, times), (q, times + 3.0)], tolerance_mm=0.05)
    t = np.linspace(0.0, 4.0, 801)
    qq = np.column_stack([np.interp(t, times, q[:, i]) for i in range(5)])
    for g, shift in enumerate((0.0, 3.0)):
        dense = min(float(scene.at(ti + shift).clearance_of(robot, qi).minimum)
                    for ti, qi in zip(t, qq, strict=True))
        assert res.min_clearance_mm[g] <= dense + 1e-9
        assert res.min_clearance_mm[g] >= dense - 0.5  # and close to it
    assert res.obstacle.tolist() == [0, 0]


def test_certify_moving_of_a_still_obstacle_agrees_with_certify(robot):
    q = np.linspace([0.1, 0.3, 0.2, -0.4, 5.0], [0.6, 0.9, 0.5, 0.2, 25.0], 21)
    still = Sphere(np.array([40.0, 30.0, 260.0]), radius=6.0)
    scene = Scene(obstacles=[replace(still, motion=LinearMotion(np.zeros(3)))])
    moving = certify_moving(robot, ScheduledBalls(scene), [(q, np.linspace(0.0, 2.0, 21))])
    static = tp.certify(robot, Scene(obstacles=[still]), q)
    assert moving.min_clearance_mm[0] == pytest.approx(static.min_clearance_mm, abs=0.1)


def test_a_wait_is_a_held_configuration_and_the_obstacle_passes(robot):
    """The straight robot held for 2 s while a sphere passes at 20 mm/s, 40 mm off: the minimum is
    at the end, when the sphere is nearest."""
    q = np.zeros((2, 5))
    scene = Scene(obstacles=[Sphere(np.array([-60.0, 0.0, 250.0]), radius=5.0,
                                    motion=LinearMotion(np.array([20.0, 0.0, 0.0])))])
    res = certify_moving(robot, ScheduledBalls(scene), [(q, [0.0, 2.0])])
    expected = 20.0 - 5.0 - 0.5 * robot.outer_diameter
    assert res.min_clearance_mm[0] == pytest.approx(expected, abs=0.06)
    assert res.time_s[0] == pytest.approx(2.0, abs=0.01)


def test_bad_times_are_refused(robot):
    with pytest.raises(tp.InputError, match="time per configuration"):
        certify_moving(robot, ScheduledBalls(Scene(obstacles=[Sphere(np.zeros(3), radius=1.0,
                                                                     motion=LinearMotion(np.ones(3)))])),
                       [(np.zeros((3, 5)), [0.0, 2.0, 1.0])])


# ------------------------------------------------------------------ tracking and prediction
def test_the_predictor_finds_the_velocity_and_its_balls_hold_the_truth():
    scene = Scene(obstacles=[Sphere(np.array([0.0, 0.0, 200.0]), radius=5.0,
                                    motion=LinearMotion(np.array([0.0, 15.0, 0.0]))),
                             Box(np.array([50.0, 0.0, 200.0]), size=np.ones(3) * 5)])
    tracker = as_tracker(SimulatedTracker(scene, latency_s=0.04, noise_mm=0.5, seed=3), 2)
    pred = ObstaclePredictor(scene.at(0.0).centers.tolist() + [[50.0, 0.0, 200.0]])
    for k in range(50):
        pred.update(tracker(k * 0.04))
    np.testing.assert_allclose(pred.velocity[0], [0.0, 15.0, 0.0], atol=2.0)
    np.testing.assert_array_equal(pred.velocity[1], 0.0)  # the box is still, and so predicted
    t0 = np.linspace(2.0, 3.5, 20)
    centres, radii = pred.balls(t0, t0 + 0.2)
    for ta, c, r in zip(t0, centres, radii, strict=True):
        for t in np.linspace(ta, ta + 0.2, 5):
            assert np.linalg.norm(scene.at(t).obstacles[0].position - c[0]) <= r[0]


def test_a_tracker_of_the_wrong_shape_or_from_the_future_is_refused():
    with pytest.raises(tp.InputError, match=r"shape \(2, 3\)"):
        as_tracker(lambda t: np.zeros((2, 3)), 3)(0.0)
    with pytest.raises(tp.InputError, match="future"):
        as_tracker(lambda t: ObstacleReport(np.zeros((1, 3)), t + 1.0), 1)(0.0)
    with pytest.raises(tp.InputError, match="callable"):
        as_tracker(3, 1)


# ------------------------------------------------------------------ replanning
@pytest.mark.parametrize("kind", ["wait 1.6 s", "retreat 0.8 s, wait 0.4 s"])
def test_a_spliced_remainder_keeps_the_actuation_continuous(plan, kind):
    ref = Reference.from_plan(plan, 0.04)
    indices = dict(_remainders(ref, 129, ReplanSettings()))[kind]
    new = ref.spliced(129, indices, len(indices) - (ref.cycles - 129))
    step = np.abs(np.diff(new.actuation, axis=0)).max()
    assert step <= np.abs(np.diff(ref.actuation, axis=0)).max() + 1e-12  # no jump where it joins
    np.testing.assert_array_equal(new.actuation[:130], ref.actuation[:130])
    np.testing.assert_array_equal(new.actuation[-1], ref.actuation[-1])  # still to the goal
    assert new.cycles > ref.cycles and new.motion_cycles - ref.motion_cycles == new.cycles - ref.cycles


def test_a_slow_planner_is_cut_off_at_its_deadline_while_the_loop_goes_on(plan):
    release = threading.Event()

    def slow(request, settings):
        release.wait(30.0)
        return Answer(0.0, -1, None)

    replanner = Replanner(ReplanSettings(deadline_ms=50.0, planner=slow), realtime=True)
    ref = Reference.from_plan(plan, 0.04)
    replanner.submit(ReplanRequest(0, 2, 0.08, 2, ref, plan.robot, None, 2.0, time.monotonic() + 0.05))
    assert replanner.outcome(1) is None  # not due yet
    while (out := replanner.outcome(2)) is None:  # due: returns once the deadline has passed
        time.sleep(0.005)
    assert out.answer is None and replanner.busy  # cut off; its thread still runs, no new request
    release.set()
    for _ in range(200):
        if not replanner.busy:
            break
        time.sleep(0.01)
    assert not replanner.busy
    replanner.close()


def test_an_answer_later_than_the_deadline_is_dropped_in_simulation(plan):
    def late(request, settings):
        time.sleep(0.08)
        return Answer(5.0, -1, None)

    replanner = Replanner(ReplanSettings(deadline_ms=20.0, planner=late), realtime=False)
    ref = Reference.from_plan(plan, 0.04)
    replanner.submit(ReplanRequest(0, 1, 0.04, 1, ref, plan.robot, None, 2.0, 0.0))
    out = replanner.outcome(1)
    assert out is not None and out.answer is None and out.latency_ms > 20.0


@pytest.mark.slow
def test_a_sphere_crossing_the_plan_makes_it_replan_and_stay_clear(plan, tmp_path):
    scene = _crossing(plan)
    run = tp.simulate(plan, scene, seed=0, log=tmp_path / "run.csv")
    s = run.summary().to_dict()
    assert s["result"] == "safe" and s["final_tip_error_mm"] < 2.0
    assert s["replans"] >= 1 and (s["replans_used"] >= 1 or s["replan_held_cycles"] > 0)
    assert s["min_true_clearance_mm"] >= scene.clearance  # kept the clearance throughout
    log = read_run_log(tmp_path / "run.csv")
    moved = np.hypot(log["obs_5_x"][-1] - log["obs_5_x"][0], log["obs_5_y"][-1] - log["obs_5_y"][0])
    assert moved > 100.0  # the tracked sphere's path is in the log
    assert log["remainders"][-1] == s["replans_used"]
    ref = Reference.from_plan(plan, 0.04)
    tracked = np.column_stack([log[f"ref_{a}"] for a in ("q11", "q12", "q21", "q22", "z_T")])
    assert np.abs(np.diff(tracked, axis=0)).max() <= np.abs(np.diff(ref.actuation, axis=0)).max() + 1e-9
    off = tp.SimulationSettings(replan=ReplanSettings(enabled=False))
    still = tp.simulate(plan, scene, seed=0, settings=off)
    assert still.summary().result == "collided"
    assert still.summary().to_dict()["replans"] == 0


@pytest.mark.slow
def test_a_breathing_obstacle_is_tracked_and_kept_clear(plan):
    """A periodic motion of a sphere near the path (small enough for the plan to stay certified):
    the run keeps clear, replanning only if needed, and the static plan is unchanged."""
    ref = Reference.from_plan(plan, 0.04)
    for fraction in (0.5, 0.3, 0.7):
        p = ref.tip[int(fraction * ref.motion_cycles)]
        out = p + 20.0 * np.array([p[0], p[1], 0.0]) / np.hypot(p[0], p[1])
        mover = Sphere(out, radius=5.0, motion=PeriodicMotion(np.array([0.0, 0.0, 3.0]), period_s=3.0))
        scene = replace(plan.scene, obstacles=plan.scene.obstacles + (mover,))
        if all(tp.certify(plan.robot, scene.at(t), plan.configurations).collision_free
               for t in (0.0, 0.75, 1.5, 2.25)):
            break
    else:
        pytest.fail("no place near the path keeps the plan certified")
    run = tp.simulate(plan, scene, seed=1)
    assert run.summary().result == "safe"


def test_a_still_scene_runs_as_before(plan):
    run = tp.simulate(plan, seed=0, settings=tp.SimulationSettings(max_cycles=5))
    assert run.replan is None and "replans" not in run.summary().to_dict()


@pytest.mark.slow
def test_an_mcap_recording_draws_a_moving_obstacle_where_it_was_tracked(plan, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    scene = _crossing(plan)
    short = tp.SimulationSettings(max_cycles=150)
    tp.simulate(plan, scene, seed=0, mcap=tmp_path / "run.mcap", settings=short)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        moving, still = [], []
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/tdcr/scene"]):
            for e in msg.entities:
                if e.id in ("obstacle/5", "obstacle/0"):
                    p = e.spheres[0].pose.position
                    (moving if e.id == "obstacle/5" else still).append([p.x, p.y, p.z])
    assert len(moving) >= 140 and len(still) < len(moving)  # the moving one every cycle
    assert 1e3 * np.linalg.norm(np.subtract(moving[-1], moving[0])) > 30.0
    np.testing.assert_allclose(still[0], still[-1])
