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

__all__ = ["Shape", "ViewData", "figure", "write_html", "frame_indices"]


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
        Drawn as their surface triangles (plotly Mesh3d), any shape.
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


def figure(data: ViewData, max_frames: int = 200,
           progress: Callable[[float, str], None] | None = None) -> go.Figure:
    """The plotly figure of ``data`` with at most ``max_frames`` animation frames.

    ``progress(fraction, text)`` is called as the frames are built.
    """
    import plotly.graph_objects as go

    steps = frame_indices(len(data.times), max_frames)
    static = []
    for k, ob in enumerate(data.obstacles):
        mesh = ob.surface()
        v, f = mesh.vertices, mesh.faces
        static.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                                color=palette.OBSTACLE, opacity=palette.OBSTACLE_OPACITY, hoverinfo="name",
                                flatshading=True, name=f"obstacle {k} ({ob.kind})"))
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
    extent += [ob.bounds for ob in data.obstacles]
    everything = np.concatenate(extent)
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    half = max(np.max(hi - lo) / 2, 1.0) * 1.05
    mid = (lo + hi) / 2
    axis = {k: {"range": [mid[j] - half, mid[j] + half], "title": f"{k[0]} (mm)"}
            for j, k in enumerate(("xaxis", "yaxis", "zaxis"))}
    # The controls sit in one row under the scene (buttons left of the slider, as in plotly's own
    # animation examples), in a bottom margin of their own, so that neither covers the other or the scene.
    slider = {
        "active": 0, "x": 0.14, "len": 0.86, "xanchor": "left", "y": 0.0, "yanchor": "top",
        "pad": {"t": 30, "b": 10},
        "currentvalue": {"prefix": "t = ", "suffix": " s", "xanchor": "left", "font": {"color": "#222"}},
        # One label per frame is unreadable at 200 frames: the ticks stay, their labels are hidden
        # and the current time is shown above the slider.
        "font": {"color": "rgba(0, 0, 0, 0)"}, "ticklen": 4, "minorticklen": 2,
        "steps": [{"label": f"{data.times[i]:.2f}", "method": "animate",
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
    fig = go.Figure(data=static + first, frames=frames)
    # The camera a little farther than plotly's default (1.25, 1.25, 1.25): the cube's corners then stay
    # inside the scene's area instead of being cut off at its bottom.
    camera = {"eye": {"x": 1.7, "y": 1.7, "z": 1.15}}
    fig.update_layout(title=data.title, scene={**axis, "aspectmode": "cube", "camera": camera},
                      sliders=[slider], updatemenus=[play], legend={"x": 0.0, "y": 1.0},
                      margin={"l": 0, "r": 0, "t": 40, "b": 110})
    return fig


def write_html(data: ViewData, path: str | Path, max_frames: int = 200,
               progress: Callable[[float, str], None] | None = None) -> None:
    """Write the self-contained page (plotly.js embedded) atomically; ``progress`` as :func:`figure`'s."""
    from ..io.files import atomic_write_text

    html = figure(data, max_frames, progress).to_html(include_plotlyjs=True, full_html=True,
                                                       auto_play=False, div_id="tdcr-view")
    atomic_write_text(path, html)

