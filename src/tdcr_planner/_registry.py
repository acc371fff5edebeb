"""Name -> ``"module:function"`` registries, imported only when an entry is used."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from .errors import InputError

__all__ = ["resolve"]


def resolve(registry: dict[str, str], name: str, what: str) -> Callable:
    """The function registered as ``name``; ValueError listing the valid names otherwise."""
    if name not in registry:
        raise InputError(f"unknown {what} {name!r} (valid: {', '.join(sorted(registry))})")
    module, func = registry[name].split(":")
    return getattr(importlib.import_module(module), func)
