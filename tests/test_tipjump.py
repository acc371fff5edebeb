"""The step test of the tip pose's offset from the model (control/tipjump.py) on synthetic streams."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tdcr_planner.control.watchdog import CheckSettings, tip_jump_test
from tdcr_planner.errors import InputError
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
PERIOD, N = 0.04, 300


@pytest.fixture(scope="module")
def stream():
    """Encoders along the plan (N, 5), their model tips (N, 3), and an honest offset (N, 3) that
    bends smoothly, 3 mm at 0.5 Hz: a body lagging its model as the motion goes on."""
    plan = Plan.load(PLAN)
    u = np.linspace(0.0, 1.0, N)
    s = np.linspace(0.0, 1.0, len(plan.actuations))
    enc = np.stack([np.interp(u, s, plan.actuations[:, j]) for j in range(5)], axis=1)
    tips = np.array([plan.robot.tip_position(plan.robot.to_configuration(e)) for e in enc])
    t = PERIOD * np.arange(N)
    offset = 3.0 * np.stack([np.sin(np.pi * t), np.cos(np.pi * t), np.sin(0.5 * np.pi * t)], axis=1)
    return plan.robot, t, enc, tips + offset


def _first(robot, t, enc, tip, settings=None):
    """The first measurement whose step test fires and its step (None, None: none)."""
    test = tip_jump_test(robot, settings)
    for k in range(len(t)):
        jump = test.add(t[k], enc[k], tip[k])
        if jump is not None:
            return k, jump
    return None, None


@pytest.mark.parametrize("sigma", [0.0, 0.1, 0.5])
def test_an_honest_offset_that_bends_is_no_step(stream, sigma):
    robot, t, enc, tip = stream
    noisy = tip + sigma * np.random.default_rng(0).standard_normal(tip.shape)
    assert _first(robot, t, enc, noisy) == (None, None)
    test = tip_jump_test(robot)
    ratios = []
    for k in range(N):
        test.add(t[k], enc[k], noisy[k])
        if test.last is not None:
            ratios.append(test.last.size_mm / test.last.bound_mm)
    assert len(ratios) > N - 40 and max(ratios) < 1.0  # judged from its 20th or so measurement on


@pytest.mark.parametrize(("sigma", "size"), [(0.0, 5.0), (0.5, 5.0), (0.5, 10.0)])
def test_a_step_is_found_once_the_window_after_it_is_full(stream, sigma, size):
    robot, t, enc, tip = stream
    noisy = tip + sigma * np.random.default_rng(1).standard_normal(tip.shape)
    noisy[150:] += size * np.array([0.0, 0.6, -0.8])
    k, jump = _first(robot, t, enc, noisy)
    assert k is not None and 150 + 4 <= k <= 150 + 8  # the line after the step needs its 5 samples
    assert jump.size_mm == pytest.approx(size, abs=1.5) and jump.size_mm > jump.bound_mm
    assert jump.since == 5


def test_one_outlier_and_repeated_times_are_no_step(stream):
    robot, t, enc, tip = stream
    noisy = tip + 0.5 * np.random.default_rng(2).standard_normal(tip.shape)
    noisy[150] += np.array([20.0, 0.0, 0.0])  # one glitch of the tracker
    assert _first(robot, t, enc, noisy) == (None, None)
    test = tip_jump_test(robot)
    for k in range(40):
        assert test.add(t[k], enc[k], noisy[k]) is None
    # a repeat of the last measurement's time is not a new measurement: a jump there is ignored
    assert test.add(t[39], enc[39], noisy[39] + 50.0) is None


def test_a_slower_trackers_pose_is_taken_once_at_its_own_time(stream):
    # A tracker at a third of the feedback rate: each pose sent three times with its time. Taken
    # as three measurements at the feedbacks' encoders, the offset would be a staircase.
    robot, t, enc, tip = stream
    noisy = tip + 0.2 * np.random.default_rng(3).standard_normal(tip.shape)
    noisy[150:] += np.array([5.0, 0.0, 0.0])
    measured = 3 * (np.arange(N) // 3)  # the sample each feedback's pose was measured at
    test, found = tip_jump_test(robot), None
    for k in range(N):
        step = test.add(t[k], enc[k], noisy[measured[k]], tip_t=t[measured[k]])
        if step is not None:
            found = found or k
    assert found is not None and 150 <= found <= 150 + 3 * 5 + 2  # 5 poses after the step
    # the same poses, each measured half a period before its feedback: compared with the
    # encoders interpolated to that time, an honest stream is no step
    late = tip + 0.2 * np.random.default_rng(4).standard_normal(tip.shape)
    test = tip_jump_test(robot)
    for k in range(1, N):
        half = 0.5 * (enc[k - 1] + enc[k])
        pose = late[k] + robot.tip_position(robot.to_configuration(half)) - robot.tip_position(
            robot.to_configuration(enc[k]))
        assert test.add(t[k], enc[k], pose, tip_t=t[k] - 0.5 * PERIOD) is None
    assert test.last is not None and test.last.size_mm < 0.5 * test.last.bound_mm


def test_settings_are_checked():
    with pytest.raises(InputError, match=r"jump_window = 2 must be an integer in 3..1000"):
        CheckSettings(jump_window=2)
    with pytest.raises(InputError, match=r"jump_floor_mm = -1.0 must be a positive number"):
        CheckSettings(jump_floor_mm=-1.0)


def test_a_few_outliers_close_together_are_no_step(stream):
    # Each glitch spreads over the 2 m windows that hold it: four of them within 40 measurements
    # leave most of the last 50 windows scattered, and a reference taken as the median of the
    # windows' scatter would grow with them until a glitch at a line's end looks like a step.
    robot, t, enc, tip = stream
    noisy = tip + 0.5 * np.random.default_rng(5).standard_normal(tip.shape)
    for k, sign in zip((140, 151, 162, 173, 184), (1, -1, 1, -1, 1), strict=True):
        noisy[k] += sign * np.array([20.0, 0.0, 0.0])
    assert _first(robot, t, enc, noisy) == (None, None)


def test_a_late_pose_is_compared_with_the_encoders_of_its_own_time():
    # The tracker's latency grows from 20 to 140 ms at 2.4 s (its pipeline slowed): compared with
    # each feedback's own encoders its offset would step by the motion of those 120 ms.
    plan = Plan.load(PLAN)
    robot, n, period = plan.robot, 150, PERIOD
    s = np.linspace(0.0, 1.0, len(plan.actuations))
    duration = n * period

    def enc_at(t):
        return np.array([np.interp(t / duration, s, plan.actuations[:, j]) for j in range(5)])

    def tip_at(t):
        return robot.tip_position(robot.to_configuration(enc_at(t)))

    t = period * np.arange(n)
    latency = np.where(t < 2.4, 0.02, 0.14)
    noise = 0.1 * np.random.default_rng(5).standard_normal((n, 3))
    poses = np.array([tip_at(max(tk - lk, 0.0)) for tk, lk in zip(t, latency, strict=True)]) + noise
    stepped = np.linalg.norm(poses[60] - tip_at(t[60]) - (poses[59] - tip_at(t[59])))
    assert stepped > 3.0  # what a comparison at the feedback's encoders would see
    timed, untimed = tip_jump_test(robot), tip_jump_test(robot)
    faults = {"timed": None, "untimed": None}
    for k in range(n):
        for name, test, at in (("timed", timed, t[k] - latency[k]), ("untimed", untimed, None)):
            if test.add(t[k], enc_at(t[k]), poses[k], tip_t=at) is not None and faults[name] is None:
                faults[name] = k
    assert faults["timed"] is None and faults["untimed"] is not None
