"""The offline planner: our CoDE and DE against scipy's differential_evolution on the same cost.

All three minimise the same vectorised eq. (20) cost (:class:`PlanningProblem`
on the built-in ``case1`` scene, P_ST -> P_ED, Table 1 weights) from the same
seeds, with the same evaluation budget: CoDE with Table 1 settings (two
sub-populations of 20, DE/rand/1/bin, F = 1, CR = 0.8, 150 generations), our
DE with 2 N_p = 40, CoDE with scipy's operator settings (DE/best/1/bin, F
dithered in [0.5, 1], CR = 0.7), and scipy's DE (its default best1bin with
dithering, ``vectorized=True``, ``polish=False``, ``tol=0``) with a
population of 40 started from uniform random vectors and as many generations
as reach the CoDE runs' evaluation count.
Also the wall time of the whole ``plan()`` call with Table 1 settings (start
and goal IK, goal-frame table, search, final IK and metrics). Prints one JSON line.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from scipy.optimize import differential_evolution

from tdcr_planner.planning.code import solve_code
from tdcr_planner.planning.cost import PlanningProblem
from tdcr_planner.planning.de import solve_de
from tdcr_planner.planning.planner import plan
from tdcr_planner.robot import Robot
from tdcr_planner.scene import load_scene

SEEDS = range(5)
SCENE = "case1"
SCIPY_MUTATION, SCIPY_RECOMBINATION = (0.5, 1.0), 0.7  # scipy's defaults


def _scipy_de(problem, seed, maxiter):
    rng = np.random.default_rng(seed)
    init = rng.uniform(problem.bounds[:, 0], problem.bounds[:, 1], (40, problem.dim))
    t = time.perf_counter()
    res = differential_evolution(lambda x: problem(x.T), problem.bounds, init=init, maxiter=maxiter, tol=0.0,
                                 polish=False, vectorized=True, updating="deferred", rng=rng,
                                 mutation=SCIPY_MUTATION, recombination=SCIPY_RECOMBINATION)
    # With vectorized=True scipy counts calls in nfev; every call holds the whole population of 40.
    return float(res.fun), time.perf_counter() - t, 40 * (res.nit + 1)


def main() -> None:
    robot, scene = Robot.default(), load_scene(SCENE)
    q0, q_goal = scene.endpoint_configurations(robot)
    problem = PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=q_goal)
    rows = {"code": [], "de": [], "code_best1bin": [], "scipy_de": []}
    common = {"periodic": problem.periodic}
    for seed in SEEDS:
        t = time.perf_counter()
        c = solve_code(problem, problem.bounds, problem.groups, rng=seed, **common)
        rows["code"].append((c.fun, time.perf_counter() - t, c.nfev))
        t = time.perf_counter()
        d = solve_de(problem, problem.bounds, popsize=40, rng=seed, **common)
        rows["de"].append((d.fun, time.perf_counter() - t, d.nfev))
        t = time.perf_counter()
        b = solve_code(problem, problem.bounds, problem.groups, rng=seed, strategy="best1bin",
                       mutation=SCIPY_MUTATION, recombination=SCIPY_RECOMBINATION, **common)
        rows["code_best1bin"].append((b.fun, time.perf_counter() - t, b.nfev))
        budget = max(c.nfev, b.nfev)
        rows["scipy_de"].append(_scipy_de(problem, seed, math.ceil(budget / 40) - 1))
    plans = []
    for seed in SEEDS:
        p = plan(robot, scene, "code", rng=seed)
        search_s = p.info["solver"]["timings"]["total_s"]
        plans.append((p.metrics["time_s"], search_s, p.metrics["collision_free"]))
    out = {"bench": "planner", "scene": SCENE, "seeds": len(SEEDS)}
    for name, r in rows.items():
        a = np.array(r)
        out[name] = {"mean_best_fitness": round(float(a[:, 0].mean()), 2),
                     "best": round(float(a[:, 0].min()), 2), "worst": round(float(a[:, 0].max()), 2),
                     "mean_wall_s": round(float(a[:, 1].mean()), 3), "mean_nfev": float(a[:, 2].mean())}
    out["code_over_de"] = round(out["code"]["mean_best_fitness"] / out["de"]["mean_best_fitness"], 3)
    # Like for like: CoDE with scipy's own operator settings against scipy's DE.
    out["code_best1bin_beats_scipy_de"] = (out["code_best1bin"]["mean_best_fitness"]
                                           < out["scipy_de"]["mean_best_fitness"])
    scipy_mean = out["scipy_de"]["mean_best_fitness"]
    out["table1_code_beats_scipy_de"] = out["code"]["mean_best_fitness"] < scipy_mean
    p = np.array(plans, float)
    out["plan_table1"] = {"mean_wall_s": round(float(p[:, 0].mean()), 3),
                          "mean_search_s": round(float(p[:, 1].mean()), 3),
                          "collision_free": int(p[:, 2].sum()), "goal_s": 2.0}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
