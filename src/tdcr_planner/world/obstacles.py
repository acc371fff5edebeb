"""Obstacle shapes (sphere, box, cylinder, capsule, triangle mesh): file fields, poses, exact distances.

Every shape has a pose: ``position`` (mm) and a rotation matrix ``R`` taking
the shape's local frame to the scene frame (a point ``x_local`` is at
``position + R @ x_local``). Boxes are centred at the position with full edge
lengths ``size``; cylinders and capsules lie along their local z axis,
centred at the position (``length`` is a cylinder's full length and the
distance between a capsule's hemisphere centres); mesh vertices are given in
the local frame (times ``scale``).

The gap of one body capsule (axis segment a-b, radius r) to an obstacle O is
``sd(axis, O) - r``: the signed distance of the axis segment to O minus the
body radius. It is the exact capsule-to-obstacle distance when they are
apart and negative exactly when they intersect:

* for the convex primitives, ``sd`` is coal's signed distance (GJK/EPA):
  inside, minus the penetration depth of the segment (the shortest
  translation that separates it from O); for a sphere this is
  ``|c - p| - R`` with p the axis point nearest the centre, so the
  vectorised sphere formula of :mod:`tdcr_planner.world.scene` is the same number;
* for a (closed, watertight) mesh, ``sd`` is coal's distance from the axis to
  the triangles, negated when the axis lies inside the solid (generalised
  winding number) and 0 while it crosses the surface.

Both are 1-Lipschitz in the body: moving every axis point by at most delta
changes the gap by at most delta (the certificate's bound rests on it).

:data:`SHAPES` maps each scene-file ``type`` to its class; a user adds a shape
by subclassing :class:`Obstacle` (its docstring says what to implement) and
registering the class under its ``kind``.
"""

from __future__ import annotations

import abc
import math
import re
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Self

import coal
import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from ..errors import ConfigError, InputError
from ..io.files import MESH_FILE_MAX, check_input
from ..io.ranges import CYLINDER_LENGTH, MESH_TRIANGLES_MAX, Range, scalars
from ..io.toml import FileTable, check_no_unknown, take_number, take_vector
from ..registry import Registry
from .motion import Motion, motion_from_dict

if TYPE_CHECKING:
    import trimesh

__all__ = ["Obstacle", "Sphere", "Box", "Cylinder", "Capsule", "Mesh", "SHAPES", "SHAPE_TYPES",
           "obstacle_from_dict", "winding_number", "PoseError"]

_POSE_KEYS = {"type", "position", "rotation", "rpy_deg"}
_MESH_SUFFIXES = (".stl", ".obj", ".ply")
#: Spacing of the grid a mesh decides inside/outside with away from its surface, mm.
_SIGN_GRID_MM = 2.0
#: Cached properties of a shape that do not depend on its position (:meth:`Obstacle.placed` shares them).
_LOCAL_CACHES = ("geometry", "_local_triangles", "_sign_grid", "bounding_radius")
#: How far from 1 a scene file's quaternion norm may be: [0.924, 0.383, 0, 0] (three decimals)
#: has norm 1.00023. Within it the quaternion is normalised; beyond it, refused.
QUATERNION_NORM_TOLERANCE = 0.01


def _trimesh() -> Any:
    """The trimesh module, imported on first use: it takes about a second, and scenes of spheres
    (every command's default) never need it."""
    import trimesh

    return trimesh


class PoseError(ConfigError):
    """An obstacle's pose fields are invalid."""


def _finite(value: Any, shape: tuple[int, ...], what: str, hint: str = "") -> np.ndarray:
    """``value`` as a read-only float array of ``shape`` of its own, or InputError naming ``what``.

    A copy, read-only: a shape's pose or size changed in place would drift
    from the geometry a scene derived from it (its coal object, the SDF grid).
    """
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.size != math.prod(shape) or not np.all(np.isfinite(a)):
        dims = "x".join(map(str, shape))
        raise InputError(f"{what} must be {dims} finite numbers, got {value!r}{hint}")
    a = a.reshape(shape)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Obstacle(abc.ABC):
    """Base of the shapes: a pose, a coal geometry and the queries every shape answers.

    A new shape is a frozen dataclass subclass (``@dataclass(frozen=True, eq=False)``) with its
    dimensions as fields after the pose, registered in :data:`SHAPES` under its ``kind``. It sets

    - ``kind``, its scene-file ``type`` (the name it is registered under);
    - ``positive_fields`` / ``non_negative_fields``, the dimensions (mm) the constructor checks;

    and implements, all in the shape's local frame:

    - :meth:`from_table`, the shape from its ``[[obstacle]]`` table (:meth:`read_pose` reads the
      pose and refuses unknown keys);
    - :meth:`table_fields`, the table's own fields, to write it back (:meth:`to_dict`);
    - :meth:`collision_geometry`, a *convex* coal geometry: coal's signed distance to it is the
      ``sd`` of the module docstring, which the certificate and the refiner measure (a non-convex
      shape also overrides :meth:`axis_distances`, as :class:`Mesh` does for the sign inside);
    - :meth:`local_sdf`, the *exact* signed distance of points (negative inside), which the
      search's and the certificate's signed-distance grid sample (their error bound assumes it);
    - :meth:`local_surface`, a triangle mesh of the surface; with :meth:`surface_pad_mm` its
      vertices bound the shape (:attr:`bounds`, which prunes the exact queries), and it is drawn.

    Attributes
    ----------
    position : ndarray (3,)
        Origin of the shape's local frame in the scene frame, mm.
    rotation : ndarray (3, 3)
        Rotation matrix from the local frame to the scene frame.
    motion : Motion or None
        How the position moves over a run's time (:mod:`tdcr_planner.world.motion`); None: still.
        ``position`` is where it is at t = 0 only when the motion's offset is 0 there
        (:meth:`at` gives the obstacle at any time).
    """

    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    motion: Motion | None = field(default=None, kw_only=True)

    kind = "obstacle"
    #: Dimensions (mm) that must be finite and > 0; ``non_negative_fields`` those that may also be 0.
    positive_fields: ClassVar[tuple[str, ...]] = ()
    non_negative_fields: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _finite(self.position, (3,), f"{self.kind} position"))
        # The second positional argument is the rotation: a size there (Sphere(c, 5.0)) is a slip.
        rotation = _finite(self.rotation, (3, 3), f"{self.kind} rotation",
                           " (give the shape's dimensions by keyword, e.g. radius=...)")
        if not (np.allclose(rotation @ rotation.T, np.eye(3), rtol=0.0, atol=1e-6)
                and np.linalg.det(rotation) > 0):
            raise InputError(f"{self.kind} rotation must be a rotation matrix (orthonormal, determinant +1), "
                             f"got {rotation.tolist()}")
        object.__setattr__(self, "rotation", rotation)
        for name in self.positive_fields + self.non_negative_fields:
            try:
                value = np.asarray(getattr(self, name), dtype=float)
            except (TypeError, ValueError):
                value = np.array(np.nan)
            low_ok = value > 0 if name in self.positive_fields else value >= 0
            if not (np.all(np.isfinite(value)) and np.all(low_ok)):
                bound = "> 0" if name in self.positive_fields else ">= 0"
                raise InputError(f"{self.kind} {name} must be finite and {bound} mm, "
                                 f"got {getattr(self, name)!r}")

    # ---- what each shape provides
    @classmethod
    @abc.abstractmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        """The shape from its ``[[obstacle]]`` table; ConfigError naming ``where`` and the field.

        ``base_dir`` is where relative file paths start (the scene file's folder).
        """

    @abc.abstractmethod
    def table_fields(self) -> dict[str, object]:
        """The table's fields beyond ``type`` and the pose (plain floats, lists and strings)."""

    @abc.abstractmethod
    def collision_geometry(self) -> coal.CollisionGeometry:
        """The convex coal geometry of the shape, local frame (built once: :attr:`geometry`)."""

    @abc.abstractmethod
    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        """Exact signed distance of local-frame points (..., 3) to the shape, mm (negative inside)."""

    @abc.abstractmethod
    def local_surface(self) -> trimesh.Trimesh:
        """A triangle mesh of the surface in the local frame (for pictures and :attr:`bounds`)."""

    def surface_pad_mm(self) -> float:
        """How far the shape may reach beyond :meth:`local_surface`'s vertices, mm (0: not at all;
        a tessellated curved surface lies inside the shape by its chord error)."""
        return 0.0

    @staticmethod
    def read_pose(table: FileTable, where: str, fields: set[str]) -> tuple[np.ndarray, np.ndarray]:
        """``position`` (3,) and rotation matrix (3, 3) of a table whose other keys are ``type`` and
        ``fields``; ConfigError naming ``where`` for an unknown key or a bad pose."""
        check_no_unknown(table, _POSE_KEYS | fields, where)
        return _take_pose(table, where)

    # ---- shared
    @cached_property
    def geometry(self) -> coal.CollisionGeometry:
        """The coal collision geometry (local frame)."""
        return self.collision_geometry()

    @cached_property
    def transform(self) -> coal.Transform3s:
        """The pose as a coal transform."""
        return coal.Transform3s(self.rotation, self.position)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of scene-frame points (..., 3) to the shape, mm (negative inside)."""
        return self.local_sdf((np.asarray(points, float) - self.position) @ self.rotation)

    def surface(self) -> trimesh.Trimesh:
        """The surface mesh in the scene frame."""
        mesh = self.local_surface().copy()
        mesh.vertices = mesh.vertices @ self.rotation.T + self.position
        return mesh

    @cached_property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounding box in the scene frame, shape (2, 3) (min, max), mm."""
        v = self.surface().vertices
        lo, hi = v.min(axis=0), v.max(axis=0)
        # The tessellation of curved shapes lies inside them: pad by its worst chord error.
        pad = self.surface_pad_mm()
        return np.stack([lo - pad, hi + pad])

    @cached_property
    def bounding_radius(self) -> float:
        """Radius of a ball about :attr:`position` holding the whole shape, mm."""
        v = self.local_surface().vertices
        return float(np.linalg.norm(v, axis=1).max(initial=0.0)) + self.surface_pad_mm()

    def to_dict(self) -> dict[str, object]:
        """The ``[[obstacle]]`` table of this shape (what scene and plan files store)."""
        out: dict[str, Any] = {"type": self.kind, "position": [float(x) for x in self.position]}
        if not np.allclose(self.rotation, np.eye(3), rtol=0.0, atol=0.0):
            w, x, y, z = _quaternion_wxyz(self.rotation)
            out["rotation"] = [w, x, y, z]
        out.update(self.table_fields())
        if self.motion is not None:
            out["motion"] = self.motion.to_dict()
        return out

    def at(self, t: float) -> Self:
        """This obstacle, still, where its motion has it at time ``t`` (s); itself when it has none.

        The local-frame geometry (coal's, a mesh's triangles and sign grid) is shared, not rebuilt.
        """
        return self if self.motion is None else self.placed(self.position + self.motion.offset(float(t)))

    def placed(self, position: ArrayLike) -> Self:
        """This obstacle, still, at ``position`` (3,) mm (a tracker's report of it), sharing its
        local-frame geometry as :meth:`at` does."""
        out = replace(self, position=np.asarray(position, dtype=float), motion=None)
        for name in _LOCAL_CACHES:
            if name in self.__dict__:
                out.__dict__[name] = self.__dict__[name]
        return out

    def axis_distances(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact signed distance of axis segments a-b (m, 3) to the shape, through coal.

        Returns ``sd`` (m,) mm, the nearest axis points (m, 3) and the unit
        normals (m, 3) along which moving the axis point increases ``sd``.
        """
        a = np.asarray(a, float).reshape(-1, 3)
        b = np.asarray(b, float).reshape(-1, 3)
        sd = np.empty(len(a))
        on_axis = np.empty((len(a), 3))
        normal = np.empty((len(a), 3))
        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        # GJK's and EPA's defaults (1e-6 relative) leave ~1e-5 mm on curved shapes; 1e-10 is exact
        # to float noise at a few more iterations.
        req.gjk_tolerance = req.epa_tolerance = 1e-10
        geom, tf = self.geometry, self.transform
        length, frame = _segment_frames(a, b)
        centre = 0.5 * (a + b)
        for i in range(len(a)):
            seg, seg_tf = coal.Capsule(0.0, length[i]), coal.Transform3s(frame[i], centre[i])
            res = coal.DistanceResult()
            sd[i] = coal.distance(geom, tf, seg, seg_tf, req, res)
            on_axis[i] = res.getNearestPoint2()
            normal[i] = res.normal  # from the obstacle towards the axis
        return sd, on_axis, normal


def _segment_frames(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (m,) and rotations (m, 3, 3) whose z axis runs from a to b (m, 3), for coal's capsules
    (which lie along their local z, centred); a zero-length segment gets any frame."""
    ab = b - a
    length = np.linalg.norm(ab, axis=-1)
    z = np.where(length[:, None] > 0, ab / np.maximum(length, 1e-300)[:, None], [0.0, 0.0, 1.0])
    helper = np.where(np.abs(z[:, :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return length, np.stack([x, np.cross(z, x), z], axis=-1)


def _quaternion_wxyz(rotation: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return [float(w), float(x), float(y), float(z)]


@dataclass(frozen=True, eq=False)
class Sphere(Obstacle):
    """A ball of ``radius`` mm centred at ``position``."""

    radius: float = 1.0
    kind = "sphere"
    positive_fields = ("radius",)

    @classmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        check_no_unknown(table, {"type", "center", "position", "radius"}, where)
        if "center" in table and "position" in table:
            raise ConfigError(f"{where}: give center or position, not both")
        if "center" not in table and "position" not in table:
            raise ConfigError(f"{where}: missing key 'center'")
        key = "center" if "center" in table else "position"
        center = np.array(take_vector(table, key, where, 3, _RANGES[key]))
        return cls(center, radius=take_number(table, "radius", where, _RANGES["radius"]))

    def collision_geometry(self) -> coal.CollisionGeometry:
        return coal.Sphere(self.radius)

    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p, axis=-1) - self.radius

    def table_fields(self) -> dict[str, object]:
        return {"radius": float(self.radius)}

    def to_dict(self) -> dict[str, object]:
        # Version-1 spelling: a sphere has a centre, no rotation.
        out: dict[str, object] = {"type": "sphere", "center": [float(x) for x in self.position],
                                  "radius": float(self.radius)}
        if self.motion is not None:
            out["motion"] = self.motion.to_dict()
        return out

    def local_surface(self) -> trimesh.Trimesh:
        return _trimesh().creation.icosphere(subdivisions=3, radius=self.radius)

    def surface_pad_mm(self) -> float:
        return 0.02 * self.radius

    @property
    def bounding_radius(self) -> float:  # exact, not from the tessellation
        return float(self.radius)


@dataclass(frozen=True, eq=False)
class Box(Obstacle):
    """A box with full edge lengths ``size`` (3,) mm along its local axes, centred at ``position``."""

    size: np.ndarray = field(default_factory=lambda: np.ones(3))
    kind = "box"
    positive_fields = ("size",)

    @classmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        position, rotation = cls.read_pose(table, where, {"size"})
        if "size" not in table:
            raise ConfigError(f"{where}: missing key 'size'")
        return cls(position, rotation, size=np.array(take_vector(table, "size", where, 3, _RANGES["size"])))

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", _finite(self.size, (3,), "box size"))
        super().__post_init__()

    def collision_geometry(self) -> coal.CollisionGeometry:
        return coal.Box(*self.size)

    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p) - 0.5 * self.size
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    def table_fields(self) -> dict[str, object]:
        return {"size": [float(x) for x in self.size]}

    def local_surface(self) -> trimesh.Trimesh:
        return _trimesh().creation.box(extents=self.size)


@dataclass(frozen=True, eq=False)
class Cylinder(Obstacle):
    """A solid cylinder of ``radius`` and full ``length`` mm along its local z, centred at ``position``."""

    radius: float = 1.0
    length: float = 1.0
    kind = "cylinder"
    positive_fields = ("radius", "length")

    @classmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        return cls(*_axial_table(cls, table, where, CYLINDER_LENGTH))

    def collision_geometry(self) -> coal.CollisionGeometry:
        return coal.Cylinder(self.radius, self.length)

    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        d = np.stack([np.hypot(p[..., 0], p[..., 1]) - self.radius, np.abs(p[..., 2]) - 0.5 * self.length],
                     axis=-1)
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    def table_fields(self) -> dict[str, object]:
        return {"radius": float(self.radius), "length": float(self.length)}

    def local_surface(self) -> trimesh.Trimesh:
        return _trimesh().creation.cylinder(radius=self.radius, height=self.length, sections=48)

    def surface_pad_mm(self) -> float:
        return self.radius * (1.0 - math.cos(math.pi / 48))


@dataclass(frozen=True, eq=False)
class Capsule(Obstacle):
    """A capsule: hemisphere centres ``length`` mm apart on the local z axis, ``radius`` mm, centred."""

    radius: float = 1.0
    length: float = 0.0
    kind = "capsule"
    positive_fields = ("radius",)
    non_negative_fields = ("length",)

    @classmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        return cls(*_axial_table(cls, table, where, _RANGES["length"]))

    def collision_geometry(self) -> coal.CollisionGeometry:
        return coal.Capsule(self.radius, self.length)

    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        h = 0.5 * self.length
        axis = np.zeros_like(p)
        axis[..., 2] = np.clip(p[..., 2], -h, h)
        return np.linalg.norm(p - axis, axis=-1) - self.radius

    def table_fields(self) -> dict[str, object]:
        return {"radius": float(self.radius), "length": float(self.length)}

    def local_surface(self) -> trimesh.Trimesh:
        return _trimesh().creation.capsule(height=self.length, radius=self.radius, count=[32, 32])

    def surface_pad_mm(self) -> float:
        return self.radius * (1.0 - math.cos(math.pi / 32))


@dataclass(frozen=True, eq=False)
class Mesh(Obstacle):
    """A closed triangle mesh (the solid it bounds), vertices (V, 3) in the local frame, mm.

    ``file`` and ``scale`` are what the scene file said (kept to write it back).
    """

    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    file: str = ""
    scale: float = 1.0
    kind = "mesh"

    def __post_init__(self) -> None:
        super().__post_init__()
        # Read-only copies, as _finite makes of the pose: a vertex moved in place would drift from
        # the BVH and the sign grid a scene derived from the mesh.
        for name, dtype in (("vertices", float), ("faces", np.int64)):
            a = np.array(getattr(self, name), dtype=dtype)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def from_table(cls, table: FileTable, where: str, base_dir: Path | None = None) -> Self:
        position, rotation = cls.read_pose(table, where, {"file", "scale"})
        file = table.get("file")
        if not isinstance(file, str) or not file:
            raise ConfigError(f"{where}: file must be the path of an STL, OBJ or PLY mesh, got {file!r}")
        scale = take_number(table, "scale", where, _RANGES["scale"], default=1.0)
        path = Path(file)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        mesh = _read_mesh(path, f"{where} file {str(path)!r}")
        extent = float(np.max(np.abs(mesh.vertices))) * scale
        if _RANGES["position"].outside(np.array([extent])).any():
            raise ConfigError(f"{where} file {str(path)!r}: a vertex lies {extent:.3g} mm from the mesh's "
                              f"origin (scaled; allowed: {_RANGES['position']})")
        return cls(position, rotation, vertices=np.asarray(mesh.vertices, float) * scale,
                   faces=np.asarray(mesh.faces, np.int64), file=str(path.resolve()), scale=scale)

    def collision_geometry(self) -> coal.CollisionGeometry:
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(len(self.faces), len(self.vertices))
        bvh.addVertices(np.asarray(self.vertices, float))
        bvh.addTriangles(np.asarray(self.faces, np.int64))
        bvh.endModel()
        return bvh

    def local_surface(self) -> trimesh.Trimesh:
        return _trimesh().Trimesh(self.vertices, self.faces, process=False)

    @cached_property
    def _local_triangles(self) -> np.ndarray:
        return np.asarray(self.vertices, float)[np.asarray(self.faces)]

    def local_sdf(self, p: np.ndarray) -> np.ndarray:
        """Exact signed distance through coal (one query a point: use :mod:`.sdf_grid` for many)."""
        p = np.asarray(p, float)
        flat = p.reshape(-1, 3)
        req = coal.DistanceRequest()
        point, geom = coal.Sphere(0.0), self.geometry
        identity = coal.Transform3s()
        d = np.array([coal.distance(geom, identity, point, coal.Transform3s(np.eye(3), x), req,
                                    coal.DistanceResult()) for x in flat])
        d = np.maximum(d, 0.0)
        inside = self.inside(flat @ self.rotation.T + self.position)
        return np.where(inside, -d, d).reshape(p.shape[:-1])

    @cached_property
    def _sign_grid(self):  # noqa: ANN202 (an SDFGrid and the position it was built at)
        from .sdf_grid import SDFGrid  # sdf_grid imports this module

        return SDFGrid([self], resolution_mm=_SIGN_GRID_MM, band_mm=2 * _SIGN_GRID_MM), self.position

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether scene-frame points (m, 3) lie inside the solid, shape (m,).

        The mesh's own signed-distance grid decides where its value is farther from 0 than its
        error bound; the winding number decides the rest (near the surface).
        """
        points = np.asarray(points, float).reshape(-1, 3)
        grid, built_at = self._sign_grid  # shared by the copies placed elsewhere (:meth:`placed`)
        value, _ = grid.query(points - self.position + built_at)
        out = value < 0
        unsure = np.abs(value) <= grid.error_bound_mm
        if unsure.any():
            local = (points[unsure] - self.position) @ self.rotation
            out[unsure] = winding_number(local, self._local_triangles) > 0.5
        return out

    def axis_distances(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sd, on_axis, normal = super().axis_distances(a, b)
        # Coal measures to the triangles: an axis inside the solid is away from every triangle
        # and would read as outside. The axis start decides, when the axis touches no triangle.
        np.maximum(sd, 0.0, out=sd)
        apart = np.flatnonzero(sd > 0)
        if len(apart):
            idx = apart[self.inside(np.asarray(a, float).reshape(-1, 3)[apart])]
            sd[idx] *= -1.0
            normal[idx] *= -1.0
        return sd, on_axis, normal

    def table_fields(self) -> dict[str, object]:
        out: dict[str, Any] = {"file": self.file}
        if self.scale != 1.0:
            out["scale"] = float(self.scale)
        return out


def winding_number(points: np.ndarray, triangles: np.ndarray, chunk: int = 4_000_000) -> np.ndarray:
    """Generalised winding number of points (m, 3) in a closed triangle mesh (F, 3, 3), shape (m,).

    About 1 inside, 0 outside, whichever way the faces are oriented (Jacobson et al. 2013: the
    triangles' solid angles, summed, over 4 pi, by Van Oosterom and Strackee's formula). Every term
    of it is affine or quadratic in the point, so each is one matrix product over all triangles.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    A, B, C = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    normal2 = np.cross(B, C) + np.cross(C, A) + np.cross(A, B)  # det(A-p, B-p, C-p) = D0 - p.normal2
    d0 = np.einsum("fi,fi->f", A, np.cross(B, C))
    out = np.empty(len(points))
    step = max(1, chunk // max(len(triangles), 1))
    for lo in range(0, len(points), step):
        p = points[lo:lo + step]
        pp = np.einsum("mi,mi->m", p, p)[:, None]

        def dot(u, v, p=p, pp=pp):  # (u - p).(v - p) for every point and triangle, (m, F)
            return np.einsum("fi,fi->f", u, v) - p @ (u + v).T + pp

        la, lb, lc = (np.sqrt(np.maximum(dot(v, v), 0.0)) for v in (A, B, C))
        den = la * lb * lc + dot(A, B) * lc + dot(B, C) * la + dot(C, A) * lb
        out[lo:lo + step] = np.abs(np.arctan2(d0 - p @ normal2.T, den).sum(axis=-1) / (2.0 * np.pi))
    return out


# ------------------------------------------------------------------------------------------- files
_RANGES = scalars("scene [[obstacle]]")


def _take_pose(ob: FileTable, at: str) -> tuple[np.ndarray, np.ndarray]:
    position = np.zeros(3)
    if "position" in ob:
        position = np.array(take_vector(ob, "position", at, 3, _RANGES["position"]))
    if "rotation" in ob and "rpy_deg" in ob:
        raise PoseError(f"{at}: give rotation or rpy_deg, not both")
    if "rotation" in ob:
        w, x, y, z = take_vector(ob, "rotation", at, 4, _RANGES["rotation"])
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise PoseError(f"{at}: rotation must be a unit quaternion [w, x, y, z] (norm within "
                            f"{QUATERNION_NORM_TOLERANCE:g} of 1), got norm {norm:.6g}")
        # from_quat normalises: a quaternion written to a few decimals is the rotation it rounds.
        return position, Rotation.from_quat([x, y, z, w]).as_matrix()
    if "rpy_deg" in ob:
        # Roll about x, then pitch about y, then yaw about z, all about the scene's fixed axes (URDF).
        rpy = take_vector(ob, "rpy_deg", at, 3, _RANGES["rpy_deg"])
        return position, Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
    return position, np.eye(3)


def _axial_table(cls: type[Obstacle], table: FileTable, where: str,
                 length_range: Range) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Position, rotation, ``radius`` and ``length`` of a cylinder's or a capsule's table."""
    position, rotation = cls.read_pose(table, where, {"radius", "length"})
    radius = take_number(table, "radius", where, _RANGES["radius"])
    return position, rotation, radius, take_number(table, "length", where, length_range)


def _read_mesh(path: Path, where: str) -> trimesh.Trimesh:
    """The closed triangle mesh in ``path``; ConfigError naming ``where`` otherwise."""
    if path.suffix.lower() not in _MESH_SUFFIXES:
        raise ConfigError(f"{where}: must be .stl, .obj or .ply, got {path.suffix or 'no suffix'!r}")
    try:
        check_input(path, MESH_FILE_MAX)
    except ConfigError as exc:  # say which obstacle's file, then what is wrong with it
        raise ConfigError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None
    # Loading costs memory and time per triangle: a file that says it has too many is refused unread.
    _check_triangles(_declared_triangles(path), where)
    try:
        mesh = _trimesh().load_mesh(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for a broken file; each is a bad input here
        raise ConfigError(f"{where}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, _trimesh().Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"{where}: the mesh is empty (no triangles)")
    _check_triangles(len(mesh.faces), where)  # before the checks below, which visit every one
    if not np.all(np.isfinite(mesh.vertices)):
        raise ConfigError(f"{where}: the mesh has non-finite vertices")
    mesh.merge_vertices()
    if not mesh.is_watertight or not mesh.is_winding_consistent:
        raise ConfigError(f"{where}: the mesh is not a closed manifold surface (watertight with consistent "
                          "winding); obstacles are solids, so their surface must close")
    return mesh


def _check_triangles(count: int | None, where: str) -> None:
    """ConfigError naming ``where`` when ``count`` (None: not known) is beyond the stated limit."""
    if count is not None and count > MESH_TRIANGLES_MAX:
        raise ConfigError(f"{where}: {count} triangles, more than the {MESH_TRIANGLES_MAX} a "
                          "mesh obstacle may have (docs/RANGES.md): simplify it")


def _declared_triangles(path: Path) -> int | None:
    """The triangles a mesh file has before it is parsed, or at least its faces: a binary STL's
    header count (when the file's size matches it), an ASCII STL's facets, a PLY header's faces;
    None for anything else (an OBJ: counted once loaded)."""
    suffix = path.suffix.lower()
    with path.open("rb") as fh:
        head = fh.read(84)
        if suffix == ".stl":
            n = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
            if path.stat().st_size == 84 + 50 * n:  # binary, whatever its header's text
                return n
            return (head + fh.read()).count(b"endfacet") if head.lstrip().startswith(b"solid") else None
        if suffix == ".ply":
            header = head + fh.read(4096)
            found = re.search(rb"\belement\s+face\s+(\d{1,12})\b", header)
            return int(found.group(1)) if found else None
    return None


#: Obstacle shapes by their scene-file ``type`` (each entry's ``kind``): ``SHAPES.add("cone", Cone)``
#: makes ``type = "cone"`` tables load (:class:`Obstacle` says what a shape implements).
SHAPES: Registry[type[Obstacle]] = Registry("obstacle shape")
for _shape in (Sphere, Box, Cylinder, Capsule, Mesh):
    SHAPES.add(_shape.kind, _shape)
del _shape

#: The built-in ``type`` values of ``[[obstacle]]`` tables (:data:`SHAPES` holds every registered one).
SHAPE_TYPES = SHAPES.names()


def obstacle_from_dict(ob: Any, at: str, base_dir: Path | None = None) -> Obstacle:
    """One ``[[obstacle]]`` table as a shape; ConfigError naming ``at`` and the field when it is invalid.

    The table's ``type`` picks the class in :data:`SHAPES`; ``base_dir`` is where relative
    file paths start (the scene file's folder).
    """
    if not isinstance(ob, dict):
        raise ConfigError(f"{at}: must be a table")
    kind = ob.get("type")
    if not isinstance(kind, str) or kind not in SHAPES:
        raise ConfigError(f"{at}: type must be one of {', '.join(map(repr, SHAPES))}, got {kind!r}")
    motion = None
    if "motion" in ob:  # every shape may move: the shape's own reader does not see it
        motion = motion_from_dict(ob["motion"], f"{at} motion")
        ob = {k: v for k, v in ob.items() if k != "motion"}
    try:
        shape = SHAPES[kind].from_table(ob, at, base_dir)
    except ConfigError:
        raise
    except InputError as exc:  # a shape's constructor refusing a dimension its table reader let through
        raise ConfigError(f"{at}: {exc}") from None
    return shape if motion is None else replace(shape, motion=motion)
