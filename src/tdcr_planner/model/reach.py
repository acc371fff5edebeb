"""Closed-form reach geometry of the two segments: what inverse kinematics and goal frames solve with.

Constant-curvature relations (lengths in mm, angles in rad) between a
segment's bend and the points it reaches: the mid position's radius as
segment 1 bends, segment 2's tip in its bending plane, segment 2's base and
the direction of a target seen from it. :mod:`tdcr_planner.model.ik` and
:mod:`tdcr_planner.planning.trajectory` (the goal frames) both build on them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import kinematics as kin

__all__ = ["segment1_radius", "monotone_prefix", "theta1_monotone_limit", "segment2_tip", "segment2_base",
           "polar_angle", "segment2_direction"]


def segment1_radius(geom: kin.Geometry, theta: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Radial distance R(theta1) of the mid position and its z at z_T = 0."""
    g, f = kin.even_functions(np.square(theta))
    R = geom.L1 * theta * g + 0.5 * geom.Lmid * np.sin(theta)
    z = geom.L0 + geom.L1 * f + 0.5 * geom.Lmid * np.cos(theta)
    return R, z


def monotone_prefix(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The leading part of a sampled curve y(x), shapes (n,), where y increases strictly.

    What bisection and ``np.interp`` need to invert the curve.
    """
    stop = np.flatnonzero(np.diff(y) <= 0)
    n = stop[0] + 1 if stop.size else len(y)
    return x[:n], y[:n]


@lru_cache(maxsize=32)
def theta1_monotone_limit(geom: kin.Geometry, bend_max: float) -> float:
    """Largest theta1 <= bend_max up to which R(theta1) increases (bisection bracket)."""
    th = np.linspace(0.0, bend_max, 4001)
    th, _ = monotone_prefix(th, segment1_radius(geom, th)[0])
    return float(th[-1])


def segment2_tip(geom: kin.Geometry, theta: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Tip of segment 2 (rigid tip included) in its bending plane for bends theta (...), rad.

    Returns the distance from segment 2's base axis and the height along it,
    both shape (...), mm; their polar angle grows with theta.
    """
    g, f = kin.even_functions(np.square(theta))
    return geom.L2 * theta * g + geom.Ltip * np.sin(theta), geom.L2 * f + geom.Ltip * np.cos(theta)


def segment2_base(
    geom: kin.Geometry, u1: np.ndarray | float, v1: np.ndarray | float, z_T: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Segment 2's base (end of the rigid link) for segment 1 (u1, v1), rad, and z_T, mm, shapes (...).

    Returns its position (..., 3), mm, and segment 1's rotation (..., 3, 3),
    the orientation of segment 2's base frame.
    """
    p1, R1 = kin.arc(u1, v1, geom.L1)
    base = p1 + geom.Lmid * R1[..., :, 2]
    base[..., 2] += geom.L0 + z_T
    return base, R1


def polar_angle(d: np.ndarray) -> np.ndarray:
    """Angle between vectors d (..., 3) and the z axis, shape (...), rad."""
    return np.arctan2(np.hypot(d[..., 0], d[..., 1]), d[..., 2])


def segment2_direction(
    geom: kin.Geometry,
    u1: np.ndarray | float,
    v1: np.ndarray | float,
    z_T: np.ndarray | float,
    tip: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Tip targets (..., 3), mm, seen from segment 2's base in its frame (segment 1 and z_T as in
    :func:`segment2_base`).

    Returns the azimuth phi2 of the bending plane that holds the target and
    the target's polar angle, shapes (...), rad.
    """
    base, R1 = segment2_base(geom, u1, v1, z_T)
    d = np.einsum("...ji,...j->...i", R1, tip - base)  # R1^T (tip - base)
    return np.arctan2(d[..., 1], d[..., 0]), polar_angle(d)
