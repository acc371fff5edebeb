"""The drives every simulated robot shares: the initial actuation and a rate-limited, clamped move."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..model.rate_limit import limit_step

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["initial_actuation", "move_actuators"]


def initial_actuation(robot: Robot, q_a0: ArrayLike | None) -> np.ndarray:
    """``q_a0`` (5,) mm clipped to the limits; straight at ``z_min`` when None. InputError if malformed."""
    q0 = np.array([0.0, 0.0, 0.0, 0.0, robot.z_min]) if q_a0 is None else np.asarray(q_a0, float)
    if q0.shape != (5,) or not np.all(np.isfinite(q0)):
        raise InputError(f"q_a0 must be 5 finite numbers, got {q_a0!r}")
    return robot.clip_actuation(q0)


def move_actuators(robot: Robot, q_a: np.ndarray, command: ArrayLike, dt: float) -> tuple[np.ndarray, bool]:
    """The actuation (5,) mm after ``dt`` s toward ``command``, and whether the command was clamped.

    The command is clamped to the actuation limits and the motion to
    ``robot.actuation_rate_max`` (each drive at its own rate limit).
    """
    cmd = np.asarray(command, dtype=float)
    if cmd.shape != (5,) or not np.all(np.isfinite(cmd)):
        raise InputError(f"actuation command must be 5 finite numbers, got {command!r}")
    if not dt > 0:
        raise InputError(f"dt must be > 0, got {dt!r}")
    clipped = robot.clip_actuation(cmd)
    return limit_step(robot, q_a, clipped, dt)[0], bool(np.any(np.abs(clipped - cmd) > 1e-9))
