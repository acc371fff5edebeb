"""Robot model and its TOML format: defaults, round trip, every refused input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from helpers import UNUSUAL_ROBOTS, one_line_error, robot_toml, run_cli
from tdcr_planner import ConfigError, Robot, load_robot

EXAMPLE = Path(__file__).parent.parent / "examples" / "robot.toml"

GOOD = """format = "tdcr-robot"
version = 1
[geometry]
base_length = 140.0
segment1_length = 75.0
link_length = 10.0
segment2_length = 75.0
tip_length = 5.0
outer_diameter = 12.0
tendon_radius = 5.0
[limits]
bend_max = 1.5707963267948966
z_min = 0.0
z_max = 60.0
tendon_rate_max = 20.0
translation_rate_max = 20.0
"""


def write(tmp_path, text):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_default_matches_the_example_file_and_the_issue():
    r = Robot.default()
    assert Robot.from_toml(EXAMPLE) == r
    assert (r.base_length, r.segment1_length, r.link_length, r.segment2_length, r.tip_length) == (
        140.0, 75.0, 10.0, 75.0, 5.0)
    assert r.bend_max == math.pi / 2 and r.total_length == 165.0


def test_to_toml_round_trip(tmp_path):
    r = Robot(segment1_length=60.0, tip_length=0.0, z_max=40.0)
    assert Robot.from_toml(write(tmp_path, r.to_toml())) == r


def test_zero_base_link_tip_lengths_are_valid(tmp_path):
    text = GOOD.replace("base_length = 140.0", "base_length = 0.0").replace(
        "link_length = 10.0", "link_length = 0").replace("tip_length = 5.0", "tip_length = 0.0")
    r = Robot.from_toml(write(tmp_path, text))
    assert r.base_length == 0 and r.link_length == 0 and r.tip_length == 0
    assert np.allclose(r.tip_position(np.zeros(5)), [0, 0, 150])


@pytest.mark.parametrize("old, new, message", [
    ("segment1_length = 75.0", "segment1_length = 0.0",
     r"\[geometry\]: segment1_length = 0 is out of range \(allowed: \(0, 10000\] mm\)"),
    ("segment2_length = 75.0", "segment2_length = -1.0", r"segment2_length = -1 is out of range"),
    ("outer_diameter = 12.0", "outer_diameter = 0.0", r"outer_diameter = 0 is out of range"),
    ("tendon_radius = 5.0", "tendon_radius = -5.0", r"tendon_radius = -5 is out of range"),
    ("base_length = 140.0", "base_length = -1.0",
     r"base_length = -1 is out of range \(allowed: \[0, 10000\] mm\)"),
    ("link_length = 10.0", "link_length = -0.5", r"link_length = -0.5 is out of range"),
    ("tip_length = 5.0", "tip_length = -2.0", r"tip_length = -2 is out of range"),
    ("tip_length = 5.0\n", "", r"\[geometry\]: missing key 'tip_length'"),
    ("z_max = 60.0\n", "", r"\[limits\]: missing key 'z_max'"),
    ("tip_length = 5.0", "tip_length = 5.0\ntip_lenght = 5.0", r"unknown key 'tip_lenght'"),
    ("[limits]", "colour = 'red'\n[limits]", r"unknown key 'colour'"),
    ('format = "tdcr-robot"', 'format = "tdcr-scene"', r"format must be 'tdcr-robot', got 'tdcr-scene'"),
    ("version = 1", "version = 2", r"version 2 is not supported"),
    ("tendon_radius = 5.0", 'tendon_radius = "5"',
     r"tendon_radius must be a number in \(0, 500\] mm, got '5'"),
    ("bend_max = 1.5707963267948966", "bend_max = 4.0",
     r"bend_max = 4 is out of range \(allowed: \(0, 3.14159\] rad\)"),
    ("z_min = 0.0", "z_min = 70.0", r"z_max = 60 is below z_min = 70"),
    ("tendon_rate_max = 20.0", "tendon_rate_max = 0.0", r"tendon_rate_max = 0 is out of range"),
])
def test_bad_files_are_refused_naming_key_and_file(tmp_path, old, new, message):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError, match=message) as info:
        Robot.from_toml(path)
    assert str(path) in str(info.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'nope.toml'}: file not found")):
        Robot.from_toml(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Robot.from_toml(write(tmp_path, "format = \n"))
    with pytest.raises(ConfigError, match=r"missing table \[limits\]"):
        Robot.from_toml(write(tmp_path, GOOD.split("[limits]")[0]))


def test_plant_table_is_kept_for_the_simulator(tmp_path):
    r = Robot.from_toml(write(tmp_path, GOOD + "[plant]\nfriction_coefficient = 0.1\n"))
    assert r.plant == {"friction_coefficient": 0.1}
    assert r.to_dict()["plant"] == {"friction_coefficient": 0.1}


def test_a_binary_robot_file_is_refused_naming_it(tmp_path, capsys):
    path = tmp_path / "robot.toml"
    path.write_bytes(b"\x00\xff\xfe format")
    with pytest.raises(ConfigError, match="robot.toml: not valid TOML"):
        Robot.from_toml(path)
    code, _, err = run_cli(capsys, "fk", "--robot", path, "--q", "0.3,0,0.3,0,10")
    assert code == 2
    one_line_error(err, "robot.toml")


@pytest.mark.parametrize("plant, key", [("fricton_coefficient = 0.5", "fricton_coefficient"),
                                        ('friction_coefficient = "a"', "friction_coefficient"),
                                        ("vertebrae_per_segment = 0", "vertebrae_per_segment")])
def test_a_bad_plant_table_is_refused_when_the_robot_is_loaded(tmp_path, capsys, plant, key):
    """[plant] was only checked when a simulation built the plant: a typo passed fk and plan
    silently (the default used instead) and was copied into the plan file. The robot model does not
    read [plant] (it belongs to the simulator); load_robot checks it with the file."""
    path = tmp_path / "robot.toml"
    path.write_text(robot_toml(UNUSUAL_ROBOTS["short"], f"[plant]\n{plant}\n"))
    with pytest.raises(ConfigError, match=key):
        load_robot(path)
    code, _, err = run_cli(capsys, "fk", "--robot", path, "--q", "0.3,0,0.3,0,10")
    assert code == 2
    one_line_error(err, "robot.toml", "[plant]", key)


def test_a_valid_plant_table_loads_and_round_trips(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(robot_toml(UNUSUAL_ROBOTS["long"], "[plant]\nvertebrae_per_segment = 10\n"
                                "friction_coefficient = 0.1\n"))
    robot = Robot.from_toml(path)
    assert robot.plant == {"vertebrae_per_segment": 10, "friction_coefficient": 0.1}
    again = tmp_path / "again.toml"
    again.write_text(robot.to_toml())
    assert Robot.from_toml(again) == robot and Robot.from_toml(again).plant == robot.plant
