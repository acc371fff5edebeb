"""Batched constant-curvature kinematics of a two-segment TDCR.

Every function takes configurations ``q`` of shape ``(..., 5)`` ordered
``(theta1, phi1, theta2, phi2, z_T)`` in rad, rad, rad, rad, mm (``docs/method.md``, section 1).

Internally each segment's bending is carried as the *bending vector*
``(u, v) = (theta cos phi, theta sin phi)``. Position, rotation and their
derivatives are smooth functions of ``(u, v)`` (they only involve even
functions of theta, evaluated by series near 0), so theta = 0 gives finite,
continuous values and Jacobians without any division by theta. The
``(theta, phi)`` Jacobians follow by the chain rule
``d(u, v)/d(theta, phi) = [[cos phi, -theta sin phi], [sin phi, theta cos phi]]``.

Body points are addressed by arc length ``s`` (mm) along the backbone,
measured from the start of segment 1: ``[0, L1]`` segment 1, then the rigid
link ``L_mid``, then segment 2, then the rigid tip ``L_tip``. One formula serves
every part of the body: with ``s1 = clip(s, 0, L1)``, ``sl = clip(s - L1, 0,
L_mid)``, ``s2 = clip(s - L1 - L_mid, 0, L2)``, ``st = clip(s - L1 - L_mid - L2,
0, L_tip)``::

    p(s) = b + P(c1 w1, s1) + R(c1 w1) [sl z + P(c2 w2, s2) + R(c2 w2) st z]

where ``c_k = s_k / L_k`` is the fraction of segment k bent so far (constant
curvature), ``P(w, l)`` the position of an arc of length l and bending vector
w, ``R(w)`` its rotation and ``b = (0, 0, L0 + z_T)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "Geometry",
    "even_functions",
    "arc",
    "bending_rotation",
    "bending_rotation_uv",
    "body_points",
    "body_jacobian_uv",
    "body_jacobian",
    "tip_direction",
    "tip_rotation",
    "uv_to_configuration",
    "configuration_to_uv",
    "uv_jacobian_of_configuration",
    "wrap_angles",
    "split_arc_lengths",
]

_SERIES_CUTOFF = 0.2  # below this |theta| the 8-term series are exact to double precision,
# and above it the closed forms lose at most ~1e-12 to cancellation


@dataclass(frozen=True)
class Geometry:
    """Lengths of the kinematic chain, mm.

    Attributes
    ----------
    L0, L1, Lmid, L2, Ltip : float
        Rigid stem (base frame origin to segment 1 at z_T = 0), segment 1,
        rigid link, segment 2, rigid tip.
    """

    L0: float
    L1: float
    Lmid: float
    L2: float
    Ltip: float

    @property
    def total_length(self) -> float:
        """Backbone length from the start of segment 1 to the tip end, mm."""
        return self.L1 + self.Lmid + self.L2 + self.Ltip

    @property
    def mid_arc_length(self) -> float:
        """Arc length of the mid position (centre of the rigid link), mm."""
        return self.L1 + 0.5 * self.Lmid


def _series(coef: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Evaluate sum_k coef[j, k] t2**k for every row j by Horner's rule: coef (r, K), t2 (n,) -> (r, n).

    All rows in one pass (8 array operations rather than 8 per function: the
    refiner's Jacobian meets the series at every body point near the base).
    """
    out = np.zeros((len(coef), len(t2)))
    for c in coef.T[::-1]:
        out = out * t2 + c[:, None]
    return out


_K = np.arange(8)
_FACT = np.array([math.factorial(n) for n in range(20)], dtype=float)
_SIGN = (-1.0) ** _K
_G_COEF = _SIGN / _FACT[2 * _K + 2]  # (1 - cos t)/t^2
_F_COEF = _SIGN / _FACT[2 * _K + 1]  # sin t / t
_GP_COEF = -_SIGN * 2 * (_K + 1) / _FACT[2 * _K + 4]  # g'(t)/t
_FP_COEF = -_SIGN * 2 * (_K + 1) / _FACT[2 * _K + 3]  # f'(t)/t
_COEFS = np.stack([_G_COEF, _F_COEF, _GP_COEF, _FP_COEF])  # in the order even_functions returns them


def even_functions(t2: ArrayLike, derivatives: bool = False) -> tuple[np.ndarray, ...]:
    """Smooth even functions of theta, given theta**2 (any shape).

    Returns ``g = (1 - cos t)/t**2`` and ``f = sin(t)/t``, and with
    ``derivatives`` also ``gp = g'(t)/t`` and ``fp = f'(t)/t``; all finite at
    t = 0 (series below the cutoff, computed only where needed).
    """
    t2 = np.asarray(t2, dtype=float)
    small = t2 < _SERIES_CUTOFF**2
    any_small = bool(small.any())
    ts = np.where(small, 1.0, t2) if any_small else t2  # safe denominator, replaced where small
    t = np.sqrt(ts)
    c, s = np.cos(t), np.sin(t)
    one_c = 1.0 - c
    out = [one_c / ts, s / t]
    if derivatives:
        out += [(t * s - 2.0 * one_c) / (ts * ts), (t * c - s) / (ts * t)]
    out = [np.asarray(v) for v in out]  # 0-d inputs give numpy scalars, which cannot be assigned into
    if any_small:
        for values, series in zip(out, _series(_COEFS[:len(out)], t2[small]), strict=True):
            values[small] = series
    return tuple(out)


def arc(
    u: ArrayLike, v: ArrayLike, length: ArrayLike, derivatives: bool = False
) -> tuple[np.ndarray, ...]:
    """Tip position and rotation of a constant-curvature arc.

    Parameters
    ----------
    u, v : array_like, shape (...)
        Bending vector ``theta * (cos phi, sin phi)`` of the arc, rad.
    length : array_like, shape (...)
        Arc length, mm.
    derivatives : bool
        Also return the derivatives with respect to ``u`` and ``v``.

    Returns
    -------
    p : ndarray, shape (..., 3)
        Arc end position in the arc's base frame, mm.
    R : ndarray, shape (..., 3, 3)
        ``Rot_z(phi) Rot_y(theta) Rot_z(-phi)``.
    dp, dR : ndarray, shape (..., 2, 3) and (..., 2, 3, 3)
        Only with ``derivatives``: d/du (index 0) and d/dv (index 1).
    """
    u, v, length = np.broadcast_arrays(
        np.asarray(u, float), np.asarray(v, float), np.asarray(length, float)
    )
    t2 = u * u + v * v
    g, f, *more = even_functions(t2, derivatives)
    cos_t = 1 - t2 * g
    p = np.empty(u.shape + (3,))
    p[..., 0] = length * u * g
    p[..., 1] = length * v * g
    p[..., 2] = length * f
    R = np.empty(u.shape + (3, 3))
    uvg = -u * v * g
    R[..., 0, 0] = 1 - u * u * g
    R[..., 0, 1] = uvg
    R[..., 0, 2] = u * f
    R[..., 1, 0] = uvg
    R[..., 1, 1] = 1 - v * v * g
    R[..., 1, 2] = v * f
    R[..., 2, 0] = -u * f
    R[..., 2, 1] = -v * f
    R[..., 2, 2] = cos_t
    if not derivatives:
        return p, R
    gp, fp = more
    dp = np.empty(u.shape + (2, 3))
    dR = np.empty(u.shape + (2, 3, 3))
    # d g/du = g'(t) u / t = gp u, likewise for f; d cos t / du = -u f.
    for k, (a, b) in enumerate(((u, v), (v, u))):
        dg = gp * a
        df = fp * a
        # Position: (a g, b g, f) with a the differentiated component.
        # written in place, not stacked: this runs for every body point of every refiner cycle
        dp[..., k, k] = length * (g + a * dg)
        dp[..., k, 1 - k] = length * b * dg
        dp[..., k, 2] = length * df
        d_aa = -(2 * a * g + a * a * dg)
        d_bb = -(b * b * dg)
        d_ab = -(b * g + a * b * dg)
        d_af = f + a * df
        d_bf = b * df
        d_zz = -a * f
        M = dR[..., k, :, :]
        if k == 0:  # a = u, b = v
            M[..., 0, 0], M[..., 1, 1] = d_aa, d_bb
            M[..., 0, 2], M[..., 1, 2] = d_af, d_bf
            M[..., 2, 0], M[..., 2, 1] = -d_af, -d_bf
        else:  # a = v, b = u
            M[..., 0, 0], M[..., 1, 1] = d_bb, d_aa
            M[..., 0, 2], M[..., 1, 2] = d_bf, d_af
            M[..., 2, 0], M[..., 2, 1] = -d_bf, -d_af
        M[..., 0, 1] = M[..., 1, 0] = d_ab
        M[..., 2, 2] = d_zz
    return p, R, dp, dR


def bending_rotation(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """``Rot_z(phi) Rot_y(theta) Rot_z(-phi)`` from the angles, shape (..., 3, 3); theta, phi (...) rad.

    :func:`arc`'s rotation for ``(u, v) = theta (cos phi, sin phi)``, without
    its series near theta = 0 (the angles are given, so nothing divides by
    theta): the shape estimators' end frames, computed every filter step.
    theta and phi broadcast against each other.
    """
    theta, phi = np.broadcast_arrays(theta, phi)
    return _rotation(np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi))


def bending_rotation_uv(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`arc`'s rotation for bending vectors ``(u, v)`` (...) rad, shape (..., 3, 3), without its series.

    The azimuth's cosine and sine are ``(u, v) / theta`` (any unit vector
    where theta = 0, which the rotation does not depend on there); every
    entry is then exact to round-off, ``1 - cos theta`` included.
    """
    theta = np.hypot(u, v)
    bent = theta > 0.0
    safe = np.where(bent, theta, 1.0)
    return _rotation(np.cos(theta), np.sin(theta), np.where(bent, u / safe, 1.0), v / safe)


def _rotation(ct: np.ndarray, st: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``Rot_z(phi) Rot_y(theta) Rot_z(-phi)`` from cos, sin of theta (ct, st) and of phi (c, s)."""
    one_c = 1.0 - ct
    R = np.empty(np.shape(ct) + (3, 3))
    R[..., 0, 0] = 1.0 - c * c * one_c
    R[..., 0, 1] = R[..., 1, 0] = -c * s * one_c
    R[..., 0, 2] = c * st
    R[..., 1, 1] = 1.0 - s * s * one_c
    R[..., 1, 2] = s * st
    R[..., 2, 0] = -c * st
    R[..., 2, 1] = -s * st
    R[..., 2, 2] = ct
    return R


def configuration_to_uv(q: ArrayLike) -> np.ndarray:
    """Map ``(theta1, phi1, theta2, phi2, z_T)`` to ``(u1, v1, u2, v2, z_T)``, shape (..., 5)."""
    q = np.asarray(q, dtype=float)
    th1, ph1, th2, ph2, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [th1 * np.cos(ph1), th1 * np.sin(ph1), th2 * np.cos(ph2), th2 * np.sin(ph2), z], axis=-1
    )


def uv_to_configuration(w: ArrayLike) -> np.ndarray:
    """Inverse of :func:`configuration_to_uv`; phi in [-pi, pi), and phi = 0 where theta = 0."""
    w = np.asarray(w, dtype=float)
    q = np.empty(w.shape)  # filled column by column: the estimators convert their encoders every step
    for k in (0, 2):
        u, v = w[..., k], w[..., k + 1]
        q[..., k] = th = np.hypot(u, v)
        # Straight segments get phi = 0 (arctan2 of signed zeros would give -pi).
        q[..., k + 1] = np.where(th > 0, wrap_angles(np.arctan2(v, u)), 0.0)
    q[..., 4] = w[..., 4]
    return q


def wrap_angles(phi: ArrayLike) -> np.ndarray:
    """Angles ``phi`` (any shape), rad, wrapped to [-pi, pi)."""
    return (np.asarray(phi) + np.pi) % (2 * np.pi) - np.pi


def uv_jacobian_of_configuration(q: ArrayLike) -> np.ndarray:
    """``d(u1, v1, u2, v2, z_T) / d(theta1, phi1, theta2, phi2, z_T)``, shape (..., 5, 5)."""
    q = np.asarray(q, dtype=float)
    D = np.zeros(q.shape[:-1] + (5, 5))
    for k in (0, 2):
        th, ph = q[..., k], q[..., k + 1]
        c, s = np.cos(ph), np.sin(ph)
        D[..., k, k], D[..., k, k + 1] = c, -th * s
        D[..., k + 1, k], D[..., k + 1, k + 1] = s, th * c
    D[..., 4, 4] = 1.0
    return D


def split_arc_lengths(geom: Geometry, s: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Arc lengths ``s`` (any shape), mm, split over the chain's four parts.

    Returns ``(s1, sl, s2, st)``, each of the shape of ``s``: how much of
    segment 1, the rigid link, segment 2 and the rigid tip lies below each
    arc length (each clipped to the part's length).
    """
    # minimum(maximum()) rather than np.clip: the same values at a third of the cost on the few
    # points the estimator and the refiner pass each cycle
    s = np.asarray(s, dtype=float)
    s1 = np.minimum(np.maximum(s, 0.0), geom.L1)
    sl = np.minimum(np.maximum(s - geom.L1, 0.0), geom.Lmid)
    s2 = np.minimum(np.maximum(s - geom.L1 - geom.Lmid, 0.0), geom.L2)
    st = np.minimum(np.maximum(s - geom.L1 - geom.Lmid - geom.L2, 0.0), geom.Ltip)
    return s1, sl, s2, st


def _chain(geom: Geometry, w, s, derivatives: bool):
    """Body points at arc lengths s (module docstring's formula) and the pieces the Jacobian needs."""
    w = np.asarray(w, dtype=float)[..., None, :]  # (..., 1, 5) against s (m,)
    s1, sl, s2, st = split_arc_lengths(geom, s)
    c1, c2 = s1 / geom.L1, s2 / geom.L2
    # Both segments in one call of arc (a leading axis of 2): half the array operations, the same values.
    u = np.stack([w[..., 0] * c1, w[..., 2] * c2])  # (2, ..., m)
    v = np.stack([w[..., 1] * c1, w[..., 3] * c2])
    # (2, *s.shape) aligned on the right of u's (2, *broadcast(w, s)); arc broadcasts it
    lengths = np.stack([s1, s2]).reshape((2,) + (1,) * (u.ndim - 1 - s1.ndim) + s1.shape)
    both = arc(u, v, lengths, derivatives)
    arc1, arc2 = tuple(a[0] for a in both), tuple(a[1] for a in both)
    p1, R1 = arc1[:2]
    p2, R2 = arc2[:2]
    inner = p2 + R2[..., :, 2] * st[..., None]
    inner[..., 2] += sl
    pts = p1 + np.einsum("...ij,...j->...i", R1, inner)
    pts[..., 2] += geom.L0 + w[..., 4]
    return pts, (c1, c2, st, R1, inner, arc1, arc2)


def body_points(geom: Geometry, w: ArrayLike, s: ArrayLike) -> np.ndarray:
    """Backbone points at arc lengths ``s``.

    Parameters
    ----------
    geom : Geometry
    w : array_like, shape (..., 5)
        Bending vectors and translation ``(u1, v1, u2, v2, z_T)``.
    s : array_like, shape (m,)
        Arc lengths from the start of segment 1, mm (clipped to the body).

    Returns
    -------
    ndarray, shape (..., m, 3)
        Points in the base frame, mm.
    """
    return _chain(geom, w, s, False)[0]


def body_jacobian_uv(geom: Geometry, w: ArrayLike, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Body points and their Jacobian with respect to ``(u1, v1, u2, v2, z_T)``.

    Parameters
    ----------
    geom : Geometry
    w : array_like, shape (..., 5)
    s : array_like, shape (m,)

    Returns
    -------
    points : ndarray, shape (..., m, 3)
    J : ndarray, shape (..., m, 3, 5)
        ``d points / d w``; mm per rad for the bending columns, 1 for z_T.
    """
    pts, (c1, c2, st, R1, inner, (_, _, dp1, dR1), (_, _, dp2, dR2)) = _chain(geom, w, s, True)
    J = np.zeros(pts.shape + (5,))
    # Segment 1: d/dw1 of p1(c1 w1) + R1(c1 w1) inner, the chain factor c1.
    J[..., :, 0:2] = np.swapaxes(
        (dp1 + np.einsum("...kij,...j->...ki", dR1, inner)) * c1[..., None, None], -1, -2
    )
    # Segment 2 moves the body only through inner: R1 (dp2 + dR2[:, :, 2] st) c2.
    d_inner = (dp2 + dR2[..., :, :, 2] * st[..., None, None]) * c2[..., None, None]
    J[..., :, 2:4] = np.einsum("...ij,...kj->...ik", R1, d_inner)
    J[..., 2, 4] = 1.0
    return pts, J


def body_jacobian(geom: Geometry, q: ArrayLike, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Body points and their Jacobian with respect to the configuration q.

    Parameters
    ----------
    geom : Geometry
    q : array_like, shape (..., 5)
    s : array_like, shape (m,)

    Returns
    -------
    points : ndarray, shape (..., m, 3)
    J : ndarray, shape (..., m, 3, 5)
        ``d points / d q`` in mm/rad (bending columns) and 1 (z_T).
    """
    q = np.asarray(q, dtype=float)
    pts, Juv = body_jacobian_uv(geom, configuration_to_uv(q), s)
    D = uv_jacobian_of_configuration(q)[..., None, :, :]
    return pts, Juv @ D


def tip_rotation(w: ArrayLike) -> np.ndarray:
    """Tip frame orientation ``R1 R2`` for bending vectors w, shape (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    _, R1 = arc(w[..., 0], w[..., 1], 1.0)
    _, R2 = arc(w[..., 2], w[..., 3], 1.0)
    return R1 @ R2


def tip_direction(w: ArrayLike) -> np.ndarray:
    """Unit tip direction ``R1 R2 z`` (eq. 6) for bending vectors w, shape (..., 3)."""
    return tip_rotation(w)[..., :, 2]
