"""Baseline: tip tracking with null-space obstacle avoidance (NSP, paper eq. 45).

The tip follows its planned path through a damped pseudoinverse of the tip's
actuation Jacobian J (3 x 5); the two remaining degrees of freedom descend
the repulsive potential in the Jacobian's null space::

    u = J+ (v_ref(k) + k_p (p_ref(k) - p_tip)) - k_n (I - J+ J) grad_qA U
    U = sum_j (k_r / gamma) (1/d_j - 1/d_l)^gamma   for d_j <= d_l, else 0

``J+ = J' (J J' + lambda^2 I)^-1``; ``d_j`` the gap between the estimated
body's surface and obstacle j's surface (the same whole-body closest-point
query as the refiner, moved by that body point's own actuation Jacobian);
``p_tip`` the estimated tip. With the loop's uncertainty margin
(:attr:`~tdcr_planner.control.base.Controller.gap_margin`) ``d_j`` is the gap's lower bound.
At the rate limits the tip task keeps priority:
the null-space motion is shortened first, and only a task rate beyond the
limits is scaled down (keeping its direction); the command is clamped to the
actuation limits. Paper defaults k_r = 200, gamma = 2, d_l = 30 mm; the paper gives no
gains, so ``k_p = 10 /s`` and ``k_n = 1`` (mm/s per unit of gradient).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from .base import Controller, RefinerResult
from .reference import ReferenceWindow

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["NSPSettings", "NSPController", "repulsive_potential"]


@dataclass(frozen=True)
class NSPSettings:
    """Parameters of the NSP baseline.

    Attributes
    ----------
    k_r, gamma, d_l : float
        Potential gain, exponent and influence distance (mm) of eq. 45.
    tip_gain : float
        k_p, 1/s.
    null_gain : float
        k_n, mm/s per unit of potential gradient (per mm of actuation).
    damping : float
        lambda of the damped pseudoinverse, mm.
    min_distance : float
        Gaps below this (penetration) are evaluated at it, mm.
    """

    k_r: float = 200.0
    gamma: float = 2.0
    d_l: float = 30.0
    tip_gain: float = 10.0
    null_gain: float = 1.0
    damping: float = 0.1
    min_distance: float = 0.1

    def __post_init__(self) -> None:
        for name in ("k_r", "gamma", "d_l", "damping", "min_distance"):
            if not getattr(self, name) > 0:
                raise InputError(f"NSPSettings.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("tip_gain", "null_gain"):
            if getattr(self, name) < 0:
                raise InputError(f"NSPSettings.{name} must be >= 0, got {getattr(self, name)!r}")


def repulsive_potential(
    d: ArrayLike, k_r: float = 200.0, gamma: float = 2.0, d_l: float = 30.0
) -> tuple[np.ndarray, np.ndarray]:
    """U(d) of eq. 45 and dU/dd, elementwise over gaps d (mm, > 0)."""
    d = np.asarray(d, dtype=float)
    inside = d <= d_l
    base = np.where(inside, 1.0 / d - 1.0 / d_l, 0.0)
    value = np.where(inside, k_r / gamma * base**gamma, 0.0)
    slope = np.where(inside, -k_r * base ** (gamma - 1.0) / (d * d), 0.0)
    return value, slope


class NSPController(Controller):
    """Tip tracking plus null-space descent of the repulsive potential (the paper's NSP baseline)."""

    name = "nsp"
    scene: Scene

    def __init__(self, robot: Robot, scene: Scene, settings: NSPSettings | None = None, period: float = 0.04,
                 points_per_segment: int = 10) -> None:
        super().__init__(robot, period, points_per_segment)
        self.scene = scene
        self.settings = settings or NSPSettings()

    def step(self, q_a: ArrayLike, points: ArrayLike, window: ReferenceWindow) -> RefinerResult:
        t0 = time.perf_counter()
        s, robot, T = self.settings, self.robot, self.period
        q_a = np.asarray(q_a, dtype=float)
        points = np.asarray(points, dtype=float)
        tip = points[-1]
        clr = self.scene.clearance_of_points(points, self.arc_lengths, 0.5 * robot.outer_diameter)
        _, J = robot.actuation_jacobian(q_a, np.concatenate([[robot.total_length], clr.closest_arc_length]))
        Jt = J[0]
        pinv = Jt.T @ np.linalg.inv(Jt @ Jt.T + s.damping**2 * np.eye(3))
        v = (window.state[0, :3] - window.current[:3]) / T + s.tip_gain * (window.current[:3] - tip)
        d = np.maximum(clr.per_obstacle - self._margin(len(clr.per_obstacle)), s.min_distance)
        value, slope = repulsive_potential(d, s.k_r, s.gamma, s.d_l)
        grad = np.einsum("k,kc,kcm->m", slope, clr.normal, J[1:])
        null = -s.null_gain * (np.eye(5) - pinv @ Jt) @ grad
        u, scaled = _saturate(pinv @ v, null, robot.actuation_rate_max)
        cmd = robot.clip_actuation(q_a + T * u)
        rate = (cmd - q_a) / T
        return RefinerResult(x=u[None, :], fun=float(value.sum()), nit=1, status="nsp", success=True,
                             message="rate scaled to the limits" if scaled else "ok",
                             solve_time=time.perf_counter() - t0, command=cmd, rate=rate,
                             info={"potential": float(value.sum())})


def _saturate(task: np.ndarray, null: np.ndarray, rmax: np.ndarray) -> tuple[np.ndarray, bool]:
    """task + beta null within |u| <= rmax with the largest beta in [0, 1] (the task has priority);
    when the task alone exceeds the limits it is scaled down uniformly and the null motion dropped."""
    scale = float(np.max(np.abs(task) / rmax))
    if scale > 1.0:
        return task / scale, True
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(null > 0, (rmax - task) / null, np.where(null < 0, (-rmax - task) / null, np.inf))
    beta = float(min(1.0, room.min()))
    return task + beta * null, beta < 1.0
