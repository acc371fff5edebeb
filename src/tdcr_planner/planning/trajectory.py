"""Continuisation (paper Section 3.1): key frames -> tip and mid splines -> dense configurations.

Every key frame ``C_i`` (..., N, 5) gives a tip and a mid position (eq. 2 and
5). A not-a-knot cubic spline through the N tip positions
and one through the N mid positions, both over the uniform knot parameter
``t_i = i / (N - 1)``, are sampled at ``M`` uniform parameter values (default
:data:`DEFAULT_SAMPLES`), and each sampled pair (mid, tip) = (s1, s2) is turned
into a configuration by the mid + tip IK. The first and last dense
configurations are the first and last key frames themselves, so the plan
starts exactly at the start configuration and ends exactly where the last key
frame puts the tip.

Because the knots are shared, the splines are one linear map: the dense
positions are ``W @ key positions`` with a fixed (M, N) matrix ``W``
(:func:`spline_matrix`), which makes a whole population one matrix product.

Two IK back ends produce the dense configurations: the foundation's
``robot.inverse(tip, mid)`` (``exact=True``), and :class:`MidTipTable`, a
table inversion of the same closed forms, about 20 times faster on
(population, M) batches, which the planner uses both in the search and for
the plan it writes. It returns the in-plane segment-2 solution: the same as
``robot.inverse`` whenever the pair is reachable (tested); where an
interpolated pair is not exactly reachable, ``robot.inverse`` minimises the
tip miss instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..model import kinematics as kin
from ..model.ik import Z_WEIGHT_MM
from ..model.reach import (
    monotone_prefix,
    polar_angle,
    segment1_radius,
    segment2_base,
    segment2_direction,
    segment2_tip,
    theta1_monotone_limit,
)

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["DEFAULT_SAMPLES", "DEFAULT_KEY_FRAMES", "spline_matrix", "MidTipTable", "GoalFrames",
           "Trajectory", "continuise"]

#: Number of key frames N, start and goal frames included (not given by the paper).
DEFAULT_KEY_FRAMES = 6
#: Dense samples M (the paper does not give M): 6 per key-frame interval, about 5 mm of tip motion.
DEFAULT_SAMPLES = 31
#: Polar-angle mismatch (rad) at which the z_T root of a goal frame counts as found: 1e-10 mm at
#: segment 2's reach, far below the 1e-4 mm of the table interpolation.
_ROOT_TOL_RAD = 1e-12
#: z_T bracket width (mm) at which the root search stops.
_ROOT_TOL_MM = 1e-9


@lru_cache(maxsize=64)
def _spline_matrix(n_key: int, n_dense: int) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    knots = np.linspace(0.0, 1.0, n_key)
    t = np.linspace(0.0, 1.0, n_dense)
    # Splining the identity gives each key frame's weight at every dense sample.
    bc: Literal["not-a-knot", "natural"] = "not-a-knot" if n_key >= 4 else "natural"
    W = CubicSpline(knots, np.eye(n_key), axis=0, bc_type=bc)(t)
    W[0], W[-1] = np.eye(n_key)[0], np.eye(n_key)[-1]
    W.setflags(write=False)
    return W


def spline_matrix(n_key: int, n_dense: int) -> np.ndarray:
    """The (M, N) matrix mapping N key positions to M cubic-spline samples.

    Knots at ``i / (N - 1)``, samples at ``j / (M - 1)``; not-a-knot end
    conditions (natural for N < 4). Rows sum to 1; the first and last rows
    pick the first and last key frame. Read-only (cached).
    """
    if n_key < 2:
        raise InputError(f"need at least 2 key frames, got {n_key}")
    if n_dense < 2:
        raise InputError(f"need at least 2 dense samples, got {n_dense}")
    return _spline_matrix(int(n_key), int(n_dense))


class MidTipTable:
    """Fast mid + tip inverse kinematics by table inversion of the closed forms.

    The closed forms are :mod:`tdcr_planner.model.ik`'s; only their inversion
    differs (tables and ``np.interp`` here, bisection there). Segment 1:
    ``phi1 = atan2(y, x)`` of the mid position and ``theta1`` from the
    monotone radial distance ``R(theta1)`` (eq. 11-13) by interpolation in a
    table up to where R stops growing, then ``z_T`` exactly. Segment 2: in
    segment 2's base frame the tip lies in the bending plane (``phi2``) at a
    polar angle that grows monotonically with ``theta2``; ``theta2`` is read
    from a table of that angle. Targets out of reach are clipped to the
    nearest limit, so the result is always a valid configuration;
    ``tip_error`` says how far it misses.

    Parameters
    ----------
    robot : Robot
    size : int
        Table entries per segment (theta over [0, bend_max], for segment 1 up
        to where R stops growing); 2049 keeps the interpolation error below
        1e-4 mm for the default robot.
    """

    def __init__(self, robot: Robot, size: int = 2049) -> None:
        g = robot.geometry
        self.robot = robot
        th1 = np.linspace(0.0, theta1_monotone_limit(g, robot.bend_max), size)
        # That limit was found on another grid: the prefix keeps np.interp's table increasing.
        self._th1, self._r1 = monotone_prefix(th1, segment1_radius(g, th1)[0])
        th = np.linspace(0.0, robot.bend_max, size)
        rho, height = segment2_tip(g, th)
        self._th2, self._a2 = monotone_prefix(th, np.arctan2(rho, height))
        # Distance from segment 2's base to the tip shrinks monotonically as it bends.
        th_r, neg_r = monotone_prefix(th, -np.hypot(rho, height))
        self._th_r, self._r2 = th_r[::-1], -neg_r[::-1]  # increasing distance for np.interp

    def __call__(self, tip: ArrayLike, mid: ArrayLike) -> np.ndarray:
        """Configurations (..., 5) for tip and mid targets (..., 3), mm."""
        robot, g = self.robot, self.robot.geometry
        tip, mid = np.broadcast_arrays(np.asarray(tip, float), np.asarray(mid, float))
        phi1 = np.arctan2(mid[..., 1], mid[..., 0])
        th1 = np.interp(np.hypot(mid[..., 0], mid[..., 1]), self._r1, self._th1)
        z = np.clip(mid[..., 2] - segment1_radius(g, th1)[1], robot.z_min, robot.z_max)
        phi2, polar = segment2_direction(g, th1 * np.cos(phi1), th1 * np.sin(phi1), z, tip)
        return np.stack([th1, kin.wrap_angles(phi1), self._theta2(polar), kin.wrap_angles(phi2), z], axis=-1)

    def _theta2(self, polar: np.ndarray) -> np.ndarray:
        """Bend theta2 (...) that puts the tip at polar angles ``polar`` (...) from segment 2's base, rad."""
        return np.interp(polar, self._a2, self._th2)

    def reach_with_segment1(self, theta1: ArrayLike, phi1: ArrayLike, z_hint: ArrayLike, tip: ArrayLike,
                            grid: int = 25, refine: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Segment 2 and z_T that put the tip on ``tip`` with segment 1 fixed at (theta1, phi1).

        z_T moves segment 2's base along the robot axis; the tip is reachable
        where the base-to-tip vector has the length and polar angle of one
        segment-2 bend. That 1-D condition is bracketed on a grid of ``grid``
        z_T values and refined by ``refine`` Illinois (regula falsi) steps;
        of several roots the one nearest ``z_hint`` is taken. Shapes (...)
        for the angles and z_hint, (..., 3) for tip (mm).

        Returns
        -------
        q : ndarray, shape (..., 5)
        error : ndarray, shape (...)
            Tip error of q, mm (large where no z_T in range reaches the tip).
        """
        robot = self.robot
        theta1, phi1, z_hint = np.broadcast_arrays(*(np.asarray(a, float) for a in (theta1, phi1, z_hint)))
        tip = np.broadcast_to(np.asarray(tip, float), theta1.shape + (3,))
        u1, v1 = theta1 * np.cos(phi1), theta1 * np.sin(phi1)
        base0, R1 = segment2_base(robot.geometry, u1, v1, np.zeros_like(u1))
        d0 = np.einsum("...ji,...j->...i", R1, tip - base0)  # local base-to-tip at z_T = 0
        e = R1[..., 2, :]  # R1^T z: what 1 mm of z_T subtracts from the local vector

        def mismatch(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            d = d0[..., None, :] - z[..., None] * e[..., None, :] if z.ndim > theta1.ndim \
                else d0 - z[..., None] * e
            r = np.linalg.norm(d, axis=-1)
            polar = polar_angle(d)
            th2 = np.interp(r, self._r2, self._th_r)
            valid = (r >= self._r2[0]) & (r <= self._r2[-1])
            return polar - np.interp(th2, self._th2, self._a2), valid

        zs = np.linspace(robot.z_min, robot.z_max, grid)
        F, valid = mismatch(np.broadcast_to(zs, theta1.shape + (grid,)))
        # Out of segment 2's distance range theta2 saturates, which keeps F continuous; a root
        # there misses the tip, so roots inside the range come first.
        change = np.sign(F[..., :-1]) != np.sign(F[..., 1:])
        mids = 0.5 * (zs[:-1] + zs[1:])
        outside = ~(valid[..., :-1] & valid[..., 1:])
        dist = np.where(change, np.abs(mids - z_hint[..., None]) + 1e3 * outside, np.inf)
        k = np.argmin(dist, axis=-1)
        found = np.isfinite(np.take_along_axis(dist, k[..., None], axis=-1)[..., 0])
        lo, hi = zs[k], zs[k + 1]
        f_lo = np.take_along_axis(F, k[..., None], axis=-1)[..., 0]
        f_hi = np.take_along_axis(F, k[..., None] + 1, axis=-1)[..., 0]
        last_left = np.zeros(theta1.shape, bool)  # which end the previous step replaced
        last_right = np.zeros(theta1.shape, bool)
        for _ in range(refine):
            denom = np.where(f_hi != f_lo, f_hi - f_lo, 1.0)
            z = np.clip(lo - f_lo * (hi - lo) / denom, lo, hi)
            f, _ = mismatch(z)
            left = np.sign(f) == np.sign(f_lo)
            # Illinois: when the same end is replaced twice running, halve the other end's value,
            # so that end moves too and the bracket closes superlinearly instead of one-sidedly.
            f_hi = np.where(left, np.where(last_left, 0.5 * f_hi, f_hi), f)
            f_lo = np.where(left, f, np.where(last_right, 0.5 * f_lo, f_lo))
            lo, hi = np.where(left, z, lo), np.where(left, hi, z)
            last_left, last_right = left, ~left
            # Stop once every bracket holds a root or has closed on a jump of F (a sign change
            # without a root): the remaining steps would change nothing that matters.
            if np.all((np.abs(f) <= _ROOT_TOL_RAD) | (hi - lo <= _ROOT_TOL_MM) | ~found):
                break
        z = np.where(found, z, np.clip(z_hint, robot.z_min, robot.z_max))
        phi2, polar = segment2_direction(robot.geometry, u1, v1, z, tip)
        q = np.stack([theta1, kin.wrap_angles(phi1), self._theta2(polar), kin.wrap_angles(phi2), z], axis=-1)
        return q, np.linalg.norm(robot.tip_position(q) - tip, axis=-1)


class GoalFrames:
    """Configurations that put the tip on a goal, chosen by their segment-1 genes.

    :meth:`MidTipTable.reach_with_segment1` solves segment 2 and z_T for a
    given segment 1, but most segment-1 bends cannot reach a given goal at
    all. So a table of goal configurations is sampled once on a (theta1, phi1)
    grid (the lowest and the highest z_T root, plus ``fallback``); genes
    whose own segment 1 reaches the goal keep it, the others take the table
    entry nearest in bending-vector space, so every decoded frame is on the
    goal.

    Parameters
    ----------
    table : MidTipTable
    goal : array_like (3,), mm
    fallback : array_like (5,), optional
        A configuration known to reach the goal (e.g. its least-bending IK),
        always in the table.
    tol : float
        Largest accepted tip error, mm.
    grid : (int, int)
        theta1 and phi1 grid sizes.
    """

    def __init__(self, table: MidTipTable, goal: ArrayLike, fallback: ArrayLike | None = None,
                 tol: float = 1e-3,
                 grid: tuple[int, int] = (31, 72)) -> None:
        robot = table.robot
        self.table, self.goal, self.tol = table, np.asarray(goal, float).reshape(3), float(tol)
        th, ph = np.meshgrid(np.linspace(0.0, robot.bend_max, grid[0]),
                             np.linspace(-np.pi, np.pi, grid[1], endpoint=False), indexing="ij")
        found = []
        for hint in (robot.z_min, robot.z_max):  # the lowest and the highest z_T root
            q, err = table.reach_with_segment1(th.ravel(), ph.ravel(), hint, self.goal)
            found.append(q[err <= tol])
        if fallback is not None:
            found.append(np.asarray(fallback, float).reshape(1, 5))
        q = np.unique(np.round(np.concatenate(found), 9), axis=0)
        if len(q) == 0:
            raise InputError(f"no configuration of the robot reaches the goal {self.goal.tolist()}")
        #: Sampled goal configurations, shape (n, 5).
        self.configurations = q
        self._keys = self._key(q[:, 0], q[:, 1], q[:, 4])  # (n, 3); a few hundred: brute force is quick

    @staticmethod
    def _key(theta1: np.ndarray, phi1: np.ndarray, z: np.ndarray) -> np.ndarray:
        # z_T scaled like the IK steps weigh it, so translation and bending share one distance.
        return np.stack([theta1 * np.cos(phi1), theta1 * np.sin(phi1), z / Z_WEIGHT_MM], axis=-1)

    def __call__(self, theta1: ArrayLike, phi1: ArrayLike, z_hint: ArrayLike) -> np.ndarray:
        """Goal configurations (..., 5) for segment-1 genes (...) (rad, rad, mm)."""
        q, err = self.table.reach_with_segment1(theta1, phi1, z_hint, self.goal)
        miss = err > self.tol
        if miss.any():
            th, ph, z = np.broadcast_arrays(theta1, phi1, z_hint)
            d = self._key(th[miss], ph[miss], z[miss])[:, None, :] - self._keys
            q[miss] = self.configurations[np.argmin(np.einsum("mki,mki->mk", d, d), axis=1)]
        return q


@dataclass
class Trajectory:
    """Dense configuration sequence of key frames.

    Attributes
    ----------
    robot : Robot
    configurations : ndarray, shape (..., M, 5)
    tip_spline, mid_spline : ndarray, shape (..., M, 3)
        The spline samples the IK was asked to reach, mm.
    key_tip, key_mid : ndarray, shape (..., N, 3)
        Tip and mid positions of the key frames, mm.
    """

    robot: Robot
    configurations: np.ndarray
    tip_spline: np.ndarray
    mid_spline: np.ndarray
    key_tip: np.ndarray
    key_mid: np.ndarray

    @cached_property
    def tip_path(self) -> np.ndarray:
        """Tip positions of the configurations (forward kinematics), (..., M, 3), mm."""
        return self.robot.tip_position(self.configurations)

    @cached_property
    def mid_path(self) -> np.ndarray:
        """Mid positions of the configurations, (..., M, 3), mm."""
        return self.robot.mid_position(self.configurations)

    @property
    def ik_error(self) -> np.ndarray:
        """Largest tip or mid miss of the IK along each sequence, shape (...), mm."""
        e = np.maximum(np.linalg.norm(self.tip_path - self.tip_spline, axis=-1),
                       np.linalg.norm(self.mid_path - self.mid_spline, axis=-1))
        return e.max(axis=-1)


def continuise(robot: Robot, key_frames: ArrayLike, samples: int = DEFAULT_SAMPLES, *, exact: bool = True,
               table: MidTipTable | None = None) -> Trajectory:
    """Dense configurations along the tip and mid splines of key frames.

    Parameters
    ----------
    robot : Robot
    key_frames : array_like, shape (..., N, 5)
    samples : int
        M, the number of dense configurations (first and last are the end key frames).
    exact : bool
        IK by ``robot.inverse`` (True) or by a :class:`MidTipTable` (False, fast).
    table : MidTipTable, optional
        Table to reuse with ``exact=False`` (built for ``robot`` otherwise).

    Returns
    -------
    Trajectory
    """
    key = np.asarray(key_frames, dtype=float)
    if key.ndim < 2 or key.shape[-1] != 5:
        raise InputError(f"key_frames must have shape (..., N, 5), got {key.shape}")
    W = spline_matrix(key.shape[-2], samples)
    ends = robot.body_points(key, [robot.mid_arc_length, robot.total_length])  # (..., N, 2, 3)
    key_mid, key_tip = ends[..., 0, :], ends[..., 1, :]
    tip_s, mid_s = W @ key_tip, W @ key_mid  # (M, N) @ (..., N, 3)
    if exact:
        q = robot.inverse(tip_s, mid_s).q
    else:
        q = (table or MidTipTable(robot))(tip_s, mid_s)
    q[..., 0, :], q[..., -1, :] = key[..., 0, :], key[..., -1, :]
    return Trajectory(robot, q, tip_s, mid_s, key_tip, key_mid)
