"""The search driver every OMPL planner shares: the workspace problem in OMPL, its solve loop, its result.

:func:`run_search` puts a tip-position problem into OMPL's ``SimpleSetup``
(a ``RealVectorStateSpace(3)`` box, the path-length objective, a state
validity checker and a ``MotionValidator`` that ask a :class:`StateChecks`),
runs the planner an :class:`OMPLPlanner` makes under the budget (in
half-second chunks for a planner that resumes its search, else in one call)
and converts OMPL's path back into an :class:`RRTStarResult`. With the
adapters :mod:`.rrtstar` (RRT*) and :mod:`.ompl_planners` (OMPL's other
asymptotically optimal planners), the modules that import :mod:`ompl`; OMPL's
camelCase stays inside them.
"""

from __future__ import annotations

import abc
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from ..errors import InputError
from ..world.scene import Scene

if TYPE_CHECKING:
    from ..model.robot import Robot
    from .plan import Plan

__all__ = ["RRTStarResult", "SearchSettings", "StateChecks", "OMPLPlanner", "run_search", "num_iterations",
           "ompl_seed", "set_log_level", "check_common_options", "planner_method"]


class SearchSettings(TypedDict, total=False):
    """The resolved settings of one OMPL search: what :func:`run_search` and the planner read, kept
    in :attr:`RRTStarResult.settings` (a plan's ``info["settings"]``, the arrays as lists).

    Every method sets ``planner`` (the class in ``ompl.geometric``), ``ompl_seed``,
    ``time_budget_s`` (s, from the call), ``goal_threshold_mm``, ``max_iterations`` (None: no
    cap), ``points_per_segment`` and the sampling box ``bounds_low``, ``bounds_high`` (D,) in the
    state space's coordinates; the others only the methods that take them. Lengths mm, in the
    workspace (:mod:`.rrtstar`, :mod:`.ompl_planners`) as below; in bending-vector space
    (:mod:`.cspace`) ``range`` and ``dense_step`` are weighted rad and ``margin_mm`` the edges'
    certified clearance above the scene's.
    """

    #: OMPL's planner class (``RRTstar``) and the method's name (not set by ``rrtstar``).
    planner: str
    method: str
    ompl_seed: int
    #: How edges are checked (``tree``, ``state map``, certified straight bending-vector edges).
    validator: str
    time_budget_s: float
    goal_threshold_mm: float
    max_iterations: int | None
    #: Growth of the sampling box around start and goal, mm (workspace).
    margin_mm: float
    #: ``robot.total_length`` over the default robot's: the factor of the scaled defaults.
    length_scale: float
    bounds_low: np.ndarray
    bounds_high: np.ndarray
    #: IK continuation step and tip tolerance of the edge checks, mm.
    step_mm: float
    tol_mm: float
    points_per_segment: int
    #: Largest weighted configuration change a rewire may make to a node with children (rad).
    rewire_tolerance: float
    #: Clearance above the scene's that a workspace tree's edge checks keep, mm (RRT*; 0: the paper's).
    check_margin_mm: float
    #: Whether a workspace tree is joined to the goal's IK at the end (the paper's RRT* is not).
    goal_connect: bool
    #: The budget's end, s, that a search still without an exact path leaves to that final connect.
    reserve_s: float
    #: Maximum edge length, mm, and probability of sampling the goal.
    range_mm: float
    goal_bias: float
    #: The state map's continuation step, mm, and match tolerance (weighted rad).
    map_step_mm: float
    match_tolerance: float
    samples_per_batch: int
    num_samples: int
    #: Configuration space: goal configurations, longest edge (weighted rad), edge certificate
    #: tolerance (mm), sampled points per edge, the budget's end left to simplification (s), and
    #: the step of the plan's dense configurations (weighted rad).
    goal_configurations: int
    range: float
    certify_tolerance_mm: float
    motion_samples: int
    simplify_s: float
    dense_step: float


def planner_method(solve: Callable[..., Plan], planner: str, ompl_class: str,
                   where: str = "") -> Callable[..., Plan]:
    """The :data:`~tdcr_planner.planning.planner.METHODS` entry of one OMPL planner: ``solve(robot,
    scene, planner, rng=, progress=, **options)`` with ``planner`` bound, named ``plan_<planner>``
    and documented (``where``: the space it searches, when not the workspace)."""
    def method(robot: Robot, scene: Scene, rng: int | np.random.Generator | None = None,
               progress: Callable[[float, str], None] | None = None, **options: Any) -> Plan:
        return solve(robot, scene, planner, rng=rng, progress=progress, **options)

    method.__name__ = method.__qualname__ = f"plan_{planner.replace('-', '_')}"
    method.__module__ = solve.__module__
    method.__doc__ = (f"The ``{planner!r}`` method (OMPL's ``{ompl_class}``{where}): "
                      f":func:`{solve.__name__}` with ``planner={planner!r}``.")
    return method


@dataclass
class RRTStarResult:
    """Result of :func:`~tdcr_planner.planning.rrtstar.solve_rrtstar` (or one of its checkpoints),
    or of another OMPL planner.

    :func:`~tdcr_planner.planning.ompl_planners.solve_ompl` returns the same
    structure (``configurations`` then come from its state map).

    Attributes
    ----------
    x : ndarray, shape (K, 3)
        Tip waypoints of the best path, start to end, mm.
    configurations : ndarray, shape (K, 5)
        The configuration each waypoint's tree node carries.
    fun : float
        Tip path length of ``x`` (the RRT* cost), mm.
    success, exact : bool
        Whether the path reaches the goal within ``goal_threshold_mm``
        (OMPL's exact solution); an approximate path ends at the node nearest
        to the goal.
    status, message : str
        OMPL's planner status and a one-line summary.
    nodes : int or None
        Vertices of the planner's tree or graph (None where not read).
    nit : int or None
        Planner iterations (None for a planner that counts none).
    nfev : int
        Validity-checker calls (state and motion checks).
    time_s : float
        Wall time of the call up to this result (set-up and search), s.
    timings : dict
        ``setup_s`` (start and goal IK, sampling box), ``solve_s`` (in OMPL),
        ``motion_check_s`` (in our validator, part of ``solve_s``),
        ``first_exact_s`` (time from the call of the first exact solution,
        checked between half-second solve chunks, or None).
    counters : dict
        Motion checks by kind and outcome, configurations checked.
    settings : SearchSettings
        The options used, the OMPL seed and the sampling box (a snapshot's
        ``time_budget_s`` is its checkpoint).
    snapshots : list of RRTStarResult
        The best path at each requested checkpoint time (see ``checkpoints``).
    progress : list of (float, int or None, float or None)
        OMPL's progress properties of the search (final result only): after
        every half-second chunk (a planner that cannot resume: at its end)
        and after simplification, the time from the call s, the iterations
        (None for a planner that counts none) and the length of the best
        exact path in the state space (the path-length objective; None
        before the first).
    goal_configuration : ndarray, shape (5,), or None
        The goal configuration a final connect to the goal
        (:func:`~tdcr_planner.planning.rrtstar.connect_to_goal`) resolved its
        last edge's continuation towards (None: the last edge is the tree's own,
        tracked as every edge is).
    """

    x: np.ndarray
    configurations: np.ndarray
    fun: float
    success: bool
    exact: bool
    status: str
    message: str
    nodes: int | None
    nit: int | None
    nfev: int
    time_s: float
    timings: dict[str, Any] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    settings: SearchSettings = field(default_factory=SearchSettings)
    snapshots: list[RRTStarResult] = field(default_factory=list)
    progress: list[tuple[float, int | None, float | None]] = field(default_factory=list)
    goal_configuration: np.ndarray | None = None


class StateChecks(abc.ABC):
    """What :func:`run_search` needs of the states' configurations and checks.

    Two kinds: the tree configurations of :mod:`.rrtstar` and the state map of
    :mod:`.ompl_planners`. States are OMPL's (indexable tip coordinates, mm).
    """

    scene: Scene
    body_radius: float
    #: Coordinates of the start tip, mm (the start state).
    start_key: tuple[float, ...]
    #: Checks by kind and outcome (``state_checks`` and ``motion_checks`` count the calls).
    counters: Counter[str]
    #: Time spent in :meth:`check_motion`, s.
    check_s: float
    #: Unit and decimals of the path cost in messages.
    cost_unit: str = "mm"
    cost_digits: int = 1

    @abc.abstractmethod
    def configuration(self, key: tuple) -> np.ndarray:
        """The configuration (5,) of the state with coordinates ``key``."""

    def tip_free(self, p: np.ndarray) -> bool:
        """Whether a tip at p keeps the clearance (a necessary condition, cheap)."""
        if not self.scene.n_obstacles:
            return True
        gap = self.scene.geometry.point_gaps(p) - self.body_radius
        return bool(np.min(gap) >= self.scene.clearance)

    @abc.abstractmethod
    def state_valid(self, state: Any) -> bool:
        """OMPL's state validity check."""

    @abc.abstractmethod
    def check_motion(self, s1: Any, s2: Any) -> bool:
        """OMPL's motion check of the edge s1 -> s2."""

    def goal(self, si: Any, goal: np.ndarray) -> Any | None:
        """OMPL's goal object of the problem, or None: the single goal state ``goal`` (coordinates)."""
        return None

    def waypoints(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Tip waypoints (K, 3), configurations (K, 5) and cost of a path's state coordinates (K, D).

        Here the states are tip positions and the cost is the tip path length, mm.
        """
        configurations = np.array([self.configuration(tuple(float(v) for v in p)) for p in states])
        return states, configurations, float(np.sum(np.linalg.norm(np.diff(states, axis=0), axis=-1)))


def _no_iterations(planner: Any) -> int | None:
    return None


def num_iterations(planner: Any) -> int | None:
    """The iterations so far of a planner that counts them (OMPL's ``numIterations``)."""
    return int(planner.numIterations())


@dataclass(frozen=True)
class OMPLPlanner:
    """How :func:`run_search` makes and runs one OMPL planner.

    Attributes
    ----------
    make : callable
        ``make(space_information, settings)``: the configured planner (``settings`` a
        :class:`SearchSettings`).
    iterations : callable
        ``iterations(planner)``: iterations so far, or None for a planner that counts none.
    resumable : bool
        Whether ``solve`` continues the same search when called again: the
        search then runs in half-second chunks (progress, checkpoints, the time
        of the first exact path); otherwise in one call (progress from the
        termination condition).
    timed_termination : bool
        End each chunk with OMPL's own timed termination condition instead of
        a Python one: for a planner whose ``solve`` checks it from a second
        thread (PRM*), which would wait for the interpreter lock the planning
        thread holds, for ever. Progress and iteration caps are then per chunk.
    count_nodes : bool
        Read the planner's vertex count from its planner data (``nodes``;
        None otherwise: BIT*'s planner data keeps its space information alive,
        which nanobind then reports leaked at interpreter exit).
    first_solution : bool
        Stop at the first exact path (a planner that does not improve it, RRT-Connect).
    simplify : bool
        Shortcut and smooth the exact path with OMPL's path simplifier
        (through the motion validator, :func:`_simplify`) in the last
        ``simplify_s`` of the budget (``settings``), which the search leaves to it.
    """

    make: Callable[[Any, SearchSettings], Any]
    iterations: Callable[[Any], int | None] = _no_iterations
    resumable: bool = True
    timed_termination: bool = False
    count_nodes: bool = True
    first_solution: bool = False
    simplify: bool = False


def ompl_seed(rng: int | np.random.Generator | None) -> int:
    """A positive 31-bit seed for OMPL from None, an int or a Generator (OMPL rejects 0)."""
    return int(np.random.default_rng(rng).integers(1, 2**31 - 1))


def set_log_level(verbose: bool) -> None:
    """OMPL's console log: informative when ``verbose``, silent otherwise."""
    ou.setLogLevel(ou.LogLevel.LOG_INFO if verbose else ou.LogLevel.LOG_NONE)


def check_common_options(time_budget_s: float, lengths: dict[str, float], max_iterations: int | None) -> None:
    """ValueError naming the option for a budget, length or iteration cap out of range."""
    if not 0 < time_budget_s < math.inf:  # inf: an anytime planner keeps improving and never returns
        raise InputError(f"time_budget_s must be a finite number > 0, got {time_budget_s}")
    for name, value in lengths.items():
        if not value > 0:
            raise InputError(f"{name} must be > 0, got {value}")
    if max_iterations is not None and max_iterations < 1:
        raise InputError(f"max_iterations must be >= 1, got {max_iterations}")


def _simple_setup(configs: StateChecks, goal: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[Any, ...]:
    """OMPL's ``SimpleSetup`` of the workspace problem, its space information and what must outlive
    the search with it (the motion validator and the start and goal states)."""
    dim = len(lo)
    space = ob.RealVectorStateSpace(dim)
    bounds = ob.RealVectorBounds(dim)
    for i in range(dim):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(configs.state_valid)
    si = ss.getSpaceInformation()

    class _Validator(ob.MotionValidator):
        def checkMotion(self, s1, s2):  # noqa: N802 (OMPL's name)
            return configs.check_motion(s1, s2)

    validator = _Validator(si)
    si.setMotionValidator(validator)
    start, target = space.allocState(), space.allocState()
    for i in range(dim):
        start[i] = configs.start_key[i]
    for i in range(len(goal)):
        target[i] = float(goal[i])
    return ss, si, (validator, start, target)


class _Clock:
    """The budget, the iteration cap and the progress reports the termination conditions read.

    It reaches the planner only through ``live``, emptied after the search: a planner that keeps
    its termination condition (AORRTC does) would otherwise hold itself through it, and nanobind
    would report it leaked at interpreter exit.
    """

    def __init__(self, live: dict[str, Any], planner: OMPLPlanner, settings: SearchSettings, t0: float,
                 progress: Callable[[float, str], None] | None, counters: Counter[str]):
        self.live, self.iterations, self.t0 = live, planner.iterations, t0
        self.budget, self.max_it = settings["time_budget_s"], settings["max_iterations"]
        self.progress, self.counters = progress, counters
        #: OMPL's progress properties: (time s, iterations or None, best exact cost or None).
        self.curve: list[tuple[float, int | None, float | None]] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def count(self) -> int | None:
        return self.iterations(self.live["planner"]) if self.live else None

    def hit_max(self) -> bool:
        n = self.count()
        return self.max_it is not None and n is not None and n >= self.max_it

    def record(self, ss: Any, elapsed: float) -> None:
        """Add a progress row: the best exact path's length (the path-length objective) so far."""
        cost = float(ss.getSolutionPath().length()) if ss.haveExactSolutionPath() else None
        self.curve.append((elapsed, self.count(), cost))

    def report(self, elapsed: float) -> None:
        if self.progress is not None:
            n = self.count()
            self.progress(min(elapsed / self.budget, 1.0), f"{n} iterations" if n is not None
                          else f"{self.counters['motion_checks']} motion checks")


def _solve_once(ss: Any, clock: _Clock) -> tuple[Any, float, float, float | None]:
    """A planner that cannot resume: one ``solve`` to the end of the budget, reporting every half second.

    Returns OMPL's status, the time in ``solve``, the time since the call and that of the first
    exact path (or None), s.
    """
    last = [time.perf_counter()]

    def done_once() -> bool:
        now = time.perf_counter()
        if now - last[0] >= 0.5:
            last[0] = now
            clock.report(now - clock.t0)
        return now - clock.t0 >= clock.budget or clock.hit_max()

    ts = time.perf_counter()
    status = ss.solve(ob.PlannerTerminationCondition(done_once))
    solve_s = time.perf_counter() - ts
    elapsed = clock.elapsed()
    clock.report(elapsed)
    clock.record(ss, elapsed)
    return status, solve_s, elapsed, elapsed if ss.haveExactSolutionPath() else None


def _solve_until(ss: Any, clock: _Clock, stop: float, timed: bool, first_exact: float | None,
                 first_solution: bool = False,
                 give_up: float = math.inf) -> tuple[Any, float, float, float | None]:
    """A resumable planner: half-second ``solve`` chunks until ``stop`` s from the call, the iteration
    cap, (``first_solution``) the first exact path or ``give_up`` s from the call without one;
    returns what :func:`_solve_once` does (``first_exact`` carried over from earlier chunks)."""
    solve_s = 0.0
    while True:
        chunk_end = min(stop, clock.elapsed() + 0.5, give_up if first_exact is None else math.inf)

        def done(end: float = chunk_end) -> bool:
            return time.perf_counter() - clock.t0 >= end or clock.hit_max()

        ts = time.perf_counter()
        ptc = (ob.timedPlannerTerminationCondition(max(chunk_end - (ts - clock.t0), 0.0)) if timed
               else ob.PlannerTerminationCondition(done))
        status = ss.solve(ptc)
        solve_s += time.perf_counter() - ts
        elapsed = clock.elapsed()
        if first_exact is None and ss.haveExactSolutionPath():
            first_exact = elapsed
        clock.report(elapsed)
        clock.record(ss, elapsed)
        if (elapsed >= stop or clock.hit_max() or (first_solution and first_exact is not None)
                or (first_exact is None and elapsed >= give_up)):
            return status, solve_s, elapsed, first_exact


def run_search(configs: StateChecks, goal: np.ndarray, lo: np.ndarray, hi: np.ndarray, seed: int,
               settings: SearchSettings, checkpoints: Sequence[float],
               progress: Callable[[float, str], None] | None, t0: float,
               planner: OMPLPlanner) -> RRTStarResult:
    """Run one OMPL planner on the workspace problem: the search driver every OMPL method shares.

    Parameters
    ----------
    configs : StateChecks
        The state configurations and their checks.
    goal : ndarray, shape (3,)
        Goal tip, mm.
    lo, hi : ndarray, shape (3,)
        Sampling box, mm.
    seed : int
        OMPL's seed, set before any planner object exists.
    settings : SearchSettings
        ``time_budget_s``, ``goal_threshold_mm``, ``max_iterations``, ``simplify_s`` (a planner that
        simplifies), ``reserve_s`` (a search without an exact path ends that much earlier, for the
        caller's final step) and what ``planner.make`` reads; stored in the result.
    checkpoints : sequence of float
        Times (s from the call) with a snapshot each; those below the budget count, for
        resumable planners only.
    progress : callable or None
        ``progress(fraction, text)``.
    t0 : float
        ``time.perf_counter()`` at the call the budget counts from.
    planner : OMPLPlanner

    Returns
    -------
    RRTStarResult
    """
    ou.RNG.setSeed(seed)  # before the planner and its samplers create their generators
    # Every OMPL object lives in this call only: nanobind then frees them before interpreter exit
    # instead of reporting them as leaked.
    ss, si, keep = _simple_setup(configs, goal, lo, hi)
    region = configs.goal(si, goal)
    if region is None:
        ss.setStartAndGoalStates(keep[1], keep[2], settings["goal_threshold_mm"])
    else:
        ss.setStartState(keep[1])
        ss.setGoal(region)
    ompl_planner = planner.make(si, settings)
    ss.setPlanner(ompl_planner)
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    live = {"planner": ompl_planner}
    clock = _Clock(live, planner, settings, t0, progress, configs.counters)
    budget = settings["time_budget_s"]
    search_end = budget - settings.get("simplify_s", 0.0) if planner.simplify else budget
    give_up = search_end - settings.get("reserve_s", 0.0)  # no exact path by then: the caller's turn
    stops = ([*sorted(t for t in checkpoints if 0 < t < search_end), search_end] if planner.resumable
             else [search_end])
    setup_s = time.perf_counter() - t0
    solve_s, first_exact, simplify_s = 0.0, None, 0.0
    snapshots: list[RRTStarResult] = []
    for stop in stops:
        if planner.resumable:
            status, chunk_s, elapsed, first_exact = _solve_until(ss, clock, stop, planner.timed_termination,
                                                                 first_exact, planner.first_solution, give_up)
        else:
            status, chunk_s, elapsed, first_exact = _solve_once(ss, clock)
        solve_s += chunk_s
        done = (clock.hit_max() or (planner.first_solution and first_exact is not None) or stop == search_end
                or (first_exact is None and elapsed >= give_up))
        if done and planner.simplify:
            simplify_s, elapsed = _simplify(ss, clock, budget)
        timings = {"setup_s": setup_s, "solve_s": solve_s, "motion_check_s": configs.check_s,
                   "first_exact_s": first_exact, "simplify_s": simplify_s}
        snapshots.append(_snapshot(configs, ss, si, ompl_planner, planner, goal, str(status), elapsed,
                                   timings, {**settings, "time_budget_s": float(stop)}))
        if done:
            break
    final = snapshots.pop()
    final.snapshots = snapshots
    final.progress = list(clock.curve)
    final.settings["time_budget_s"] = float(budget)
    live.clear()
    ss.clear()
    return final


def _simplify(ss: Any, clock: _Clock, budget: float) -> tuple[float, float]:
    """OMPL's path simplifier on the exact path, in place, until ``budget`` s from the call.

    Rounds of vertex reduction and partial shortcutting while either
    improves, then one B-spline smoothing, every change through the motion
    validator (a refused motion leaves the path as it was). Not
    ``SimpleSetup.simplifySolution``: it ends with ``checkAndRepair``, which
    would replace a valid edge the validator refuses after the budget with
    sampled states. Returns the time it took and the time since the call, s.
    """
    ts = time.perf_counter()
    if ss.haveExactSolutionPath():
        path, simplifier = ss.getSolutionPath(), ss.getPathSimplifier()
        while clock.elapsed() < budget:
            reduced = simplifier.reduceVertices(path)
            if not (simplifier.partialShortcutPath(path) or reduced):
                break
        if clock.elapsed() < budget:
            simplifier.smoothBSpline(path)
        clock.record(ss, clock.elapsed())
    return time.perf_counter() - ts, clock.elapsed()


def _snapshot(configs: StateChecks, ss: Any, si: Any, ompl_planner: Any, planner: OMPLPlanner,
              goal: np.ndarray, status: str, elapsed: float, timings: dict[str, Any],
              settings: SearchSettings) -> RRTStarResult:
    """The best path so far as a result: OMPL's path and planner data converted at the boundary."""
    nodes = None
    if planner.count_nodes:
        data = ob.PlannerData(si)
        ompl_planner.getPlannerData(data)
        nodes = int(data.numVertices())
    counters = dict(configs.counters)
    nfev = counters.get("state_checks", 0) + counters.get("motion_checks", 0)
    common: dict[str, Any] = {"nodes": nodes, "nit": planner.iterations(ompl_planner), "nfev": nfev,
                              "time_s": elapsed, "timings": timings, "counters": counters,
                              "settings": settings.copy()}
    if not ss.haveSolutionPath():
        x0, q0, _ = configs.waypoints(np.array([configs.start_key]))
        return RRTStarResult(x=x0, configurations=q0, fun=0.0, success=False,
                             exact=False, status=status, message="no path found (the tree did not grow)",
                             **common)
    path = ss.getSolutionPath()
    dim = len(configs.start_key)
    states = np.array([[path.getState(i)[j] for j in range(dim)] for i in range(path.getStateCount())])
    x, configurations, length = configs.waypoints(states)
    exact = bool(ss.haveExactSolutionPath())
    message = (f"exact solution, {len(x)} waypoints, {length:.{configs.cost_digits}f} {configs.cost_unit}"
               if exact else
               f"approximate solution only: ends {np.linalg.norm(x[-1] - goal):.1f} mm from the goal")
    return RRTStarResult(x=x, configurations=configurations, fun=length, success=exact, exact=exact,
                         status=status, message=message, **common)
