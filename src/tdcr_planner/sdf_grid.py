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
most that much farther than the surface); mesh signs are exact (generalised
winding number near the surface, connectivity farther away: two neighbouring
nodes both farther than h/2 from the surface cannot have it between them).
Outside the widened box f is at least ``band`` (the box contains every point
within ``band`` of the obstacles), which is all the planner needs there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .obstacles import Mesh, Obstacle, winding_number

__all__ = ["SDFGrid", "DEFAULT_RESOLUTION_MM", "DEFAULT_BAND_MM"]

#: Default lattice spacing h, mm (error bound (sqrt 3 / 2) h = 1.73 mm for primitives).
DEFAULT_RESOLUTION_MM = 2.0
#: Default widening of the obstacles' bounding box, mm.
DEFAULT_BAND_MM = 20.0


class SDFGrid:
    """Trilinear signed-distance grid of ``obstacles`` (module docstring).

    Parameters
    ----------
    obstacles : sequence of Obstacle
    resolution_mm : float
        Lattice spacing h, mm.
    band_mm : float
        Widening of the bounding box, mm.

    Attributes
    ----------
    error_bound_mm : float
        Proven bound of ``|query(x) - f(x)|`` inside the box, mm.
    """

    def __init__(self, obstacles: Sequence[Obstacle], resolution_mm: float = DEFAULT_RESOLUTION_MM,
                 band_mm: float = DEFAULT_BAND_MM):
        if not obstacles:
            raise ValueError("an SDF grid needs at least one obstacle")
        h = float(resolution_mm)
        self.h, self.band = h, float(band_mm)
        lo = np.min([o.bounds[0] for o in obstacles], axis=0) - self.band
        hi = np.max([o.bounds[1] for o in obstacles], axis=0) + self.band
        self.shape = tuple(int(n) for n in np.ceil((hi - lo) / h).astype(int) + 1)
        self.origin = lo
        axes = [lo[d] + h * np.arange(self.shape[d]) for d in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        values = np.full(len(nodes), np.inf)
        label = np.zeros(len(nodes), dtype=np.int32)
        node_error = 0.0
        for j, ob in enumerate(obstacles):
            if isinstance(ob, Mesh):
                d = _mesh_node_sdf(ob, nodes, self.shape, h)
                node_error = max(node_error, 0.25 * h)
            else:
                d = ob.sdf(nodes)
            better = d < values
            values[better], label[better] = d[better], j
        self.values = values.reshape(self.shape)
        self.label = label.reshape(self.shape)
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
        inside = np.all((p >= self.origin) & (p <= self.origin + self.h * (np.array(self.shape) - 1)), axis=-1)
        return np.where(inside, value - self.error_bound_mm, self.band)


def _mesh_node_sdf(mesh: Mesh, nodes: np.ndarray, shape: tuple[int, ...], h: float) -> np.ndarray:
    """Signed distance of grid nodes (n, 3) to a mesh: unsigned from surface samples, sign exact."""
    tri = mesh.surface().triangles  # (F, 3, 3), scene frame
    samples = _surface_samples(tri, 0.25 * h)
    dist, _ = cKDTree(samples).query(nodes)
    local_tri = mesh._local_triangles
    # Within h/2 of the surface (true distance >= sample distance - h/4) the sign comes from the
    # winding number; farther out, connected far nodes share a side, read from one node each.
    near = dist <= 0.75 * h
    sign = np.ones(len(nodes))
    if near.any():
        local = (nodes[near] - mesh.position) @ mesh.rotation
        sign[near] = np.where(winding_number(local, local_tri) > 0.5, -1.0, 1.0)
    comp, n_comp = ndimage.label(~near.reshape(shape))
    comp = comp.ravel()
    first = np.full(n_comp + 1, -1, dtype=np.int64)
    order = np.flatnonzero(comp)
    first[comp[order[::-1]]] = order[::-1]  # the first node of each component
    reps = first[1:]
    if len(reps):
        local = (nodes[reps] - mesh.position) @ mesh.rotation
        comp_sign = np.where(winding_number(local, local_tri) > 0.5, -1.0, 1.0)
        far = comp > 0
        sign[far] = comp_sign[comp[far] - 1]
    return sign * dist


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
