"""Shared test fixtures: the default robot, random configurations, figure clean-up."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")


import matplotlib.pyplot as plt  # noqa: E402
import numpy as np
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from tdcr_planner import (
    Robot,  # noqa: E402
    )
from tdcr_planner.planning.planner import plan
from tdcr_planner.world.scene import Scene

# Deterministic property tests: CI must not find a new counterexample on each run.
settings.register_profile("ci", derandomize=True, deadline=None, max_examples=60)
settings.load_profile("ci")


@pytest.fixture
def robot() -> Robot:
    return Robot.default()


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def plan_dict():
    from tdcr_planner.io.files import to_jsonable

    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    return to_jsonable(plan(robot, scene, "code", rng=0, maxiter=1, popsize=4).to_dict())
