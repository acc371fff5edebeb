"""Path metrics shared by every planning method (paper Table 3), so methods compare fairly.

Gamma (eq. 44) is the population standard deviation of the tip path's
curvature sampled every ``DEFAULT_SPACING_MM`` mm. The curvature is that of
the interpolating cubic spline (not-a-knot, parametrised by chord length)
through the plan's tip positions, ``|r' x r''| / |r'|**3``: it is the same
for a smooth path however densely a method samples it (a circle sampled
every 4 mm has gamma ~1e-5 /mm), while a polyline's corners, which a tip
really follows when it moves straight between nodes, show as curvature
peaks. (Linear resampling would not do: its chords and vertices give a
4-mm-sampled circle of radius R a gamma of about 0.6 / R.) The discrete
(Menger) curvature of point triples and a linear arc-length resampling are
kept for polylines.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = ["DEFAULT_SPACING_MM", "path_length", "resample_path", "discrete_curvature",
           "spline_curvature", "curvature_std", "kappa"]

#: Resampling spacing of the tip path for curvature metrics, mm.
DEFAULT_SPACING_MM = 2.0


def path_length(points) -> float:
    """Polyline length of ``points`` (M, 3), mm (eq. 17)."""
    points = np.asarray(points, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=-1)))


def resample_path(points, spacing: float = DEFAULT_SPACING_MM) -> np.ndarray:
    """Points evenly spaced by arc length along the polyline ``points`` (M, 3).

    Returns (K, 3) with the first and last points kept; consecutive duplicate
    points are dropped first. A path shorter than ``spacing`` gives its two ends.
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    points = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    keep = np.concatenate([[True], seg > 1e-12])
    points = points[keep]
    if len(points) < 2:
        return points.copy()
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])
    n = max(int(np.ceil(s[-1] / spacing - 1e-9)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(3)])


def discrete_curvature(points) -> np.ndarray:
    """Menger curvature ``4 area / (|a| |b| |c|)`` of consecutive triples, (M - 2,), 1/mm."""
    p = np.asarray(points, dtype=float)
    a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
    c = p[2:] - p[:-2]
    cross = np.linalg.norm(np.cross(a, b), axis=-1)  # = 2 * triangle area
    denom = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) * np.linalg.norm(c, axis=-1)
    return np.where(denom > 0, 2.0 * cross / np.where(denom > 0, denom, 1.0), 0.0)


def spline_curvature(points, spacing: float = DEFAULT_SPACING_MM) -> np.ndarray:
    """Curvature of the cubic spline through ``points`` (M, 3), every ``spacing`` mm of chord length.

    Consecutive duplicate points are dropped first. Returns (K,) in 1/mm,
    both ends included; empty for fewer than two distinct points (two give a
    line, three a parabola).
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return np.zeros(0)
    p = p[np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=-1) > 1e-9])]
    if len(p) < 2:
        return np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=-1))])
    spline = CubicSpline(s, p, bc_type="not-a-knot")
    t = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / spacing - 1e-9)), 1) + 1)
    d1, d2 = spline(t, 1), spline(t, 2)
    speed = np.linalg.norm(d1, axis=-1)
    cross = np.linalg.norm(np.cross(d1, d2), axis=-1)
    return np.where(speed > 1e-12, cross / np.maximum(speed, 1e-12) ** 3, 0.0)


def curvature_std(points, spacing: float = DEFAULT_SPACING_MM) -> float:
    """Gamma (eq. 44): population std of :func:`spline_curvature` of the tip path, 1/mm."""
    c = spline_curvature(points, spacing)
    return float(np.std(c)) if c.size else 0.0


def kappa(length_mm: float, time_s: float) -> float:
    """The paper's combined metric ``(1 / length) / time * 1e4`` (1/(mm s))."""
    if length_mm <= 0 or time_s <= 0:
        return float("nan")
    return 1e4 / (length_mm * time_s)
