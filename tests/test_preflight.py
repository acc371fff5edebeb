"""The real body, not the model: gap lower bounds from the estimator's covariance, and the pre-flight."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import tdcr_planner as tp
from helpers import one_line_error, run_cli
from tdcr_planner.control import CONTROLLERS
from tdcr_planner.control.loop import (
    FIRST_LOOK_K_RATIO,
    ClosedLoop,
    StartNotClearWarning,
    junction_weight,
    sequential_k,
)
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link.sim import SimLink
from tdcr_planner.sim.sensors import SensorParams, Sensors

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"


@pytest.fixture(scope="module")
def plan():
    return tp.Plan.load(PLAN)


def _deformed_start_scene(plan: tp.Plan) -> tp.Scene:
    """One sphere that the friction robot's true body at the plan's start enters by 0.3 mm (seed 0),
    placed beyond it from the model's body, which it leaves certified clear (the whole motion)."""
    robot = plan.robot
    s = robot.backbone_arc_lengths(20)
    link = SimLink(robot, rng=0, q_a0=plan.actuations[0])
    link.open()
    true = link.true_body(s)[31]
    model = robot.body_points(robot.to_configuration(plan.actuations[0]), s)[31]
    away = (true - model) / np.linalg.norm(true - model)
    radius = 2.0
    centre = true + away * (radius + 0.5 * robot.outer_diameter - 0.3)
    return tp.Scene(centers=[centre], radii=[radius], clearance=2.0, name="deformed-start")


def test_spread_of_a_linear_function_is_its_linearised_variance(plan):
    est = tp.ShapeEstimator(plan.robot)
    est.P = np.diag([0.01, 0.02, 0.03, 0.04])
    A = np.array([[1.0, -2.0, 0.5, 3.0], [0.0, 1.0, 0.0, 0.0]])
    values = est.sigma_points(est.x, est.P) @ A.T
    mean, sigma = est.spread(values)
    np.testing.assert_allclose(mean, A @ est.x)
    np.testing.assert_allclose(sigma, np.sqrt(np.einsum("ij,jk,ik->i", A, est.P, A)), rtol=1e-9)
    bodies = est.body_sigma_points(plan.robot.backbone_arc_lengths(10))
    np.testing.assert_allclose(bodies[0], est.backbone(plan.robot.backbone_arc_lengths(10)))
    assert bodies.shape == (9, 21, 3)


def test_the_gaps_lower_bound_covers_the_true_gap_on_a_seeded_run(plan, tmp_path, capsys):
    run = tp.simulate(plan, refiner="mpc", seed=0, log=tmp_path / "run.csv", force=True)
    log = read_run_log(tmp_path / "run.csv")
    K = plan.scene.n_obstacles
    true, est, sigma, lower = (np.stack([log[f"{name}_{j}"] for j in range(K)], axis=1)
                               for name in ("true_gap", "est_gap", "est_gap_sigma", "est_gap_lo"))
    k = tp.LoopSettings().k_sigma
    assert k == pytest.approx(2.3263, abs=1e-4)  # Phi^-1(0.99)
    np.testing.assert_allclose(lower, est - k * sigma, atol=2e-6)
    assert np.all(sigma >= tp.LoopSettings().model_sigma_mm - 1e-6)
    coverage = float(np.mean(true >= lower))
    worst = float(np.mean(true.min(axis=1) >= lower.min(axis=1)))
    with capsys.disabled():
        print(f"\ncoverage of the true gap by est_gap_lo: {coverage:.4f} of (row, obstacle) pairs, "
              f"{worst:.4f} of rows' minima")
    assert coverage >= 0.99 and worst >= 0.99
    summary = run.summary()
    assert summary.min_est_clearance_lower_mm == pytest.approx(np.nanmin(lower), abs=1e-5)
    assert summary.min_est_clearance_lower_mm < summary.min_est_clearance_mm


def test_a_start_inside_an_obstacle_by_the_plants_deformation_is_refused_before_any_command(plan):
    scene = _deformed_start_scene(plan)
    assert plan.certify(scene).collision_free  # the model's body is clear all along

    class Counted(SimLink):
        motion = 0
        held = closed = False

        def send(self, q_a):
            if np.max(np.abs(np.asarray(q_a) - plan.actuations[0])) > 0.5:
                self.motion += 1
            super().send(q_a)

        def hold(self):
            self.held = True

        def close(self):
            self.closed = True
            super().close()

    link = Counted(plan.robot, rng=0, q_a0=plan.actuations[0])
    with pytest.raises(tp.StartNotClearError, match=r"estimated body at the start is -?\d+\.\d+ mm from "
                                                    r"obstacle #0 \(required 2 mm") as info:
        try:
            tp.simulate(plan, scene, link=link)
        except ValueError:  # a user's bad-input handler must not swallow the refusal
            pytest.fail("a safety refusal was caught as a ValueError")
    assert not isinstance(info.value, ValueError) and isinstance(info.value, tp.SafetyError)
    assert info.value.obstacle == 0 and info.value.gap_lower_mm[0] < 2.0 and info.value.required_mm == 2.0
    assert link.motion == 0 and link.held and link.closed
    true_gap = scene.geometry.gaps(link.truth().backbone, 0.5 * plan.robot.outer_diameter)
    assert true_gap[0] < 0  # it was truly unsafe
    with pytest.warns(StartNotClearWarning, match="moving anyway"):
        forced = tp.simulate(plan, scene, seed=0, force=True, settings=tp.SimulationSettings(max_cycles=3))
    assert forced.cycles == 3


def test_run_refuses_a_start_not_clear_with_exit_3(plan, tmp_path, capsys, monkeypatch):
    anchored = []  # the window's gaps to obstacle 0 as judged
    judge = ClosedLoop._tip_anchored_gaps

    def spy(self, est, z):
        gaps, sigma, residual = judge(self, est, z)
        anchored.append(float(gaps[0]))
        return gaps, sigma, residual

    monkeypatch.setattr(ClosedLoop, "_tip_anchored_gaps", spy)
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(_deformed_start_scene(plan).to_toml())
    code, out, err = run_cli(capsys, "run", "--plan", PLAN, "--scene", scene_file,
                             "--log", tmp_path / "run.csv", "--seed", 0)
    assert code == 3, (out, err)
    one_line_error(err, "the robot's estimated body at the start is", "from obstacle #0 (required 2 mm",
                   "nothing moved")
    log = read_run_log(tmp_path / "run.csv")  # the settling window's rows: every command that left
    assert len(log["t"]) == 12 and set(log["status"]) == {"settle"} and np.all(log["t"] < 0)
    np.testing.assert_allclose(log["sent_q11"], log["q11"][0], atol=1e-6)  # nothing moved
    # judged on the window's mean estimate (its body anchored at the measured tip), not on its last one
    judged = float(re.search(r"the estimated gap (-?\d+\.\d+) mm, its mean over the settling window", err)[1])
    assert judged == pytest.approx(np.mean(anchored), abs=0.006)
    assert len(anchored) == 12 and np.std(anchored) > 0.01


def test_the_junction_between_the_segments_carries_the_model_error(plan):
    g = plan.robot.geometry
    two = g.L1 + g.Lmid  # where segment 2 starts
    s = np.array([0.0, 0.5 * g.L1, g.L1, two, two + 0.25 * g.L2, two + 0.5 * g.L2, two + g.L2])
    np.testing.assert_allclose(junction_weight(plan.robot, s), [0.0, 0.5, 1.0, 1.0, 0.5, 0.0, 0.0])


def test_settle_and_confidence_are_checked(plan):
    for bad in ({"confidence": 0.4}, {"confidence": 1.0}, {"settle_s": -1.0}, {"model_sigma_mm": -0.1},
                {"junction_sigma_mm": float("nan")}, {"settled_sigma_mm": 200.0},
                {"settled_junction_sigma_mm": "1"}, {"settle_max_s": -1.0}, {"settle_max_s": "2"},
                {"settled_residual_factor": -0.5}):
        with pytest.raises(tp.InputError, match=next(iter(bad))):
            tp.SimulationSettings(**bad)



#: A friction robot far from the estimator's model (friction, twist and stiffness spread at
#: bench_safety.py's upper ends): at rest the estimate of its body is worst near the junction.
_UNSEEN = {"model": "friction", "friction_coefficient": 0.4, "joint_stiffness": 30.0, "twist": 0.3,
           "tendon_stiffness": 250.0, "stiffness_spread": 0.25}


def _beside(plan: tp.Plan, s_mm: float):
    """A sphere 1.9 mm from the unseen robot's true body at the plan's start at arc length ``s_mm``,
    beyond it from the model's body (which it leaves certified clear), the robot's link (seed 0),
    and the true gap, mm."""
    from tdcr_planner.link import open_robot_link

    robot = tp.Robot(plant=_UNSEEN, source="<unseen friction robot>")
    link = open_robot_link("sim", robot, period=0.04, start=plan.actuations[0], seed=0)
    s = plan.robot.backbone_arc_lengths(20)
    true = link.true_body(s)
    model = plan.robot.body_points(plan.robot.to_configuration(plan.actuations[0]), s)
    k = int(np.argmin(np.abs(s - s_mm)))
    away = (true[k] - model[k]) / np.linalg.norm(true[k] - model[k])
    centre = true[k] + away * (2.0 + 0.5 * plan.robot.outer_diameter + 1.9)
    scene = tp.Scene(centers=[centre], radii=[2.0], clearance=2.0, name="beside-the-junction")
    return scene, link, float(scene.geometry.gaps(true, 0.5 * plan.robot.outer_diameter)[0])


def _refusal(plan, scene, link, **settings) -> tp.StartNotClearError:
    with pytest.raises(tp.StartNotClearError) as info:
        tp.simulate(plan, scene, link=link, settings=tp.SimulationSettings(**settings))
    return info.value


def test_truly_unsafe_starts_beside_the_junction_of_an_unseen_robot_are_refused(plan):
    g = plan.robot.geometry
    for s_mm in (g.L1, g.L1 + g.Lmid + 0.1 * g.L2):  # the junction's weight about 1 at both
        scene, link, true_gap = _beside(plan, s_mm)
        assert plan.certify(scene).collision_free and true_gap < scene.clearance  # truly unsafe
        refusal = _refusal(plan, scene, link)
        assert refusal.obstacle == 0 and refusal.gap_lower_mm[0] <= true_gap  # and the bound covers it


@pytest.mark.parametrize("latency_s", [0.0, 0.16])
def test_a_truly_unsafe_start_beside_a_tip_the_estimate_leaves_off_is_refused(latency_s):
    # At rest the estimate's tip can stay a millimetre off the measured one (its shape parameters
    # fit position and direction together): here a friction robot of bench_safety.py's ranges at
    # a generated plan's start, the estimate's tip 1.35 mm from the true one. A sphere 1.9 mm from
    # the true tip on the side the estimate leaves it: the estimated body's own window mean put
    # the lower bound above the clearance and the robot moved; anchored at the measured tip the
    # start is refused, the bound below the true gap.
    from tdcr_planner.campaign.generator import generate_scenes
    from tdcr_planner.estimation.ukf import tip_measurement
    from tdcr_planner.link import open_robot_link

    model = tp.Robot.default()
    plan = tp.plan(model, generate_scenes(model, "dense", 2, rng=0)[1], rng=0)
    robot = tp.Robot(plant={"model": "friction", "friction_coefficient": 0.3738, "joint_stiffness": 42.1327,
                            "twist": 0.2188, "tendon_stiffness": 231.5437, "stiffness_spread": 0.2338},
                     source="<unseen friction robot>")
    link = open_robot_link("sim", robot, period=0.04, start=plan.actuations[0], seed=1)
    fb, est, tips = link.open(), tp.ShapeEstimator(model), []
    for _ in range(12):  # the settling window's estimates of the tip
        est.predict()
        est.update(tip_measurement(fb.tip_position, fb.tip_direction)[0], np.asarray(fb.encoders))
        tips.append(est.tip_pose(fb.encoders)[0])
        link.send(plan.actuations[0])
        fb = link.receive()
    true_tip = link.true_body([model.total_length])[0]
    off = np.mean(tips, axis=0) - true_tip
    assert np.linalg.norm(off) > 1.0
    centre = true_tip - off / np.linalg.norm(off) * (2.0 + 0.5 * model.outer_diameter + 1.9)
    scene = tp.Scene(centers=[centre], radii=[2.0], clearance=2.0, name="beside-the-tip")
    # a tracker 0.16 s late: the window's first 4 estimates took no pose (the prior's body, 12 mm
    # from the sphere), which the window's mean once took in and let the start move
    sensors = Sensors(SensorParams(mocap_latency_s=latency_s), rng=np.random.default_rng(1).spawn(2)[1])
    link = SimLink(robot, sensors=sensors, rng=1, q_a0=plan.actuations[0])
    true_gap = float(scene.geometry.gaps(link.truth().backbone, 0.5 * model.outer_diameter)[0])
    assert true_gap == pytest.approx(1.9, abs=0.01)  # truly unsafe
    loop = ClosedLoop(plan, link, CONTROLLERS["mpc"](model, scene, 0.04), scene=scene,
                      settings=tp.LoopSettings(settle_s=0.5))
    with loop, pytest.raises(tp.StartNotClearError) as info:
        loop.start()
    assert info.value.gap_lower_mm[0] <= true_gap  # the bound covers the true gap
    assert abs(info.value.gap_mm[0] - true_gap) < 0.2


def test_the_settled_bound_adds_the_model_error_at_rest_in_quadrature(plan):
    # One seeded window judged four ways (one window each: settle_max_s None): the same mean gap, and
    # sigma^2 differing by settled_sigma_mm^2 + (settled_junction_sigma_mm w)^2 +
    # (settled_residual_factor r w)^2 alone (LoopSettings).
    s_mm = plan.robot.geometry.L1
    none = {"settled_sigma_mm": 0.0, "settled_junction_sigma_mm": 0.0, "settled_residual_factor": 0.0,
            "settle_max_s": None}
    bare = _refusal(plan, *_beside(plan, s_mm)[:2], **none)
    unit = _refusal(plan, *_beside(plan, s_mm)[:2], **{**none, "settled_junction_sigma_mm": 1.0})
    fit = _refusal(plan, *_beside(plan, s_mm)[:2], **{**none, "settled_residual_factor": 1.0})
    default = _refusal(plan, *_beside(plan, s_mm)[:2], settle_max_s=None)
    np.testing.assert_allclose(default.gap_mm, bare.gap_mm)
    w2 = unit.gap_sigma_mm[0] ** 2 - bare.gap_sigma_mm[0] ** 2  # the junction's weight, squared
    assert 0.25 < w2 <= 1.0 + 1e-9
    rw2 = fit.gap_sigma_mm[0] ** 2 - bare.gap_sigma_mm[0] ** 2  # (tip residual x weight)^2, mm^2
    assert rw2 > 0.01 ** 2  # this robot's shape is one the estimate cannot fit at rest
    settings = tp.LoopSettings()
    assert default.gap_sigma_mm[0] ** 2 - bare.gap_sigma_mm[0] ** 2 == pytest.approx(
        settings.settled_sigma_mm ** 2 + settings.settled_junction_sigma_mm ** 2 * w2
        + settings.settled_residual_factor ** 2 * rw2, rel=1e-9)
    np.testing.assert_allclose(default.gap_lower_mm, default.gap_mm - settings.k_sigma * default.gap_sigma_mm)


def test_the_tip_residual_is_the_length_of_its_mean_less_its_noise():
    from tdcr_planner.control.loop import _less_noise

    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.5, (2000, 3))
    assert _less_noise(noise) < 0.05  # pure noise: nothing the shape cannot fit
    assert _less_noise(noise + [0.6, 0.0, 0.8]) == pytest.approx(1.0, abs=0.03)
    assert _less_noise(np.array([[1.0, 0, 0], [1.0, 0, 0]])) == pytest.approx(1.0)


def test_an_undecided_start_is_held_on_and_its_rows_end_at_minus_one(plan, tmp_path, monkeypatch):
    # The bound judged per window is stubbed: undecided after the first window, then decided either
    # way; the rows of every window are logged, numbered back from -1, before the first motion cycle.
    from tdcr_planner.control import loop as loop_module

    def judged(verdicts):
        calls = []

        def settled(self, window):
            calls.append(len(window))
            mean = verdicts[min(len(calls), len(verdicts)) - 1]
            return np.full(self.scene.n_obstacles, mean), np.full(self.scene.n_obstacles, 0.1)
        return calls, settled

    k = tp.LoopSettings().k_sigma
    k_held = max(sequential_k(0.99, (12, 24, 36, 48)))  # looks every 0.48 s up to 2 s
    clear, undecided, unsafe = 2.0 + k_held * 0.1 + 0.01, 2.0, 2.0 - k * 0.1 - 0.01
    for verdicts, looks, most, moves in (([undecided, clear], [12, 24], 2.0, True),
                                         ([undecided, unsafe], [12, 24], 2.0, False),
                                         ([unsafe], [12], 2.0, False),
                                         ([undecided], [12, 24, 36, 48], 2.0, False),
                                         ([undecided], [12, 24, 49, 100], 4.0, False)):  # spread over 4 s
        calls, settled = judged(verdicts)
        monkeypatch.setattr(loop_module.ClosedLoop, "_settled_gaps", settled)
        log = tmp_path / f"run{len(verdicts)}{len(looks)}{most}{moves}.csv"
        settings = tp.SimulationSettings(max_cycles=2, settle_max_s=most)
        if moves:
            res = tp.simulate(plan, seed=0, log=log, settings=settings)
            assert res.cycles == 2
        else:
            held = rf"settling window of {looks[-1] * 0.04:.2f} s"
            with pytest.raises(tp.StartNotClearError, match=held) as e:
                tp.simulate(plan, seed=0, log=log, settings=settings)
            # refused at the last look on its lower bound, or at once on its upper bound
            why = f"over {len(looks)} looks" if verdicts[-1] == undecided else "upper bound below the"
            assert why in str(e.value)
        assert calls == looks  # judged on all the estimates so far
        rows = read_run_log(log)
        settle = np.asarray(rows["status"]) == "settle"
        np.testing.assert_array_equal(np.asarray(rows["cycle"])[settle], np.arange(-looks[-1], 0))
        assert np.all(np.asarray(rows["t"])[settle] < 0) and settle.sum() == looks[-1]
        assert settle.all() != moves  # motion rows follow only a start that was let move
    # held on only by settle_max_s: one window without it, or shorter than two, and among moving
    # obstacles (whose clock the settling rows' indices are)
    monkeypatch.setattr(loop_module.ClosedLoop, "_settled_gaps", judged([undecided])[1])
    for most in (None, 0.9):
        with pytest.raises(tp.StartNotClearError, match=r"settling window of 0.48 s"):
            tp.simulate(plan, seed=0, settings=tp.SimulationSettings(settle_max_s=most))
    from tdcr_planner.control.loop import settling_looks

    held = tp.SimulationSettings()  # 0.5 s, held on up to 4 s: 4 looks spread over it
    assert settling_looks(held, 0.04) == (12, 24, 49, 100)
    assert settling_looks(held, 0.04, moving=True) == (12,)
    assert settling_looks(tp.SimulationSettings(settle_max_s=2.0), 0.04) == (12, 24, 36, 48)
    assert settling_looks(tp.SimulationSettings(settle_max_s=0.95), 0.04) == (12,)  # never past it
    assert settling_looks(tp.SimulationSettings(settle_max_s=1.0), 0.04) == (12, 24)
    # more windows than MAX_SETTLING_WINDOWS: that many looks, spread up to settle_max_s
    assert settling_looks(tp.SimulationSettings(settle_s=0.1, settle_max_s=10.0), 0.04) == (2, 10, 50, 250)
    assert settling_looks(tp.SimulationSettings(settle_s=0.04, settle_max_s=0.2), 0.04) == (1, 2, 3, 5)
    assert settling_looks(tp.SimulationSettings(settle_s=0.0), 0.04) == ()


def test_a_refusal_on_an_upper_bound_names_that_obstacle(plan, monkeypatch):
    # Obstacle 0's upper bound is below the clearance (1.5 + 2.33 x 0.1); obstacle 1 is undecided,
    # its sigma large: its lower bound is the smaller, but it is obstacle 0 that refused.
    from tdcr_planner.control import loop as loop_module

    def settled(self, window):
        gaps, sigma = np.full(self.scene.n_obstacles, 10.0), np.full(self.scene.n_obstacles, 0.1)
        gaps[:2], sigma[:2] = (1.5, 1.9), (0.1, 0.5)
        return gaps, sigma

    monkeypatch.setattr(loop_module.ClosedLoop, "_settled_gaps", settled)
    with pytest.raises(tp.StartNotClearError, match=r"from obstacle #0 .*upper bound below") as e:
        tp.simulate(plan, seed=0, settings=tp.SimulationSettings(max_cycles=2, progress=False))
    assert e.value.obstacle == 0 and e.value.required_mm == 2.0
    k = tp.LoopSettings().k_sigma
    np.testing.assert_allclose(e.value.gap_lower_mm[:2], (1.5 - k * 0.1, 1.9 - k * 0.5))


@pytest.mark.slow
def test_over_udp_a_start_not_clear_is_refused_before_any_command(plan, monkeypatch):
    from link_helpers import wait_for
    from tdcr_planner.link import udp
    from tdcr_planner.link.server import SimServer
    from tdcr_planner.pipeline import open_link
    from tdcr_planner.sim.plant import FrictionPlant
    from tdcr_planner.sim.sensors import Sensors

    monkeypatch.setattr(udp, "MAX_MISSING_PERIODS", 50)  # tolerant of a loaded machine's stalls
    scene = _deformed_start_scene(plan)
    plant_rng, sensor_rng = np.random.default_rng(0).spawn(2)  # the robot the scene was made for
    plant = FrictionPlant(plan.robot, rng=plant_rng, q_a0=plan.actuations[0])
    server = SimServer(plan.robot, plant, Sensors(rng=sensor_rng), scene=scene, watchdog_s=2.0)
    with server:
        link = open_link(server.url, plan)
        with pytest.raises(tp.StartNotClearError, match="from obstacle #0"):
            tp.simulate(plan, scene, link=link)
        assert wait_for(lambda: server.report()["sessions"][-1]["ended"] == "bye")
        report = server.report()
        np.testing.assert_allclose(server.state().setpoint, plan.actuations[0], atol=0.5)  # nothing moved
    assert report["sessions"][-1]["commands_applied"] == 12 + 1  # the settling window's holds, then hold
    assert report["intruded_obstacles"] == [0]  # truly inside, as the pre-flight judged


def test_the_reference_holds_while_a_lower_bound_is_short_and_resumes_once_restored(plan):
    from tdcr_planner.control import CONTROLLERS, Reference
    from tdcr_planner.pipeline import open_link

    scene = _deformed_start_scene(plan)
    link = open_link("sim", plan, seed=0)
    reference = Reference.from_plan(plan, link.period)
    settings = tp.LoopSettings(settle_s=0.5, recover_s=2.0)
    with pytest.warns(StartNotClearWarning):
        with tp.ClosedLoop(plan, link, CONTROLLERS["mpc"](plan.robot, scene, link.period), scene=scene,
                           reference=reference, settings=settings, force=True) as loop:
            loop.start()
            cycles = []
            while not loop.done:
                cycles.append(loop.step())
            result = loop.finish()
    short = [c.est_gap_lower.min() < scene.clearance for c in cycles]
    assert short[0]  # the start, forced: the refiner pushes away while the plan waits
    for before, after, held in zip(cycles, cycles[1:], short, strict=False):
        assert after.progress == before.progress + (0 if held else 1)
        if held:
            np.testing.assert_array_equal(before.window.rate, 0.0)  # a stationary reference
    assert result.cycles == reference.cycles + sum(short) and not result.interrupted


def test_run_stops_with_exit_6_when_the_clearance_is_not_restored_in_time(plan, tmp_path, capsys):
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(_deformed_start_scene(plan).to_toml())
    code, out, err = run_cli(capsys, "run", "--plan", PLAN, "--scene", scene_file,
                             "--log", tmp_path / "run.csv", "--seed", 0, "--force", "--recover-s", 0.01,
                             "--quiet")
    assert code == 6, (out, err)
    assert "could not keep clearance: the estimated body's gap lower bound to obstacle #0" in err
    with pytest.raises(tp.ClearanceLostError) as info:
        with pytest.warns(StartNotClearWarning):
            tp.simulate(plan, _deformed_start_scene(plan), seed=0, force=True,
                        settings=tp.SimulationSettings(recover_s=0.01))
    assert not isinstance(info.value, ValueError) and info.value.obstacle == 0 and info.value.cycle == 0


def test_the_settled_covariance_is_that_of_the_anchored_body(plan):
    # Each sigma point's body is moved onto the measured tip as the estimate's is: beside the tip the
    # filter's covariance then says little of the gap, which the measured tip locates.
    scene, link, _ = _beside(plan, plan.robot.total_length)
    loop = ClosedLoop(plan, link, CONTROLLERS["mpc"](plan.robot, scene, 0.04), scene=scene)
    with loop:
        loop.start()
        est = loop._estimate()
        z = loop._accepted(est)
        gaps, sigma, residual = loop._tip_anchored_gaps(est, z)
    tip, _ = loop.estimator.tip_pose(loop.encoders)
    s = np.asarray(loop.controller.arc_lengths)
    moved = est.body + (s / plan.robot.total_length)[:, None] * (z[:3] - tip)
    np.testing.assert_allclose(gaps, scene.geometry.gaps(moved, 0.5 * plan.robot.outer_diameter), atol=1e-9)
    np.testing.assert_allclose(residual, z[:3] - tip, atol=1e-9)
    assert 0.0 <= sigma[0] < 0.2 * est.sigma_p[0]
    assert loop._tip_anchored_gaps(est, None)[1] is est.sigma_p  # no measurement: the estimate's own


def test_a_fault_while_held_on_logs_the_rows_before_the_cycle_it_names(plan, tmp_path, monkeypatch):
    # The robot's encoders leave their limits at the k-th feedback of the settling, in its first
    # window or in a further one the undecided start is held for: the rows logged end just before
    # the cycle the fault names, negative as every settling row.
    import dataclasses

    from tdcr_planner.control import loop as loop_module
    from tdcr_planner.control.watchdog import RobotFault

    monkeypatch.setattr(loop_module.ClosedLoop, "_settled_gaps",
                        lambda self, window: (np.full(self.scene.n_obstacles, 2.0),
                                              np.full(self.scene.n_obstacles, 0.1)))

    class Faulty(SimLink):
        def __init__(self, *args, at, **kwargs):
            super().__init__(*args, **kwargs)
            self.at, self.count = at, 0

        def receive(self):
            fb = super().receive()
            self.count += 1
            if fb is None or self.count < self.at:
                return fb
            return dataclasses.replace(fb, encoders=np.array([30.0, 0, 0, 0, 100.0]))

    for at, named in ((8, -4), (18, 0)):
        link = Faulty(plan.robot, rng=0, q_a0=plan.actuations[0], at=at)
        log = tmp_path / f"fault{at}.csv"
        with pytest.raises(RobotFault, match="encoder_limits") as info:
            tp.simulate(plan, link=link, log=log, settings=tp.SimulationSettings())
        assert info.value.cycle == named
        cycles = np.asarray(read_run_log(log)["cycle"])
        np.testing.assert_array_equal(cycles, np.arange(named - at, named))  # every hold that left


def test_the_held_on_bound_keeps_its_confidence_over_all_looks():
    # A gap exactly at the limit, judged at each look on the running mean of its noise: with
    # k = 2.33 at each of 4 equal looks it passes in 2.7 % of draws; with sequential_k's boundary in
    # 1 %, as one look does, and so with looks spread unevenly over a longer hold.
    from scipy.stats import norm

    k1 = norm.ppf(0.99)
    assert sequential_k(0.99, (12,)) == pytest.approx((k1,)) and sequential_k(0.99, ()) == ()
    rng = np.random.default_rng(0)
    draws = 200_000
    for looks in ((12, 24, 36, 48), (12, 24, 49, 100), (12, 24), (2, 10, 50, 250)):
        at = np.array(looks)
        z = np.cumsum(rng.normal(size=(draws, at[-1])), axis=1)[:, at - 1] / np.sqrt(at)
        ks = np.array(sequential_k(0.99, looks))
        assert np.mean((z >= ks).any(axis=1)) == pytest.approx(0.01, abs=0.0015)
        # O'Brien and Fleming's shape, strict early and near one look's k at the last, while the
        # first look's k is within twice the last's; beyond, that ratio exactly
        ratio = min(np.sqrt(at[-1] / at[0]), FIRST_LOOK_K_RATIO)
        np.testing.assert_allclose(ks, ks[-1] * (at[-1] / at) ** (np.log(ratio) / np.log(at[-1] / at[0])),
                                   rtol=1e-12)
        assert k1 < ks[-1] < norm.ppf(1 - 0.01 / len(looks))  # above one look's, below Bonferroni's
        if looks == (12, 24, 36, 48):
            assert np.mean((z >= k1).any(axis=1)) == pytest.approx(0.027, abs=0.0015)
    # at the confidences allowed, up to nearly 1, where the early looks add next to nothing
    for confidence in (0.51, 0.9999999):
        for looks in ((12, 24, 36), (1, 5, 8, 12), (12, 24, 36, 48)):
            assert sequential_k(confidence, looks)[-1] >= norm.ppf(confidence)


def test_a_short_window_is_one_period_not_none(plan):
    # settle_s below half a period once rounded to no window, and the pre-flight was skipped
    scene = _deformed_start_scene(plan)
    with pytest.raises(tp.StartNotClearError, match=r"settling window of 0.04 s"):
        tp.simulate(plan, scene, seed=0, settings=tp.SimulationSettings(settle_s=0.01))


def test_a_fault_of_the_innovations_in_the_settling_names_its_cycle(plan, monkeypatch):
    from tdcr_planner.control.watchdog import RobotChecks

    named = []
    innovation = RobotChecks.innovation

    def spy(self, cycle, value):
        named.append(cycle)
        return innovation(self, cycle, value)

    monkeypatch.setattr(RobotChecks, "innovation", spy)
    tp.simulate(plan, seed=0, settings=tp.SimulationSettings(max_cycles=2))
    assert named[:12] == list(range(-12, 0)) and named[12:] == [0, 1]
