"""Matplotlib set-up for files (no display) and the one way figures are saved."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: the CLI runs on machines with no display
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt", "save_figure"]


def save_figure(fig, path: str | Path, dpi: int = 110, tight: bool = True) -> Path:
    """Save ``fig`` to ``path`` atomically and close it.

    The format is the file's suffix (PNG without one); the bytes go through
    :func:`tdcr_planner.io.atomic_write_bytes`, so a reader never sees half a figure.
    """
    from ..io import atomic_write_bytes

    path = Path(path)
    buf = io.BytesIO()
    try:
        if tight:
            fig.tight_layout()
        fig.savefig(buf, format=path.suffix[1:].lower() or "png", dpi=dpi)
    finally:
        plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
