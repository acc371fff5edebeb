"""Cubic-bending backbone: the calibrated estimator's shape model, richer than the paper's (eq. 24-25).

Each segment k bends along its normalised arc length ``t = s / L_k`` with a
cumulative bending vector ``w_k(t)`` (the tangent is ``arc(w)``'s z axis: the
angle ``|w|`` from the segment's base tangent in the azimuth of ``w``), written
in the frame of the encoders' bending plane ``phi_bar_k``::

    w_k(t) = Rot_z(phi_bar_k) [theta_bar_k t + a1 t + a2 t^2 + a3 t^3,      (in the plane)
                               b1 t + b2 t^2 + b3 t^3]                      (out of it)

Constant curvature is ``a = b = 0``. The in-plane cubic holds the friction
profile (curvature decaying or growing along the segment) and the shortfall
of the total bending (tendon stretch); the out-of-plane cubic holds a bending
plane that turns along the segment (twist, the coupling of segment 2's
tendons through segment 1). The paper's model is the special case
``a2 = eta / 2``, ``b`` = ``-sigma theta_bar t^2`` to first order: the paper
writes the drift as an azimuth, which is undefined on a straight segment; a
bending vector is linear in the parameters and defined everywhere, so a prior
fitted by linear regression stays smooth through the straight robot.

Parameters ``beta = (a1, a2, a3, b1, b2, b3)`` of segment 1 then of segment 2,
rad: :data:`PARAMETER_NAMES`. Positions by Gauss-Legendre quadrature of the
tangent (``GAUSS_NODES`` points on ``[0, t]``, as :mod:`.shape_model`), the end
frame ``arc(w_k(1))``; the chain (rigid link, segment 2, rigid tip) is that of
:mod:`tdcr_planner.model.kinematics`, so ``beta = 0`` is the constant-curvature body.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..model import kinematics as kin
from .shape_model import GAUSS_NODES

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["PARAMETER_NAMES", "N_PARAMETERS", "cubic_frames", "frames_of_configuration"]

PARAMETER_NAMES = tuple(f"{c}{i}_{k}" for k in (1, 2) for c in "ab" for i in (1, 2, 3))
N_PARAMETERS = len(PARAMETER_NAMES)
_X, _W = np.polynomial.legendre.leggauss(GAUSS_NODES)
_X01 = 0.5 * (_X + 1.0)
_W01 = 0.5 * _W


@lru_cache(maxsize=32)
def _quadrature(g: kin.Geometry, s: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """What the arc lengths s (m,) fix, kept for the next call (the UKF asks for the tip every step).

    Returns the split ``s1, sl, s2, st`` (m,) of
    :func:`~tdcr_planner.model.kinematics.split_arc_lengths`; per segment its M distinct
    normalised arc lengths ``t = s_k / L_k``, the shorter list padded with its last value (the
    points past a segment's end share its t = 1 and those before its start t = 0, so each segment
    is integrated at about half a body's points); the monomials ``(tau, tau^2, tau^3)``
    (2, M G, 3) of the quadrature nodes ``tau`` on ``[0, t]`` of both segments, node-major per
    distinct t; the quadrature weights times ``L_k t`` (2, M, G), mm; and which distinct t each
    arc length has, ``index`` (2, m).
    """
    s1, sl, s2, st = kin.split_arc_lengths(g, np.array(s))
    lengths = np.array([g.L1, g.L2])
    distinct = [np.unique(s1 / g.L1, return_inverse=True), np.unique(s2 / g.L2, return_inverse=True)]
    n_distinct = max(len(d) for d, _ in distinct)
    t = np.stack([np.pad(d, (0, n_distinct - len(d)), mode="edge") for d, _ in distinct])
    tau = t[..., None] * _X01
    powers = np.stack([tau, tau * tau, tau**3], axis=-1).reshape(2, -1, 3)
    weights = (lengths[:, None] * t)[..., None] * _W01
    out = (s1, sl, s2, st, powers, weights, np.stack([i.reshape(-1) for _, i in distinct]))
    for a in out:  # shared by every later call with these arc lengths
        a.flags.writeable = False
    return out


def _segments(theta_bar: np.ndarray, phi_bar: np.ndarray, coef: np.ndarray, powers: np.ndarray,
              weights: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both segments of n bodies at once (one pass of array operations: the UKF calls it per step).

    theta_bar, phi_bar (n, 2); coef (n, 2, 6) = (a1, a2, a3, b1, b2, b3) per segment; powers,
    weights, index of :func:`_quadrature`. Returns local positions (2, m, n, 3) and end rotations
    (2, n, 3, 3), segment first.
    """
    n = len(coef)
    # The polynomial's coefficients in the bending plane's frame, (2, 3, 2 n): per segment and power,
    # the in-plane a_i of the n bodies then their out-of-plane b_i, the constant-curvature term
    # joining the linear one; then one matrix product per segment gives every body's bending
    # vector at every node. The positions are integrated in that frame and turned by
    # Rot_z(phi_bar) at the end: fewer operations than turning the coefficients first.
    vec = coef.reshape(n, 2, 2, 3).transpose(1, 3, 2, 0).copy().reshape(2, 3, 2 * n)
    vec[:, 0, :n] += theta_bar.T
    # (2, M G, 3) @ (2, 3, 2 n) -> (2, M, G, 2, n): (a, b) components of the bending vector
    w = (powers @ vec).reshape(*weights.shape, 2, n)
    mag = np.sqrt(w[..., 0, :] ** 2 + w[..., 1, :] ** 2)
    # sin|w| / |w|, 1 on the straight body without a division by zero
    sinc = np.divide(np.sin(mag), mag, out=np.ones_like(mag), where=mag > 0.0)
    plane = np.einsum("kmg,kmgdn->kmdn", weights, sinc[..., None, :] * w)  # (2, M, 2, n)
    height = np.einsum("kmg,kmgn->kmn", weights, np.cos(mag))
    c, s = np.cos(phi_bar).T[:, None], np.sin(phi_bar).T[:, None]  # (2, 1, n)
    pos = np.stack([c * plane[:, :, 0] - s * plane[:, :, 1], s * plane[:, :, 0] + c * plane[:, :, 1],
                    height], axis=-1)  # (2, M, n, 3)
    u, v = vec.sum(axis=1).reshape(2, 2, n).transpose(1, 0, 2)  # the end's bending vector in the plane frame
    c, s = c[:, 0], s[:, 0]
    return pos[np.arange(2)[:, None], index], kin.bending_rotation_uv(c * u - s * v, s * u + c * v)


def cubic_frames(robot: Robot, q_a: ArrayLike, beta: ArrayLike,
                 s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Body points at arc lengths s and the tip rotation of the cubic-bending model.

    Parameters
    ----------
    robot : Robot
    q_a : array_like, shape (5,) or (n, 5)
        Encoder actuation, mm (decoupled convention); one row per body, or one for all.
    beta : array_like, shape (12,) or (n, 12)
        :data:`PARAMETER_NAMES`, rad.
    s : array_like, shape (m,)
        Arc lengths from the start of segment 1, mm (clipped to the body).

    Returns
    -------
    points : ndarray, shape (n, m, 3)
        Base frame, mm (n = 1 for a single q_a and beta).
    R_tip : ndarray, shape (n, 3, 3)
    """
    return frames_of_configuration(robot, robot.to_configuration(np.atleast_2d(np.asarray(q_a, dtype=float))),
                                   beta, s)


def frames_of_configuration(robot: Robot, config: np.ndarray, beta: ArrayLike,
                            s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cubic_frames` from the encoders' constant-curvature configuration (n or 1, 5) instead."""
    beta = np.atleast_2d(np.asarray(beta, dtype=float))
    n = max(len(beta), len(config))
    # One configuration broadcasts over the n bodies in the array operations (the UKF's sigma points
    # share their encoders); a mismatched count fails in broadcast_to.
    if len(beta) != n:
        beta = np.broadcast_to(beta, (n, N_PARAMETERS))
    if len(config) != 1:
        config = np.broadcast_to(config, (n, 5))
    g = robot.geometry
    s_key = tuple(np.atleast_1d(np.asarray(s, dtype=float)).tolist())
    s1, sl, s2, st, powers, weights, index = _quadrature(g, s_key)
    p, R = _segments(config[:, 0:4:2], config[:, 1:4:2], beta.reshape(n, 2, 6), powers, weights, index)
    p1, p2, R1, R2 = p[0].swapaxes(0, 1), p[1].swapaxes(0, 1), R[0], R[1]
    # As in shape_model: before the end of segment 1, s2 = st = sl = 0 and the R1 term vanishes.
    inner = p2 + R2[:, None, :, 2] * st[:, None]
    inner[..., 2] += sl
    pts = p1 + inner @ R1.swapaxes(1, 2)  # R1 turns each of the m points of its body
    pts[..., 2] += (g.L0 + config[:, 4])[:, None]
    return pts, R1 @ R2
