"""Inverse kinematics of the two-segment TDCR (paper Section 3.1, Algorithm 1).

Two problems, both batched over targets of shape ``(..., 3)``:

* **mid + tip** (the paper's): segment 1 and z_T from the mid position, in
  closed form (``segment1="exact"``: the monotone radial equation solved by
  safeguarded bisection, then z_T; or ``"gaussian"``: the paper's 5-term
  Gaussian fit of p_z(R) on the z_T = 0 surface followed by the exact
  ``theta1 = 2 arctan(R / (p_z - L0 - z_T + L_mid/2))``), then segment 2 by
  Algorithm 1's Newton iteration made singularity-free: it runs in the bending
  vector ``(u2, v2) = theta2 (cos phi2, sin phi2)`` and solves the full 3-D tip
  residual by Gauss-Newton (the paper matches x, y only), started from the
  in-plane solution (the segment-2 tip lies in its bending plane, so
  ``phi2 = atan2(d_y, d_x)`` in segment 2's base frame).
* **tip only**: the redundancy (5 unknowns, 3 equations) is resolved by the
  *least-bending* rule: among configurations that reach the tip within the
  joint limits, the one that minimises ``theta1**2 + theta2**2`` found by
  null-space descent from the straight robot (locally least; starts at three
  z_T values and the best kept). With ``q0`` and ``rule="nearest"`` it returns
  the solution nearest to q0 instead (continuation along a path).

Failures are reported, never raised: an unreachable target gives
``success=False``, a status code and a message, and finite numbers.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from . import kinematics as kin
from .reach import (
    segment1_radius,
    segment2_direction,
    segment2_tip,
    theta1_monotone_limit,
)

__all__ = ["IKRobot", "IKResult", "inverse", "segment1_from_mid", "GaussianSurfaceFit", "STATUS",
           "Z_WEIGHT_MM", "UV_WEIGHTS", "dls_step"]

#: mm of z_T that count like 1 rad of bending wherever the two are weighed together: the
#: column scaling of the Jacobian steps (:func:`dls_step`) and distances between configurations.
Z_WEIGHT_MM = 50.0
#: Weights of the columns (u1, v1, u2, v2, z_T) of a bending-vector configuration, shape (5,):
#: ``w / UV_WEIGHTS`` is in rad throughout (read-only).
UV_WEIGHTS = np.array([1.0, 1.0, 1.0, 1.0, Z_WEIGHT_MM])
UV_WEIGHTS.setflags(write=False)
# Damping lambda * I (3 x 3) of the least-squares solve: it only keeps it regular at singular poses.
_DLS_DAMPING = 1e-9 * np.eye(3)
# Largest weighted step: Newton overshoots far from the solution beyond a few degrees.
_DLS_MAX_STEP = 0.3

#: Meaning of ``IKResult.status`` codes.
STATUS = {
    0: "solved",
    1: "did not converge (residual above tolerance)",
    2: "mid position out of reach of segment 1 (radial distance too large)",
    3: "mid position needs z_T outside [z_min, z_max]",
    4: "tip not reachable from the segment-1 configuration the mid position fixes",
    5: "tip out of reach within the joint limits",
    6: "target is not finite",
}


class IKRobot(Protocol):
    """What the IK reads of a robot; :class:`~tdcr_planner.model.robot.Robot` is one.

    A protocol rather than the class, so that this module does not depend on
    robot.py, whose ``Robot.inverse`` calls :func:`inverse`.
    """

    @property
    def geometry(self) -> kin.Geometry: ...

    @property
    def bend_max(self) -> float: ...

    @property
    def z_min(self) -> float: ...

    @property
    def z_max(self) -> float: ...

    def clip_uv(self, w: ArrayLike) -> np.ndarray:
        """``w`` (..., 5) projected onto the bending and translation limits."""


@dataclass
class IKResult:
    """Result of :func:`inverse`.

    Attributes
    ----------
    q : ndarray, shape (..., 5)
        Configurations (theta1, phi1, theta2, phi2, z_T); finite even on failure.
    residual_mm : ndarray, shape (...)
        Tip position error |f_wc(q) - tip|, mm.
    mid_residual_mm : ndarray, shape (...) or None
        Mid position error, mm, when a mid target was given.
    iterations : ndarray of int, shape (...)
        Newton iterations used per target.
    success : ndarray of bool, shape (...)
    status : ndarray of int, shape (...)
        Codes of :data:`STATUS`.
    message : str
        One-line summary naming the first failure.
    """

    q: np.ndarray
    residual_mm: np.ndarray
    mid_residual_mm: np.ndarray | None
    iterations: np.ndarray
    success: np.ndarray
    status: np.ndarray
    message: str = field(default="")

    @property
    def x(self) -> np.ndarray:
        """Alias of ``q`` (scipy's name for a solution)."""
        return self.q


class GaussianSurfaceFit:
    """The paper's eq. (14): p_z = sum_i a_i exp(-((R - b_i) / c_i)**2) on z_T = 0.

    Fitted by nonlinear least squares (scipy ``least_squares``, Levenberg-Marquardt) on ``samples``
    points of the z_T = 0 mid-position surface for theta1 in [0, bend_max].

    Attributes
    ----------
    params : ndarray, shape (5, 3)
        Rows (a_i, b_i, c_i).
    max_error_mm : float
        Largest |p_z - f_z(R)| over a dense check grid.
    """

    def __init__(self, geom: kin.Geometry, bend_max: float, samples: int = 200):
        from scipy.optimize import least_squares

        theta = np.linspace(0.0, theta1_monotone_limit(geom, bend_max), samples)
        R, z = segment1_radius(geom, theta)
        centres = np.linspace(R.min(), R.max(), 5)
        width = np.full(5, max(R.max() - R.min(), 1e-6) / 8)
        # Amplitudes are linear given centres and widths: start from their least-squares values.
        basis = np.exp(-(((R[:, None] - centres) / width) ** 2))
        amps = np.linalg.lstsq(basis, z, rcond=None)[0]
        p0 = np.column_stack([amps, centres, width]).ravel()

        def jac(p: np.ndarray) -> np.ndarray:
            a, b, c = p.reshape(5, 3).T
            d = (R[:, None] - b) / c
            E = np.exp(-d * d)
            return np.stack([E, a * E * 2 * d / c, a * E * 2 * d * d / c], axis=-1).reshape(len(R), 15)

        def residual(p: np.ndarray) -> np.ndarray:
            return self._model(R, *p) - z

        params = least_squares(residual, p0, jac=jac, method="lm", x_scale="jac",
                               xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=5000).x
        self.params = params.reshape(5, 3)
        check_t = np.linspace(theta[0], theta[-1], 5 * samples)
        Rc, zc = segment1_radius(geom, check_t)
        self.max_error_mm = float(np.max(np.abs(self(Rc) - zc)))

    @staticmethod
    def _model(R: ArrayLike, *params: float) -> np.ndarray:
        p = np.asarray(params).reshape(5, 3)
        Rc = np.asarray(R)[..., None]
        return np.sum(p[:, 0] * np.exp(-(((Rc - p[:, 1]) / p[:, 2]) ** 2)), axis=-1)

    def __call__(self, R: ArrayLike) -> np.ndarray:
        """f_z(R), mm."""
        return self._model(R, *self.params.ravel())


@lru_cache(maxsize=32)
def _gaussian_fit(geom: kin.Geometry, bend_max: float) -> GaussianSurfaceFit:
    return GaussianSurfaceFit(geom, bend_max)


def segment1_from_mid(
    robot: IKRobot, mid: ArrayLike, method: str = "exact"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Segment 1 and z_T from mid positions (eq. 10-15).

    Parameters
    ----------
    robot : Robot or IKRobot
    mid : array_like, shape (..., 3), mm
    method : {"exact", "gaussian"}

    Returns
    -------
    theta1, phi1, z_T : ndarray, shape (...)
    status : ndarray of int, shape (...)
        0, or 2 (radially out of reach) / 3 (z_T out of range) of :data:`STATUS`.
    """
    geom = robot.geometry
    mid = np.asarray(mid, dtype=float)
    px, py, pz = mid[..., 0], mid[..., 1], mid[..., 2]
    phi1 = np.arctan2(py, px)
    R = np.hypot(px, py)
    hi = theta1_monotone_limit(geom, robot.bend_max)
    R_hi, _ = segment1_radius(geom, hi)
    status = np.where(R > R_hi * (1 + 1e-12) + 1e-12, 2, 0)
    Rc = np.minimum(R, R_hi)
    if method == "exact":
        lo_t, hi_t = np.zeros_like(Rc), np.full_like(Rc, hi)
        for _ in range(60):  # bisection: R(theta) is monotone on [0, hi]
            m = 0.5 * (lo_t + hi_t)
            below = segment1_radius(geom, m)[0] < Rc
            lo_t, hi_t = np.where(below, m, lo_t), np.where(below, hi_t, m)
        theta1 = 0.5 * (lo_t + hi_t)
        z_T = pz - segment1_radius(geom, theta1)[1]
    elif method == "gaussian":
        z_T = pz - _gaussian_fit(geom, robot.bend_max)(Rc)
        theta1 = 2 * np.arctan2(Rc, pz - geom.L0 - z_T + 0.5 * geom.Lmid)
    else:
        raise InputError(f"unknown segment-1 method {method!r} (valid: 'exact', 'gaussian')")
    tol = 1e-9
    status = np.where((status == 0) & ((z_T < robot.z_min - tol) | (z_T > robot.z_max + tol)),
                      3, status)
    z_T = np.clip(z_T, robot.z_min, robot.z_max)
    phi1 = np.where(R > 0, phi1, 0.0)
    return theta1, kin.wrap_angles(phi1), z_T, status


def _segment2_start(robot, w, tip):
    """In-plane initial guess for (u2, v2) given segment 1 in w, shape (..., 2)."""
    geom = robot.geometry
    phi2, target_angle = segment2_direction(geom, w[..., 0], w[..., 1], w[..., 4], tip)
    lo, hi = np.zeros(phi2.shape), np.full(phi2.shape, robot.bend_max)
    for _ in range(40):  # the tip's polar angle in the bending plane grows with theta2
        m = 0.5 * (lo + hi)
        below = np.arctan2(*segment2_tip(geom, m)) < target_angle
        lo, hi = np.where(below, m, lo), np.where(below, hi, m)
    theta2 = 0.5 * (lo + hi)
    return np.stack([theta2 * np.cos(phi2), theta2 * np.sin(phi2)], axis=-1)


def dls_step(
    robot: IKRobot,
    w: np.ndarray,
    J: np.ndarray,
    e: np.ndarray,
    cols: Sequence[int] = (0, 1, 2, 3, 4),
    weight: ArrayLike | None = None,
    *,
    grad: np.ndarray | None = None,
    step: float = 0.5,
) -> np.ndarray:
    """One damped least-squares (Gauss-Newton) step towards a tip target, batched over (...).

    The columns ``cols`` of w move (k of them). Their Jacobian columns are
    scaled by ``weight`` so that mm and rad are comparable; the step is the
    minimum-norm one in those weighted units. Where the step would leave the
    joint limits, the limit is made active for this step, so the other
    directions take up the motion instead of the clip wasting it: the z_T
    column (index 4), when it moves, is frozen where z_T is at a bound and the
    step points outward; in a plain tip step (no ``grad``) a segment's bending
    vector (columns 0-1 or 2-3, both moving, equally weighted) at ``|(u, v)| =
    bend_max`` with an outward step may only turn (change phi). Without the second rule a target that needs a
    segment at its bend limit stalled short of it: the step pointed outward and
    the clip pulled it back, every iteration.

    Parameters
    ----------
    robot : Robot or IKRobot
        Its z_T bounds, mm, and bend limit, rad.
    w : ndarray, shape (..., 5)
        Bending vectors and translation (u1, v1, u2, v2, z_T), rad and mm.
    J : ndarray, shape (..., 3, 5)
        Tip Jacobian d tip / d w at w (:func:`~tdcr_planner.model.kinematics.body_jacobian_uv`), mm/rad and 1.
    e : ndarray, shape (..., 3)
        Tip error, target minus tip, mm.
    cols : sequence of int
        Columns of w that move.
    weight : array_like, shape (k,), optional
        Scale of each moving column (e.g. ``UV_WEIGHTS[cols]``); ones by default.
    grad : ndarray, shape (..., k), optional
        Direction of an objective in the weighted columns, descended by
        ``step * grad`` in the null space of the tip Jacobian, so the tip keeps
        tracking its target (redundancy resolution).
    step : float
        Null-space step size (used with ``grad`` only).

    Returns
    -------
    dx : ndarray, shape (..., k)
        The step in weighted units, its norm cut to 0.3: ``w[..., cols]``
        changes by ``dx * weight``.
    """
    cols = list(cols)
    k = len(cols)
    scale = np.ones(k) if weight is None else np.asarray(weight, float)
    z_col = cols.index(4) if 4 in cols else None
    # Bending vectors both of whose columns move: their (u, v) indices among cols.
    pairs = [] if grad is not None else \
        [(cols.index(a), cols.index(a + 1)) for a in (0, 2) if a in cols and a + 1 in cols]
    lead = w.shape[:-1]
    wf = w.reshape(-1, w.shape[-1])
    Jw = (J[..., cols] * scale).reshape(-1, 3, k)
    ef = np.broadcast_to(e, lead + (3,)).reshape(-1, 3)
    gf = None if grad is None else np.broadcast_to(grad, lead + (k,)).reshape(-1, k)
    # P (B, k, k): the directions that may move in this step, identity less the active limits; the
    # step is P times the least-squares step of the restricted Jacobian J P (P is a projection).
    # None stands for the identity until a limit is active: most steps have none, and the edge
    # checks of RRT* take one step at a time, where every array operation saved counts.
    P = None
    for _pass in range(1 + (z_col is not None) + len(pairs)):
        dx = _restricted_step(Jw, ef, gf, P, step)
        P, changed = _activate_limits(robot, wf, dx, P, cols, z_col, pairs)
        if not changed:
            break
    dx = dx.reshape(lead + (k,))
    n = np.sqrt(np.sum(dx * dx, axis=-1, keepdims=True))
    return dx * np.minimum(1.0, _DLS_MAX_STEP / np.maximum(n, 1e-300))


def _restricted_step(Jw: np.ndarray, ef: np.ndarray, gf: np.ndarray | None, P: np.ndarray | None,
                     step: float) -> np.ndarray:
    """The least-squares step (B, k) of the restricted Jacobian ``Jw P`` (B, 3, k) towards ``ef`` (B, 3).

    ``P`` None is the identity. With ``gf`` (B, k), ``step * P gf`` is
    descended in the null space of ``Jw P``.
    """
    Js = Jw if P is None else Jw @ P
    JT = np.swapaxes(Js, -1, -2)
    A = Js @ JT + _DLS_DAMPING
    dx = (JT @ np.linalg.solve(A, ef[..., None]))[..., 0]
    if gf is not None:
        g = gf if P is None else np.einsum("bij,bj->bi", P, gf)
        Jpinv_J = JT @ np.linalg.solve(A, Js)
        dx = dx - step * (g - np.einsum("bij,bj->bi", Jpinv_J, g))
    return dx


def _activate_limits(robot: IKRobot, wf: np.ndarray, dx: np.ndarray, P: np.ndarray | None, cols: list[int],
                     z_col: int | None, pairs: list[tuple[int, int]]) -> tuple[np.ndarray | None, bool]:
    """``(P, changed)``: ``P`` (B, k, k) with the limits that ``dx`` (B, k) would leave made active.

    The rules of :func:`dls_step`: z_T (column ``z_col``) frozen at a bound it
    would leave; a bending vector (index pair in ``pairs``) at its bend limit
    with an outward step turned only. ``P`` None (the identity) stays None when
    no limit is active; otherwise it is created or updated in place.
    """
    k = len(cols)
    changed = False
    if z_col is not None:
        z = wf[:, 4]
        out = ((z <= robot.z_min) & (dx[:, z_col] < 0)) | ((z >= robot.z_max) & (dx[:, z_col] > 0))
        if P is not None:
            out &= P[:, z_col, z_col] != 0
        if out.any():
            P = np.broadcast_to(np.eye(k), (len(wf), k, k)).copy() if P is None else P
            P[out, z_col, :] = 0.0
            P[out, :, z_col] = 0.0
            changed = True
    for iu, iv in pairs:
        u, v = wf[:, cols[iu]], wf[:, cols[iv]]
        n = np.hypot(u, v)
        out = (n >= robot.bend_max * (1 - 1e-9)) & (u * dx[:, iu] + v * dx[:, iv] > 0)
        if P is not None:
            out &= P[:, iu, iu] == 1.0
        if out.any():
            P = np.broadcast_to(np.eye(k), (len(wf), k, k)).copy() if P is None else P
            t = np.stack([-v[out], u[out]], axis=-1) / n[out, None]  # the turning direction
            rows = np.flatnonzero(out)
            uv = np.array([iu, iv])
            P[np.ix_(rows, uv, uv)] = t[:, :, None] * t[:, None, :]
            changed = True
    return P, changed


def _gauss_newton(robot, w, tip, cols, max_iter, tol, weight=None, ref=None, step=0.5,
                  ref_weight=None):
    """Damped Gauss-Newton (:func:`dls_step`) on the tip residual over the columns ``cols`` of w.

    With ``ref`` (a (..., 5) reference) the null-space of the tip Jacobian is
    used to descend ``|w_bend - ref_bend|**2`` while the tip is tracked
    (tip-only redundancy resolution). ``weight`` scales the columns so mm and
    rad are comparable; ``ref_weight`` weighs the objective per column (0 leaves
    a column out of it). Returns the updated w, tip residual and iterations.
    """
    geom = robot.geometry
    cols = np.asarray(cols)
    scale = np.ones(len(cols)) if weight is None else np.asarray(weight, float)
    ref_weight = np.ones(len(cols)) if ref_weight is None else np.asarray(ref_weight, float)
    iters = np.zeros(w.shape[:-1], dtype=int)
    active = np.ones(w.shape[:-1], dtype=bool)
    for _ in range(max_iter):
        pts, J = kin.body_jacobian_uv(geom, w, [geom.total_length])
        e = tip - pts[..., 0, :]
        err = np.linalg.norm(e, axis=-1)
        done = err < tol
        if ref is None:
            active &= ~done
            if not active.any():
                break
        grad = None if ref is None else ref_weight * (w[..., cols] - ref[..., cols]) / scale
        dx = dls_step(robot, w, J[..., 0, :, :], e, cols, scale, grad=grad, step=step)
        if ref is not None and float(np.linalg.norm(dx, axis=-1).max(initial=0.0)) < 1e-12:
            break  # the descent has stopped moving everywhere: a stationary point of the objective
        if ref is None:
            active &= np.linalg.norm(dx, axis=-1) >= 1e-12  # stationary: the closest it gets
        upd = np.where(active[..., None], dx * scale, 0.0)
        w = w.copy()
        w[..., cols] += upd
        w = robot.clip_uv(w)
        iters += active
    pts = kin.body_points(geom, w, [geom.total_length])[..., 0, :]
    return w, np.linalg.norm(tip - pts, axis=-1), iters


def inverse(
    robot: IKRobot,
    tip: ArrayLike,
    mid: ArrayLike | None = None,
    *,
    q0: ArrayLike | None = None,
    rule: str = "least_bending",
    segment1: str = "exact",
    tol: float | None = None,
    max_iter: int = 30,
) -> IKResult:
    """Inverse kinematics for tip (and optionally mid) targets.

    Parameters
    ----------
    robot : Robot or IKRobot
    tip : array_like, shape (..., 3)
        Tip targets, mm.
    mid : array_like, shape (..., 3), optional
        Mid-position targets, mm (the paper's two-point IK). Without it the
        redundancy is resolved by ``rule``.
    q0 : array_like, shape (..., 5), optional
        Start configurations for the tip-only solve (and the reference of
        ``rule="nearest"``).
    rule : {"least_bending", "nearest"}
        Tip-only redundancy rule.
    segment1 : {"exact", "gaussian"}
        Segment-1 solution from the mid position.
    tol : float, optional
        Success threshold on the tip (and mid) residual, mm. Default 1e-6; with
        ``segment1="gaussian"`` and a mid target, 1e-6 plus twice the fit's own
        error (``GaussianSurfaceFit.max_error_mm``, about 2.5e-3 mm for the
        default robot), which the fitted z_T carries into both positions: an
        answer as good as the fit is a success, not "unreachable".
    max_iter : int
        Newton iterations of the segment-2 solve (tip-only uses 8x as many).

    Returns
    -------
    IKResult
    """
    if tol is None:
        tol = 1e-6
        if segment1 == "gaussian" and mid is not None:
            tol += 2.0 * _gaussian_fit(robot.geometry, robot.bend_max).max_error_mm
    # Far-off targets (1e300 mm) overflow to inf residuals: a failure to report, not a warning.
    with np.errstate(over="ignore", invalid="ignore"):
        return _inverse(robot, tip, mid, q0, rule, segment1, tol, max_iter)


def _inverse(robot, tip, mid, q0, rule, segment1, tol, max_iter) -> IKResult:
    tip = np.asarray(tip, dtype=float)
    if tip.shape[-1:] != (3,):
        raise InputError(f"tip must have shape (..., 3), got {tip.shape}")
    finite = np.all(np.isfinite(tip), axis=-1)
    if mid is not None:
        mid = np.asarray(mid, dtype=float)
        if mid.shape[-1:] != (3,):
            raise InputError(f"mid must have shape (..., 3), got {mid.shape}")
        tip, mid = np.broadcast_arrays(tip, mid)
        finite &= np.all(np.isfinite(mid), axis=-1)
        res = _inverse_mid_tip(robot, np.where(finite[..., None], tip, 0.0),
                               np.where(finite[..., None], mid, 0.0), segment1, tol, max_iter)
    else:
        if rule not in ("least_bending", "nearest"):
            raise InputError(f"unknown rule {rule!r} (valid: 'least_bending', 'nearest')")
        if rule == "nearest" and q0 is None:
            raise InputError("rule='nearest' needs q0")
        res = _inverse_tip(robot, np.where(finite[..., None], tip, 0.0), q0, rule, tol, max_iter)
    res.status = np.where(finite, res.status, 6)
    res.success = res.status == 0
    res.message = _summary(res.status)
    return res


def _inverse_mid_tip(robot, tip, mid, segment1, tol, max_iter) -> IKResult:
    geom = robot.geometry
    th1, ph1, z, status = segment1_from_mid(robot, mid, segment1)
    w = np.zeros(tip.shape[:-1] + (5,))
    w[..., 0], w[..., 1], w[..., 4] = th1 * np.cos(ph1), th1 * np.sin(ph1), z
    w[..., 2:4] = _segment2_start(robot, w, tip)
    w, err, iters = _gauss_newton(robot, w, tip, [2, 3], max_iter, tol * 1e-3)
    # Five unknowns, six equations: measured points (rounded, noisy) are never exactly consistent.
    # Segment 1 matched the mid exactly and left the whole misfit to the tip; a joint least-squares
    # polish spreads it over both points, and the residuals are what success is judged by.
    w = _joint_least_squares(robot, w, tip, mid, _JOINT_LSQ_ITERATIONS)
    arcs = [geom.mid_arc_length, geom.total_length]
    pts = kin.body_points(geom, w, arcs)
    mid_err = np.linalg.norm(pts[..., 0, :] - mid, axis=-1)
    err = np.linalg.norm(pts[..., 1, :] - tip, axis=-1)
    status = np.where((status == 0) & (err > tol), 4, status)
    status = np.where((status == 0) & (mid_err > tol), 1, status)
    q = kin.uv_to_configuration(w)
    return IKResult(q, err, mid_err, iters, status == 0, status)


#: Gauss-Newton steps of the joint tip-and-mid polish (quadratic convergence from a start that is
#: already within micrometres: two would do, the rest is margin).
_JOINT_LSQ_ITERATIONS = 4


def _joint_least_squares(robot, w, tip, mid, iterations: int) -> np.ndarray:
    """Gauss-Newton on |tip(w) - tip|^2 + |mid(w) - mid|^2 over all of w (..., 5), within the limits."""
    geom = robot.geometry
    arcs = [geom.mid_arc_length, geom.total_length]
    target = np.stack([mid, tip], axis=-2)  # (..., 2, 3)
    damping = 1e-9 * np.eye(5)
    for _ in range(iterations):
        pts, J = kin.body_jacobian_uv(geom, w, arcs)  # (..., 2, 3), (..., 2, 3, 5)
        r = (pts - target).reshape(pts.shape[:-2] + (6,))
        J = J.reshape(J.shape[:-3] + (6, 5))
        JT = np.swapaxes(J, -1, -2)
        step = np.linalg.solve(JT @ J + damping, (JT @ r[..., None]))[..., 0]
        w = robot.clip_uv(w - step)
    return w


#: Bends (theta1, theta2) of the retry starts, as fractions of bend_max (each towards and away from
#: the target's azimuth, at z_min and at z_max).
_RETRY_BENDS = ((0.5, 0.5), (0.95, 0.95), (0.95, 0.3), (0.3, 0.95))


def _inverse_tip(robot, tip, q0, rule, tol, max_iter) -> IKResult:
    shape = tip.shape[:-1]
    if q0 is not None:
        w0 = robot.clip_uv(np.broadcast_to(kin.configuration_to_uv(q0), shape + (5,)))[None]
    else:
        # Three starts (z_T low, middle, high), solved as one batch along a leading axis.
        w0 = np.zeros((3,) + shape + (5,))
        w0[..., 0] = w0[..., 2] = 1e-3  # off the straight pose: any direction is a descent
        w0[..., 4] = np.linspace(robot.z_min, robot.z_max, 3).reshape((3,) + (1,) * len(shape))
    ref = w0 if rule == "nearest" else np.zeros_like(w0)
    w, err, iters = _tip_starts(robot, w0, tip, ref, rule, tol, max_iter)
    fail = err > tol
    if fail.any():
        # Targets far out need both segments well bent: the descent from near-straight starts can
        # end on a joint limit short of them. Retry those from bent starts towards the target.
        t = tip[fail]
        starts = []
        for f1, f2 in _RETRY_BENDS:
            # Bent towards the target's azimuth, or away from it (curled back past the axis).
            for a, z in itertools.product(np.arctan2(t[:, 1], t[:, 0]) + np.array([[0.0], [np.pi]]),
                                          (robot.z_min, robot.z_max)):
                s0 = np.zeros((len(t), 5))
                s0[:, 0], s0[:, 1] = f1 * robot.bend_max * np.cos(a), f1 * robot.bend_max * np.sin(a)
                s0[:, 2], s0[:, 3] = f2 * robot.bend_max * np.cos(a), f2 * robot.bend_max * np.sin(a)
                s0[:, 4] = z
                starts.append(s0)
        w1 = np.stack(starts)
        ref1 = np.broadcast_to(ref[:, fail][:1], w1.shape) if rule == "nearest" else np.zeros_like(w1)
        # Reach the target first (plain tip steps), then descend the objective from there.
        wr, er, ir = _tip_starts(robot, w1, t, ref1, rule, tol, max_iter, descend=False)
        solved = np.flatnonzero(er <= tol)
        if solved.size:
            wd, ed, idd = _tip_starts(robot, wr[solved][None], t[solved], ref1[:1, solved], rule, tol,
                                      max_iter)
            keep = solved[ed <= tol]
            wr[keep], er[keep] = wd[ed <= tol], ed[ed <= tol]
            ir[keep] += idd[ed <= tol]
        better = er < err[fail]
        idx = np.flatnonzero(fail.ravel())[better]
        w.reshape(-1, 5)[idx], err.reshape(-1)[idx] = wr[better], er[better]
        iters.reshape(-1)[idx] += ir[better]
    status = np.where(err <= tol, 0, 5)
    return IKResult(kin.uv_to_configuration(w), err, None, iters, status == 0, status)


def _tip_starts(robot, w0, tip, ref, rule, tol, max_iter, descend=True):
    """Tip-only solves from a stack of starts w0 (S, ..., 5); the best per target, shapes (...).

    Best: the least objective among the starts that reach the tip within tol,
    else the smallest tip error.
    """
    targets = np.broadcast_to(tip, w0.shape[:-1] + (3,))
    # least bending leaves z_T out of the objective; nearest counts it too.
    ref_weight = np.array([1, 1, 1, 1, 1.0 if rule == "nearest" else 0.0])
    # Descend the objective while tracking the tip, then polish the tip alone; z_T in mm is
    # scaled to the size of a bending step (UV_WEIGHTS) so one metric serves both.
    w, it1 = w0, 0
    if descend:
        w, _, it1 = _gauss_newton(robot, w0, targets, [0, 1, 2, 3, 4], 8 * max_iter, 0.0,
                                  weight=UV_WEIGHTS, ref=ref, step=0.2, ref_weight=ref_weight)
    w, err, it2 = _gauss_newton(robot, w, targets, [0, 1, 2, 3, 4], max_iter * (1 if descend else 3),
                                tol * 1e-3, weight=UV_WEIGHTS)
    bend = np.sum(((w - ref) * ref_weight)[..., :4] ** 2, axis=-1)
    best = np.argmin(np.where(err <= tol, bend, 1e6 + err), axis=0)[None]
    w = np.take_along_axis(w, best[..., None], axis=0)[0]
    err = np.take_along_axis(err, best, axis=0)[0]
    iters = np.take_along_axis(it1 + it2, best, axis=0)[0]
    return w, err, iters


def _summary(status: np.ndarray) -> str:
    status = np.asarray(status)
    n = status.size
    bad = np.flatnonzero(status.ravel() != 0)
    if bad.size == 0:
        return "solved" if n == 1 else f"all {n} targets solved"
    first = int(bad[0])
    where = "" if n == 1 else f" ({bad.size} of {n} failed; first at flat index {first})"
    return STATUS[int(status.ravel()[first])] + where
