"""A signed-distance grid of a set of obstacles: built once, queried vectorised, with a proven error bound.

The grid samples ``f(x) = min_j sd_j(x)``, the signed distance of a point to
the nearest obstacle (negative inside), at the nodes of a regular lattice of
spacing h over the obstacles' bounding box widened by ``band`` mm, and
interpolates it trilinearly; it also stores which obstacle is nearest at each
node. Error bound: f is 1-Lipschitz (each sd_j is a signed distance function,
a minimum of them too), and a trilinear interpolant is a convex combination
of the 8 corner values with weights w_i, so

    |interp(x) - f(x)| <= sum_i w_i |f(c_i) - f(x)| + e_node
                       <= sum_i w_i |c_i - x| + e_node
                       <= sqrt(sum_i w_i |c_i - x|^2) + e_node      (Jensen)
                        = h sqrt(sum_d t_d (1 - t_d)) + e_node <= (sqrt(3) / 2) h + e_node,

with t_d the position in the cell along axis d and e_node the error of the
node values: 0 for the primitives (their closed-form signed distances) and,
for meshes, the diameter ``h / 4`` of the surface samples the unsigned
distance is taken from (every surface point lies in a sample triangle of at
most that diameter, each sample on the surface: the nearest sample is at
most that much farther than the surface); mesh signs are exact (ray parity
along the lattice's x lines) but for nodes within 1e-6 h of the surface.
The grid holds ``min(f, band)`` (also 1-Lipschitz, so the bound holds for
it): nothing farther than ``band`` matters to the planner, and outside the
widened box f is at least ``band`` (the box contains every point within
``band`` of the obstacles). A value below ``band - error_bound_mm`` is
within the bound of f itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..io.ranges import GRID_NODES_MAX

if TYPE_CHECKING:
    import trimesh  # loaded only with a mesh shape

__all__ = ["SDFGrid", "DEFAULT_RESOLUTION_MM", "DEFAULT_BAND_MM", "GRID_NODES_MAX"]

class GridShape(Protocol):
    """What the grid needs of a shape (:class:`tdcr_planner.world.obstacles.Obstacle` has it)."""

    kind: str

    @property
    def bounds(self) -> np.ndarray: ...  # (2, 3) axis-aligned box, mm

    def sdf(self, points: np.ndarray) -> np.ndarray: ...  # exact signed distance, (...,)

    def surface(self) -> trimesh.Trimesh: ...  # in the scene frame


#: Default lattice spacing h, mm (error bound (sqrt 3 / 2) h = 1.73 mm for primitives).
DEFAULT_RESOLUTION_MM = 2.0
#: Default widening of the obstacles' bounding box, mm.
DEFAULT_BAND_MM = 12.0


class SDFGrid:
    """Trilinear signed-distance grid of ``obstacles`` (module docstring).

    Parameters
    ----------
    obstacles : sequence of Obstacle (any :class:`GridShape`)
    resolution_mm : float
        Lattice spacing h, mm.
    band_mm : float
        Widening of the bounding box, mm.

    Attributes
    ----------
    error_bound_mm : float
        Proven bound of ``|query(x) - f(x)|`` inside the box, mm.
    """

    def __init__(self, obstacles: Sequence[GridShape], resolution_mm: float = DEFAULT_RESOLUTION_MM,
                 band_mm: float = DEFAULT_BAND_MM):
        if not obstacles:
            raise ValueError("an SDF grid needs at least one obstacle")
        h = float(resolution_mm)
        self.h, self.band = h, float(band_mm)
        lo = np.min([o.bounds[0] for o in obstacles], axis=0) - self.band
        hi = np.max([o.bounds[1] for o in obstacles], axis=0) + self.band
        self.shape = tuple(int(n) for n in np.ceil((hi - lo) / h).astype(int) + 1)
        if math.prod(self.shape) > GRID_NODES_MAX:
            span = np.round(hi - lo - 2 * self.band).tolist()
            raise InputError(f"the non-spherical obstacles span {span} mm: their signed-distance "
                             f"grid (spacing {h:g} mm) would have {math.prod(self.shape):.3g} nodes, "
                             f"more than {GRID_NODES_MAX} ({GRID_NODES_MAX * 12 >> 20} MiB): keep "
                             "obstacles near the robot")
        self.origin = lo
        values = np.full(self.shape, self.band)
        label = np.zeros(self.shape, dtype=np.int32)
        node_error = 0.0
        for j, ob in enumerate(obstacles):
            # Only the nodes within band of the obstacle's box can be nearer than band to it.
            i0 = np.maximum(np.floor((ob.bounds[0] - self.band - lo) / h).astype(int), 0)
            i1 = np.minimum(np.ceil((ob.bounds[1] + self.band - lo) / h).astype(int) + 1, self.shape)
            block = tuple(slice(a, b) for a, b in zip(i0, i1, strict=True))
            sub_shape = tuple(int(n) for n in i1 - i0)
            axes = [lo[d] + h * np.arange(i0[d], i1[d]) for d in range(3)]
            nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            if ob.kind == "mesh":  # a mesh's exact distance is one coal call a point: too slow here
                d = _mesh_node_sdf(ob, nodes, sub_shape, h, self.band)
                node_error = max(node_error, (0.25 + 2e-6) * h)
            else:
                d = np.minimum(ob.sdf(nodes), self.band)
            d = d.reshape(sub_shape)
            better = d < values[block]
            values[block] = np.where(better, d, values[block])
            label[block] = np.where(better, j, label[block])
        self.values, self.label = values, label
        self.error_bound_mm = 0.5 * math.sqrt(3.0) * h + node_error

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated signed distance (...) mm and nearest obstacle index (...) of points (..., 3).

        Inside the box the value is within :attr:`error_bound_mm` of the
        truth; outside it is the value at the nearest box point plus the
        distance to it (the truth there is at least ``band_mm``).
        """
        p = np.asarray(points, float)
        lead = p.shape[:-1]
        p = p.reshape(-1, 3)
        u = (p - self.origin) / self.h
        top = np.array(self.shape) - 1
        uc = np.clip(u, 0.0, top)
        outside = np.linalg.norm((u - uc) * self.h, axis=-1)
        i0 = np.minimum(np.floor(uc).astype(np.int64), top - 1)
        t = uc - i0
        flat = self.values.ravel()
        sy, sz = self.shape[1] * self.shape[2], self.shape[2]
        base = i0[:, 0] * sy + i0[:, 1] * sz + i0[:, 2]
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        c00 = flat[base] * (1 - tz) + flat[base + 1] * tz
        c01 = flat[base + sz] * (1 - tz) + flat[base + sz + 1] * tz
        c10 = flat[base + sy] * (1 - tz) + flat[base + sy + 1] * tz
        c11 = flat[base + sy + sz] * (1 - tz) + flat[base + sy + sz + 1] * tz
        value = (c00 * (1 - ty) + c01 * ty) * (1 - tx) + (c10 * (1 - ty) + c11 * ty) * tx + outside
        nearest = np.rint(uc).astype(np.int64)
        label = self.label.ravel()[nearest[:, 0] * sy + nearest[:, 1] * sz + nearest[:, 2]]
        return value.reshape(lead), label.reshape(lead)

    def lower_bound(self, points: np.ndarray) -> np.ndarray:
        """A proven lower bound of the signed distance f at points (..., 3), mm."""
        value, _ = self.query(points)
        p = np.asarray(points, float)
        top = self.origin + self.h * (np.array(self.shape) - 1)
        inside = np.all((p >= self.origin) & (p <= top), axis=-1)
        return np.where(inside, value - self.error_bound_mm, self.band)


def _mesh_node_sdf(mesh: GridShape, nodes: np.ndarray, shape: tuple[int, ...], h: float,
                   cap: float) -> np.ndarray:
    """``min(sd, cap)`` of grid nodes (n, 3) to a mesh: unsigned from surface samples, sign exact."""
    tri = mesh.surface().triangles  # (F, 3, 3), scene frame
    # Sliding-midpoint splits: several times faster on points that lie on a surface.
    tree = cKDTree(_surface_samples(tri, 0.25 * h), balanced_tree=False, compact_nodes=False)
    dist, _ = tree.query(nodes, distance_upper_bound=cap)
    inside = _scanline_inside(tri, nodes[0], h, shape).ravel()
    return np.minimum(np.where(inside, -1.0, 1.0) * np.minimum(dist, cap), cap)


def _scanline_inside(triangles: np.ndarray, origin: np.ndarray, h: float,
                     shape: tuple[int, ...]) -> np.ndarray:
    """Which lattice nodes (shape) lie inside a closed mesh (F, 3, 3): ray parity along x lines.

    Each line of nodes along x is crossed by the triangles whose (y, z) shadow contains it; a node
    is inside when an odd number of crossings lie below it. The lines are shifted by 1e-6 h in y
    and z so that none passes exactly through an edge or a vertex (only a node within that of the
    surface may take the wrong sign).
    """
    nx, ny, nz = shape
    shift = 1e-6 * h * np.array([0.6180339887, 0.4142135624])
    yz = (triangles[:, :, 1:] - origin[1:] - shift) / h  # (F, 3, 2) in line units
    lo = np.clip(np.ceil(yz.min(axis=1)).astype(np.int64), 0, [ny - 1, nz - 1])
    hi = np.clip(np.floor(yz.max(axis=1)).astype(np.int64), -1, [ny - 1, nz - 1])
    cnt = np.maximum(hi - lo + 1, 0)  # (F, 2) lines per triangle along y and z
    per = cnt[:, 0] * cnt[:, 1]
    f = np.repeat(np.arange(len(triangles)), per)
    r = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    j = lo[f, 0] + r // np.maximum(cnt[f, 1], 1)
    k = lo[f, 1] + r % np.maximum(cnt[f, 1], 1)
    q = np.stack([j, k], axis=-1).astype(float)
    a, b, c = yz[f, 0], yz[f, 1], yz[f, 2]

    def cross(u, v):
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    area = cross(b - a, c - a)
    area = np.where(area == 0, np.nan, area)  # a triangle edge-on to the lines crosses none
    with np.errstate(invalid="ignore"):
        u = cross(b - q, c - q) / area
        v = cross(c - q, a - q) / area
        w = 1.0 - u - v
        hit = (u >= 0) & (v >= 0) & (w >= 0)
    x = (u * triangles[f, 0, 0] + v * triangles[f, 1, 0] + w * triangles[f, 2, 0])[hit]
    first_above = np.clip(np.ceil((x - origin[0]) / h).astype(np.int64), 0, nx)
    counts = np.zeros((nx + 1, ny, nz), dtype=np.int64)
    np.add.at(counts, (first_above, j[hit], k[hit]), 1)
    return (np.cumsum(counts, axis=0)[:nx] % 2).astype(bool)


def _surface_samples(triangles: np.ndarray, spacing: float) -> np.ndarray:
    """Points on every triangle (F, 3, 3) such that each sub-triangle's edges are at most ``spacing``."""
    edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=-1).max(axis=1)
    per_edge = np.maximum(1, np.ceil(edges / spacing).astype(int))
    out = [triangles.reshape(-1, 3)]
    for n in np.unique(per_edge):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        bary = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=-1) / n  # (S, 3)
        sel = triangles[per_edge == n]
        out.append(np.einsum("sk,fkc->fsc", bary, sel).reshape(-1, 3))
    return np.concatenate(out)
