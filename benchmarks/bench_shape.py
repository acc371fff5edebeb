"""Shape estimation on plants the estimator was not tuned on: both simulated robots, random parameters.

For each plant model (the 42-vertebra friction chain and the Cosserat rod),
``SETS + 1`` parameter sets are drawn at random from the ranges below. The
calibrated estimator is calibrated on one run of the first set (seed
``CALIBRATION_SEED``, markers at :data:`~tdcr_planner.experiments.table4.MARKER_ARC_LENGTHS`);
every other set is evaluated, on its own seed and trajectory, with table 4's
protocol (:func:`tdcr_planner.experiments.table4.measure`: random
configurations approached through a random intermediate one, held, 6 points
at i L / 6 compared with the true backbone) for the constant-curvature model
of the encoders, the paper's UKF and the calibrated estimator, all three on
the same measurements. Held out by construction: ``measure`` refuses a run
the model was calibrated on, and the evaluated parameter sets are checked to
differ from the calibration's. Prints one JSON line: per plant and method the
MAE, RMSE and max point error (mm and % of the length) pooled over the
evaluated sets, the per-point MAE (6 points, base to tip), the mean
estimator step (predict + update, ``time.perf_counter`` around the two calls
in every cycle of the evaluation runs), the targets and the parameter sets. ``late_tracker``: the
calibration run once more with its tip poses :data:`LATE_ROWS` periods late, calibrated with each
pose compared with the model at the encoders it was measured at and at its row's own (what
``calibrate`` did before it read the ``pose_*`` columns), each evaluated on the same sets.

``python benchmarks/bench_shape.py [--sets N] [--configurations N] [--calibration-configurations N]
[--seed S]``
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from tdcr_planner.estimation.calibration import CalibrationLog, ShapeModel, fit_shape_model
from tdcr_planner.experiments.table4 import CALIBRATION_SEED, MARKER_ARC_LENGTHS, calibrate_on_run, measure
from tdcr_planner.model.robot import Robot

#: The late tracker's calibrations: the calibration run's tip poses this many rows (periods) late.
LATE_ROWS = 2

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


def late_calibrations(robot: Robot, n_configurations: int, lag: int) -> dict[str, ShapeModel]:
    """The calibration run (:func:`calibrate_on_run`'s) with its tip poses ``lag`` rows late, as a
    tracker's latency makes them, calibrated with each pose compared with the model at the
    encoders it was measured at (``late_at_pose``: what ``calibrate`` reads from a log's
    ``pose_*`` columns) and at its row's own (``late_at_row``: what it did before)."""
    data = measure(robot, n_configurations, CALIBRATION_SEED, markers=MARKER_ARC_LENGTHS)
    rec = data["log"]
    enc = rec["encoders"]
    tips = np.vstack([np.full((lag, 6), np.nan), rec["tips"][:-lag]])
    at_pose = np.vstack([np.repeat(enc[:1], lag, axis=0), enc[:-lag]])
    s = np.asarray(MARKER_ARC_LENGTHS, dtype=float)

    def fit(pose: np.ndarray | None) -> ShapeModel:
        log = CalibrationLog(np.arange(len(enc)), rec["t"], enc, tips, rec["markers"], s, [], pose)
        return fit_shape_model(robot, log, runs=[data["run_id"]])
    return {"late_at_pose": fit(at_pose), "late_at_row": fit(None)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=3, help="evaluated parameter sets per plant (default 3)")
    parser.add_argument("--configurations", type=int, default=10, help="configurations per set (default 10)")
    parser.add_argument("--calibration-configurations", type=int, default=20,
                        help="configurations of the calibration run (default 20)")
    parser.add_argument("--seed", type=int, default=18,
                        help="seed of the parameter-set draws (default 18; docs/calibration.md: 18-22)")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    out: dict = {"benchmark": "shape", "seed": args.seed, "sets": args.sets,
                 "configurations_per_set": args.configurations,
                 "calibration_configurations": args.calibration_configurations}
    length = Robot().total_length
    for model, ranges in RANGES.items():
        draws = [{key: round(float(rng.uniform(lo, hi)), 4) for key, (lo, hi) in ranges.items()}
                 for _ in range(args.sets + 1)]
        calibration_set, sets = draws[0], draws[1:]
        assert calibration_set not in sets  # evaluated on robots it was not calibrated on
        robot = Robot(plant={"model": model, **calibration_set}, source=f"<{model} calibration set>")
        shape_model = calibrate_on_run(robot, args.calibration_configurations, CALIBRATION_SEED)
        late = late_calibrations(robot, args.calibration_configurations, LATE_ROWS)
        errors: dict[str, list] = {"ukf": [], "cc": [], "cal": [], **{name: [] for name in late}}
        steps: dict[str, list] = {"ukf": [], "cal": []}
        for k, params in enumerate(sets):
            robot = Robot(plant={"model": model, **params}, source=f"<{model} set {k}>")
            data = measure(robot, args.configurations, seed=100 + k, shape_model=shape_model)
            for name in ("ukf", "cc", "cal"):
                errors[name].append(data[f"{name}_errors"])
            for name in steps:
                steps[name].append(data[f"{name}_step_ms"])
            for name, late_model in late.items():  # the same robot, trajectory and noise
                errors[name].append(measure(robot, args.configurations, seed=100 + k,
                                            shape_model=late_model)["cal_errors"])
        result = {name: _metrics(np.concatenate(errors[key]), length)
                  for name, key in (("constant_curvature", "cc"), ("ukf", "ukf"), ("calibrated", "cal"))}
        cal, ukf = result["calibrated"], result["ukf"]
        ratio = ukf["MAE_mm"] / cal["MAE_mm"]
        step = float(np.mean(steps["cal"]))
        out[model] = {**result, "ratio_ukf_over_calibrated": round(ratio, 3),
                      "step_ms": {"ukf": round(float(np.mean(steps["ukf"])), 3),
                                  "calibrated": round(step, 3)},
                      "targets": {"calibrated_MAE_percent_max": 0.6, "ratio_min": 2.0, "step_ms_max": 1.0,
                                  "met": cal["MAE_percent"] <= 0.6 and ratio >= 2.0 and step <= 1.0},
                      "calibration": {"run": shape_model.calibration_runs, "parameters": calibration_set,
                                      "prior_degree": shape_model.degree,
                                      "decay": round(shape_model.decay, 4),
                                      "prior_cv_rmse_mm": round(float(shape_model.calibration[
                                          "prior_cv_rmse_mm"]), 3)},
                      "late_tracker": {"rows_late": LATE_ROWS, **{
                          f"calibrated_{name}_MAE_mm": round(float(np.concatenate(errors[name]).mean()), 3)
                          for name in late}},
                      "parameter_sets": sets}
    out.update(wall_s=round(time.perf_counter() - t0, 1),
               load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)], cpus=os.cpu_count())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
