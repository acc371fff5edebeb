"""The interface the closed loop uses to talk to a robot, whatever carries it.

The loop (:mod:`tdcr_planner.control.loop`) only sees :class:`RobotLink`: the
in-process simulated robot and the UDP client (PROTOCOL.md) both implement it,
so the loop does not know which one it has.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

__all__ = ["Feedback", "RobotLink", "LinkError", "STATUS_ESTOP", "STATUS_LIMIT",
           "STATUS_REJECTED", "STATUS_SENSOR_INVALID"]

# Feedback status bits (PROTOCOL.md).
STATUS_ESTOP = 1 << 0
STATUS_LIMIT = 1 << 1
STATUS_REJECTED = 1 << 2
STATUS_SENSOR_INVALID = 1 << 3


class LinkError(RuntimeError):
    """The robot cannot be reached, refused the session or stopped answering."""


@dataclass(frozen=True)
class Feedback:
    """One robot measurement.

    Attributes
    ----------
    t : float
        Robot's clock, s.
    encoders : ndarray, shape (5,)
        Measured actuation (q11, q12, q21, q22, z_T), mm (decoupled convention,
        :meth:`tdcr_planner.robot.Robot.to_actuation`).
    tip_position : ndarray, shape (3,) or None
        Measured tip position, mm; None when the tracker had no valid sample.
    tip_direction : ndarray, shape (3,) or None
        Measured unit tip direction; None with ``tip_position``.
    status : int
        Bit field of ``STATUS_*``.
    ack_seq : int
        Sequence number of the last command the robot applied (-1: none yet).
    """

    t: float
    encoders: np.ndarray
    tip_position: np.ndarray | None
    tip_direction: np.ndarray | None
    status: int = 0
    ack_seq: int = -1


@dataclass
class TrueState:
    """Ground truth only a simulated robot can give (for logging, never for control).

    Attributes
    ----------
    backbone : ndarray, shape (m, 3)
        True backbone points from the start of segment 1 to the tip, mm.
    """

    backbone: np.ndarray


class RobotLink(abc.ABC):
    """A connection to one robot, driven by the loop once per control period.

    Attributes
    ----------
    period : float
        Control period, s (0.04 for the paper's 25 Hz).
    realtime : bool
        True when the robot runs on the wall clock (UDP): the loop must then
        pace itself. False for the in-process simulation, which advances one
        period per :meth:`exchange`.
    """

    period: float = 0.04
    realtime: bool = False

    @abc.abstractmethod
    def open(self) -> Feedback:
        """Start the session and return the first feedback (the robot's initial state).

        Raises LinkError when the robot does not answer.
        """

    @abc.abstractmethod
    def send(self, q_a: np.ndarray) -> None:
        """Send an absolute actuation target q_A (5,), mm."""

    @abc.abstractmethod
    def receive(self) -> Feedback | None:
        """The newest feedback of this period, or None when it is missing or stale."""

    @abc.abstractmethod
    def close(self) -> None:
        """End the session (the robot holds its position)."""

    def truth(self) -> TrueState | None:
        """Ground truth of a simulated robot; None for a real one."""
        return None

    def counters(self) -> dict[str, int]:
        """Counts of dropped or missing datagrams by reason (empty when not applicable)."""
        return {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
