"""A planning method registered by a user (the user guide's recipe) plans through ``tp.plan``."""

from __future__ import annotations

import numpy as np
import pytest

import tdcr_planner as tp
from test_user_shape import RECIPES, guide_recipe


@pytest.fixture
def straight(monkeypatch, capsys):
    """The recipe's straight planner, registered for one test (the registry is restored after it)."""
    monkeypatch.setattr(tp.METHODS, "_entries", dict(tp.METHODS._entries))
    exec(compile(guide_recipe("How to add a planner"), str(RECIPES), "exec"), {})
    assert capsys.readouterr().out.startswith("False ")
    return tp.METHODS["straight"]


def test_a_registered_planner_plans_certified_plans_through_tp_plan(straight):
    robot = tp.load_robot()
    case1 = tp.load_scene("case1")
    p = tp.plan(robot, case1, method="straight", rng=3)
    assert (p.method, p.seed) == ("straight", 3)
    assert not p.certificate.collision_free and not p.ok  # the straight motion meets the sphere
    empty = tp.Scene(obstacles=[], clearance=2.0, start=case1.start, goal=case1.goal)
    free = tp.plan(robot, empty, method="straight")
    assert free.ok and free.configurations.shape == (31, 5)
    np.testing.assert_allclose(free.metrics.goal_error_mm, 0.0, atol=0.5)


def test_an_unknown_method_lists_the_registered_ones(straight):
    message = r"unknown planning method 'curvy' \(valid: code, de, .*straight\)"
    with pytest.raises(tp.InputError, match=message):
        tp.plan(tp.load_robot(), tp.load_scene("case1"), method="curvy")
