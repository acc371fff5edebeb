"""Test-only pieces of the UDP link tests: an ideal plant and sensors, and loop-like drivers."""

from __future__ import annotations

import time

import numpy as np

from tdcr_planner.link.base import Feedback
from tdcr_planner.model.robot import Robot

ROBOT = Robot.default()


class IdealPlant:
    """Test-only plant: follows its set point exactly (server mechanics, not physics)."""

    limit_hit = False

    def __init__(self, q_a0):
        self.q_a = np.array(q_a0, dtype=float)
        self.steps = []

    def step(self, q_a, dt):
        self.steps.append(np.array(q_a))
        self.q_a = np.array(q_a, dtype=float)


class IdealSensors:
    """Test-only sensors: exact encoders and constant-curvature tip pose."""

    def measure(self, plant, t):
        q = ROBOT.to_configuration(plant.q_a)
        return Feedback(t, plant.q_a.copy(), ROBOT.tip_position(q), ROBOT.tip_direction(q), 0)


def wait_for(predicate, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return False


def run_cycles(link, n, target_fn):
    """Drive the link like the loop does: send, sleep one period, receive."""
    fbs = []
    for k in range(n):
        link.send(target_fn(k))
        time.sleep(link.period)
        fbs.append(link.receive())
    return fbs
