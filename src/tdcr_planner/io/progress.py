"""Progress of the long public functions (``tp.plan``, ``run_campaign``) in a terminal or a notebook.

Their ``progress`` argument (:data:`ProgressOption`) is one of:

* ``True`` (their default): a ``tqdm.auto`` bar while a person can watch it, that is when
  stderr is a terminal or the code runs in a Jupyter kernel (a widget there); nothing in a
  log file, a pipe or a test (the plans a campaign or a table makes draw none of their own);
* ``False`` or ``None``: nothing;
* a callable ``progress(fraction, text)``: called instead (``fraction`` 0 to 1), as the
  command line does with its own bar.

The functions under them (the planning methods, the engine) take only a callable or None;
:func:`reporting` turns an option into one.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["Progress", "ProgressOption", "reporting", "watched", "bar_report"]

#: ``progress(fraction, text)``: fraction done (0 to 1) and what is being done.
Progress = Callable[[float, str], None]
#: What a long public function's ``progress`` takes (the module docstring).
ProgressOption = bool | Progress | None

#: A percentage, the bar, elapsed and remaining time, and the callback's text (not a count).
FRACTION_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}{postfix}"
#: Characters of a callback's text shown after the bar (a planner's text grows with its numbers).
TEXT_WIDTH = 48


def watched() -> bool:
    """Whether a person can see a bar: stderr is a terminal, or this runs in a Jupyter kernel."""
    stream = sys.stderr
    if stream is not None and hasattr(stream, "isatty") and stream.isatty():
        return True
    ipython = sys.modules.get("IPython")  # imported by every notebook kernel; never imported here
    shell = ipython.get_ipython() if ipython is not None else None
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def bar_report(bar: Any) -> Progress:
    """The ``progress(fraction, text)`` callback that sets a tqdm ``bar`` of total 100 (percent)."""

    def report(fraction: float, text: str = "") -> None:
        bar.set_postfix_str(text[:TEXT_WIDTH], refresh=False)
        # update() redraws at most every 0.1 s: a planner reports every generation
        bar.update(round(100 * min(max(float(fraction), 0.0), 1.0)) - bar.n)

    return report


@contextmanager
def reporting(progress: ProgressOption, desc: str) -> Iterator[Progress | None]:
    """The callback of a ``progress`` option while the block runs: a bar's, the caller's, or None.

    Parameters
    ----------
    progress : bool, callable or None
        :data:`ProgressOption`; ``True`` draws a ``tqdm.auto`` bar on stderr when
        :func:`watched`, closed when the block ends.
    desc : str
        The bar's label.

    Yields
    ------
    callable or None
        ``progress(fraction, text)``, or None when nothing reports.
    """
    if callable(progress):
        yield progress
        return
    if not progress or not watched():
        yield None
        return
    from tqdm.auto import tqdm

    with tqdm(total=100, desc=desc, unit="%", file=sys.stderr, bar_format=FRACTION_FORMAT) as bar:
        yield bar_report(bar)
