"""The planning cost (paper eq. 17-21) and the key-frame encoding the optimisers search.

``g = f_L + w_eta f_eta + w_a sum_i g_a(i) + sum_j P_j``:

* ``f_L`` (eq. 17) :func:`path_length_term`: tip path length of the dense sequence.
* ``f_eta`` (eq. 18-19) :func:`uniformity_term`: ``sigma/mu`` of the distances
  between consecutive key frames' mid positions plus the same for the tips.
* ``g_a`` (eq. 20) :func:`turning_term`: sum of the angles (rad) between
  consecutive segments of the key frames' mid-position polyline.
* ``P_j`` (eq. 21) :func:`collision_penalty`. The paper's sum runs to
  N_obs, so it is read as **one penalty P per obstacle** that the dense
  sequence comes within the clearance of (gap <= epsilon, i.e.
  rho <= R_obs + d/2 + epsilon); several colliding configurations near the
  same obstacle cost P once. ``per="configuration"`` instead charges P for
  every (configuration, obstacle) pair in violation. The capsule chain of
  the cost is widened by the chord sagitta of its coarse backbone sampling,
  so its gap never overestimates the true one.
* Beyond the paper (the default preset): a *graded* penalty adds
  ``w_depth`` per mm of the deepest violation of each obstacle
  (:attr:`CostWeights.depth`), so that among colliding sequences the search
  prefers the shallower ones and finds its way out (the binary P is flat
  inside a violation); ``w_kappa`` times the spread of the dense tip path's
  curvature (:func:`tip_curvature_spread`, :attr:`CostWeights.curvature`)
  rewards the smooth paths the paper's gamma metric measures; and the
  search may demand a margin above epsilon
  (``margin_mm``) so that the motion *between* the dense samples, which the
  certificate judges (:mod:`~tdcr_planner.planning.certify`), keeps epsilon.

Joint limits are hard bounds of the search box, not penalties.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from .metrics import discrete_curvature
from .trajectory import DEFAULT_KEY_FRAMES, DEFAULT_SAMPLES, GoalFrames, MidTipTable, Trajectory, continuise

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["CostWeights", "CostTerms", "PlanningProblem", "path_length_term", "uniformity_term",
           "turning_term", "collision_penalty", "tip_curvature_spread"]

@dataclass(frozen=True)
class CostWeights:
    """Weights of eq. (20) and the penalty of eq. (21); defaults are the paper's Table 1.

    ``depth`` (per mm, 0 in the paper) grades the penalty by the depth of each
    obstacle's deepest violation (:func:`collision_penalty`); ``curvature``
    (mm, 0 in the paper) weighs :func:`tip_curvature_spread`.
    """

    eta: float = 10.0
    angle: float = 5.0
    penalty: float = 50.0
    depth: float = 0.0
    curvature: float = 0.0


def path_length_term(tip_path: ArrayLike) -> np.ndarray:
    """f_L (eq. 17): polyline length of tip paths (..., M, 3) -> (...), mm."""
    return np.linalg.norm(np.diff(np.asarray(tip_path, float), axis=-2), axis=-1).sum(axis=-1)


def _spread(points: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(np.diff(points, axis=-2), axis=-1)  # (..., N-1)
    mu = d.mean(axis=-1)
    sigma = d.std(axis=-1)  # population std: eq. (19) divides by N - 1 distances
    return np.divide(sigma, mu, out=np.zeros_like(mu), where=mu > 0)


def uniformity_term(mid_keys: ArrayLike, tip_keys: ArrayLike) -> np.ndarray:
    """f_eta (eq. 18-19): ``sigma_1/mu_1 + sigma_2/mu_2`` of key-frame spacing, (..., N, 3) -> (...).

    Key frames that all coincide (mu = 0) contribute 0.
    """
    return _spread(np.asarray(mid_keys, float)) + _spread(np.asarray(tip_keys, float))


def turning_term(mid_keys: ArrayLike) -> np.ndarray:
    """Sum of g_a (eq. 20): turning angles (rad) of the key frames' mid polyline, (..., N, 3) -> (...).

    The angle at key frame i+1 is between ``m_{i+1} - m_i`` and ``m_{i+2} - m_{i+1}``;
    a zero-length segment turns by 0.
    """
    d = np.diff(np.asarray(mid_keys, float), axis=-2)
    a, b = d[..., :-1, :], d[..., 1:, :]
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.einsum("...i,...i->...", a, b)
    return np.arctan2(cross, dot).sum(axis=-1)  # atan2 is exact near 0 and pi, unlike arccos


def tip_curvature_spread(tip_path: ArrayLike) -> np.ndarray:
    """Std of the Menger curvature of consecutive dense tip positions, (..., M, 3) -> (...), 1/mm.

    The cheap in-search counterpart of the gamma metric (eq. 44), which
    resamples a spline first.
    """
    return discrete_curvature(tip_path).std(axis=-1)


def collision_penalty(gaps: ArrayLike, clearance: float, penalty: float, per: str = "obstacle",
                      depth: float = 0.0) -> np.ndarray:
    """Sum of P_i (eq. 21) over a dense sequence, optionally graded by depth.

    Parameters
    ----------
    gaps : array_like, shape (..., M, K)
        Body-surface to obstacle-surface gap of each configuration and obstacle, mm.
    clearance : float
        epsilon, mm; a gap <= epsilon is a violation.
    penalty : float
        P.
    per : {"obstacle", "configuration"}
        P once per violated obstacle (default), or per violating (configuration, obstacle).
    depth : float
        Added per mm of ``clearance - gap`` at each obstacle's deepest
        violation (0: the paper's binary penalty).

    Returns
    -------
    ndarray, shape (...)
    """
    gaps = np.asarray(gaps, float)
    hit = gaps <= clearance
    if per == "obstacle":
        out = penalty * hit.any(axis=-2).sum(axis=-1)
    elif per == "configuration":
        out = penalty * hit.sum(axis=(-2, -1))
    else:
        raise InputError(f"unknown penalty mode {per!r} (valid: 'obstacle', 'configuration')")
    if depth:
        out = out + depth * np.maximum(clearance - gaps.min(axis=-2), 0.0).sum(axis=-1)
    return out


@dataclass
class CostTerms:
    """Every term of the cost of a batch, each shape (...); ``total`` is eq. (20).

    ``min_gap`` is the smallest gap over the sequence and obstacles, mm.
    """

    length: np.ndarray
    uniformity: np.ndarray
    turning: np.ndarray
    collision: np.ndarray
    total: np.ndarray
    min_gap: np.ndarray


class PlanningProblem:
    """Key-frame encoding and cost of planning from a start configuration to a tip goal.

    Decision vector x (D,) with ``D = 5 (N - 2) + 3``: the N - 2 intermediate
    key frames as ``(theta1, phi1, theta2, phi2, z_T)`` each, then the goal
    key frame's segment-1 genes ``(theta1, phi1, z_T hint)``. The first key
    frame is the start configuration. The goal frame is decoded by
    :class:`GoalFrames`: segment 2 and z_T solved so that the tip is on the
    goal (the z_T root nearest the hint), or, when that segment 1 cannot
    reach the goal, the nearest sampled goal configuration. Every decoded
    sequence therefore ends on the goal.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        Obstacles and clearance.
    start_configuration : array_like (5,)
    goal : array_like (3,)
        Tip goal, mm.
    goal_configuration : array_like (5,), optional
        A configuration reaching the goal, added to the goal-frame table.
    key_frames : int
        N, including start and goal frames (>= 3).
    samples : int
        M, dense configurations per sequence.
    weights : CostWeights
    penalty_per : {"obstacle", "configuration"}
        How P is summed (:func:`collision_penalty`).
    points_per_segment : int
        Backbone points per segment for the clearance inside the cost.
    margin_mm : float
        Gap demanded above the scene's clearance at the dense samples, mm (0:
        the paper).
    """

    def __init__(self, robot: Robot, scene: Scene, start_configuration: ArrayLike, goal: ArrayLike, *,
                 goal_configuration: ArrayLike | None = None,
                 key_frames: int = DEFAULT_KEY_FRAMES,
                 samples: int = DEFAULT_SAMPLES, weights: CostWeights = CostWeights(),
                 penalty_per: str = "obstacle", points_per_segment: int = 5, margin_mm: float = 0.0) -> None:
        if key_frames < 3:
            raise InputError(f"key_frames must be >= 3 (start, goal and one free frame), got {key_frames}")
        if samples < key_frames:
            raise InputError(f"samples must be >= key_frames ({key_frames}), got {samples}")
        if penalty_per not in ("obstacle", "configuration"):
            raise InputError(f"unknown penalty mode {penalty_per!r} (valid: 'obstacle', 'configuration')")
        self.robot, self.scene = robot, scene
        self.start = np.asarray(start_configuration, float).reshape(5)
        self.goal = np.asarray(goal, float).reshape(3)
        self.n_key, self.samples, self.weights = int(key_frames), int(samples), weights
        self.penalty_per = penalty_per
        if not margin_mm >= 0:
            raise InputError(f"margin_mm must be >= 0, got {margin_mm}")
        #: Gap the cost demands at the samples: the scene's clearance plus the search margin, mm.
        self.search_clearance = float(scene.clearance) + float(margin_mm)
        #: (cost, x) of the best evaluated vector without collision penalty, or None (see __call__).
        self.best_feasible: tuple[float, np.ndarray] | None = None
        self.table = MidTipTable(robot)
        self.goal_frames = GoalFrames(self.table, self.goal, fallback=goal_configuration)
        self._arc = robot.backbone_arc_lengths(points_per_segment)
        # The chords between backbone samples cut inside the arcs by at most the sagitta of the
        # sharpest allowed bend: widening the capsules by it makes the sampled gap a lower bound.
        chord_angle = robot.bend_max / (points_per_segment - 1)
        sagitta = max(robot.segment1_length, robot.segment2_length) / robot.bend_max \
            * (1.0 - np.cos(0.5 * chord_angle))
        self._body_radius = 0.5 * robot.outer_diameter + sagitta
        free = self.n_key - 2
        lo = np.tile([0.0, -np.pi, 0.0, -np.pi, robot.z_min], free).tolist() + [0.0, -np.pi, robot.z_min]
        hi = np.tile([robot.bend_max, np.pi, robot.bend_max, np.pi, robot.z_max], free).tolist() \
            + [robot.bend_max, np.pi, robot.z_max]
        #: Search box, shape (D, 2).
        self.bounds = np.column_stack([lo, hi])
        #: Which variables are angles that wrap around (phi), shape (D,).
        self.periodic = np.zeros(self.dim, dtype=bool)
        self.periodic[[5 * i + k for i in range(free) for k in (1, 3)] + [5 * free + 1]] = True
        seg1 = [5 * i + k for i in range(free) for k in (0, 1, 4)] + [5 * free + k for k in range(3)]
        seg2 = [5 * i + k for i in range(free) for k in (2, 3)]
        #: Variable indices of the segment-1 (theta1, phi1, z_T) and segment-2 (theta2, phi2) genes.
        self.groups = (np.array(seg1), np.array(seg2))

    @property
    def dim(self) -> int:
        """D, the number of decision variables."""
        return 5 * (self.n_key - 2) + 3

    def decode(self, x: ArrayLike) -> np.ndarray:
        """Key frames (..., N, 5) of decision vectors (..., D)."""
        x = np.asarray(x, float)
        if x.shape[-1] != self.dim:
            raise InputError(f"decision vectors must have {self.dim} entries, got shape {x.shape}")
        batch = x.shape[:-1]
        free = self.n_key - 2
        keys = np.empty(batch + (self.n_key, 5))
        keys[..., 0, :] = self.start
        keys[..., 1:-1, :] = x[..., :5 * free].reshape(batch + (free, 5))
        # CoDE's segment-2 trials all carry the representative's goal genes: solve each distinct one once.
        g, inverse = np.unique(x[..., 5 * free:].reshape(-1, 3), axis=0, return_inverse=True)
        keys[..., -1, :] = self.goal_frames(g[:, 0], g[:, 1], g[:, 2])[inverse.ravel()].reshape(batch + (5,))
        return keys

    def trajectory(self, x: ArrayLike, exact: bool = False, samples: int | None = None) -> Trajectory:
        """Dense sequence of decision vectors (..., D); ``exact`` uses ``robot.inverse``."""
        return continuise(self.robot, self.decode(x), samples or self.samples, exact=exact, table=self.table)

    def terms_of(self, trajectory: Trajectory) -> CostTerms:
        """Every cost term of dense trajectories (batch (...))."""
        robot, w = self.robot, self.weights
        q = trajectory.configurations
        batch = q.shape[:-2]
        body = robot.body_points(q, self._arc)  # its last point is the tip (arc length = total length)
        length = path_length_term(body[..., -1, :])
        unif = uniformity_term(trajectory.key_mid, trajectory.key_tip)
        turn = turning_term(trajectory.key_mid)
        if self.scene.n_obstacles:
            # The search reads non-spherical obstacles from the scene's signed-distance grid (fast,
            # within its stated error); the certificate measures the plan exactly.
            gaps = self.scene.geometry.gaps(body, self._body_radius, exact=False)
            coll = collision_penalty(gaps, self.search_clearance, w.penalty, self.penalty_per, w.depth)
            min_gap = gaps.min(axis=(-2, -1))
        else:
            coll, min_gap = np.zeros(batch), np.full(batch, np.inf)
        total = length + w.eta * unif + w.angle * turn + coll
        if w.curvature:
            total = total + w.curvature * tip_curvature_spread(body[..., -1, :])
        return CostTerms(length, unif, turn, coll, total, min_gap)

    def terms(self, x: ArrayLike, exact: bool = False, samples: int | None = None) -> CostTerms:
        """Every cost term of decision vectors (..., D) (``samples`` overrides M)."""
        return self.terms_of(self.trajectory(x, exact, samples))

    def __call__(self, x: ArrayLike) -> np.ndarray:
        """Cost g (eq. 20) of decision vectors (..., D) -> (...): the optimisers' vectorised objective.

        Also keeps :attr:`best_feasible`, the lowest-cost vector evaluated so
        far whose sequence has no collision penalty: with P = 50 the
        optimiser may end on a short colliding sequence although it has seen
        a valid one.
        """
        x = np.asarray(x, float)
        t = self.terms(x)
        free = (t.collision == 0).ravel()
        if free.any():
            flat = np.where(free, t.total.ravel(), np.inf)
            k = int(np.argmin(flat))
            if self.best_feasible is None or flat[k] < self.best_feasible[0]:
                self.best_feasible = (float(flat[k]), x.reshape(-1, self.dim)[k].copy())
        return t.total
