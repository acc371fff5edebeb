"""Per-cycle compute time of the closed loop: UKF estimator + refiner, against the 40 ms period.

The hybrid loop (UKF + MPC/SQP refiner) runs the CoDE plan of the built-in
``case3`` scene (seed 0, the default preset) on the simulated friction robot
(seed 0); the NSP baseline and the open loop run the same plan and robot side
by side. Per cycle the loop times the estimator (predict, update, estimated
body) and the controller (everything from the estimated body to the command);
the simulated robot, the log and the ground-truth check are not counted.
Goal: mean <= 10 % (4 ms) and p99 <= 20 % (8 ms) of the period for the
hybrid (the paper: 25.8 ms mean). Prints one JSON line.
"""

from __future__ import annotations

import json

import numpy as np

import tdcr_planner as tp

GOAL_MEAN, GOAL_P99 = 0.10, 0.20


def main() -> None:
    p = tp.plan(tp.load_robot(), tp.load_scene("case3"), "code", rng=0)
    out = {"bench": "loop", "scene": "case3", "plan_collision_free": p.metrics.collision_free}
    for name in ("mpc", "nsp", "none"):
        res = tp.simulate(p, refiner=name, seed=0)
        total = res.estimator_ms + res.refiner_ms
        period_ms = 1e3 / 25.0
        key = {"mpc": "hybrid", "nsp": "nsp", "none": "open_loop"}[name]
        out[key] = {
            "cycles": res.cycles, "result": res.summary().result,
            "estimator_ms_mean": round(float(np.mean(res.estimator_ms)), 3),
            "controller_ms_mean": round(float(np.mean(res.refiner_ms)), 3),
            "controller_ms_p99": round(float(np.percentile(res.refiner_ms, 99)), 3),
            "total_ms_mean": round(float(np.mean(total)), 3),
            "total_ms_p99": round(float(np.percentile(total, 99)), 3),
            "mean_fraction_of_period": round(float(np.mean(total)) / period_ms, 4),
            "p99_fraction_of_period": round(float(np.percentile(total, 99)) / period_ms, 4),
        }
    h = out["hybrid"]
    met = h["mean_fraction_of_period"] <= GOAL_MEAN and h["p99_fraction_of_period"] <= GOAL_P99
    out["goal"] = {"mean_fraction": GOAL_MEAN, "p99_fraction": GOAL_P99, "met": met}
    out["paper_mean_ms"] = 25.8
    print(json.dumps(out))


if __name__ == "__main__":
    main()
