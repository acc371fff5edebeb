"""``move`` open loop and closed loop on simulated robots whose bodies stray from the model.

The robot is moved back to a plan's start (the default planner's plan, seed 0, of case1, case2
and case3) from two states: standing at the plan's goal (``from_goal``: a fresh plant placed
there) and where a closed-loop ``run`` of the plan left it (``after_run``: the workflow run,
move, run again; the plant keeps its friction state). For each plant model (the 42-vertebra
friction chain and the Cosserat rod), ``--sets`` parameter sets are drawn from bench_shape's
ranges; each move is made twice from the same state: with ``refiner="none"`` (the route streamed
open loop) and with the default ``refiner="mpc"`` (the route run as ``run`` runs a plan: UKF on
the tip pose, MPC refiner). The true body's clearance to the obstacles is read after every
simulated period of the move (the settling at the target included). Prints one JSON line: per
plant, start and mode the smallest and the median true clearance over the moves, the moves whose
true body entered an obstacle and those that came closer than the scene's required clearance,
the moves refused or stopped (an exception; they count in no clearance), the mean final encoder
error and the mean duration, with the certificates' clearances beside them.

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
from tdcr_planner.link.base import LinkError
from tdcr_planner.link.sim import SimLink
from tdcr_planner.model.robot import Robot

CASES = ("case1", "case2", "case3")
STARTS = ("from_goal", "after_run")
MODES = {"open_loop": "none", "closed_loop": "mpc"}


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
    done = [m for m in moves if "error" not in m]
    true = np.array([m["true_min_mm"] for m in done])
    return {"true_min_mm": round(float(true.min()), 3), "true_median_mm": round(float(np.median(true)), 3),
            "intrusions": int(np.sum(true < 0)),
            "below_required": int(sum(m["true_min_mm"] < required[m["case"]] for m in done)),
            "final_error_mm_mean": round(float(np.mean([m["final_error_mm"] for m in done])), 4),
            "duration_s_mean": round(float(np.mean([m["duration_s"] for m in done])), 2),
            "moves": len(moves), "stopped": [m["error"] for m in moves if "error" in m]}


def _move(plan, robot, seed: int, start: str, refiner: str, certified: dict) -> dict:
    """One move back to ``plan``'s start from ``start`` ("from_goal" or "after_run")."""
    at = plan.actuations[-1] if start == "from_goal" else plan.actuations[0]
    link = WatchedLink(robot, plan.scene, rng=seed, q_a0=at)
    if start == "after_run":
        tp.simulate(plan, plan.scene, "mpc", link)
        link.gaps = []  # the move's alone
    case = plan.scene.name
    try:
        result = tp.move(plan, link, refiner=refiner)
    except (tp.NotCertifiedError, LinkError) as exc:
        return {"case": case, "error": f"{case} {start} {refiner}: {exc}"}
    cert = result.approach.certificate
    certified[f"{case} {start}: {result.approach.route}"] = round(cert.min_clearance_mm, 3)
    return {"case": case, "true_min_mm": min(link.gaps), "final_error_mm": result.final_error_mm,
            "duration_s": len(link.gaps) * link.period}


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
        moves: dict[tuple[str, str], list] = {(start, mode): [] for start in STARTS for mode in MODES}
        for k, params in enumerate(draws):
            robot = Robot(plant={"model": model, **params}, source=f"<{model} set {k}>")
            for plan in plans.values():
                for (start, mode), done in moves.items():
                    done.append(_move(plan, robot, k, start, MODES[mode], out["certified_clearance_mm"]))
        out[model] = {start: {mode: _summary(moves[start, mode], required) for mode in MODES}
                      for start in STARTS}
        out[model]["parameter_sets"] = draws
    out.update(required_clearance_mm=required, wall_s=round(time.perf_counter() - t0, 1),
               load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
