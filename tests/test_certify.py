"""Certified continuous clearance: never above the true minimum, close to it, used by plans and run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import dense_min_gap
from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.io.files import to_jsonable
from tdcr_planner.model import kinematics as kin
from tdcr_planner.planning.certify import certify, points_per_segment_for
from tdcr_planner.planning.endpoints import endpoint_configurations
from tdcr_planner.planning.plan import Plan
from tdcr_planner.world.scene import Scene, load_scene

ROBOT = Robot.default()
#: Another geometry: long thin segments, short link, wide bend range.
OTHER = Robot.from_dict({**ROBOT.to_dict(), "geometry": {
    **ROBOT.to_dict()["geometry"], "segment1_length": 110.0, "segment2_length": 60.0, "link_length": 4.0,
    "tip_length": 12.0, "outer_diameter": 7.0}})


def _random_interval(robot, rng, kind: str) -> np.ndarray:
    q = np.column_stack([rng.uniform(0, robot.bend_max, 2), rng.uniform(-np.pi, np.pi, 2),
                         rng.uniform(0, robot.bend_max, 2), rng.uniform(-np.pi, np.pi, 2),
                         rng.uniform(robot.z_min, robot.z_max, 2)])
    if kind == "through zero":  # opposite azimuths: the line in (u, v) crosses theta = 0
        q[1, 1], q[1, 3] = q[0, 1] + np.pi, q[0, 3] + np.pi
    elif kind == "small":  # a few mm of motion, as between dense plan samples
        q[1] = q[0] + rng.normal(size=5) * [0.05, 0.1, 0.05, 0.1, 1.0]
        q[1] = robot.clip_configuration(q[1])
    elif kind == "still":
        q[1] = q[0]
    return q


def _sphere_near(robot, q, rng) -> Scene:
    """A sphere near the body at a random instant of the interval (some intersect it)."""
    w = kin.configuration_to_uv(q)
    s = [rng.random() * robot.total_length]
    p = kin.body_points(robot.geometry, w[0] + rng.random() * (w[1] - w[0]), s)
    return Scene(centers=p[0] + rng.normal(size=3) * 12.0, radii=[rng.uniform(2.0, 15.0)], clearance=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("robot", [ROBOT, OTHER], ids=["default", "other"])
def test_certified_bound_is_never_above_the_dense_brute_force_minimum(robot):
    rng = np.random.default_rng(7)
    kinds = ["random", "through zero", "small", "still"]
    slack = []
    for i in range(1000):
        q = _random_interval(robot, rng, kinds[i % 4])
        scene = _sphere_near(robot, q, rng)
        cert = certify(robot, scene, q)
        brute = dense_min_gap(robot, scene, q)
        assert cert.min_clearance_mm <= brute + 1e-9, (kinds[i % 4], q.tolist(), scene.centers.tolist())
        assert cert.min_clearance_mm <= cert.upper_bound_mm
        slack.append(brute - cert.min_clearance_mm)
    # Close, too: the brute force itself sits a little above the true minimum.
    assert np.median(slack) < 0.06 and np.max(slack) < 0.5


_ANGLE = st.floats(-np.pi, np.pi)
_BEND = st.floats(0.0, float(ROBOT.bend_max))
_CONFIG = st.tuples(_BEND, _ANGLE, _BEND, _ANGLE, st.floats(ROBOT.z_min, ROBOT.z_max))


@settings(max_examples=120, deadline=None)
@given(a=_CONFIG, b=_CONFIG, where=st.tuples(st.floats(0, 1), st.floats(0, 1)),
       offset=st.tuples(*[st.floats(-20, 20)] * 3), radius=st.floats(1.0, 20.0))
def test_property_certified_bound_belowdense_min_gap(a, b, where, offset, radius):
    """Hypothesis' intervals and spheres (shrunk to the simplest failing one, should one fail)."""
    q = np.array([a, b])
    w = kin.configuration_to_uv(q)
    p = kin.body_points(ROBOT.geometry, w[0] + where[0] * (w[1] - w[0]), [where[1] * ROBOT.total_length])[0]
    scene = Scene(centers=p + np.array(offset), radii=[radius], clearance=1.0)
    assert certify(ROBOT, scene, q).min_clearance_mm <= dense_min_gap(ROBOT, scene, q, 160, 200) + 1e-9


def test_straight_robot_at_the_origin_of_bending_space():
    """An interval from theta = 0 to theta = 0 through nothing but z_T motion: exact to the tolerance."""
    q = np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, -2.0, 40.0]])
    # Sphere beside the straight robot: the gap is known in closed form, at every instant the same.
    scene = Scene(centers=[[30.0, 0.0, 200.0]], radii=[10.0], clearance=2.0)
    cert = certify(ROBOT, scene, q)
    assert 30.0 - 6.0 - 10.0 - 0.05 <= cert.min_clearance_mm <= 14.0 + 1e-9
    assert cert.collision_free and cert.within_limits and cert.obstacle == 0


def test_tolerance_controls_the_gap_to_the_upper_bound():
    plan = Plan.load("tests/data/case3_plan_seed1.json")
    for tol in (0.2, 0.05):
        cert = certify(plan.robot, plan.scene, plan.configurations, tolerance_mm=tol)
        assert 0 <= cert.upper_bound_mm - cert.min_clearance_mm <= tol + 1e-9
        assert cert.points_per_segment == points_per_segment_for(plan.robot, tol)
    with pytest.raises(ValueError, match="tolerance_mm must be > 0"):
        certify(plan.robot, plan.scene, plan.configurations, tolerance_mm=0.0)


def test_limits_and_empty_scenes():
    q = np.array([[0.5, 0.0, 0.5, 0.0, 10.0], [0.5, 0.0, 0.5, 0.0, 10.0 + 1e3]])  # z_T far above z_max
    free = certify(ROBOT, Scene(), q)
    assert free.min_clearance_mm == np.inf and not free.within_limits and not free.collision_free
    assert certify(ROBOT, Scene(), q[:1]).collision_free


def _penetrating_between_samples() -> Plan:
    """Two configurations far apart with a sphere on the body's path half way: the samples are clear."""
    q = np.array([[0.9, 0.0, 0.3, 0.0, 10.0], [0.9, 2.0, 0.3, 2.0, 10.0]])
    w = kin.configuration_to_uv(q)
    half = kin.body_points(ROBOT.geometry, 0.5 * (w[0] + w[1]), [ROBOT.total_length])[0]
    scene = Scene(centers=[half], radii=[4.0], clearance=2.0, name="between")
    return Plan.build("test", None, ROBOT, scene, q, q, fitness=0.0, time_s=0.0, evaluations=0)


def test_a_plan_clear_at_its_samples_but_not_between_them_is_not_collision_free():
    p = _penetrating_between_samples()
    assert p.scene.clearance_of(ROBOT, p.configurations, 16).minimum.min() > 10.0  # the old check passed
    assert not p.metrics["collision_free"] and p.metrics["min_clearance_mm"] < -4.0
    assert p.certificate is not None and p.certificate.interval == 0 and 0.4 < p.certificate.t < 0.6
    back = Plan.from_dict(json.loads(json.dumps(to_jsonable(p.to_dict()))))
    assert back.certificate == p.certificate


def test_run_refuses_a_plan_that_is_not_certified(tmp_path, capsys):
    path = _penetrating_between_samples().save(tmp_path / "plan.json")
    log = tmp_path / "run.csv"
    assert main(["run", "--plan", str(path), "--log", str(log)]) == 3
    err = capsys.readouterr().err
    assert "is not certified collision-free" in err and "nothing moved" in err and not log.exists()


@pytest.mark.slow
def test_the_paper_preset_plan_that_passes_between_samples_is_refused_and_not_repaired():
    """case3 seed 0, Table 1: the 31-sample check saw >= 2 mm; the continuous motion comes within ~0.5 mm.

    The paper preset writes its 31-sample plan as searched (not collision-free); the default preset's
    repair (denser spline samples) would keep a denser sequence only if that one were certified.
    """
    from tdcr_planner.planning import planner

    scene = load_scene("case3")
    p = planner.plan(ROBOT, scene, "code", rng=0, preset="paper")
    assert p.info["repair"]["samples_tried"] == [31] and p.configurations.shape == (31, 5)
    assert scene.clearance_of(ROBOT, p.configurations, 16).minimum.min() >= scene.clearance  # old check
    assert not p.metrics["collision_free"] and p.metrics["min_clearance_mm"] < scene.clearance
    assert p.certificate.points_per_segment >= 16
    q0, q_goal = endpoint_configurations(ROBOT, scene)
    problem = planner.PlanningProblem(ROBOT, scene, q0, scene.goal, goal_configuration=q_goal)
    x = np.concatenate([p.key_frames[1:-1].ravel(), p.key_frames[-1, [0, 1, 4]]])
    trajectory, cert, record = planner._certified(problem, x, repair=True)
    assert record["samples_tried"] == [31, 61, 121] and not cert.collision_free
    assert record["samples"] == 31 and not record["repaired"]  # no denser sequence was certified
    np.testing.assert_allclose(trajectory.configurations, p.configurations, atol=1e-9)


def test_batched_refinement_gives_the_same_certificate(monkeypatch):
    """Sub-intervals a few at a time (a memory bound) certify what one batch does, to the tolerance."""
    from tdcr_planner.planning import certify as module

    plan = Plan.load("tests/data/case3_plan_seed1.json")
    whole = certify(plan.robot, plan.scene, plan.configurations)
    monkeypatch.setattr(module, "_BATCH_ENTRIES", 1)  # 16 items a batch
    small = certify(plan.robot, plan.scene, plan.configurations)
    assert small.min_clearance_mm <= small.upper_bound_mm
    assert abs(small.min_clearance_mm - whole.min_clearance_mm) <= whole.tolerance_mm
    assert small.upper_bound_mm - small.min_clearance_mm <= small.tolerance_mm + 1e-9
