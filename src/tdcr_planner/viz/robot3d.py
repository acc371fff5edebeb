"""3D drawings of the robot: backbone, segment frames, obstacles."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..model import kinematics as kin
from . import palette
from .figures import plt

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import Axes3D
    from mpl_toolkits.mplot3d.art3d import Line3D, Poly3DCollection

    from ..model.robot import Robot
    from ..world.obstacles import Obstacle

__all__ = ["new_axes", "label_axes_mm", "draw_robot", "draw_body", "draw_stem", "draw_frames",
           "set_equal_aspect", "draw_obstacles", "move_obstacle", "obstacle_extent", "stem_points",
           "tube_surface", "plt"]

#: Points along a drawn stem: the part outside the axes box is hidden point by point (axlim_clip).
STEM_POINTS = 60
#: Sides of the polygon a tube's cross-section is drawn as.
TUBE_SIDES = 12
#: What :func:`draw_obstacles` tags its surfaces with (``Artist.get_gid``), to tell them from bodies.
OBSTACLE_GID = "obstacle"


def new_axes(figsize: tuple[float, float] = (7, 7)) -> tuple[Figure, Axes3D]:
    """A figure with one 3D axes, mm labels."""
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")
    label_axes_mm(ax)
    return fig, ax


def label_axes_mm(ax: Axes3D) -> None:
    """Label the three axes of a 3D panel in mm."""
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


def stem_points(top_z: ArrayLike, n: int = STEM_POINTS) -> np.ndarray:
    """Points along the stem from the base frame's origin up to height ``top_z`` (...,) mm: (..., n, 3)."""
    top = np.asarray(top_z, dtype=float)[..., None]
    pts = np.zeros(top.shape[:-1] + (n, 3))
    pts[..., 2] = top * np.linspace(0.0, 1.0, n)
    return pts


def draw_stem(ax: Axes3D, top_z: float, alpha: float = 1.0) -> Line3D:
    """Draw the rigid stem up to ``top_z`` mm, clipped to the axes box; returns its line.

    A 3D line is not clipped to the box, and the stem starts at z = 0, far
    below a view framed on the robot: it would run through the axis labels.
    ``axlim_clip`` hides the points outside the box, so the stem is drawn as
    many points.
    """
    pts = stem_points(top_z)
    return ax.plot(*pts.T, color=palette.STEM, lw=3, alpha=alpha, axlim_clip=True)[0]


def draw_robot(ax: Axes3D, robot: Robot, q: ArrayLike, color: str | tuple[float, ...] = "C0",
               label: str | None = None, alpha: float = 1.0, points_per_segment: int = 25) -> None:
    """Draw the stem, both segments, link and tip of configuration q (5,)."""
    q = np.asarray(q, dtype=float)
    s = np.linspace(0.0, robot.total_length, 4 * points_per_segment)
    pts = robot.body_points(q, s)
    draw_stem(ax, robot.base_length + q[4], alpha)
    ax.plot(*pts.T, color=color, lw=max(2.0, robot.outer_diameter / 3), alpha=alpha, label=label)
    ends = robot.body_points(q, [robot.segment1_length, robot.mid_arc_length, robot.total_length])
    ax.scatter(*ends.T, color=color, s=12, alpha=alpha)


def tube_surface(points: ArrayLike, radius: float, sides: int = TUBE_SIDES) -> np.ndarray:
    """The surface of a tube of ``radius`` mm around a polyline ``points`` (n, 3), n >= 2.

    Returns the grid ``(3, n, sides + 1)`` (x, y, z; along the line, around it) that
    ``plot_surface`` takes. The cross-sections turn with the line without twisting
    (each normal is the previous one made perpendicular to the new tangent).
    """
    p = np.asarray(points, dtype=float)
    tangent = np.gradient(p, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    seed = np.eye(3)[int(np.argmin(np.abs(tangent[0])))]  # the axis least along the first tangent
    normal = np.empty_like(p)
    normal[0] = np.cross(tangent[0], seed)
    normal[0] /= np.linalg.norm(normal[0])
    for i in range(1, len(p)):
        v = normal[i - 1] - np.dot(normal[i - 1], tangent[i]) * tangent[i]
        normal[i] = v / np.linalg.norm(v)
    binormal = np.cross(tangent, normal)
    phi = np.linspace(0.0, 2.0 * np.pi, sides + 1)
    ring = np.cos(phi)[None, :, None] * normal[:, None, :] + np.sin(phi)[None, :, None] * binormal[:, None, :]
    return np.moveaxis(p[:, None, :] + radius * ring, -1, 0)


def draw_body(ax: Axes3D, robot: Robot, q: ArrayLike, color: str | tuple[float, ...] = "C0",
              label: str | None = None, alpha: float = 1.0, points_per_segment: int = 25) -> None:
    """Draw configuration q (5,) at the body's size: the stem, and both segments as a tube of
    the robot's ``outer_diameter`` (so that a gap to an obstacle looks as large as it is)."""
    q = np.asarray(q, dtype=float)
    s = np.linspace(0.0, robot.total_length, 4 * points_per_segment)
    x, y, z = tube_surface(robot.body_points(q, s), 0.5 * robot.outer_diameter)
    draw_stem(ax, robot.base_length + q[4], alpha)
    ax.plot_surface(x, y, z, color=color, alpha=alpha, linewidth=0, shade=True, label=label)


def draw_frames(ax: Axes3D, robot: Robot, q: ArrayLike, scale: float = 15.0) -> None:
    """Draw the base, segment-1 end and tip frames of q (5,) as RGB axes."""
    q = np.asarray(q, dtype=float)
    w = kin.configuration_to_uv(q)
    _, R1 = kin.arc(w[0], w[1], 1.0)
    frames = [
        (np.array([0.0, 0.0, robot.base_length + q[4]]), np.eye(3)),
        (robot.body_points(q, [robot.segment1_length])[0], R1),
        (robot.tip_position(q), robot.tip_rotation(q)),
    ]
    for origin, R in frames:
        for k, c in enumerate(("r", "g", "b")):
            ax.quiver(*origin, *(scale * R[:, k]), color=c, lw=1)


def draw_obstacles(ax: Axes3D, obstacles: Sequence[Obstacle], color: str = palette.OBSTACLE,
                   alpha: float = palette.OBSTACLE_OPACITY) -> list[Poly3DCollection]:
    """Draw obstacles of any shape as their surface triangles, at their positions; one collection each.

    An animation moves an obstacle by :func:`move_obstacle` on its collection.
    """
    out = []
    for ob in obstacles:
        mesh = ob.surface()
        v = mesh.vertices
        surface = ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=mesh.faces, color=color,
                                  alpha=alpha, linewidth=0)
        surface.set_gid(OBSTACLE_GID)
        out.append(surface)
    return out


def move_obstacle(drawn: Poly3DCollection, obstacle: Obstacle, offset: ArrayLike) -> None:
    """Move ``obstacle``'s drawing (from :func:`draw_obstacles`) by ``offset`` (3,) mm from its position.

    Only the triangles move: a translation keeps their normals, so the shading stays right.
    """
    mesh = obstacle.surface()
    drawn.set_verts(mesh.vertices[mesh.faces] + np.asarray(offset, dtype=float))


def obstacle_extent(obstacles: Sequence[Obstacle]) -> np.ndarray:
    """The corners of every obstacle's bounding box, shape (2 K, 3), mm (to frame a view)."""
    return np.concatenate([ob.bounds for ob in obstacles]) if len(obstacles) else np.zeros((0, 3))


def set_equal_aspect(ax: Axes3D, points: ArrayLike) -> None:
    """Equal mm per unit on all axes around ``points`` (n, 3)."""
    points = np.asarray(points).reshape(-1, 3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(np.max(hi - lo) / 2, 1.0)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
