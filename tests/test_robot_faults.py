"""A fault-injecting robot over UDP: each fault stops the run within 3 periods, holds, says bye, exit 5."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from link_helpers import IdealPlant, IdealSensors, wait_for
from tdcr_planner.cli import main
from tdcr_planner.control import OpenLoop
from tdcr_planner.control.loop import run_closed_loop
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.watchdog import RobotFault
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link import protocol as p
from tdcr_planner.link.base import STATUS_ESTOP, STATUS_LIMIT, STATUS_REJECTED, LinkError
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
FROM = 10  # feedback is corrupted from the FROM-th on (the answer to the hello is the 0-th)


class FaultyRobot(SimServer):
    """The simulated robot (ideal plant), whose feedback from the FROM-th on is corrupted by ``fault``."""

    def __init__(self, robot, q_a0, fault, **options):
        super().__init__(robot, IdealPlant(q_a0), IdealSensors(), **options)
        self.fault, self.sent_feedback, self.corrupted = fault, 0, set()

    def _network(self, direction, data, addr, now):
        if direction == "out":
            msg = p.decode(data, key=self.key, from_robot=True)
            if isinstance(msg, p.FeedbackMessage):
                if self.sent_feedback >= FROM:
                    data = p.encode(self.fault(msg), self.key)
                    self.corrupted.add(msg.seq)
                self.sent_feedback += 1
        super()._network(direction, data, addr, now)


class WatchedLink(UdpLink):
    """Counts the fresh feedbacks the loop got from the first corrupted one on."""

    def __init__(self, server, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.server, self.corrupted_seen = server, 0

    def receive(self):
        fb = super().receive()
        if fb is not None and (self.corrupted_seen or self._fb_seq in self.server.corrupted):
            self.corrupted_seen += 1
        return fb


def off_track(encoders):
    """5 mm off the set point on z_T, towards the middle of its range (so within the limits)."""
    return encoders + np.array([0, 0, 0, 0, 5.0 * np.sign(30.0 - encoders[4])])


FAULTS = {
    "encoder_limits": lambda m: dataclasses.replace(m, encoders=np.array([30.0, 0, 0, 0, 100.0])),
    "nonphysical": lambda m: dataclasses.replace(m, tip_position=np.array([0.0, 0.0, 1e308])),
    "tracking": lambda m: dataclasses.replace(m, encoders=off_track(m.encoders)),
    "robot_clock frozen": lambda m: dataclasses.replace(m, t_ns=10**9),
    "robot_clock backwards": lambda m: dataclasses.replace(m, t_ns=1),
    "ack_seq": lambda m: dataclasses.replace(m, ack_seq=m.ack_seq + 100),
    "status limit": lambda m: dataclasses.replace(m, status=m.status | STATUS_LIMIT),
    "status rejected": lambda m: dataclasses.replace(m, status=m.status | STATUS_REJECTED),
}


@pytest.fixture(scope="module")
def plan():
    return Plan.load(PLAN)


def _run(plan, fault, links, log_path=None):
    """Run ``plan`` open loop against a robot with ``fault``; the link is appended to ``links``."""
    robot, q0 = plan.robot, plan.actuations[0]
    server = FaultyRobot(robot, q0, fault, rate=25.0)
    reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.2)
    with server:
        links.append(WatchedLink(server, robot, *server.address, period=0.04, start=q0))
        try:
            run_closed_loop(plan, links[-1], OpenLoop(robot), reference=reference, log_path=log_path)
        finally:
            assert wait_for(lambda: server.state().peer is None)  # bye received


@pytest.mark.slow
@pytest.mark.parametrize("mode", list(FAULTS))
def test_each_fault_stops_the_run_within_three_periods_and_holds(plan, mode, tmp_path):
    links = []
    with pytest.raises(RobotFault) as info:
        _run(plan, FAULTS[mode], links, log_path=tmp_path / "run.csv")
    fault = info.value
    assert fault.fault == mode.split()[0]
    assert str(fault).startswith(f"robot fault at cycle {fault.cycle}: {fault.fault}: ")
    # named within three periods of feedback from the first corrupted one (a period without any,
    # on a loaded machine, does not count)
    assert 1 <= links[0].corrupted_seen <= 3
    log = read_run_log(tmp_path / "run.csv")
    assert len(log["cycle"]) == fault.cycle  # every cycle before the fault logged, none after
    # the last command logged as sent is what the robot holds (the link re-sent it before bye)
    sent = np.array([log[f"sent_{a}"][-1] for a in ("q11", "q12", "q21", "q22", "z_T")])
    assert np.all(np.isfinite(sent))


def test_estop_stops_the_run(plan):
    with pytest.raises(LinkError, match=r"is in its safe state \(estop, status bit 0"):
        _run(plan, lambda m: dataclasses.replace(m, status=m.status | STATUS_ESTOP), [])


def test_the_cli_exits_5_naming_the_fault_with_version_2(plan, tmp_path, capsys):
    key = bytes(range(32))
    key_file = tmp_path / "robot.key"
    key_file.write_text(key.hex())
    server = FaultyRobot(plan.robot, plan.actuations[0], FAULTS["encoder_limits"], rate=25.0, key=key)
    log = tmp_path / "run.csv"
    with server:
        code = main(["run", "--plan", str(PLAN), "--use-plan-scene",
                     "--link", server.url, "--key-file", str(key_file),
                     "--log", str(log), "--refiner", "none", "--speed", "1", "--tip-speed", "80"])
        assert wait_for(lambda: server.state().peer is None)
    hashed, err = capsys.readouterr().err.split("\n", 1)  # the scene, then the error
    assert hashed.startswith("tdcr-planner: scene ") and " SHA-256 " in hashed
    assert code == 5
    # 10 to 13 periods in: during the pre-flight's 12 (cycles -11 .. 0) or just after
    assert re.match(r"tdcr-planner: error: run stopped: robot fault at cycle (-1[01]|-[0-9]|[0-1]): ", err)
    assert "encoder_limits: encoders [30, 0, 0, 0, 100] mm are 40 mm outside the robot's actuation " in err
    assert f"(log of the completed cycles: {log})" in err


def test_a_simulated_body_gone_non_finite_stops_the_run_and_is_never_safe(plan):
    from tdcr_planner.link.base import TrueState
    from tdcr_planner.link.sim import SimLink

    class Broken(SimLink):
        def truth(self):
            backbone = super().truth().backbone
            return TrueState(np.full_like(backbone, np.nan)) if self.t > 0.2 else TrueState(backbone)

    link = Broken(plan.robot, rng=0, q_a0=plan.actuations[0])
    with pytest.raises(RobotFault, match=r"robot fault at cycle 6: nonphysical: the simulated robot's true "
                                         r"body is not finite"):
        run_closed_loop(plan, link, OpenLoop(plan.robot))


def test_the_cli_names_the_cycle_of_an_estop(plan, tmp_path, capsys):
    server = FaultyRobot(plan.robot, plan.actuations[0],
                         lambda m: dataclasses.replace(m, status=m.status | STATUS_ESTOP), rate=25.0)
    log = tmp_path / "run.csv"
    with server:
        code = main(["run", "--plan", str(PLAN), "--use-plan-scene", "--link", server.url, "--log", str(log),
                     "--refiner", "none", "--speed", "1", "--tip-speed", "80", "--settle-s", "0"])
        assert wait_for(lambda: server.state().peer is None)
    err = capsys.readouterr().err.splitlines()[-1]
    assert code == 5
    cycle = int(re.match(r"tdcr-planner: error: run stopped at cycle (\d+): robot at .* is in its safe state "
                         r"\(estop", err).group(1))
    assert len(read_run_log(log)["cycle"]) == cycle


def test_the_cli_says_an_estop_came_in_the_pre_flight(plan, tmp_path, capsys):
    # From the FROM-th feedback on, inside the pre-flight's settling window: no motion cycle ran yet.
    server = FaultyRobot(plan.robot, plan.actuations[0],
                         lambda m: dataclasses.replace(m, status=m.status | STATUS_ESTOP), rate=25.0)
    with server:
        code = main(["run", "--plan", str(PLAN), "--use-plan-scene", "--link", server.url,
                     "--log", str(tmp_path / "run.csv"), "--refiner", "none"])
        assert wait_for(lambda: server.state().peer is None)
    err = capsys.readouterr().err.splitlines()[-1]
    assert code == 5
    assert re.match(r"tdcr-planner: error: run stopped in the pre-flight, holding at the start: robot at .* "
                    r"is in its safe state \(estop", err), err


def _slow_tracker(every):
    """A tracker at 1/``every`` of the feedback rate: each pose sent ``every`` times, stamped with
    its own measurement time (``mocap_t_ns``)."""
    held = {}

    def fault(m):
        if not held or held["count"] % every == 0:
            held.update(pose=(m.tip_position, m.tip_direction, m.mocap_t_ns))
        held["count"] = held.get("count", 0) + 1
        position, direction, stamp = held["pose"]
        return dataclasses.replace(m, tip_position=position, tip_direction=direction, mocap_t_ns=stamp)
    return fault


def test_a_tracker_slower_than_the_feedback_is_no_fault(plan, tmp_path):
    # At 80 mm/s a pose sent again three times trails the encoders by up to 6 mm: compared as a
    # new measurement with the encoders of each feedback it would be a step every third one.
    links = []
    _run(plan, _slow_tracker(3), links, log_path=tmp_path / "run.csv")
    assert links[0].corrupted_seen > 50
    # the log holds the poses the estimator took, a repeat as missing: `estimate` replaying it
    # takes what the run took
    log = read_run_log(tmp_path / "run.csv")
    tips = np.array([log[f"tip_{c}"] for c in "xyz"], dtype=float).T
    assert 0.25 < np.isfinite(tips[:, 0]).mean() < 0.45  # a third of the rows: one pose in three feedbacks
