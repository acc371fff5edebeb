"""OMPL's other asymptotically optimal planners on the W-Space problem of :mod:`.rrtstar`.

Methods ``informedrrtstar``, ``sorrtstar``, ``bitstar``, ``prmstar``,
``fmt``, ``bfmt`` and ``aorrtc`` (:data:`PLANNERS`): the same tip-position
state space, sampling box, path-length objective, OMPL seed from ``rng``,
search driver (:func:`~tdcr_planner.planning.ompl_driver.run_search`) and final
plan (:func:`~tdcr_planner.planning.rrtstar.plan_from_result`) as
``rrtstar``; the planner and, for most, the motion validator differ. With
:mod:`.ompl_driver` and :mod:`.rrtstar` the modules that import :mod:`ompl`;
OMPL's camelCase stays inside them.

Which configuration a tip state has. The robot is redundant (5 joints, 3 tip
coordinates), so an edge check needs the body at its first state.

* **Tree validator** (``informedrrtstar``, ``sorrtstar``): these are OMPL
  ``RRTstar`` with informed (and ordered) sampling and tree pruning, so they
  call ``checkMotion`` exactly as RRT* does (an extension from a tree node,
  the choice of a cheaper parent, rewires; ``delayCC`` set) and get RRT*'s
  validator: a new node carries the configuration its parent's IK
  continuation reached (:mod:`.rrtstar`). Pruning only removes nodes, which
  leaves the others' configurations as they were.
* **State map** (``bitstar``, ``prmstar``, ``fmt``, ``bfmt``, ``aorrtc``):
  graph and batch planners, the bidirectional ones and AORRTC's path
  shortcutting call ``checkMotion`` between arbitrary pairs of states, in any
  order and either direction, so every tip state ``s`` gets one configuration
  ``q(s)``, a function of ``s`` alone: the IK continuation
  (:func:`~tdcr_planner.planning.rrtstar.track_tip_path`) of the scene's start
  configuration along the straight tip segment from the start tip to ``s``,
  in steps of ``map_step_mm``, computed when an edge first needs it and
  cached per state (``q(start)`` is the start configuration). A state whose
  continuation misses ``s`` (about half the sampling box is out of the
  robot's reach), or whose body at ``q(s)`` violates the clearance, has no
  usable configuration: every edge to or from it is invalid. (The
  least-bending IK, ``robot.inverse``, would be order-free too, but costs
  an order of magnitude more per state and agrees less with the
  continuation along short edges; ``benchmarks/README.md``, measurement
  history.)

  An edge ``s1 -> s2`` is then valid when the tip at ``s2`` keeps the
  clearance, both ends have a usable configuration, the continuation from
  ``q(s1)`` along the straight segment to ``s2`` (steps of ``step_mm``)
  reaches every target within the joint limits with a collision-free body,
  and it ends within ``match_tolerance`` of ``q(s2)`` (the largest weighted
  difference of the bending vectors and ``z_T / ik.Z_WEIGHT_MM``, rad). The
  continuation of a redundant robot depends on the path it follows, so that
  last condition is what makes consecutive edges of a path chain into one
  continuous configuration motion: each starts where the previous one ended,
  up to the tolerance. The verdict of an ordered pair is cached (planners
  re-check edges); a path may run an edge in the direction it was not
  checked in (PRM*'s undirected roadmap, BFMT*'s goal tree), whose motion is
  the same up to the continuation's step error.

The final plan. For the tree planners it is recomputed as ``rrtstar``'s
is: continuation along the whole path from the start configuration. On the
state map that continuation drifts from the waypoints' configurations, the
edges' tolerances adding up (enough to bring a body its edge checks kept
clear to within a fraction of a millimetre of an obstacle), so each edge is rebuilt from its first
waypoint's ``q(s)`` instead, the very motion its check validated, at the
plan's finer step (:func:`~tdcr_planner.planning.rrtstar.plan_from_result`
with ``restart_at_waypoints``): where one edge arrived and the next starts
the configuration changes, at the tip's waypoint, by at most
``match_tolerance`` (more where a path runs an edge the other way than it was
checked: PRM*'s undirected roadmap, BFMT*'s goal tree) in one plan step.
Either way :meth:`Plan.build <tdcr_planner.planning.plan.Plan.build>`
certifies the continuous motion, ``info["ik_continuation"]
["max_deviation_from_tree"]`` says how far from the waypoints'
configurations the continuation arrived, and an invalid plan says why (goal
not reached, continuation missed, certified clearance), as ``rrtstar``'s
does.

Determinism: the informed RRT*s and BIT* give the same path for the same
seed and ``max_iterations``; FMT* and BFMT* for the same seed when they
finish their ``num_samples`` within the budget; PRM* grows its roadmap while
a second thread searches it, so it is not repeatable; AORRTC counts no
iterations, so only its time bounds it.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
from ompl import geometric as og

from ..errors import InputError
from ..model import kinematics as kin
from ..model.ik import UV_WEIGHTS
from ..model.robot import Robot
from ..world.scene import Scene
from .endpoints import endpoints
from .ompl_driver import (
    OMPLPlanner,
    RRTStarResult,
    SearchSettings,
    StateChecks,
    check_common_options,
    num_iterations,
    ompl_seed,
    planner_method,
    run_search,
    set_log_level,
)
from .plan import Plan
from .rrtstar import (
    REFERENCE_LENGTH_MM,
    _TreeConfigurations,
    connect_to_goal,
    default_lengths,
    plan_from_result,
    track_tip_path,
    workspace_bounds,
)

__all__ = ["PLANNERS", "PlannerSpec", "SCALED_OPTIONS", "solve_ompl", "plan_ompl", "plan_informedrrtstar",
           "plan_sorrtstar", "plan_bitstar", "plan_prmstar", "plan_fmt", "plan_bfmt", "plan_aorrtc"]

@dataclass(frozen=True)
class PlannerSpec:
    """One OMPL planner as a method.

    Attributes
    ----------
    ompl_class : str
        Class name in ``ompl.geometric``.
    options : dict
        The options it takes beyond :func:`solve_ompl`'s common ones, with
        their defaults for the default robot (the lengths of
        :data:`SCALED_OPTIONS` scale with ``robot.total_length``).
    tree : bool
        Whether it calls the motion validator with RRT*'s tree semantics (then
        RRT*'s validator serves it; otherwise the state map does).
    counts_iterations : bool
        Whether it counts iterations (then ``max_iterations`` bounds it).
    resumable : bool
        Whether ``solve`` continues the same search when called again (then
        the driver runs it in chunks and it serves ``checkpoints``).
    threaded : bool
        Whether ``solve`` checks the termination condition from a second
        thread (then it gets OMPL's timed one, not a Python callable).
    planner_data : bool
        Whether its planner data may be read for the vertex count (``nodes``).
    """

    ompl_class: str
    options: dict[str, Any]
    tree: bool = False
    counts_iterations: bool = False
    resumable: bool = True
    threaded: bool = False
    planner_data: bool = True

    def driver(self) -> OMPLPlanner:
        """How the search driver (:func:`~tdcr_planner.planning.ompl_driver.run_search`) makes and runs it."""
        def make(si: Any, settings: SearchSettings) -> Any:
            planner = getattr(og, self.ompl_class)(si)
            for name, setter in _SETTERS.items():
                if name in self.options:
                    getattr(planner, setter)(settings[name])
            if self.tree:
                planner.setDelayCC(True)  # RRT*'s validator needs the first valid cheaper parent kept
            return planner

        if self.counts_iterations:
            return OMPLPlanner(make, num_iterations, self.resumable, self.threaded, self.planner_data)
        return OMPLPlanner(make, resumable=self.resumable, timed_termination=self.threaded,
                           count_nodes=self.planner_data)


#: Options whose defaults are lengths proportional to the robot (as in ``rrtstar``).
SCALED_OPTIONS = ("range_mm", "map_step_mm")
_TREE = {"range_mm": 10.0, "goal_bias": 0.05, "rewire_tolerance": 0.05}
_MAP = {"map_step_mm": 10.0, "match_tolerance": 0.05}
#: The planners offered, by method name.
PLANNERS: dict[str, PlannerSpec] = {
    "informedrrtstar": PlannerSpec("InformedRRTstar", _TREE, tree=True, counts_iterations=True),
    "sorrtstar": PlannerSpec("SORRTstar", _TREE, tree=True, counts_iterations=True),
    # BIT*'s planner data holds its space information for ever (reported leaked at exit).
    "bitstar": PlannerSpec("BITstar", {"samples_per_batch": 100, **_MAP}, counts_iterations=True,
                           planner_data=False),
    "prmstar": PlannerSpec("PRMstar", _MAP, threaded=True),
    # OMPL's default of 1000 samples is more than a 10 s budget connects with these edge checks.
    "fmt": PlannerSpec("FMT", {"num_samples": 100, **_MAP}, resumable=False),
    "bfmt": PlannerSpec("BFMT", {"num_samples": 100, **_MAP}, resumable=False),
    # AORRTC crashes (segmentation fault) when solve() is called again after it found a path.
    "aorrtc": PlannerSpec("AORRTC", {"range_mm": 10.0, **_MAP}, resumable=False, planner_data=False),
}
# OMPL's setter of each planner option that OMPL itself reads.
_SETTERS: dict[Literal["range_mm", "goal_bias", "samples_per_batch", "num_samples"], str] = {
    "range_mm": "setRange", "goal_bias": "setGoalBias", "samples_per_batch": "setSamplesPerBatch",
    "num_samples": "setNumSamples"}
# The planner options the edge checks read (the tree's or the state map's).
_EDGE_OPTIONS: tuple[Literal["rewire_tolerance", "map_step_mm", "match_tolerance"], ...] = (
    "rewire_tolerance", "map_step_mm", "match_tolerance")
_COUNTS = ("samples_per_batch", "num_samples")


class _StateMap(StateChecks):
    """The configuration of every tip state (a function of the state alone) and the edge checks on it."""

    def __init__(self, robot: Robot, scene: Scene, q_start: np.ndarray, opts: SearchSettings):
        self.robot, self.scene, self.opts = robot, scene, opts
        self.q_start = np.asarray(q_start, dtype=float)
        self.start_key = tuple(float(v) for v in robot.tip_position(self.q_start))
        # key -> (configuration, usable); the start is usable whatever its clearance: it must be left.
        self._map: dict[tuple, tuple[np.ndarray, bool]] = {self.start_key: (self.q_start, True)}
        self._edges: dict[tuple[tuple, tuple], bool] = {}
        self.counters: Counter[str] = Counter()
        self.check_s = 0.0
        self.body_radius = 0.5 * robot.outer_diameter
        #: ``time.perf_counter()`` after which a motion not yet checked is refused unchecked.
        self.deadline = float("inf")

    def _entry(self, key: tuple) -> tuple[np.ndarray, bool]:
        entry = self._map.get(key)
        if entry is None:
            o = self.opts
            track = track_tip_path(self.robot, self.q_start, np.array([self.start_key, key]),
                                   step_mm=o["map_step_mm"], tol_mm=o["tol_mm"], stop_on_failure=True)
            q = track.q[-1]
            usable = track.success and bool(self.scene.collision_free(self.robot, q[None],
                                                                      o["points_per_segment"])[0])
            self.counters["maps"] += 1
            self.counters["maps_unusable"] += not usable
            entry = self._map[key] = (q, usable)
        return entry

    def configuration(self, key: tuple) -> np.ndarray:
        """``q(s)`` of the state with coordinates ``key`` (the continuation's end even where it missed)."""
        return self._entry(key)[0]

    def state_valid(self, state: Any) -> bool:
        # Only the tip: q(s) costs an IK continuation, paid when an edge needs it (samplers of the
        # batch planners check many more states than they connect).
        self.counters["state_checks"] += 1
        return self.tip_free(np.array([state[0], state[1], state[2]]))

    def check_motion(self, s1: Any, s2: Any) -> bool:
        t0 = time.perf_counter()
        try:
            k1, k2 = (s1[0], s1[1], s1[2]), (s2[0], s2[1], s2[2])
            self.counters["motion_checks"] += 1
            verdict = self._edges.get((k1, k2))
            if verdict is None and t0 > self.deadline:
                # Out of budget: OMPL may still be finishing a step its termination condition does not
                # interrupt (AORRTC's path shortcutting runs one round after it fires, hundreds of
                # checks). Refusing is safe, a planner only keeps motions found valid, and keeps the budget.
                self.counters["refused_after_budget"] += 1
                return False
            if verdict is None:
                verdict = self._edges[(k1, k2)] = self._check_edge(k1, k2)
                self.counters["edge_valid" if verdict else "edge_invalid"] += 1
            else:
                self.counters["edge_cached"] += 1
            return verdict
        finally:
            self.check_s += time.perf_counter() - t0

    def _check_edge(self, k1: tuple, k2: tuple) -> bool:
        c, o = self.counters, self.opts
        if not self.tip_free(np.array(k2)):
            c["tip_blocked"] += 1
            return False
        (q1, ok1), (q2, ok2) = self._entry(k1), self._entry(k2)
        if not (ok1 and ok2):
            c["end_unusable"] += 1
            return False
        track = track_tip_path(self.robot, q1, np.array([k1, k2]), step_mm=o["step_mm"], tol_mm=o["tol_mm"],
                               stop_on_failure=True)
        q = track.q[1:]
        c["configurations_checked"] += len(q)
        if not (track.success and bool(np.all(self.scene.collision_free(self.robot, q,
                                                                        o["points_per_segment"])))):
            c["edge_blocked"] += 1
            return False
        d = (kin.configuration_to_uv(q[-1]) - kin.configuration_to_uv(q2)) / UV_WEIGHTS
        if float(np.max(np.abs(d))) > o["match_tolerance"]:
            c["end_mismatch"] += 1
            return False
        return True


def _checked_planner(robot: Robot, planner: str, options: dict[str, Any],
                     max_iterations: int | None) -> tuple[PlannerSpec, SearchSettings]:
    """The spec of ``planner`` and its own ``options`` resolved (:func:`_resolve_options`); InputError
    for an unknown planner or ``max_iterations`` on one that counts no iterations."""
    if planner not in PLANNERS:
        raise InputError(f"unknown OMPL planner {planner!r} (valid: {', '.join(sorted(PLANNERS))})")
    spec = PLANNERS[planner]
    own = _resolve_options(robot, planner, options)
    if max_iterations is not None and not spec.counts_iterations:
        counting = sorted(n for n, s in PLANNERS.items() if s.counts_iterations)
        raise InputError(f"max_iterations applies to {', '.join(counting)} only ({planner} counts no "
                         "iterations)")
    return spec, own


def _state_checks(spec: PlannerSpec, robot: Robot, scene: Scene, q_start: np.ndarray, opts: SearchSettings,
                  deadline: float) -> StateChecks:
    """RRT*'s tree validator for a tree planner, else the state map (refusing new motions after
    ``deadline``, a ``time.perf_counter()``)."""
    if spec.tree:
        return _TreeConfigurations(robot, scene, q_start, opts)
    state_map = _StateMap(robot, scene, q_start, opts)
    state_map.deadline = deadline
    return state_map


def _edge_options(own: SearchSettings, opts: SearchSettings) -> SearchSettings:
    """``opts`` with the planner options the edge checks read (:data:`_EDGE_OPTIONS`) that ``own`` has."""
    for name in _EDGE_OPTIONS:
        if name in own:
            opts[name] = own[name]
    return opts


def _resolve_options(robot: Robot, planner: str, given: dict[str, Any]) -> SearchSettings:
    """The planner's own options, defaults filled in (scaled) and checked; ValueError naming the option."""
    spec = PLANNERS[planner]
    for name in given:
        if name not in spec.options:
            takes = sorted(n for n, s in PLANNERS.items() if name in s.options)
            if not takes:
                raise TypeError(f"solve_ompl() got an unexpected keyword argument {name!r}")
            raise InputError(f"{name} applies to {', '.join(takes)} only, not {planner}")
    scale = robot.total_length / REFERENCE_LENGTH_MM
    out: dict[str, float] = {}
    for name, default in spec.options.items():
        value = given.get(name, default * scale if name in SCALED_OPTIONS else default)
        if name in _COUNTS:
            whole = isinstance(value, int | float) and not isinstance(value, bool) and value == int(value)
            if not whole or value < 1:
                raise InputError(f"{name} must be a whole number >= 1, got {value!r}")
            value = int(value)
        elif name == "goal_bias":
            if not 0.0 <= value <= 1.0:
                raise InputError(f"goal_bias must be in [0, 1], got {value}")
            value = float(value)
        else:
            if not value > 0:
                raise InputError(f"{name} must be > 0, got {value}")
            value = float(value)
        out[name] = value
    return cast(SearchSettings, out)  # keys: the spec's options, all SearchSettings


def solve_ompl(robot: Robot, scene: Scene, planner: str, *, rng: int | np.random.Generator | None = None,
               time_budget_s: float = 10.0,
               goal_threshold_mm: float = 0.5, step_mm: float | None = None, tol_mm: float = 0.1,
               margin_mm: float | None = None, points_per_segment: int = 12,
               max_iterations: int | None = None, checkpoints: Sequence[float] = (),
               progress: Callable[[float, str], None] | None = None, verbose: bool = False,
               **planner_options: Any) -> RRTStarResult:
    """Plan the tip path from the scene's start to its goal with one of :data:`PLANNERS`.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        Obstacles, clearance, start and goal (see :meth:`Scene.endpoints`).
    planner : str
        A key of :data:`PLANNERS`.
    rng : None, int or numpy.random.Generator
        Source of OMPL's seed (the same mapping as ``rrtstar``).
    time_budget_s : float
        Wall time of this call, set-up included, s.
    goal_threshold_mm : float
        Distance to the goal at which a path counts as exact, mm (not scaled).
    step_mm : float, optional
        IK continuation step of the edge checks, mm (default 2 mm for the
        default robot, scaled to ``robot.total_length`` as in ``rrtstar``).
    tol_mm : float
        Tip tolerance of the edge checks and of the state map, mm (not scaled).
    margin_mm : float, optional
        Growth of the sampling box around start and goal, mm (default 50 mm, scaled).
    points_per_segment : int
        Backbone sampling of the edge collision checks.
    max_iterations : int, optional
        Also stop after this many iterations (planners that count them:
        informedrrtstar, sorrtstar, bitstar).
    checkpoints : sequence of float
        Times below the budget with a snapshot of the best path each
        (resumable planners: all but fmt, bfmt and aorrtc).
    progress : callable, optional
        ``progress(fraction, text)``, about twice a second.
    verbose : bool
        Keep OMPL's console log.
    **planner_options
        The planner's own options (:attr:`PlannerSpec.options`, defaults for
        the default robot, ``range_mm`` and ``map_step_mm`` scaled):
        ``range_mm`` (maximum edge length, 10 mm) of informedrrtstar,
        sorrtstar and aorrtc; ``goal_bias`` (0.05) and ``rewire_tolerance``
        (0.05, as in ``rrtstar``) of informedrrtstar and sorrtstar;
        ``samples_per_batch`` (100) of bitstar; ``num_samples`` (100) of fmt
        and bfmt; ``map_step_mm`` (10 mm, the state map's continuation step)
        and ``match_tolerance`` (0.05, weighted rad: module docstring) of the
        planners on the state map. An option another planner takes is refused
        with the planners that take it named.

    Returns
    -------
    RRTStarResult
        ``settings`` holds every resolved option; failure to reach the goal is ``success=False``.
    """
    t_call = time.perf_counter()
    spec, own = _checked_planner(robot, planner, planner_options, max_iterations)
    step_mm, margin_mm = default_lengths(robot, step_mm=step_mm, margin_mm=margin_mm)
    check_common_options(time_budget_s, {"step_mm": step_mm, "tol_mm": tol_mm,
                                         "goal_threshold_mm": goal_threshold_mm}, max_iterations)
    if not spec.resumable and any(0 < t < time_budget_s for t in checkpoints):
        raise InputError(f"checkpoints need a planner that resumes its search ({planner} does not)")
    q_start, goal = endpoints(robot, scene)
    seed = ompl_seed(rng)
    opts = _edge_options(own, {"step_mm": float(step_mm), "tol_mm": float(tol_mm),
                               "points_per_segment": points_per_segment})
    configs = _state_checks(spec, robot, scene, q_start, opts, t_call + time_budget_s)
    lo, hi = workspace_bounds(robot, np.array([configs.start_key, goal]), margin_mm)
    settings: SearchSettings = {
        "planner": spec.ompl_class, "method": planner, "ompl_seed": seed,
        "validator": "tree" if spec.tree else "state map", "time_budget_s": float(time_budget_s),
        "goal_threshold_mm": float(goal_threshold_mm), "margin_mm": float(margin_mm),
        "length_scale": robot.total_length / REFERENCE_LENGTH_MM, "max_iterations": max_iterations,
        "bounds_low": lo, "bounds_high": hi, **opts, **own}
    set_log_level(verbose)
    result = run_search(configs, goal, lo, hi, seed, settings, checkpoints, progress, t_call, spec.driver())
    return connect_to_goal(configs, result, goal, t_call)  # the tree planners' final connect, as rrtstar's


def plan_ompl(robot: Robot, scene: Scene, planner: str, rng: int | np.random.Generator | None = None,
              progress: Callable[[float, str], None] | None = None, **options: Any) -> Plan:
    """Plan with one of :data:`PLANNERS` (options of :func:`solve_ompl`) and return the checked :class:`Plan`.

    The plan's method is the planner's name; its :attr:`~tdcr_planner.planning.plan.Plan.verdict` is that of
    :func:`~tdcr_planner.planning.rrtstar.plan_from_result`.
    """
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    result = solve_ompl(robot, scene, planner, rng=rng, progress=progress, **options)
    # On the state map every edge was validated from its first state's q(s), not from where the
    # previous edge arrived: rebuild exactly those motions (module docstring).
    return plan_from_result(robot, scene, result, seed, method=planner,
                            restart_at_waypoints=not PLANNERS[planner].tree)


def _method(planner: str) -> Callable[..., Plan]:
    return planner_method(plan_ompl, planner, PLANNERS[planner].ompl_class)


plan_informedrrtstar = _method("informedrrtstar")
plan_sorrtstar = _method("sorrtstar")
plan_bitstar = _method("bitstar")
plan_prmstar = _method("prmstar")
plan_fmt = _method("fmt")
plan_bfmt = _method("bfmt")
plan_aorrtc = _method("aorrtc")
