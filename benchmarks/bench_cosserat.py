"""The Cosserat-rod plant: time per warm-started solve along a 25 Hz trajectory, and its shapes.

Reports (one JSON line): the mean, median and max time of one ``step`` (one
warm-started solve) of :class:`CosseratPlant` with its default parameters
along a 25 Hz trajectory like table 4's (a random configuration every second,
reached at the rate limits, then held), the same over the steps in which the
tendons moved (a step that moves none, or only z_T, solves nothing), the
root-finder iterations of those, how far the frictionless,
equal-tension rod is from the constant-curvature model (max over the body, mm)
and the constant-curvature model's tip error on the plant with friction (mean
and max, mm and % of the length). The machine's load average is in the line:
read the times with it.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.cosserat import CosseratParams, CosseratPlant

STEPS = 200
PERIOD = 0.04


def _targets(robot: Robot, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """A new random actuation target every second (25 steps), each repeated until the next, (5,) mm."""
    out: list[np.ndarray] = []
    for _ in range(0, n, 25):
        q = [rng.uniform(0.1, 1.4), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 1.4),
             rng.uniform(-np.pi, np.pi), rng.uniform(0, 50)]
        out.extend([robot.to_actuation(q)] * 25)
    return out[:n]


def frictionless_agreement(robot: Robot, rng: np.random.Generator, n: int = 5,
                           tolerance: float = 1e-10) -> float:
    """Max distance (mm) of the frictionless stiff-tendon rod from constant curvature, n configurations."""
    params = CosseratParams(friction_coefficient=0.0, routing_wrap_per_mm=0.0, tendon_stiffness=1e12,
                            tolerance=tolerance)
    s = np.linspace(0.0, robot.total_length, 60)
    worst = 0.0
    for _ in range(n):
        q = np.array([rng.uniform(0.1, 1.5), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 1.5),
                      rng.uniform(-np.pi, np.pi), rng.uniform(0, 50)])
        plant = CosseratPlant(robot, params, q_a0=robot.to_actuation(q))
        worst = max(worst, float(np.abs(plant.backbone(s) - robot.body_points(q, s)).max()))
    return worst


def main() -> None:
    robot = Robot.default()
    rng = np.random.default_rng(0)
    load_before = os.getloadavg()[0]
    targets = _targets(robot, STEPS, rng)
    plant = CosseratPlant(robot)
    times: list[float] = []
    iterations: list[int] = []
    tip: list[float] = []
    moved: list[bool] = []
    for target in targets:
        before = plant.q_a[:4].copy()
        t0 = time.perf_counter()
        plant.step(target, PERIOD)
        times.append(time.perf_counter() - t0)
        moved.append(bool(np.any(plant.q_a[:4] != before)))
        if moved[-1]:
            iterations.append(plant.solution.iterations)
        cc_tip = robot.tip_position(robot.to_configuration(plant.q_a))
        tip.append(float(np.linalg.norm(plant.tip_pose()[0] - cc_tip)))
    times_ms, moving, tip_errors = 1e3 * np.array(times), np.array(moved), np.array(tip)
    print(json.dumps({
        "benchmark": "cosserat",
        "steps": STEPS,
        "step_ms_mean": round(float(times_ms.mean()), 2),
        "step_ms_median": round(float(np.median(times_ms)), 2),
        "step_ms_max": round(float(times_ms.max()), 2),
        "moving_steps": int(np.sum(moving)),
        "moving_step_ms_mean": round(float(times_ms[moving].mean()), 2),
        "moving_step_ms_median": round(float(np.median(times_ms[moving])), 2),
        "iterations_mean": round(float(np.mean(iterations)), 2),
        "target_step_ms": 20.0,
        "frictionless_cc_max_mm": float(f"{frictionless_agreement(robot, rng):.3g}"),
        "cc_tip_error_mm_mean": round(float(tip_errors.mean()), 3),
        "cc_tip_error_mm_max": round(float(tip_errors.max()), 3),
        "cc_tip_error_percent_mean": round(float(100 * tip_errors.mean() / robot.total_length), 2),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
    }))


if __name__ == "__main__":
    main()
