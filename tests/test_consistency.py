"""A tip pose that disagrees with the encoders (a biased tracker) stops the run; honest runs do not."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner.control import OpenLoop
from tdcr_planner.control.loop import ClosedLoop, LoopSettings
from tdcr_planner.control.recorder import RunRecorder
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.watchdog import CheckSettings, RobotChecks, RobotFault
from tdcr_planner.errors import InputError
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link.sim import SimLink
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
ONSET = 20  # the bias is on from the 20th measurement


@pytest.fixture(scope="module")
def plan():
    return Plan.load(PLAN)


def _run(plan, bias_mm, seed, log_path=None, checks=None):
    link = SimLink(plan.robot, rng=seed, q_a0=plan.actuations[0])
    measure, count = link.sensors.measure, [0]

    def biased(plant, t):
        fb = measure(plant, t)
        count[0] += 1
        if count[0] > ONSET and fb.tip_position is not None:
            fb = dataclasses.replace(fb, tip_position=fb.tip_position + np.array([bias_mm, 0.0, 0.0]))
        return fb

    link.sensors.measure = biased
    reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.5)
    settings = LoopSettings(checks=CheckSettings() if checks is None else checks)
    return ClosedLoop(plan, link, OpenLoop(plan.robot), reference=reference, settings=settings,
                      recorder=RunRecorder(log_path)).run()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_honest_runs_raise_no_consistency_fault(plan, seed):
    assert not _run(plan, 0.0, seed).interrupted


@pytest.mark.parametrize("bias_mm", [5.0, 10.0])
def test_a_biased_tip_pose_is_a_step_fault_within_a_second(plan, bias_mm, tmp_path):
    # At full speed (80 mm/s at the tip), where the friction robot's body lags its encoders most.
    with pytest.raises(RobotFault, match=r"consistency: tip pose inconsistent with the encoders for 5 "
                                         r"cycles \(the tip position's offset from the model's tip at the "
                                         r"encoders stepped by") as info:
        _run(plan, bias_mm, 0, log_path=tmp_path / "run.csv")
    assert 0 < (info.value.cycle - ONSET) * 0.04 <= 1.0
    assert len(read_run_log(tmp_path / "run.csv")["cycle"]) == info.value.cycle  # nothing logged lost


def test_the_window_sees_a_bias_the_step_test_lets_pass(plan, tmp_path):
    # The filter first absorbs a bias into its shape estimate (its innovations shrink again), so
    # the window's mean crosses the bound when the motion shows the disagreement, not at once.
    with pytest.raises(RobotFault, match=r"consistency: tip pose inconsistent with the encoders for 20 "
                                         r"cycles \(mean normalised innovation squared") as info:
        _run(plan, 10.0, 0, log_path=tmp_path / "run.csv", checks=CheckSettings(jump_floor_mm=1e6))
    assert (info.value.cycle - ONSET) * 0.04 <= 4.0


def test_one_glitch_weighs_little_and_missing_measurements_do_not_count():
    checks = RobotChecks(plan_robot := Plan.load(PLAN).robot)
    assert plan_robot is checks.robot
    for k in range(100):
        checks.innovation(k, 1e6 if k == 50 else (None if k % 3 else 1.0))
    with pytest.raises(InputError, match=r"consistency_p = 0 must be in \(0, 1\)"):
        CheckSettings(consistency_p=0)


# bench_safety's Cosserat parameter sets 0 and 2 (seed 0): a plant far from the estimator's model.
_COSSERAT = ({"friction_coefficient": 0.0676, "bending_stiffness": 170.4225, "tendon_stiffness": 231.2192,
              "pretension": 0.4499, "routing_wrap_per_mm": 0.0027, "routing_helix_per_mm": 0.0001},
             {"friction_coefficient": 0.1481, "bending_stiffness": 157.9879, "tendon_stiffness": 247.5689,
              "pretension": 0.6442, "routing_wrap_per_mm": 0.0026, "routing_helix_per_mm": 0.0004})


@pytest.mark.slow
@pytest.mark.parametrize(("scene", "plant", "refiner", "seed"), [
    # segment 1 sweeps its bending plane through straight: the azimuth drift ran away to about pi
    ("bent1", 0, "none", 10008),
    # segment 2 passes through straight between two updates: its nominal azimuth turns by pi
    ("sparse1", 1, "nsp", 1008),
])
def test_honest_cosserat_runs_through_straight_raise_no_consistency_fault(scene, plant, refiner, seed):
    # Generated scenes (bench_safety's, seed 0) whose runs the consistency check used to stop.
    import tdcr_planner as tp
    from tdcr_planner.estimation.ukf import ShapeEstimator
    from tdcr_planner.link import open_robot_link

    plan = Plan.load(Path(__file__).parent / "data" / f"generated_{scene}_plan.json")
    robot = tp.Robot(plant={"model": "cosserat", **_COSSERAT[plant]}, source="<cosserat>")
    link = open_robot_link("sim", robot, period=0.04, start=plan.actuations[0], seed=seed)
    estimator = ShapeEstimator(plan.robot)
    try:
        result = tp.simulate(plan, plan.scene, refiner=refiner, link=link, estimator=estimator)
    finally:
        link.close()
    assert not result.interrupted
    assert np.all(estimator.model.plausible(estimator.x[None]))


def _stamped(plan, stamp):
    """A simulated robot whose k-th feedback (its first is the 0-th) has its tip pose stamped
    ``stamp(k, t)`` s, and an estimator counting the tip measurements it took after the 40th."""
    from tdcr_planner.estimation.ukf import ShapeEstimator

    class Stamped(SimLink):
        count = 0

        def _measure(self):
            fb = super()._measure()
            Stamped.count += 1
            return dataclasses.replace(fb, tip_t=stamp(Stamped.count - 1, fb.t))

    class Counting(ShapeEstimator):
        taken = 0

        def update(self, z, encoders):
            super().update(z, encoders)
            Counting.taken += z is not None and Stamped.count > 40

    link = Stamped(plan.robot, rng=0, q_a0=plan.actuations[0])
    reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.5)
    ClosedLoop(plan, link, OpenLoop(plan.robot), Counting(plan.robot), reference=reference).run()
    return Counting.taken, Stamped.count - 41


def test_a_tip_pose_stamped_after_its_feedback_is_taken_at_the_feedbacks_time(plan):
    # One pose stamped far in the future (PROTOCOL.md: at most t_ns): later poses are no repeats.
    taken, fresh = _stamped(plan, lambda k, t: 1e9 if k == 30 else t)
    assert fresh > 50 and taken == fresh


def test_stale_tip_poses_are_missing_then_a_clock_fault(plan):
    # A tracker whose stamps lag 10 s (another clock, or a replay) is not compared with the
    # encoders of the time it claims, and the estimator does not take what the step test cannot
    # check: a stale pose is missing, and stale_periods of them in a row say why.
    with pytest.raises(RobotFault, match=r"robot_clock: the tip poses were measured 10.000 s before "
                                         r"their feedback for 3 feedbacks in a row .*is mocap_t_ns on the "
                                         r"robot's clock"):
        _stamped(plan, lambda k, t: t - 10.0 if k >= 40 else t)
    checks = RobotChecks(plan.robot)
    fb = SimLink(plan.robot, rng=0, q_a0=plan.actuations[0]).open()
    checks.start(fb, 0.0, acks=False)
    late = dataclasses.replace(fb, t=0.04, tip_t=0.04 - 1.5 * checks.settings.stale_s)
    assert checks.check(1, late, 0.04).tip_position is None
    ahead = dataclasses.replace(fb, t=0.08, tip_t=float("inf"))
    assert checks.check(2, ahead, 0.08).tip_t == 0.08


def test_a_frozen_tracker_is_a_clock_fault_a_slow_one_is_not(plan):
    # The same pose sent again with its stamp is a slower tracker's, however old up to twice
    # stale_s; beyond that the tracker is frozen, and 3 such feedbacks are the fault.
    with pytest.raises(RobotFault, match=r"robot_clock: the tip poses were measured 0.520 s before "
                                         r"their feedback .*the tracker not frozen"):
        _stamped(plan, lambda k, t: 0.04 * 40 if k >= 40 else t)
    taken, fresh = _stamped(plan, lambda k, t: 0.04 * (k - k % 9) if k >= 40 else t)  # 9 periods
    assert 0 < taken < fresh / 5  # 0.32 s old at most: one pose in nine taken, no fault


def test_an_exact_tracker_at_rest_is_taken_at_every_feedback(plan):
    # An unstamped pose that repeats bit for bit (an exact or quantised tracker at rest) is a new
    # measurement for the estimator: taking it once and predicting after left the pre-flight's
    # body uncertain (sigma 5 mm) and refused the start.
    import tdcr_planner as tp
    from tdcr_planner.estimation.ukf import ShapeEstimator
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    class Counting(ShapeEstimator):
        taken = updates = 0

        def update(self, z, encoders):
            super().update(z, encoders)
            Counting.taken += z is not None
            Counting.updates += 1

    exact = Sensors(SensorParams(mocap_sigma_mm=0.0, direction_sigma=0.0, encoder_resolution_mm=0.0), rng=0)
    link = SimLink(plan.robot, sensors=exact, rng=0, q_a0=plan.actuations[0])
    estimator = Counting(plan.robot)
    result = tp.simulate(plan, plan.scene, refiner="none", link=link, estimator=estimator,
                         settings=tp.SimulationSettings(settle_s=1.0))
    assert not result.interrupted and Counting.updates > 100 and Counting.taken == Counting.updates


@pytest.mark.parametrize("latency_s", [0.08, 0.12])
def test_a_late_stamped_tracker_is_compared_with_the_encoders_of_its_time(plan, latency_s, tmp_path):
    # A tracker 80 or 120 ms late at 80 mm/s: its pose paired with the feedback's encoders is 6-10
    # mm off the model, which the windowed test took for a biased tracker at cycle 10 of every
    # run; the estimator now takes the encoders at the pose's stamp, which the log keeps for replay.
    from tdcr_planner.estimation.csvlog import iter_log_chunks
    from tdcr_planner.estimation.offline import estimate_chunks
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    late = Sensors(SensorParams(mocap_latency_s=latency_s), rng=0)
    link = SimLink(plan.robot, sensors=late, rng=0, q_a0=plan.actuations[0])
    reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.5)
    log = tmp_path / "late.csv"
    result = ClosedLoop(plan, link, OpenLoop(plan.robot), reference=reference,
                        recorder=RunRecorder(log)).run()
    assert not result.interrupted
    with log.open("rb") as fh:
        chunks = list(iter_log_chunks(fh, str(log), plan.robot))
    pose = np.concatenate([c.pose_encoders for c in chunks])
    encoders = np.concatenate([c.encoders for c in chunks])
    moving = np.linalg.norm(pose - encoders, axis=1) > 0.05
    assert moving.mean() > 0.5  # the encoders of the pose's time, not the feedback's
    logged = read_run_log(log)
    psi = np.stack([logged[c] for c in ("psi_eta1", "psi_sigma1", "psi_eta2", "psi_sigma2")], axis=1)
    s = np.array([plan.robot.total_length])
    replayed = np.concatenate([b.numbers[:, :4] for b in estimate_chunks(plan.robot, chunks, s)])
    unposed = [dataclasses.replace(c, pose_encoders=None) for c in chunks]
    at_feedback = np.concatenate([b.numbers[:, :4] for b in estimate_chunks(plan.robot, unposed, s)])
    # replayed as the run took it, to the log's digits; with the feedbacks' encoders, far off
    np.testing.assert_allclose(replayed, psi, atol=1e-4)
    assert np.abs(at_feedback - psi).max() > 0.1


@pytest.mark.parametrize(("latency_s", "dropout"), [(0.12, 0.3), (0.2, 0.0)])
def test_a_late_tracker_with_dropouts_or_at_the_stale_limit_is_no_fault(plan, latency_s, dropout):
    # A lost sample once made the sensors resend the last pose, which the checks counted as stale
    # once 0.2 s old (3 of them: a clock fault); 5 periods of 40 ms are not over 0.2 s either.
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    for seed in range(3):
        late = Sensors(SensorParams(mocap_latency_s=latency_s, dropout_prob=dropout), rng=seed)
        link = SimLink(plan.robot, sensors=late, rng=seed, q_a0=plan.actuations[0])
        reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.5)
        assert not ClosedLoop(plan, link, OpenLoop(plan.robot), reference=reference).run().interrupted


@pytest.mark.parametrize("keyed", [False, True])
def test_a_second_session_with_a_late_tracker_gets_no_pose_of_the_first(plan, keyed, monkeypatch):
    # The server resets its sensors at a new session: the late tracker's queue held the last
    # session's poses, seconds old when the next session (`move`, then `run`) started; with a key
    # the hello's answer is measured before the session starts, so the reset comes before it.
    import secrets

    from tdcr_planner.link.server import SimServer
    from tdcr_planner.link.udp import UdpLink
    from tdcr_planner.sim.plant import FrictionPlant
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    firsts = []
    start = RobotChecks.start
    monkeypatch.setattr(RobotChecks, "start",
                        lambda self, fb, t, acks=True: (firsts.append(fb), start(self, fb, t, acks))[1])
    robot, q0, key = plan.robot, plan.actuations[0], secrets.token_bytes(32) if keyed else None
    server = SimServer(robot, FrictionPlant(robot, rng=1, q_a0=q0),
                       Sensors(SensorParams(mocap_latency_s=0.08), rng=2), rate=25.0, key=key)
    with server:
        for _ in range(2):
            link = UdpLink(robot, *server.address, period=0.04, start=q0, key=key)
            with ClosedLoop(plan, link, OpenLoop(robot), settings=LoopSettings(settle_s=0.5)) as loop:
                loop.start()  # the pre-flight: 12 feedbacks, no stale pose among them
                loop.finish()
            time.sleep(0.5)
    assert len(firsts) == 2 and all(fb.tip_position is None for fb in firsts)  # nothing due yet


def test_a_reused_sim_link_starts_its_late_tracker_afresh(plan):
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    link = SimLink(plan.robot, sensors=Sensors(SensorParams(mocap_latency_s=0.08), rng=0), rng=0,
                   q_a0=plan.actuations[0])
    for _ in range(2):
        fbs = [link.open()] + [(link.send(plan.actuations[0]), link.receive())[1] for _ in range(30)]
        link.close()
        assert [fb.tip_position is not None for fb in fbs[:3]] == [False, False, True]
        assert fbs[2].tip_t == pytest.approx(0.0)


def test_a_late_tracker_over_udp_is_stamped_and_no_fault(plan, tmp_path):
    # sim-server sends a late pose's own time as mocap_t_ns; the controller compares the pose with
    # the encoders of that time, as in process.
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.link.server import SimServer
    from tdcr_planner.link.udp import UdpLink
    from tdcr_planner.sim.plant import FrictionPlant
    from tdcr_planner.sim.sensors import SensorParams, Sensors

    robot, q0 = plan.robot, plan.actuations[0]
    server = SimServer(robot, FrictionPlant(robot, rng=1, q_a0=q0),
                       Sensors(SensorParams(mocap_latency_s=0.08), rng=2), rate=25.0)
    reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.2)
    log = tmp_path / "udp.csv"
    with server:
        link = UdpLink(robot, *server.address, period=0.04, start=q0)
        run_closed_loop(plan, link, OpenLoop(robot), reference=reference, log_path=log)
    logged = read_run_log(log)
    pose = np.stack([logged[f"pose_{a}"] for a in ("q11", "q12", "q21", "q22", "z_T")], axis=1)
    encoders = np.stack([logged[a] for a in ("q11", "q12", "q21", "q22", "z_T")], axis=1)
    assert (np.linalg.norm(pose - encoders, axis=1) > 0.05).mean() > 0.5
