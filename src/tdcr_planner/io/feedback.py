"""What a robot reports each period: the feedback record and its status bits (docs/PROTOCOL.md).

Shared by whatever produces feedback (the simulated sensors, :mod:`tdcr_planner.sim`)
and whatever carries or reads it (the links, :mod:`tdcr_planner.link`, and the
loop), so that neither depends on the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Feedback", "TrueState", "STATUS_ESTOP", "STATUS_LIMIT", "STATUS_REJECTED",
           "STATUS_SENSOR_INVALID"]

# Feedback status bits (docs/PROTOCOL.md).
STATUS_ESTOP = 1 << 0
STATUS_LIMIT = 1 << 1
STATUS_REJECTED = 1 << 2
STATUS_SENSOR_INVALID = 1 << 3


@dataclass(frozen=True)
class Feedback:
    """One robot measurement.

    Attributes
    ----------
    t : float
        Robot's clock, s.
    encoders : ndarray, shape (5,)
        Measured actuation (q11, q12, q21, q22, z_T), mm (decoupled convention,
        :meth:`tdcr_planner.model.robot.Robot.to_actuation`).
    tip_position : ndarray, shape (3,) or None
        Measured tip position, mm; None when the tracker had no valid sample.
    tip_direction : ndarray, shape (3,) or None
        Measured unit tip direction; None with ``tip_position``.
    status : int
        Bit field of ``STATUS_*``.
    ack_seq : int
        Sequence number of the last command the robot applied (-1: none yet).
    tip_t : float or None
        Robot's clock when the tip pose was measured, s (the wire's ``mocap_t_ns``; a tracker
        slower than the feedback sends one pose in several feedbacks); None: at ``t``.
    """

    t: float
    encoders: np.ndarray
    tip_position: np.ndarray | None
    tip_direction: np.ndarray | None
    status: int = 0
    ack_seq: int = -1
    tip_t: float | None = None


@dataclass
class TrueState:
    """Ground truth only a simulated robot can give (for logging, never for control).

    Attributes
    ----------
    backbone : ndarray, shape (m, 3)
        True backbone points from the start of segment 1 to the tip, mm.
    """

    backbone: np.ndarray
