"""The offline planner: our CoDE and DE against scipy's differential_evolution on the same cost.

Every row minimises the same vectorised eq. (20) cost (:class:`PlanningProblem`
on the built-in ``case1`` scene, P_ST -> P_ED, Table 1 weights) from the same
seeds with the same evaluation budget (about 6,100 evaluations: 150
generations of two sub-populations of 20), in three operator settings, each
run by our CoDE and by scipy's DE with the same population of 40 (started from
uniform random vectors, ``vectorized=True``, ``polish=False``, ``tol=0``, as
many generations as reach the CoDE runs' evaluation count):

* ``table1``: the paper's Table 1, DE/rand/1/bin, F = 1, CR = 0.8. Our DE
  (population 2 N_p = 40) is run too, for the CoDE/DE ratio of Table 2.
* ``f05``: Table 1 with F = 0.5 (F is the setting that matters on this cost).
* ``scipy``: scipy's own defaults, DE/best/1/bin with F dithered in [0.5, 1], CR = 0.7.

Also the wall time of the whole ``plan()`` call with Table 1 settings (start
and goal IK, goal-frame table, search, final IK and metrics). Prints one JSON line.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from scipy.optimize import differential_evolution

from tdcr_planner.model.robot import Robot
from tdcr_planner.planning.code import solve_code
from tdcr_planner.planning.cost import PlanningProblem
from tdcr_planner.planning.de import solve_de
from tdcr_planner.planning.endpoints import endpoint_configurations
from tdcr_planner.planning.planner import plan
from tdcr_planner.world.scene import load_scene

SEEDS = range(5)
SCENE = "case1"
POPULATION = 40  # scipy's, and our DE's (2 N_p)
#: Operator settings compared: (strategy, F, CR).
SETTINGS = {"table1": ("rand1bin", 1.0, 0.8), "f05": ("rand1bin", 0.5, 0.8),
            "scipy": ("best1bin", (0.5, 1.0), 0.7)}


def _timed(run, *args, **kwargs) -> tuple[float, float, int]:
    """(best fitness, wall s, evaluations) of ``run(*args, **kwargs)`` -> (fun, nfev)."""
    t = time.perf_counter()
    fun, nfev = run(*args, **kwargs)
    return float(fun), time.perf_counter() - t, int(nfev)


def _ours(solver, problem, seed, strategy, mutation, recombination, **kw):
    res = solver(problem, problem.bounds, **kw, periodic=problem.periodic, rng=seed, strategy=strategy,
                 mutation=mutation, recombination=recombination)
    return res.fun, res.nfev


def _scipy(problem, seed, budget, strategy, mutation, recombination):
    rng = np.random.default_rng(seed)
    init = rng.uniform(problem.bounds[:, 0], problem.bounds[:, 1], (POPULATION, problem.dim))
    res = differential_evolution(lambda x: problem(x.T), problem.bounds, init=init,
                                 maxiter=math.ceil(budget / POPULATION) - 1, tol=0.0, polish=False,
                                 vectorized=True, updating="deferred", rng=rng, strategy=strategy,
                                 mutation=mutation, recombination=recombination)
    # With vectorized=True scipy counts calls in nfev; every call holds the whole population.
    return res.fun, POPULATION * (res.nit + 1)


def _summary(rows) -> dict:
    a = np.array(rows, float)
    return {"mean_best_fitness": round(float(a[:, 0].mean()), 2), "best": round(float(a[:, 0].min()), 2),
            "worst": round(float(a[:, 0].max()), 2), "mean_wall_s": round(float(a[:, 1].mean()), 3),
            "mean_nfev": float(a[:, 2].mean())}


def main() -> None:
    robot, scene = Robot.default(), load_scene(SCENE)
    q0, q_goal = endpoint_configurations(robot, scene)
    problem = PlanningProblem(robot, scene, q0, scene.goal, goal_configuration=q_goal)
    out = {"bench": "planner", "scene": SCENE, "seeds": len(SEEDS)}
    for name, ops in SETTINGS.items():
        rows = {"code": [], "scipy_de": []} | ({"de": []} if name == "table1" else {})
        for seed in SEEDS:
            rows["code"].append(_timed(_ours, solve_code, problem, seed, *ops, groups=problem.groups))
            if "de" in rows:
                rows["de"].append(_timed(_ours, solve_de, problem, seed, *ops, popsize=POPULATION))
            budget = rows["code"][-1][2]
            rows["scipy_de"].append(_timed(_scipy, problem, seed, budget, *ops))
        block = {"strategy": ops[0], "mutation": ops[1], "recombination": ops[2]}
        block |= {k: _summary(r) for k, r in rows.items()}
        mean = {k: block[k]["mean_best_fitness"] for k in rows}
        block["code_beats_scipy_de"] = mean["code"] < mean["scipy_de"]
        out[name] = block
    t1 = out["table1"]
    out["code_over_de"] = round(t1["code"]["mean_best_fitness"] / t1["de"]["mean_best_fitness"], 3)
    # The strongest reference: scipy with its own defaults, against CoDE in each setting.
    ref = out["scipy"]["scipy_de"]["mean_best_fitness"]
    out["code_beats_scipy_defaults"] = {name: out[name]["code"]["mean_best_fitness"] < ref
                                        for name in SETTINGS}
    plans = []
    for seed in SEEDS:
        p = plan(robot, scene, "code", rng=seed, preset="paper")
        search_s = p.info["solver"]["timings"]["total_s"]
        plans.append((p.metrics["time_s"], search_s, p.metrics["collision_free"]))
    p = np.array(plans, float)
    out["plan_table1"] = {"mean_wall_s": round(float(p[:, 0].mean()), 3),
                          "mean_search_s": round(float(p[:, 1].mean()), 3),
                          "collision_free": int(p[:, 2].sum()), "goal_s": 2.0}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
