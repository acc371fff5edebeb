"""Per-cycle compute time of the closed loop: UKF estimator + refiner, against the control period.

    python benchmarks/bench_loop.py [--rate HZ]     (default 25 Hz, the paper's; 40 ms)

The hybrid loop (UKF + MPC/SQP refiner) runs the CoDE plan of the built-in
``case3`` scene (seed 0, the default preset) on the simulated friction robot
(seed 0); the NSP baseline and the open loop run the same plan and robot side
by side, and the hybrid once more with the calibrated estimator
(``hybrid_calibrated``: calibrated on table 4's calibration run of the same
robot model, :func:`tdcr_planner.experiments.table4.calibrate_on_run`). Per
cycle the loop times the estimator (predict, update, estimated body) and the
controller (everything from the estimated body to the command);
the simulated robot, the log and the ground-truth check are not counted.
Goal at 25 Hz: mean <= 10 % (4 ms) and p99 <= 20 % (8 ms) of the period for
the hybrid, with either estimator (the paper: 25.8 ms mean); at a faster rate: p99 <= 50 % of the
period (100 Hz: 5 ms), and the run must stay safe. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import tdcr_planner as tp
from tdcr_planner.estimation.calibrated_model import CalibratedEstimator
from tdcr_planner.experiments.table4 import CALIBRATION_SEED, calibrate_on_run

#: Goals as fractions of the period: (mean, p99) at the paper's 25 Hz, and p99 at a faster rate.
GOAL_MEAN, GOAL_P99 = 0.10, 0.20
GOAL_P99_FAST = 0.50


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=25.0, help="control rate, Hz (default 25)")
    rate = ap.parse_args().rate
    p = tp.plan(tp.load_robot(), tp.load_scene("case3"), "code", rng=0)
    out = {"bench": "loop", "scene": "case3", "rate_hz": rate,
           "plan_collision_free": p.metrics.collision_free}
    period_ms = 1e3 / rate
    model = calibrate_on_run(p.robot, 20, CALIBRATION_SEED)
    for key, name in (("hybrid", "mpc"), ("hybrid_calibrated", "mpc"), ("nsp", "nsp"), ("open_loop", "none")):
        estimator = CalibratedEstimator(p.robot, model) if key == "hybrid_calibrated" else None
        res = tp.simulate(p, refiner=name, seed=0, rate=rate, estimator=estimator)
        total = res.estimator_ms + res.refiner_ms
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
    hybrids = (out["hybrid"], out["hybrid_calibrated"])
    if rate <= 25.0:
        met = all(h["mean_fraction_of_period"] <= GOAL_MEAN and h["p99_fraction_of_period"] <= GOAL_P99
                  for h in hybrids)
        out["goal"] = {"mean_fraction": GOAL_MEAN, "p99_fraction": GOAL_P99, "met": met}
    else:
        met = all(h["p99_fraction_of_period"] <= GOAL_P99_FAST and h["result"] == "safe" for h in hybrids)
        out["goal"] = {"p99_fraction": GOAL_P99_FAST, "safe": True, "met": met}
    out["paper_mean_ms"] = 25.8
    print(json.dumps(out))


if __name__ == "__main__":
    main()
