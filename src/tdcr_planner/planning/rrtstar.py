"""W-Space RRT* baseline (Meng et al., the paper's ref. [10]) on OMPL's ``RRTstar``.

An adapter of the OMPL search driver (:mod:`~tdcr_planner.planning.ompl_driver`,
which :mod:`~tdcr_planner.planning.ompl_planners` shares to put OMPL's other
asymptotically optimal planners on the same workspace problem, with this
module's tip continuation and final plan); OMPL's camelCase stays inside them.

Design. OMPL plans over tip positions (a ``RealVectorStateSpace(3)`` box
around start and goal, clipped to the robot's reachable box) with the cost
``PathLengthOptimizationObjective`` (tip path length). The robot is redundant
(5 joints, 3 tip coordinates), so a tip position alone does not fix the body:
every tree node carries a configuration, kept in a dict keyed by the node's
coordinates, and a custom ``MotionValidator`` decides edges. For an edge
``s1 -> s2`` it takes ``s1``'s configuration and follows the straight tip
segment with resolved-rate (damped least-squares Jacobian) IK in steps of
``step_mm`` (:func:`track_tip_path`); the edge is valid when every step reaches
its tip target within the joint limits and every intermediate body keeps the
scene's clearance. The configuration reached at ``s2`` is stored for it.

OMPL's RRT* (with ``delayCC``, set explicitly) calls the validator in three
ways, told apart by ``s2``: an unknown ``s2`` is a new sample (extension from
its nearest node); ``s2`` equal to the newest node is the choice of a cheaper
parent (the last valid call wins, so its configuration replaces the stored
one); any other known ``s2`` is a rewire of an existing node. A rewire changes
the configuration a node's subtree was validated from, so it is accepted only
for a leaf or when the new configuration is within ``rewire_tolerance`` of the
stored one (weighted like the IK steps: rad, and z_T / ``ik.Z_WEIGHT_MM``).

Lengths scale with the robot: the defaults of ``range_mm``, ``step_mm``
and ``margin_mm`` (:data:`DEFAULTS`, for the default robot) are multiplied by
``robot.total_length / REFERENCE_LENGTH_MM`` (:func:`scaled_defaults`); the
goal threshold and the IK tolerance are accuracies and stay in mm.

A search that ends short of the goal gets one more chance (``goal_connect``,
on by default; the search then leaves it the budget's last
:data:`GOAL_CONNECT_SHARE`): a straight tip edge to the goal from one of the
tree nodes nearest to it, checked like any other edge (:func:`connect_to_goal`),
its continuation's redundancy resolved towards one of the goal's IK
solutions (the configuration-space goal region's) or, as the tree's, not at
all; OMPL's RRT* itself extends towards a goal sample from the nearest node
only, which a body pressed against an obstacle may block for good. A path
that still stops short says by how much. ``goal_connect=False`` is the
paper's RRT* (``reproduce table3`` runs it).

The final path's configuration sequence is recomputed independently: the
same continuation, from the start configuration, along the whole path at a
finer step and tighter tolerance, without stopping at a failure; the
:class:`~tdcr_planner.planning.plan.Plan` built from it certifies the
clearance of the continuous motion (:func:`~tdcr_planner.planning.certify.certify`).
A plan that misses the goal (OMPL found an approximate path only: "goal not
reached (X mm)"), whose continuation misses the path, or whose certified
clearance is below the scene's is reported (its
:attr:`~tdcr_planner.planning.plan.Plan.verdict` not valid, with the reason,
which plan files keep as ``info["valid"]`` and ``info["invalid_reason"]``),
never hidden.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, TypedDict

import numpy as np
from numpy.typing import ArrayLike
from ompl import geometric as og

from ..errors import InputError, UnreachableError
from ..model import kinematics as kin
from ..model.ik import UV_WEIGHTS, dls_step
from ..model.robot import Robot
from ..world.scene import Scene
from .cspace import goal_configurations
from .endpoints import endpoints, resolved_start
from .ompl_driver import (
    OMPLPlanner,
    RRTStarResult,
    SearchSettings,
    StateChecks,
    check_common_options,
    num_iterations,
    ompl_seed,
    run_search,
    set_log_level,
)
from .plan import Plan, Verdict

__all__ = ["RRTStarResult", "RRTStarDefaults", "TipTrack", "solve_rrtstar", "plan_rrtstar",
           "plan_from_result", "connect_to_goal", "track_tip_path", "workspace_bounds", "scaled_defaults",
           "default_lengths", "DEFAULTS", "SCALED_DEFAULTS", "REFERENCE_LENGTH_MM"]


class RRTStarDefaults(TypedDict):
    """The defaults of :func:`solve_rrtstar`'s options (:data:`DEFAULTS`, :func:`scaled_defaults`).

    ``time_budget_s`` s; ``range_mm`` (maximum edge length), ``goal_threshold_mm``,
    ``step_mm`` (IK continuation step of the edge checks), ``tol_mm`` (their tip
    tolerance) and ``margin_mm`` (growth of the sampling box), mm; ``goal_bias``
    a probability; ``rewire_tolerance`` weighted configuration change (rad);
    ``points_per_segment`` backbone samples of the edge collision checks; ``check_margin_mm``
    what their sampled bodies keep above the clearance, mm; ``goal_connect`` whether the tree is
    joined to the goal's IK at the end (the paper's RRT* is not).
    """

    time_budget_s: float
    range_mm: float
    goal_bias: float
    goal_threshold_mm: float
    step_mm: float
    tol_mm: float
    margin_mm: float
    rewire_tolerance: float
    points_per_segment: int
    check_margin_mm: float
    goal_connect: bool


#: Default settings of :func:`solve_rrtstar` for the default robot (mm, s); the lengths of
#: :data:`SCALED_DEFAULTS` scale with the robot (:func:`scaled_defaults`). Range and goal bias
#: were tuned on generated scenes (``benchmarks/README.md``); the paper's RRT* used 10 mm and 0.05,
#: and checked its edges' sampled bodies at the clearance itself (``check_margin_mm`` 0): between
#: samples the body comes closer, which the certificate of the continuous motion then refuses.
DEFAULTS: RRTStarDefaults = {
    "time_budget_s": 10.0, "range_mm": 20.0, "goal_bias": 0.2, "goal_threshold_mm": 0.5,
    "step_mm": 2.0, "tol_mm": 0.1, "margin_mm": 50.0, "rewire_tolerance": 0.05,
    "points_per_segment": 12, "check_margin_mm": 0.2, "goal_connect": True,
}
#: The defaults that are proportional to the robot's size (edge length, IK step, box margin).
SCALED_DEFAULTS: tuple[Literal["range_mm", "step_mm", "margin_mm"], ...] = ("range_mm", "step_mm",
                                                                           "margin_mm")
#: ``total_length`` of the default robot (``Robot.default()``, segment 1 to the tip end), mm: the
#: size :data:`DEFAULTS` were chosen for.
REFERENCE_LENGTH_MM = 165.0


def scaled_defaults(robot: Robot) -> RRTStarDefaults:
    """:data:`DEFAULTS` with the :data:`SCALED_DEFAULTS` lengths scaled to ``robot.total_length``.

    The ratio is exactly 1 for the default robot, whose values are
    :data:`DEFAULTS` to the bit (earlier results do not move).
    """
    scale = robot.total_length / REFERENCE_LENGTH_MM
    out = DEFAULTS.copy()
    for name in SCALED_DEFAULTS:
        out[name] = DEFAULTS[name] * scale
    return out


def default_lengths(robot: Robot, **given: float | None) -> list[float]:
    """The given lengths (names of :data:`SCALED_DEFAULTS`), a None replaced by its scaled default, mm."""
    d = scaled_defaults(robot)
    lengths: dict[str, float] = {name: d[name] for name in SCALED_DEFAULTS}
    return [lengths[name] if value is None else value for name, value in given.items()]


@dataclass
class TipTrack:
    """Result of :func:`track_tip_path`.

    Attributes
    ----------
    q : ndarray, shape (M, 5)
        Configuration at each dense target (the first is the start).
    targets : ndarray, shape (M, 3)
        Dense tip targets, mm.
    residual_mm : ndarray, shape (M,)
        Tip error at each target, mm.
    waypoint_index : ndarray of int, shape (K,)
        Index in the dense sequence of each input waypoint.
    success : bool
        Every target reached within the tolerance.
    message : str
    """

    q: np.ndarray
    targets: np.ndarray
    residual_mm: np.ndarray
    waypoint_index: np.ndarray
    success: bool
    message: str


def _densify(waypoints: np.ndarray, step_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Targets along the polyline at most ``step_mm`` apart (first point included) and waypoint indices."""
    out, index = [waypoints[:1]], [0]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step_mm - 1e-9)), 1)
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
        index.append(index[-1] + n)
    return np.concatenate(out), np.array(index)


#: Largest change of the reference configuration between two targets of a continuation resolved
#: ``toward`` a configuration (:func:`track_tip_path`), weighted rad: it bounds how far the body
#: moves between the configurations an edge check samples, not only the tip.
TOWARD_STEP = 0.02
def _reach(robot: Robot, w: np.ndarray, tip: tuple[np.ndarray, np.ndarray], target: np.ndarray,
           ref: np.ndarray | None, tol_mm: float, max_iter: int) -> tuple[np.ndarray, tuple, float]:
    """Damped least-squares steps from bending vectors ``w`` (5,) until the tip is within ``tol_mm``
    of ``target`` (3,), mm; with ``ref`` (5,) at least one, whose null-space part moves ``w`` to
    the configuration nearest to ``ref`` (in weighted bending vectors) among those reaching the
    target, to first order (``ref`` moves little between targets).

    ``tip`` is ``(points, jacobian)`` of :func:`~tdcr_planner.model.kinematics.body_jacobian_uv` at
    ``w``; returns the new ``w``, its ``tip`` and the tip error, mm.
    """
    geom = robot.geometry
    pts, J = tip
    for it in range(max_iter + 1):
        e = target - pts[0]
        err = float(np.sqrt(e @ e))
        if it == max_iter or (err <= tol_mm and (ref is None or it > 0)):
            break
        grad = None if ref is None else (w - ref) / UV_WEIGHTS
        dx = dls_step(robot, w, J[0], e, weight=UV_WEIGHTS, grad=grad, step=1.0)
        w = robot.clip_uv(w + dx * UV_WEIGHTS)
        pts, J = kin.body_jacobian_uv(geom, w, [geom.total_length])
    return w, (pts, J), err


def _references(w0: np.ndarray, toward: ArrayLike | None, targets: np.ndarray) -> list[np.ndarray | None]:
    """The reference bending vectors (5,) of each target: None without ``toward``, else the straight
    blend from ``w0`` to ``toward``'s by the targets' arc-length fraction along the polyline."""
    if toward is None:
        return [None] * len(targets)
    w1 = kin.configuration_to_uv(np.asarray(toward, dtype=float))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(targets, axis=0), axis=-1))])
    s = arc / arc[-1] if arc[-1] > 0 else np.ones(len(targets))
    return list(w0 + s[:, None] * (w1 - w0))


def track_tip_path(robot: Robot, q0: ArrayLike, waypoints: ArrayLike, *, step_mm: float = 1.0,
                   tol_mm: float = 0.01, accept_mm: float | None = None, max_iter: int = 6,
                   stop_on_failure: bool = False, toward: ArrayLike | None = None) -> TipTrack:
    """Jacobian IK continuation of ``q0`` along a tip polyline.

    The polyline is cut into targets at most ``step_mm`` apart; each is reached
    by damped least-squares steps (:func:`tdcr_planner.model.ik.dls_step`, columns
    weighted by ``UV_WEIGHTS``) in the bending vectors from the previous
    configuration (the minimum-norm, i.e. nearest, solution of the redundant
    robot), clipped to the joint limits (z_T frozen at an active bound).
    With ``toward`` the redundancy is resolved instead towards a reference
    that moves straight from ``q0`` to ``toward`` in bending vectors with the
    tip's progress along the polyline: at each target, the configuration
    reaching it nearest to the reference (null-space steps), which does not
    depend on the step; the targets are then also close enough for the
    reference to move at most :data:`TOWARD_STEP` between two. A ``toward``
    that reaches the polyline's end is where the continuation arrives.

    Parameters
    ----------
    robot : Robot
    q0 : array_like, shape (5,)
        Start configuration; its tip should be ``waypoints[0]``.
    waypoints : array_like, shape (K, 3)
        Tip polyline, mm.
    step_mm, tol_mm : float
        Target spacing and the tip error the Newton steps aim at, mm.
    accept_mm : float, optional
        Largest tip error at a target that still counts as reached, mm
        (default ``tol_mm``; larger where a joint limit stops the tip just short).
    max_iter : int
        Newton steps allowed per target.
    stop_on_failure : bool
        Return at the first target missed (the returned arrays end there).
    toward : array_like, shape (5,), optional
        Configuration the redundancy is resolved towards (above).

    Returns
    -------
    TipTrack
    """
    geom = robot.geometry
    waypoints = np.asarray(waypoints, dtype=float).reshape(-1, 3)
    if len(waypoints) == 0 or not step_mm > 0 or not tol_mm > 0:
        raise InputError(f"track_tip_path needs waypoints, step_mm > 0 and tol_mm > 0 (got "
                         f"{len(waypoints)} waypoints, step_mm={step_mm}, tol_mm={tol_mm})")
    accept_mm = tol_mm if accept_mm is None else max(accept_mm, tol_mm)
    w = robot.clip_uv(kin.configuration_to_uv(np.asarray(q0, dtype=float)))
    if toward is not None:  # the reference's largest change over the path sets the number of targets
        turn = float(np.max(np.abs(kin.configuration_to_uv(np.asarray(toward, float)) - w) / UV_WEIGHTS))
        length = float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=-1)))
        step_mm = min(step_mm, length / max(np.ceil(turn / TOWARD_STEP), 1.0)) if length > 0 else step_mm
    targets, index = _densify(waypoints, step_mm)
    refs = _references(w, toward, targets)
    tip = kin.body_jacobian_uv(geom, w, [geom.total_length])
    ws, res = np.empty((len(targets), 5)), np.empty(len(targets))
    first_miss = None
    for i, target in enumerate(targets):
        w, tip, err = _reach(robot, w, tip, target, refs[i], tol_mm, max_iter)
        ws[i], res[i] = w, err
        if err > accept_mm and first_miss is None:
            first_miss = i
            if stop_on_failure:
                ws, res, targets = ws[: i + 1], res[: i + 1], targets[: i + 1]
                break
    ok = first_miss is None
    message = "every target reached" if ok else (
        f"tip target {first_miss} of {index[-1] + 1} missed by {res[first_miss]:.3g} mm "
        "(joint limits or singular Jacobian)")
    return TipTrack(kin.uv_to_configuration(ws), targets, res, index, ok, message)


def workspace_bounds(robot: Robot, points: ArrayLike, margin_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampling box: the box around ``points`` (n, 3) grown by ``margin_mm``, clipped to the reachable box.

    The reachable box is the bounding box of the tips of a grid of
    configurations over the joint limits (7 bending angles, 12 azimuths per
    segment, both z_T bounds).
    """
    th = np.linspace(0.0, robot.bend_max, 7)
    ph = np.linspace(-np.pi, np.pi, 12, endpoint=False)
    grid = np.stack(np.meshgrid(th, ph, th, ph, [robot.z_min, robot.z_max], indexing="ij"), -1)
    tips = robot.tip_position(grid.reshape(-1, 5))
    if not margin_mm >= 0:  # one check for every OMPL method: they all build their box here
        raise InputError(f"margin_mm must be >= 0, got {margin_mm}")
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    lo = np.maximum(points.min(axis=0) - margin_mm, tips.min(axis=0))
    hi = np.minimum(points.max(axis=0) + margin_mm, tips.max(axis=0))
    return lo, hi


class _TreeConfigurations(StateChecks):
    """Configurations carried by the tree nodes and the edge checks that fill them."""

    def __init__(self, robot: Robot, scene: Scene, q_start: np.ndarray, opts: SearchSettings):
        self.robot, self.scene, self.opts = robot, scene, opts
        self.q: dict[tuple, np.ndarray] = {}
        self.parent: dict[tuple, tuple] = {}
        self.children: Counter = Counter()
        self.newest: tuple | None = None
        self.counters: Counter[str] = Counter()
        self.check_s = 0.0
        self.body_radius = 0.5 * robot.outer_diameter
        self.start_key = tuple(float(v) for v in robot.tip_position(q_start))
        self.q[self.start_key] = np.asarray(q_start, dtype=float)

    def configuration(self, key: tuple) -> np.ndarray:
        """The configuration node ``key`` carries (every solution waypoint is a tree node)."""
        return self.q[key]

    def state_valid(self, state: Any) -> bool:
        self.counters["state_checks"] += 1
        return self.tip_free(np.array([state[0], state[1], state[2]]))

    def _link(self, k1: tuple, k2: tuple, q2: np.ndarray) -> None:
        old = self.parent.get(k2)
        if old is not None:
            self.children[old] -= 1
        self.parent[k2] = k1
        self.children[k1] += 1
        self.q[k2] = q2

    def check_motion(self, s1: Any, s2: Any) -> bool:
        t0 = time.perf_counter()
        try:
            return self._check_motion((s1[0], s1[1], s1[2]), (s2[0], s2[1], s2[2]))
        finally:
            self.check_s += time.perf_counter() - t0

    def edge(self, q1: np.ndarray, p1: ArrayLike, p2: ArrayLike, toward: np.ndarray | None = None,
             margin_mm: float = 0.0) -> np.ndarray | None:
        """The configurations (n, 5) along the straight tip edge ``p1 -> p2`` (mm), tracked from ``q1``
        (resolved ``toward`` a configuration: :func:`track_tip_path`), or None when the continuation
        misses a step or a step's body breaks the clearance (plus ``margin_mm``, mm)."""
        o = self.opts
        track = track_tip_path(self.robot, q1, np.array([p1, p2]), step_mm=o["step_mm"], tol_mm=o["tol_mm"],
                               stop_on_failure=True, toward=toward)
        q = track.q[1:]
        self.counters["configurations_checked"] += len(q)
        if track.success and bool(np.all(self.scene.collision_free(self.robot, q, o["points_per_segment"],
                                                                   margin_mm))):
            return q
        return None

    def _check_motion(self, k1: tuple, k2: tuple) -> bool:
        c = self.counters
        c["motion_checks"] += 1
        q1 = self.q.get(k1)
        if q1 is None:  # OMPL only extends from tree nodes; counted so a violation would show
            c["unknown_parent"] += 1
            return False
        kind = "extend" if k2 not in self.q else ("parent" if k2 == self.newest else "rewire")
        c[kind] += 1
        # The other tree planners of .ompl_planners set no margin: they check at the clearance.
        margin = self.opts.get("check_margin_mm", 0.0)
        q = self.edge(q1, k1, k2, margin_mm=margin) if self.tip_free(np.array(k2)) else None
        ok = q is not None
        if q is not None and kind == "rewire" and self.children[k2] > 0:
            d = (kin.configuration_to_uv(q[-1]) - kin.configuration_to_uv(self.q[k2])) / UV_WEIGHTS
            ok = float(np.max(np.abs(d))) <= self.opts["rewire_tolerance"]
            if not ok:
                c["rewire_inconsistent"] += 1
        if q is None or not ok:
            c[f"{kind}_invalid"] += 1
            return False
        self._link(k1, k2, q[-1])
        if kind == "extend":
            self.newest = k2
        return True


def solve_rrtstar(robot: Robot, scene: Scene, *, rng: int | np.random.Generator | None = None,
                  time_budget_s: float = DEFAULTS["time_budget_s"],
                  range_mm: float | None = None, goal_bias: float = DEFAULTS["goal_bias"],
                  goal_threshold_mm: float = DEFAULTS["goal_threshold_mm"],
                  step_mm: float | None = None, tol_mm: float = DEFAULTS["tol_mm"],
                  margin_mm: float | None = None, rewire_tolerance: float = DEFAULTS["rewire_tolerance"],
                  goal_connect: bool = DEFAULTS["goal_connect"],
                  points_per_segment: int = DEFAULTS["points_per_segment"],
                  check_margin_mm: float = DEFAULTS["check_margin_mm"], max_iterations: int | None = None,
                  checkpoints: Sequence[float] = (), progress: Callable[[float, str], None] | None = None,
                  verbose: bool = False) -> RRTStarResult:
    """Plan the tip path from the scene's start to its goal with W-Space RRT* on OMPL.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        Obstacles, clearance, start and goal (see :meth:`Scene.endpoints`).
    rng : None, int or numpy.random.Generator
        Source of OMPL's seed (same seed and ``max_iterations``, same result).
    time_budget_s : float
        Wall time of this call, s, the set-up's start and goal IK included (as other methods'
        total times); RRT* keeps improving its path until it runs out.
    range_mm : float, optional
        RRT*'s maximum edge length, mm (20 mm for the default robot, scaled: :func:`scaled_defaults`).
    goal_bias : float
        Probability of sampling the goal.
    goal_threshold_mm : float
        Distance to the goal at which a path counts as exact, mm (not scaled).
    step_mm : float, optional
        IK continuation step of the edge checks, mm (default 2 mm, scaled); ``tol_mm`` their tip
        tolerance, mm (not scaled).
    margin_mm : float, optional
        Growth of the sampling box around start and goal, mm (default 50 mm, scaled).
    rewire_tolerance : float
        Largest weighted configuration change a rewire may make to a node with children.
    goal_connect : bool
        Join the goal by a straight tip edge when the tree stops short
        (:func:`connect_to_goal`); False: the paper's RRT* (``reproduce table3``).
    points_per_segment, check_margin_mm : int, float
        Backbone sampling of the edge collision checks; the clearance above the scene's their sampled
        bodies keep, mm (0: the paper's).
    max_iterations : int, optional
        Also stop after this many RRT* iterations (repeatable runs).
    checkpoints : sequence of float
        Times (s from the call, below the budget) at which the best path so far is also
        returned, in ``snapshots`` (one search serves several budgets).
    progress : callable, optional
        ``progress(fraction, text)``, about twice a second (``verbose``: keep OMPL's console log).

    Returns
    -------
    RRTStarResult
        No exact path is ``success=False``, not an exception; ``settings`` holds the resolved lengths.
    """
    t_call = time.perf_counter()
    range_mm, step_mm, margin_mm = default_lengths(robot, range_mm=range_mm, step_mm=step_mm,
                                                   margin_mm=margin_mm)
    check_common_options(time_budget_s, {"range_mm": range_mm, "step_mm": step_mm, "tol_mm": tol_mm,
                                         "goal_threshold_mm": goal_threshold_mm}, max_iterations)
    if not 0.0 <= goal_bias <= 1.0:
        raise InputError(f"goal_bias must be in [0, 1], got {goal_bias}")
    if not check_margin_mm >= 0.0:
        raise InputError(f"check_margin_mm must be >= 0, got {check_margin_mm}")
    q_start, goal = endpoints(robot, scene)
    seed = ompl_seed(rng)
    opts: SearchSettings = {"step_mm": step_mm, "tol_mm": tol_mm, "rewire_tolerance": rewire_tolerance,
                            "points_per_segment": points_per_segment, "goal_connect": bool(goal_connect),
                            "check_margin_mm": float(check_margin_mm)}
    tree = _TreeConfigurations(robot, scene, q_start, opts)
    lo, hi = workspace_bounds(robot, np.array([tree.start_key, goal]), margin_mm)
    settings = SearchSettings(planner="RRTstar", ompl_seed=seed, time_budget_s=float(time_budget_s),
                              range_mm=float(range_mm), goal_bias=float(goal_bias),
                              goal_threshold_mm=float(goal_threshold_mm), margin_mm=float(margin_mm),
                              length_scale=robot.total_length / REFERENCE_LENGTH_MM,
                              max_iterations=max_iterations, bounds_low=lo, bounds_high=hi, **opts,
                              reserve_s=GOAL_CONNECT_SHARE * float(time_budget_s) if goal_connect else 0.0)
    set_log_level(verbose)
    result = run_search(tree, goal, lo, hi, seed, settings, checkpoints, progress, t_call, _RRTSTAR)
    return connect_to_goal(tree, result, goal, t_call)


#: Tree nodes nearest to the goal that :func:`connect_to_goal` tries, the goal configurations it
#: resolves each node's edge towards (those nearest to the node's configuration, after the plain
#: edge), and the share of the time budget after which it stops trying (an edge check of a long
#: tip segment costs a tenth of a second).
GOAL_CONNECT_NODES = 40
GOAL_CONNECT_CONFIGURATIONS = 2
GOAL_CONNECT_SHARE = 0.1
#: Clearance above the scene's that the goal configurations and the sampled bodies of an edge
#: resolved towards one keep, mm: a goal configuration at the clearance itself leaves the
#: certificate of the continuous motion no room.
GOAL_CONNECT_MARGIN_MM = 0.1


def _branch(tree: _TreeConfigurations, key: tuple) -> list[tuple]:
    """The tree's nodes from the start to ``key``, by their parents (empty when a link is missing)."""
    chain = [key]
    while chain[-1] != tree.start_key:
        parent = tree.parent.get(chain[-1])
        if parent is None or len(chain) > len(tree.q):
            return []
        chain.append(parent)
    return chain[::-1]


def _goal_set(tree: _TreeConfigurations) -> np.ndarray:
    """Bending vectors (G, 5) of the goal's collision-free IK solutions (the configuration-space goal
    region's, :func:`~.cspace.goal_configurations`); none when no solution keeps the clearance."""
    try:
        return kin.configuration_to_uv(goal_configurations(tree.robot, tree.scene,
                                                           points_per_segment=tree.opts["points_per_segment"],
                                                           margin_mm=GOAL_CONNECT_MARGIN_MM))
    except UnreachableError:
        return np.empty((0, 5))


def _nearest_goal_edges(tree: _TreeConfigurations, goal: np.ndarray,
                        stop: float) -> dict[tuple, tuple[np.ndarray, np.ndarray | None]]:
    """The valid goal edges from the :data:`GOAL_CONNECT_NODES` nodes nearest to the goal, tried
    until ``stop`` (``time.perf_counter()``): node -> (the configuration (5,) the edge arrives at,
    the goal configuration (5,) its continuation was resolved towards, or None).

    In rounds over the nodes, those whose configuration is nearest to a goal
    IK solution first (kept :data:`GOAL_CONNECT_MARGIN_MM` above the
    clearance; weighted bending vectors): the continuation resolved towards
    the node's nearest, second nearest, ... goal configuration (up to
    :data:`GOAL_CONNECT_CONFIGURATIONS`), then the plain one, which keeps the
    body the node carries; near an obstacle that body may have no way to the
    goal. Whether an edge is valid depends more on the node than on the goal
    configuration, hence rounds over nodes before more tries of one.
    """
    keys = list(tree.q)
    nodes = np.argsort(np.linalg.norm(np.array(keys) - goal, axis=-1))[:GOAL_CONNECT_NODES]
    w_goal = _goal_set(tree)
    w_nodes = kin.configuration_to_uv(np.array([tree.q[keys[i]] for i in nodes]))
    far = np.max(np.abs(w_goal[None] - w_nodes[:, None]) / UV_WEIGHTS, axis=-1)  # (nodes, goals)
    ranked = np.argsort(far, axis=1)[:, :GOAL_CONNECT_CONFIGURATIONS]
    order = np.argsort(far.min(axis=1, initial=np.inf))
    out: dict[tuple, tuple[np.ndarray, np.ndarray | None]] = {}
    for r in range(ranked.shape[1] + 1):
        for n in order:
            key = keys[nodes[n]]
            if key in out:
                continue
            if time.perf_counter() > stop:
                return out
            toward = kin.uv_to_configuration(w_goal[ranked[n, r]]) if r < ranked.shape[1] else None
            kind = "goal_connect" if toward is None else "goal_connect_toward"
            tree.counters[f"{kind}_tried"] += 1
            q = tree.edge(tree.q[key], key, goal, toward=toward,
                          margin_mm=0.0 if toward is None else GOAL_CONNECT_MARGIN_MM)
            if q is not None:
                tree.counters[f"{kind}_valid"] += 1
                out[key] = (q[-1], toward)
    return out


def connect_to_goal(tree: StateChecks, result: RRTStarResult, goal: np.ndarray,
                    t_call: float) -> RRTStarResult:
    """A search that stopped short, completed by one straight tip edge to the goal when one is valid.

    The edges from the :data:`GOAL_CONNECT_NODES` tree nodes nearest to the
    goal are tried, nearest first, for at most :data:`GOAL_CONNECT_SHARE` of
    the time budget, each checked like the tree's own (IK continuation from the node's configuration along
    the straight tip segment, clearance at every step), the continuation
    resolved as the tree's or towards one of the goal's IK solutions
    (:func:`_nearest_goal_edges`; the result's ``goal_configuration``). Of the valid edges
    the one with the shortest tip path from the start wins. An exact
    result, or one without a valid edge, is returned as it was
    (``counters`` say what was tried), as is the result of a search with
    ``goal_connect`` off (the paper's RRT*) or of a planner without a tree
    (the state map of :mod:`.ompl_planners`). ``t_call`` is the call's
    ``time.perf_counter()``, for ``time_s``.
    """
    if (result.exact or not isinstance(tree, _TreeConfigurations) or not tree.opts.get("goal_connect", True)
            or not tree.tip_free(goal)):
        return result
    t0 = time.perf_counter()
    edges = _nearest_goal_edges(tree, goal, t0 + GOAL_CONNECT_SHARE * result.settings["time_budget_s"])
    best: tuple[float, list[tuple], np.ndarray, np.ndarray | None] | None = None
    for key, (q_goal, toward) in edges.items():
        chain = _branch(tree, key)
        if not chain:
            continue
        length = float(np.sum(np.linalg.norm(np.diff(np.array([*chain, tuple(goal)]), axis=0), axis=-1)))
        if best is None or length < best[0]:
            best = (length, chain, q_goal, toward)
    c = tree.counters
    timings = {**result.timings, "goal_connect_s": time.perf_counter() - t0}
    if best is None:
        return replace(result, timings=timings, counters=dict(c), time_s=time.perf_counter() - t_call)
    length, chain, q_goal, toward = best
    configurations = np.array([*(tree.q[k] for k in chain), q_goal])
    return replace(result, x=np.array([*chain, tuple(goal)]), configurations=configurations, fun=length,
                   success=True, exact=True, counters=dict(c), timings=timings, goal_configuration=toward,
                   message=f"exact solution after a final connect to the goal from the tree node "
                           f"{np.linalg.norm(np.array(chain[-1]) - goal):.1f} mm from it, {len(chain) + 1} "
                           f"waypoints, {length:.1f} mm ({result.message})",
                   time_s=time.perf_counter() - t_call)


def _make_rrtstar(si: Any, settings: SearchSettings) -> Any:
    planner = og.RRTstar(si)
    planner.setRange(settings["range_mm"])
    planner.setGoalBias(settings["goal_bias"])
    planner.setDelayCC(True)  # _TreeConfigurations relies on the first valid cheaper parent being kept
    return planner


_RRTSTAR = OMPLPlanner(_make_rrtstar, num_iterations)


def _track_edges(robot: Robot, configurations: np.ndarray, x: np.ndarray, toward: np.ndarray | None = None,
                 **track) -> tuple[TipTrack, np.ndarray]:
    """The continuation of every edge from its first waypoint's configuration, concatenated (the last
    edge's resolved ``toward`` a configuration, when given: :func:`track_tip_path`).

    Returns the concatenated track (its ``waypoint_index``: the row where each
    waypoint's own configuration starts its edge, the last row for the last)
    and the row at which the continuation arrived at each waypoint.
    """
    if len(x) == 1:
        return track_tip_path(robot, configurations[0], x, **track), np.zeros(1, dtype=int)
    parts = [track_tip_path(robot, configurations[i], x[i:i + 2], toward=toward if i == len(x) - 2 else None,
                            **track) for i in range(len(x) - 1)]
    sizes = np.array([len(t.q) for t in parts])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    arrived = np.concatenate([[0], starts + sizes - 1])
    missed = [i for i, t in enumerate(parts) if not t.success]
    message = "every target reached" if not missed else f"edge {missed[0]}: {parts[missed[0]].message}"
    joined = TipTrack(np.concatenate([t.q for t in parts]), np.concatenate([t.targets for t in parts]),
                      np.concatenate([t.residual_mm for t in parts]), np.append(starts, arrived[-1]),
                      not missed, message)
    return joined, arrived


def _track_path(robot: Robot, q0: np.ndarray, x: np.ndarray, toward: np.ndarray | None, **track) -> TipTrack:
    """The continuation from ``q0`` along the whole tip path ``x`` (K, 3), mm, its last edge resolved
    ``toward`` a configuration when given (:func:`track_tip_path`), as one track."""
    if toward is None or len(x) < 2:
        return track_tip_path(robot, q0, x, **track)
    head = track_tip_path(robot, q0, x[:-1], **track)
    tail = track_tip_path(robot, head.q[-1], x[-2:], toward=toward, **track)
    # The tail starts where the head arrived: its first row is the head's last.
    message = head.message if not head.success else (
        tail.message if tail.success else f"last edge: {tail.message}")
    return TipTrack(np.concatenate([head.q, tail.q[1:]]), np.concatenate([head.targets, tail.targets[1:]]),
                    np.concatenate([head.residual_mm, tail.residual_mm[1:]]),
                    np.append(head.waypoint_index, len(head.q) + len(tail.q) - 2),
                    head.success and tail.success, message)


def _search_info(result: RRTStarResult, track: TipTrack, arrived: np.ndarray, check_s: float,
                 continuation: dict[str, Any]) -> dict[str, Any]:
    """The ``info`` of :func:`plan_from_result`'s plan: the search's, and the continuation ``track``
    along its path (its settings ``continuation``; ``arrived``, the row reaching each waypoint)."""
    s = result.settings
    tree_dev = (kin.configuration_to_uv(track.q[arrived])
                - kin.configuration_to_uv(result.configurations)) / UV_WEIGHTS
    return {
        "exact": result.exact, "ompl_planner": s.get("planner", "RRTstar"), "ompl_status": result.status,
        "ompl_seed": s.get("ompl_seed"), "time_budget_s": s.get("time_budget_s"),
        "range_mm": s.get("range_mm"), "goal_bias": s.get("goal_bias"), "step_mm": s.get("step_mm"),
        "nodes": result.nodes, "iterations": result.nit, "message": result.message,
        "timings": {**result.timings, "continuation_check_s": check_s}, "counters": result.counters,
        "settings": dict(s), "progress": [list(row) for row in result.progress],
        "goal_configuration": None if (g := result.goal_configuration) is None else g.tolist(),
        "ik_continuation": {
            "ok": track.success, "message": track.message, **continuation,
            "max_tip_error_mm": float(np.max(track.residual_mm)),
            "max_deviation_from_tree": float(np.max(np.abs(tree_dev))),
        },
    }


def plan_from_result(robot: Robot, scene: Scene, result: RRTStarResult, seed: int | None = None, *,
                     method: str = "rrtstar",
                     dense_step_mm: float = 1.0, tol_mm: float = 1e-4,
                     restart_at_waypoints: bool = False) -> Plan:
    """The plan of an OMPL result (RRT* or another planner's), its configurations recomputed along the path.

    :func:`track_tip_path` follows the whole tip path (every edge cut into
    steps of at most ``dense_step_mm``) from the start configuration, aiming
    at ``tol_mm`` (tight, so IK error does not show in the curvature metric)
    and accepting the edge checks' tolerance (a joint limit may stop the tip
    that far short); :meth:`Plan.build` then certifies the clearance of the
    continuous motion. With ``restart_at_waypoints`` every edge's
    continuation starts instead from its first waypoint's configuration in
    ``result.configurations``: the very motion the edge check validated, for
    a planner whose states carry configurations that the continuation along
    the path need not reproduce (the state map of
    :mod:`~tdcr_planner.planning.ompl_planners`); where one edge arrived and
    the next starts, the configuration changes by up to the planner's match
    tolerance in one step, at the tip's waypoint, a step the certificate
    covers like any other. A last edge that :func:`connect_to_goal` resolved
    towards a goal configuration (``result.goal_configuration``, kept in
    ``info["goal_configuration"]``) is tracked towards it again. Its
    ``time_s`` is the search's wall time plus this recomputation. ``method``
    names the plan's method. The plan's ``info`` says whether the path is
    exact, whether the continuation reached every target and how far from
    the waypoints' configurations it arrived
    (``max_deviation_from_tree``) and the settings the search resolved
    (``settings``); its :attr:`~tdcr_planner.planning.plan.Plan.verdict` is
    valid when all checks passed, with the reason otherwise:
    ``"the path does not start at the start configuration"``
    (a goal-tree fragment), ``"goal not reached (X.X mm)"`` (X the distance of the plan's
    end tip to the scene's goal) when OMPL found an approximate path only,
    ``"IK continuation missed the path"``, ``"certified clearance X.XX mm
    below the required Y mm"``, joined by ``"; "``.
    """
    t0 = time.perf_counter()
    s = result.settings
    accept_mm = s.get("tol_mm", DEFAULTS["tol_mm"])
    opts: dict[str, Any] = {"step_mm": dense_step_mm, "tol_mm": tol_mm, "accept_mm": accept_mm}
    toward = result.goal_configuration
    if restart_at_waypoints:
        track, arrived = _track_edges(robot, result.configurations, result.x, toward, **opts)
    else:
        # The first waypoint is the start, its configuration the scene's start configuration.
        track = _track_path(robot, result.configurations[0], result.x, toward, **opts)
        arrived = track.waypoint_index
    check_s = time.perf_counter() - t0
    key_frames = track.q[track.waypoint_index]
    info = _search_info(result, track, arrived, check_s, {"step_mm": dense_step_mm, "tol_mm": tol_mm,
                                                          "accept_mm": accept_mm,
                                                          "restart_at_waypoints": restart_at_waypoints})
    plan = Plan.build(method, seed, robot, scene, key_frames, track.q, fitness=result.fun,
                      time_s=result.time_s + check_s, evaluations=result.nfev, info=info)
    m, cert = plan.metrics, plan.certificate
    assert cert is not None  # Plan.build certified it
    reasons = []
    # A bidirectional planner may return a path of its goal tree alone (AORRTC's single goal state,
    # flagged exact): a plan that does not leave from the robot's start is no plan.
    q_start = resolved_start(robot, scene)
    off = 0.0 if q_start is None else float(np.max(np.abs(
        kin.configuration_to_uv(track.q[0]) - kin.configuration_to_uv(q_start)) / UV_WEIGHTS))
    if off > s.get("rewire_tolerance", DEFAULTS["rewire_tolerance"]):
        reasons.append(f"the path does not start at the start configuration ({len(result.x)} waypoints, "
                       f"off by {off:.3g})")
    if not result.exact:
        reasons.append(f"goal not reached ({m['goal_error_mm']:.1f} mm)")
    if not track.success:
        reasons.append("IK continuation missed the path")
    if not m["collision_free"]:
        reasons.append("certified motion leaves the joint limits" if not cert.within_limits else
                       f"certified clearance {m['min_clearance_mm']:.3f} mm below the required "
                       f"{scene.clearance:g} mm")
    return replace(plan, verdict=Verdict(not reasons, "; ".join(reasons)))


def plan_rrtstar(robot: Robot, scene: Scene, rng: int | np.random.Generator | None = None,
                 progress: Callable[[float, str], None] | None = None, **options: Any) -> Plan:
    """Plan with W-Space RRT* (options of :func:`solve_rrtstar`) and return the checked :class:`Plan`.

    The ``"rrtstar"`` method of :func:`tdcr_planner.planning.planner.plan`.
    """
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    result = solve_rrtstar(robot, scene, rng=rng, progress=progress, **options)
    return plan_from_result(robot, scene, result, seed)
