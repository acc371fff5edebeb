"""Helpers shared by the tests (import as ``from helpers import ...``)."""

from __future__ import annotations

import numpy as np

from tdcr_planner import Robot
from tdcr_planner import kinematics as kin


def random_configurations(robot: Robot, n: int, rng) -> np.ndarray:
    """n configurations uniformly within the joint limits, (n, 5)."""
    rng = np.random.default_rng(rng)
    return np.column_stack([
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(0, robot.bend_max, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(robot.z_min, robot.z_max, n),
    ])


def dense_min_gap(robot: Robot, scene, q, steps: int = 240, points: int = 240) -> float:
    """Smallest gap (mm) over a grid of instants and body points of the motion through q (M, 5).

    An upper bound of the true minimum, written without the certificate's pieces: the motion is linear
    in bending vectors (actuation) between rows, the body the set of balls around backbone points,
    each gap a point-to-sphere distance.
    """
    w = kin.configuration_to_uv(q)
    t = np.linspace(0.0, 1.0, steps)[:, None, None]
    wt = (w[:-1] + t * (w[1:] - w[:-1])).reshape(-1, 5)
    pts = kin.body_points(robot.geometry, wt, np.linspace(0.0, robot.total_length, points))
    d = np.linalg.norm(pts[:, :, None, :] - scene.centers, axis=-1).min(axis=(0, 1))
    return float(np.min(d - 0.5 * robot.outer_diameter - scene.radii))
