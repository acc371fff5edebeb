"""The actuation rate limit over one period, shared by the controllers, the UDP link, the simulated
robot server and the simulated plant (each imports it without pulling in the others' packages)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["limit_step"]


def limit_step(robot: Robot, start: ArrayLike, target: ArrayLike, period: float, *,
               straight: bool = False) -> tuple[np.ndarray, bool]:
    """Move from ``start`` toward ``target`` no further than ``robot.actuation_rate_max * period``.

    Parameters
    ----------
    robot : Robot
        Supplies ``actuation_rate_max`` (5,), mm/s.
    start, target : array_like, shape (5,)
        Actuations, mm.
    period : float
        Time the move may take, s.
    straight : bool
        False: each axis is limited on its own, as independent drives (and the
        MPC's box of rate bounds) are; the direction of the move may turn.
        True: one scale for all axes, so the result stays on the segment from
        ``start`` to ``target``, inside the (convex) limit set when both are.

    Returns
    -------
    q : ndarray, shape (5,)
        The limited actuation, mm. It is not clipped onto the actuation
        limits: callers that need that clip where their contract says.
    limited : bool
        Whether the rate limit shortened the move.
    """
    start = np.asarray(start, dtype=float)
    delta = np.asarray(target, dtype=float) - start
    max_step = robot.actuation_rate_max * period
    if straight:
        # an axis that does not move allows any scale: its ratio is +inf, not a step divided by 1e-300
        # (which overflows for a long period and warns)
        moving = np.abs(delta) > 0
        ratio = np.divide(max_step, np.abs(delta), out=np.full(delta.shape, np.inf), where=moving)
        scale = min(1.0, float(np.min(ratio)))
        return start + scale * delta, scale < 1.0
    return start + np.clip(delta, -max_step, max_step), bool(np.any(np.abs(delta) > max_step))
