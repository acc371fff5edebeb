"""GIF animations of a plan or a run (matplotlib + Pillow), from the same ViewData as the page."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .interactive import ViewData, frame_indices
from .robot3d import draw_obstacles, new_axes, obstacle_extent, plt, set_equal_aspect

__all__ = ["write_gif"]


def write_gif(data: ViewData, path: str | Path, max_frames: int = 120, fps: int = 15) -> Path:
    """Write an animated GIF of ``data`` with at most ``max_frames`` frames.

    The file is written under a unique temporary name next to its destination
    and renamed, so a failed run leaves no partial GIF.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    from ..io import check_output_path

    path = check_output_path(path)
    steps = frame_indices(len(data.times), max_frames)
    fig, ax = new_axes(figsize=(6, 6))
    draw_obstacles(ax, data.obstacles)
    for name, (pts, color) in data.paths.items():
        pts = np.asarray(pts)
        ax.plot(*pts.T, color=color, lw=1, label=name)
    lines = [ax.plot([], [], [], color=sh.color, lw=3, ls="--" if sh.dash != "solid" else "-",
                     label=sh.name)[0] for sh in data.shapes]
    stem = ax.plot([], [], [], color="0.4", lw=3)[0] if data.base is not None else None
    extent = [np.asarray(sh.points).reshape(-1, 3) for sh in data.shapes]
    extent.append(obstacle_extent(data.obstacles))
    set_equal_aspect(ax, np.concatenate(extent))
    ax.legend(loc="upper left", fontsize=7)
    title = ax.set_title("")

    def update(k):
        i = steps[k]
        for line, sh in zip(lines, data.shapes, strict=True):
            p = sh.points[i]
            line.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        if stem is not None and data.base is not None:  # a stem is drawn only with a base
            b = data.base[i]
            stem.set_data_3d(b[:, 0], b[:, 1], b[:, 2])
        title.set_text(f"{data.title[:70]}\nt = {data.times[i]:.2f}")
        return lines

    anim = FuncAnimation(fig, update, frames=len(steps), blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".gif", dir=path.parent)
    os.close(fd)
    try:
        anim.save(tmp, writer=PillowWriter(fps=fps))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
        plt.close(fig)
    return path
