"""A plan's embedded scene and robot are tamper-evident, and a real robot's run names its scene."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError
from tdcr_planner.io.files import content_sha256
from tdcr_planner.planning.plan import Plan

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"


@pytest.fixture
def saved(tmp_path):
    """The test plan saved anew (so with its hashes): the path and its JSON."""
    path = Plan.load(PLAN).save(tmp_path / "plan.json")
    return path, json.loads(path.read_text())


def _write(path, data):
    path.write_text(json.dumps(data))
    return path


def test_a_saved_plan_records_the_hashes_of_its_scene_and_robot_and_loads_back(saved):
    path, data = saved
    plan = Plan.load(path)
    assert data["hashes"] == {"robot": content_sha256(plan.robot.to_dict()),
                              "scene": content_sha256(plan.scene.to_dict())}
    assert Plan.load(plan.save(path.with_name("again.json"))).scene.to_dict() == plan.scene.to_dict()


def test_a_plan_file_without_hashes_still_loads(saved):
    path, data = saved
    del data["hashes"]  # as plan files written before them
    Plan.load(_write(path, data))


@pytest.mark.parametrize("what", ["scene", "robot"])
def test_a_plan_whose_scene_or_robot_was_edited_is_refused(saved, what, capsys):
    path, data = saved
    if what == "scene":  # same name, obstacles removed
        data["scene"]["obstacle"] = data["scene"]["obstacle"][:1]
    else:
        data["robot"]["limits"]["z_max"] = data["robot"]["limits"]["z_max"] + 1.0
    _write(path, data)
    with pytest.raises(ConfigError, match=rf"the plan's {what} changed after planning"):
        Plan.load(path)
    assert main(["run", "--plan", str(path), "--log", str(path.with_name("run.csv"))]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"the plan's {what} changed after planning" in err
    assert not path.with_name("run.csv").exists()


def test_bad_hashes_and_arrays_of_strings_are_refused(saved):
    path, data = saved
    with pytest.raises(ConfigError, match=r"hashes must be an object with the keys robot and scene"):
        Plan.load(_write(path, {**data, "hashes": "x"}))
    rows = [[str(v) for v in data["configurations"][0]]] + data["configurations"][1:]
    with pytest.raises(ConfigError, match=r"configurations\[0\] must hold numbers only, got '"):
        Plan.load(_write(path, {**data, "configurations": rows}))
    with pytest.raises(ConfigError, match=r"key_frames must be a list of rows of numbers, got str"):
        Plan.load(_write(path, {**data, "key_frames": json.dumps(data["key_frames"])}))


@pytest.mark.parametrize("command", ["run", "move"])
def test_a_real_robot_needs_the_scene_named(command, tmp_path, capsys):
    argv = (["run", "--plan", str(PLAN), "--log", str(tmp_path / "run.csv")] if command == "run"
            else ["move", "--to", str(PLAN)])
    assert main([*argv, "--link", "udp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "--link udp://127.0.0.1:9 needs --scene (the obstacles the robot is really among), or " \
           "--use-plan-scene" in err
    assert main([*argv, "--link", "udp://127.0.0.1:9", "--scene", "case3", "--use-plan-scene"]) == 2
    assert "--use-plan-scene and --scene exclude each other" in capsys.readouterr().err
    assert not (tmp_path / "run.csv").exists()


def test_a_real_robot_run_prints_the_scene_hash(tmp_path, capsys):
    code = main(["run", "--plan", str(PLAN), "--scene", "case3", "--link", "udp://127.0.0.1:9",
                 "--log", str(tmp_path / "run.csv")])
    assert code == 5  # nobody there
    scene = Plan.load(PLAN).scene
    assert f"scene 'case3', SHA-256 {content_sha256(scene.to_dict())}" in capsys.readouterr().err
