"""The plant models by name, and which one a robot file's ``[plant]`` table names (and its parameters)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, InputError

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["PLANT_MODELS", "DEFAULT_PLANT", "plant_model", "plant_table"]

#: Simulated robots by name: the 42-vertebra friction chain and the Cosserat rod.
PLANT_MODELS = ("friction", "cosserat")
DEFAULT_PLANT = "friction"


def plant_model(robot: Robot, model: str | None = None) -> str:
    """The plant model to simulate: ``model`` if given, else the robot file's ``[plant] model``.

    Raises InputError for an unknown ``model`` and ConfigError for an unknown ``[plant] model``.
    """
    if model is not None:
        if model not in PLANT_MODELS:
            raise InputError(f"unknown plant model {model!r} (valid: {', '.join(PLANT_MODELS)})")
        return model
    name = robot.plant.get("model", DEFAULT_PLANT)
    if name not in PLANT_MODELS:
        raise ConfigError(f"{robot.source} [plant]: model = {name!r} is not a plant model "
                          f"(valid: {', '.join(PLANT_MODELS)})")
    return str(name)


def plant_table(robot: Robot, model: str) -> dict[str, Any]:
    """The robot's ``[plant]`` parameters for ``model``, without the ``model`` key.

    The table describes the model it names (the friction plant when it names none); another
    model gets its defaults, so ``--plant cosserat`` runs a robot file written for the friction plant.
    """
    if plant_model(robot) != model:
        return {}
    return {k: v for k, v in robot.plant.items() if k != "model"}
