"""Certified clearance of a continuous motion: a lower bound over every instant, not only the samples.

What is certified. A plan is a dense configuration sequence q_0 .. q_{M-1};
the controller executes it by interpolating the *actuation* linearly in time
between consecutive samples (:class:`~tdcr_planner.control.reference.Reference`).
The decoupled actuation is ``-r (u1, v1, u2, v2)`` and ``z_T``, linear in the
bending vectors ``w = (u1, v1, u2, v2, z_T)`` (``u = theta cos phi``, ``v =
theta sin phi``), so the executed motion between samples i and i + 1 is the
straight line ``w(t) = w_i + t (w_{i+1} - w_i)``, t in [0, 1], in
bending-vector space: there is no azimuth to wrap (a line through theta = 0
passes through the straight robot, as the tendons do), and the joint limits
hold along it when they hold at its ends (theta = |(u, v)| is convex along a
line, z_T is linear). The body is the set of balls of radius d/2 centred on
the continuous constant-curvature backbone p(s, t), s from the start of
segment 1 to the tip end; the clearance to a sphere (c, R) is
``min_s |c - p(s, t)| - d/2 - R``, to any other shape the signed distance of
the backbone to it minus d/2 (:mod:`tdcr_planner.world.obstacles`). Both are
1-Lipschitz in the backbone: moving every point by at most delta changes the
gap by at most delta, which is all the bound below uses of the shape.

The bound. Two errors separate a finite evaluation from that minimum:

* *Along the body.* At one instant the backbone is sampled at arc lengths
  that include every segment boundary, so each chord between neighbouring
  samples spans a single circular arc (or a straight piece) of curvature
  ``kappa = theta_k / L_k``. Every point of such an arc lies within its
  sagitta ``rho (1 - cos(kappa l / 2)) <= kappa l^2 / 8`` of the chord (l the
  arc length between the samples), and every chord point within it of the
  arc. Hence ``dist(c, chord) - sag <= dist(c, arc) <= dist(c, chord) + sag``.
* *In time.* The frame at arc length sigma is ``R(c1 w1) [R(c2 w2)]`` with
  ``c_k`` the fraction of segment k below sigma, each factor the exponential
  of a rotation vector ``c_k (-v_k, u_k, 0)`` whose angular velocity is at
  most ``c_k |d w_k / dt|`` (the SO(3) Jacobian of exp has operator norm 1).
  The tangent turns no faster than the frame and ``p(s) = (0, 0, L0 + z_T) +
  integral_0^s tangent``, so along a line in w a backbone point moves at most
  ``V(s) = |dz_T| + A1(s) |dw1| + A2(s) |dw2|`` mm per unit t, with
  ``A_k(s) = integral_0^s c_k(sigma) dsigma`` (the distances the segments'
  bending lever over). On a sub-interval of half-width h/2 around t_m no
  point is farther than ``(h/2) V(s)`` from where it is at t_m.

Together, for every t in the sub-interval and every obstacle j,
``gap_j(t) >= min_k [dist(c_j, chord_k(t_m)) - sag_k(t_m) - (h/2) V(s_k+)]
- d/2 - R_j`` with ``s_k+`` the upper end of chord k (V grows along the
body): a lower bound of the true clearance, never above it. The chord
distance plus the sagitta at t_m is an upper bound of the true clearance at
t_m. Spheres take the chord distance in closed form; the other shapes first
take the scene's signed-distance grid's proven lower bound of it (where that
is >= 0) and coal's exact chord distance where the minimum may lie
(:func:`_other_shapes_bounds`), so the bound stays a true lower bound and
ends within the tolerance of coal's exact minimum. A branch and bound over
sub-intervals (all intervals of a plan in one vectorised batch) halves every
sub-interval whose lower bound is below the best upper bound minus
``tolerance_mm`` and whose time error can still shrink, so the certified
minimum ends within about the tolerance of the true minimum. The backbone
sampling is chosen from the tolerance so that twice
the largest sagitta is below a quarter of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, fields
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.toml import short_repr
from ..model import kinematics as kin
from ..world.clearance import segment_distances

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.clearance import ObstacleSet
    from ..world.scene import Scene
    from ..world.tracking import MovingBalls

__all__ = ["Certificate", "certify", "certify_moving", "MovingClearance", "DEFAULT_TOLERANCE_MM",
           "points_per_segment_for"]

#: Default gap between the certified lower bound and the true minimum clearance it aims at, mm.
DEFAULT_TOLERANCE_MM = 0.05
#: Sub-intervals are not split below this width (a motion whose clearance is still not settled
#: there has a bound that cannot be refined by time, and keeps it).
_MIN_WIDTH = 2.0**-24
#: Numbers per array in one batch of sub-intervals (about 16 MB of float64).
_BATCH_ENTRIES = 2_000_000
#: What each type of a Certificate field is read from in JSON.
_JSON_TYPES: dict[str, tuple[type, ...]] = {"float": (int, float), "int": (int,), "bool": (bool,),
                                            "str": (str,)}
_METHOD = "lipschitz-subdivision"
_INTERPOLATION = "linear in actuation (bending vectors u, v and z_T) between consecutive configurations"


@dataclass(frozen=True)
class Certificate:
    """The certified clearance of a continuous motion (see the module docstring).

    Attributes
    ----------
    min_clearance_mm : float
        Lower bound of the body-to-obstacle gap over the whole motion, mm
        (+inf without obstacles).
    upper_bound_mm : float
        A gap the motion does reach (evaluated on the continuous body), mm:
        the true minimum lies in ``[min_clearance_mm, upper_bound_mm]``.
    required_mm : float
        The scene's clearance epsilon, mm.
    collision_free : bool
        ``min_clearance_mm >= required_mm`` and every configuration within
        the joint limits (which then hold along the whole motion).
    within_limits : bool
    interval : int
        Index i of the step q_i -> q_{i+1} holding the certified minimum (-1
        without obstacles; 0 for a single, motionless configuration).
    t : float
        Fraction of that step at the centre of the sub-interval holding it.
    obstacle : int
        Obstacle nearest there (-1 without obstacles).
    tolerance_mm : float
    points_per_segment : int
        Backbone samples per bent segment.
    evaluations : int
        Body evaluations (configurations) the bound took.
    time_s : float
    method, interpolation : str
        How it was certified.
    """

    min_clearance_mm: float
    upper_bound_mm: float
    required_mm: float
    collision_free: bool
    within_limits: bool
    interval: int
    t: float
    obstacle: int
    tolerance_mm: float
    points_per_segment: int
    evaluations: int
    time_s: float
    method: str = _METHOD
    interpolation: str = _INTERPOLATION

    def to_dict(self) -> dict[str, float | int | bool | str]:
        """The JSON structure plan files store under ``certificate``."""
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: Mapping[str, object], where: str = "<plan>") -> Certificate:
        """Read a plan file's ``certificate`` (JSON null back as the +inf of a scene without obstacles).

        ConfigError naming the field when one is missing or has the wrong
        type; fields it does not know are ignored.
        """
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in raw:
                if f.default is MISSING:
                    raise ConfigError(f"{where}: certificate is missing {f.name!r}")
                continue
            value: Any = raw[f.name]
            if value is None and f.name in ("min_clearance_mm", "upper_bound_mm"):
                value = math.inf  # JSON has no inf
            kind = _JSON_TYPES[str(f.type)]
            ok = isinstance(value, kind) and not (isinstance(value, bool) and bool not in kind)
            if not ok:
                raise ConfigError(f"{where}: certificate.{f.name} must be of type {f.type}, "
                                  f"got {short_repr(value)}")
            values[f.name] = float(value) if f.type == "float" else value
        return cls(**values)


def points_per_segment_for(robot: Robot, tolerance_mm: float) -> int:
    """Backbone samples per segment whose worst chord error (sagitta) is 1/8 of ``tolerance_mm``.

    ``sag = kappa l^2 / 8`` with ``kappa = bend_max / L`` and ``l = L / (n - 1)``;
    kept in [4, 400] (at 400 the sagitta may exceed it: the bound stays valid, only looser).
    """
    longest = max(robot.segment1_length, robot.segment2_length)
    n = 1 + math.ceil(math.sqrt(robot.bend_max * longest / tolerance_mm))
    return int(min(max(n, 4), 400))


def _lever_arms(geom: kin.Geometry, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A1(s), A2(s)``: integral over [0, s] of the bent fraction of segment 1 and 2, mm."""
    def integral(start: float, length: float) -> np.ndarray:
        inside = np.clip(s - start, 0.0, length)
        return inside**2 / (2.0 * length) + np.maximum(s - start - length, 0.0)

    return integral(0.0, geom.L1), integral(geom.L1 + geom.Lmid, geom.L2)


def certify(robot: Robot, scene: Scene, configurations: ArrayLike, *,
            tolerance_mm: float = DEFAULT_TOLERANCE_MM, points_per_segment: int | None = None,
            max_evaluations: int = 2_000_000) -> Certificate:
    """Certified minimum clearance of the motion through ``configurations``.

    Parameters
    ----------
    robot : Robot
    scene : Scene
    configurations : array_like, shape (M, 5)
        The dense sequence, executed with actuation interpolated linearly
        between consecutive rows (module docstring). One row is a motionless
        configuration.
    tolerance_mm : float
        How far below the true minimum the bound may end, mm (> 0).
    points_per_segment : int, optional
        Backbone samples per segment (default: from the tolerance,
        :func:`points_per_segment_for`).
    max_evaluations : int
        Body evaluations after which refinement stops; the bound stays a
        valid lower bound, only looser.

    Returns
    -------
    Certificate

    Examples
    --------
    A straight motion in configuration space, (M, 5) = (31, 5), through the built-in scene case1:

    >>> import numpy as np
    >>> import tdcr_planner as tp
    >>> robot, scene = tp.load_robot(), tp.load_scene("case1")
    >>> q = np.linspace([0.0, 0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0, 20.0], 31)
    >>> cert = tp.certify(robot, scene, q)
    >>> cert.collision_free, cert.min_clearance_mm <= cert.upper_bound_mm
    (True, True)
    """
    t_start = time.perf_counter()
    if not tolerance_mm > 0:
        raise InputError(f"tolerance_mm must be > 0, got {tolerance_mm}")
    q = np.asarray(configurations, dtype=float).reshape(-1, 5)
    if len(q) == 0:
        raise InputError("certify needs at least one configuration")
    limits = bool(np.all(robot.within_limits(q)))
    n = points_per_segment_for(robot, tolerance_mm) if points_per_segment is None else int(points_per_segment)
    required = float(scene.clearance)
    if scene.n_obstacles == 0:
        return Certificate(min_clearance_mm=math.inf, upper_bound_mm=math.inf, required_mm=required,
                           collision_free=limits, within_limits=limits, interval=-1, t=0.0, obstacle=-1,
                           tolerance_mm=float(tolerance_mm), points_per_segment=n, evaluations=0,
                           time_s=time.perf_counter() - t_start)
    motion = _Motion.of(robot, scene, q, n)
    lbs, where, best_ubs, evaluations = _refine(motion, float(tolerance_mm), max_evaluations)
    best_ub = float(best_ubs[0])
    k = int(np.argmin(lbs))
    lower_bound = float(min(lbs[k], best_ub))
    return Certificate(
        min_clearance_mm=lower_bound, upper_bound_mm=best_ub, required_mm=required,
        collision_free=bool(limits and lower_bound >= required), within_limits=limits,
        interval=int(where[k, 0]) if len(q) > 1 else 0, t=float(where[k, 1]), obstacle=int(where[k, 2]),
        tolerance_mm=float(tolerance_mm), points_per_segment=n, evaluations=int(evaluations),
        time_s=time.perf_counter() - t_start)


class MovingClearance(NamedTuple):
    """What :func:`certify_moving` proves of each of G motions.

    Attributes
    ----------
    min_clearance_mm : ndarray, shape (G,)
        Lower bound of the body's gap to the moving obstacles' balls over the whole motion, mm
        (+inf without moving obstacles); at least the gap to the obstacles themselves.
    obstacle : ndarray, shape (G,)
        The obstacle (scene index) holding it (-1 without moving obstacles).
    time_s : ndarray, shape (G,)
        When, s (the centre of the sub-interval holding it).
    """

    min_clearance_mm: np.ndarray
    obstacle: np.ndarray
    time_s: np.ndarray


def certify_moving(robot: Robot, balls: MovingBalls, motions: Sequence[tuple[ArrayLike, ArrayLike]], *,
                   required_mm: float | None = None, tolerance_mm: float = DEFAULT_TOLERANCE_MM,
                   points_per_segment: int | None = None,
                   deformation: tuple[ArrayLike, ArrayLike] | None = None,
                   max_evaluations: int = 2_000_000) -> MovingClearance:
    """Certified clearance of timed motions to moving obstacles, all motions in one batch.

    Each motion is ``(configurations (M, 5), times (M,) s)``, executed as :func:`certify`'s
    (actuation linear between rows), row i reached at ``times[i]`` (increasing; a repeated
    configuration is a wait). Over each sub-interval of time the moving obstacles lie in the
    balls ``balls.balls(t0, t1)`` gives (:class:`~tdcr_planner.world.tracking.MovingBalls`: the
    scene's own motion, or a tracker's prediction), and the bound is :func:`certify`'s with the
    distance to each ball (the obstacle's bound is the ball's surface) in place of a still
    shape's. Still obstacles are not checked here (a motion made of certified pieces keeps them).

    ``deformation``: ``(arc_lengths (m,) mm, offsets (m, 3) mm)``, a displacement of the body from
    the model's that persists over the motions (the estimated body less the model body at the
    measured actuation, as the refiner assumes), interpolated linearly in arc length; the body
    certified is the model's plus it (between samples the chord error stays the model arc's).

    ``required_mm``: a sub-interval whose bound reaches it is not refined further, nor is a motion
    that is proven to come closer (a decision needs no more); the bounds are then within
    ``tolerance_mm`` of the true minimum only where it is between the two.
    """
    tolerance_mm = float(tolerance_mm)
    if not tolerance_mm > 0:
        raise InputError(f"tolerance_mm must be > 0, got {tolerance_mm}")
    n = points_per_segment_for(robot, tolerance_mm) if points_per_segment is None else int(points_per_segment)
    g = len(motions)
    if not len(balls.obstacles) or not g:
        return MovingClearance(np.full(g, math.inf), np.full(g, -1), np.zeros(g))
    w0, dw, t0, dt, group = [], [], [], [], []
    for i, (q, times) in enumerate(motions):
        w = kin.configuration_to_uv(np.asarray(q, dtype=float).reshape(-1, 5))
        t = np.asarray(times, dtype=float).reshape(-1)
        if len(t) != len(w) or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise InputError(f"motion {i}: needs one finite, non-decreasing time per configuration, got "
                             f"{len(t)} times for {len(w)} configurations")
        if len(w) == 1:  # a configuration held for no time: one motionless step
            w, t = np.repeat(w, 2, axis=0), np.repeat(t, 2)
        w0.append(w[:-1])
        dw.append(np.diff(w, axis=0))
        t0.append(t[:-1])
        dt.append(np.diff(t))
        group.append(np.full(len(w) - 1, i))
    motion = _Motion.of_steps(robot, np.concatenate(w0), np.concatenate(dw), n, geometry=None,
                              column_obstacle=np.asarray(balls.obstacles, dtype=np.int64), balls=balls,
                              step_t0=np.concatenate(t0), step_dt=np.concatenate(dt),
                              offset=None if deformation is None else _offsets(robot, n, *deformation))
    steps = np.concatenate(group)
    target = math.inf if required_mm is None else float(required_mm) + tolerance_mm
    lbs, where, _, _ = _refine(motion, tolerance_mm, max_evaluations, steps, target)
    owner = steps[where[:, 0].astype(np.int64)]
    best = np.full(g, math.inf)
    np.minimum.at(best, owner, lbs)
    k = np.array([np.flatnonzero((owner == i) & (lbs == best[i]))[0] for i in range(g)])
    step = where[k, 0].astype(np.int64)
    time_s = motion.step_t0[step] + where[k, 1] * motion.step_dt[step]  # type: ignore[index]
    return MovingClearance(best, where[k, 2].astype(np.int64), time_s)


@dataclass(frozen=True)
class _Motion:
    """What bounding the clearance of one motion needs, fixed over the refinement.

    I is the number of steps, P the backbone samples, C the bound columns
    (the spheres, then one for all the other shapes together).
    """

    geom: kin.Geometry
    s: np.ndarray  # (P,) backbone arc lengths, mm
    ds: np.ndarray  # (P-1,) arc length of each chord, mm
    part: np.ndarray  # (P-1,) constant-curvature part of each chord: 0 segment 1, 1 segment 2, -1 straight
    length: np.ndarray  # (P-1,) length of that part, mm
    w: np.ndarray  # (I, 5) bending vectors u, v and z_T at each step's start
    dw: np.ndarray  # (I, 5) their change over each step
    speed: np.ndarray  # (I, P-1) V per chord, mm per unit t
    geometry: ObstacleSet | None  # the still obstacles (None: only moving ones)
    column_obstacle: np.ndarray  # (C,) the obstacle of each column (-1: the other shapes)
    body_r: float  # the body's radius, mm
    balls: MovingBalls | None = None  # the moving obstacles' balls over time (their columns last)
    step_t0: np.ndarray | None = None  # (I,) time of each step's start, s
    step_dt: np.ndarray | None = None  # (I,) each step's duration, s
    offset: np.ndarray | None = None  # (P, 3) mm added to the backbone samples (a persistent deformation)

    @classmethod
    def of(cls, robot: Robot, scene: Scene, q: np.ndarray, n: int) -> _Motion:
        """The motion through ``q`` (M, 5) in ``scene``, ``n`` backbone samples per segment."""
        w = kin.configuration_to_uv(q)
        if len(w) == 1:
            w = np.repeat(w, 2, axis=0)  # a motionless step
        geometry = scene.geometry
        column_obstacle = np.concatenate([geometry.sphere_index, [-1] if not geometry.all_spheres else []])
        return cls.of_steps(robot, w[:-1], np.diff(w, axis=0), n, geometry=geometry,
                            column_obstacle=column_obstacle)

    @classmethod
    def of_steps(cls, robot: Robot, w: np.ndarray, dw: np.ndarray, n: int, **obstacles: Any) -> _Motion:
        """Steps from bending vectors ``w`` (I, 5) by ``dw`` (I, 5), ``n`` samples per segment;
        ``obstacles``: the fields from ``geometry`` on."""
        geom = robot.geometry
        s = robot.backbone_arc_lengths(n)
        mid_s = 0.5 * (s[:-1] + s[1:])
        part = np.where(mid_s < geom.L1, 0, np.where((mid_s > geom.L1 + geom.Lmid)
                                                     & (mid_s < geom.L1 + geom.Lmid + geom.L2), 1, -1))
        a1, a2 = _lever_arms(geom, s[1:])  # at each chord's upper end, (P-1,)
        speed = (np.abs(dw[:, 4:5]) + a1 * np.hypot(dw[:, 0], dw[:, 1])[:, None]
                 + a2 * np.hypot(dw[:, 2], dw[:, 3])[:, None])
        return cls(geom=geom, s=s, ds=np.diff(s), part=part, length=np.where(part == 0, geom.L1, geom.L2),
                   w=w, dw=dw, speed=speed, body_r=0.5 * robot.outer_diameter, **obstacles)

    def bounds(self, idx: np.ndarray, t0: np.ndarray, h: np.ndarray,
               best_ub: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """Bounds over the sub-intervals [t0, t0 + h] (n,) of steps ``idx`` (n,).

        Returns each one's clearance lower bound (n,) mm, its least upper
        bound (n,) mm, the obstacle of each lower bound (n,) and each
        one's largest chord motion (n,) mm (or of a moving obstacle's ball, which halving the
        sub-interval shrinks). ``best_ub`` (mm) lets the other
        shapes skip what cannot be nearest.
        """
        geometry, n_columns = self.geometry, len(self.column_obstacle)
        radii = geometry.radii if geometry is not None else np.zeros(0)
        tm = t0 + 0.5 * h
        wm = self.w[idx] + tm[:, None] * self.dw[idx]
        pts = kin.body_points(self.geom, wm, self.s)  # (n, P, 3)
        if self.offset is not None:
            pts = pts + self.offset
        theta = np.stack([np.hypot(wm[:, 0], wm[:, 1]), np.hypot(wm[:, 2], wm[:, 3])], axis=-1)
        kappa = np.where(self.part >= 0, theta[:, np.maximum(self.part, 0)] / self.length, 0.0)
        sag = kappa * self.ds**2 / 8.0  # (n, P-1)
        motion = 0.5 * h[:, None] * self.speed[idx]  # (n, P-1)
        lower = np.empty((len(idx), len(self.s) - 1, n_columns))  # axis signed distances, before body_r
        upper = np.full_like(lower, np.inf)
        if geometry is not None and len(radii):
            d = np.sqrt(segment_distances(pts, geometry.centers, len(radii))[3]) - radii  # (n, P-1, K_s)
            lower[..., :len(radii)] = d - (sag + motion)[..., None]
            upper[..., :len(radii)] = d + sag[..., None]
        other = None
        if geometry is not None and not geometry.all_spheres:
            other = _other_shapes_bounds(geometry, pts, sag, motion, min(best_ub + self.body_r, upper.min()))
            lower[..., n_columns - 1], upper[..., n_columns - 1] = other[0], other[1]
        largest = motion.max(axis=1)
        if self.balls is not None:
            # The balls shrink with the sub-interval too: it is settled only when they cannot much.
            largest = np.maximum(largest, self._ball_bounds(idx, t0, h, pts, sag, motion, lower, upper))
        flat = lower.reshape(len(idx), -1)
        k_best = np.argmin(flat, axis=1)
        lb = flat[np.arange(len(idx)), k_best] - self.body_r
        column = k_best % n_columns
        obstacle = self.column_obstacle[column].astype(np.int64)
        if other is not None:  # the "other shapes" column: which of them
            chord = k_best // n_columns
            obstacle = np.where(column == n_columns - 1, other[2][np.arange(len(idx)), chord], obstacle)
        return lb, upper.reshape(len(idx), -1).min(axis=1) - self.body_r, obstacle, largest

    def _ball_bounds(self, idx: np.ndarray, t0: np.ndarray, h: np.ndarray, pts: np.ndarray, sag: np.ndarray,
                     motion: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """Fill the moving obstacles' columns (the last Km) of ``lower`` and ``upper`` (n, P-1, C):
        the chords' distances to the balls holding each obstacle over the sub-intervals' times,
        less ``sag`` and ``motion`` (n, P-1) for the lower bound, plus ``sag`` for the upper, mm.
        Both bound the gap to the balls (what a motion among moving obstacles certifies).
        Returns how much the largest ball exceeds the ball of the sub-interval's middle instant,
        (n,) mm: what halving it may still gain."""
        assert self.balls is not None and self.step_t0 is not None and self.step_dt is not None
        ta = self.step_t0[idx] + t0 * self.step_dt[idx]
        tb = ta + h * self.step_dt[idx]
        centres, radii = self.balls.balls(ta, tb)  # (n, Km, 3), (n, Km)
        # At the middle instant the balls are the obstacles as far as they are known: the gap to
        # them there is one the motion reaches, an upper bound of its minimum.
        mid_centres, instant = self.balls.balls(0.5 * (ta + tb), 0.5 * (ta + tb))
        km = radii.shape[-1]
        lower[..., -km:] = _chord_ball_gaps(pts, centres, radii) - (sag + motion)[..., None]
        upper[..., -km:] = _chord_ball_gaps(pts, mid_centres, instant) + sag[..., None]
        return (radii - instant).max(axis=1)


def _offsets(robot: Robot, n: int, arc_lengths: ArrayLike, offsets: ArrayLike) -> np.ndarray:
    """``offsets`` (m, 3) at ``arc_lengths`` (m,) interpolated at the certificate's backbone samples
    (``n`` per segment), (P, 3) mm."""
    s, d = np.asarray(arc_lengths, dtype=float), np.asarray(offsets, dtype=float).reshape(-1, 3)
    samples = robot.backbone_arc_lengths(n)
    return np.column_stack([np.interp(samples, s, d[:, i]) for i in range(3)])


def _chord_ball_gaps(pts: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance of each chord of backbones ``pts`` (n, P, 3) to each of its item's balls (centres
    (n, K, 3), radii (n, K)), negative inside, shape (n, P-1, K), mm."""
    a = pts[:, :-1, None, :]
    ab = (pts[:, 1:] - pts[:, :-1])[:, :, None, :]
    rel = centres[:, None, :, :] - a  # (n, P-1, K, 3)
    ab2 = np.einsum("npki,npki->npk", ab, ab)
    t = np.clip(np.einsum("npki,npki->npk", rel, ab) / np.maximum(ab2, 1e-300), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab, axis=-1) - radii[:, None, :]


def _refine(motion: _Motion, tolerance_mm: float, max_evaluations: int, group: np.ndarray | None = None,
            target: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Halve the steps' sub-intervals until each one's lower bound is settled (module docstring).

    ``group`` (I,) numbers the motion each step belongs to (default: one motion); each motion's
    items settle against its own least upper bound, and any item whose lower bound reaches
    ``target`` (mm), or whose motion reaches a gap below ``target - tolerance_mm``, settles at
    once (a decision against a requirement needs no more).
    Returns the settled lower bounds (R,) mm with their (step, t, obstacle)
    (R, 3), the least upper bound of each group (G,) mm and the body evaluations.
    """
    # Work items: step index, sub-interval start and width.
    idx: np.ndarray = np.arange(len(motion.dw))
    t0: np.ndarray = np.zeros(len(motion.dw))
    h: np.ndarray = np.ones(len(motion.dw))
    group = np.zeros(len(idx), dtype=np.int64) if group is None else group
    best_ub, evaluations = np.full(int(group.max(initial=0)) + 1, math.inf), 0
    done_lb: list[np.ndarray] = []
    done_where: list[np.ndarray] = []  # (idx, t, obstacle) of each finished item
    # Items are evaluated a batch at a time so that the (items, chords, obstacles) arrays stay near
    # _BATCH_ENTRIES numbers whatever the plan, the scene and the tolerance.
    batch = max(16, _BATCH_ENTRIES // ((len(motion.s) - 1) * len(motion.column_obstacle)))
    while len(idx):
        (idx, t0, h), rest = ((a[:batch] for a in (idx, t0, h)), [a[batch:] for a in (idx, t0, h)])
        g = group[idx]
        lb, ub, obstacle, largest_motion = motion.bounds(idx, t0, h, float(best_ub[g].min()))
        evaluations += len(idx)
        np.minimum.at(best_ub, g, ub)
        decided = (best_ub[g] < target - tolerance_mm) if math.isfinite(target) else False
        settled = ((lb >= best_ub[g] - tolerance_mm) | (lb >= target) | decided
                   | (largest_motion <= 0.25 * tolerance_mm)
                   | (h <= _MIN_WIDTH) | (evaluations >= max_evaluations))
        if settled.any():
            done_lb.append(lb[settled])
            done_where.append(np.column_stack([idx[settled], (t0 + 0.5 * h)[settled], obstacle[settled]]))
        keep = ~settled
        idx, t0, h = idx[keep], t0[keep], 0.5 * h[keep]
        children = (np.repeat(idx, 2), np.stack([t0, t0 + h], axis=1).ravel(), np.repeat(h, 2))
        idx, t0, h = (np.concatenate([r, c]) for r, c in zip(rest, children, strict=True))
    return np.concatenate(done_lb), np.concatenate(done_where), best_ub, evaluations


def _other_shapes_bounds(geometry, pts: np.ndarray, sag: np.ndarray, motion: np.ndarray,
                         threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower and upper bounds (n_items, P-1) of the non-spheres' axis distance to each chord, and
    the obstacle (index into the scene's obstacles) they belong to.

    The grid's proven lower bound (minus sag and motion) stands for a chord where it is at least 0
    unless that chord holds its item's minimum while the minimum may matter (below ``threshold``,
    the best upper bound known or the batch's grid upper bound) and the sub-interval is short enough
    for its motion term to be within the grid's error (before that, halving the interval tightens
    the bound more than exactness would). Such chords are measured exactly by coal, per shape,
    lazily: one chord an item a round, until every item's minimum is exact or needs nothing, so
    the certified minimum is coal's, within sag and motion. Chords only the grid bounds have no
    upper bound (+inf).
    """
    g_lower, nearest, estimate = geometry.grid_chord_bounds(pts)
    lower = g_lower - sag - motion
    err = geometry.grid.error_bound_mm
    # The grid's value plus its error bounds the distance at a chord's end from above, hence the
    # chord's: no bound below the smallest of them can be the minimum.
    threshold = min(threshold, float((estimate + err + sag).min()))
    fine = motion <= err
    upper = np.full_like(lower, np.inf)
    done = np.zeros(lower.shape, dtype=bool)
    rows = np.arange(len(lower))

    def measure(item: np.ndarray, chord: np.ndarray, below: np.ndarray) -> None:
        sd, exact = geometry.exact_axis_distances(pts[item, chord], pts[item, chord + 1], below)
        j = np.argmin(sd, axis=1)
        d = sd[np.arange(len(j)), j]
        lower[item, chord] = d - sag[item, chord] - motion[item, chord]
        upper[item, chord] = np.where(exact, sd, np.inf).min(axis=1) + sag[item, chord]
        nearest[item, chord] = geometry.other_index[j]
        done[item, chord] = True

    if (g_lower < 0).any():  # a negative grid bound proves nothing: measure every such chord
        item, chord = np.nonzero(g_lower < 0)
        measure(item, chord, np.full(len(item), np.inf))
    while True:
        c = np.argmin(lower, axis=1)
        need = ~done[rows, c] & (lower[rows, c] < threshold) & fine[rows, c]
        if not need.any():
            return lower, upper, nearest
        # An item with an exact chord already: measure at once every chord that may be below it.
        known = np.where(done, lower, np.inf).min(axis=1)
        below = np.minimum(known, threshold)
        pick = need[:, None] & ~done & fine & (lower < below[:, None])
        first = need & ~np.isfinite(known)  # none exact yet: its smallest bound first
        pick[first] = False
        pick[rows[first], c[first]] = True
        item, chord = np.nonzero(pick)
        measure(item, chord, below[item] + sag[item, chord] + motion[item, chord])
