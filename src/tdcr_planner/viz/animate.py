"""GIF animations of a plan or a run (matplotlib + Pillow), from the same ViewData as the page."""

from __future__ import annotations

import os
import tempfile
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .interactive import ViewData, frame_indices, obstacle_offsets, obstacles_extent
from .robot3d import draw_obstacles, draw_stem, move_obstacle, new_axes, plt, set_equal_aspect, stem_points

__all__ = ["write_gif"]

#: Characters per title line at the GIF's 6-inch width and 9-point font (longer titles wrap).
TITLE_WIDTH = 70


def write_gif(data: ViewData, path: str | Path, max_frames: int = 120, fps: int = 15,
              progress: Callable[[float, str], None] | None = None) -> Path:
    """Write an animated GIF of ``data`` with at most ``max_frames`` frames.

    ``progress(fraction, text)`` is called after each frame is rendered. The
    file is written under a unique temporary name next to its destination and
    renamed, so a failed run leaves no partial GIF.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    from ..io.files import check_output_path

    path = check_output_path(path)
    steps = frame_indices(len(data.times), max_frames)
    fig, ax = new_axes(figsize=(6, 6))
    drawn = draw_obstacles(ax, data.obstacles)
    times = np.asarray(data.times, dtype=float)
    offsets = obstacle_offsets(data.obstacles, times)  # moving obstacles follow the frames' clock
    moving = [k for k, ob in enumerate(data.obstacles) if ob.motion is not None]
    for name, (pts, color) in data.paths.items():
        pts = np.asarray(pts)
        ax.plot(*pts.T, color=color, lw=1, label=name)
    lines = [ax.plot([], [], [], color=sh.color, lw=3, ls="--" if sh.dash != "solid" else "-",
                     label=sh.name)[0] for sh in data.shapes]
    stem = None if data.stem_top is None else draw_stem(ax, float(data.stem_top[steps[0]]))
    extent = [np.asarray(sh.points).reshape(-1, 3) for sh in data.shapes]
    extent.append(obstacles_extent(data.obstacles, times))
    set_equal_aspect(ax, np.concatenate(extent))
    ax.legend(loc="upper left", fontsize=7)
    # The whole title, wrapped, in the figure's top margin (an axes title of a 3D panel is cut off at the
    # figure's edge once it has two lines); the time goes on a line of its own.
    heading = "\n".join(textwrap.wrap(data.title, TITLE_WIDTH))
    fig.subplots_adjust(top=0.86)
    title = fig.suptitle("", fontsize=9)

    def update(k):
        i = steps[k]
        for line, sh in zip(lines, data.shapes, strict=True):
            p = sh.points[i]
            line.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        if stem is not None and data.stem_top is not None:
            s = stem_points(data.stem_top[i])
            stem.set_data_3d(s[:, 0], s[:, 1], s[:, 2])
        for j in moving:
            move_obstacle(drawn[j], data.obstacles[j], offsets[i, j])
        title.set_text(f"{heading}\nt = {data.times[i]:.2f} s")
        return lines

    def rendered(k: int, total: int) -> None:
        if progress is not None:
            progress((k + 1) / total, f"frame {k + 1}/{total}")

    anim = FuncAnimation(fig, update, frames=len(steps), blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".gif", dir=path.parent)
    os.close(fd)
    try:
        anim.save(tmp, writer=PillowWriter(fps=fps), progress_callback=rendered)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
        plt.close(fig)
    return path
