"""Wording of the written reports: a count with its noun in the right number."""

from __future__ import annotations

__all__ = ["plural"]


def plural(count: int, noun: str, plural_form: str | None = None) -> str:
    """``"1 run"``, ``"2 runs"``, ``"0 runs"``: ``count`` and ``noun``, plural unless count is 1.

    ``plural_form`` is for nouns that do not take an ``s`` (default ``noun + "s"``).
    """
    return f"{count} {noun if count == 1 else plural_form or noun + 's'}"
