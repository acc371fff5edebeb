"""Among moving obstacles: hybrid + replanning vs hybrid without it vs NSP vs open loop.

    python benchmarks/bench_dynamic.py [--quick] [--scenes N] [--seed S]

Scenes: ``N`` (default 10; ``--quick``: 4) scenes of the generator's ``moving`` family (a sparse
scene plus 1-3 spheres crossing the certified motion's swept body at 5-30 mm/s, seed ``S``), each
planned once by the default planner (``tp.plan``, rng 0) for the obstacles at t = 0; a plan that is
not certified collision-free there is left out (counted). Each plan runs on the friction and the
Cosserat plant (their defaults) through ``tp.simulate`` with the simulated tracker (40 ms latency,
0.5 mm noise): ``replan`` the hybrid (mpc) with replanning, ``no_replan`` the hybrid with
``ReplanSettings(enabled=False)``, ``nsp`` and ``none`` (open loop) the paper's baselines without
replanning.

Per method: runs; ``success`` the share that reached the goal within 1 mm with the true body never
inside an obstacle (a run stopped because it could not keep clearance is no success); ``kept`` the
share whose true body kept the scene's clearance throughout; intrusions; stops (exit 6). For the
replanning runs: replans per run, their latency p50/p99 over all replans, how many were used, and
the loop's compute p99 as a fraction of the 40 ms period (the median over the runs, and the
largest); per method the runs that did not succeed (plant, scene, result, goal error mm). Prints
one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

import tdcr_planner as tp
from tdcr_planner.campaign.generator import generate_scenes
from tdcr_planner.control.replan import ReplanSettings

METHODS = {"replan": ("mpc", True), "no_replan": ("mpc", False), "nsp": ("nsp", False),
           "none": ("none", False)}
PLANTS = ("friction", "cosserat")
GOAL_MM = 1.0
TARGETS = {"replan_success_min": 0.95, "success_ratio_min": 2.0, "replan_p99_ms_max": 200.0,
           "loop_p99_fraction_max": 0.5}


@dataclass
class Outcome:
    method: str
    plant: str
    scene: str
    result: str  # safe, collided, stopped (could not keep clearance), not_certified
    goal_mm: float = float("nan")
    kept: bool = False
    replans: int = 0
    used: int = 0
    latencies: list[float] = field(default_factory=list)
    compute_p99_fraction: float = float("nan")

    @property
    def success(self) -> bool:
        return self.result == "safe" and self.goal_mm <= GOAL_MM


def run_one(plan: tp.Plan, method: str, plant: str) -> Outcome:
    refiner, replan = METHODS[method]
    settings = tp.SimulationSettings(plant=plant, replan=ReplanSettings(enabled=replan))
    out = Outcome(method, plant, plan.scene.name, "")
    try:
        res = tp.simulate(plan, refiner=refiner, seed=0, settings=settings)
    except tp.ClearanceLostError:
        out.result = "stopped"
        return out
    except tp.NotCertifiedError:
        out.result = "not_certified"
        return out
    s = res.summary()
    out.result, out.goal_mm = s.result, s.final_tip_error_mm
    out.kept = s.result == "safe" and s.min_true_clearance_mm >= plan.scene.clearance
    if res.replan is not None:
        out.replans, out.used = res.replan.replans, res.replan.used
        out.latencies = [x for x in res.replan.latencies_ms if np.isfinite(x)]
    out.compute_p99_fraction = s.compute_ms_p99 / 40.0
    return out


def summarize(outcomes: list[Outcome]) -> dict:
    out = {}
    for method in METHODS:
        runs = [o for o in outcomes if o.method == method and o.result != "not_certified"]
        n = len(runs)
        entry: dict = {"runs": n,
                       "success": round(sum(o.success for o in runs) / n, 3) if n else None,
                       "kept": round(sum(o.kept for o in runs) / n, 3) if n else None,
                       "intrusions": sum(o.result == "collided" for o in runs),
                       "stopped": sum(o.result == "stopped" for o in runs)}
        if method == "replan" and n:
            lat = [x for o in runs for x in o.latencies]
            p99s = [o.compute_p99_fraction for o in runs]
            entry.update(replans_per_run=round(sum(o.replans for o in runs) / n, 2),
                         used_per_run=round(sum(o.used for o in runs) / n, 2),
                         replan_ms_p50=round(float(np.percentile(lat, 50)), 1) if lat else None,
                         replan_ms_p99=round(float(np.percentile(lat, 99)), 1) if lat else None,
                         loop_p99_fraction=round(float(np.nanmedian(p99s)), 3),
                         loop_p99_fraction_max=round(float(np.nanmax(p99s)), 3))
        entry["failures"] = [[o.plant, o.scene, o.result, round(o.goal_mm, 2)] for o in runs if not o.success]
        out[method] = entry
    return out


def bench(n_scenes: int, seed: int) -> dict:
    robot = tp.load_robot()
    t0 = time.perf_counter()
    plans, left_out = [], 0
    for scene in generate_scenes(robot, "moving", n_scenes, rng=seed):
        plan = tp.plan(robot, scene, rng=0, progress=None)
        if plan.certify(scene.at(0.0)).collision_free:
            plans.append(plan)
        else:
            left_out += 1
    planning_s = time.perf_counter() - t0
    outcomes = [run_one(plan, method, plant) for plan in plans for plant in PLANTS for method in METHODS]
    out = {"bench": "dynamic", "scenes": n_scenes, "planned": len(plans), "left_out_not_certified": left_out,
           "planning_s": round(planning_s, 1), "runs_s": round(time.perf_counter() - t0 - planning_s, 1),
           "methods": summarize(outcomes)}
    m = out["methods"]
    ratio = (m["replan"]["success"] / m["no_replan"]["success"]) if m["no_replan"]["success"] else None
    out["success_ratio_replan_to_no_replan"] = None if ratio is None else round(ratio, 2)
    out["targets"] = dict(TARGETS)
    out["met"] = {"replan_success": (m["replan"]["success"] or 0) >= TARGETS["replan_success_min"],
                  "success_ratio": ratio is not None and ratio >= TARGETS["success_ratio_min"],
                  "replan_p99": (m["replan"].get("replan_ms_p99") or 0) <= TARGETS["replan_p99_ms_max"],
                  "loop_p99": (m["replan"].get("loop_p99_fraction") or 0) <= TARGETS["loop_p99_fraction_max"]}
    out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 scenes")
    ap.add_argument("--scenes", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n = args.scenes if args.scenes is not None else (4 if args.quick else 10)
    print(json.dumps(bench(n, args.seed)))


if __name__ == "__main__":
    main()
