"""Path metrics shared by every planning method (paper Table 3), so methods compare fairly.

Gamma (eq. 44) is the population standard deviation of the tip path's
curvature at a stated resolution: the path is resampled every
``DEFAULT_SPACING_MM`` mm along the interpolating cubic spline (not-a-knot,
chord-length parameter) through the plan's tip positions, and the curvature
is the discrete (Menger) curvature of consecutive resampled triples. The
spline makes gamma independent of how densely a method samples a smooth
path (a circle sampled every 4 mm has gamma ~1e-5 /mm; resampling the
polyline linearly would see its chords and vertices and report about
0.6 / R); the fixed spacing makes a polyline's corners (a tip moving
straight between RRT* nodes) count the same however densely the polyline is
given (a corner of angle a shows as about a / spacing).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from ..errors import InputError

__all__ = ["DEFAULT_SPACING_MM", "path_length", "resample_path", "discrete_curvature", "curvature_std",
           "kappa"]

#: Resampling spacing of the tip path for curvature metrics, mm.
DEFAULT_SPACING_MM = 2.0


def path_length(points: ArrayLike) -> float:
    """Polyline length of ``points`` (M, 3), mm (eq. 17)."""
    points = np.asarray(points, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=-1)))


def _distinct(points: ArrayLike) -> np.ndarray:
    """``points`` (M, 3) without consecutive duplicates."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return p.copy()
    return p[np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=-1) > 1e-9])]


def resample_path(points: ArrayLike, spacing: float = DEFAULT_SPACING_MM, kind: str = "linear") -> np.ndarray:
    """Points evenly spaced by chord length along ``points`` (M, 3).

    ``kind="linear"`` follows the polyline; ``"spline"`` the interpolating
    cubic spline (not-a-knot) through the points, parametrised by the
    polyline's cumulative chord length (two points give a line, three a
    parabola). Returns (K, 3) with the first and last points kept;
    consecutive duplicate points are dropped first. A path shorter than
    ``spacing`` gives its two ends.
    """
    if spacing <= 0:
        raise InputError(f"spacing must be > 0, got {spacing}")
    if kind not in ("linear", "spline"):
        raise InputError(f"unknown kind {kind!r} (valid: 'linear', 'spline')")
    points = _distinct(points)
    if len(points) < 2:
        return points
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])
    n = max(int(np.ceil(s[-1] / spacing - 1e-9)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    if kind == "spline":
        return CubicSpline(s, points, bc_type="not-a-knot")(t)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(3)])


def discrete_curvature(points: ArrayLike) -> np.ndarray:
    """Menger curvature ``4 area / (|a| |b| |c|)`` of consecutive triples, (..., M, 3) -> (..., M - 2), 1/mm.

    Coincident points count as straight (0).
    """
    p = np.asarray(points, dtype=float)
    a, b = p[..., 1:-1, :] - p[..., :-2, :], p[..., 2:, :] - p[..., 1:-1, :]
    c = p[..., 2:, :] - p[..., :-2, :]
    cross = np.linalg.norm(np.cross(a, b), axis=-1)  # = 2 * triangle area
    denom = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) * np.linalg.norm(c, axis=-1)
    return np.where(denom > 0, 2.0 * cross / np.where(denom > 0, denom, 1.0), 0.0)


def curvature_std(points: ArrayLike, spacing: float = DEFAULT_SPACING_MM) -> float:
    """Gamma (eq. 44): population std of the tip path's curvature, 1/mm.

    Menger curvature of ``resample_path(points, spacing, kind="spline")``.
    """
    c = discrete_curvature(resample_path(points, spacing, kind="spline"))
    return float(np.std(c)) if c.size else 0.0


def kappa(length_mm: float, time_s: float) -> float:
    """The paper's combined metric ``(1 / length) / time * 1e4`` (1/(mm s))."""
    if length_mm <= 0 or time_s <= 0:
        return float("nan")
    return 1e4 / (length_mm * time_s)
