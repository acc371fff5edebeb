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
period (100 Hz: 5 ms), and the run must stay safe. ``stepping``: the hybrid run once through
:func:`tdcr_planner.simulate` and once as a :class:`tdcr_planner.ClosedLoop` stepped by hand
(``start``, ``step`` until ``done``, ``finish``), wall time per cycle against the compute the loop
times (the rest: the simulated robot, the ground truth, the recorder; simulate's also certifies the
plan and its timed reference first), the cycles per wall-clock second either way (the simulated
link does not wait for the period), and whether the two runs agree. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import tdcr_planner as tp
from tdcr_planner.control import CONTROLLERS, Reference
from tdcr_planner.estimation.calibrated_model import CalibratedEstimator
from tdcr_planner.experiments.table4 import CALIBRATION_SEED, calibrate_on_run
from tdcr_planner.pipeline import open_link

#: Goals as fractions of the period: (mean, p99) at the paper's 25 Hz, and p99 at a faster rate.
GOAL_MEAN, GOAL_P99 = 0.10, 0.20
GOAL_P99_FAST = 0.50


def _per_cycle(res, wall_s: float) -> dict:
    """Wall time per cycle, its part outside the timed compute, and cycles per second of a run."""
    compute_s = float(np.sum(res.estimator_ms) + np.sum(res.refiner_ms)) / 1e3
    return {"wall_s": round(wall_s, 3), "wall_ms_per_cycle": round(1e3 * wall_s / res.cycles, 3),
            "outside_compute_ms_per_cycle": round(1e3 * (wall_s - compute_s) / res.cycles, 3),
            "cycles_per_s": round(res.cycles / wall_s, 1)}


def stepping(plan, rate: float) -> dict:
    """The hybrid through simulate and stepped by hand: the same session, timed both ways."""
    period = 1.0 / rate
    t = time.perf_counter()
    simulated = tp.simulate(plan, refiner="mpc", seed=0, rate=rate)
    simulate_s = time.perf_counter() - t
    link = open_link("sim", plan, seed=0, period=period)
    controller = CONTROLLERS["mpc"](plan.robot, plan.scene, period)
    t = time.perf_counter()
    with tp.ClosedLoop(plan, link, controller, reference=Reference.from_plan(plan, period)) as loop:
        loop.start()
        while not loop.done:
            loop.step()
        stepped = loop.finish()
    stepped_s = time.perf_counter() - t
    same = (simulated.cycles == stepped.cycles and simulated.status_counts == stepped.status_counts
            and np.array_equal(simulated.true_gaps, stepped.true_gaps))
    return {"cycles": stepped.cycles, "simulate": _per_cycle(simulated, simulate_s),
            "stepped": _per_cycle(stepped, stepped_s), "same_run": bool(same)}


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
    out["stepping"] = stepping(p, rate)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
