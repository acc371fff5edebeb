"""Frozen core values: a Scene or Plan changes only through dataclasses.replace, which the
certificate then sees; plan files read and write the typed certificate and verdict unchanged."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.io.files import to_jsonable
from tdcr_planner.planning.certify import Certificate, certify
from tdcr_planner.planning.plan import Plan, Verdict
from tdcr_planner.planning.planner import PRESETS, PlannerSettings, get_preset, plan
from tdcr_planner.world.obstacles import Box, Mesh
from tdcr_planner.world.scene import Scene

DATA = Path(__file__).parent / "data"
ROBOT = Robot.default()
Q = np.array([[0.4, 0.0, 0.3, 0.0, 10.0], [0.6, 0.5, 0.4, 0.5, 15.0]])


def _scene() -> Scene:
    return Scene(centers=[[200.0, 0.0, 0.0]], radii=[5.0], clearance=2.0, goal=ROBOT.tip_position(Q[-1]),
                 start_configuration=Q[0], name="far")


def test_a_scene_cannot_be_changed_in_place():
    scene = _scene()
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.clearance = 0.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        scene.obstacles.append(scene.obstacles[0])  # type: ignore[attr-defined]
    for array in (scene.goal, scene.start_configuration, scene.centers, scene.radii):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    given = np.array([1.0, 2.0, 3.0])
    held = Scene(goal=given)
    given[0] = 5.0  # the scene holds a copy: the caller's array stays the caller's
    assert held.goal is not None and held.goal[0] == 1.0


def test_a_replaced_scene_is_certified_with_its_new_obstacles():
    """The hole of a mutable scene: an obstacle appended to scene.obstacles was not seen by certify."""
    scene = _scene()
    assert certify(ROBOT, scene, Q).collision_free
    tip = ROBOT.tip_position(Q[-1])
    blocked = dataclasses.replace(scene, obstacles=(*scene.obstacles, Box(tip, size=[6.0, 6.0, 6.0])))
    assert blocked.n_obstacles == 2 and blocked.geometry.obstacles[1] is blocked.obstacles[1]
    np.testing.assert_array_equal(blocked.centers, scene.centers)  # the spheres among the new obstacles
    cert = certify(ROBOT, blocked, Q)
    assert not cert.collision_free and cert.obstacle == 1 and cert.min_clearance_mm < 0
    assert certify(ROBOT, scene, Q).collision_free  # the original is unchanged
    fewer = dataclasses.replace(blocked, obstacles=())
    assert fewer.n_obstacles == 0 and fewer.centers.shape == (0, 3)
    assert certify(ROBOT, fewer, Q).min_clearance_mm == np.inf
    with pytest.raises(ValueError, match="init=False"):
        dataclasses.replace(scene, centers=[[0.0, 0.0, 0.0]])  # type: ignore[call-arg]


def test_an_obstacle_of_a_scene_cannot_be_moved_in_place():
    """The geometry a scene derived from its obstacles (coal objects, the SDF grid) cannot drift either."""
    where = np.array([10.0, 0.0, 100.0])
    box = Box(where, size=[6.0, 6.0, 6.0])
    where[0] = 500.0  # the box holds a copy
    assert box.position[0] == 10.0
    for array in (box.position, box.rotation, box.size):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    scene = Scene(obstacles=[box])
    with pytest.raises(ValueError, match="read-only"):
        scene.obstacles[0].position[0] = 500.0


def test_a_mesh_holds_read_only_copies_of_its_vertices_and_faces():
    import trimesh

    solid = trimesh.creation.box(extents=(6.0, 6.0, 6.0))
    vertices, faces = np.array(solid.vertices), np.array(solid.faces)
    mesh = Mesh([10.0, 0.0, 100.0], vertices=vertices, faces=faces)
    vertices[0] = 500.0
    assert np.array_equal(mesh.vertices, solid.vertices)
    for array in (mesh.vertices, mesh.faces):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


def test_with_endpoints_keeps_the_scene_and_shares_its_geometry():
    scene = _scene()
    moved = scene.with_endpoints(goal=[1.0, 2.0, 300.0])
    assert moved.geometry is scene.geometry and moved.obstacles is scene.obstacles
    np.testing.assert_array_equal(moved.goal, [1.0, 2.0, 300.0])
    assert not moved.goal.flags.writeable and scene.goal[2] != 300.0


def _plan() -> Plan:
    return Plan.build("test", 1, ROBOT, _scene(), Q, Q, fitness=0.0, time_s=0.0, evaluations=0, info={"x": 1})


def test_a_plan_cannot_be_changed_in_place():
    p = _plan()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.method = "other"  # type: ignore[misc]
    for array in (p.configurations, p.key_frames, p.history):
        with pytest.raises(ValueError, match="read-only"):
            array[...] = 0.0
    assert isinstance(p.certificate, Certificate) and p.verdict is None
    renamed = dataclasses.replace(p, method="other")
    assert renamed.method == "other" and p.method == "test"


def test_a_plan_certified_against_a_replaced_scene_sees_the_added_obstacle():
    p = _plan()
    assert p.ok and p.certificate is not None and p.certificate.collision_free
    blocked = dataclasses.replace(p.scene, obstacles=(*p.scene.obstacles,
                                                      Box(ROBOT.tip_position(Q[-1]), size=[6.0, 6.0, 6.0])))
    cert = p.certify(blocked)
    assert not cert.collision_free and cert.min_clearance_mm < p.certificate.min_clearance_mm
    again = Plan.build("test", 1, ROBOT, blocked, Q, Q, fitness=0.0, time_s=0.0, evaluations=0)
    assert not again.ok and again.failure_reason.startswith("certified clearance")


def test_presets_are_frozen_settings_and_an_unknown_option_is_named():
    settings = get_preset("default")
    assert isinstance(settings, PlannerSettings) and PRESETS["default"] is settings
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.maxiter = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        PRESETS["fast"] = settings  # type: ignore[index]
    assert settings.with_options({"maxiter": 3, "patience": None}, "code").maxiter == 3
    assert settings.maxiter == 150 and settings.patience == 40  # None keeps the preset's value
    with pytest.raises(InputError, match=r"unknown option 'generations' of code \(valid: "):
        settings.with_options({"generations": 3}, "code")
    with pytest.raises(InputError, match="unknown option 'generations' of de"):
        plan(ROBOT, _scene(), "de", generations=3)
    with pytest.raises(InputError, match="unknown preset 'fast'"):
        get_preset("fast")


def test_the_verdict_is_typed_and_never_read_from_info():
    p = _plan()
    with pytest.raises(InputError, match=r"info\['valid'\] is the plan's verdict"):
        dataclasses.replace(p, info={"valid": False})
    rejected = dataclasses.replace(p, verdict=Verdict(False, "no exact solution"))
    assert rejected.failure_reason == "no exact solution" and "valid" not in rejected.info
    data = to_jsonable(rejected.to_dict())
    assert data["info"] == {"x": 1, "valid": False, "invalid_reason": "no exact solution"}
    back = Plan.from_dict(json.loads(json.dumps(data)))
    assert back.verdict == rejected.verdict and back.info == {"x": 1}
    assert back.certificate == rejected.certificate


@pytest.mark.parametrize("info, message", [
    ({"valid": "no"}, "info.valid must be true or false"),
    ({"valid": False, "invalid_reason": 3}, "info.invalid_reason must be a string"),
    ({"invalid_reason": "why"}, "info.invalid_reason is given without info.valid"),
])
def test_a_malformed_verdict_in_a_file_is_refused_naming_it(info, message):
    data = to_jsonable(_plan().to_dict())
    with pytest.raises(ConfigError, match=message):
        Plan.from_dict(dict(data, info=info), "p.json")


@pytest.mark.parametrize("change, message", [
    ({"min_clearance_mm": "far"}, "certificate.min_clearance_mm must be of type float"),
    ({"interval": 1.5}, "certificate.interval must be of type int"),
    ({"collision_free": 1}, "certificate.collision_free must be of type bool"),
    ({"evaluations": True}, "certificate.evaluations must be of type int"),
])
def test_a_malformed_certificate_in_a_file_is_refused_naming_the_field(change, message):
    data = to_jsonable(_plan().to_dict())
    with pytest.raises(ConfigError, match=message):
        Plan.from_dict(dict(data, certificate=dict(data["certificate"], **change)), "p.json")
    missing = dict(data["certificate"])
    del missing["tolerance_mm"]
    with pytest.raises(ConfigError, match="certificate is missing 'tolerance_mm'"):
        Plan.from_dict(dict(data, certificate=missing), "p.json")


def test_a_certificate_without_obstacles_reads_back_as_inf():
    p = Plan.build("test", 1, ROBOT, Scene(goal=ROBOT.tip_position(Q[-1])), Q, Q, fitness=0.0, time_s=0.0,
                   evaluations=0)
    data = json.loads(json.dumps(to_jsonable(p.to_dict())))
    assert data["certificate"]["min_clearance_mm"] is None
    back = Plan.from_dict(data)
    assert back.certificate == p.certificate and back.certificate.min_clearance_mm == np.inf


def test_the_reference_plan_file_is_written_back_exactly():
    raw = json.loads((DATA / "case3_plan_seed1.json").read_text())
    again = to_jsonable(Plan.load(DATA / "case3_plan_seed1.json").to_dict())
    assert json.dumps(again) == json.dumps(raw)
