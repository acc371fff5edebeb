"""A plant a user registers runs through ``tp.simulate`` (``SimulationSettings(plant=)``), robot files."""

from __future__ import annotations

import numpy as np
import pytest

import tdcr_planner as tp
from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner.errors import ConfigError
from tdcr_planner.sim.actuators import initial_actuation, move_actuators
from tdcr_planner.sim.models import plant_table


class IdealPlant:
    """The constant-curvature model itself as the robot: no friction, no deformation."""

    made: list[IdealPlant] = []

    def __init__(self, robot, *, rng=None, q_a0=None):
        self.robot, self.q_a, self.limit_hit, self.steps = robot, initial_actuation(robot, q_a0), False, 0
        IdealPlant.made.append(self)

    @classmethod
    def check(cls, robot):
        if plant_table(robot, "ideal"):
            raise ConfigError(f"{robot.source} [plant]: the ideal plant takes no parameters")

    friction_state = np.zeros(2)

    def step(self, q_a_command, dt):
        self.q_a, self.limit_hit = move_actuators(self.robot, self.q_a, q_a_command, dt)
        self.steps += 1

    def encoders(self):
        return self.q_a.copy()

    def _q(self):
        return self.robot.to_configuration(self.q_a)

    def tip_pose(self):
        return self.robot.tip_position(self._q()), self.robot.tip_direction(self._q())

    def backbone(self, s):
        return self.robot.body_points(self._q(), np.atleast_1d(np.asarray(s, float)))


@pytest.fixture
def ideal(monkeypatch):
    monkeypatch.setattr(tp.PLANTS, "_entries", dict(tp.PLANTS._entries))
    monkeypatch.setattr(IdealPlant, "made", [])
    tp.PLANTS.add("ideal", IdealPlant)
    return IdealPlant


def test_a_registered_plant_is_the_robot_simulate_drives(ideal):
    robot = tp.load_robot()
    plan = via_plan(robot, "case1", CASE1_TIGHT_VIA)
    run = tp.simulate(plan, refiner="none", seed=0, settings=tp.SimulationSettings(plant="ideal"))
    held = round(tp.SimulationSettings().settle_s * 25)  # the pre-flight's periods at the start
    assert len(ideal.made) == 1 and ideal.made[0].steps == held + run.summary().cycles
    # The model is the robot: open loop follows the plan exactly, so its certified clearance holds.
    assert run.summary().result == "safe"
    assert run.summary().min_true_clearance_mm >= plan.metrics.min_clearance_mm - 1e-6


def test_a_robot_file_names_a_registered_plant_and_its_check_runs(ideal, tmp_path):
    text = tp.load_robot().to_toml()
    (tmp_path / "ok.toml").write_text(text + '\n[plant]\nmodel = "ideal"\n')
    assert tp.load_robot(tmp_path / "ok.toml").plant == {"model": "ideal"}
    (tmp_path / "bad.toml").write_text(text + '\n[plant]\nmodel = "ideal"\nstiffness = 3.0\n')
    with pytest.raises(ConfigError, match="the ideal plant takes no parameters"):
        tp.load_robot(tmp_path / "bad.toml")


def test_an_unknown_plant_lists_the_registered_ones(ideal):
    plan = via_plan(tp.load_robot(), "case1", CASE1_TIGHT_VIA)
    message = r"unknown plant model 'rigid' \(valid: friction, cosserat, ideal\)"
    with pytest.raises(tp.InputError, match=message):
        tp.simulate(plan, settings=tp.SimulationSettings(plant="rigid"))
