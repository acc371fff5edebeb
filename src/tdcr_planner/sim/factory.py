"""Building the simulated robot a robot file or ``--plant`` names: :func:`make_plant`, :func:`check_plant`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from .models import PLANT_MODELS, plant_model

if TYPE_CHECKING:
    from typing import TypeAlias

    from ..model.robot import Robot
    from .cosserat import CosseratPlant
    from .plant import FrictionPlant

    #: A simulated robot: ``step(q_a, dt)``, ``encoders()``, ``tip_pose()``, ``backbone(s)``,
    #: ``q_a``, ``limit_hit``, ``friction_state``.
    Plant: TypeAlias = FrictionPlant | CosseratPlant

__all__ = ["PLANT_MODELS", "make_plant", "check_plant"]


def check_plant(robot: Robot) -> None:
    """Check the robot's ``[plant]`` table for the model it names; ConfigError naming the key."""
    from .cosserat import CosseratParams
    from .plant import PlantParams

    if plant_model(robot) == "cosserat":
        CosseratParams.from_robot(robot)
    else:
        PlantParams.from_robot(robot)


def make_plant(robot: Robot, model: str | None = None, rng: Any = None,
               q_a0: ArrayLike | None = None) -> Plant:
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
