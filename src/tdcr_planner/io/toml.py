"""Reading TOML files with errors that name the file and key, and writing TOML values (robot and scene)."""

from __future__ import annotations

import reprlib
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .ranges import Range

__all__ = ["FileTable", "load_toml", "check_header", "as_table", "take_table", "take_number", "take_text",
           "check_no_unknown", "take_vector", "toml_value", "short_repr"]

#: A table of a robot, scene or plan file as parsed (TOML or JSON) and not yet checked: a reader
#: takes each value through :func:`take_number`, :func:`take_vector`, :func:`take_text`, ...
FileTable = Mapping[str, object]

_SHORT = reprlib.Repr()  # Python 3.11's Repr takes no arguments
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxdict, _SHORT.maxstring, _SHORT.maxother = 3, 6, 6, 60, 60


def short_repr(value: Any) -> str:
    """``repr(value)`` cut to a readable length (a huge array in a file must not fill the terminal)."""
    return _SHORT.repr(value)


def load_toml(path: str | Path) -> FileTable:
    """Parse a TOML file; a missing or malformed file raises ConfigError naming it."""
    from .files import read_input

    path = Path(path)
    data = read_input(path)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML for tdcr-planner: arrays or tables nested too deeply") \
            from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8; a binary or Latin-1 file lands here
        raise ConfigError(f"{path}: not valid TOML (not UTF-8 text: {exc.reason} at byte {exc.start})") \
            from None
    except ValueError:  # an integer longer than Python converts (int_max_str_digits)
        raise ConfigError(f"{path}: not valid TOML for tdcr-planner: a number has more than "
                          f"{sys.get_int_max_str_digits()} digits") from None


def check_header(data: object, fmt: str, version: int, where: str) -> None:
    """Check the ``format`` and ``version`` keys every project file carries."""
    data = as_table(data, where)
    if data.get("format") != fmt:
        raise ConfigError(f"{where}: format must be {fmt!r}, got {short_repr(data.get('format'))}")
    if data.get("version") != version:
        raise ConfigError(
            f"{where}: version {short_repr(data.get('version'))} is not supported "
            f"(this reader knows {version})"
        )


def take_number(table: FileTable, key: str, where: str, allowed: Range, *,
                default: float | None = None) -> float:
    """``table[key]``, a number in ``allowed`` (:mod:`tdcr_planner.io.ranges`), or ``default`` when
    missing; ConfigError naming ``where``, the key and the range otherwise."""
    if key not in table:
        if default is not None:
            return float(default)
        raise ConfigError(f"{where}: missing key {key!r}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where}: {key} must be a number in {allowed}, got {short_repr(value)}")
    why = allowed.problem(value)
    if why is not None:
        raise ConfigError(f"{where}: {key} = {_number_text(value)} {why} (allowed: {allowed})")
    return float(value)


def take_vector(table: FileTable, key: str, where: str, length: int,
                allowed: Range | tuple[Range, ...]) -> list[float]:
    """``table[key]``, a list of ``length`` numbers, each in ``allowed`` (one range, or one per element)."""
    value = table[key]
    if (
        not isinstance(value, list)
        or len(value) != length
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    ):
        raise ConfigError(f"{where}: {key} must be a list of {length} numbers, got {short_repr(value)}")
    ranges = allowed if isinstance(allowed, tuple) else (allowed,) * length
    for i, (x, r) in enumerate(zip(value, ranges, strict=True)):
        why = r.problem(x)
        if why is not None:
            raise ConfigError(f"{where}: {key}[{i}] = {_number_text(x)} {why} (allowed: {r})")
    return [float(x) for x in value]


def as_table(value: object, where: str) -> FileTable:
    """``value`` when it is a table (a TOML table, a JSON object); ConfigError naming ``where`` otherwise."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: must be a table / JSON object, got {type(value).__name__}")
    return value


def take_table(table: FileTable, key: str, where: str, *, required: bool = True) -> FileTable:
    """The sub-table ``table[key]`` (empty when missing and not ``required``); ConfigError naming
    ``where`` and ``[key]`` when it is missing or not a table."""
    if key not in table:
        if required:
            raise ConfigError(f"{where}: missing table [{key}]")
        return {}
    value = table[key]
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: [{key}] must be a table")
    return value


def take_text(table: FileTable, key: str, where: str, default: str = "") -> str:
    """``table[key]``, a string, or ``default`` when missing; ConfigError naming ``where`` and the key."""
    value = table.get(key, default)
    if not isinstance(value, str):
        raise ConfigError(f"{where}: {key} must be a string, got {short_repr(value)}")
    return value


def _number_text(value: float) -> str:
    """A number as an error shows it: ``:g``, so that 10**400 (an int TOML allows) stays short."""
    try:
        return f"{float(value):g}"
    except OverflowError:
        return short_repr(value)


def check_no_unknown(table: FileTable, allowed: set[str], where: str) -> None:
    """Refuse keys the format does not define, so typos do not pass silently."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})"
        )


# TOML basic strings must escape the quote, the backslash and control characters; the short forms
# where TOML has them, \uXXXX otherwise (a description with a newline stays one valid line).
_STRING_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
                   "\r": "\\r"}


def toml_value(v: Any) -> str:
    """``v`` (bool, int, float, str, or a list or table of them, nested) as a TOML value.

    Floats are written with ``repr`` so that reading the file back gives the
    same float exactly (``inf`` and ``nan`` are TOML too).
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + "".join(_STRING_ESCAPES.get(ch, f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F
                                                  else ch) for ch in v) + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table; keys are the formats' own bare names
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")
