"""``plan(robot, scene, method=...)``: one entry point over every planning method.

``METHODS`` maps a method name to ``"module:function"`` (imported only when
used, so the OMPL-based baseline costs nothing until asked for). Every
function has the signature ``func(robot, scene, rng=None, progress=None,
**options) -> Plan``; ``progress(fraction, text)`` reports progress and may
be None. Register another method by adding it to ``METHODS``.

The evolutionary methods (``"code"``, ``"de"``) plan from the scene's start
(configuration, or least-bending IK of the start tip) to its goal with the
paper's Table 1 settings by default: CoDE with two sub-populations of N_p =
20, DE with one population of 2 N_p = 40, F = 1, CR = 0.8, 150 generations,
w_eta = 10, w_a = 5, P = 50; N = 6 key frames and M = 31 dense samples.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .._registry import resolve
from .code import solve_code
from .cost import CostWeights, PlanningProblem
from .de import EvolutionResult, solve_de
from .plan import Plan
from .trajectory import DEFAULT_KEY_FRAMES, DEFAULT_SAMPLES

__all__ = ["METHODS", "get_method", "plan", "plan_evolutionary", "plan_code", "plan_de", "TABLE1"]

#: The paper's Table 1 (CoDE; DE uses twice the population).
TABLE1 = {"popsize": 20, "mutation": 1.0, "recombination": 0.8, "maxiter": 150,
          "eta": 10.0, "angle": 5.0, "penalty": 50.0}

METHODS: dict[str, str] = {
    "code": "tdcr_planner.planning.planner:plan_code",
    "de": "tdcr_planner.planning.planner:plan_de",
    "rrtstar": "tdcr_planner.planning.rrtstar:plan_rrtstar",
}


def get_method(name: str) -> Callable:
    """The planning function registered as ``name``; ValueError listing the valid names otherwise."""
    return resolve(METHODS, name, "planning method")


def plan(robot, scene, method: str = "code", *, rng=None, progress=None, **options) -> Plan:
    """Plan a motion of ``robot`` through ``scene`` from its start to its goal.

    Parameters
    ----------
    robot : Robot
    scene : Scene
        With start (or start configuration) and goal.
    method : str
        A key of :data:`METHODS`.
    rng : None, int or numpy.random.Generator
        An int is stored in the plan as its seed.
    progress : callable, optional
        ``progress(fraction, text)``.
    **options
        Passed to the method (for ``"code"``/``"de"`` see :func:`plan_evolutionary`).

    Returns
    -------
    Plan
    """
    return get_method(method)(robot, scene, rng=rng, progress=progress, **options)


def plan_evolutionary(robot, scene, method: str = "code", *, rng=None, progress=None,
                      popsize: int | None = None, mutation: float = TABLE1["mutation"],
                      recombination: float = TABLE1["recombination"], maxiter: int = TABLE1["maxiter"],
                      weights: CostWeights | None = None, key_frames: int = DEFAULT_KEY_FRAMES,
                      samples: int = DEFAULT_SAMPLES, penalty_per: str = "obstacle",
                      strategy: str = "rand1bin", callback=None) -> Plan:
    """Plan with CoDE (``method="code"``) or DE (``"de"``) on the eq. (20) cost.

    Parameters
    ----------
    robot, scene
    method : {"code", "de"}
    rng : None, int or Generator
    progress : callable, optional
        ``progress(fraction, text)`` after every generation.
    popsize : int, optional
        Per sub-population for CoDE (default N_p = 20), whole population for DE (default 2 N_p = 40).
    mutation, recombination, maxiter
        F (or a dithering range), CR and generations (Table 1).
    weights : CostWeights, optional
        Table 1 weights by default.
    key_frames, samples : int
        N (start and goal included) and M.
    penalty_per : {"obstacle", "configuration"}
        How the collision penalty is summed (see :mod:`~tdcr_planner.planning.cost`).
    strategy : {"rand1bin", "best1bin"}
        DE mutation: the paper's DE/rand/1/bin, or DE/best/1/bin (faster
        convergence; with ``mutation=(0.5, 1.0)``, ``recombination=0.7``
        scipy's defaults).
    callback : callable, optional
        ``callback(intermediate_result) -> bool`` of the solver; True stops early.

    Returns
    -------
    Plan
        The solver's best vector, or, when that one collides, the best
        collision-free vector the search evaluated (``info["selected"]``).
        ``metrics["fitness"]`` is the cost of the written plan, the very
        sequence the search evaluated (same decoding and IK); the other
        ``metrics`` come from the shared, independent check of
        :func:`~tdcr_planner.planning.plan.plan_metrics`; ``info`` holds the
        solver's numbers, every cost term and the settings.
    """
    if method not in ("code", "de"):
        raise ValueError(f"unknown evolutionary method {method!r} (valid: 'code', 'de')")
    t0 = time.perf_counter()
    seed = rng if isinstance(rng, int) and not isinstance(rng, bool) else None
    rng = np.random.default_rng(rng)
    weights = CostWeights(TABLE1["eta"], TABLE1["angle"], TABLE1["penalty"]) if weights is None else weights
    q0, q_goal = scene.endpoint_configurations(robot)
    problem = PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=q_goal, key_frames=key_frames,
                              samples=samples, weights=weights, penalty_per=penalty_per)

    def on_generation(res: EvolutionResult) -> bool:
        if progress is not None:
            progress(res.nit / max(maxiter, 1), f"generation {res.nit}, best {res.fun:.1f}")
        return bool(callback(res)) if callback is not None else False

    common = {"mutation": mutation, "recombination": recombination, "maxiter": maxiter,
              "periodic": problem.periodic, "rng": rng, "callback": on_generation, "strategy": strategy}
    if method == "code":
        popsize = TABLE1["popsize"] if popsize is None else popsize
        res = solve_code(problem, problem.bounds, problem.groups, popsize=popsize, **common)
    else:
        popsize = 2 * TABLE1["popsize"] if popsize is None else popsize
        res = solve_de(problem, problem.bounds, popsize=popsize, **common)
    # The plan is the sequence the search scored: the table IK, not robot.inverse, whose least-squares
    # segment 2 differs (slightly) where an interpolated (mid, tip) pair is not exactly reachable.
    x, selected = res.x, "best"
    traj = problem.trajectory(x)
    terms = problem.terms_of(traj)
    if terms.collision > 0 and problem.best_feasible is not None:
        # A valid plan beats a cheaper colliding one.
        x, selected = problem.best_feasible[1], "best collision-free"
        traj = problem.trajectory(x)
        terms = problem.terms_of(traj)
    info = {
        "solver": {"nit": res.nit, "nfev": res.nfev, "success": res.success, "message": res.message,
                   "optimiser_fitness": res.fun, "timings": res.timings},
        "selected": selected,
        "cost_terms": {"tip_path_length": float(terms.length), "uniformity": float(terms.uniformity),
                       "turning_rad": float(terms.turning), "collision_penalty": float(terms.collision)},
        "ik_error_mm": float(traj.ik_error),
        "settings": {"strategy": strategy, "popsize": popsize, "mutation": mutation,
                     "recombination": recombination, "maxiter": maxiter, "key_frames": key_frames,
                     "samples": samples,
                     "weights": {"eta": weights.eta, "angle": weights.angle, "penalty": weights.penalty},
                     "penalty_per": penalty_per},
    }
    return Plan.build(method, seed, robot, scene, problem.decode(x), traj.configurations,
                      fitness=float(terms.total), time_s=time.perf_counter() - t0, evaluations=res.nfev,
                      history=res.history, info=info)


def plan_code(robot, scene, rng=None, progress=None, **options) -> Plan:
    """CoDE planning (the paper's method); options of :func:`plan_evolutionary`."""
    return plan_evolutionary(robot, scene, "code", rng=rng, progress=progress, **options)


def plan_de(robot, scene, rng=None, progress=None, **options) -> Plan:
    """Standard DE planning (the paper's baseline); options of :func:`plan_evolutionary`."""
    return plan_evolutionary(robot, scene, "de", rng=rng, progress=progress, **options)
