"""Online control: the timed reference, the MPC/SQP refiner, the NSP baseline and the 25 Hz loop."""

from ..errors import InputError
from .base import Controller, OpenLoop, RefinerResult
from .nsp import NSPController, NSPSettings
from .reference import Reference, ReferenceWindow
from .refiner import MPCRefiner, MPCSettings

__all__ = ["Controller", "OpenLoop", "RefinerResult", "NSPController", "NSPSettings", "MPCRefiner",
           "MPCSettings", "Reference", "ReferenceWindow", "CONTROLLERS", "make_controller"]

#: Controller names of ``tdcr-planner run --refiner``.
CONTROLLERS = ("mpc", "nsp", "none")


def make_controller(name: str, robot, scene, period: float = 0.04, **settings) -> Controller:
    """The controller ``name`` (one of :data:`CONTROLLERS`); ``settings`` go to its settings class."""
    if name == "mpc":
        return MPCRefiner(robot, scene, MPCSettings(**settings), period)
    if name == "nsp":
        return NSPController(robot, scene, NSPSettings(**settings), period)
    if name == "none":
        if settings:
            raise InputError(f"the open loop takes no settings, got {sorted(settings)}")
        return OpenLoop(robot, period)
    raise InputError(f"unknown refiner {name!r} (valid: {', '.join(CONTROLLERS)})")
