"""Helpers shared by the tests (import as ``from helpers import ...``)."""

from __future__ import annotations

import numpy as np

from tdcr_planner import Robot


def random_configurations(robot: Robot, n: int, rng) -> np.ndarray:
    """n configurations uniformly within the joint limits, (n, 5)."""
    rng = np.random.default_rng(rng)
    return np.column_stack([
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(robot.z_min, robot.z_max, n),
    ])
