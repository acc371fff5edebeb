"""tdcr-planner: plan and execute collision-free motion of two-segment tendon-driven continuum robots."""

from .errors import ConfigError, UnreachableError
from .robot import PAPER_GOAL, PAPER_START, Robot

__all__ = ["Robot", "PAPER_START", "PAPER_GOAL", "ConfigError", "UnreachableError"]
__version__ = "0.1.0"
