"""Random scenes of sphere obstacles, feasible by construction and sized from the robot.

Each scene is built around a *certificate motion*: a start configuration
q_s and a goal configuration q_g drawn within the robot's limits (moderate
bends theta in [min(0.15, bend_max / 4), 0.8 bend_max], any azimuth, z_T
anywhere in range; tips between 0.25 and 0.9 robot lengths apart; for
sparse and dense, half of the goals S-shaped, segment 2 bent back against
segment 1), joined by the straight motion in bending-vector space (what
executing ``[q_s, q_g]`` with linearly interpolated actuation does,
:mod:`tdcr_planner.planning.certify`; bent: straight legs through vias). A sphere is accepted only if

(a) the certified continuous clearance of that motion to the scene so far
    plus the sphere is at least ``clearance + feasibility_margin_mm``;
(b) the goal tip and the start configuration's body keep that gap too (the
    robot starts there; (a) implies it, checked first because it is cheap);
(c) its centre is inside no other sphere, nor another's inside it.

So the stored motion proves the scene feasible with ``feasibility_margin_mm``
to spare. Where the spheres go depends on the family:

* ``sparse`` (4 spheres) and ``dense`` (8; the two differ only in that
  number): three quarters (at least half where the room runs out)
  *obstruct naive motions*: the straight bending-vector motion from q_s to
  the least-bending IK of the goal tip (the first sphere always obstructs
  this one) and the straight tip line from start to goal. Such a sphere is
  centred on a point p of the naive motion's body (or of the tip line) that
  lies far from the certificate motion's swept body, or pushed from p away
  from it just far enough for (a): the naive motion then comes within less
  than the clearance of it (through it, where there is room). The rest are clutter
  placed at random within 0.4 robot lengths of the start and goal bodies.
* ``narrow`` (6): spheres in pairs on both sides of the certificate motion's
  swept body (along the normal of the surface the body sweeps), each with a
  certified gap at most about 1 mm above ``clearance +
  feasibility_margin_mm``: a narrow passage the motion threads.

* ``bent`` (4): the certificate motion goes through one or two via
  configurations (two or three straight bending-vector legs; each via tip at
  least 0.3 robot lengths from the tip of the direct motion's halfway
  configuration), and the spheres are placed as for sparse, obstructing the
  *direct* straight motion from q_s to q_g instead of the least-bending IK's:
  a scene is kept only when the direct motion's certified clearance is below
  the clearance, so a planner must find a motion that is not straight. (With
  ``shapes``, the inscribed shapes may leave the direct motion free again.)

* ``moving`` (4 still spheres placed as for sparse, ``obstacles=8`` for the dense variant, plus 1-3
  *moving* spheres, radii as above): each moving sphere has a linear motion (``start_s``,
  ``stop_s``) at a speed drawn from :data:`MOVING_SPEED_MM_S` (5-30 mm/s) along a random direction.
  Its straight path goes through a point p of the certificate motion's swept body (on the backbone,
  past 0.3 robot lengths, at a drawn sample of the motion), so its path crosses the swept body. It
  passes p at a time tau drawn from [0, 1.5 D] (D: the duration of the certificate motion at its
  nominal timing), coming from a point of its path clear of the whole swept body (the first one back
  from p, or up to 0.2 robot lengths further), where it waits until ``start_s`` (or from where it is
  at t = 0, moving from t = 0, when it must to reach p by tau; a sphere too slow to come from a clear
  point in time is not used, so slow spheres are rarer than the uniform draw). After p it goes on
  until it is outside the workspace (more than a robot length plus its radius, the body radius and
  the clearance from the segment of the stem's top positions: every point of the bending
  segments lies within a robot length of it) and stops there.

  *Feasible by construction* means for it: the certificate motion executed at its *nominal timing*
  (:func:`certificate_timing`: its legs sampled densely and timed as a run times a plan of them,
  default speeds, from t = 0; then held at the goal for ever) keeps ``clearance +
  feasibility_margin_mm`` from every sphere at every instant, the moving ones where their motion has
  them: (a) to (c) for the still spheres, and for each moving one a certificate of the timed
  motion (:func:`timed_clearance`: each interval between samples, and the hold, bounded with
  :meth:`~tdcr_planner.world.motion.Motion.box`, the sphere's radius grown by the box's
  half-diagonal, halved where that is not enough). The scene where it is at t = 0 (what ``plan``
  plans for) also keeps the certificate motion clear (every moving sphere waits outside the swept
  body). Nothing is claimed for any other timing: because each path crosses the swept body, a
  robot that goes through p at the time the sphere does (late, as after waiting, or early) is hit,
  and must detour or replan. In practice most spheres cross behind the robot (the swept body of a
  continuum robot is compact: a sphere crossing ahead of it is rarely clear of the body meanwhile),
  so a robot late by a fraction of D meets them.

Acceptance certificates use a tolerance of 0.25 mm (their bound lies lower
than the default's); the finished scene is certified once more with
certify's default tolerance, as anyone checking the file will.

Lengths scale with the robot: sphere radii are 0.04-0.12 of
``robot.total_length``, distances fractions of it; the clearance and margin
are in mm as given, so a robot too small or too stiff for them (one that
bends at most 0.3 rad, with the 7 mm default) raises GenerationError. Everything is drawn from
one Generator, so the same seed gives the same scenes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import GenerationError, InputError
from ..io.files import atomic_write_text
from ..model import kinematics as kin
from ..planning.certify import DEFAULT_TOLERANCE_MM, certify, certify_moving
from ..planning.timing import configuration_times
from ..world.motion import LinearMotion, Motion, PeriodicMotion, WaypointMotion
from ..world.obstacles import Box, Capsule, Cylinder, Obstacle, Sphere
from ..world.scene import Scene, capsule_clearance, capsule_gaps
from ..world.tracking import ScheduledBalls

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..model.robot import Robot

__all__ = ["FAMILIES", "generate_scene", "generate_scenes", "write_scene_toml", "certificate_timing",
           "timed_clearance", "MOVING_SPEED_MM_S"]

#: Scene families and their default number of spheres (moving: of still ones; 1-3 moving ones come on top).
FAMILIES: Mapping[str, int] = MappingProxyType({"sparse": 4, "dense": 8, "narrow": 6, "bent": 4, "moving": 4})

#: Sphere radii, as fractions of the robot's total length.
_RADIUS_FRACTION = (0.04, 0.12)
#: Distance between start and goal tips, as fractions of the robot's total length: closer pairs
#: leave no room for an obstacle between them, farther ones are rare and all-workspace moves.
_TIP_SEPARATION = (0.25, 0.9)
#: Bends theta of the drawn configurations: [min(0.15, bend_max / 4), 0.8 bend_max], rad. Moderate:
#: a robot at its bend limit has nothing left to avoid an obstacle with.
_THETA_MIN, _THETA_MAX_FRACTION = 0.15, 0.8
#: Clutter spheres lie within this many robot lengths of a start or goal body point.
_CLUTTER_REACH = 0.4
#: Time samples and backbone points per segment of the sampled sweeps that screen candidate spheres
#: before the certificate decides (screening only: a sampled gap is never trusted).
_SWEEP_TIMES, _SWEEP_POINTS = 65, 12
#: Margin of the screening, mm: the sampled gap overestimates the continuous one a little.
_SCREEN_MM = 0.5
#: Naive motions are obstructed by a gap at least this far below the clearance, mm.
_OBSTRUCT_MM = 0.5
#: Gap above the required one of a narrow-passage sphere, mm (drawn; pushing out may add to it).
_NARROW_SLACK = (0.2, 0.8)
#: Tolerance of the certificates that accept spheres, mm: 3x faster than certify's default, and its
#: bound lies lower (further below the true minimum), so what it accepts the default accepts too,
#: as a rule; the finished scene is certified once more with the default.
_TOLERANCE_MM = 0.25
#: bent: each via tip lies at least this many robot lengths from the tip of the direct motion halfway,
#: so that the direct motion's body leaves the via legs' swept body, with room for a sphere between.
_DETOUR = 0.3
#: Bounded work: start/goal draws per scene, candidate rounds per sphere, candidates per round.
_PAIR_ATTEMPTS, _SPHERE_ROUNDS, _BATCH = 40, 6, 48
#: moving: how many moving spheres (drawn, both ends included) and their speeds, mm/s.
_MOVING_COUNT = (1, 3)
MOVING_SPEED_MM_S = (5.0, 30.0)
#: moving: samples per straight leg of the certificate motion's nominal timing (certificate_timing).
_TIMED_SAMPLES = 33
#: moving: paths cross the swept body at arc lengths past this fraction of the robot's length, and
#: start up to this many robot lengths further back than the first point clear of it.
_CROSS_FROM, _RUN_UP = 0.3, 0.2
#: moving: candidate rounds for all the moving spheres of one certificate motion.
_MOVING_ROUNDS = 12


def generate_scene(
    robot: Robot, family: str, *, rng: int | np.random.Generator | None = None, obstacles: int | None = None,
    clearance: float = 2.0,
    feasibility_margin_mm: float = 5.0, name: str | None = None, index: int = 0,
) -> Scene:
    """One random scene of ``family``, feasible by its stored ``certificate_motion``.

    Parameters
    ----------
    robot : Robot
    family : {"sparse", "dense", "narrow", "bent", "moving"}
        How the spheres are placed (module docstring); :data:`FAMILIES`.
    rng : None, int or numpy.random.Generator
        Source of randomness; an int seeds a fresh Generator.
    obstacles : int, optional
        Number of spheres (>= 0); default the family's (:data:`FAMILIES`). moving: the still
        spheres (the 1-3 moving ones come after them in the scene's obstacles).
    clearance : float
        The scene's required clearance epsilon, mm (>= 0).
    feasibility_margin_mm : float
        How far the certificate motion's certified clearance stays above
        ``clearance``, mm (>= 0).
    name : str, optional
        Scene name; default ``f"{family}-{index:03d}"``.
    index : int
        Index of the scene in its set (for the name and the description).

    Returns
    -------
    Scene
        With ``start_configuration`` (the robot starts there), ``goal`` (a tip
        position, mm) and ``certificate_motion`` (2 x 5; bent: 3 x 5 or 4 x 5, through its vias).

    Raises
    ------
    ValueError
        For an unknown family or a bad count, clearance or margin.
    GenerationError
        When the family cannot be generated for this robot within the bounded
        number of attempts (fewer obstacles or a smaller clearance may work).
    """
    k = _check_options(family, obstacles, clearance, feasibility_margin_mm)
    seed = rng if isinstance(rng, int | np.integer) and not isinstance(rng, bool) else None
    gen = np.random.default_rng(rng)
    pairs = _motions(robot, gen, family, k)
    return _generate(robot, family, gen, k, float(clearance), float(feasibility_margin_mm),
                     name or f"{family}-{index:03d}", seed, index, pairs)


def generate_scenes(robot: Robot, family: str, count: int, *, rng: int | np.random.Generator | None = None,
                    progress: Callable[[float, str], None] | None = None, **options: Any) -> list[Scene]:
    """``count`` scenes of ``family``, named ``f"{family}-{i:03d}"``, drawn from one Generator.

    ``rng`` (None, int or Generator) is turned into one Generator that every
    scene draws from in turn, so scene i differs from scene j and the same
    seed gives the same list. ``progress(fraction, text)`` is called after
    each scene. ``options`` are those of :func:`generate_scene`
    (``obstacles``, ``clearance``, ``feasibility_margin_mm``) and ``shapes`` (bool: each sphere
    replaced by a box, cylinder or capsule inscribed in it, :func:`_with_shapes`).
    """
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise InputError(f"count must be an integer >= 1, got {count!r}")
    unknown = sorted(set(options) - {"obstacles", "clearance", "feasibility_margin_mm", "shapes"})
    if unknown:
        raise TypeError(f"generate_scenes() got an unexpected keyword argument {unknown[0]!r}")
    obstacles = options.get("obstacles")
    clearance = float(options.get("clearance", 2.0))
    margin = float(options.get("feasibility_margin_mm", 5.0))
    k = _check_options(family, obstacles, clearance, margin)
    seed = rng if isinstance(rng, int | np.integer) and not isinstance(rng, bool) else None
    gen = np.random.default_rng(rng)
    # One stream of start/goal draws for the whole set: the goal IK is solved 4 pairs at a time, and a
    # scene needs one pair, usually; the next scenes take the rest.
    pairs = _motions(robot, gen, family, k)
    scenes = []
    for i in range(int(count)):
        name = f"{family}-{i:03d}"
        scenes.append(_generate(robot, family, gen, k, clearance, margin, name, seed, i, pairs))
        if progress is not None:
            progress((i + 1) / count, f"scene {i + 1}/{count}")
    return [_with_shapes(s, gen) for s in scenes] if options.get("shapes") else scenes


def _with_shapes(scene: Scene, gen: np.random.Generator) -> Scene:
    """The scene with each sphere replaced by a box, cylinder or capsule inscribed in it.

    Kind and orientation are random; each shape lies inside its sphere, so every gap only grows
    and the scene's ``certificate_motion`` stays certified.
    """
    from scipy.spatial.transform import Rotation

    shapes: list[Obstacle] = []
    for c, r, ob in zip(scene.centers, scene.radii, scene.obstacles, strict=True):
        rot = Rotation.random(random_state=gen).as_matrix()
        kind = int(gen.integers(3))
        motion = ob.motion  # a moving sphere's shape moves with it, so it stays inside it
        if kind == 0:  # half extents on the sphere: |e| = r
            e = gen.uniform(0.5, 1.0, 3)
            shapes.append(Box(c, rot, size=2.0 * r * e / np.linalg.norm(e), motion=motion))
        elif kind == 1:  # radius^2 + (length / 2)^2 = r^2
            shapes.append(Cylinder(c, rot, radius=0.8 * r, length=1.2 * r, motion=motion))
        else:  # radius + length / 2 = r
            shapes.append(Capsule(c, rot, radius=0.6 * r, length=0.8 * r, motion=motion))
    description = scene.description.replace("spheres;", "spheres, each replaced by a box, cylinder or "
                                            "capsule inscribed in it;")
    return Scene(obstacles=shapes, clearance=scene.clearance, start_configuration=scene.start_configuration,
                 goal=scene.goal, certificate_motion=scene.certificate_motion, name=scene.name,
                 description=description)


def write_scene_toml(scene: Scene, path: str | Path) -> Path:
    """Write ``scene`` as a ``tdcr-scene`` TOML file (atomically); :meth:`Scene.from_toml` reads it back."""
    return atomic_write_text(path, scene.to_toml())


# ---------------------------------------------------------------------- checks
def _check_options(family, obstacles, clearance, margin) -> int:
    """The number of spheres to place; ValueError naming a bad option."""
    if family not in FAMILIES:
        raise InputError(f"unknown scene family {family!r} (valid: {', '.join(FAMILIES)})")
    if obstacles is None:
        obstacles = FAMILIES[family]
    if isinstance(obstacles, bool) or not isinstance(obstacles, int | np.integer) or obstacles < 0:
        raise InputError(f"obstacles must be an integer >= 0, got {obstacles!r}")
    if family == "bent" and obstacles < 1:
        raise InputError(f"obstacles must be >= 1 for the bent family (a sphere blocks the direct motion), "
                         f"got {obstacles!r}")
    for key, value in (("clearance", clearance), ("feasibility_margin_mm", margin)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise InputError(f"{key} must be a finite number >= 0 mm, got {value!r}")
    return int(obstacles)


# ---------------------------------------------------------------------- sweeps
class _Sweep:
    """Sampled body of a motion of straight bending-vector legs through ``motion`` (n, 5) (screening only).

    Time t in [0, 1] runs through the n - 1 legs in turn, each taking an equal share of it.
    """

    def __init__(self, robot, motion):
        legs = len(motion) - 1
        self.s = robot.backbone_arc_lengths(_SWEEP_POINTS)
        self.t = np.linspace(0.0, 1.0, legs * (_SWEEP_TIMES - 1) + 1)
        self.w = kin.configuration_to_uv(np.asarray(motion, dtype=float))  # (n, 5)
        self.geom = robot.geometry
        self.points = self.at(self.t)  # (T, P, 3)

    def at(self, t, s=None) -> np.ndarray:
        """Body points at times t (..., ) and arc lengths s (m,) (default the sweep's), (..., m, 3)."""
        legs = len(self.w) - 1
        u = np.asarray(t, dtype=float) * legs
        i = np.clip(np.floor(u), 0, legs - 1).astype(int)
        frac = (u - i)[..., None]
        w0, w1 = self.w[i], self.w[i + 1]
        return kin.body_points(self.geom, w0 + frac * (w1 - w0), self.s if s is None else s)

    def gaps(self, centers, radii, body_r: float) -> np.ndarray:
        """Smallest sampled gap of each sphere to the swept body over the motion, (K,), mm."""
        if len(radii) == 0:
            return np.zeros(0)
        return capsule_gaps(self.points, centers, radii, body_r).min(axis=0)

    def nearest(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each point (K, 3) to the swept backbone and the unit direction away from it."""
        c = capsule_clearance(self.points, self.s, points, np.zeros(len(points)), 0.0)
        j = np.argmin(c.per_obstacle, axis=0)  # the time each point is nearest to, (K,)
        k = np.arange(len(points))
        dist = c.per_obstacle[j, k]
        away = points - c.closest_point[j, k]
        return dist, away / np.maximum(dist, 1e-12)[:, None]


class _Builder:
    """The spheres of one scene, accepted one at a time by conditions (a) to (c)."""

    def __init__(self, robot, motion, clearance: float, margin: float):
        self.robot, self.clearance, self.required = robot, clearance, clearance + margin
        self.motion = np.asarray(motion, dtype=float)  # (n, 5): start, vias, goal
        self.body_r = 0.5 * robot.outer_diameter
        self.sweep = _Sweep(robot, self.motion)
        self.start_body = self.sweep.points[0]
        self.goal_tip = robot.tip_position(self.motion[-1])
        self.centers = np.zeros((0, 3))
        self.radii = np.zeros(0)
        self.certified = math.inf

    def scene(self, centers=None, radii=None) -> Scene:
        c = self.centers if centers is None else centers
        r = self.radii if radii is None else radii
        return Scene(centers=c, radii=r, clearance=self.clearance)

    def screen(self, centers, radii, margin_mm: float = _SCREEN_MM) -> np.ndarray:
        """Which candidate spheres (B, 3), (B,) pass the cheap checks: sampled (a), (b), (c).

        The sampled gaps must exceed the requirement by ``margin_mm``: a little
        above it to pick candidates the certificate will likely accept, a
        little below it (negative) to leave the decision to the certificate.
        """
        ok = self.sweep.gaps(centers, radii, self.body_r) >= self.required + margin_mm
        ok &= capsule_gaps(self.start_body, centers, radii, self.body_r) >= self.required + margin_mm
        ok &= np.linalg.norm(centers - self.goal_tip, axis=1) - radii - self.body_r >= self.required
        if len(self.radii):
            d = np.linalg.norm(centers[:, None] - self.centers[None], axis=-1)
            ok &= np.all(d >= np.maximum(radii[:, None], self.radii[None]), axis=1)
        return ok

    def certified_gap(self, centers, radii, alone: bool = False,
                      tolerance_mm: float = _TOLERANCE_MM) -> float:
        """Certified clearance of the motion to these spheres and (unless ``alone``) those placed, mm."""
        if not alone:
            centers, radii = np.vstack([self.centers, centers]), np.concatenate([self.radii, radii])
        scene = self.scene(centers, radii)
        return certify(self.robot, scene, self.motion, tolerance_mm=tolerance_mm).min_clearance_mm

    def try_add(self, centers, radii) -> bool:
        """Add the spheres (n, 3), (n,) if they keep (a) to (c), with (a) certified."""
        centers, radii = np.atleast_2d(centers), np.atleast_1d(radii)
        # The sampled body can pass a little closer than the continuous one (chords cut the arcs).
        if not np.all(self.screen(centers, radii, margin_mm=-_SCREEN_MM)):
            return False
        if len(radii) > 1:  # (c) between the new spheres themselves
            d = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            if np.any(d < np.maximum(radii[:, None], radii[None])):
                return False
        gap = self.certified_gap(centers, radii)
        if gap < self.required:
            return False
        self.centers = np.vstack([self.centers, centers])
        self.radii = np.concatenate([self.radii, radii])
        self.certified = gap
        return True

    def add_from(self, make, gen) -> bool:
        """Add one sphere from candidate batches ``make(n) -> centers, radii``, in bounded rounds."""
        for _ in range(_SPHERE_ROUNDS):
            centers, radii = make(_BATCH)
            for i in np.flatnonzero(self.screen(centers, radii)):
                if self.try_add(centers[i], radii[i]):
                    return True
        return False


# ------------------------------------------------------------------- the draws
def _draw_configurations(robot, gen, n: int) -> np.ndarray:
    """n configurations with moderate bends, any azimuth, z_T anywhere in range, (n, 5)."""
    hi = _THETA_MAX_FRACTION * robot.bend_max
    lo = min(_THETA_MIN, 0.25 * robot.bend_max)
    return np.column_stack([gen.uniform(lo, hi, n), gen.uniform(-np.pi, np.pi, n),
                            gen.uniform(lo, hi, n), gen.uniform(-np.pi, np.pi, n),
                            gen.uniform(robot.z_min, robot.z_max, n)])


def _motions(robot, gen, family: str, k: int):
    """The family's stream of (certificate motion (n, 5), naive goal configuration or None) draws."""
    if family == "bent":
        return _bent_motions(robot, gen)
    return _pairs(robot, gen, naive=family != "narrow" and k > 0)


def _pairs(robot, gen, naive: bool):
    """Endless ([q_start, q_goal], q_naive) draws; q_naive the least-bending IK of the goal tip (or None).

    Pairs are drawn 16 at a time and their goals solved 4 at a time: one IK
    call costs about as much for 4 targets as for 1.
    """
    L = robot.total_length
    while True:
        qs, qg = _draw_configurations(robot, gen, 16), _draw_configurations(robot, gen, 16)
        if naive:
            # Half the goals S-shaped (segment 2 bent back against segment 1): the least-bending IK
            # of such a tip is far from it, which leaves room for spheres between the two motions.
            s_shaped = gen.random(16) < 0.5
            phi2 = qg[s_shaped, 1] + np.pi + gen.normal(0.0, 0.3, s_shaped.sum())
            qg[s_shaped, 3] = (phi2 + np.pi) % (2.0 * np.pi) - np.pi
        gap = np.linalg.norm(robot.tip_position(qs) - robot.tip_position(qg), axis=1)
        keep = np.flatnonzero((gap >= _TIP_SEPARATION[0] * L) & (gap <= _TIP_SEPARATION[1] * L))[:4]
        if not len(keep):
            yield None  # counts as an attempt: a robot whose tips never separate fails in bounded time
            continue
        if not naive:
            for i in keep:
                yield np.stack([qs[i], qg[i]]), None
            continue
        res = robot.inverse(robot.tip_position(qg[keep]))
        for j, i in enumerate(keep):
            yield (np.stack([qs[i], qg[i]]), res.q[j]) if res.success[j] else None


def _bent_motions(robot, gen):
    """Endless ([q_start, vias..., q_goal], q_goal) draws of the bent family, one or two vias.

    Start and goal are drawn as for the other families; each via tip lies at
    least ``_DETOUR`` robot lengths from the tip of the direct motion's halfway
    configuration (the bending-vector mean of start and goal), so the via legs
    go round the region the direct motion sweeps. The goal is the naive
    motion's goal: the spheres obstruct the direct motion.
    """
    L = robot.total_length
    while True:
        qs, qg = _draw_configurations(robot, gen, 16), _draw_configurations(robot, gen, 16)
        vias = _draw_configurations(robot, gen, 32).reshape(16, 2, 5)
        n_vias = gen.integers(1, 3, 16)
        gap = np.linalg.norm(robot.tip_position(qs) - robot.tip_position(qg), axis=1)
        halfway = kin.uv_to_configuration(0.5 * (kin.configuration_to_uv(qs) + kin.configuration_to_uv(qg)))
        detour = np.linalg.norm(robot.tip_position(vias) - robot.tip_position(halfway)[:, None], axis=-1)
        detour[n_vias == 1, 1] = np.inf  # the second via is not used
        ok = (gap >= _TIP_SEPARATION[0] * L) & (gap <= _TIP_SEPARATION[1] * L)
        keep = np.flatnonzero(ok & np.all(detour >= _DETOUR * L, axis=1))[:4]
        if not len(keep):
            yield None  # counts as an attempt, as in _pairs
        for i in keep:
            yield np.vstack([qs[i], vias[i, :n_vias[i]], qg[i]]), qg[i]


def _radii(robot, gen, n: int) -> np.ndarray:
    return gen.uniform(*_RADIUS_FRACTION, n) * robot.total_length


def _obstructing(builder: _Builder, robot, gen, points: np.ndarray, dist: np.ndarray, away: np.ndarray):
    """A candidate maker of spheres obstructing a naive motion through ``points`` (N, 3), or None.

    A sphere of radius R centred ``R + d/2 + delta`` beyond a naive point p,
    away from the certificate's swept body, leaves the naive body a gap of at
    most delta there and the certificate about ``D + delta`` (D: distance of p
    to the swept backbone). delta is the least that keeps the latter above the
    requirement, but not below ``-(R + d/2)`` (centre at p: the naive motion
    goes through it). ``dist`` (N,) and ``away`` (N, 3) are
    ``builder.sweep.nearest(points)``.
    """
    delta0 = builder.required + _SCREEN_MM - dist
    usable = delta0 < builder.clearance - _OBSTRUCT_MM
    if len(builder.radii):  # points inside a sphere already placed are obstructed there already
        usable &= _outside(points, builder.centers, builder.radii)
    idx = np.flatnonzero(usable)
    if not len(idx):
        return None
    weight = builder.clearance - _OBSTRUCT_MM - delta0[idx]  # deeper obstruction, more likely

    def make(n):
        pick = gen.choice(idx, size=n, p=weight / weight.sum())
        radii = _radii(robot, gen, n)
        delta = np.maximum(delta0[pick], -(radii + builder.body_r))
        return points[pick] + away[pick] * (radii + builder.body_r + delta)[:, None], radii

    return make


def _unit(v) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.zeros_like(v)


def _outside(points, centers, radii) -> np.ndarray:
    """Whether each point (N, 3) lies outside every sphere, (N,)."""
    d = np.linalg.norm(points[:, None] - centers[None], axis=-1)
    return np.all(d > radii, axis=1)


def _place_obstructing(robot, gen, builder: _Builder, q_start, q_naive, k: int) -> bool:
    """sparse / dense: about 3/4 of the spheres obstruct naive motions, the rest are clutter."""
    if k == 0:
        return True
    L = robot.total_length
    naive = _Sweep(robot, np.stack([q_start, q_naive]))
    # The naive body after its first moments (the start body is the certificate's too), every third
    # time sample (2 % of the motion apart), without the very tip end near the goal (which the goal
    # tip's margin keeps free).
    times = (naive.t >= 0.15) & (np.arange(len(naive.t)) % 3 == 0)
    body = naive.points[times][:, (naive.s >= 0.15 * L) & (naive.s <= 0.95 * L)].reshape(-1, 3)
    u = np.linspace(0.15, 0.85, 15)[:, None]
    line = robot.tip_position(q_start) + u * (builder.goal_tip - robot.tip_position(q_start))
    points = np.vstack([body, line])
    dist, away = builder.sweep.nearest(points)  # once: the certificate's sweep does not change
    for i in range(k - k // 4):
        # The first sphere obstructs the bending-vector motion for sure; later ones either naive motion.
        n = len(body) if i == 0 else len(points)
        make = _obstructing(builder, robot, gen, points[:n], dist[:n], away[:n])
        if make is None or not builder.add_from(make, gen):
            # Where the naive motions leave the certificate's body only briefly they are used up soon;
            # past half of the spheres clutter may take the rest rather than losing the draw.
            if 2 * i < k:
                return False
            break
    anchors = np.vstack([builder.start_body, builder.sweep.points[-1]])

    def clutter(n):
        direction = gen.normal(size=(n, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        reach = gen.uniform(0.0, _CLUTTER_REACH * L, n)[:, None]
        return anchors[gen.integers(len(anchors), size=n)] + direction * reach, _radii(robot, gen, n)

    return all(builder.add_from(clutter, gen) for _ in range(k - len(builder.radii)))


def _place_narrow(robot, gen, builder: _Builder, k: int) -> bool:
    """narrow: pairs of spheres on both sides of the swept body, just above the required gap."""
    L = robot.total_length
    sweep = builder.sweep
    n_pairs = (k + 1) // 2
    for j in range(n_pairs):
        size = 1 if (j == n_pairs - 1 and k % 2) else 2
        lo = 0.15 + 0.7 * j / n_pairs  # spread the passages along the motion
        for _ in range(4 * _SPHERE_ROUNDS):
            t = gen.uniform(lo, lo + 0.7 / n_pairs)
            s = gen.uniform(0.35, 0.9) * L
            eps_t, eps_s = 1e-4, 1e-3 * L
            p = sweep.at(np.array([t, t + eps_t]), [s, s + eps_s])  # (time, arc length, 3)
            tangent = _unit(p[0, 1] - p[0, 0])
            normal = np.cross(tangent, _unit(p[1, 0] - p[0, 0]))  # tangent x velocity: the swept sheet's
            if np.linalg.norm(normal) < 1e-3:  # the body moves along itself here: any side will do
                normal = np.cross(tangent, np.eye(3)[np.argmin(np.abs(tangent))])
            normal = _unit(normal)
            radii = _radii(robot, gen, size)
            slack = gen.uniform(*_NARROW_SLACK, size)
            sides = np.array([1.0, -1.0])[:size] if size == 2 else gen.choice([1.0, -1.0], size=1)
            offset = radii + builder.body_r + builder.required + slack
            centers = p[0, 0] + (sides * offset)[:, None] * normal
            centers = _pushed_out(builder, centers, radii, sides[:, None] * normal, slack)
            if centers is not None and builder.try_add(centers, radii):
                break
        else:
            return False
    return True


def _pushed_out(builder: _Builder, centers, radii, normals, slack):
    """Move each sphere out along its normal until its certified gap alone reaches the requirement.

    The gap at the drawn point is ``required + slack``, but another part of
    the swept body may pass closer: each push adds the certified deficit
    (plus half the slack), at most four times. None when that does not do.
    """
    centers = centers.copy()
    for i in range(len(radii)):
        for _ in range(4):
            gap = builder.certified_gap(centers[i:i + 1], radii[i:i + 1], alone=True)
            if gap >= builder.required:
                break
            centers[i] += normals[i] * (builder.required - gap + 0.5 * slack[i])
        else:
            return None
    return centers


# ---------------------------------------------------------------- moving spheres
def certificate_timing(robot: Robot, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The nominal timing of a generated scene's ``certificate_motion``: configurations (M, 5), times (M,) s.

    Each straight bending-vector leg sampled at ``_TIMED_SAMPLES`` configurations (the same continuous
    motion: actuation is linear in the bending vectors), timed as a run times a plan of them
    (:func:`~tdcr_planner.planning.timing.configuration_times`, default speeds), from t = 0.
    """
    if scene.certificate_motion is None:
        raise InputError(f"scene {scene.name!r} has no certificate_motion to time")
    w = kin.configuration_to_uv(scene.certificate_motion)
    f = np.linspace(0.0, 1.0, _TIMED_SAMPLES)[:-1, None]
    dense = np.vstack([w0 + f * (w1 - w0) for w0, w1 in zip(w[:-1], w[1:], strict=True)] + [w[-1:]])
    q = kin.uv_to_configuration(dense)
    return q, configuration_times(robot, q)


def _hold_times(motion: Motion, end_s: float) -> np.ndarray:
    """Times from ``end_s`` to one after which ``motion`` covers no offset it has not covered since
    ``end_s``, with its knots between (where its velocity changes), increasing, s."""
    if isinstance(motion, LinearMotion) and math.isfinite(motion.stop_s):
        knots = np.array([motion.start_s, motion.stop_s])
    elif isinstance(motion, WaypointMotion):
        knots = np.asarray(motion.times)
    elif isinstance(motion, PeriodicMotion):
        knots = end_s + motion.period_s * np.linspace(0.25, 1.0, 4)
    else:
        raise InputError(f"timed_clearance cannot bound a {motion.kind!r} motion that never stops "
                         "while the robot holds its last configuration")
    return np.unique(np.concatenate([[end_s], knots[knots > end_s]]))


def timed_clearance(robot: Robot, scene: Scene, configurations: ArrayLike, times: ArrayLike, *,
                    target_mm: float | None = None, tolerance_mm: float = _TOLERANCE_MM) -> float:
    """Certified lower bound of the clearance, mm, of a timed motion among moving obstacles.

    The body goes through ``configurations`` (M, 5), reaching row i at ``times[i]`` (M,) s
    (actuation linear between rows, as :func:`~tdcr_planner.planning.certify.certify` executes
    them), then holds the last row for ever; each obstacle is where its motion has it at that time.
    The still obstacles are certified over the whole motion at once (:func:`certify`), the moving
    ones with :func:`~tdcr_planner.planning.certify.certify_moving` of the scene's own motion
    (:class:`~tdcr_planner.world.tracking.ScheduledBalls`: each sub-interval's offset box, exact for
    a sphere); the hold lasts until the motions have covered all they will (:func:`_hold_times`; a
    linear motion that never stops cannot be bounded). ``target_mm`` (default the scene's
    clearance): a bound that reaches it is not refined further.
    """
    q, t = np.asarray(configurations, dtype=float), np.asarray(times, dtype=float)
    if q.ndim != 2 or q.shape[1] != 5 or t.shape != (len(q),) or np.any(np.diff(t) < 0):
        raise InputError(f"need configurations (M, 5) and non-decreasing times (M,), got {q.shape} and "
                         f"{t.shape}")
    target = scene.clearance if target_mm is None else float(target_mm)
    still = [ob for ob in scene.obstacles if ob.motion is None]
    out = math.inf
    if still:
        out = certify(robot, Scene(obstacles=still), q, tolerance_mm=tolerance_mm).min_clearance_mm
    moving = [ob.motion for ob in scene.obstacles if ob.motion is not None]
    if moving:
        hold = np.unique(np.concatenate([_hold_times(m, float(t[-1])) for m in moving]))[1:]
        q, t = np.concatenate([q, np.repeat(q[-1:], len(hold), axis=0)]), np.concatenate([t, hold])
        bound = certify_moving(robot, ScheduledBalls(scene), [(q, t)], required_mm=target,
                               tolerance_mm=tolerance_mm)
        out = min(out, float(bound.min_clearance_mm[0]))
    return out


class _Crossings:
    """Candidate moving spheres for one certificate motion: straight paths through its swept body."""

    def __init__(self, robot, builder: _Builder):
        self.robot, self.builder = robot, builder
        q, self.times = certificate_timing(robot, Scene(certificate_motion=builder.motion))
        self.body = robot.backbone(q, _SWEEP_POINTS)  # (M, P, 3)
        self.q = q
        from scipy.spatial import cKDTree

        self.tree = cKDTree(self.body.reshape(-1, 3))
        L = robot.total_length
        self.reach = np.arange(0.0, 3.0 * L, 2.0)  # distances along a path, mm
        # Every point of the bending segments lies within L of the axis between the lowest and highest
        # stem tops: a sphere farther than L plus the gaps from it is out of the robot's reach.
        self.axis = np.array([[0.0, 0.0, robot.base_length + z] for z in (robot.z_min, robot.z_max)])
        self.s = robot.backbone_arc_lengths(_SWEEP_POINTS)

    def make(self, gen, n: int):
        """n candidates: (start centre (n, 3), velocity (n, 3) mm/s, start_s (n,), stop_s (n,), radius (n,)),
        those whose path could be laid out (a clear start and an exit from the workspace)."""
        b, L = self.builder, self.robot.total_length
        radii = _radii(self.robot, gen, n)
        i = gen.integers(1, len(self.times) - 1, n)
        j = gen.choice(np.flatnonzero(self.s >= _CROSS_FROM * L), n)
        p = self.body[i, j]  # the crossing points (n, 3)
        d = gen.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        speed = gen.uniform(*MOVING_SPEED_MM_S, n)
        back = p[:, None] - self.reach[None, :, None] * d[:, None]  # (n, R, 3)
        nearest = np.asarray(self.tree.query(back.reshape(-1, 3))[0])
        gap = nearest.reshape(n, -1) - radii[:, None] - b.body_r
        clear = gap >= b.required + _SCREEN_MM
        ahead = p[:, None] + self.reach[None, :, None] * d[:, None]
        out = _segment_distance(ahead.reshape(-1, 3), *self.axis).reshape(n, -1) - radii[:, None]
        exits = out >= L + b.body_r + b.clearance
        # It crosses at a time tau drawn over the nominal motion and as long again after it, coming from
        # the first point clear of the swept body back along its path or beyond (a random run-up), where
        # it waits until start_s; or from where it is at t = 0 if it has to move from the start to be
        # there in time; too slow to reach p by tau from a clear point: no candidate.
        first = self.reach[clear.argmax(axis=1)]
        tau = gen.uniform(0.0, 1.5 * self.times[-1], n)
        back_mm = np.minimum(first + gen.uniform(0.0, _RUN_UP * L, n), tau * speed)
        ok = clear.any(axis=1) & exits.any(axis=1) & (back_mm >= first)
        start_s = np.maximum(tau - back_mm / speed, 0.0)
        stop_s = start_s + (back_mm + self.reach[exits.argmax(axis=1)]) / speed
        k = np.flatnonzero(ok)
        return p[k] - back_mm[k, None] * d[k], (speed[:, None] * d)[k], start_s[k], stop_s[k], radii[k]

    def screen(self, start, velocity, start_s, stop_s, radii) -> np.ndarray:
        """Which candidates keep the sampled gap at the samples' times and over the hold at the goal."""
        b = self.builder
        if not len(radii):
            return np.zeros(0, dtype=bool)
        run = np.clip(self.times[None] - start_s[:, None], 0.0, (stop_s - start_s)[:, None])  # (n, M)
        centres = start[:, None] + run[..., None] * velocity[:, None]  # (n, M, 3)
        d = np.linalg.norm(self.body[None] - centres[:, :, None], axis=-1).min(axis=(1, 2))
        end = start + (stop_s - start_s)[:, None] * velocity
        hold = np.array([_segment_distance(self.body[-1], c0, c1).min()
                         for c0, c1 in zip(centres[:, -1], end, strict=True)])
        # Where it waits until start_s (what plan sees at t = 0): clear of the whole swept body.
        waiting = np.asarray(self.tree.query(start)[0])
        return np.minimum(np.minimum(d, hold), waiting) - radii - b.body_r >= b.required + _SCREEN_MM


def _segment_distance(points, a, b) -> np.ndarray:
    """Distance of each point (N, 3) to the segment from a (3,) to b (3,), (N,) mm."""
    ab = b - a
    u = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + u[:, None] * ab), axis=1)


def _place_moving(robot, gen, builder: _Builder, n: int) -> tuple[list[Sphere], float] | None:
    """moving: n spheres on straight paths through the certificate's swept body, clear at its timing,
    and their certified clearance to the motion at that timing (mm); None when they could not be placed."""
    crossings = _Crossings(robot, builder)
    out: list[Sphere] = []
    least = math.inf
    for _ in range(_MOVING_ROUNDS):
        start, velocity, start_s, stop_s, radii = crossings.make(gen, _BATCH)
        for k in np.flatnonzero(crossings.screen(start, velocity, start_s, stop_s, radii)):
            sphere = Sphere(start[k], radius=float(radii[k]),
                            motion=LinearMotion(velocity[k], float(start_s[k]), float(stop_s[k])))
            gap = timed_clearance(robot, Scene(obstacles=[sphere]), crossings.q, crossings.times,
                                  target_mm=builder.required)
            if gap >= builder.required:
                out.append(sphere)
                least = min(least, gap)
                if len(out) == n:
                    return out, least
                break
    return None


def _at_t0(robot, builder: _Builder, movers: list[Sphere]) -> float:
    """Certified clearance, mm, of the certificate motion to the whole scene where it is at t = 0."""
    still = [Sphere(c, radius=float(r)) for c, r in zip(builder.centers, builder.radii, strict=True)]
    scene = Scene(obstacles=[*still, *(m.at(0.0) for m in movers)])
    return certify(robot, scene, builder.motion).min_clearance_mm


def _moving_text(robot, builder: _Builder, movers: list[Sphere], gap: float) -> str:
    """What the description says of the moving spheres: how many, their speeds, the certified ``gap``
    (mm) at the certificate motion's nominal timing."""
    _, times = certificate_timing(robot, Scene(certificate_motion=builder.motion))
    speeds = ", ".join(f"{m.motion.max_speed():.1f}" for m in movers if m.motion is not None)
    return (f", and {len(movers)} moving sphere{'s' * (len(movers) > 1)} (linear, {speeds} mm/s) whose paths "
            f"cross its swept body; at its nominal timing (certificate_timing: {times[-1]:.2f} s, then held "
            f"at the goal) it keeps a certified {gap:.2f} mm from the moving spheres")


def _generate(robot, family: str, gen: np.random.Generator, k: int, clearance: float, margin: float,
              name: str, seed, index: int, pairs) -> Scene:
    """The scene; GenerationError after ``_PAIR_ATTEMPTS`` start/goal draws that could not take k spheres.

    ``pairs`` is a :func:`_motions` stream drawing from ``gen``.
    """
    for _ in range(_PAIR_ATTEMPTS):
        pair = next(pairs)
        if pair is None:
            continue
        motion, q_naive = pair
        builder = _Builder(robot, motion, clearance, margin)
        if family == "narrow":
            done = _place_narrow(robot, gen, builder, k)
        else:
            done = _place_obstructing(robot, gen, builder, motion[0], q_naive, k)
        if not done:
            continue
        if k:  # the whole scene, once more, as anyone checking the file will certify it
            builder.certified = builder.certified_gap(np.zeros((0, 3)), np.zeros(0),
                                                      tolerance_mm=DEFAULT_TOLERANCE_MM)
            if builder.certified < builder.required:
                continue
        how, movers = "", []
        if family == "moving":
            found = _place_moving(robot, gen, builder, int(gen.integers(*_MOVING_COUNT, endpoint=True)))
            if found is None or _at_t0(robot, builder, found[0]) < builder.required:
                continue
            movers = found[0]
            how = _moving_text(robot, builder, *found)
        if family == "bent":
            direct = certify(robot, builder.scene(), motion[[0, -1]]).min_clearance_mm
            if direct >= clearance:
                continue
            vias = "1 via configuration" if len(motion) == 3 else f"{len(motion) - 2} via configurations"
            how = (f" through {vias}; the direct motion from start to goal configuration is certified "
                   f"only {direct:.2f} mm among the spheres")
        seed_text = f"seed {seed}" if seed is not None else "no seed (a Generator or fresh entropy)"
        description = (f"Generated {family} scene, {seed_text}, index {index}: {k} spheres; feasible by "
                       f"its certificate_motion (certified clearance {builder.certified:.2f} mm >= "
                       f"{clearance:g} mm + margin {margin:g} mm){how}.")
        still = [Sphere(c, radius=float(r)) for c, r in zip(builder.centers, builder.radii, strict=True)]
        return Scene(obstacles=[*still, *movers], clearance=clearance, start_configuration=motion[0],
                     goal=builder.goal_tip, certificate_motion=builder.motion, name=name,
                     description=description)
    raise GenerationError(
        f"could not generate a {family!r} scene with {k} spheres for robot {robot.source} "
        f"(clearance {clearance:g} mm + feasibility margin {margin:g} mm) in {_PAIR_ATTEMPTS} start/goal "
        "draws; fewer obstacles or a smaller clearance or margin may work")
