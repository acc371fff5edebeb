"""A shape registered by a user (the user guide's cone recipe) loads from scene files and plans certified."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import tdcr_planner as tp
from helpers import dense_min_gap
from tdcr_planner.errors import ConfigError
from tdcr_planner.planning.endpoints import endpoint_configurations

RECIPES = Path(__file__).resolve().parents[1] / "docs" / "guide" / "recipes.md"


def guide_recipe(title: str) -> str:
    """The first ```python block after the heading ``title`` of the user guide's recipes page."""
    text = RECIPES.read_text()
    at = re.search(rf"^#+ {re.escape(title)}\n", text, re.M).start()
    return re.search(r"```python\n(.*?)```", text[at:], re.S).group(1)


@pytest.fixture
def cone(monkeypatch):
    """The recipe's Cone, registered for one test (the registry is restored after it)."""
    monkeypatch.setattr(tp.SHAPES, "_entries", dict(tp.SHAPES._entries))
    namespace: dict = {}
    exec(compile(guide_recipe("How to add an obstacle shape"), str(RECIPES), "exec"), namespace)
    assert "cone" in tp.SHAPES
    return namespace["Cone"]


def _cone_scene(tmp_path: Path, table: str) -> Path:
    """case1 with its sphere replaced by a cone standing on the straight tip path."""
    path = tmp_path / "cone.toml"
    path.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\nstart = [48.5, 65.0, 292.8]\n'
                    f'goal = [98.5, 81.2, 232.0]\n[[obstacle]]\ntype = "cone"\n{table}\n')
    return path


def test_the_cone_distance_is_coals_and_its_bounds_hold_it(cone):
    ob = cone(np.array([1.0, -2.0, 3.0]), np.eye(3), radius=10.0, height=20.0)
    rng = np.random.default_rng(0)
    a = rng.uniform(-25.0, 25.0, size=(400, 3))
    np.testing.assert_allclose(ob.axis_distances(a, a)[0], ob.sdf(a), atol=1e-6)
    assert ob.sdf(np.array([1.0, -2.0, 3.0])) < 0 < ob.sdf(np.array([1.0, -2.0, 14.0]))
    lo, hi = ob.bounds
    assert np.all(lo <= [-9.0, -12.0, -7.0]) and np.all(hi >= [11.0, 8.0, 13.0])


def test_a_cone_in_a_scene_file_loads_writes_back_and_plans_certified(cone, tmp_path):
    scene = tp.load_scene(_cone_scene(tmp_path, "position = [73.5, 73.0, 262.0]\nradius = 12.0\n"
                                                "height = 30.0\nrpy_deg = [20.0, 0.0, 0.0]"))
    assert isinstance(scene.obstacles[0], cone)
    again = tp.Scene.from_dict(scene.to_dict())
    np.testing.assert_allclose(again.obstacles[0].rotation, scene.obstacles[0].rotation, atol=1e-12)
    robot = tp.load_robot()
    p = tp.plan(robot, scene, rng=0)
    assert p.ok and p.certificate.collision_free
    assert p.metrics.min_clearance_mm >= scene.clearance
    # The cone's own distance at dense instants of the motion: nothing below the certified bound.
    assert dense_min_gap(robot, scene, p.configurations, steps=40, points=120) >= p.metrics.min_clearance_mm
    # The straight tip path it would take without the cone goes through it: the cone was avoided.
    start, goal = np.array([48.5, 65.0, 292.8]), np.array([98.5, 81.2, 232.0])
    line = start + np.linspace(0.0, 1.0, 50)[:, None] * (goal - start)
    assert scene.obstacles[0].sdf(line).min() < 0
    # And the closed loop runs among it: the refiner's and the ground truth's gaps are the cone's.
    run = tp.simulate(p, seed=0)
    summary = run.summary()
    assert summary.result == "safe" and run.cycles > 0
    assert summary.min_true_clearance_mm >= scene.clearance - 0.5
    assert np.isfinite(summary.min_est_clearance_mm)


def test_a_bad_cone_dimension_names_the_file_and_obstacle(cone, tmp_path):
    path = _cone_scene(tmp_path, "radius = 12.0\nheight = -1.0")
    message = f"{path} obstacle[0]: cone height must be finite and > 0 mm, got -1.0"
    with pytest.raises(ConfigError, match=re.escape(message)):
        tp.load_scene(path)
    with pytest.raises(ConfigError, match=r"obstacle\[0\]: unknown key 'size' \(allowed: height, position"):
        tp.load_scene(_cone_scene(tmp_path, "radius = 1.0\nheight = 1.0\nsize = 2.0"))


def test_an_unknown_type_lists_the_registered_shapes(cone, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n[[obstacle]]\ntype = "torus"\n')
    with pytest.raises(ConfigError, match=re.escape(
            "obstacle[0]: type must be one of 'sphere', 'box', 'cylinder', 'capsule', 'mesh', 'cone', "
            "got 'torus'")):
        tp.load_scene(path)


def test_certify_sees_a_cone_given_as_a_table(cone):
    table = {"format": "tdcr-scene", "version": 1, "clearance": 2.0, "start": [48.5, 65.0, 292.8],
             "goal": [98.5, 81.2, 232.0],
             "obstacle": [{"type": "cone", "position": [73.5, 73.0, 262.0], "radius": 12.0, "height": 30.0}]}
    scene = tp.Scene.from_dict(table)
    robot = tp.load_robot()
    straight = np.linspace(*endpoint_configurations(robot, scene), 31)
    # The straight motion's body passes within the clearance of the cone (its own distance, sampled
    # densely): the certificate measures the cone, below that sample and refusing the motion.
    sampled = dense_min_gap(robot, scene, straight, steps=40, points=120)
    assert sampled < scene.clearance
    cert = tp.certify(robot, scene, straight)
    assert not cert.collision_free and cert.min_clearance_mm <= sampled
    free = tp.certify(robot, tp.Scene.from_dict({**table, "obstacle": []}), straight)
    assert free.collision_free
