"""When a plan's dense samples are reached at a given speed: the timing a run follows and a view shows.

Both the online reference (:mod:`tdcr_planner.control.reference`) and the
plan view (:mod:`tdcr_planner.viz.views`) time a plan this way; it lives
with the plan so that neither has to import the other.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..model.robot import Robot
    from .plan import Plan

__all__ = ["DEFAULT_SPEED", "DEFAULT_TIP_SPEED", "sample_times", "configuration_times"]

#: Defaults of the timing: fraction of the actuation rate limits, and tip and mid speed, mm/s.
DEFAULT_SPEED = 0.5
DEFAULT_TIP_SPEED = 25.0


def sample_times(plan: Plan, speed: float = DEFAULT_SPEED,
                 tip_speed: float = DEFAULT_TIP_SPEED) -> np.ndarray:
    """When the timed reference reaches each of the plan's dense samples, s: shape (M,), from 0.

    Each step takes as long as its most demanding actuator (at ``speed`` times
    its rate limit) or its tip or mid displacement (at ``tip_speed`` mm/s)
    needs; :meth:`~tdcr_planner.control.reference.Reference.from_plan` checks the arguments.
    """
    return configuration_times(plan.robot, plan.configurations, speed, tip_speed)


def configuration_times(robot: Robot, configurations: ArrayLike, speed: float = DEFAULT_SPEED,
                        tip_speed: float = DEFAULT_TIP_SPEED) -> np.ndarray:
    """:func:`sample_times` of any dense configuration sequence (M, 5) of ``robot``: shape (M,), s from 0.

    The timing a run would give a plan of these configurations (the scene generator times its
    certificate motions with it).
    """
    q = np.asarray(configurations, dtype=float)
    a = robot.to_actuation(q)
    steps = np.max(np.abs(np.diff(a, axis=0)) / (speed * robot.actuation_rate_max), axis=-1)
    for path in (robot.tip_position(q), robot.mid_position(q)):
        steps = np.maximum(steps, np.linalg.norm(np.diff(path, axis=0), axis=-1) / tip_speed)
    return np.concatenate([[0.0], np.cumsum(steps)])
