"""One shape-UKF step (predict + update): ours against filterpy's on the same model.

Both filters run the same measurement model (:func:`shape_tip_pose`), the
same noise, sigma points (Van der Merwe, alpha 0.01, beta 2) and the same
sequence of encoders and tip poses from the simulated robot; filterpy
evaluates the sigma points one by one, ours in one call. Prints one JSON line.
"""

from __future__ import annotations

import json
import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from tdcr_planner.estimation.shape_model import shape_tip_pose
from tdcr_planner.estimation.ukf import PAPER_Q, PAPER_R, ShapeEstimator
from tdcr_planner.link.sim import SimLink
from tdcr_planner.model.robot import Robot

STEPS = 400
REPEATS = 5


def _measurements(robot, n):
    link = SimLink(robot, rng=0)
    link.open()
    rng = np.random.default_rng(1)
    out, target = [], link.plant.encoders()
    for k in range(n):
        if k % 50 == 0:
            q = [rng.uniform(0.2, 1.3), rng.uniform(-np.pi, np.pi), rng.uniform(0.2, 1.3),
                 rng.uniform(-np.pi, np.pi), rng.uniform(0, 50)]
            target = robot.to_actuation(q)
        link.send(target)
        fb = link.receive()
        out.append((fb.encoders, np.concatenate([fb.tip_position, fb.tip_direction])))
    return out


def main() -> None:
    robot = Robot.default()
    data = _measurements(robot, STEPS)

    def run_ours():
        est = ShapeEstimator(robot, gate=None)
        t0 = time.perf_counter()
        for enc, z in data:
            est.predict()
            est.update(z, enc)
        return time.perf_counter() - t0, est.x

    def run_filterpy():
        ukf = UnscentedKalmanFilter(dim_x=4, dim_z=6, dt=0.04, fx=lambda x, dt: x,
                                    hx=lambda x, enc: np.concatenate(shape_tip_pose(robot, enc, x)),
                                    points=MerweScaledSigmaPoints(4, alpha=0.01, beta=2.0, kappa=0.0))
        ukf.x, ukf.P, ukf.Q, ukf.R = np.zeros(4), 0.1 * np.eye(4), PAPER_Q.copy(), PAPER_R.copy()
        t0 = time.perf_counter()
        for enc, z in data:
            ukf.predict()
            ukf.update(z, enc=enc)
        return time.perf_counter() - t0, ukf.x

    ours, theirs = [], []
    for _ in range(REPEATS):  # interleaved, best of REPEATS: both see the same machine load
        t, x_ours = run_ours()
        ours.append(t)
        t, x_ref = run_filterpy()
        theirs.append(t)
    t_ours, t_ref = min(ours) / STEPS, min(theirs) / STEPS
    print(json.dumps({
        "bench": "ukf_step",
        "steps": STEPS,
        "ours_ms": round(1e3 * t_ours, 4),
        "filterpy_ms": round(1e3 * t_ref, 4),
        "speedup": round(t_ref / t_ours, 2),
        "target_speedup": 5.0,
        "paper_ms": 3.7,
        "max_state_difference": float(np.abs(x_ours - x_ref).max()),
    }))


if __name__ == "__main__":
    main()
