"""Configuration-space baselines on OMPL: planning in the robot's own actuation space.

Methods ``cspace-rrtstar``, ``cspace-rrtconnect`` and ``cspace-bitstar``
(:data:`CSPACE_PLANNERS`). Unlike the workspace baselines (:mod:`.rrtstar`,
:mod:`.ompl_planners`), which search the tip and track it with an IK
continuation, these search the 5-D space of bending vectors
``w = (u1, v1, u2, v2, z_T)`` directly, with the same search driver
(:func:`~tdcr_planner.planning.ompl_driver.run_search`); OMPL's camelCase
stays inside the modules that import :mod:`ompl`.

* **State space.** ``RealVectorStateSpace(5)`` of ``(u1, v1, u2, v2,
  z_T / Z_WEIGHT_MM)``: the bending vectors bounded by ``bend_max``, z_T by
  its limits, scaled as the IK steps weigh it so that OMPL's Euclidean
  distance (and the path-length objective, the plan's ``fitness``) is the
  weighted bending-vector distance, rad. A straight edge in this space is a
  straight line in bending vectors: the motion the controller executes
  between two configurations and the one :func:`~.certify.certify` bounds.
* **States.** Valid when both bends are within ``bend_max`` (the box's
  corners are not) and the body, sampled, keeps the scene's clearance plus
  ``margin_mm`` (the start: the clearance).
* **Motions.** Valid when the body at ``motion_samples`` evenly spaced
  points of the edge keeps the clearance plus ``margin_mm`` (a cheap
  rejection of what the certificate would refuse) and the
  certifier's lower bound of the clearance over the whole continuous edge
  (tolerance ``certify_tolerance_mm``) is at least the scene's clearance
  plus ``margin_mm``. The margin exceeds the final certificate's tolerance,
  so the plan's own certificate, which bounds the true minimum from below
  to within its tolerance, cannot fall below the clearance: every edge the
  search kept certifies.
* **Goal.** OMPL's ``GoalStates`` (a ``GoalSampleableRegion``): the
  collision-free configurations of the goal's IK solution set
  (:class:`~.trajectory.GoalFrames`, a (theta1, phi1) grid of segment-1
  bends with segment 2 and z_T solved for the goal tip, each within 1e-3 mm
  of it), which the planners sample as goals; a path is exact when it ends
  on one of them.
* **Plan.** The exact path is shortcut and smoothed by OMPL's path
  simplifier (vertex reduction, partial shortcuts, B-spline smoothing,
  through the same motion validator) in the last ``simplify_s`` of the
  budget (after the budget every motion is refused, which leaves the path
  as it is); its waypoints are the
  plan's key frames and each straight edge is cut into steps of at most
  ``dense_step`` (weighted rad, collinear, so the same motion) for the dense
  configurations; :meth:`Plan.build <.plan.Plan.build>` certifies them like
  every other plan. A path that is not exact (the search stopped short)
  ends at the state nearest to the goal and its plan says how far its tip
  is from it (``"goal not reached (X.X mm)"``).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal, cast

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from ..errors import InputError, UnreachableError
from ..model import kinematics as kin
from ..model.ik import UV_WEIGHTS
from ..model.robot import Robot
from ..world.scene import Scene
from .certify import DEFAULT_TOLERANCE_MM, certify
from .endpoints import endpoint_configurations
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
from .plan import Plan, Verdict
from .trajectory import GoalFrames, MidTipTable

__all__ = ["CSPACE_PLANNERS", "CSPACE_DEFAULTS", "solve_cspace", "plan_cspace", "goal_configurations",
           "plan_cspace_rrtstar", "plan_cspace_rrtconnect", "plan_cspace_bitstar"]

#: The options of :func:`solve_cspace` with their defaults (lengths mm, angles weighted rad).
CSPACE_DEFAULTS: dict[str, float] = {"range": 0.5, "goal_bias": 0.05, "samples_per_batch": 100,
                                     "margin_mm": 0.1, "certify_tolerance_mm": 0.1, "motion_samples": 16,
                                     "simplify_s": 1.0, "dense_step": 0.01}


@dataclass(frozen=True)
class _Spec:
    ompl_class: str
    options: tuple[str, ...]
    counts_iterations: bool = False
    first_solution: bool = False


#: The configuration-space planners, by method name.
CSPACE_PLANNERS: dict[str, _Spec] = {
    "cspace-rrtstar": _Spec("RRTstar", ("range", "goal_bias"), counts_iterations=True),
    "cspace-rrtconnect": _Spec("RRTConnect", ("range",), first_solution=True),
    "cspace-bitstar": _Spec("BITstar", ("samples_per_batch",), counts_iterations=True),
}
_SETTERS: dict[Literal["range", "goal_bias", "samples_per_batch"], str] = {
    "range": "setRange", "goal_bias": "setGoalBias", "samples_per_batch": "setSamplesPerBatch"}
_SHARED = ("margin_mm", "certify_tolerance_mm", "motion_samples", "simplify_s", "dense_step")


def _to_state(w: np.ndarray) -> np.ndarray:
    """OMPL coordinates (..., 5) of bending vectors (..., 5): z_T weighted like the IK steps."""
    return np.asarray(w, float) / UV_WEIGHTS


def _to_uv(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, float) * UV_WEIGHTS


def goal_configurations(robot: Robot, scene: Scene, goal_configuration: np.ndarray | None = None,
                        points_per_segment: int = 12, margin_mm: float = 0.0) -> np.ndarray:
    """The collision-free configurations (G, 5) of the goal's IK solution set the goal region holds.

    Each puts the tip within 1e-3 mm of ``scene.goal`` (:class:`~.trajectory.GoalFrames`,
    ``goal_configuration`` added) and its sampled body keeps the clearance plus ``margin_mm``;
    UnreachableError when none does.
    """
    assert scene.goal is not None  # endpoint_configurations checked it
    q = GoalFrames(MidTipTable(robot), scene.goal, fallback=goal_configuration).configurations
    q = q[robot.within_limits(q)]
    if scene.n_obstacles:
        q = q[scene.clearance_of(robot, q, points_per_segment).minimum >= scene.clearance + margin_mm]
    if len(q) == 0:
        raise UnreachableError(f"{scene.source}: no configuration reaching the goal {scene.goal.tolist()} "
                               f"keeps the clearance of {scene.clearance:g} mm")
    return q


class _CSpaceChecks(StateChecks):
    """States are scaled bending vectors; motions are certified straight lines between them."""

    cost_unit, cost_digits = "rad (weighted bending-vector length)", 3

    def __init__(self, robot: Robot, scene: Scene, q_start: np.ndarray, goals: np.ndarray,
                 opts: SearchSettings):
        self.robot, self.scene, self.opts, self.goals = robot, scene, opts, goals
        self.start_key = tuple(float(v) for v in _to_state(kin.configuration_to_uv(q_start)))
        self.counters: Counter[str] = Counter()
        self.check_s = 0.0
        self.body_radius = 0.5 * robot.outer_diameter
        self._fractions = np.linspace(0.0, 1.0, int(opts["motion_samples"]) + 2)[1:-1]
        #: ``time.perf_counter()`` after which every motion is refused unchecked.
        self.deadline = math.inf

    def configuration(self, key: tuple) -> np.ndarray:
        return kin.uv_to_configuration(_to_uv(np.array(key)))

    def waypoints(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        q = kin.uv_to_configuration(_to_uv(states))
        return self.robot.tip_position(q), q, float(np.sum(np.linalg.norm(np.diff(states, axis=0), axis=-1)))

    def _free(self, w: np.ndarray, required_mm: float) -> bool:
        """Whether the configurations of bending vectors w (n, 5) are within the bend limit and their
        sampled bodies keep ``required_mm`` to every obstacle."""
        bend = np.hypot(w[:, [0, 2]], w[:, [1, 3]])
        if np.any(bend > self.robot.bend_max):
            return False
        if not self.scene.n_obstacles:
            return True
        q = kin.uv_to_configuration(w)
        gaps = self.scene.clearance_of(self.robot, q, self.opts["points_per_segment"]).minimum
        return bool(np.all(gaps >= required_mm))

    def state_valid(self, state: Any) -> bool:
        self.counters["state_checks"] += 1
        key = tuple(state[i] for i in range(5))
        # A state closer than the edges' margin has no valid edge (each contains it); the start may be
        # that close: it must be left.
        margin = 0.0 if key == self.start_key else self.opts["margin_mm"]
        return self._free(_to_uv(np.array([key])), self.scene.clearance + margin)

    def check_motion(self, s1: Any, s2: Any) -> bool:
        t0 = time.perf_counter()
        try:
            c, o = self.counters, self.opts
            c["motion_checks"] += 1
            if t0 > self.deadline:
                # Out of budget: OMPL's simplifier steps take no termination condition. Refusing is
                # safe: they keep a path as it was unless a change is valid.
                c["refused_after_budget"] += 1
                return False
            w1, w2 = (_to_uv(np.array([s[i] for i in range(5)])) for s in (s1, s2))
            # Points of the body are no closer than the whole body: a sample below the edges'
            # requirement means the certificate would refuse the edge, after far more work.
            required = self.scene.clearance + o["margin_mm"]
            if not self._free(w1 + self._fractions[:, None] * (w2 - w1), required):
                c["edge_blocked_sampled"] += 1
                return False
            cert = certify(self.robot, self.scene, kin.uv_to_configuration(np.stack([w1, w2])),
                           tolerance_mm=o["certify_tolerance_mm"])
            ok = cert.within_limits and cert.min_clearance_mm >= required
            c["edge_certified" if ok else "edge_refused_by_certificate"] += 1
            return ok
        finally:
            self.check_s += time.perf_counter() - t0

    def goal(self, si: Any, goal: np.ndarray) -> Any:
        region = ob.GoalStates(si)
        space = si.getStateSpace()
        for x in _to_state(kin.configuration_to_uv(self.goals)):
            state = space.allocState()
            for i in range(5):
                state[i] = float(x[i])
            region.addState(state)
        region.setThreshold(1e-9)  # a path is exact when it ends on a goal configuration
        return region


def _driver(spec: _Spec) -> OMPLPlanner:
    def make(si: Any, settings: SearchSettings) -> Any:
        planner = getattr(og, spec.ompl_class)(si)
        for name, setter in _SETTERS.items():
            if name in spec.options:
                getattr(planner, setter)(settings[name])
        return planner

    iterations = num_iterations if spec.counts_iterations else (lambda planner: None)
    return OMPLPlanner(make, iterations, count_nodes=spec.ompl_class != "BITstar",
                       first_solution=spec.first_solution, simplify=True)


def _resolve(planner: str, options: dict[str, Any], time_budget_s: float) -> tuple[_Spec, SearchSettings]:
    """The spec and every option of ``planner`` (defaults filled in, checked); InputError naming a bad one."""
    if planner not in CSPACE_PLANNERS:
        raise InputError(f"unknown configuration-space planner {planner!r} "
                         f"(valid: {', '.join(CSPACE_PLANNERS)})")
    spec = CSPACE_PLANNERS[planner]
    for name in options:
        if name not in spec.options and name not in _SHARED:
            raise InputError(f"unknown option {name!r} of {planner} "
                             f"(valid: {', '.join(sorted((*spec.options, *_SHARED)))})")
    out = {k: options.get(k, CSPACE_DEFAULTS[k]) for k in (*spec.options, *_SHARED)}
    for name, value in out.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise InputError(f"{name} must be a number, got {value!r}")
        low_ok = value >= 0 if name in ("goal_bias", "simplify_s") else value > 0
        if not low_ok or (name == "goal_bias" and value > 1):
            raise InputError(f"{name} out of range: {value!r}")
        if name in ("samples_per_batch", "motion_samples"):
            out[name] = int(value)
    if out["margin_mm"] <= DEFAULT_TOLERANCE_MM:
        raise InputError(f"margin_mm must exceed the plan certificate's tolerance of "
                         f"{DEFAULT_TOLERANCE_MM} mm (else a kept edge need not certify), "
                         f"got {out['margin_mm']}")
    if out["simplify_s"] >= time_budget_s:
        raise InputError(f"simplify_s ({out['simplify_s']}) must be below time_budget_s ({time_budget_s})")
    return spec, cast(SearchSettings, out)  # keys: the spec's options and _SHARED, all SearchSettings


def solve_cspace(robot: Robot, scene: Scene, planner: str, *, rng: int | np.random.Generator | None = None,
                 time_budget_s: float = 10.0, max_iterations: int | None = None,
                 points_per_segment: int = 12, checkpoints: tuple[float, ...] = (),
                 progress: Callable[[float, str], None] | None = None, verbose: bool = False,
                 **options: Any) -> RRTStarResult:
    """Plan in bending-vector space with one of :data:`CSPACE_PLANNERS` (module docstring).

    ``time_budget_s`` is the wall time of the call, s (search, then
    simplification in its last ``simplify_s``); ``max_iterations`` also stops
    a planner that counts them; ``options`` (defaults :data:`CSPACE_DEFAULTS`):
    ``range`` (longest edge, weighted rad; RRT*, RRT-Connect), ``goal_bias``
    (RRT*), ``samples_per_batch`` (BIT*), ``margin_mm`` (edge certificate
    above the clearance), ``certify_tolerance_mm`` (of the edge certificates),
    ``motion_samples`` (sampled edge points checked first), ``simplify_s``,
    ``dense_step`` (of the plan's configurations, weighted rad). The result's
    ``x`` holds the waypoints' tips (K, 3), mm, ``configurations`` their
    configurations (K, 5), ``fun`` the weighted bending-vector path length.
    """
    t_call = time.perf_counter()
    spec, opts = _resolve(planner, options, time_budget_s)
    check_common_options(time_budget_s, {}, max_iterations)
    if max_iterations is not None and not spec.counts_iterations:
        raise InputError(f"max_iterations does not apply to {planner} (it counts no iterations)")
    q_start, q_goal = endpoint_configurations(robot, scene)
    assert scene.goal is not None  # endpoint_configurations raised otherwise
    goals = goal_configurations(robot, scene, q_goal, points_per_segment, opts["margin_mm"])
    seed = ompl_seed(rng)
    checks = _CSpaceChecks(robot, scene, q_start, goals, {**opts, "points_per_segment": points_per_segment})
    checks.deadline = t_call + time_budget_s
    lo = _to_state(np.array([-robot.bend_max] * 4 + [robot.z_min]))
    hi = _to_state(np.array([robot.bend_max] * 4 + [robot.z_max]))
    settings: SearchSettings = {
        "planner": spec.ompl_class, "method": planner, "ompl_seed": seed,
        "validator": "certified straight bending-vector edges", "time_budget_s": float(time_budget_s),
        "goal_threshold_mm": 1e-3, "goal_configurations": len(goals), "max_iterations": max_iterations,
        "points_per_segment": points_per_segment, "bounds_low": lo, "bounds_high": hi, **opts}
    set_log_level(verbose)
    return run_search(checks, scene.goal, lo, hi, seed, settings, checkpoints, progress, t_call,
                      _driver(spec))


def _dense(w: np.ndarray, step: float) -> np.ndarray:
    """The straight edges between bending vectors w (K, 5) cut into steps of at most ``step`` (weighted)."""
    if len(w) == 1:
        return w
    parts = [w[:1]]
    for a, b in zip(w[:-1], w[1:], strict=True):
        n = max(1, math.ceil(float(np.max(np.abs((b - a) / UV_WEIGHTS))) / step))
        parts.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.concatenate(parts)


def plan_cspace(robot: Robot, scene: Scene, planner: str, rng: int | np.random.Generator | None = None,
                progress: Callable[[float, str], None] | None = None, **options: Any) -> Plan:
    """Plan with :func:`solve_cspace` and return the certified :class:`Plan` (its method: ``planner``).

    Its verdict is valid when the path is exact and the certificate holds;
    otherwise the reasons: ``"goal not reached (X.X mm)"``,
    ``"certified clearance X.XXX mm below the required Y mm"``.
    """
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    result = solve_cspace(robot, scene, planner, rng=rng, progress=progress, **options)
    t0 = time.perf_counter()
    s = result.settings
    dense = kin.uv_to_configuration(_dense(kin.configuration_to_uv(result.configurations), s["dense_step"]))
    info = {"exact": result.exact, "ompl_planner": s["planner"], "ompl_status": result.status,
            "ompl_seed": s["ompl_seed"], "time_budget_s": s["time_budget_s"], "nodes": result.nodes,
            "iterations": result.nit, "message": result.message, "timings": result.timings,
            "counters": result.counters, "edges": "straight in bending vectors (u, v, z_T)",
            "progress": [list(row) for row in result.progress],
            "settings": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in s.items()}}
    plan = Plan.build(planner, seed, robot, scene, result.configurations, dense, fitness=result.fun,
                      time_s=result.time_s + time.perf_counter() - t0, evaluations=result.nfev, info=info)
    m, cert = plan.metrics, plan.certificate
    assert cert is not None  # Plan.build certified it
    reasons = []
    if not result.exact:
        reasons.append(f"goal not reached ({m['goal_error_mm']:.1f} mm)")
    if not m["collision_free"]:
        reasons.append("certified motion leaves the joint limits" if not cert.within_limits else
                       f"certified clearance {m['min_clearance_mm']:.3f} mm below the required "
                       f"{scene.clearance:g} mm")
    return replace(plan, verdict=Verdict(not reasons, "; ".join(reasons)))


def _method(planner: str) -> Callable[..., Plan]:
    return planner_method(plan_cspace, planner, CSPACE_PLANNERS[planner].ompl_class,
                          " in bending-vector space")


plan_cspace_rrtstar = _method("cspace-rrtstar")
plan_cspace_rrtconnect = _method("cspace-rrtconnect")
plan_cspace_bitstar = _method("cspace-bitstar")
