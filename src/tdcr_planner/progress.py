"""Progress bars for the command line: tqdm on a terminal's stderr, nothing otherwise.

Library functions report progress through callbacks and never draw; the CLI
layer turns those reports into a bar with :func:`progress_bar`. The bar is
drawn only when stderr is a terminal (a log file or a pipe gets no control
characters) and never with ``quiet``.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["progress_bar"]


def progress_bar(total: float | None, desc: str = "", *, quiet: bool = False, unit: str = "it") -> tqdm:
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

    Returns
    -------
    tqdm
        Use it as a context manager; ``update(n)``, ``set_postfix_str(text)``.
        A disabled bar accepts the same calls and prints nothing.
    """
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                disable=quiet or not sys.stderr.isatty())
