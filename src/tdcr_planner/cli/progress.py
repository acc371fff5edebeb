"""Progress bars for the command line: tqdm on a terminal's stderr, nothing otherwise.

Library functions report progress through callbacks (the long public ones draw
a ``tqdm.auto`` bar of their own unless given a callback or False:
:mod:`tdcr_planner.io.progress`); the CLI layer turns those reports into a bar:
:func:`progress_bar` for what it counts itself (runs, bytes, frames),
:func:`fraction_progress` for the library's ``progress(fraction, text)``
callbacks (planners, tables), a callback even with ``quiet``. The bar is drawn
only when stderr is a terminal (a log file or a pipe gets no control
characters) and never with ``quiet`` (the commands' ``--quiet``).
"""

from __future__ import annotations

import argparse
import io
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

from tqdm import tqdm

from ..io.progress import FRACTION_FORMAT, bar_report

__all__ = ["progress_bar", "fraction_progress", "add_quiet_option"]

#: Columns and rows of a terminal that reports no size.
_FALLBACK_SIZE = (80, 24)


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """The ``--quiet`` option of every command that draws a progress bar."""
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def progress_bar(total: float | None, desc: str = "", *, quiet: bool = False, unit: str = "it",
                 bar_format: str | None = None) -> tqdm:
    """A tqdm bar on stderr, disabled unless stderr is a terminal and ``quiet`` is false.

    Parameters
    ----------
    total : float or None
        The count the bar fills up to (None: a counter without a bar).
    desc : str
        Label in front of the bar.
    quiet : bool
        Draw nothing (``--quiet``).
    unit : str
        What is counted ("run", "plan", ...).
    bar_format : str, optional
        tqdm's layout of the line (default: tqdm's).

    Returns
    -------
    tqdm
        Use it as a context manager; ``update(n)``, ``set_postfix_str(text)``.
        A disabled bar accepts the same calls and prints nothing.
    """
    stream = sys.stderr
    return tqdm(total=total, desc=desc, unit=unit, file=stream, bar_format=bar_format,
                disable=quiet or not stream.isatty(), **_width(stream))


def _width(stream: TextIO) -> dict[str, Any]:
    """tqdm's size options: the terminal's, following resizes, or 80 x 24 if it reports no size.

    A terminal can report 0 x 0 (a pseudo-terminal nobody sized, as CI runners and ``script``
    open): tqdm would then draw nothing (no column for the bar, no row for the line).
    """
    try:
        size = os.get_terminal_size(stream.fileno())
    except (OSError, ValueError, io.UnsupportedOperation):  # not a real terminal, or a closed one
        size = os.terminal_size((0, 0))
    if size.columns > 0 and size.lines > 0:
        return {"dynamic_ncols": True}
    return {"ncols": _FALLBACK_SIZE[0], "nrows": _FALLBACK_SIZE[1]}


@contextmanager
def fraction_progress(desc: str, *, quiet: bool = False) -> Iterator[Callable[[float, str], None]]:
    """A ``progress(fraction, text)`` callback that draws a percentage bar while the block runs.

    ``fraction`` (0 to 1, clipped) sets the bar; ``text`` is shown after it. The
    bar is :func:`progress_bar`'s: nothing unless stderr is a terminal and
    ``quiet`` is false. It is closed (its line ended) when the block ends, so
    what the command prints next starts on a line of its own.
    """
    with progress_bar(100, desc, quiet=quiet, unit="%", bar_format=FRACTION_FORMAT) as bar:
        yield bar_report(bar)
