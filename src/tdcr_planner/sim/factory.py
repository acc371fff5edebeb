"""Building the simulated robot a robot file or ``--plant`` names: :func:`make_plant`, :func:`check_plant`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from .models import PLANT_MODELS, PLANTS, Plant, plant_model

if TYPE_CHECKING:

    from ..model.robot import Robot

__all__ = ["PLANTS", "PLANT_MODELS", "Plant", "make_plant", "check_plant"]


def check_plant(robot: Robot) -> None:
    """Check the robot's ``[plant]`` table for the model it names (:data:`PLANTS`); ConfigError naming
    the key."""
    PLANTS[plant_model(robot)].check(robot)


def make_plant(robot: Robot, model: str | None = None, rng: Any = None,
               q_a0: ArrayLike | None = None) -> Plant:
    """The simulated robot ``model`` (default: the robot file's ``[plant] model``, else friction).

    Parameters
    ----------
    robot : Robot
    model : str, optional
        A name of :data:`PLANTS` (``"friction"``, ``"cosserat"`` or one registered).
    rng : None, int or numpy.random.Generator
        The friction plant's stiffness scatter (the Cosserat plant has no random parameters).
    q_a0 : array_like, shape (5,), optional
        Initial actuation, mm.
    """
    return PLANTS[plant_model(robot, model)](robot, rng=rng, q_a0=q_a0)
