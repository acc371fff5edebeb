"""``move`` open loop and closed loop on simulated robots whose bodies stray from the model.

The robot stands at a plan's goal (the default planner's plan, seed 0, of case1, case2 and
case3) and is moved back to the plan's start, as after a run. For each plant model (the
42-vertebra friction chain and the Cosserat rod), ``--sets`` parameter sets are drawn from
bench_shape's ranges; each move is made twice on the same plant from the same state: with
``refiner="none"`` (the route streamed open loop) and with the default ``refiner="mpc"``
(the route run as ``run`` runs a plan: UKF on the tip pose, MPC refiner). The true body's
clearance to the obstacles is read after every simulated period of both (the settling at the
target included). Prints one JSON line: per plant and mode the smallest and the median true
clearance over the moves, the moves whose true body entered an obstacle and those that came
closer than the scene's required clearance, the mean final encoder error and the mean
duration, with the certificates' clearances beside them.

``python benchmarks/bench_move.py [--sets N] [--seed S]``
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import tdcr_planner as tp
from bench_shape import RANGES
from tdcr_planner.link.sim import SimLink
from tdcr_planner.robot import Robot

CASES = ("case1", "case2", "case3")


class WatchedLink(SimLink):
    """A simulated robot whose true clearance is recorded after every period, mm."""

    def __init__(self, robot: Robot, scene, **kwargs) -> None:
        super().__init__(robot, **kwargs)
        self.scene, self.gaps = scene, []

    def receive(self):
        fb = super().receive()
        body = self.truth().backbone
        self.gaps.append(float(self.scene.geometry.gaps(body, 0.5 * self.robot.outer_diameter).min()))
        return fb


def _summary(moves: list[dict], required: dict) -> dict:
    true = np.array([m["true_min_mm"] for m in moves])
    return {"true_min_mm": round(float(true.min()), 3), "true_median_mm": round(float(np.median(true)), 3),
            "intrusions": int(np.sum(true < 0)),
            "below_required": int(sum(m["true_min_mm"] < required[m["case"]] for m in moves)),
            "final_error_mm_mean": round(float(np.mean([m["final_error_mm"] for m in moves])), 4),
            "duration_s_mean": round(float(np.mean([m["duration_s"] for m in moves])), 2),
            "moves": len(moves)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=3, help="parameter sets per plant (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the parameter-set draws (default 0)")
    args = parser.parse_args()
    if args.sets < 1:
        parser.error(f"--sets must be at least 1, got {args.sets}")
    rng = np.random.default_rng(args.seed)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    plans = {case: tp.plan(Robot.default(), tp.load_scene(case), rng=0) for case in CASES}
    required = {case: p.scene.clearance for case, p in plans.items()}
    out: dict = {"benchmark": "move", "seed": args.seed, "sets": args.sets, "cases": list(CASES),
                 "certified_clearance_mm": {}}
    for model, ranges in RANGES.items():
        draws = [{key: round(float(rng.uniform(lo, hi)), 4) for key, (lo, hi) in ranges.items()}
                 for _ in range(args.sets)]
        moves: dict[str, list] = {"open_loop": [], "closed_loop": []}
        for k, params in enumerate(draws):
            robot = Robot(plant={"model": model, **params}, source=f"<{model} set {k}>")
            for case, plan in plans.items():
                for mode, refiner in (("open_loop", "none"), ("closed_loop", "mpc")):
                    link = WatchedLink(robot, plan.scene, rng=k, q_a0=plan.actuations[-1])
                    result = tp.move(plan, link, refiner=refiner)
                    out["certified_clearance_mm"][f"{case}: {result.approach.route}"] = round(
                        result.approach.certificate.min_clearance_mm, 3)
                    moves[mode].append({"case": case, "true_min_mm": min(link.gaps),
                                        "final_error_mm": result.final_error_mm,
                                        "duration_s": len(link.gaps) * link.period})
        out[model] = {mode: _summary(m, required) for mode, m in moves.items()}
        out[model]["parameter_sets"] = draws
    out.update(required_clearance_mm=required, wall_s=round(time.perf_counter() - t0, 1),
               load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
