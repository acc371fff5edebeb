"""Online control: the timed reference, the MPC/SQP refiner, the NSP baseline and the 25 Hz loop."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..registry import Registry
from .base import Controller, OpenLoop, RefinerResult
from .nsp import NSPController, NSPSettings
from .reference import Reference, ReferenceWindow
from .refiner import MPCRefiner, MPCSettings

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["Controller", "OpenLoop", "RefinerResult", "NSPController", "NSPSettings", "MPCRefiner",
           "MPCSettings", "Reference", "ReferenceWindow", "CONTROLLERS", "make_controller"]


def _open_loop(robot: Robot, scene: Scene, period: float, **settings: Any) -> Controller:
    if settings:
        raise InputError(f"the open loop takes no settings, got {sorted(settings)}")
    return OpenLoop(robot, period)


#: Controllers by name (``run --refiner``): ``factory(robot, scene, period, **settings) -> Controller``.
CONTROLLERS: Registry[Callable[..., Controller]] = Registry("refiner")
CONTROLLERS.add("mpc", lambda robot, scene, period, **kw: MPCRefiner(robot, scene, MPCSettings(**kw), period))
CONTROLLERS.add("nsp",
                lambda robot, scene, period, **kw: NSPController(robot, scene, NSPSettings(**kw), period))
CONTROLLERS.add("none", _open_loop)


def make_controller(name: str, robot: Robot, scene: Scene, period: float = 0.04,
                    **settings: Any) -> Controller:
    """The controller ``name`` (one of :data:`CONTROLLERS`); ``settings`` go to its settings class."""
    return CONTROLLERS[name](robot, scene, period, **settings)
