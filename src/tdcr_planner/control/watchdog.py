"""The controller's checks of the robot: each feedback is checked before the estimator sees it.

A robot (or its link) that reports something impossible, or stops doing what it is told, must
stop the run, not steer it. :class:`RobotChecks` looks at every feedback of a run and raises
:class:`RobotFault` (a :class:`~tdcr_planner.link.base.LinkError`, so ``tdcr-planner run``
holds, says bye and exits 5) naming the fault and the cycle when:

- ``encoder_limits``: a finite encoder reading is outside the robot file's actuation limits by
  more than ``limit_tol_mm``;
- ``tracking``: the encoders differ from the command the robot acknowledges by more than
  ``tracking_tol_mm`` on ``tracking_periods`` fresh feedbacks in a row;
- ``following``: over the last ``following_periods`` fresh feedbacks, the commands asked an
  actuation to move at least ``tracking_tol_mm`` in all (per feedback, the acknowledged command
  less the encoders of the feedback before) and the encoders moved less than
  ``following_fraction`` of that. Each controller
  rate-limits its command from the measured encoders, so the command never leads a stuck robot by
  much and ``tracking`` alone cannot see it; the sum of what was asked grows while it stands still;
- ``robot_clock``: the robot's timestamp goes backwards, or does not advance over
  ``frozen_periods`` fresh feedbacks in a row (frozen; a robot may send two feedbacks of one
  measurement time, e.g. its answer to the hello and its first tick's), or falls more than
  ``stale_s`` behind the controller's clock on ``stale_periods`` feedbacks in a row (stale: old
  measurements sent anew). The clock offset is the smallest lag since the start (the least
  delayed feedback), and a lag beyond it by more than ``stale_s`` plus ``clock_drift`` per second
  of the run is stale: a robot clock that runs at a slightly different rate is not a fault, a
  delay that keeps growing is;
- ``ack_seq``: the acknowledged command was never sent (ahead of the last one sent), goes
  backwards, stays the same (the hello's included) for ``ack_stall_periods`` fresh feedbacks while
  newer commands went out, or lags more than ``ack_lag_max`` commands behind the last one sent on
  ``ack_stall_periods`` fresh feedbacks in a row;
- ``status``: the robot reports estop (bit 0), a limit hit (bit 1) or a rejected command (bit 2);
- ``consistency``: the estimator's normalised innovation squared (6 degrees of freedom per tip
  measurement), each capped at its own chi-square quantile so that one glitch weighs little,
  averaged over the last ``consistency_window`` measurements, is above the chi-square bound of
  that many at false-alarm probability ``consistency_p``: the tip pose and the encoders disagree
  persistently (a biased tracker, a slipped marker, a moved base). See :meth:`RobotChecks.innovation`.
  Also ``consistency``: the tip position's offset from the model's tip at the encoders steps by
  more than an honest body's offset bends as it moves (:mod:`~tdcr_planner.control.tipjump`:
  two line fits over ``jump_window`` measurements each, bounded by the tracker's own noise,
  ``jump_floor_mm`` and the motion's own bends); the windowed test would see such a bias late,
  once the estimator has taken it up into its shape. A tip pose stamped (``Feedback.tip_t``)
  after its feedback, or not finite, is taken as measured at the feedback's time; one measured
  more than ``stale_s`` before it is stale and treated as missing, and ``stale_periods`` such
  feedbacks in a row are a ``robot_clock`` fault (is ``mocap_t_ns`` on the robot's clock?); one
  stamped no later than the last one passed on (a slower tracker's repeat) is missing too, and a
  repeat counts as stale only once more than twice ``stale_s`` old (a frozen tracker). An
  unstamped pose is taken by the estimator at the feedback's time; the step test takes one sent
  again unchanged once;
- ``nonphysical``: ``invalid_periods`` feedbacks in a row whose encoders are not finite or whose
  tip position is not finite or farther from the base than the robot can reach. Such a value never
  reaches the estimator: the feedback (encoders) or the tip pose alone is treated as missing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2

from ..errors import InputError
from ..link.base import STATUS_ESTOP, STATUS_LIMIT, STATUS_REJECTED, Feedback, LinkError
from ..link.protocol import SEQ_MOD, seq_after
from ..model.plausibility import ACTUATION_TOL_MM, REACH_MARGIN_MM, actuation_excess, reach_mm, reachable
from .tipjump import TipJumpTest

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["RobotChecks", "CheckSettings", "RobotFault", "FAULTS", "tip_jump_test"]

#: Fault names, as :attr:`RobotFault.fault` gives them.
FAULTS = ("encoder_limits", "tracking", "robot_clock", "ack_seq", "status", "nonphysical", "following",
          "consistency")
_NAMES = ("q11", "q12", "q21", "q22", "z_T")
_STATUS_BITS = ((STATUS_ESTOP, "estop (bit 0)"), (STATUS_LIMIT, "limit hit (bit 1)"),
                (STATUS_REJECTED, "command rejected (bit 2)"))
_SENT_KEPT = 64  # commands remembered for matching acknowledgements
_TIP_DOF = 6  # a tip measurement: position (3) and direction (3)


def _fmt(values: np.ndarray) -> str:
    """Numbers for a message, absurd ones included (rounding 1e308 would overflow)."""
    return "[" + ", ".join(f"{float(v):.6g}" for v in values) + "]"


class RobotFault(LinkError):
    """The robot did something a working robot does not; the run must stop.

    Attributes
    ----------
    fault : str
        One of :data:`FAULTS`.
    cycle : int
        Control cycle at which it was detected.
    """

    def __init__(self, fault: str, cycle: int, detail: str) -> None:
        super().__init__(f"robot fault at cycle {cycle}: {fault}: {detail}")
        self.fault = fault
        self.cycle = cycle


@dataclass(frozen=True)
class CheckSettings:
    """Tolerances of :class:`RobotChecks` (the defaults suit the paper's robot at 25 Hz).

    Attributes
    ----------
    limit_tol_mm : float
        How far an encoder may read outside the actuation limits (noise), mm.
    tracking_tol_mm : float
        Largest difference between an encoder and the acknowledged command, mm.
    tracking_periods : int
        Fresh feedbacks in a row beyond ``tracking_tol_mm`` that make a fault.
    stale_s : float
        How far the robot's clock may fall behind the controller's, s.
    frozen_periods : int
        Fresh feedbacks in a row with the timestamp of the one before that make a fault.
    stale_periods : int
        Stale feedbacks in a row that make a fault; fewer are treated as missing (PROTOCOL.md:
        feedback too old is missing), so that one delayed datagram does not stop a run.
    ack_stall_periods : int
        Fresh feedbacks in a row acknowledging the same command, while newer ones were sent.
    invalid_periods : int
        Feedbacks in a row with non-finite or unreachable values that make a fault.
    reach_margin_mm : float
        Margin beyond the robot's longest reach before a tip position is unreachable, mm.
    following_periods : int
        Fresh feedbacks over which the encoders' progress is compared with what was commanded.
    following_fraction : float
        Least part (0..1) of the commanded motion the encoders must make over that window.
    clock_drift : float
        Largest rate difference between the robot's clock and the controller's, s per s (the
        default, 200 ppm, covers two crystal clocks of 50-100 ppm each; a larger allowance lets a
        growing delay pass longer before it is stale).
    ack_lag_max : int
        Most commands the acknowledged one may lag behind the last one sent.
    consistency_window : int
        Tip measurements over which the normalised innovation squared is averaged.
    consistency_p : float
        False-alarm probability of one window of a consistent filter (0..1); also that of one
        step test from the tracker's noise.
    jump_window : int
        Tip measurements per line of the step test (:mod:`~tdcr_planner.control.tipjump`), >= 3.
    jump_floor_mm : float
        How far an honest offset of the tip from the model's may bend within the step test's
        windows while the motion goes straight, mm.
    jump_motion_share : float
        The part of the motion's own departure from straight lines (the model's tip, mm, and the
        encoders times ``jump_encoder_gain``) that an honest offset may step by.
    jump_encoder_gain : float
        Millimetres of tip offset allowed per millimetre of the encoders' departure from
        straight lines (an actuation that reverses moves a friction robot's body after a lag).
    """

    limit_tol_mm: float = ACTUATION_TOL_MM
    tracking_tol_mm: float = 2.0
    tracking_periods: int = 3
    stale_s: float = 0.2
    frozen_periods: int = 2
    stale_periods: int = 3
    ack_stall_periods: int = 5
    invalid_periods: int = 3
    reach_margin_mm: float = REACH_MARGIN_MM
    following_periods: int = 10
    following_fraction: float = 0.25
    clock_drift: float = 2e-4
    ack_lag_max: int = 12
    consistency_window: int = 20
    consistency_p: float = 1e-6
    jump_window: int = 5
    jump_floor_mm: float = 1.0
    jump_motion_share: float = 0.6
    jump_encoder_gain: float = 2.0

    def __post_init__(self) -> None:
        for name in ("limit_tol_mm", "tracking_tol_mm", "stale_s", "reach_margin_mm", "clock_drift",
                     "jump_floor_mm", "jump_motion_share", "jump_encoder_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"{name} = {value!r} must be a positive number")
        for name in ("following_fraction", "consistency_p"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value < 1):
                raise InputError(f"{name} = {value!r} must be in (0, 1)")
        for name in ("tracking_periods", "ack_stall_periods", "invalid_periods", "frozen_periods",
                     "stale_periods", "following_periods", "ack_lag_max", "consistency_window"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 1 <= value <= 1000):
                raise InputError(f"{name} = {value!r} must be an integer in 1..1000")
        if not (isinstance(self.jump_window, int) and 3 <= self.jump_window <= 1000):
            raise InputError(f"jump_window = {self.jump_window!r} must be an integer in 3..1000")


def tip_jump_test(robot: Robot, settings: CheckSettings | None = None) -> TipJumpTest:
    """The step test of ``consistency`` (:class:`~tdcr_planner.control.tipjump.TipJumpTest`) with
    the ``jump_*`` and ``consistency_p`` settings (default: :class:`CheckSettings`' defaults)."""
    s = CheckSettings() if settings is None else settings
    return TipJumpTest(robot, window=s.jump_window, floor_mm=s.jump_floor_mm,
                       motion_share=s.jump_motion_share, encoder_gain=s.jump_encoder_gain, p=s.consistency_p,
                       keep_s=s.stale_s)


class RobotChecks:
    """Check each feedback of one run against the robot's limits and the commands sent.

    Parameters
    ----------
    robot : Robot
        Actuation limits and lengths.
    settings : CheckSettings, optional
    """

    def __init__(self, robot: Robot, settings: CheckSettings | None = None) -> None:
        self.robot = robot
        self.settings = CheckSettings() if settings is None else settings
        self._reach = reach_mm(robot, self.settings.reach_margin_mm)
        self._sent: dict[int, np.ndarray] = {}
        self._sent_order: deque[int] = deque()
        self._last_sent_seq: int | None = None
        self._start: np.ndarray | None = None
        self._last_t: float | None = None
        self._offset: float | None = None  # smallest lag t_ctrl - t since the start, s
        self._t0_ctrl = 0.0
        self._last_ack: int | None = None
        self._ack_same = self._ack_late = self._off_track = self._invalid = self._frozen = self._stale = 0
        self._prev_enc: np.ndarray | None = None
        # per fresh feedback: (commanded step since the previous one, encoders' step), mm (5,) each
        self._steps: deque[tuple[np.ndarray, np.ndarray]] = deque()
        n = self.settings.consistency_window
        self._d2: deque[float] = deque(maxlen=n)
        self._d2_cap = float(chi2.ppf(1 - self.settings.consistency_p, _TIP_DOF))
        self._d2_bound = float(chi2.ppf(1 - self.settings.consistency_p, _TIP_DOF * n)) / n
        self._acks = True
        self._jump = tip_jump_test(robot, self.settings)
        self._unstamped: tuple[np.ndarray, float] | None = None  # last unstamped tip (3,) mm, first seen s
        self._stale_tips = 0
        self._tip_t: float | None = None  # robot time of the last stamped tip pose passed on, s
        self._seen_tip_t: float | None = None  # and of the last one seen, passed on or not

    # ------------------------------------------------------------------ inputs
    def start(self, first: Feedback | None, t_ctrl: float, acks: bool = True) -> Feedback:
        """Check the first feedback (the robot's initial state, before any command).

        ``acks``: whether the link numbers its commands as the feedback acknowledges them
        (:attr:`RobotLink.sent_seq <tdcr_planner.link.base.RobotLink.sent_seq>`); without, the
        ``ack_seq`` and tracking checks are off.
        """
        self._acks = bool(acks)
        self._t0_ctrl = float(t_ctrl)
        fb = self.check(0, first, t_ctrl)
        if fb is None:  # the loop needs a start state
            raise RobotFault("nonphysical", 0, "the robot's first feedback has no finite encoders")
        self._start = np.asarray(fb.encoders, dtype=float).copy()
        return fb

    def sent(self, seq: int, q_a: np.ndarray) -> None:
        """Record the command ``q_a`` (5,) mm sent on the wire as ``seq`` (the link's numbering)."""
        seq = int(seq) % SEQ_MOD
        self._sent[seq] = np.asarray(q_a, dtype=float).copy()
        self._sent_order.append(seq)
        if len(self._sent_order) > _SENT_KEPT:
            self._sent.pop(self._sent_order.popleft(), None)
        self._last_sent_seq = seq

    def check(self, cycle: int, fb: Feedback | None, t_ctrl: float) -> Feedback | None:
        """The feedback the estimator may use (None: missing), or RobotFault.

        Parameters
        ----------
        cycle : int
            Control cycle (for the fault message).
        fb : Feedback or None
            The link's fresh feedback of this period (None: none arrived).
        t_ctrl : float
            Controller clock at the receipt, s (wall clock for a real-time link, ``cycle * period``
            for a simulated one).
        """
        if fb is None:
            return None
        encoders = np.asarray(fb.encoders, dtype=float)
        if not np.all(np.isfinite(encoders)):
            self._count_invalid(cycle, "encoders not finite")
            return None
        self._check_limits(cycle, encoders)
        self._check_status(cycle, fb.status)
        if self._check_clock(cycle, float(fb.t), t_ctrl):
            return None  # stale: as missing
        if self._acks:
            self._check_ack(cycle, fb.ack_seq)
            self._check_tracking(cycle, encoders, fb.ack_seq)
            self._check_following(cycle, encoders, fb.ack_seq)
        tip = fb.tip_position
        if tip is not None:
            tip = np.asarray(tip, dtype=float)
            if not reachable(self.robot, tip, self.settings.reach_margin_mm):
                self._count_invalid(cycle, f"tip position {_fmt(tip)} mm is not finite or "
                                           f"beyond the robot's reach ({self._reach:.0f} mm)")
                return replace(fb, tip_position=None, tip_direction=None)
            if fb.tip_direction is not None and not np.all(np.isfinite(fb.tip_direction)):
                self._count_invalid(cycle, "tip direction not finite")
                return replace(fb, tip_position=None, tip_direction=None)
        fb = self._tip_time(cycle, fb)
        self._check_jump(cycle, fb, encoders, None if fb.tip_position is None else tip)
        self._invalid = 0
        return fb

    def pose_encoders(self, fb: Feedback) -> np.ndarray:
        """The encoders (5,) mm at the time ``fb``'s tip pose was measured (``fb`` as :meth:`check`
        passed it on): interpolated between the feedbacks' encoders for a pose stamped before
        ``fb.t`` (a tracker's latency), else ``fb``'s own. The estimator compares the pose with
        the model at these, so that a late pose of a moving robot is not taken for an
        inconsistent one."""
        encoders = np.asarray(fb.encoders, dtype=float)
        if fb.tip_position is None or fb.tip_t is None or fb.tip_t >= fb.t:
            return encoders
        at = self._jump.encoders_at(float(fb.tip_t))
        return encoders if at is None else at

    def innovation(self, cycle: int, distance: float | None) -> None:
        """Take the estimator's Mahalanobis distance of this cycle's tip measurement (None: no
        measurement); RobotFault ``consistency`` when the window's mean of its square is beyond bound."""
        if distance is None or not math.isfinite(distance):
            return
        self._d2.append(min(float(distance) ** 2, self._d2_cap))
        if len(self._d2) < self.settings.consistency_window:
            return
        mean = sum(self._d2) / len(self._d2)
        if mean > self._d2_bound:
            raise RobotFault("consistency", cycle,
                             f"tip pose inconsistent with the encoders for {len(self._d2)} cycles (mean "
                             f"normalised innovation squared {mean:.3g} over the last {len(self._d2)} tip "
                             f"measurements, bound {self._d2_bound:.3g}): a biased tracker, a slipped marker "
                             "or a moved base?")

    # ------------------------------------------------------------------ checks
    def _tip_time(self, cycle: int, fb: Feedback) -> Feedback:
        """``fb`` with its tip pose's time as the estimator, the step test and the log all take it:
        one stamped after ``t`` (PROTOCOL.md: at most ``t_ns``) or not finite is taken at ``t``, so
        that later poses are not taken for repeats of it; one measured more than ``stale_s`` before
        ``t`` is stale, the pose missing (the step test keeps the encoders of that long only), and
        ``stale_periods`` stale poses in a row are a ``robot_clock`` fault (a pose sent again with
        the same stamp, a slower tracker's, is no new one: it counts only once it is more than
        twice ``stale_s`` old, a frozen tracker's); one stamped no later than the last one passed
        on (such a repeat) is missing too, so that `estimate` replaying the log takes what the
        run took. An unstamped pose (None) stays None: measured at ``t``."""
        if fb.tip_position is None or fb.tip_t is None:
            return fb
        t, tip_t = float(fb.t), float(fb.tip_t)
        if not math.isfinite(tip_t) or tip_t > t:
            fb, tip_t = replace(fb, tip_t=t), t
        if tip_t != self._seen_tip_t:
            self._seen_tip_t = tip_t
        elif t - tip_t <= 2.0 * self.settings.stale_s + 1e-9:
            # the last pose sent again (a slower tracker's, a dropout's): missing, and no evidence
            # of a clock apart; one grown older than twice stale_s is a frozen tracker's, as stale
            return replace(fb, tip_position=None, tip_direction=None)
        # a nanosecond's slack: a latency of whole periods is not stale by the clocks' rounding
        self._stale_tips = self._stale_tips + 1 if t - tip_t > self.settings.stale_s + 1e-9 else 0
        if self._stale_tips >= self.settings.stale_periods:
            raise RobotFault("robot_clock", cycle,
                             f"the tip poses were measured {t - tip_t:.3f} s before their feedback for "
                             f"{self._stale_tips} feedbacks in a row (more than {self.settings.stale_s:g} s: "
                             "is mocap_t_ns on the robot's clock, and the tracker not frozen?)")
        if self._stale_tips or (self._tip_t is not None and tip_t <= self._tip_t):
            return replace(fb, tip_position=None, tip_direction=None)
        self._tip_t = tip_t
        return fb

    def _check_jump(self, cycle: int, fb: Feedback, encoders: np.ndarray, tip: np.ndarray | None) -> None:
        tip_t = fb.tip_t
        if tip is not None and tip_t is None:
            # unstamped: a pose sent again unchanged (a slower tracker's) is not a new measurement
            # for the step test, which would see the staircase as steps
            if self._unstamped is None or not np.array_equal(tip, self._unstamped[0]):
                self._unstamped = (tip.copy(), float(fb.t))
            tip_t = self._unstamped[1]
        jump = self._jump.add(float(fb.t), encoders, tip, tip_t)
        if jump is not None:
            raise RobotFault("consistency", cycle,
                             f"tip pose inconsistent with the encoders for {jump.since} cycles (the tip "
                             f"position's offset from the model's tip at the encoders stepped by "
                             f"{jump.size_mm:.3g} mm, bound {jump.bound_mm:.3g} mm): a biased tracker, a "
                             "slipped marker or a moved base?")

    def _count_invalid(self, cycle: int, what: str) -> None:
        self._invalid += 1
        if self._invalid >= self.settings.invalid_periods:
            raise RobotFault("nonphysical", cycle, f"{what} ({self._invalid} feedbacks in a row)")

    def _check_limits(self, cycle: int, encoders: np.ndarray) -> None:
        off = actuation_excess(self.robot, encoders)
        k = int(np.argmax(off))
        if off[k] > self.settings.limit_tol_mm:
            raise RobotFault("encoder_limits", cycle,
                             f"encoders {_fmt(encoders)} mm are {off[k]:.3g} mm outside the "
                             f"robot's actuation limits on {_NAMES[k]} (tolerance "
                             f"{self.settings.limit_tol_mm:g} mm)")

    def _check_status(self, cycle: int, status: int) -> None:
        bits = [name for bit, name in _STATUS_BITS if int(status) & bit]
        if bits:
            raise RobotFault("status", cycle, f"the robot reports {', '.join(bits)} (status {int(status)})")

    def _check_clock(self, cycle: int, t: float, t_ctrl: float) -> bool:
        """Whether the feedback is stale (RobotFault for a clock fault)."""
        if self._last_t is not None and t < self._last_t:
            raise RobotFault("robot_clock", cycle, f"the robot's timestamp went backwards: {t:.6f} s after "
                                                   f"{self._last_t:.6f} s")
        self._frozen = self._frozen + 1 if t == self._last_t else 0
        if self._frozen >= self.settings.frozen_periods:
            raise RobotFault("robot_clock", cycle, f"the robot's timestamp did not advance (frozen at "
                                                   f"{t:.6f} s for {self._frozen + 1} feedbacks)")
        self._last_t = t
        lag = t_ctrl - t
        self._offset = lag if self._offset is None else min(self._offset, lag)
        behind = lag - self._offset - self.settings.clock_drift * max(0.0, t_ctrl - self._t0_ctrl)
        self._stale = self._stale + 1 if behind > self.settings.stale_s else 0
        if self._stale >= self.settings.stale_periods:
            raise RobotFault("robot_clock", cycle, f"the robot's timestamps fell {behind:.3f} s behind the "
                                                   f"controller's clock for {self._stale} feedbacks in a row "
                                                   "(stale measurements; tolerance "
                                                   f"{self.settings.stale_s:g} s)")
        return self._stale > 0

    def _check_ack(self, cycle: int, ack: int) -> None:
        last_sent = self._last_sent_seq
        if ack < 0:  # nothing acknowledged yet (the hello's seq): a stall once commands went out
            if self._last_ack is not None:
                raise RobotFault("ack_seq", cycle, f"ack_seq went back to none after {self._last_ack}")
            self._ack_same = self._ack_same + 1 if last_sent is not None else 0
            if self._ack_same >= self.settings.ack_stall_periods:
                raise RobotFault("ack_seq", cycle, f"the robot has acknowledged no command (only the hello) "
                                                   f"for {self._ack_same} feedbacks while commands up to "
                                                   f"{last_sent} were sent")
            return
        ack %= SEQ_MOD
        if last_sent is None or (ack != last_sent and seq_after(ack, last_sent)):
            raise RobotFault("ack_seq", cycle, f"the robot acknowledges command {ack}, which was never sent "
                                               f"(last sent: {'none' if last_sent is None else last_sent})")
        if self._last_ack is not None and ack != self._last_ack and not seq_after(ack, self._last_ack):
            raise RobotFault("ack_seq", cycle, f"ack_seq went backwards: {ack} after {self._last_ack}")
        stalled = ack == self._last_ack and ack != last_sent
        self._ack_same = self._ack_same + 1 if stalled else 0
        self._last_ack = ack
        if self._ack_same >= self.settings.ack_stall_periods:
            raise RobotFault("ack_seq", cycle, f"the robot has acknowledged command {ack} for "
                                               f"{self._ack_same} feedbacks while commands up to {last_sent} "
                                               "were sent")
        lag = (last_sent - ack) % SEQ_MOD
        self._ack_late = self._ack_late + 1 if lag > self.settings.ack_lag_max else 0
        if self._ack_late >= self.settings.ack_stall_periods:
            raise RobotFault("ack_seq", cycle, f"the robot's acknowledgements lag {lag} commands behind the "
                                               f"last one sent ({ack} acknowledged, {last_sent} sent; at "
                                               f"most {self.settings.ack_lag_max}) for {self._ack_late} "
                                               "feedbacks")

    def _check_tracking(self, cycle: int, encoders: np.ndarray, ack: int) -> None:
        expected = self._start if ack < 0 else self._sent.get(ack % SEQ_MOD)
        if expected is None:
            return
        err = np.abs(encoders - expected)
        k = int(np.argmax(err))
        self._off_track = self._off_track + 1 if err[k] > self.settings.tracking_tol_mm else 0
        if self._off_track >= self.settings.tracking_periods:
            raise RobotFault("tracking", cycle,
                             f"the encoders do not follow the commands: {err[k]:.3g} mm off on {_NAMES[k]} "
                             f"(tolerance {self.settings.tracking_tol_mm:g} mm) for {self._off_track} "
                             "feedbacks in a row")

    def _check_following(self, cycle: int, encoders: np.ndarray, ack: int) -> None:
        """Compare the encoders' progress with the sum of the commanded steps over the window.

        Each step asked is the acknowledged command less the encoders of the feedback before: a
        command lost or applied late is then asked for once, when the robot says it has it."""
        prev, self._prev_enc = self._prev_enc, encoders.copy()
        target = self._start if ack < 0 else self._sent.get(ack % SEQ_MOD)
        if prev is None or target is None:
            return
        self._steps.append((target - prev, encoders - prev))
        n = self.settings.following_periods
        if len(self._steps) > n:
            self._steps.popleft()
        if len(self._steps) < n:
            return
        asked = np.sum([s[0] for s in self._steps], axis=0)
        moved = np.sum([s[1] for s in self._steps], axis=0)
        made = np.sign(asked) * moved  # progress in the direction asked, mm
        short = (np.abs(asked) >= self.settings.tracking_tol_mm) & \
            (made < self.settings.following_fraction * np.abs(asked))
        if np.any(short):
            k = int(np.argmax(np.where(short, np.abs(asked), -np.inf)))
            raise RobotFault("following", cycle,
                             f"the robot does not follow the commands: {_NAMES[k]} moved {made[k]:.3g} mm "
                             f"of the {abs(asked[k]):.3g} mm commanded over the last {n} feedbacks "
                             f"(at least {self.settings.following_fraction:g} of it expected)")
