"""Every numeric field of the robot, scene and plan files and every numeric flag has a physical range.

The walks below change each numeric field of real files to an absurd value: a field added later
without a range in ``tdcr_planner.io.ranges`` fails them.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tomllib
from dataclasses import asdict, fields
from pathlib import Path

import pytest

from tdcr_planner.cli import build_parser, main
from tdcr_planner.errors import ConfigError
from tdcr_planner.io.ranges import FILE_RANGES, FLAG_RANGES, markdown
from tdcr_planner.model.robot import Robot
from tdcr_planner.planning.plan import Plan
from tdcr_planner.sim.cosserat import CosseratParams
from tdcr_planner.sim.plant import PlantParams
from tdcr_planner.world.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "case3_plan_seed1.json"
ABSURD = (1e308, -1e308, math.nan, math.inf, 10**400)
#: Plan-file records that nothing reads back, and its hashes (checked, no numbers): see
#: docs/RANGES.md; the headers of every file.
NOT_FIELDS = {"info", "certificate", "hashes"}
HEADERS = {"format", "version"}

SCENE = """format = "tdcr-scene"
version = 1
clearance = 2.0
start_configuration = [0.1, 0.2, 0.3, 0.4, 5.0]
goal = [98.5, 81.2, 232.0]
certificate_motion = [[0.1, 0.2, 0.3, 0.4, 5.0], [0.2, 0.2, 0.3, 0.4, 6.0]]
[[obstacle]]
type = "sphere"
center = [70.0, 75.0, 270.0]
radius = 12.0
[[obstacle]]
type = "box"
position = [0.0, 80.0, 200.0]
rotation = [1.0, 0.0, 0.0, 0.0]
size = [10.0, 20.0, 30.0]
[[obstacle]]
type = "cylinder"
position = [-60.0, 0.0, 250.0]
rpy_deg = [90.0, 0.0, 10.0]
radius = 5.0
length = 40.0
[[obstacle]]
type = "capsule"
radius = 4.0
length = 0.0
[[obstacle]]
type = "mesh"
file = "cube.stl"
position = [0.0, -90.0, 230.0]
scale = 2.0
"""


def _leaves(data, path=()):
    """(path, value) of every number in a parsed file (dicts and lists), headers and records left out."""
    if isinstance(data, dict):
        for k, v in data.items():
            if k not in HEADERS and not (path == () and k in NOT_FIELDS):
                yield from _leaves(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, (*path, i))
    elif isinstance(data, int | float) and not isinstance(data, bool):
        yield path, data


def _with(data, path, value):
    out = copy.deepcopy(data)
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def _name(path) -> str:
    """How the error names the field: the last key, and the index of an element ``key[i]``."""
    keys = [p for p in path if isinstance(p, str)]
    return keys[-1]


def _check_walk(data, load) -> int:
    count = 0
    for path, _ in _leaves(data):
        for value in ABSURD:
            with pytest.raises(ConfigError) as info:
                load(_with(data, path, value))
            message = str(info.value)
            assert _name(path) in message, (path, value, message)
            assert "allowed" in message or " in [" in message or " in (" in message, (path, message)
            assert len(message) < 400
        count += 1
    return count


def test_every_robot_field_has_a_range():
    n = _check_walk(Robot.default().to_dict(), Robot.from_dict)
    assert n == len(FILE_RANGES["robot [geometry]"]) + len(FILE_RANGES["robot [limits]"])


@pytest.mark.parametrize("params, section", [(PlantParams, "robot [plant] (friction)"),
                                             (CosseratParams, "robot [plant] (cosserat)")])
def test_every_plant_parameter_has_a_range(params, section):
    assert set(FILE_RANGES[section]) == {f.name for f in fields(params)}
    n = _check_walk(asdict(params()), params.from_dict)
    assert n == len(fields(params))


def test_every_scene_field_of_every_shape_has_a_range(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(10, 10, 10)).export(tmp_path / "cube.stl")
    data = tomllib.loads(SCENE)
    assert Scene.from_dict(data, base_dir=tmp_path).n_obstacles == 5
    n = _check_walk(data, lambda d: Scene.from_dict(d, base_dir=tmp_path))
    # clearance, start_configuration, goal, certificate_motion; sphere, box, cylinder, capsule, mesh
    assert n == 1 + 5 + 3 + 10 + (3 + 1) + (3 + 4 + 3) + (3 + 3 + 2) + 2 + (3 + 1)
    for name in ("case1", "case2", "case3"):  # the built-in scenes as their files hold them
        _check_walk(Scene.builtin(name).to_dict(), Scene.from_dict)


def test_every_plan_field_has_a_range():
    full = json.loads(PLAN.read_text())
    Plan.from_dict(full)
    # The long arrays' first and last rows stand for the rest (a range per column): the walk
    # changes those cells of the whole file, whose derived arrays must match the configurations.
    arrays = ("key_frames", "configurations", "actuations", "tip_path", "mid_path", "history")
    short = dict(full, **{k: [full[k][0], full[k][-1]] for k in arrays})
    seen = set()
    for path, _ in _leaves(short):
        if path[0] in arrays:
            path = (path[0], 0 if path[1] == 0 else len(full[path[0]]) - 1, *path[2:])
        for value in ABSURD:
            with pytest.raises(ConfigError) as info:
                Plan.from_dict(_with(full, path, value))
            message = str(info.value)
            assert _name(path) in message and ("allowed" in message or " in [" in message), (path, message)
            assert len(message) < 400
        seen.add(path[0])
    assert seen == set(full) - NOT_FIELDS - HEADERS - {"method"}


@pytest.mark.parametrize(("section", "key"), [
    ("robot [geometry]", "segment1_length"), ("robot [geometry]", "base_length"),
    ("robot [limits]", "tendon_rate_max"),
])
def test_minus_one_is_refused_where_negative_is_not_physical(section, key):
    data = Robot.default().to_dict()
    table = section.split("[")[1].rstrip("]")
    data[table][key] = -1.0
    with pytest.raises(ConfigError, match=rf"\[{table}\]: {key} = -1 is out of range \(allowed: "):
        Robot.from_dict(data)


def test_minus_one_is_refused_for_scene_and_plant_sizes():
    with pytest.raises(ConfigError, match=r"clearance = -1 is out of range \(allowed: \[0, 1000\] mm\)"):
        Scene.from_dict({"format": "tdcr-scene", "version": 1, "clearance": -1})
    with pytest.raises(ConfigError, match=r"vertebra_mass_g = -1 is out of range"):
        PlantParams.from_dict({"vertebra_mass_g": -1})


def _numeric_flags():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for command, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.type is not None:
                yield command, action


def test_every_numeric_flag_has_a_range():
    # A plain int or float type would accept 1e308 or NaN: every number goes through ranges.flag.
    plain = [(c, a.option_strings[0]) for c, a in _numeric_flags() if a.type in (int, float)]
    assert plain == []
    ranged = [a for _, a in _numeric_flags() if a.type.__name__ == "convert"]
    assert {a.option_strings[0] for a in ranged} == {k.split()[-1] for k in FLAG_RANGES}
    for action in ranged:
        for value in ("1e308", "nan", "inf", "-1e308"):
            with pytest.raises(argparse.ArgumentTypeError, match=r"\(allowed: "):
                action.type(value)


@pytest.mark.parametrize("argv", [
    ["run", "--plan", "p.json", "--log", "r.csv", "--hold", "nan"],
    ["plan", "--scene", "case1", "--out", "p.json", "--iterations", "1e9"],
    ["run", "--plan", "p.json", "--log", "r.csv", "--seed", "-1"],
    ["benchmark", "--scenes", "case1", "--runs", "1e9"],
])
def test_an_absurd_flag_is_one_line_naming_the_flag_and_range(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"argument {argv[-2]}: {argv[-1]} " in err and "(allowed: " in err


@pytest.mark.parametrize(("argv", "message"), [
    (["fk", "--q", "0,0,0,0,1e308"], "--q[4] = 1e+308 is out of range (allowed: [-10000, 10000] mm)"),
    (["ik", "--tip", "1e9,0,300"], "--tip[0] = 1e+09 is out of range (allowed: [-100000, 100000] mm)"),
    (["plan", "--scene", "case1", "--out", "p.json", "--mutation", "1e308"],
     "--mutation must be F or LO,HI with LO <= HI, each in (0, 2], got '1e308'"),
    (["run", "--plan", str(PLAN), "--log", "r.csv", "--markers", "30,1e308"],
     "--markers: arc length 1e+308 mm is outside the robot (0, 165] mm"),
    (["calibrate", "--log", "r.csv", "--marker-arc-lengths", "-1e308", "--out", "m.toml"],
     "--marker-arc-lengths: arc length -1e+308 mm is outside the robot (0, 165] mm"),
])
def test_vector_flags_have_ranges_too(argv, message, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err == f"tdcr-planner: error: {message}\n"


def test_the_ranges_document_is_the_table():
    assert (ROOT / "docs" / "RANGES.md").read_text() == markdown()
