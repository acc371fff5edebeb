"""Scenes: file validation naming the field, start/goal checks, clearance against brute force."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from helpers import random_configurations
from tdcr_planner.errors import ConfigError
from tdcr_planner.model.robot import PAPER_GOAL, PAPER_START, Robot
from tdcr_planner.world.scene import BUILTIN_SCENES, Scene, capsule_clearance, capsule_gaps, load_scene

GOOD = """format = "tdcr-scene"
version = 1
clearance = 2.0
start = [48.5, 65.0, 292.8]
goal = [98.5, 81.2, 232.0]
[[obstacle]]
type = "sphere"
center = [70.0, 75.0, 270.0]
radius = 12.0
"""


def raises(exc, text: str):
    return pytest.raises(exc, match=re.escape(text))


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def test_good_file_round_trips(tmp_path):
    s = Scene.from_toml(write(tmp_path, GOOD))
    assert s.clearance == 2.0 and s.n_obstacles == 1
    np.testing.assert_array_equal(s.centers, [[70.0, 75.0, 270.0]])
    again = Scene.from_dict(s.to_dict())
    np.testing.assert_array_equal(again.centers, s.centers)
    np.testing.assert_array_equal(again.goal, s.goal)


@pytest.mark.parametrize("edit, message", [
    (('format = "tdcr-scene"', 'format = "tdcr-robot"'), "format must be 'tdcr-scene', got 'tdcr-robot'"),
    (("version = 1", "version = 2"), "version 2 is not supported (this reader knows 1)"),
    (("clearance = 2.0", "clearance = -1.0"), "clearance = -1 is out of range (allowed: [0, 1000] mm)"),
    (("clearance = 2.0", 'clearance = "big"'), "clearance must be a number in [0, 1000] mm, got 'big'"),
    (("clearance = 2.0\n", ""), "missing key 'clearance'"),
    (("goal = [98.5, 81.2, 232.0]", "goal = [98.5, 81.2]"),
     "goal must be a list of 3 numbers, got [98.5, 81.2]"),
    (("start = [48.5, 65.0, 292.8]", "start = [48.5, 65.0, 292.8]\nstart_configuration = [0, 0, 0, 0, 0]"),
     "give start or start_configuration, not both"),
    (("radius = 12.0", "radius = 0.0"), "obstacle[0]: radius = 0 is out of range (allowed: (0, 100000] mm)"),
    (('type = "sphere"', 'type = "cone"'),
     "obstacle[0]: type must be one of 'sphere', 'box', 'cylinder', 'capsule', 'mesh', got 'cone'"),
    (("center = [70.0, 75.0, 270.0]\n", ""), "obstacle[0]: missing key 'center'"),
    (("radius = 12.0", "radius = 12.0\ncolour = 3"), "obstacle[0]: unknown key 'colour'"),
    (("clearance = 2.0", "clearance = 2.0\nobstacles = 1"), "unknown key 'obstacles'"),
])
def test_bad_files_name_the_field(tmp_path, edit, message):
    path = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError, match=re.escape(message)) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value)


def test_missing_and_malformed_files(tmp_path):
    with raises(ConfigError, "nope.toml: no such scene file (and not a built-in scene: case1, case2, case3)"):
        load_scene(tmp_path / "nope.toml")
    with raises(ConfigError, "case7: no such scene file (and not a built-in scene: case1, case2, case3)"):
        load_scene("case7")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Scene.from_toml(write(tmp_path, "clearance = = 2"))
    with raises(ConfigError, "unknown built-in scene 'case9' (valid: case1, case2, case3)"):
        Scene.builtin("case9")


@pytest.fixture(scope="module")
def line_ik():
    """The straight tip line P_ST -> P_ED and its least-bending IK (slow: computed once)."""
    robot = Robot.default()
    line = PAPER_START + np.linspace(0, 1, 41)[:, None] * (PAPER_GOAL - PAPER_START)
    return robot.inverse(line).q


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_builtin_scenes_match_examples_and_block_the_straight_line(robot, line_ik, name):
    root = Path(__file__).resolve().parents[1]
    shipped = (root / "src/tdcr_planner/data/scenes" / f"{name}.toml").read_text()
    assert (root / "examples/scenes" / f"{name}.toml").read_text() == shipped
    assert "does not give" in shipped  # says the paper gives no positions
    s = load_scene(name)
    np.testing.assert_array_equal(s.start, PAPER_START)
    np.testing.assert_array_equal(s.goal, PAPER_GOAL)
    assert s.collision_free(robot, line_ik[0]) and s.collision_free(robot, line_ik[-1])
    # The straight tip line, tracked by the least-bending IK, hits an obstacle.
    assert not s.collision_free(robot, line_ik).all()


def _brute_force_gap(robot, q, centers, radii, n=4000):
    """Gap by dense point sampling of the backbone polyline (no capsule algebra)."""
    s = robot.backbone_arc_lengths(12)
    pts = robot.body_points(q, s)  # (..., m, 3)
    t = np.linspace(0, 1, n // len(s) + 2)
    dense = (pts[..., :-1, None, :] + t[:, None] * (pts[..., 1:, None, :] - pts[..., :-1, None, :]))
    dense = dense.reshape(dense.shape[:-3] + (-1, 3))
    d = np.linalg.norm(dense[..., None, :, :] - centers[:, None, :], axis=-1).min(axis=-1)
    return d - 0.5 * robot.outer_diameter - radii


def test_clearance_matches_brute_force_sampling(robot):
    rng = np.random.default_rng(7)
    q = random_configurations(robot, 30, rng)
    centers = rng.uniform([-80, -80, 150], [80, 80, 320], (6, 3))
    radii = rng.uniform(3, 15, 6)
    scene = Scene(centers=centers, radii=radii, clearance=2.0)
    c = scene.clearance_of(robot, q)
    brute = _brute_force_gap(robot, q, centers, radii)
    assert c.per_obstacle.shape == (30, 6) and c.closest_point.shape == (30, 6, 3)
    # Dense sampling can only overestimate the exact segment distance, by < the sampling step.
    assert np.all(brute >= c.per_obstacle - 1e-9)
    assert np.max(brute - c.per_obstacle) < 0.05
    # The closest point is on the body and at the reported distance; its arc length finds it again.
    d = np.linalg.norm(c.closest_point - centers, axis=-1) - radii - 0.5 * robot.outer_diameter
    np.testing.assert_allclose(d, c.per_obstacle, atol=1e-9)
    again = robot.body_points(q[0], c.closest_arc_length[0])
    np.testing.assert_allclose(again, c.closest_point[0], atol=0.2)  # chord vs arc of 12 points
    np.testing.assert_array_equal(c.minimum, c.per_obstacle.min(axis=-1))
    pts = robot.backbone(q, 12)
    np.testing.assert_allclose(capsule_gaps(pts, centers, radii, 6.0), c.per_obstacle, atol=1e-12)
    np.testing.assert_array_equal(scene.collision_free(robot, q), c.minimum >= 2.0)


def test_capsule_clearance_degenerate_inputs():
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 10.0]])  # a zero-length segment
    c = capsule_clearance(pts, [0.0, 0.0, 10.0], [[5.0, 0.0, 5.0], [0.0, 0.0, -4.0]], [1.0, 1.0], 0.5)
    np.testing.assert_allclose(c.per_obstacle, [3.5, 2.5])
    np.testing.assert_allclose(c.closest_point, [[0, 0, 5], [0, 0, 0]])
    np.testing.assert_allclose(c.closest_arc_length, [5.0, 0.0])
    none = capsule_clearance(pts, [0.0, 0.0, 10.0], np.zeros((0, 3)), np.zeros(0), 0.5)
    assert none.per_obstacle.shape == (0,) and none.minimum == np.inf
