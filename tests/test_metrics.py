"""The shared path metrics (paper Table 3): length, curvature std gamma (eq. 44), kappa."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.planning import metrics as pm
from tdcr_planner.planning.plan import Plan, plan_metrics
from tdcr_planner.world.scene import Scene

ROBOT = Robot.default()


def circle(radius: float, n: int, arc: float = 1.5 * np.pi) -> np.ndarray:
    t = np.linspace(0.0, arc, n)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t), np.full(n, 250.0)])


def test_path_length_of_a_polyline():
    assert pm.path_length([[0, 0, 0], [3, 4, 0], [3, 4, 12]]) == pytest.approx(17.0)
    assert pm.path_length([[1, 2, 3]]) == 0.0


def test_resample_keeps_ends_and_spaces_evenly():
    p = np.array([[0, 0, 0], [10.0, 0, 0], [10, 5.0, 0]])
    r = pm.resample_path(p, 2.0)
    assert np.allclose(r[0], p[0]) and np.allclose(r[-1], p[-1])
    assert len(r) == 9  # 15 mm in ceil(15 / 2) = 8 equal steps
    assert np.allclose(np.linalg.norm(np.diff(r, axis=0), axis=1)[[0, 1, 2, 3, 4, 6, 7]], 15 / 8)
    # The step across the corner is its chord: resampling cuts corners by less than the spacing.
    assert np.linalg.norm(r[6] - r[5]) == pytest.approx(np.hypot(0.625, 1.25))
    # Duplicated points are dropped, a path shorter than the spacing keeps its two ends.
    assert len(pm.resample_path(np.array([[0, 0, 0], [0, 0, 0], [1.0, 0, 0]]), 2.0)) == 2
    with pytest.raises(ValueError, match=r"^spacing must be > 0, got 0$"):
        pm.resample_path(p, 0)


def test_menger_curvature_of_points_on_a_circle_is_one_over_radius():
    c = pm.discrete_curvature(circle(40.0, 50))
    assert c.shape == (48,)
    assert np.allclose(c, 1 / 40.0, rtol=1e-12)
    assert np.allclose(pm.discrete_curvature([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 0]]), 0.0)


def spline_curvature(p, spacing=pm.DEFAULT_SPACING_MM):
    return pm.discrete_curvature(pm.resample_path(p, spacing, kind="spline"))


@pytest.mark.parametrize("radius", [20.0, 50.0, 120.0])
def test_gamma_of_a_circle_is_zero_and_its_curvature_one_over_radius(radius):
    p = circle(radius, 4000)
    assert pm.curvature_std(p) < 1e-6
    assert np.allclose(spline_curvature(p), 1 / radius, rtol=1e-4)


@pytest.mark.parametrize("radius", [20.0, 50.0, 120.0])
def test_gamma_of_a_coarsely_sampled_circle_is_still_near_zero(radius):
    # Every 4 mm, as a planner's dense sequence may be: the spline recovers the circle, while
    # linear resampling would see chords and vertices and report about 0.6 / R.
    p = circle(radius, int(1.5 * np.pi * radius / 4) + 1)
    assert pm.curvature_std(p) < 0.01 / radius
    assert np.mean(spline_curvature(p)) == pytest.approx(1 / radius, rel=2e-3)
    linear = np.std(pm.discrete_curvature(pm.resample_path(p)))
    assert linear == pytest.approx(0.6 / radius, rel=0.1)


def test_spline_resampling_keeps_the_ends_and_the_spacing():
    p = circle(50.0, 30)
    r = pm.resample_path(p, 2.0, kind="spline")
    assert np.allclose(r[[0, -1]], p[[0, -1]])
    assert np.allclose(np.linalg.norm(np.diff(r, axis=0), axis=1), 2.0, rtol=1e-2)
    assert np.allclose(np.linalg.norm(r[:, :2], axis=1), 50.0, atol=1e-3)  # on the circle
    with pytest.raises(ValueError, match=r"^unknown kind 'cubic' \(valid: 'linear', 'spline'\)$"):
        pm.resample_path(p, 2.0, kind="cubic")


def test_gamma_of_a_straight_line_is_zero():
    p = np.linspace([0.0, 0.0, 200.0], [40.0, -30.0, 260.0], 37)
    assert pm.curvature_std(p) < 1e-12
    assert pm.curvature_std(p[:2]) == 0.0  # two points: a line
    assert pm.curvature_std(p[:1]) == 0.0 and pm.curvature_std(np.zeros((0, 3))) == 0.0
    with pytest.raises(ValueError, match=r"^spacing must be > 0, got -1$"):
        pm.curvature_std(p, -1)


def legs(step: float) -> np.ndarray:
    """Two straight 20 mm legs at 90 degrees, given every ``step`` mm."""
    n = int(round(20 / step)) + 1
    return np.concatenate([np.linspace([0.0, 0, 0], [20.0, 0, 0], n),
                           np.linspace([20.0, 0, 0], [20.0, 20, 0], n)[1:]])


def test_gamma_of_a_cornered_polyline_is_large_and_set_by_the_spacing():
    # As an RRT* plan's tip path: the curvature peaks at the corner (about angle / spacing) and
    # vanishes along the legs, the same however densely the polyline is given.
    c = spline_curvature(legs(1.0))
    assert c.size == 19 and np.argmax(c) == 9
    assert c.max() == pytest.approx((np.pi / 2) / 2.0, rel=0.25)
    assert np.all(c[:6] < 1e-3) and np.all(c[-6:] < 1e-3)
    g = pm.curvature_std(legs(1.0))
    assert g > 0.1
    for step in (0.5, 2.0):
        assert pm.curvature_std(legs(step)) == pytest.approx(g, rel=0.1)
    # A quarter circle between the same ends is smooth.
    t = np.linspace(0, np.pi / 2, 32)[:, None]
    arc = np.hstack([20 * np.sin(t), 20 * (1 - np.cos(t)), 0 * t])
    assert pm.curvature_std(arc) < 1e-4


@pytest.mark.parametrize(("length", "time", "paper"), [
    (210.8, 11.2, 4.23), (201.9, 18.4, 2.69), (249.8, 42.3, 0.95),
    (170.4, 27.2, 2.16), (207.3, 33.1, 1.46), (176.9, 37.5, 1.51),
])
def test_kappa_reproduces_the_papers_table3_column(length, time, paper):
    assert pm.kappa(length, time) == pytest.approx(paper, abs=0.01)  # the paper rounds to 2 digits


def test_kappa_formula_and_degenerate_inputs():
    assert pm.kappa(100.0, 2.0) == pytest.approx(1e4 / 200.0)
    assert np.isnan(pm.kappa(0.0, 1.0)) and np.isnan(pm.kappa(100.0, 0.0))


def test_gamma_does_not_depend_on_how_a_method_samples_a_smooth_path():
    def helix(n):
        t = np.linspace(0, 1, n)
        return np.column_stack([30 * np.cos(3 * t), 30 * np.sin(3 * t), 250 - 40 * t])

    g = pm.curvature_std(helix(1000))
    assert g < 1e-4  # a helix has constant curvature
    for n in (300, 50, 25):  # down to about 4 mm apart
        assert abs(pm.curvature_std(helix(n)) - g) < 1e-4
    assert pm.path_length(helix(25)) == pytest.approx(pm.path_length(helix(1000)), rel=2e-3)


def test_plan_metrics_are_the_same_functions_for_every_method():
    q = np.linspace([0.3, 0.5, 0.2, -0.4, 10.0], [0.6, 1.2, 0.5, 0.3, 30.0], 120)
    scene = Scene(centers=[[200.0, 0, 0]], radii=[5.0], clearance=2.0, goal=ROBOT.tip_position(q[-1]))
    plans = [Plan.build(method, 1, ROBOT, scene, q[[0, -1]], q, fitness=f, time_s=t, evaluations=n)
             for method, f, t, n in (("code", 5.0, 12.0, 3000), ("rrtstar", 99.0, 12.0, 800))]
    a, b = (p.metrics for p in plans)
    tip = ROBOT.tip_position(q)
    for m in (a, b):
        assert m["tip_path_length_mm"] == pm.path_length(tip)
        assert m["curvature_std"] == pm.curvature_std(tip)
        assert m["kappa"] == pm.kappa(pm.path_length(tip), 12.0)
        assert m["goal_error_mm"] == pytest.approx(0.0, abs=1e-12)
        assert m["collision_free"] is True
    same = ("tip_path_length_mm", "curvature_std", "min_clearance_mm", "collision_free", "goal_error_mm",
            "kappa")
    assert {k: a[k] for k in same} == {k: b[k] for k in same}
    assert plan_metrics(ROBOT, scene, q, fitness=0, time_s=12.0, evaluations=0)["curvature_std"] \
        == a["curvature_std"]
