"""Shared test fixtures: the default robot, random configurations, figure clean-up."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from tdcr_planner import Robot  # noqa: E402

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
