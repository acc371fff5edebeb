"""Whether a measured value can come from the robot at all: actuation limits and reach.

The controller's checks of a live robot (:mod:`tdcr_planner.control.watchdog`) and the offline
estimator (``tdcr-planner estimate``) both refuse values no robot can report, so that a value
such as 1e308 never reaches the shape estimator.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["ABSURD_MM", "ACTUATION_TOL_MM", "REACH_MARGIN_MM", "actuation_excess", "reach_mm", "reachable",
           "reachable_mask"]

#: A length beyond this (1 km) is no robot's: refused without further arithmetic (which could overflow).
ABSURD_MM = 1e6
#: How far an encoder may read outside the robot's actuation limits (noise, calibration), mm.
ACTUATION_TOL_MM = 0.5
#: Margin beyond the robot's longest reach before a tip position is unreachable, mm.
REACH_MARGIN_MM = 50.0


def actuation_excess(robot: Robot, q_a: ArrayLike) -> np.ndarray:
    """How far each of the actuations ``q_a`` (..., 5) mm lies outside the robot's limits, (..., 5) mm.

    An actuation with an absurd value (beyond :data:`ABSURD_MM`) comes back as its magnitudes,
    unprojected.
    """
    q_a = np.asarray(q_a, dtype=float)
    absurd = np.any(np.abs(q_a) > ABSURD_MM, axis=-1, keepdims=True)
    return np.where(absurd, np.abs(q_a), np.abs(robot.clip_actuation(np.where(absurd, 0.0, q_a)) - q_a))


def reach_mm(robot: Robot, margin: float = REACH_MARGIN_MM) -> float:
    """The farthest a body point can be from the base origin (base, translation, body) + ``margin``, mm."""
    return float(robot.base_length + max(abs(robot.z_min), abs(robot.z_max)) + robot.total_length + margin)


def reachable(robot: Robot, position: ArrayLike, margin: float = REACH_MARGIN_MM) -> bool:
    """Whether ``position`` (3,) mm is finite and within :func:`reach_mm` of the base origin."""
    return bool(reachable_mask(robot, np.asarray(position, dtype=float).reshape(1, 3), margin)[0])


def reachable_mask(robot: Robot, positions: ArrayLike, margin: float = REACH_MARGIN_MM) -> np.ndarray:
    """:func:`reachable` of each of the positions (n, 3) mm, (n,) bool."""
    p = np.asarray(positions, dtype=float)
    limit = reach_mm(robot, margin)
    # the box test first: the norm of an absurd value (1e308) would overflow
    box = np.all(np.abs(p) <= limit, axis=1)
    return box & (np.linalg.norm(np.where(box[:, None], p, 0.0), axis=1) <= limit)
