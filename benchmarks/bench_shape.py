"""Shape estimation on plants the estimator was not tuned on: both simulated robots, random parameters.

For each plant model (the 42-vertebra friction chain and the Cosserat rod) and
each of ``SETS`` parameter sets drawn at random from the ranges below, table 4's
protocol (:func:`tdcr_planner.experiments.table4.measure`: random
configurations approached through a random intermediate one, held, 6 points at
i L / 6 compared with the true backbone) is run for the constant-curvature
model of the encoders and the paper's UKF. Prints one JSON line: per plant and
method the MAE, RMSE and max point error (mm and % of the length) pooled over
the sets, the per-point MAE (6 points, base to tip), and the parameter sets.

``python benchmarks/bench_shape.py [--sets N] [--configurations N]``
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from tdcr_planner.experiments.table4 import measure
from tdcr_planner.robot import Robot

#: Ranges the parameter sets are drawn from (uniform), per plant model.
RANGES = {
    "friction": {"friction_coefficient": (0.1, 0.4), "joint_stiffness": (30.0, 50.0), "twist": (0.0, 0.25),
                 "tendon_stiffness": (150.0, 300.0), "stiffness_spread": (0.0, 0.2)},
    "cosserat": {"friction_coefficient": (0.05, 0.15), "bending_stiffness": (110.0, 180.0),
                 "tendon_stiffness": (150.0, 300.0), "pretension": (0.3, 0.8),
                 "routing_wrap_per_mm": (0.001, 0.005), "routing_helix_per_mm": (0.0, 0.003)},
}


def _metrics(errors: np.ndarray, length: float) -> dict:
    """MAE, RMSE, max (mm and %) and per-point MAE of point errors (n, 6), mm."""
    mae, rmse, worst = float(errors.mean()), float(np.sqrt(np.mean(errors**2))), float(errors.max())
    return {"MAE_mm": round(mae, 3), "RMSE_mm": round(rmse, 3), "max_mm": round(worst, 3),
            "MAE_percent": round(100 * mae / length, 3), "RMSE_percent": round(100 * rmse / length, 3),
            "per_point_MAE_mm": [round(float(v), 3) for v in errors.mean(axis=0)]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=3, help="parameter sets per plant (default 3)")
    parser.add_argument("--configurations", type=int, default=10, help="configurations per set (default 10)")
    args = parser.parse_args()
    rng = np.random.default_rng(18)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    out: dict = {"benchmark": "shape", "sets": args.sets, "configurations_per_set": args.configurations}
    for model, ranges in RANGES.items():
        errors: dict[str, list] = {"ukf": [], "cc": []}
        sets = []
        for k in range(args.sets):
            params = {key: round(float(rng.uniform(lo, hi)), 4) for key, (lo, hi) in ranges.items()}
            robot = Robot(plant={"model": model, **params}, source=f"<{model} set {k}>")
            data = measure(robot, args.configurations, seed=100 + k)
            errors["ukf"].append(data["ukf_errors"])
            errors["cc"].append(data["cc_errors"])
            sets.append(params)
        length = Robot().total_length
        out[model] = {"constant_curvature": _metrics(np.concatenate(errors["cc"]), length),
                      "ukf": _metrics(np.concatenate(errors["ukf"]), length), "parameter_sets": sets}
    out.update(wall_s=round(time.perf_counter() - t0, 1),
               load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)], cpus=os.cpu_count())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
