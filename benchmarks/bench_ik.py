"""Batched (mid, tip) IK against per-target scipy.optimize.least_squares, in one run.

Prints one JSON line: throughputs (targets/s), their ratio against the fairer of the two
scipy baselines (see ``main``), worst residuals, and
the Gaussian-fit variant's worst residual. Goal: ratio >= 100 at <= 1e-6 mm.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import random_configurations  # noqa: E402
from tdcr_planner import Robot  # noqa: E402
from tdcr_planner.model import kinematics as kin  # noqa: E402
from tdcr_planner.model.ik import _segment2_start, segment1_from_mid  # noqa: E402


def main(n: int = 10_000, n_scipy: int = 300, seed: int = 0) -> dict:
    robot = Robot.default()
    q_true = random_configurations(robot, n, seed)
    tip, mid = robot.tip_position(q_true), robot.mid_position(q_true)

    robot.inverse(tip[:10], mid[:10])  # warm-up (imports, caches)
    t0 = time.perf_counter()
    res = robot.inverse(tip, mid)
    t_ours = time.perf_counter() - t0

    # scipy references, per target, timed on a subset (plenty for a rate):
    # (a) the whole problem: 5 unknowns, mid and tip residuals, joint limits, from the straight robot;
    # (b) our decomposition: segment 1 and z_T in closed form, then segment 2 (u2, v2) by
    #     least_squares from the same in-plane start ours uses. (b) is the fairer, harder baseline.
    lo = np.array([0, -np.pi, 0, -np.pi, robot.z_min])
    hi = np.array([robot.bend_max, np.pi, robot.bend_max, np.pi, robot.z_max])
    x0 = np.array([0.3, 0.0, 0.3, 0.0, 0.5 * (robot.z_min + robot.z_max)])
    full_err, split_err = [], []
    t0 = time.perf_counter()
    for k in range(n_scipy):
        def fun(x, k=k):
            return np.concatenate([robot.tip_position(x) - tip[k], robot.mid_position(x) - mid[k]])
        sol = least_squares(fun, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        full_err.append(float(np.linalg.norm(robot.tip_position(sol.x) - tip[k])))
    t_full = (time.perf_counter() - t0) / n_scipy * n
    t0 = time.perf_counter()
    for k in range(n_scipy):
        th1, ph1, z, _ = segment1_from_mid(robot, mid[k])
        w = np.array([th1 * np.cos(ph1), th1 * np.sin(ph1), 0.0, 0.0, z])
        w[2:4] = _segment2_start(robot, w, tip[k])

        def fun2(uv, w=w, k=k):
            return kin.body_points(robot.geometry, np.r_[w[:2], uv, w[4]], [robot.total_length])[0] - tip[k]
        sol = least_squares(fun2, w[2:4], xtol=1e-12, ftol=1e-12, gtol=1e-12)
        split_err.append(float(np.linalg.norm(fun2(sol.x))))
    t_split = (time.perf_counter() - t0) / n_scipy * n

    gauss = robot.inverse(tip, mid, segment1="gaussian")
    return {
        "benchmark": "ik",
        "targets": n,
        "ours_targets_per_s": n / t_ours,
        "scipy_least_squares_targets_per_s": n / t_split,
        "scipy_full_problem_targets_per_s": n / t_full,
        "scipy_targets_timed": n_scipy,
        "ratio": t_split / t_ours,
        "ratio_vs_full_problem": t_full / t_ours,
        "ours_success_rate": float(res.success.mean()),
        "ours_worst_tip_residual_mm": float(res.residual_mm.max()),
        "ours_worst_mid_residual_mm": float(res.mid_residual_mm.max()),
        "scipy_worst_tip_residual_mm": max(split_err),
        "scipy_full_problem_success_rate": float(np.mean(np.array(full_err) < 1e-6)),
        "gaussian_fit_worst_tip_residual_mm": float(gauss.residual_mm.max()),
        "ours_us_per_target": 1e6 * t_ours / n,
    }


if __name__ == "__main__":
    print(json.dumps(main()))
