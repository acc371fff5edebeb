"""Exceptions of tdcr-planner; they subclass the built-ins callers already catch."""

from __future__ import annotations

__all__ = ["ConfigError", "UnreachableError"]


class ConfigError(ValueError):
    """A robot, scene, plan or log file (or a CLI value) is invalid.

    The message names the file, the field and what was wrong with it.
    """


class UnreachableError(ValueError):
    """A requested start or goal cannot be reached by the robot."""
