"""The plant models by name (:data:`PLANTS`), and which one a robot file's ``[plant]`` table names."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.toml import FileTable
from ..registry import Registry

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["PLANTS", "PLANT_MODELS", "DEFAULT_PLANT", "Plant", "PlantModel", "plant_model", "plant_table"]


class Plant(Protocol):
    """A simulated robot, what the simulated links and the UDP sim server drive.

    Attributes
    ----------
    q_a : ndarray (5,)
        Actuator positions, mm.
    limit_hit : bool
        Whether the last :meth:`step` clamped its command to the actuation limits.
    """

    q_a: np.ndarray
    limit_hit: bool

    @property
    def friction_state(self) -> np.ndarray:
        """Mobilised friction of each segment's tendons (2,): +1 loading, -1 unloading, 0 without any."""

    def step(self, q_a_command: ArrayLike, dt: float) -> None:
        """Move the actuators toward ``q_a_command`` (5,) mm for ``dt`` s, within the robot's rate limits."""

    def encoders(self) -> np.ndarray:
        """True encoder values (5,), mm."""

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True tip position (3,) mm and unit tip direction (3,)."""

    def backbone(self, s: ArrayLike) -> np.ndarray:
        """True body points (m, 3) mm at arc lengths s (m,) mm from the start of segment 1."""


class PlantModel(Protocol):
    """An entry of :data:`PLANTS`: a plant class (or factory) and the check of its ``[plant]`` table."""

    def __call__(self, robot: Robot, *, rng: Any = None, q_a0: ArrayLike | None = None) -> Plant:
        """A plant of ``robot`` at actuation ``q_a0`` (5,) mm (default: the robot's home); ``rng``
        (None, int or numpy.random.Generator) seeds its random parameters, if it has any."""

    def check(self, robot: Robot) -> None:
        """ConfigError naming the key when ``robot``'s ``[plant]`` table is wrong for this model
        (:func:`plant_table` gives the table, without ``model``)."""


#: Simulated robots by name (``[plant] model``, ``--plant``, ``tp.simulate(..., plant=)``): the
#: 42-vertebra friction chain and the Cosserat rod; ``PLANTS.add(name, cls)`` adds a :class:`PlantModel`.
PLANTS: Registry[PlantModel] = Registry("plant model")
PLANTS.add("friction", "tdcr_planner.sim.plant:FrictionPlant")
PLANTS.add("cosserat", "tdcr_planner.sim.cosserat:CosseratPlant")
#: The built-in plant models (``--plant`` takes these).
PLANT_MODELS = PLANTS.names()
DEFAULT_PLANT = "friction"


def plant_model(robot: Robot, model: str | None = None) -> str:
    """The plant model to simulate: ``model`` if given, else the robot file's ``[plant] model``.

    Raises InputError for an unknown ``model`` and ConfigError for an unknown ``[plant] model``.
    """
    if model is not None:
        if model not in PLANTS:
            raise InputError(f"unknown plant model {model!r} (valid: {', '.join(PLANTS)})")
        return model
    name = robot.plant.get("model", DEFAULT_PLANT)
    if not isinstance(name, str) or name not in PLANTS:
        raise ConfigError(f"{robot.source} [plant]: model = {name!r} is not a plant model "
                          f"(valid: {', '.join(PLANTS)})")
    return name


def plant_table(robot: Robot, model: str) -> FileTable:
    """The robot's ``[plant]`` parameters for ``model``, without the ``model`` key.

    The table describes the model it names (the friction plant when it names none); another
    model gets its defaults, so ``--plant cosserat`` runs a robot file written for the friction plant.
    """
    if plant_model(robot) != model:
        return {}
    return {k: v for k, v in robot.plant.items() if k != "model"}
