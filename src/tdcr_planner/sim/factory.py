"""Which simulated robot: the ``[plant] model`` key, the ``--plant`` option, and :func:`make_plant`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError

if TYPE_CHECKING:
    from ..robot import Robot
    from .cosserat import CosseratPlant
    from .plant import FrictionPlant

__all__ = ["PLANT_MODELS", "DEFAULT_PLANT", "plant_model", "plant_table", "make_plant", "check_plant"]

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


def check_plant(robot: Robot) -> None:
    """Check the robot's ``[plant]`` table for the model it names; ConfigError naming the key."""
    from .cosserat import CosseratParams
    from .plant import PlantParams

    {"friction": PlantParams, "cosserat": CosseratParams}[plant_model(robot)].from_robot(robot)


def make_plant(robot: Robot, model: str | None = None, rng: Any = None,
               q_a0: ArrayLike | None = None) -> FrictionPlant | CosseratPlant:
    """The simulated robot ``model`` (default: the robot file's ``[plant] model``, else friction).

    Parameters
    ----------
    robot : Robot
    model : {"friction", "cosserat"}, optional
    rng : None, int or numpy.random.Generator
        The friction plant's stiffness scatter (the Cosserat plant has no random parameters).
    q_a0 : array_like, shape (5,), optional
        Initial actuation, mm.
    """
    name = plant_model(robot, model)
    if name == "cosserat":
        from .cosserat import CosseratPlant

        return CosseratPlant(robot, rng=rng, q_a0=q_a0)
    from .plant import FrictionPlant

    return FrictionPlant(robot, rng=rng, q_a0=q_a0)
