"""Matplotlib set-up for files (no display) and the one way figures are saved."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # files only: the CLI runs on machines with no display
import matplotlib.pyplot as plt  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plt", "save_figure", "check_figure_path"]


def _figure_format(path: Path) -> str:
    """The figure format a file name asks for: its suffix, PNG without one."""
    return path.suffix[1:].lower() or "png"


def check_figure_path(path: str | Path) -> Path:
    """``path`` as a Path if a figure can be written there in the format its suffix names.

    ConfigError naming the file for a format matplotlib cannot write (PNG when
    there is no suffix); the checks of :func:`tdcr_planner.io.files.check_output_path`
    too. Cheap: call it before the work whose figure it is.
    """
    from matplotlib.backend_bases import FigureCanvasBase

    from ..errors import ConfigError
    from ..io.files import check_output_path

    path = check_output_path(path)
    fmt = _figure_format(path)
    supported = FigureCanvasBase.get_supported_filetypes()
    if fmt not in supported:
        raise ConfigError(f"{path}: cannot write a figure as {fmt!r} "
                          f"(use one of: {', '.join(sorted(supported))})")
    return path


def save_figure(fig: Figure, path: str | Path, dpi: int = 110, tight: bool = True) -> Path:
    """Save ``fig`` to ``path`` atomically and close it.

    The format is the file's suffix (PNG without one); the bytes go through
    :func:`tdcr_planner.io.files.atomic_write_bytes`, so a reader never sees half a figure.
    """
    from ..io.files import atomic_write_bytes

    buf = io.BytesIO()
    try:  # the figure is closed whatever fails, the path check included
        path = check_figure_path(path)
        if tight:
            fig.tight_layout()
        fig.savefig(buf, format=_figure_format(path), dpi=dpi)
    finally:
        plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
