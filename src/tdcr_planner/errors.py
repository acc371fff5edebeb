"""Exceptions of tdcr-planner; they subclass the built-ins callers already catch.

Three families, by what the caller should do about them:

* :class:`InputError` (a ``ValueError``): a value given was wrong; fix it.
* :class:`SafetyError` (a ``RuntimeError``, deliberately not a ``ValueError``):
  tdcr-planner refused to move the robot, so that a caller's ``except ValueError``
  around a bad-input check can never swallow the refusal.
* :class:`GenerationError` (a ``RuntimeError``): a bounded search (the scene
  generator) found nothing for valid input, so that a caller can tell it apart
  from any other ``RuntimeError``, a bug included.

The command line reports an :class:`InputError` or :class:`SafetyError` that
no command turned into its own exit code as one line, exit 2; any other
exception is a bug in tdcr-planner and is shown with its traceback (exit 1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = ["InputError", "ConfigError", "UnreachableError", "SafetyError", "NotCertifiedError",
           "StartNotClearError", "ClearanceLostError", "GenerationError"]


class InputError(ValueError):
    """A value given to tdcr-planner is invalid: a function argument, an option, a measurement.

    The message names the value and what was wrong with it.
    """


class ConfigError(InputError):
    """A robot, scene, plan or log file (or a CLI value) is invalid.

    The message names the file, the field and what was wrong with it.
    """


class UnreachableError(InputError):
    """A requested start or goal cannot be reached by the robot."""


class SafetyError(RuntimeError):
    """tdcr-planner refused to move a robot because the motion could not be shown to be safe.

    Not a ``ValueError``: the input may be well formed, and the refusal must not
    be caught by code that handles bad values.
    """


class NotCertifiedError(SafetyError):
    """A plan's continuous motion is not certified collision-free in the scene it is to run in.

    Attributes
    ----------
    certificate : Certificate
        The failed certificate (:class:`tdcr_planner.planning.certify.Certificate`).
    """

    def __init__(self, message: str, certificate: object) -> None:
        super().__init__(message)
        self.certificate = certificate


class StartNotClearError(SafetyError):
    """The pre-flight check refused to move: the estimated body at the start is too close to an obstacle.

    Raised by :meth:`ClosedLoop.start` (and so by :func:`tdcr_planner.simulate`) after the
    settling window (:class:`~tdcr_planner.control.loop.LoopSettings`), before any motion
    command; the robot was told to hold and bye was sent.

    Attributes
    ----------
    obstacle : int
        The obstacle (index in the scene) that refused: the smallest gap lower bound's, or, when
        the start was refused on an upper bound ``gap + k sigma`` below the clearance, the
        smallest lower bound's of those.
    gap_lower_mm : ndarray, shape (K,)
        Each obstacle's estimated gap lower bound at the start, mm.
    gap_mm, gap_sigma_mm : ndarray, shape (K,)
        The estimated gaps (their means over the settling window) and their standard
        deviations, mm.
    required_mm : float
        The scene's clearance.
    """

    def __init__(self, message: str, obstacle: int, gap_lower_mm: np.ndarray, gap_mm: np.ndarray,
                 gap_sigma_mm: np.ndarray, required_mm: float) -> None:
        super().__init__(message)
        self.obstacle, self.required_mm = obstacle, required_mm
        self.gap_lower_mm, self.gap_mm, self.gap_sigma_mm = gap_lower_mm, gap_mm, gap_sigma_mm


class ClearanceLostError(SafetyError):
    """The closed loop could not keep the clearance: a gap's lower bound stayed below the scene's
    clearance longer than ``recover_s`` (:class:`~tdcr_planner.control.loop.LoopSettings`) while
    the reference was held; the robot was told to hold and bye was sent.

    Attributes
    ----------
    obstacle : int
    gap_lower_mm, required_mm : float
        The obstacle's gap lower bound at the last cycle, and the scene's clearance, mm.
    cycle : int
    """

    def __init__(self, message: str, obstacle: int, gap_lower_mm: float, required_mm: float,
                 cycle: int) -> None:
        super().__init__(message)
        self.obstacle, self.gap_lower_mm, self.required_mm = obstacle, gap_lower_mm, required_mm
        self.cycle = cycle


class GenerationError(RuntimeError):
    """A bounded random search found no result for valid options (a scene family this robot cannot take).

    The message says what was asked and what may work instead (fewer obstacles, a
    smaller clearance).
    """
