"""Scenes: sphere obstacles, required clearance, start and goal; whole-body clearance queries.

File format (``format = "tdcr-scene"``, ``version = 1``), lengths in mm::

    clearance = 2.0                 # epsilon: free distance required between body surface and obstacle
    start = [x, y, z]               # optional tip start (or start_configuration = [5 values])
    goal = [x, y, z]                # optional tip goal
    certificate_motion = [[5 values], [5 values], ...]   # optional: a certified start-to-goal motion
    [[obstacle]]
    type = "sphere"
    center = [x, y, z]
    radius = r

The body is a chain of capsules of radius ``outer_diameter / 2`` around the
backbone polyline (from the start of segment 1 to the tip; the rigid stem
below segment 1 is taken as part of the base and not checked). Clearance of a
configuration to an obstacle is ``|c - closest backbone point| - d/2 - R``:
the free gap between body surface and obstacle surface; it is below the
scene's ``clearance`` when the configuration violates the margin and negative
when the body intersects the obstacle.

``certificate_motion`` (optional, at least 2 rows of theta1, phi1, theta2,
phi2, z_T in rad, rad, rad, rad, mm) is written by the scene generator
(:mod:`tdcr_planner.scene_gen`): a motion from the scene's start to its goal,
executed with actuation interpolated linearly between rows (linear in the
bending vectors, :mod:`tdcr_planner.planning.certify`), whose continuous
clearance was certified when the scene was made. It proves that the scene is
feasible; it is evidence for checking that, not a hint: planners must not read
it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ._toml import check_header, check_no_unknown, load_toml, take_number, take_vector, toml_value
from .errors import ConfigError

__all__ = ["Scene", "Clearance", "load_scene", "capsule_clearance", "capsule_gaps", "segment_distances",
           "BUILTIN_SCENES"]

BUILTIN_SCENES = ("case1", "case2", "case3")
_TOP_KEYS = {"format", "version", "name", "description", "clearance", "start",
             "start_configuration", "goal", "certificate_motion", "obstacle"}


@dataclass
class Clearance:
    """Whole-body clearance of a batch of backbones to every obstacle.

    Attributes
    ----------
    per_obstacle : ndarray, shape (..., K)
        Gap between body surface and each obstacle's surface, mm.
    closest_point : ndarray, shape (..., K, 3)
        Closest backbone (centreline) point to each obstacle centre, mm.
    closest_arc_length : ndarray, shape (..., K)
        Arc length of that point from the start of segment 1, mm (use it with
        ``robot.body_jacobian`` to move the point).
    """

    per_obstacle: np.ndarray
    closest_point: np.ndarray
    closest_arc_length: np.ndarray

    @property
    def minimum(self) -> np.ndarray:
        """Smallest gap over obstacles, shape (...); +inf with no obstacle."""
        if self.per_obstacle.shape[-1] == 0:
            return np.full(self.per_obstacle.shape[:-1], np.inf)
        return self.per_obstacle.min(axis=-1)

    @property
    def nearest_obstacle(self) -> np.ndarray:
        """Index of the nearest obstacle, shape (...)."""
        return np.argmin(self.per_obstacle, axis=-1)


def segment_distances(points, centers, n_obstacles: int):
    """Squared distance of every obstacle centre to every polyline segment, and its parameter t.

    Every term of ``|c - a - t ab|^2`` is a dot product with c, so one matrix
    product per term gives all obstacle-segment pairs at once (BLAS) instead
    of (..., K, n-1, 3) temporaries. Returns a, ab (..., n-1, 3) and t, dist2
    (..., n-1, K).
    """
    a, b = points[..., :-1, :], points[..., 1:, :]  # (..., n-1, 3)
    ab = b - a
    lead = a.shape[:-1]

    def dot_centers(v):  # v . c for every obstacle centre c, (..., n-1, K), as one 2-D product
        return (v.reshape(-1, 3) @ centers.T).reshape(lead + (n_obstacles,))

    ab2 = np.einsum("...i,...i->...", ab, ab)[..., None]  # (..., n-1, 1)
    rel_ab = dot_centers(ab) - np.einsum("...i,...i->...", a, ab)[..., None]  # (c - a).ab
    rel2 = (np.einsum("...i,...i->...", a, a)[..., None] - 2.0 * dot_centers(a)
            + np.einsum("ki,ki->k", centers, centers))  # |c - a|^2
    t = np.clip(np.divide(rel_ab, ab2, out=np.zeros_like(rel_ab), where=ab2 > 0), 0.0, 1.0)
    dist2 = np.maximum(rel2 - 2.0 * t * rel_ab + t * t * ab2, 0.0)
    return a, ab, t, dist2


def capsule_gaps(points, centers, radii, body_radius: float) -> np.ndarray:
    """Only the gaps of :func:`capsule_clearance`, shape (..., K), mm (no closest points: faster)."""
    points = np.asarray(points, dtype=float)
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    dist2 = segment_distances(points, centers, len(radii))[3]
    return np.sqrt(dist2.min(axis=-2)) - body_radius - radii


def capsule_clearance(points, arc_lengths, centers, radii, body_radius: float) -> Clearance:
    """Clearance of capsule chains to spheres, vectorised.

    Parameters
    ----------
    points : array_like, shape (..., n, 3)
        Backbone polylines, mm.
    arc_lengths : array_like, shape (n,)
        Arc length of each polyline point, mm.
    centers : array_like, shape (K, 3)
    radii : array_like, shape (K,)
    body_radius : float
        Capsule radius (half the outer diameter), mm.

    Returns
    -------
    Clearance
    """
    points = np.asarray(points, dtype=float)
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    arc = np.asarray(arc_lengths, dtype=float)
    a, ab, t, dist2 = segment_distances(points, centers, len(radii))
    j = np.argmin(dist2, axis=-2)  # (..., K)
    d_min = np.sqrt(np.take_along_axis(dist2, j[..., None, :], axis=-2)[..., 0, :])
    t_min = np.take_along_axis(t, j[..., None, :], axis=-2)[..., 0, :]
    a_j = np.take_along_axis(a, j[..., None], axis=-2)  # (..., K, 3)
    ab_j = np.take_along_axis(ab, j[..., None], axis=-2)
    point = a_j + t_min[..., None] * ab_j
    s = arc[j] + t_min * (arc[j + 1] - arc[j])
    return Clearance(d_min - body_radius - radii, point, s)


@dataclass
class Scene:
    """Obstacles (spheres), the required clearance and optional start/goal.

    Attributes
    ----------
    centers : ndarray, shape (K, 3), mm
    radii : ndarray, shape (K,), mm
    clearance : float
        Required gap epsilon between body and obstacle surfaces, mm.
    start, goal : ndarray (3,) or None
        Tip start and goal, mm.
    start_configuration : ndarray (5,) or None
        Start configuration; takes precedence over ``start`` when given.
    certificate_motion : ndarray (n, 5) or None
        A motion from the start to the goal (n >= 2 configurations; rad, rad,
        rad, rad, mm) whose continuous clearance was certified when the scene
        was generated (:func:`tdcr_planner.planning.certify.certify`, actuation
        linear between rows). For verifying that the scene is feasible only:
        planners must not read it.
    """

    centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clearance: float = 0.0
    start: np.ndarray | None = None
    goal: np.ndarray | None = None
    start_configuration: np.ndarray | None = None
    certificate_motion: np.ndarray | None = None
    name: str = "scene"
    description: str = ""
    source: str = "<scene>"

    def __post_init__(self) -> None:
        self.centers = np.asarray(self.centers, dtype=float).reshape(-1, 3)
        self.radii = np.asarray(self.radii, dtype=float).reshape(-1)
        if len(self.centers) != len(self.radii):
            raise ConfigError(f"{self.source}: {len(self.centers)} centers but {len(self.radii)} radii")
        if np.any(self.radii <= 0) or not np.all(np.isfinite(self.centers)):
            raise ConfigError(f"{self.source}: obstacle radii must be > 0 and centers finite")
        for name in ("start", "goal"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, np.asarray(v, dtype=float).reshape(3))
        if self.start_configuration is not None:
            self.start_configuration = np.asarray(self.start_configuration, dtype=float).reshape(5)
        if self.certificate_motion is not None:
            motion = np.asarray(self.certificate_motion, dtype=float)
            if motion.ndim != 2 or motion.shape[1] != 5 or len(motion) < 2 or not np.all(np.isfinite(motion)):
                raise ConfigError(f"{self.source}: certificate_motion must be at least 2 rows of 5 finite "
                                  f"numbers (theta1, phi1, theta2, phi2, z_T), got shape {motion.shape}")
            self.certificate_motion = motion

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles K."""
        return len(self.radii)

    # ------------------------------------------------------------------ files
    @classmethod
    def from_toml(cls, path: str | Path) -> Scene:
        """Load a ``tdcr-scene`` TOML file; invalid content raises ConfigError naming the field."""
        path = Path(path)
        return cls.from_dict(load_toml(path), where=str(path), name=path.stem)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "<scene>", name: str = "scene") -> Scene:
        """Build a scene from the parsed TOML structure (same checks as :meth:`from_toml`)."""
        check_header(data, "tdcr-scene", 1, where)
        check_no_unknown(data, _TOP_KEYS, where)
        clearance = take_number(data, "clearance", where, minimum=0.0)
        vectors = {}
        for key, n in (("start", 3), ("goal", 3), ("start_configuration", 5)):
            vectors[key] = None if key not in data else np.array(take_vector(data, key, where, n))
        if vectors["start"] is not None and vectors["start_configuration"] is not None:
            raise ConfigError(f"{where}: give start or start_configuration, not both")
        motion = _take_motion(data, "certificate_motion", where) if "certificate_motion" in data else None
        obstacles = data.get("obstacle", [])
        if not isinstance(obstacles, list):
            raise ConfigError(f"{where}: obstacle must be an array of tables ([[obstacle]])")
        centers, radii = [], []
        for i, ob in enumerate(obstacles):
            at = f"{where} obstacle[{i}]"
            if not isinstance(ob, dict):
                raise ConfigError(f"{at}: must be a table")
            check_no_unknown(ob, {"type", "center", "radius"}, at)
            if ob.get("type") != "sphere":
                raise ConfigError(f"{at}: type must be 'sphere', got {ob.get('type')!r}")
            if "center" not in ob:
                raise ConfigError(f"{at}: missing key 'center'")
            centers.append(take_vector(ob, "center", at, 3))
            radii.append(take_number(ob, "radius", at, minimum=0.0, strict=True))
        for key in ("name", "description"):
            if key in data and not isinstance(data[key], str):
                raise ConfigError(f"{where}: {key} must be a string")
        return cls(
            centers=np.array(centers).reshape(-1, 3), radii=np.array(radii), clearance=clearance,
            start=vectors["start"], goal=vectors["goal"],
            start_configuration=vectors["start_configuration"], certificate_motion=motion,
            name=data.get("name", name), description=data.get("description", ""), source=where,
        )

    @classmethod
    def builtin(cls, name: str) -> Scene:
        """One of the built-in scenes ``case1``, ``case2``, ``case3``."""
        if name not in BUILTIN_SCENES:
            raise ConfigError(f"unknown built-in scene {name!r} (valid: {', '.join(BUILTIN_SCENES)})")
        ref = resources.files("tdcr_planner") / "data" / "scenes" / f"{name}.toml"
        with resources.as_file(ref) as path:
            scene = cls.from_toml(path)
        scene.source = name
        return scene

    def to_dict(self) -> dict[str, Any]:
        """The scene as its TOML/JSON structure (what plan files store under ``scene``)."""
        out: dict[str, Any] = {"format": "tdcr-scene", "version": 1, "name": self.name}
        if self.description:
            out["description"] = self.description
        out["clearance"] = self.clearance
        for key in ("start", "start_configuration", "goal"):
            v = getattr(self, key)
            if v is not None:
                out[key] = [float(x) for x in v]
        if self.certificate_motion is not None:
            out["certificate_motion"] = [[float(x) for x in row] for row in self.certificate_motion]
        out["obstacle"] = [
            {"type": "sphere", "center": [float(x) for x in c], "radius": float(r)}
            for c, r in zip(self.centers, self.radii, strict=True)
        ]
        return out

    def to_toml(self) -> str:
        """The scene as ``tdcr-scene`` TOML text; :meth:`from_toml` reads it back to the same scene.

        Floats are written with ``repr``, so every number reads back exactly.
        """
        data = self.to_dict()
        lines = []
        for key, value in data.items():
            if key == "obstacle":
                continue
            if key == "certificate_motion":  # one configuration per line: readable, and still TOML
                lines.append(f"{key} = [")
                lines.extend(f"    {toml_value(row)}," for row in value)
                lines.append("]")
            else:
                lines.append(f"{key} = {toml_value(value)}")
        for ob in data["obstacle"]:
            lines.append("\n[[obstacle]]")
            lines.extend(f"{k} = {toml_value(v)}" for k, v in ob.items())
        return "\n".join(lines) + "\n"

    def with_endpoints(self, start=None, goal=None) -> Scene:
        """A copy with the tip start and/or goal replaced (None keeps the scene's).

        ``certificate_motion`` is kept only when the endpoints stay what they
        were: a motion to the old goal, or from the old start, proves nothing
        about the new ones.
        """
        import copy

        out = copy.copy(self)
        if start is not None:
            start = np.asarray(start, float).reshape(3)
            # A tip start replaces a start configuration even at the same tip: IK resolves it anew.
            same = self.start is not None and np.array_equal(start, self.start)
            if self.start_configuration is not None or not same:
                out.certificate_motion = None
            out.start, out.start_configuration = start, None
        if goal is not None:
            goal = np.asarray(goal, float).reshape(3)
            if self.goal is None or not np.array_equal(goal, self.goal):
                out.certificate_motion = None
            out.goal = goal
        return out

    # -------------------------------------------------------------- queries
    def clearance_of_points(self, points, arc_lengths, body_radius: float) -> Clearance:
        """Clearance of backbone polylines (..., n, 3) at ``arc_lengths`` (n,)."""
        return capsule_clearance(points, arc_lengths, self.centers, self.radii, body_radius)

    def clearance_of(self, robot, q, points_per_segment: int = 12) -> Clearance:
        """Whole-body clearance of configurations q (..., 5) to every obstacle.

        The backbone is sampled with ``points_per_segment`` points per bent
        segment (the chord error of 12 points is below 0.2 mm at 90 degrees of
        bending for 75 mm segments).
        """
        s = robot.backbone_arc_lengths(points_per_segment)
        return self.clearance_of_points(robot.body_points(q, s), s, 0.5 * robot.outer_diameter)

    def collision_free(self, robot, q, points_per_segment: int = 12) -> np.ndarray:
        """Whether each configuration keeps at least ``clearance`` to every obstacle, shape (...)."""
        return self.clearance_of(robot, q, points_per_segment).minimum >= self.clearance


def _take_motion(data: dict, key: str, where: str) -> np.ndarray:
    """``data[key]`` as an (n, 5) array of finite numbers, n >= 2; ConfigError naming the key and row."""
    rows = data[key]
    if not isinstance(rows, list) or len(rows) < 2:
        got = f"{len(rows)} row(s)" if isinstance(rows, list) else repr(rows)
        raise ConfigError(f"{where}: {key} must be a list of at least 2 configurations [theta1, phi1, "
                          f"theta2, phi2, z_T], got {got}")
    return np.array([take_vector({f"{key}[{i}]": row}, f"{key}[{i}]", where, 5)
                     for i, row in enumerate(rows)])


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene by name (``case1``...) or a scene file by path."""
    if str(name_or_path) in BUILTIN_SCENES:
        return Scene.builtin(str(name_or_path))
    path = Path(name_or_path)
    if not path.exists():
        raise ConfigError(f"{path}: no such scene file (and not a built-in scene: "
                          f"{', '.join(BUILTIN_SCENES)})")
    return Scene.from_toml(path)
