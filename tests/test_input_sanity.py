"""Physical ranges of plant parameters, deeply nested files and huge values in messages."""

from __future__ import annotations

import json

import pytest

from helpers import error_line
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError
from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.plant import PlantParams


@pytest.mark.parametrize(("key", "value", "message"), [
    ("vertebra_mass_g", 1e308, "vertebra_mass_g = 1e+308 is out of range (allowed: [0, 10000] g)"),
    ("vertebrae_per_segment", 1e9,
     "vertebrae_per_segment = 1e+09 is out of range (allowed: an integer in (0, 500])"),
    ("iterations", 1e9, "iterations = 1e+09 is out of range (allowed: an integer in (0, 100])"),
    ("joint_stiffness", 1e308, "joint_stiffness = 1e+308 is out of range (allowed: (0, 1e+06] N mm/rad)"),
    ("friction_coefficient", 50.0, "friction_coefficient = 50 is out of range (allowed: [0, 2])"),
    ("tendon_stiffness", float("inf"),
     "tendon_stiffness = inf is not a finite number (allowed: (0, 1e+09] N)"),
])
def test_plant_parameters_have_physical_ranges(key, value, message):
    with pytest.raises(ConfigError) as info:
        PlantParams.from_dict({key: value})
    assert str(info.value) == f"[plant]: {message}"


def test_a_robot_file_with_an_absurd_plant_is_refused(tmp_path, capsys):
    robot = tmp_path / "robot.toml"
    robot.write_text(Robot.default().to_toml() + "\n[plant]\nvertebra_mass_g = 1e308\n")
    assert main(["fk", "--robot", str(robot), "--q", "0,0,0,0,0"]) == 2
    assert "vertebra_mass_g = 1e+308 is out of range (allowed: [0, 10000] g)" in capsys.readouterr().err


def test_deeply_nested_files_and_huge_arrays_get_one_short_line(tmp_path, capsys):
    deep_toml = tmp_path / "deep.toml"
    deep_toml.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert main(["fk", "--robot", str(deep_toml), "--q", "0,0,0,0,0"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"tdcr-planner: error: {deep_toml}: not valid TOML for tdcr-planner: arrays or " \
                          "tables nested too deeply"
    deep_json = tmp_path / "deep.json"
    deep_json.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["run", "--plan", str(deep_json), "--log", str(tmp_path / "r.csv")]) == 2
    assert "arrays or objects nested too deeply" in capsys.readouterr().err
    scene = tmp_path / "scene.toml"
    scene.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\nstart_configuration = '
                     + json.dumps(list(range(100_000))) + "\n")
    assert main(["plan", "--scene", str(scene), "--out", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert "start_configuration must be a list of 5 numbers, got [0, 1, 2, 3, 4, 5, ...]" in err
    assert len(err) < 400 and err.count("\n") == 1


@pytest.mark.parametrize(("argv", "message"), [
    (["sim-server", "--rate", "1e9"], "tdcr-planner sim-server: error: argument --rate: 1e9 is out of range"
        " (allowed: (0, 1000] Hz)"),
    (["sim-server", "--watchdog-s", "1e9"], "tdcr-planner sim-server: error: argument --watchdog-s: 1e9"
        " is out of range (allowed: (0, 60] s)"),
    (["sim-server", "--latency-ms", "1e12"], "tdcr-planner sim-server: error: argument --latency-ms: 1e12"
        " is out of range (allowed: [0, 10000] ms)"),
    (["run", "--plan", "p.json", "--log", "r.csv", "--hold", "1e9"],
     "tdcr-planner run: error: argument --hold: 1e9 is out of range (allowed: [0, 3600] s)"),
    (["estimate", "--log", "l.csv", "--out", "o.csv", "--points", "1000000000"],
     "tdcr-planner estimate: error: argument --points: 1000000000 is out of range"
         " (allowed: an integer in [1, 1000])"),
])
def test_numeric_flags_have_ranges(argv, message, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == error_line(message)
