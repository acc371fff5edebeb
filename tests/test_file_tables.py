"""A file's tables are unchecked until read: a table that is not one, or text that is not text, is named."""

from __future__ import annotations

import pytest

import tdcr_planner as tp
from tdcr_planner.errors import ConfigError


def test_a_robot_section_that_is_not_a_table_is_named():
    data = tp.load_robot().to_dict()
    data["geometry"] = 3
    with pytest.raises(ConfigError, match=r"^<robot>: \[geometry\] must be a table$"):
        tp.Robot.from_dict(data)
    del data["geometry"]
    with pytest.raises(ConfigError, match=r"^<robot>: missing table \[geometry\]$"):
        tp.Robot.from_dict(data)


def test_a_scene_name_that_is_not_text_is_named():
    data = tp.load_scene("case1").to_dict()
    data["name"] = 5
    with pytest.raises(ConfigError, match=r"^<scene>: name must be a string, got 5$"):
        tp.Scene.from_dict(data)


def test_a_plan_whose_robot_is_not_a_table_is_named():
    plan = tp.plan(tp.load_robot(), tp.load_scene("case1"), method="rrtstar", rng=0, time_budget_s=0.5)
    data = plan.to_dict()
    data["robot"] = [1, 2]
    with pytest.raises(ConfigError, match=r"^<plan> robot: must be a table / JSON object, got list$"):
        tp.Plan.from_dict(data)
