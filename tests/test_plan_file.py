"""Plan files (tdcr_planner.planning.plan): reading, writing and refusing them, naming the field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import UNUSUAL_ROBOTS, one_line_error, run_cli
from tdcr_planner import Robot
from tdcr_planner.errors import ConfigError
from tdcr_planner.planning.plan import Plan
from tdcr_planner.planning.planner import plan
from tdcr_planner.world.scene import Scene


def test_a_plan_of_a_scene_without_obstacles_loads_and_views(tmp_path, capsys):
    """min_clearance_mm of an obstacle-free scene is +inf, written as JSON null: reading it back
    must give inf again (view, animate, run all format it), not None."""
    robot = Robot(**UNUSUAL_ROBOTS["short"])
    q0 = np.array([0.6, 0.3, 0.5, -0.5, 10.0])
    goal = robot.tip_position(np.array([0.7, 1.6, 0.6, 0.8, 6.0]))
    scene = Scene(start_configuration=q0, goal=goal, clearance=1.0)
    p = plan(robot, scene, "code", rng=0, maxiter=2, popsize=4)
    assert p.metrics["min_clearance_mm"] == math.inf
    path = p.save(tmp_path / "free.json")
    assert json.loads(path.read_text())["metrics"]["min_clearance_mm"] is None
    loaded = Plan.load(path)
    assert loaded.metrics["min_clearance_mm"] == math.inf
    assert loaded.metrics["collision_free"] is True
    code, out, err = run_cli(capsys, "view", path, "--out", tmp_path / "free.html")
    assert code == 0, err
    assert (tmp_path / "free.html").stat().st_size > 0


def test_plan_metrics_of_the_wrong_type_are_refused_naming_the_field(tmp_path):
    robot = Robot.default()
    scene = Scene(start_configuration=np.array([0.3, 0.0, 0.3, 0.0, 10.0]),
                  goal=robot.tip_position(np.array([0.5, 1.0, 0.4, 0.0, 20.0])))
    data = plan(robot, scene, "code", rng=0, maxiter=1, popsize=4).to_dict()
    from tdcr_planner.io.files import to_jsonable

    data = to_jsonable(data)
    bad = dict(data, metrics=dict(data["metrics"], collision_free="yes"))
    with pytest.raises(ConfigError, match="collision_free"):
        Plan.from_dict(bad, "p.json")
    bad = dict(data, metrics=dict(data["metrics"], goal_error_mm="small"))
    with pytest.raises(ConfigError, match="goal_error_mm"):
        Plan.from_dict(bad, "p.json")


@pytest.mark.parametrize("field, value, message", [
    ("info", [1], "info must be an object"),
    ("history", [[1, 2], [3]], "history must be a list of numbers"),
    ("history", [[1.0], [2.0]], "history must be a list of numbers"),
    ("method", None, "method must be a non-empty string"),
    ("method", 3, "method must be a non-empty string"),
])
def test_plan_files_with_malformed_fields_are_refused_naming_them(tmp_path, capsys, plan_dict, field, value,
                                                                  message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(dict(plan_dict, **{field: value})))
    with pytest.raises(ConfigError, match=message):
        Plan.load(path)
    code, _, err = run_cli(capsys, "view", path, "--out", tmp_path / "v.html")
    assert code == 2
    one_line_error(err, "bad.json", field)


def test_plan_files_with_null_info_or_history_still_load(tmp_path, plan_dict):
    path = tmp_path / "old.json"
    path.write_text(json.dumps(dict(plan_dict, info=None, history=None)))
    p = Plan.load(path)
    assert p.info == {} and p.history.shape == (0,)
