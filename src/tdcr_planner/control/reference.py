"""The offline plan as a time-indexed reference for the online controllers.

A plan is a dense configuration sequence without timing. :meth:`Reference.from_plan`
times it so that every actuator moves at no more than ``speed`` times its rate
limit and the tip and mid positions at no more than ``tip_speed`` (each plan
step takes as long as the most demanding of these needs), samples the
result at the control period, and holds the final configuration for
``hold_s`` seconds so that the controllers can settle on the goal. The
controllers then read fixed-length windows from any cycle index.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..planning.timing import DEFAULT_SPEED, DEFAULT_TIP_SPEED, sample_times

if TYPE_CHECKING:
    from ..planning.plan import Plan

__all__ = ["Reference", "ReferenceWindow", "sample_times", "DEFAULT_SPEED", "DEFAULT_TIP_SPEED"]


@dataclass(frozen=True)
class ReferenceWindow:
    """The reference over a prediction horizon of ``n`` steps from cycle k.

    Attributes
    ----------
    actuation : ndarray, shape (n + 1, 5)
        Reference actuation at cycles k .. k + n, mm.
    rate : ndarray, shape (n, 5)
        Reference actuation rate u_ref over each step, mm/s.
    state : ndarray, shape (n, 6)
        Reference state x_ref = (tip, mid) at cycles k + 1 .. k + n, mm.
    current : ndarray, shape (6,)
        Reference state at cycle k, mm.
    """

    actuation: np.ndarray
    rate: np.ndarray
    state: np.ndarray
    current: np.ndarray

    @property
    def horizon(self) -> int:
        """Number of steps n."""
        return len(self.rate)

    def held(self) -> ReferenceWindow:
        """The window that stays at cycle k: the reference's progress held over the horizon."""
        n = self.horizon
        return ReferenceWindow(np.repeat(self.actuation[:1], n + 1, axis=0), np.zeros_like(self.rate),
                               np.repeat(self.current[None], n, axis=0), self.current)


@dataclass(frozen=True)
class Reference:
    """A plan sampled at the control period.

    Attributes
    ----------
    period : float
        Control period T, s.
    actuation : ndarray, shape (C, 5)
        Reference actuation per cycle, mm.
    tip, mid : ndarray, shape (C, 3)
        Constant-curvature tip and mid positions of that actuation, mm.
    motion_cycles : int
        Cycles until the plan's end is reached (the rest is the hold).
    """

    period: float
    actuation: np.ndarray
    tip: np.ndarray
    mid: np.ndarray
    motion_cycles: int

    @classmethod
    def from_plan(cls, plan: Plan, period: float = 0.04, speed: float = DEFAULT_SPEED,
                  tip_speed: float = DEFAULT_TIP_SPEED, hold_s: float = 1.0) -> Reference:
        """Time the plan's dense actuation (see the module docstring).

        Parameters
        ----------
        plan : Plan
        period : float
            Control period, s.
        speed : float
            Fraction (0, 1] of the robot's actuation rate limits the reference
            may use; the rest is the controllers' authority to correct.
        tip_speed : float
            Largest speed of the tip and mid positions, mm/s (the default
            robot's tendon rates would otherwise sweep the tip at over
            100 mm/s, beyond what a 25 Hz loop with a tracker can follow).
        hold_s : float
            Time the final configuration is held after the motion, s.
        """
        if not 0 < speed <= 1:
            raise InputError(f"speed must be in (0, 1], got {speed!r}")
        if not period > 0:
            raise InputError(f"period must be > 0, got {period!r}")
        if not tip_speed > 0:
            raise InputError(f"tip_speed must be > 0, got {tip_speed!r}")
        if hold_s < 0:
            raise InputError(f"hold_s must be >= 0, got {hold_s!r}")
        robot = plan.robot
        a = plan.actuations
        t_plan = sample_times(plan, speed, tip_speed)
        motion = int(np.ceil(t_plan[-1] / period - 1e-9))
        t = np.arange(motion + 1 + int(round(hold_s / period))) * period
        if t_plan[-1] > 0:
            act = np.column_stack([np.interp(t, t_plan, a[:, i]) for i in range(5)])
        else:
            act = np.repeat(a[-1:], len(t), axis=0)
        q = robot.to_configuration(act)
        return cls(float(period), act, robot.tip_position(q), robot.mid_position(q), motion)

    def spliced(self, progress: int, indices: np.ndarray, added_motion: int) -> Reference:
        """This reference up to cycle ``progress`` (excluded), then its own cycles ``indices``
        (the first one ``progress``, so the actuation goes on without a jump): a replanned
        remainder (:mod:`.replan`). ``added_motion``: cycles the remainder adds to the motion."""
        keep = np.concatenate([np.arange(progress), np.asarray(indices, dtype=np.int64)])
        return Reference(self.period, self.actuation[keep], self.tip[keep], self.mid[keep],
                         self.motion_cycles + int(added_motion))

    @property
    def cycles(self) -> int:
        """Number of cycles C (motion and hold)."""
        return len(self.actuation)

    @property
    def duration(self) -> float:
        """Time of the last cycle, s."""
        return (self.cycles - 1) * self.period

    def window(self, k: int, n: int) -> ReferenceWindow:
        """The reference from cycle k over n steps; past the end, the final value is held."""
        idx = np.minimum(np.arange(k, k + n + 1), self.cycles - 1)
        act = self.actuation[idx]
        state = np.concatenate([self.tip[idx], self.mid[idx]], axis=-1)
        return ReferenceWindow(act, np.diff(act, axis=0) / self.period, state[1:], state[0])
