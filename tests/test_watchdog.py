"""The controller's checks of the robot (control/watchdog.py): one test per fault, and a healthy run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tdcr_planner.control.watchdog import CheckSettings, RobotChecks, RobotFault
from tdcr_planner.errors import InputError
from tdcr_planner.link.base import (
    STATUS_ESTOP,
    STATUS_LIMIT,
    STATUS_REJECTED,
    STATUS_SENSOR_INVALID,
    Feedback,
)
from tdcr_planner.model.robot import Robot

ROBOT = Robot.default()
Q0 = ROBOT.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))
PERIOD = 0.04
STEP = np.array([0.2, -0.1, 0.15, 0.05, 0.3])  # mm per cycle, within the rate limits


def healthy(k, q, rng=None):
    """The feedback of a robot that applied command ``k`` (target ``q``) exactly, at time (k+1) periods."""
    cfg = ROBOT.to_configuration(q)
    noise = 0.0 if rng is None else rng.normal(0, 0.01, 5)
    return Feedback(t=(k + 1) * PERIOD, encoders=q + noise, tip_position=ROBOT.tip_position(cfg),
                    tip_direction=ROBOT.tip_direction(cfg), status=0, ack_seq=k)


def at(k0, **changes):
    """A fault: the feedback of command ``k0`` changed."""
    return lambda k, fb: dataclasses.replace(fb, **changes) if k == k0 else fb


def since(k0, **changes):
    """A fault: every feedback from command ``k0`` on changed."""
    return lambda k, fb: dataclasses.replace(fb, **changes) if k >= k0 else fb


def target(k):
    """Command ``k``'s target: back and forth, inside the limits."""
    return Q0 + STEP * (10 - abs(k % 20 - 10))


def drive(checks, n, fault=None, first=None, jitter=0.0, rng=None):
    """Run ``n`` cycles; ``fault(k, fb) -> fb`` corrupts the feedback. Returns the cleaned feedbacks."""
    checks.start(first or Feedback(0.0, Q0.copy(), None, None, 0, -1), 0.0)
    out = []
    for k in range(n):
        q = target(k)
        checks.sent(k, q)
        fb = healthy(k, q, rng)
        if fault is not None:
            fb = fault(k, fb)
        t_ctrl = (k + 1) * PERIOD + (0 if rng is None else rng.uniform(0, jitter))
        out.append(checks.check(k + 1, fb, t_ctrl))
    return out


def test_a_healthy_robot_with_noise_jitter_and_dropouts_passes():
    rng = np.random.default_rng(0)

    def dropouts(k, fb):
        if k % 7 == 3:  # the tracker lost the tip: sensor invalid, encoders still good
            return dataclasses.replace(fb, tip_position=None, tip_direction=None,
                                       status=STATUS_SENSOR_INVALID)
        return None if k % 11 == 5 else fb  # and a lost datagram now and then

    out = drive(RobotChecks(ROBOT), 120, dropouts, jitter=0.02, rng=rng)
    assert sum(fb is None for fb in out) == sum(k % 11 == 5 and k % 7 != 3 for k in range(120))


@pytest.mark.parametrize(("mode", "fault", "cycle", "message"), [
    ("limits", at(9, encoders=np.array([30.0, 0, 0, 0, 100.0])),
     10, r"encoder_limits: encoders \[30, 0, 0, 0, 100\] mm are 40 mm outside the robot's "
         r"actuation limits on z_T \(tolerance 0\.5 mm\)"),
    ("absurd encoder", at(4, encoders=np.array([1e308, 0, 0, 0, 10.0])), 5, r"encoder_limits: .* on q11"),
    ("nan encoders", since(4, encoders=np.full(5, np.nan)),
     7, r"nonphysical: encoders not finite \(3 feedbacks in a row\)"),
    ("absurd tip", since(4, tip_position=np.array([0, 0, 1e308])),
     7, r"nonphysical: tip position \[0, 0, 1e\+308\] mm is not finite or beyond the robot's reach "),
    ("tracking", lambda k, fb: dataclasses.replace(fb, encoders=fb.encoders + [0, 0, 0, 0, 3.0]) if k >= 1
     else fb,  # following the commands, but 3 mm off them on z_T
     4, r"tracking: the encoders do not follow the commands: 3 mm off on z_T \(tolerance 2 mm\) for 3 "),
    ("stuck", since(1, encoders=Q0 + STEP),
     # encoders stuck at command 0's target while z_T is commanded on at 0.3 mm per cycle
     10, r"following: the robot does not follow the commands: z_T moved 0\.3 mm of the 11\.1 mm commanded "
         r"over the last 10 feedbacks"),
    ("backwards clock", at(6, t=0.1),
     7, r"robot_clock: the robot's timestamp went backwards: 0\.100000 s after 0\.240000 s"),
    ("frozen clock", since(4, t=0.2),
     7, r"robot_clock: the robot's timestamp did not advance \(frozen at 0\.200000 s for 3 feedbacks\)"),
    ("stale clock", lambda k, fb: dataclasses.replace(fb, t=0.04 + (fb.t - 0.04) * 0.5),
     # the robot's clock advances half as fast: 0.02 s behind per cycle, > 0.2 s after 11 cycles; the
     # first two stale ones count as missing
     14, r"robot_clock: the robot's timestamps fell 0\.2\d+ s behind the controller's clock for 3 "),
    ("ack ahead", at(3, ack_seq=8),
     4, r"ack_seq: the robot acknowledges command 8, which was never sent \(last sent: 3\)"),
    ("ack backwards", at(6, ack_seq=1),
     7, r"ack_seq: ack_seq went backwards: 1 after 5"),
    ("ack stalled", lambda k, fb: dataclasses.replace(fb, ack_seq=min(k, 3)),
     9, r"ack_seq: the robot has acknowledged command 3 for 5 feedbacks while commands up to 8 were sent"),
    ("ack frozen at the hello", since(0, ack_seq=-1),
     5, r"ack_seq: the robot has acknowledged no command \(only the hello\) for 5 feedbacks while commands "
        r"up to 4 were sent"),
    ("delay ramp", lambda k, fb: dataclasses.replace(fb, t=fb.t - 0.015 * fb.t),
     # the feedback's delay grows by 0.015 s per s: 0.2 s plus the drift allowance (0.2 ms/s) after
     # 13.5 s, and 3 in a row
     340, r"robot_clock: the robot's timestamps fell 0\.2\d+ s behind the controller's clock for 3 "),
    ("estop bit", at(2, status=STATUS_ESTOP),
     3, r"status: the robot reports estop \(bit 0\) \(status 1\)"),
    ("limit bit", at(2, status=STATUS_LIMIT),
     3, r"status: the robot reports limit hit \(bit 1\) \(status 2\)"),
    ("reject bit", at(2, status=STATUS_REJECTED | STATUS_LIMIT),
     3, r"status: the robot reports limit hit \(bit 1\), command rejected \(bit 2\) \(status 6\)"),
])
def test_each_fault_stops_the_run_with_its_name_and_cycle(mode, fault, cycle, message):
    with pytest.raises(RobotFault, match=rf"^robot fault at cycle {cycle}: {message}") as info:
        drive(RobotChecks(ROBOT), 400, fault)
    assert info.value.cycle == cycle and info.value.fault == message.split(":")[0]


@pytest.mark.parametrize(("ppm", "stale"), [(150, False), (300, True)])
def test_a_robot_clock_within_200_ppm_of_the_controllers_is_not_stale(ppm, stale):
    # two crystal clocks differ by up to 200 ppm: allowed; a tight stale_s (5 ms) makes it matter
    # within 1500 cycles (60 s): 300 ppm is 100 ppm beyond the allowance, 5 ms behind after 50 s
    def slow(k, fb):
        return dataclasses.replace(fb, t=fb.t * (1 - ppm * 1e-6))
    checks = RobotChecks(ROBOT, CheckSettings(stale_s=0.005))
    if stale:
        with pytest.raises(RobotFault, match=r"robot_clock: the robot's timestamps fell 0\.005\d* s behind"):
            drive(checks, 1500, slow)
    else:
        assert all(fb is not None for fb in drive(checks, 1500, slow))


def test_acknowledgements_lagging_ever_more_commands_are_a_fault():
    # ack advances every other period, so it never stalls, but falls behind by one every two
    def lagging(k, fb):
        ack = k - min(k // 2, 4)
        return dataclasses.replace(fb, ack_seq=ack, encoders=target(ack))  # where that command went
    with pytest.raises(RobotFault, match=r"^robot fault at cycle 13: ack_seq: the robot's acknowledgements "
                                         r"lag 4 commands behind the last one sent \(8 acknowledged, 12 "
                                         r"sent; at most 3\) for 5 feedbacks"):
        drive(RobotChecks(ROBOT, CheckSettings(ack_lag_max=3)), 40, lagging)


def test_a_robot_that_stops_under_a_rate_limited_controller_is_a_following_fault():
    """The controller commands at most one rate-limited step (0.8 mm) ahead of the measured encoders,
    so the tracking check never sees more than 0.8 mm: the following check must."""
    checks = RobotChecks(ROBOT)
    enc = Q0.copy()
    checks.start(Feedback(0.0, enc.copy(), None, None, 0, -1), 0.0)
    goal = Q0 + np.array([0, 0, 0, 0, 40.0])
    stop = 30
    with pytest.raises(RobotFault) as info:
        for k in range(200):
            q = enc + np.clip(goal - enc, -0.8, 0.8)
            checks.sent(k, q)
            if k < stop:  # honest until then, then stands still
                enc = q
            checks.check(k + 1, Feedback((k + 1) * PERIOD, enc.copy(), None, None, 0, k), (k + 1) * PERIOD)
    assert info.value.fault == "following"
    assert (info.value.cycle - stop) * PERIOD <= 0.5


def test_absurd_values_never_reach_the_estimator():
    absurd = np.array([0, 0, 1e308])
    twice = at(2, tip_position=absurd), at(3, tip_position=absurd)
    out = drive(RobotChecks(ROBOT), 6, lambda k, fb: twice[0](k, twice[1](k, fb)))
    assert out[2].tip_position is None and out[2].tip_direction is None and out[3].tip_position is None
    assert out[4].tip_position is not None  # a good one resets the count
    out = drive(RobotChecks(ROBOT), 4, at(1, encoders=np.full(5, np.inf)))
    assert out[1] is None and out[2] is not None


def test_settings_are_checked():
    with pytest.raises(InputError, match=r"tracking_tol_mm = -1\.0 must be a positive number"):
        CheckSettings(tracking_tol_mm=-1.0)
    with pytest.raises(InputError, match=r"invalid_periods = 0 must be an integer in 1\.\.1000"):
        CheckSettings(invalid_periods=0)
