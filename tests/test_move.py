"""``move`` in closed loop (the default) on the in-process simulated robot: the route run as a plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.errors import InputError
from tdcr_planner.link.base import LinkError
from tdcr_planner.link.sim import SimLink
from tdcr_planner.link.udp import START_TOLERANCE_MM
from tdcr_planner.planning.plan import Plan
from tdcr_planner.reposition import choose_route

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"


class CountingLink(SimLink):
    """A simulated robot that counts its sessions and the commands of each."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.sessions: list[int] = []

    def open(self):
        self.sessions.append(0)
        return super().open()

    def send(self, q_a) -> None:
        self.sessions[-1] += 1
        super().send(q_a)


@pytest.fixture(scope="module")
def plan():
    return Plan.load(PLAN)


def test_closed_loop_move_back_from_the_goal_runs_the_route_and_ends_at_the_start(plan):
    link = CountingLink(plan.robot, rng=0, q_a0=plan.actuations[-1])
    seen = []
    result = tp.move(plan, link, callback=lambda k, n: seen.append((k, n)))
    assert result.refiner == "mpc" and result.moved
    assert result.approach.route.startswith("back along the plan")  # the straight way is blocked
    run = result.run
    assert run is not None and run.controller == "mpc" and run.cycles > len(result.approach.actuations) // 2
    summary = run.summary()
    assert summary.result == "safe" and summary.min_true_clearance_mm > 0
    # Where the robot is, the closed-loop run after its pre-flight's hold, the settling onto the
    # target (open loop).
    held = round(tp.SimulationSettings().settle_s / link.period)
    assert len(link.sessions) == 3 and link.sessions[0] == 0 and link.sessions[1] == held + run.cycles
    assert result.commands == held + run.cycles + link.sessions[2]
    assert result.final_error_mm <= START_TOLERANCE_MM
    np.testing.assert_allclose(link.plant.encoders(), result.final_encoders, atol=0.01)  # measured
    assert np.max(np.abs(link.plant.encoders() - plan.actuations[0])) <= START_TOLERANCE_MM
    assert seen[0] == (1, seen[-1][1]) and seen[-1][0] == seen[-1][1] == run.cycles


def test_closed_loop_move_keeps_to_max_speed(plan):
    start = plan.actuations[0]
    to = start + np.array([1.5, -1.0, 0.5, 0.5, 4.0])
    link = SimLink(plan.robot, rng=1, q_a0=start)
    result = tp.move(to, link, scene=plan.scene, max_speed=2.0)
    # Every actuation's reference speed is one fraction of its rate limit, the largest <= 2 mm/s:
    # the 4 mm of z_T alone take 2 s at least.
    assert result.run is not None and result.run.cycles * link.period >= 4.0 / 2.0
    assert result.final_error_mm <= START_TOLERANCE_MM


def test_already_at_the_target_no_closed_loop_runs(plan):
    # The encoders read the start a noise away: what little motion there is goes open loop.
    link = CountingLink(plan.robot, rng=2, q_a0=plan.actuations[0])
    result = tp.move(plan, link)
    assert result.run is None and result.refiner == "none" and len(link.sessions) == 1
    assert result.final_error_mm <= START_TOLERANCE_MM


def test_move_option_errors_come_before_the_robot_is_contacted(plan):
    link = CountingLink(plan.robot, rng=3, q_a0=plan.actuations[-1])
    with pytest.raises(InputError, match="unknown refiner 'pid'"):
        tp.move(plan, link, refiner="pid")
    with pytest.raises(InputError, match="estimator applies to a closed-loop move"):
        tp.move(plan, link, refiner="none", estimator=tp.ShapeEstimator(plan.robot))
    with pytest.raises(InputError, match="refiner period 0.01 s differs from the link's 0.04 s"):
        tp.move(plan, link, refiner=tp.CONTROLLERS["mpc"](plan.robot, plan.scene, 0.01))
    assert link.sessions == []


def test_a_new_session_on_the_simulated_robot_acknowledges_no_command(plan):
    # As a robot on UDP answers a hello: the checks of the next session expect no old ack.
    link = SimLink(plan.robot, rng=4, q_a0=plan.actuations[0])
    with link:
        link.open()
        link.send(plan.actuations[1])
        assert link.receive().ack_seq == 0
    with link:
        assert link.open().ack_seq == -1 and link.sent_seq == -1


@pytest.mark.parametrize("dry_run", [True, False])
def test_the_closed_loop_timing_is_certified_before_any_command(plan, monkeypatch, dry_run):
    import dataclasses

    from tdcr_planner import reposition

    real = reposition.certify

    def timed_not_clear(robot, scene, configurations, **kw):
        cert = real(robot, scene, configurations, **kw)
        if len(configurations) > 2:  # the straight route's two corners pass, its timing not
            cert = dataclasses.replace(cert, collision_free=False, min_clearance_mm=-0.1)
        return cert

    monkeypatch.setattr(reposition, "certify", timed_not_clear)
    start = plan.actuations[0]
    link = CountingLink(plan.robot, rng=5, q_a0=start)
    with pytest.raises(tp.NotCertifiedError, match="timed at the control period for the closed loop"):
        tp.move(start + np.array([1.0, 0.0, 0.0, 0.0, 3.0]), link, scene=plan.scene, dry_run=dry_run)
    assert link.sessions == [0]


def test_a_closed_loop_that_ends_within_the_tolerance_where_the_model_is_not_clear_stays(plan):
    # The refiner held the robot 0.41 mm off this target to keep the estimated body's gap lower
    # bounds clear; the model's body there is inside obstacle 0: the settle's motion is not
    # certified, and not needed.
    target = np.array([-2.147, -2.403, -3.439, -5.254, 40.263])
    link = CountingLink(plan.robot, rng=86, q_a0=plan.actuations[0])
    result = tp.move(target, link, scene=plan.scene)
    assert len(link.sessions) == 3 and link.sessions[2] == 0 and result.commands == link.sessions[1]
    assert 0.3 < result.final_error_mm <= START_TOLERANCE_MM and result.moved
    assert result.approach.certificate.collision_free  # the route's; the settle's is not:
    here = plan.robot.clip_actuation(result.final_encoders)
    settle, _ = choose_route(plan.robot, plan.scene, here, target, period=link.period)
    assert not settle.certificate.collision_free and settle.certificate.min_clearance_mm < 0


def test_a_closed_loop_that_ends_short_of_the_target_moved_and_says_so(plan):
    # As above, but further than the start tolerance: no settle, and an error that says why.
    target = np.array([-3.373, -0.564, -1.188, -5.087, 32.798])
    link = CountingLink(plan.robot, rng=3822, q_a0=plan.actuations[0])
    with pytest.raises(LinkError, match="ended the route short of the target.*robot holds where it is"):
        tp.move(target, link, scene=plan.scene)
    assert len(link.sessions) == 3 and link.sessions[1] > 0 and link.sessions[2] == 0
    assert np.max(np.abs(link.plant.encoders() - target)) > START_TOLERANCE_MM


def test_move_from_encoders_a_quantum_past_the_bend_limit_starts_at_the_limit(plan):
    # A refiner held segment 1 at its bend limit and the encoders read a little past it: the
    # model cannot be certified there, the reading's projection onto the limits can.
    import dataclasses

    robot = plan.robot
    at_limit = robot.to_actuation(np.array([robot.bend_max, 0.5, 0.2, -1.0, 10.0]))
    past = at_limit * np.array([1.0001, 1.0001, 1.0, 1.0, 1.0])
    assert not robot.within_limits(robot.to_configuration(past))

    class PastLimitLink(SimLink):
        def open(self):
            return dataclasses.replace(super().open(), encoders=past.copy())

    far = tp.Scene(centers=[[500.0, 500.0, 500.0]], radii=[1.0], clearance=2.0, name="far")
    link = PastLimitLink(robot, rng=6, q_a0=at_limit)
    result = tp.move(at_limit * np.array([0.8, 0.8, 1.0, 1.0, 1.5]), link, scene=far, refiner="none")
    np.testing.assert_allclose(result.approach.start, at_limit, atol=1e-9)
    assert result.approach.certificate.collision_free and result.final_error_mm <= START_TOLERANCE_MM
