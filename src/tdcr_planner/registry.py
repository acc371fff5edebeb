"""Named factories: planning methods, controllers, reproduced tables.

One mechanism for every "pick by name" in tdcr-planner (``plan --method``,
``run --refiner``, ``reproduce TABLE``). An entry is either the object itself
or a ``"module:attribute"`` string, imported on first use, so that optional or
heavy parts (the OMPL baselines, the experiments) cost nothing until asked for.

>>> from tdcr_planner.planning.planner import METHODS
>>> "code" in METHODS, METHODS.names()[:2]
(True, ('code', 'de'))
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Generic, TypeVar

from .errors import InputError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """An ordered map from names to objects of one kind, some imported lazily.

    Parameters
    ----------
    what : str
        What the entries are, for error messages ("planning method").
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self._entries: dict[str, T | str] = {}

    def add(self, name: str, entry: T | str) -> None:
        """Register ``entry`` (an object, or ``"module:attribute"`` imported on first use) as ``name``."""
        if isinstance(entry, str) and entry.count(":") != 1:
            raise InputError(f"{self.what} {name!r}: a lazy entry is 'module:attribute', got {entry!r}")
        self._entries[name] = entry

    def __getitem__(self, name: str) -> T:
        """The entry ``name``; :class:`InputError` listing the valid names otherwise."""
        if name not in self._entries:
            raise InputError(f"unknown {self.what} {name!r} (valid: {', '.join(self._entries)})")
        entry = self._entries[name]
        if isinstance(entry, str):
            module, attribute = entry.split(":")
            entry = getattr(importlib.import_module(module), attribute)
            self._entries[name] = entry
        return entry  # a resolved lazy entry is a T by registration (getattr gives Any)

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
        return tuple(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.what!r}: {', '.join(self._entries)})"
