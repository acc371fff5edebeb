"""Online control: the timed reference, the MPC/SQP refiner, the NSP baseline and the 25 Hz loop."""

from .base import Controller, OpenLoop, RefinerResult
from .nsp import NSPController, NSPSettings
from .reference import Reference, ReferenceWindow
from .refiner import MPCRefiner, MPCSettings

__all__ = ["Controller", "OpenLoop", "RefinerResult", "NSPController", "NSPSettings", "MPCRefiner",
           "MPCSettings", "Reference", "ReferenceWindow"]
