"""Self-contained interactive 3D pages (plotly): a plan or a run with a time slider.

The page embeds plotly.js, so it opens with no network access. Every step of
the motion is a frame; the slider and the play button move through them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import palette

if TYPE_CHECKING:
    import plotly.graph_objects as go

    from ..world.obstacles import Obstacle

__all__ = ["Shape", "ViewData", "figure", "write_html", "frame_indices", "obstacle_offsets",
           "obstacles_extent"]


@dataclass
class Shape:
    """One body drawn at every step: name, colour, points (T, n, 3) in mm."""

    name: str
    points: np.ndarray
    color: str
    width: float = 8.0
    dash: str = "solid"


@dataclass
class ViewData:
    """What a page shows.

    Attributes
    ----------
    title : str
    times : ndarray, shape (T,)
        Time of each frame, s (a plan's: the timed reference a run would follow).
    shapes : list of Shape
        Bodies that move (planned, measured, estimated, true...).
    paths : dict of name -> (ndarray (P, 3), colour)
        Static polylines (tip and mid paths, planned and actual).
    obstacles : sequence of Obstacle
        Drawn as their surface triangles (plotly Mesh3d), any shape; one with a motion is drawn in
        each frame where its motion has it at the frame's time (:func:`obstacle_offsets`).
    """

    title: str
    times: np.ndarray
    shapes: list[Shape]
    paths: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    obstacles: Sequence[Obstacle] = ()
    stem_top: np.ndarray | None = None  # (T,) height of the rigid stem's top per frame, mm; optional


def frame_indices(n: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` evenly spread indices of n steps, first and last included."""
    return np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))


def obstacle_offsets(obstacles: Sequence[Obstacle], times: np.ndarray) -> np.ndarray:
    """Offset of each obstacle from its position at each time (T,) s: shape (T, K, 3) mm (0: still)."""
    out = np.zeros((len(times), len(obstacles), 3))
    for k, ob in enumerate(obstacles):
        if ob.motion is not None:
            out[:, k] = ob.motion.offset(times)
    return out


def obstacles_extent(obstacles: Sequence[Obstacle], times: np.ndarray) -> np.ndarray:
    """Corners of every obstacle's bounding box over the times (T,) s, moved with it: (2 K, 3) mm."""
    if not len(obstacles):
        return np.zeros((0, 3))
    offsets = obstacle_offsets(obstacles, times)
    lo, hi = offsets.min(axis=0), offsets.max(axis=0)
    return np.concatenate([ob.bounds + np.stack([a, b]) for ob, a, b in zip(obstacles, lo, hi, strict=True)])


def figure(data: ViewData, max_frames: int = 200,
           progress: Callable[[float, str], None] | None = None) -> go.Figure:
    """The plotly figure of ``data`` with at most ``max_frames`` animation frames.

    ``progress(fraction, text)`` is called as the frames are built.
    """
    import plotly.graph_objects as go

    steps = frame_indices(len(data.times), max_frames)
    offsets = obstacle_offsets(data.obstacles, np.asarray(data.times, dtype=float))
    meshes = [ob.surface() for ob in data.obstacles]

    def obstacle(k: int, shift: np.ndarray) -> go.Mesh3d:
        v, f = meshes[k].vertices + shift, meshes[k].faces
        return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                         color=palette.OBSTACLE, opacity=palette.OBSTACLE_OPACITY, hoverinfo="name",
                         flatshading=True, name=f"obstacle {k} ({data.obstacles[k].kind})")

    # Still obstacles are drawn once; moving ones are traces of every frame, at the frame's time.
    moving_obstacles = [k for k, ob in enumerate(data.obstacles) if ob.motion is not None]
    static = [obstacle(k, np.zeros(3)) for k, ob in enumerate(data.obstacles) if ob.motion is None]
    for name, (pts, color) in data.paths.items():
        pts = np.asarray(pts)
        static.append(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="lines", name=name,
                                   line={"color": color, "width": 3}))

    def moving(i: int):
        traces = []
        if data.stem_top is not None:
            top = float(data.stem_top[i])
            traces.append(go.Scatter3d(x=[0.0, 0.0], y=[0.0, 0.0], z=[0.0, top], mode="lines", name="stem",
                                       line={"color": palette.STEM, "width": 10}, showlegend=False))
        for sh in data.shapes:
            p = sh.points[i]
            traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name=sh.name,
                                       line={"color": sh.color, "width": sh.width, "dash": sh.dash}))
        traces += [obstacle(k, offsets[i, k]) for k in moving_obstacles]
        return traces

    n_static = len(static)
    first = moving(steps[0])
    moving_idx = list(range(n_static, n_static + len(first)))
    frames = []
    for k, i in enumerate(steps):
        frames.append(go.Frame(name=str(k), data=moving(i), traces=moving_idx))
        if progress is not None:
            progress((k + 1) / len(steps), f"frame {k + 1}/{len(steps)}")
    extent = [np.asarray(sh.points).reshape(-1, 3) for sh in data.shapes]
    extent += [np.asarray(p).reshape(-1, 3) for p, _ in data.paths.values()]
    extent.append(obstacles_extent(data.obstacles, np.asarray(data.times, dtype=float)))
    everything = np.concatenate(extent)
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    half = max(np.max(hi - lo) / 2, 1.0) * 1.05
    mid = (lo + hi) / 2
    axis = {k: {"range": [mid[j] - half, mid[j] + half], "title": f"{k[0]} (mm)"}
            for j, k in enumerate(("xaxis", "yaxis", "zaxis"))}
    slider, play = _controls(data.times, steps)
    fig = go.Figure(data=static + first, frames=frames)
    # The camera a little farther than plotly's default (1.25, 1.25, 1.25): the cube's corners then stay
    # inside the scene's area instead of being cut off at its bottom.
    camera = {"eye": {"x": 1.7, "y": 1.7, "z": 1.15}}
    fig.update_layout(title=data.title, scene={**axis, "aspectmode": "cube", "camera": camera},
                      sliders=[slider], updatemenus=[play], legend={"x": 0.0, "y": 1.0},
                      margin={"l": 0, "r": 0, "t": 40, "b": 110})
    return fig


def _controls(times: np.ndarray, steps: np.ndarray) -> tuple[dict[str, object], dict[str, object]]:
    """The page's time slider over the frames ``steps`` (indices into ``times`` (T,) s) and its
    play / pause buttons, as plotly layout dicts."""
    # The controls sit in one row under the scene (buttons left of the slider, as in plotly's own
    # animation examples), in a bottom margin of their own, so that neither covers the other or the scene.
    slider = {
        "active": 0, "x": 0.14, "len": 0.86, "xanchor": "left", "y": 0.0, "yanchor": "top",
        "pad": {"t": 30, "b": 10},
        "currentvalue": {"prefix": "t = ", "suffix": " s", "xanchor": "left", "font": {"color": "#222"}},
        # One label per frame is unreadable at 200 frames: the ticks stay, their labels are hidden
        # and the current time is shown above the slider.
        "font": {"color": "rgba(0, 0, 0, 0)"}, "ticklen": 4, "minorticklen": 2,
        "steps": [{"label": f"{times[i]:.2f}", "method": "animate",
                   "args": [[str(k)], {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                                       "transition": {"duration": 0}}]}
                  for k, i in enumerate(steps)],
    }
    play = {"type": "buttons", "showactive": False, "direction": "left", "x": 0.13, "xanchor": "right",
            "y": 0.0, "yanchor": "top", "pad": {"t": 45, "r": 10},
            "buttons": [{"label": "Play", "method": "animate",
                         "args": [None, {"frame": {"duration": 60, "redraw": True}, "fromcurrent": True,
                                         "transition": {"duration": 0}}]},
                        {"label": "Pause", "method": "animate",
                         "args": [[None], {"mode": "immediate", "frame": {"duration": 0, "redraw": False}}]}]}
    return slider, play


def write_html(data: ViewData, path: str | Path, max_frames: int = 200,
               progress: Callable[[float, str], None] | None = None) -> None:
    """Write the self-contained page (plotly.js embedded) atomically; ``progress`` as :func:`figure`'s."""
    from ..io.files import atomic_write_text

    html = figure(data, max_frames, progress).to_html(include_plotlyjs=True, full_html=True,
                                                       auto_play=False, div_id="tdcr-view")
    atomic_write_text(path, html)

