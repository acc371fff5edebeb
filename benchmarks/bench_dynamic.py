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
largest); per method the runs that did not succeed (plant, scene, result, goal error mm).

``blocking``: the same plans once more, each scene given one more sphere (:func:`blocking_sphere`)
on a collision course with the plan's own run: moving from t = 0 at 5-30 mm/s, it passes through a
backbone point of the reference (past 0.3 robot lengths, in the middle half of the motion) when the
robot does at the reference's nominal timing, so that going on at that timing collides; and a robot
that waits at its start for one of the replanner's waits (0.4-4 s) and then runs the reference
keeps a certified clearance + 3 mm from it and from the scene's other moving spheres. It starts
clear of the whole swept body and leaves the workspace. A scene where no such sphere was found in
200 draws is left out (counted). The moving family's spheres mostly cross behind the robot; these
show what replanning is for. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

import tdcr_planner as tp
from tdcr_planner.campaign.generator import _segment_distance, generate_scenes, timed_clearance
from tdcr_planner.control.reference import Reference
from tdcr_planner.control.replan import ReplanSettings
from tdcr_planner.control.watchdog import RobotFault
from tdcr_planner.pipeline import DEFAULT_RATE_HZ
from tdcr_planner.world.motion import LinearMotion
from tdcr_planner.world.obstacles import Sphere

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
    result: str  # safe, collided, stopped (could not keep clearance), not_certified, fault: <kind>
    goal_mm: float = float("nan")
    kept: bool = False
    replans: int = 0
    used: int = 0
    latencies: list[float] = field(default_factory=list)
    compute_p99_fraction: float = float("nan")

    @property
    def success(self) -> bool:
        return self.result == "safe" and self.goal_mm <= GOAL_MM


def run_one(plan: tp.Plan, method: str, plant: str, scene: tp.Scene | None = None) -> Outcome:
    refiner, replan = METHODS[method]
    settings = tp.SimulationSettings(plant=plant, replan=ReplanSettings(enabled=replan))
    scene = plan.scene if scene is None else scene
    out = Outcome(method, plant, scene.name, "")
    try:
        res = tp.simulate(plan, scene, refiner=refiner, seed=0, settings=settings)
    except tp.ClearanceLostError:
        out.result = "stopped"
        return out
    except tp.NotCertifiedError:
        out.result = "not_certified"
        return out
    except RobotFault as e:  # a check of the robot stopped it (hold, bye): on a simulated one, falsely
        out.result = f"fault: {e.fault}"
        return out
    s = res.summary()
    out.result, out.goal_mm = s.result, s.final_tip_error_mm
    out.kept = s.result == "safe" and s.min_true_clearance_mm >= scene.clearance
    if res.replan is not None:
        out.replans, out.used = res.replan.replans, res.replan.used
        out.latencies = [x for x in res.replan.latencies_ms if np.isfinite(x)]
    out.compute_p99_fraction = s.compute_ms_p99 / 40.0
    return out


def blocking_sphere(plan: tp.Plan, gen: np.random.Generator, draws: int = 200) -> Sphere | None:
    """A sphere on a collision course with ``plan``'s reference at its nominal timing that a robot
    waiting at its start avoids (module docstring), or None when ``draws`` candidates gave none."""
    robot, scene = plan.robot, plan.scene
    settings = tp.SimulationSettings()
    ref = Reference.from_plan(plan, 1.0 / DEFAULT_RATE_HZ, speed=settings.speed, tip_speed=settings.tip_speed,
                              hold_s=0.0)
    q = robot.to_configuration(ref.actuation)
    t = ref.period * np.arange(len(q))
    body = robot.backbone(q, 12)  # (M, P, 3)
    tree = cKDTree(body.reshape(-1, 3))
    L, body_r = robot.total_length, 0.5 * robot.outer_diameter
    s = robot.backbone_arc_lengths(12)
    axis = np.array([[0.0, 0.0, robot.base_length + z] for z in (robot.z_min, robot.z_max)])
    reach = np.arange(0.0, 3.0 * L, 2.0)
    M = len(q)
    for _ in range(draws):
        i, j = int(gen.integers(M // 4, 3 * M // 4)), int(gen.choice(np.flatnonzero(s >= 0.3 * L)))
        d = gen.normal(size=3)
        d /= np.linalg.norm(d)
        speed, radius = gen.uniform(5.0, 30.0), gen.uniform(8.0, 14.0)
        start = body[i, j] - t[i] * speed * d  # where it is at t = 0, moving from then on
        if tree.query(start)[0] - radius - body_r < scene.clearance + 5.0:
            continue
        ahead = body[i, j] + reach[:, None] * d
        # out of reach, as the generator's moving spheres leave: every point of the bending segments
        # lies within a robot length of the stem tops' axis
        out = _segment_distance(ahead, *axis) - radius
        exits = np.flatnonzero(out >= L + body_r + scene.clearance)
        if not len(exits):
            continue
        sphere = Sphere(start, radius=float(radius),
                           motion=LinearMotion(speed * d, 0.0, float(t[i] + reach[exits[0]] / speed)))
        alone = tp.Scene(obstacles=[sphere], clearance=scene.clearance)
        if timed_clearance(robot, alone, q, t, target_mm=0.0) >= 0.0:
            continue  # not blocking after all (it cannot be: it meets the backbone point)
        # the wait must keep clear of the scene's other moving spheres too, which cross behind a
        # robot on time and so meet one that is late
        moving = tp.Scene(obstacles=[*(ob for ob in scene.obstacles if ob.motion is not None), sphere],
                          clearance=scene.clearance)
        for wait in ReplanSettings().waits_s:
            waited = timed_clearance(robot, moving, np.vstack([q[:1], q]), np.concatenate([[0.0], t + wait]),
                                     target_mm=scene.clearance + 3.0)
            if waited >= scene.clearance + 3.0:
                return sphere
    return None


def summarize(outcomes: list[Outcome]) -> dict:
    out = {}
    for method in METHODS:
        runs = [o for o in outcomes if o.method == method and o.result != "not_certified"]
        n = len(runs)
        entry: dict = {"runs": n,
                       "success": round(sum(o.success for o in runs) / n, 3) if n else None,
                       "kept": round(sum(o.kept for o in runs) / n, 3) if n else None,
                       "intrusions": sum(o.result == "collided" for o in runs),
                       "stopped": sum(o.result == "stopped" for o in runs),
                       "faults": sum(o.result.startswith("fault") for o in runs)}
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
    gen = np.random.default_rng(seed)
    blocked = []
    for plan in plans:
        sphere = blocking_sphere(plan, gen)
        if sphere is not None:
            scene = plan.scene
            blocked.append((plan, tp.Scene(obstacles=[*scene.obstacles, sphere], clearance=scene.clearance,
                                           name=f"{scene.name}-blocked")))
    t1 = time.perf_counter()
    blocking = [run_one(plan, method, plant, scene) for plan, scene in blocked for plant in PLANTS
                for method in METHODS]
    out = {"bench": "dynamic", "scenes": n_scenes, "planned": len(plans), "left_out_not_certified": left_out,
           "planning_s": round(planning_s, 1), "runs_s": round(t1 - t0 - planning_s, 1),
           "methods": summarize(outcomes)}
    m = out["methods"]
    ratio = _ratio(m)
    out["success_ratio_replan_to_no_replan"] = None if ratio is None else round(ratio, 2)
    b = summarize(blocking)
    ratio_b = _ratio(b)
    out["blocking"] = {"scenes": len(blocked), "left_out_no_sphere": len(plans) - len(blocked),
                       "runs_s": round(time.perf_counter() - t1, 1), "methods": b,
                       "success_ratio_replan_to_no_replan": None if ratio_b is None else round(ratio_b, 2)}
    out["targets"] = dict(TARGETS)
    out["met"] = {"replan_success": (m["replan"]["success"] or 0) >= TARGETS["replan_success_min"],
                  "success_ratio": ratio is not None and ratio >= TARGETS["success_ratio_min"],
                  "blocking_success_ratio": ratio_b is not None and ratio_b >= TARGETS["success_ratio_min"],
                  "replan_p99": (m["replan"].get("replan_ms_p99") or 0) <= TARGETS["replan_p99_ms_max"],
                  "loop_p99": (m["replan"].get("loop_p99_fraction") or 0) <= TARGETS["loop_p99_fraction_max"]}
    out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    return out


def _ratio(methods: dict) -> float | None:
    """Success with replanning over success without (None when the latter is 0)."""
    base = methods["no_replan"]["success"]
    return methods["replan"]["success"] / base if base else None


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
