"""The 25 Hz closed loop on the simulated friction robot: safety, the log, missing data, pacing."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.control import MPCRefiner, OpenLoop
from tdcr_planner.control.loop import run_closed_loop
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link.base import RobotLink
from tdcr_planner.link.sim import SimLink
from tdcr_planner.world.scene import Scene

REQUIRED = ("t", "est_min_clearance_mm", "true_min_clearance_mm", "estimator_ms", "refiner_ms", "status")


@pytest.fixture(scope="module")
def case1_plan():
    return via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA)


def sim(plan, seed=1):
    return SimLink(plan.robot, rng=seed, q_a0=plan.actuations[0])


class Wrapped(RobotLink):
    """A link seen only through the RobotLink interface; drops feedback on chosen cycles."""

    def __init__(self, inner, drop=(), realtime=False):
        self.inner, self.drop, self.realtime, self.period = inner, set(drop), realtime, inner.period
        self.k, self.closed = 0, False

    def open(self):
        return self.inner.open()

    def send(self, q_a):
        self.inner.send(q_a)

    def receive(self):
        self.k += 1
        fb = self.inner.receive()
        return None if self.k in self.drop else fb

    def close(self):
        self.closed = True
        self.inner.close()

    def truth(self):
        return self.inner.truth()


@pytest.mark.slow
def test_closed_loop_on_case1_stays_safe_where_the_open_loop_collides(case1_plan, tmp_path):
    robot = case1_plan.robot
    assert case1_plan.metrics["collision_free"]  # safe for the constant-curvature model ...
    open_loop = run_closed_loop(case1_plan, sim(case1_plan), OpenLoop(robot))
    assert open_loop.collided and open_loop.intruded == (0,)  # ... but not for the friction robot
    hybrid = run_closed_loop(case1_plan, sim(case1_plan), MPCRefiner(robot, case1_plan.scene),
                             log_path=tmp_path / "run.csv")
    assert hybrid.collided is False and hybrid.intruded == ()
    assert hybrid.min_true_clearance_mm > case1_plan.scene.clearance
    assert hybrid.final_tip_error_mm < 2.0
    assert hybrid.status_counts.get("fallback", 0) == 0
    log = read_run_log(tmp_path / "run.csv")
    assert len(log["t"]) == hybrid.cycles
    # The summary also covers the state after the last command, which has no row.
    assert np.min(log["true_min_clearance_mm"]) >= hybrid.min_true_clearance_mm - 1e-6


def test_log_is_complete_after_an_interrupted_run(case1_plan, tmp_path):
    path = tmp_path / "run.csv"

    def stop(k, row):
        if k == 7:
            raise KeyboardInterrupt

    res = run_closed_loop(case1_plan, sim(case1_plan), MPCRefiner(case1_plan.robot, case1_plan.scene),
                          log_path=path, callback=stop)
    assert res.interrupted and res.cycles == 8
    log = read_run_log(path)
    assert all(c in log for c in REQUIRED)
    np.testing.assert_allclose(log["t"], 0.04 * np.arange(8))
    assert np.all(np.isfinite(log["true_min_clearance_mm"])) and np.all(np.isfinite(log["refiner_ms"]))
    assert set(log["status"]) <= {"solved", "max_iterations"}


def test_an_exception_mid_run_keeps_the_log_and_closes_the_link(case1_plan, tmp_path):
    path = tmp_path / "run.csv"
    link = Wrapped(sim(case1_plan))

    def fail(k, row):
        if k == 4:
            raise RuntimeError("operator abort")

    with pytest.raises(RuntimeError, match="^operator abort$"):
        run_closed_loop(case1_plan, link, OpenLoop(case1_plan.robot), log_path=path, callback=fail)
    assert link.closed
    lines = path.read_text().splitlines()
    assert lines[0].split(",")[:3] == ["cycle", "t", "status"] and len(lines) == 1 + 5
    # A row cut off mid-write (a killed process) is ignored by the reader.
    path.write_text("\n".join(lines) + "\n" + lines[-1][:20])
    assert len(read_run_log(path)["t"]) == 5


def test_missing_feedback_runs_the_prediction_only(case1_plan, tmp_path):
    link = Wrapped(sim(case1_plan), drop={2, 3, 4, 9})
    res = run_closed_loop(case1_plan, link, OpenLoop(case1_plan.robot), log_path=tmp_path / "run.csv",
                          max_cycles=12)
    assert res.cycles == 12 and res.missing_feedback == 4
    log = read_run_log(tmp_path / "run.csv")
    np.testing.assert_array_equal(np.nonzero(log["measured"] == 0)[0], [2, 3, 4, 9])
    assert list(log["ukf_status"][[2, 3, 4, 9]]) == ["missing"] * 4
    assert np.isnan(log["tip_x"][2]) and np.isfinite(log["tip_x"][1])
    # The encoders of the last feedback are kept while none arrives.
    np.testing.assert_array_equal(log["q11"][2:5], [log["q11"][1]] * 3)


def test_realtime_link_is_paced_and_missed_deadlines_counted(case1_plan):
    inner = SimLink(case1_plan.robot, rng=1, q_a0=case1_plan.actuations[0], period=0.02)
    ctl = OpenLoop(case1_plan.robot, period=0.02)
    res = run_closed_loop(case1_plan, Wrapped(inner, realtime=True), ctl, max_cycles=6,
                          callback=lambda k, row: time.sleep(0.03) if k >= 3 else None)
    assert res.cycles == 6
    assert res.missed_deadlines >= 3  # every cycle from the fourth on ends after its deadline
    assert 0 < res.achieved_rate_hz < 50.0


def test_controller_and_link_periods_must_agree(case1_plan):
    with pytest.raises(ValueError, match=r"^controller period 0.05 s differs from the link's 0.04 s$"):
        run_closed_loop(case1_plan, sim(case1_plan), OpenLoop(case1_plan.robot, period=0.05))


def test_a_link_whose_robot_is_not_at_the_plans_start_is_refused_before_any_command(case1_plan, tmp_path):
    from tdcr_planner.link.base import LinkError

    off = case1_plan.actuations[0] + np.array([0.0, 0.8, 0.0, 0.0, 0.0])
    link = SimLink(case1_plan.robot, rng=1, q_a0=off)
    with pytest.raises(LinkError, match=r"differ from the plan's start by 0.8\d mm on q12"):
        run_closed_loop(case1_plan, link, OpenLoop(case1_plan.robot, period=link.period),
                        log_path=tmp_path / "run.csv")
    assert link.sent_seq == -1


def test_a_failed_qp_is_logged_with_its_reason(case1_plan, tmp_path):
    from tdcr_planner.control import MPCSettings

    ctl = MPCRefiner(case1_plan.robot, case1_plan.scene, MPCSettings(osqp_max_iter=1))
    res = run_closed_loop(case1_plan, sim(case1_plan), ctl, log_path=tmp_path / "run.csv", max_cycles=3)
    assert res.status_counts == {"fallback": 3}
    log = read_run_log(tmp_path / "run.csv")
    assert list(log["message"]) == ["OSQP: maximum iterations reached; sent the plan's command"] * 3


def test_a_scene_without_obstacles_is_safe_with_infinite_clearance(case1_plan, tmp_path):

    empty = Scene(name="empty")
    res = run_closed_loop(case1_plan, sim(case1_plan), MPCRefiner(case1_plan.robot, empty), scene=empty,
                          log_path=tmp_path / "run.csv", max_cycles=5)
    assert res.collided is False and res.intruded == ()
    assert res.min_true_clearance_mm == np.inf and res.min_est_clearance_mm == np.inf
    assert np.all(np.isnan(read_run_log(tmp_path / "run.csv")["true_min_clearance_mm"]))


class _ScaledDirection(RobotLink):
    """A simulated robot whose tracker reports tip directions that are not unit vectors."""

    def __init__(self, inner, scale):
        self.inner, self.scale = inner, scale
        self.period, self.realtime = inner.period, False

    def _scaled(self, fb):
        import dataclasses

        return dataclasses.replace(fb, tip_direction=self.scale * np.asarray(fb.tip_direction))

    def open(self):
        return self._scaled(self.inner.open())

    def send(self, q_a):
        self.inner.send(q_a)

    def receive(self):
        return self._scaled(self.inner.receive())

    def close(self):
        self.inner.close()

    def truth(self):
        return self.inner.truth()


def test_loop_takes_no_tip_direction_far_from_unit_length_and_normalises_near_ones(tmp_path):
    # The UKF fitted a direction of length 2 (or 0) as it came: gated 5 times, then accepted, and
    # the estimate bent to match it (an 8.8 mm final tip error against such a robot over UDP).
    from control_plans import CASE1_TIGHT_VIA, via_plan
    from tdcr_planner.control import OpenLoop
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.io.runlog import read_run_log
    from tdcr_planner.link.sim import SimLink

    plan = via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA)
    for scale, status in ((2.0, "missing"), (0.0, "missing"), (1.02, "ok")):
        link = _ScaledDirection(SimLink(plan.robot, rng=1, q_a0=plan.actuations[0]), scale)
        res = run_closed_loop(plan, link, OpenLoop(plan.robot), log_path=tmp_path / "run.csv",
                              max_cycles=10)
        log = read_run_log(tmp_path / "run.csv")
        assert res.cycles == 10
        assert set(log["ukf_status"]) == {status}, scale
        assert res.missing_feedback == (10 if status == "missing" else 0)
