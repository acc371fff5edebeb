"""Robot model and its TOML format: defaults, round trip, every refused input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner import ConfigError, Robot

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
     r"\[geometry\]: segment1_length = 0 is out of range \(must be > 0\)"),
    ("segment2_length = 75.0", "segment2_length = -1.0", r"segment2_length = -1 is out of range"),
    ("outer_diameter = 12.0", "outer_diameter = 0.0", r"outer_diameter = 0 is out of range"),
    ("tendon_radius = 5.0", "tendon_radius = -5.0", r"tendon_radius = -5 is out of range"),
    ("base_length = 140.0", "base_length = -1.0", r"base_length = -1 is out of range \(must be >= 0\)"),
    ("link_length = 10.0", "link_length = -0.5", r"link_length = -0.5 is out of range"),
    ("tip_length = 5.0", "tip_length = -2.0", r"tip_length = -2 is out of range"),
    ("tip_length = 5.0\n", "", r"\[geometry\]: missing key 'tip_length'"),
    ("z_max = 60.0\n", "", r"\[limits\]: missing key 'z_max'"),
    ("tip_length = 5.0", "tip_length = 5.0\ntip_lenght = 5.0", r"unknown key 'tip_lenght'"),
    ("[limits]", "colour = 'red'\n[limits]", r"unknown key 'colour'"),
    ('format = "tdcr-robot"', 'format = "tdcr-scene"', r"format must be 'tdcr-robot', got 'tdcr-scene'"),
    ("version = 1", "version = 2", r"version 2 is not supported"),
    ("tendon_radius = 5.0", 'tendon_radius = "5"', r"tendon_radius must be a finite number, got '5'"),
    ("bend_max = 1.5707963267948966", "bend_max = 4.0", r"bend_max = 4 rad is out of range"),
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
