"""Scenes: obstacles of any shape, required clearance, start and goal; whole-body clearance queries.

File format (``format = "tdcr-scene"``, ``version = 1``), lengths in mm::

    clearance = 2.0                 # epsilon: free distance required between body surface and obstacle
    start = [x, y, z]               # optional tip start (or start_configuration = [5 values])
    goal = [x, y, z]                # optional tip goal
    certificate_motion = [[5 values], [5 values], ...]   # optional: a certified start-to-goal motion
    [[obstacle]]
    type = "sphere"                 # or "box", "cylinder", "capsule", "mesh"
    center = [x, y, z]
    radius = r
    [obstacle.motion]               # optional: how it moves over a run (t = 0 at its start)
    type = "linear"                 # or "waypoints", "periodic" (:mod:`tdcr_planner.world.motion`)
    velocity = [vx, vy, vz]         # mm/s, from start_s to stop_s

Shapes, poses and their fields: :mod:`tdcr_planner.world.obstacles` (mesh ``file``
paths are relative to the scene file). The body is a chain of capsules of
radius ``outer_diameter / 2`` around the backbone polyline (from the start of
segment 1 to the tip; the rigid stem below segment 1 is taken as part of the
base and not checked). Clearance of a configuration to an obstacle is the
free gap between body surface and obstacle surface
(:mod:`tdcr_planner.world.clearance`); it is below the scene's ``clearance`` when
the configuration violates the margin and negative when the body intersects
the obstacle.

``certificate_motion`` (optional, at least 2 rows of theta1, phi1, theta2,
phi2, z_T in rad, rad, rad, rad, mm) is written by the scene generator
(:mod:`tdcr_planner.campaign.generator`): a motion from the scene's start to its goal,
executed with actuation interpolated linearly between rows (linear in the
bending vectors, :mod:`tdcr_planner.planning.certify`), whose continuous
clearance was certified when the scene was made. It proves that the scene is
feasible; it is evidence for checking that, not a hint: planners must not read
it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError
from ..io.ranges import CONFIGURATION, FILE_RANGES, OBSTACLES_MAX, element
from ..io.toml import (
    FileTable,
    check_header,
    check_no_unknown,
    load_toml,
    take_number,
    take_text,
    take_vector,
    toml_value,
)
from .clearance import (  # noqa: F401 (the sphere functions are re-exported)
    Clearance,
    ObstacleSet,
    capsule_clearance,
    capsule_gaps,
    segment_distances,
)
from .obstacles import Obstacle, Sphere, obstacle_from_dict

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["Scene", "Clearance", "load_scene", "capsule_clearance", "capsule_gaps", "segment_distances",
           "BUILTIN_SCENES"]

BUILTIN_SCENES = ("case1", "case2", "case3")
_TOP_KEYS = {"format", "version", "name", "description", "clearance", "start",
             "start_configuration", "goal", "certificate_motion", "obstacle"}


@dataclass(frozen=True, init=False, eq=False)
class Scene:
    """Obstacles, the required clearance and optional start/goal; frozen.

    Change a scene with :func:`dataclasses.replace` (or :meth:`with_endpoints`),
    which builds a new one: its derived :attr:`geometry` is then that of its
    own obstacles, so no clearance query or certificate can see obstacles
    other than the ones the scene holds. The arrays are read-only.

    Parameters
    ----------
    centers : array_like, shape (S, 3), mm, optional
    radii : array_like, shape (S,), mm, optional
        Spheres to make the obstacles of (give them here, or every shape in
        ``obstacles``, not both).
    clearance, start, goal, start_configuration, certificate_motion, name, description, source, obstacles
        The attributes below.

    Attributes
    ----------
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
    obstacles : tuple of Obstacle
        Every obstacle, in file order (K of them); obstacle indices refer to it.
    centers : ndarray, shape (S, 3), mm
    radii : ndarray, shape (S,), mm
        The spheres among the obstacles.
    geometry : ObstacleSet
        The clearance queries of these obstacles.
    """

    clearance: float
    start: np.ndarray | None
    goal: np.ndarray | None
    start_configuration: np.ndarray | None
    certificate_motion: np.ndarray | None
    name: str
    description: str
    source: str
    obstacles: tuple[Obstacle, ...]
    centers: np.ndarray = field(init=False)
    radii: np.ndarray = field(init=False)
    geometry: ObstacleSet = field(init=False, repr=False)

    def __init__(self, centers: ArrayLike | None = None, radii: ArrayLike | None = None,
                 clearance: float = 0.0, start: ArrayLike | None = None, goal: ArrayLike | None = None,
                 start_configuration: ArrayLike | None = None, certificate_motion: ArrayLike | None = None,
                 name: str = "scene", description: str = "", source: str = "<scene>",
                 obstacles: Iterable[Obstacle] = ()) -> None:
        # A hand-written __init__: the spheres may be given as centers and radii, which are then
        # derived from the obstacles; dataclasses.replace passes only the obstacles, so a replaced
        # scene's spheres are those of its new obstacles.
        sphere_centers = np.asarray(() if centers is None else centers, dtype=float).reshape(-1, 3)
        sphere_radii = np.asarray(() if radii is None else radii, dtype=float).reshape(-1)
        if len(sphere_centers) != len(sphere_radii):
            raise ConfigError(f"{source}: {len(sphere_centers)} centers but {len(sphere_radii)} radii")
        if np.any(sphere_radii <= 0) or not np.all(np.isfinite(sphere_centers)):
            raise ConfigError(f"{source}: obstacle radii must be > 0 and centers finite")
        shapes = tuple(obstacles)
        if len(sphere_radii) and shapes:
            raise ConfigError(f"{source}: give the obstacles as centers and radii or as obstacles, not both")
        if len(sphere_radii):
            shapes = tuple(Sphere(c, radius=float(r))
                           for c, r in zip(sphere_centers, sphere_radii, strict=True))
        geometry = ObstacleSet(shapes)
        motion = _frozen(certificate_motion)
        if motion is not None and (motion.ndim != 2 or motion.shape[1] != 5 or len(motion) < 2
                                   or not np.all(np.isfinite(motion))):
            raise ConfigError(f"{source}: certificate_motion must be at least 2 rows of 5 finite "
                              f"numbers (theta1, phi1, theta2, phi2, z_T), got shape {motion.shape}")
        values = {"clearance": clearance, "start": _frozen(start, 3), "goal": _frozen(goal, 3),
                  "start_configuration": _frozen(start_configuration, 5), "certificate_motion": motion,
                  "name": name, "description": description, "source": source, "obstacles": shapes,
                  "centers": _frozen(geometry.centers), "radii": _frozen(geometry.radii),
                  "geometry": geometry}
        for key, value in values.items():
            object.__setattr__(self, key, value)

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles K."""
        return len(self.obstacles)

    @property
    def moving(self) -> np.ndarray:
        """Which obstacles have a motion, shape (K,) bool (:mod:`tdcr_planner.world.motion`)."""
        return np.array([ob.motion is not None for ob in self.obstacles], dtype=bool)

    def at(self, t: float) -> Scene:
        """The scene at time ``t`` (s from the start of the run): every obstacle where its motion has
        it, still; the scene itself when nothing moves."""
        if not self.moving.any():
            return self
        return replace(self, obstacles=tuple(ob.at(t) for ob in self.obstacles))

    def placed(self, positions: ArrayLike) -> Scene:
        """The scene with its obstacles still at ``positions`` (K, 3) mm (an obstacle tracker's
        report); a row of NaN keeps that obstacle where it is."""
        positions = np.asarray(positions, dtype=float).reshape(self.n_obstacles, 3)
        return replace(self, obstacles=tuple(
            ob if not np.all(np.isfinite(p)) else ob.placed(p)
            for ob, p in zip(self.obstacles, positions, strict=True)))

    # ------------------------------------------------------------------ files
    @classmethod
    def from_toml(cls, path: str | Path) -> Scene:
        """Load a ``tdcr-scene`` TOML file; invalid content raises ConfigError naming the field."""
        path = Path(path)
        return cls.from_dict(load_toml(path), where=str(path), name=path.stem, base_dir=path.parent)

    @classmethod
    def from_dict(cls, data: FileTable, where: str = "<scene>", name: str = "scene",
                  base_dir: Path | None = None) -> Scene:
        """Build a scene from the parsed TOML structure (same checks as :meth:`from_toml`).

        Relative mesh files are looked up in ``base_dir`` (default: the working directory).
        """
        check_header(data, "tdcr-scene", 1, where)
        check_no_unknown(data, _TOP_KEYS, where)
        clearance = take_number(data, "clearance", where, element("scene", "clearance"))
        vectors = {}
        for key, n in (("start", 3), ("goal", 3), ("start_configuration", 5)):
            vectors[key] = None if key not in data else np.array(take_vector(data, key, where, n,
                                                                             FILE_RANGES["scene"][key]))
        if vectors["start"] is not None and vectors["start_configuration"] is not None:
            raise ConfigError(f"{where}: give start or start_configuration, not both")
        motion = _take_motion(data, "certificate_motion", where) if "certificate_motion" in data else None
        obstacles = data.get("obstacle", [])
        if not isinstance(obstacles, list):
            raise ConfigError(f"{where}: obstacle must be an array of tables ([[obstacle]])")
        if len(obstacles) > OBSTACLES_MAX:  # before building any: each costs time
            raise ConfigError(f"{where}: {len(obstacles)} obstacles, more than the {OBSTACLES_MAX} a scene "
                              "may have (docs/RANGES.md)")
        shapes = [obstacle_from_dict(ob, f"{where} obstacle[{i}]", base_dir)
                  for i, ob in enumerate(obstacles)]
        return cls(
            obstacles=shapes, clearance=clearance,
            start=vectors["start"], goal=vectors["goal"],
            start_configuration=vectors["start_configuration"], certificate_motion=motion,
            name=take_text(data, "name", where, default=name),
            description=take_text(data, "description", where), source=where,
        )

    @classmethod
    def builtin(cls, name: str) -> Scene:
        """One of the built-in scenes ``case1``, ``case2``, ``case3``."""
        if name not in BUILTIN_SCENES:
            raise ConfigError(f"unknown built-in scene {name!r} (valid: {', '.join(BUILTIN_SCENES)})")
        ref = resources.files("tdcr_planner") / "data" / "scenes" / f"{name}.toml"
        with resources.as_file(ref) as path:
            return replace(cls.from_toml(path), source=name)

    def to_dict(self) -> dict[str, object]:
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
        out["obstacle"] = [ob.to_dict() for ob in self.obstacles]
        return out

    def to_toml(self) -> str:
        """The scene as ``tdcr-scene`` TOML text; :meth:`from_toml` reads it back to the same scene.

        Floats are written with ``repr``, so every number reads back exactly.
        """
        data: dict[str, Any] = self.to_dict()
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

    def with_endpoints(self, start: ArrayLike | None = None, goal: ArrayLike | None = None) -> Scene:
        """A copy with the tip start and/or goal replaced (None keeps the scene's).

        ``certificate_motion`` is kept only when the endpoints stay what they
        were: a motion to the old goal, or from the old start, proves nothing
        about the new ones.
        """
        changes: dict[str, Any] = {}  # replace's keywords
        if start is not None:
            start = np.asarray(start, float).reshape(3)
            # A tip start replaces a start configuration even at the same tip: IK resolves it anew.
            same = self.start is not None and np.array_equal(start, self.start)
            if self.start_configuration is not None or not same:
                changes["certificate_motion"] = None
            changes.update(start=start, start_configuration=None)
        if goal is not None:
            goal = np.asarray(goal, float).reshape(3)
            if self.goal is None or not np.array_equal(goal, self.goal):
                changes["certificate_motion"] = None
            changes["goal"] = goal
        out = replace(self, **changes)
        # The same obstacles: share the geometry, and with it a signed-distance grid already built.
        object.__setattr__(out, "geometry", self.geometry)
        return out

    # -------------------------------------------------------------- queries
    def clearance_of_points(self, points: ArrayLike, arc_lengths: ArrayLike, body_radius: float) -> Clearance:
        """Clearance of backbone polylines (..., n, 3) at ``arc_lengths`` (n,)."""
        return self.geometry.clearance(np.asarray(points, float), np.asarray(arc_lengths, float), body_radius)

    def clearance_of(self, robot: Robot, q: ArrayLike, points_per_segment: int = 12) -> Clearance:
        """Whole-body clearance of configurations q (..., 5) to every obstacle.

        The backbone is sampled with ``points_per_segment`` points per bent
        segment (the chord error of 12 points is below 0.2 mm at 90 degrees of
        bending for 75 mm segments).
        """
        s = robot.backbone_arc_lengths(points_per_segment)
        return self.clearance_of_points(robot.body_points(q, s), s, 0.5 * robot.outer_diameter)

    def collision_free(self, robot: Robot, q: ArrayLike, points_per_segment: int = 12,
                       margin_mm: float = 0.0) -> np.ndarray:
        """Whether each configuration keeps at least ``clearance`` (plus ``margin_mm``, mm) to every
        obstacle, shape (...)."""
        s = robot.backbone_arc_lengths(points_per_segment)
        return self.geometry.keeps(robot.body_points(q, s), 0.5 * robot.outer_diameter,
                                   self.clearance + margin_mm)


def _frozen(value: ArrayLike | None, size: int | None = None) -> np.ndarray | None:
    """``value`` as a read-only float array of its own (shape (size,) when given), or None."""
    if value is None:
        return None
    out = np.array(value, dtype=float)
    if size is not None:
        out = out.reshape(size)
    out.setflags(write=False)
    return out


def _take_motion(data: FileTable, key: str, where: str) -> np.ndarray:
    """``data[key]`` as an (n, 5) array of finite numbers, n >= 2; ConfigError naming the key and row."""
    rows = data[key]
    if not isinstance(rows, list) or len(rows) < 2:
        got = f"{len(rows)} row(s)" if isinstance(rows, list) else repr(rows)
        raise ConfigError(f"{where}: {key} must be a list of at least 2 configurations [theta1, phi1, "
                          f"theta2, phi2, z_T], got {got}")
    return np.array([take_vector({f"{key}[{i}]": row}, f"{key}[{i}]", where, 5, CONFIGURATION)
                     for i, row in enumerate(rows)])


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene by name (``case1``...) or a scene file by path.

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> scene = tp.load_scene("case3")   # or tp.load_scene("my_scene.toml")
    >>> scene.n_obstacles, scene.clearance, scene.goal.tolist()
    (5, 2.0, [98.5, 81.2, 232.0])
    """
    if str(name_or_path) in BUILTIN_SCENES:
        return Scene.builtin(str(name_or_path))
    path = Path(name_or_path)
    if not path.exists() and not path.is_symlink():  # a symlink loop "exists" not: say it is one
        raise ConfigError(f"{path}: no such scene file (and not a built-in scene: "
                          f"{', '.join(BUILTIN_SCENES)})")
    return Scene.from_toml(path)
