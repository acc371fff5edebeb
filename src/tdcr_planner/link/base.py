"""The interface the closed loop uses to talk to a robot, whatever carries it.

The loop (:mod:`tdcr_planner.control.loop`) only sees :class:`RobotLink`: the
in-process simulated robot and the UDP client (PROTOCOL.md) both implement it,
so the loop does not know which one it has.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Literal, Self

import numpy as np
from numpy.typing import ArrayLike

from ..io.feedback import (
    STATUS_ESTOP,
    STATUS_LIMIT,
    STATUS_REJECTED,
    STATUS_SENSOR_INVALID,
    Feedback,
    TrueState,
)

if TYPE_CHECKING:
    from ..world.tracking import ObstacleReport

# The feedback record is re-exported: links are where users meet it.
__all__ = ["Feedback", "TrueState", "RobotLink", "LinkError", "STATUS_ESTOP", "STATUS_LIMIT",
           "STATUS_REJECTED", "STATUS_SENSOR_INVALID", "REAL_ROBOT_MARKERS"]


#: Why body markers are not recorded over a real robot's link (the end of an error message).
REAL_ROBOT_MARKERS = ("a real robot has no true body to record: its markers come from a motion-capture "
                      "system, merged into the log as columns m1_x, m1_y, m1_z, ... (docs/calibration.md)")


class LinkError(RuntimeError):
    """The robot cannot be reached, refused the session or stopped answering."""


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

    def true_body(self, arc_lengths: ArrayLike) -> np.ndarray | None:
        """A simulated robot's true body points (K, 3) mm at ``arc_lengths`` (K,) mm from the start
        of segment 1 (what body markers on it would show); None for a real one."""
        return None

    def limit(self, q_a: np.ndarray) -> np.ndarray:
        """The target (5,) mm that :meth:`send` would put on the wire for ``q_a`` now (after any
        clamping and rate limiting the link does); :meth:`send` of ``q_a`` then sends exactly it."""
        return np.asarray(q_a, dtype=float).reshape(5).copy()

    @property
    def sent_seq(self) -> int | None:
        """Sequence number of the last command sent, as :attr:`Feedback.ack_seq` counts (-1: none
        yet); None when the link cannot tell."""
        return None

    def hold(self) -> None:  # noqa: B027 - a link whose robot holds by itself needs nothing here
        """Ask the robot to stay where it is going (re-send the last target), before stopping a run."""

    def counters(self) -> dict[str, int]:
        """Counts of dropped or missing datagrams by reason (empty when not applicable)."""
        return {}

    def obstacle_report(self) -> ObstacleReport | None:
        """The newest obstacle positions the robot side reported (PROTOCOL.md, obstacles): K rows,
        mm, NaN for an obstacle not seen, stamped in the run's time (s since the first motion
        command; negative before it). None when the link carries no tracker or none came yet."""
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> Literal[False]:
        self.close()
        return False
