"""Whole-body clearance of capsule chains to obstacles of any shape.

The body is a chain of capsules of radius ``outer_diameter / 2`` around the
backbone polyline. Its gap to an obstacle is the smallest gap of its
capsules (:mod:`tdcr_planner.world.obstacles` defines it for every shape: the exact
distance when apart, negative inside). Spheres take a vectorised closed form
(:func:`capsule_gaps`, :func:`capsule_clearance`); the other shapes are
measured exactly by coal (:meth:`ObstacleSet.clearance`, ``exact=True``) or,
for the planner's search, read from a signed-distance grid built once
(:class:`~tdcr_planner.world.sdf_grid.SDFGrid`, ``exact=False``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from .obstacles import Obstacle, Sphere
from .sdf_grid import DEFAULT_RESOLUTION_MM, SDFGrid

__all__ = ["Clearance", "ObstacleSet", "capsule_clearance", "capsule_gaps", "segment_distances",
           "FLAT_RADIUS_MM"]

#: Radius of the sphere the refiner puts tangent to a non-spherical obstacle at its nearest point
#: (a locally flat obstacle over the horizon's motions of a few mm), mm.
FLAT_RADIUS_MM = 1000.0


@dataclass
class Clearance:
    """Whole-body clearance of a batch of backbones to every obstacle.

    Attributes
    ----------
    per_obstacle : ndarray, shape (..., K)
        Gap between body surface and each obstacle's surface, mm.
    closest_point : ndarray, shape (..., K, 3)
        Backbone (centreline) point nearest each obstacle (for a sphere: nearest its centre), mm.
    closest_arc_length : ndarray, shape (..., K)
        Arc length of that point from the start of segment 1, mm (use it with
        ``robot.body_jacobian`` to move the point).
    normal : ndarray, shape (..., K, 3)
        Unit direction in which moving that point increases the gap fastest
        (away from the obstacle; the gap's gradient in the point).
    """

    per_obstacle: np.ndarray
    closest_point: np.ndarray
    closest_arc_length: np.ndarray
    normal: np.ndarray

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


def segment_distances(
    points: np.ndarray, centers: np.ndarray, n_obstacles: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Squared distance of every obstacle centre to every polyline segment, and its parameter t.

    Every term of ``|c - a - t ab|^2`` is a dot product with c, so one matrix
    product per term gives all obstacle-segment pairs at once (BLAS) instead
    of (..., K, n-1, 3) temporaries. Returns a, ab (..., n-1, 3) and t, dist2
    (..., n-1, K).
    """
    a, b = points[..., :-1, :], points[..., 1:, :]  # (..., n-1, 3)
    ab = b - a
    lead = a.shape[:-1]

    # v . c for every obstacle centre c, (..., n-1, K), as one 2-D product
    def dot_centers(v: np.ndarray) -> np.ndarray:
        return (v.reshape(-1, 3) @ centers.T).reshape(lead + (n_obstacles,))

    ab2 = np.einsum("...i,...i->...", ab, ab)[..., None]  # (..., n-1, 1)
    rel_ab = dot_centers(ab) - np.einsum("...i,...i->...", a, ab)[..., None]  # (c - a).ab
    rel2 = (np.einsum("...i,...i->...", a, a)[..., None] - 2.0 * dot_centers(a)
            + np.einsum("ki,ki->k", centers, centers))  # |c - a|^2
    t = np.clip(np.divide(rel_ab, ab2, out=np.zeros_like(rel_ab), where=ab2 > 0), 0.0, 1.0)
    dist2 = np.maximum(rel2 - 2.0 * t * rel_ab + t * t * ab2, 0.0)
    return a, ab, t, dist2


def capsule_gaps(points: ArrayLike, centers: ArrayLike, radii: ArrayLike, body_radius: float) -> np.ndarray:
    """Only the gaps of :func:`capsule_clearance`, shape (..., K), mm (no closest points: faster)."""
    points = np.asarray(points, dtype=float)
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    dist2 = segment_distances(points, centers, len(radii))[3]
    return np.sqrt(dist2.min(axis=-2)) - body_radius - radii


def capsule_clearance(
    points: ArrayLike, arc_lengths: ArrayLike, centers: ArrayLike, radii: ArrayLike, body_radius: float
) -> Clearance:
    """Clearance of capsule chains to spheres, vectorised (the sphere fast path).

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
    lead, (n_seg, K) = dist2.shape[:-2], dist2.shape[-2:]
    # Nearest segment j per chain and obstacle, picked by flat indices over the chains (B = prod(lead)):
    # take_along_axis costs more than the distances themselves on the loop's single chain.
    B = math.prod(lead)  # not -1 in the reshapes: K may be 0
    dist2, t = dist2.reshape(B, n_seg, K), t.reshape(B, n_seg, K)
    chain, k = np.arange(B)[:, None], np.arange(K)
    j = np.argmin(dist2, axis=1)  # (B, K)
    t_j = t[chain, j, k]  # (B, K)
    point = a.reshape(B, n_seg, 3)[chain, j] + t_j[..., None] * ab.reshape(B, n_seg, 3)[chain, j]
    d_min = np.sqrt(dist2[chain, j, k]).reshape(lead + (K,))
    t_min, j, point = t_j.reshape(lead + (K,)), j.reshape(lead + (K,)), point.reshape(lead + (K, 3))
    s = arc[j] + t_min * (arc[j + 1] - arc[j])
    away = point - centers
    normal = away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-12)
    return Clearance(d_min - body_radius - radii, point, s, normal)


class ObstacleSet:
    """The obstacles of a scene, in order, with the fast and the exact clearance queries.

    Parameters
    ----------
    obstacles : sequence of Obstacle
    resolution_mm : float
        Spacing of the signed-distance grid of the non-spherical obstacles.
    """

    def __init__(self, obstacles: Sequence[Obstacle], resolution_mm: float = DEFAULT_RESOLUTION_MM):
        self.obstacles = list(obstacles)
        self.resolution_mm = float(resolution_mm)
        is_sphere = np.array([isinstance(o, Sphere) for o in self.obstacles], dtype=bool)
        self.sphere_index = np.flatnonzero(is_sphere)
        self.other_index = np.flatnonzero(~is_sphere)
        spheres = [o for o in self.obstacles if isinstance(o, Sphere)]  # in sphere_index order
        self.centers = np.array([o.position for o in spheres]).reshape(-1, 3)
        self.radii = np.array([o.radius for o in spheres], dtype=float)

    def __len__(self) -> int:
        return len(self.obstacles)

    @property
    def all_spheres(self) -> bool:
        """Whether every obstacle is a sphere (then everything takes the closed form)."""
        return len(self.other_index) == 0

    @cached_property
    def grid(self) -> SDFGrid | None:
        """The signed-distance grid of the non-spherical obstacles (built on first use), or None."""
        if self.all_spheres:
            return None
        return SDFGrid([self.obstacles[i] for i in self.other_index], self.resolution_mm)

    def _other_grid(self) -> SDFGrid:
        grid = self.grid
        if grid is None:
            raise ValueError("the grid queries need a non-spherical obstacle")
        return grid

    @property
    def local_radii(self) -> np.ndarray:
        """Per obstacle (K,): its radius for a sphere, :data:`FLAT_RADIUS_MM` otherwise, mm."""
        out = np.full(len(self), FLAT_RADIUS_MM)
        out[self.sphere_index] = self.radii
        return out

    def point_gaps(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance of points (..., 3) to every obstacle, shape (..., K), mm."""
        p = np.asarray(points, float)
        out = np.empty(p.shape[:-1] + (len(self),))
        # the spheres at once (the loop asks every cycle), each other shape by its own sdf
        if len(self.sphere_index):
            out[..., self.sphere_index] = np.linalg.norm(p[..., None, :] - self.centers, axis=-1) - self.radii
        for k in self.other_index:
            out[..., k] = self.obstacles[k].sdf(p)
        return out

    def gaps(self, points: np.ndarray, body_radius: float, exact: bool = True) -> np.ndarray:
        """Gap of capsule chains around polylines (..., n, 3) to every obstacle, shape (..., K), mm.

        ``exact=False`` reads the non-spherical obstacles from :attr:`grid`,
        sampled along each chord at most two grid spacings apart, as the
        grid's value minus its error bound, each sample counted for the
        obstacle nearest it: the smallest over obstacles is at most the true
        smallest gap at the samples and within twice the bound of it (between
        samples it may be more by half their spacing); an obstacle nearest to
        no sample reads as the grid's band. For the search only.
        """
        points = np.asarray(points, float)
        out = np.empty(points.shape[:-2] + (len(self),))
        if len(self.sphere_index):
            out[..., self.sphere_index] = capsule_gaps(points, self.centers, self.radii, body_radius)
        if self.all_spheres:
            return out
        if exact:
            out[..., self.other_index] = self.clearance_of_others(points, None, body_radius)[0]
            return out
        grid = self._other_grid()
        a, b = points[..., :-1, :], points[..., 1:, :]
        longest = float(np.sqrt(np.max(np.einsum("...i,...i->...", b - a, b - a)))) if a.size else 0.0
        m = max(1, int(np.ceil(longest / (2.0 * grid.h))))
        frac = np.arange(m) / m
        sub = (a[..., None, :] + frac[:, None] * (b - a)[..., None, :]).reshape(points.shape[:-2] + (-1, 3))
        sub = np.concatenate([sub, points[..., -1:, :]], axis=-2)
        value, label = grid.query(sub)
        # The grid's lower bound at the samples: a search that keeps it clear keeps the truth clear
        # there, so that its plans pass the exact certificate as often as on spheres.
        value = value - grid.error_bound_mm
        for j, k in enumerate(self.other_index):
            out[..., k] = np.where(label == j, value, grid.band).min(axis=-1) - body_radius
        return out

    def keeps(self, points: np.ndarray, body_radius: float, clearance: float) -> np.ndarray:
        """Whether each capsule chain (..., n, 3) keeps at least ``clearance`` to every obstacle, (...).

        Exact; a chain the grid's proven lower bound already clears skips coal.
        """
        points = np.asarray(points, float)
        lead = points.shape[:-2]
        ok = np.ones(lead, dtype=bool)
        if len(self.sphere_index):
            ok &= capsule_gaps(points, self.centers, self.radii, body_radius).min(axis=-1) >= clearance
        if not self.all_spheres:
            lower = self.grid_chord_bounds(points)[0].min(axis=-1) - body_radius
            unsure = ok & (lower < clearance)
            if unsure.any():
                exact = self.clearance_of_others(points[unsure], None, body_radius)[0]
                ok[unsure] = exact.min(axis=-1) >= clearance
        return ok

    def grid_chord_bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid bounds of the non-spheres' axis signed distance to each chord of polylines (..., n, 3).

        Returns ``lower`` (..., n-1), a proven lower bound of ``min_k sd(chord, O_k)``
        *where it is >= 0* (every chord point is within half the chord of an end and the grid's
        signed distance is 1-Lipschitz; a negative value proves nothing about coal's penetration
        depth), the grid's nearest obstacle (..., n-1) as an index into :attr:`obstacles`, and an
        estimate (..., n-1) of that distance (the smaller end value).
        """
        grid = self._other_grid()
        value, label = grid.query(points)
        lb = grid.lower_bound(points)
        half = 0.5 * np.linalg.norm(np.diff(points, axis=-2), axis=-1)
        lower = np.minimum(lb[..., :-1], lb[..., 1:]) - half
        first = value[..., :-1] <= value[..., 1:]
        nearest = self.other_index[np.where(first, label[..., :-1], label[..., 1:])]
        return lower, nearest, np.minimum(value[..., :-1], value[..., 1:])

    def exact_axis_distances(self, a: np.ndarray, b: np.ndarray,
                             below: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance of axis segments a-b (m, 3) to each non-sphere, shape (m, K'), mm.

        Coal measures it exactly, except (with ``below`` (m,)) for a segment whose distance to a
        shape's bounding box is already at least ``below``: that lower bound is returned instead.
        The second array (m, K') says which entries are exact.
        """
        a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
        half = 0.5 * np.linalg.norm(b - a, axis=-1)
        out = np.empty((len(a), len(self.other_index)))
        exact = np.ones(out.shape, dtype=bool)
        for j, k in enumerate(self.other_index):
            ob = self.obstacles[k]
            if below is None:
                out[:, j] = ob.axis_distances(a, b)[0]
                continue
            lo, hi = ob.bounds
            box = np.minimum(_box_distance(a, lo, hi), _box_distance(b, lo, hi)) - half
            far = box >= below
            out[far, j], exact[far, j] = box[far], False
            if not far.all():
                out[~far, j] = ob.axis_distances(a[~far], b[~far])[0]
        return out, exact

    def clearance_of_others(self, points: np.ndarray, arc_lengths: np.ndarray | None,
                            body_radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact (coal) gaps, nearest backbone points, their arc lengths and normals, non-spheres only.

        Shapes (..., K'), (..., K', 3), (..., K') (NaN without ``arc_lengths``), (..., K', 3).
        """
        points = np.asarray(points, float)
        lead = points.shape[:-2]
        a, b = points[..., :-1, :], points[..., 1:, :]
        n_chords = points.shape[-2] - 1
        k_other = len(self.other_index)
        gap = np.empty(lead + (k_other,))
        point = np.empty(lead + (k_other, 3))
        arc = np.full(lead + (k_other,), np.nan)
        normal = np.empty(lead + (k_other, 3))
        a, b = a.reshape(-1, n_chords, 3), b.reshape(-1, n_chords, 3)
        rows = np.arange(len(a))
        half = 0.5 * np.linalg.norm(b - a, axis=-1)
        for j, k in enumerate(self.other_index):
            sd, on_axis, nrm = self._nearest_chords(self.obstacles[k], a, b, half, rows)
            sd = sd.reshape(lead + (n_chords,))
            c = np.argmin(sd, axis=-1)
            gap[..., j] = np.take_along_axis(sd, c[..., None], axis=-1)[..., 0] - body_radius
            on_axis = on_axis.reshape(lead + (n_chords, 3))
            point[..., j, :] = np.take_along_axis(on_axis, c[..., None, None], axis=-2)[..., 0, :]
            normal[..., j, :] = np.take_along_axis(nrm.reshape(lead + (n_chords, 3)), c[..., None, None],
                                                   axis=-2)[..., 0, :]
            if arc_lengths is not None:
                s = np.asarray(arc_lengths, float)
                pa = np.take_along_axis(points[..., :-1, :], c[..., None, None], axis=-2)[..., 0, :]
                ds = s[c + 1] - s[c]
                chord = np.take_along_axis(np.linalg.norm(np.diff(points, axis=-2), axis=-1), c[..., None],
                                           axis=-1)[..., 0]
                frac = np.linalg.norm(point[..., j, :] - pa, axis=-1) / np.maximum(chord, 1e-12)
                arc[..., j] = s[c] + np.clip(frac, 0.0, 1.0) * ds
        return gap, point, arc, normal

    @staticmethod
    def _nearest_chords(ob: Obstacle, a: np.ndarray, b: np.ndarray, half: np.ndarray,
                        rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coal's distance, nearest axis point and normal for the chords a-b (B, C, 3) that can hold
        each chain's minimum; +inf for the others (farther from the shape's bounding box than the
        distance of the chord nearest that box, which coal measures first)."""
        lo, hi = ob.bounds
        bound = np.minimum(_box_distance(a, lo, hi), _box_distance(b, lo, hi)) - half  # (B, C)
        sd = np.full(bound.shape, np.inf)
        on_axis = np.zeros(bound.shape + (3,))
        normal = np.zeros(bound.shape + (3,))

        def measure(i: np.ndarray, c: np.ndarray) -> None:
            sd[i, c], on_axis[i, c], normal[i, c] = ob.axis_distances(a[i, c], b[i, c])

        first = np.argmin(bound, axis=1)
        measure(rows, first)
        rest = bound < sd[rows, first][:, None]
        rest[rows, first] = False
        if rest.any():
            measure(*np.nonzero(rest))
        return sd, on_axis, normal

    def clearance(self, points: np.ndarray, arc_lengths: np.ndarray, body_radius: float) -> Clearance:
        """Exact clearance of backbone polylines (..., n, 3) at ``arc_lengths`` (n,) to every obstacle."""
        points = np.asarray(points, float)
        lead = points.shape[:-2]
        if self.all_spheres:
            return capsule_clearance(points, arc_lengths, self.centers, self.radii, body_radius)
        K = len(self)
        out = Clearance(np.empty(lead + (K,)), np.empty(lead + (K, 3)), np.empty(lead + (K,)),
                        np.empty(lead + (K, 3)))
        if len(self.sphere_index):
            si = self.sphere_index
            c = capsule_clearance(points, arc_lengths, self.centers, self.radii, body_radius)
            out.per_obstacle[..., si] = c.per_obstacle
            out.closest_point[..., si, :] = c.closest_point
            out.closest_arc_length[..., si] = c.closest_arc_length
            out.normal[..., si, :] = c.normal
        gap, point, arc, normal = self.clearance_of_others(points, arc_lengths, body_radius)
        out.per_obstacle[..., self.other_index] = gap
        out.closest_point[..., self.other_index, :] = point
        out.closest_arc_length[..., self.other_index] = arc
        out.normal[..., self.other_index, :] = normal
        return out


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of points (..., 3) to the axis-aligned box [lo, hi] (0 inside), shape (...)."""
    return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
