"""Closed-loop run figures from run logs (:mod:`tdcr_planner.control.runlog`).

``plot_run`` is the ``tdcr-planner run --plot`` figure; ``figure11`` (compute
time per cycle), ``figure13`` (planned vs actual tip and mid paths, and the
actuation) and ``figure14`` (minimum distance per method) are the paper's
Figures 11, 13 and 14 as ``reproduce table5`` draws them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..io.runlog import ACTUATION_COLUMNS
from . import palette
from .figures import save_figure
from .robot3d import draw_obstacles, label_axes_mm, obstacle_extent, plt, set_equal_aspect

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from ..world.scene import Scene

__all__ = ["plot_run", "figure11", "figure13", "figure14"]

_ACT = ACTUATION_COLUMNS


def _xyz(log: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    return np.column_stack([log[f"{name}_{c}"] for c in "xyz"])


def _clearance_axes(ax: Axes, log: Mapping[str, np.ndarray], scene: Scene, label: str = "") -> None:
    t = log["t"]
    if np.any(np.isfinite(log["true_min_clearance_mm"])):
        ax.plot(t, log["true_min_clearance_mm"], label=f"{label}true".strip())
    ax.plot(t, log["est_min_clearance_mm"], ls="--", label=f"{label}estimated".strip())
    ax.axhline(0.0, color="tab:red", lw=1, label="contact")
    ax.axhline(scene.clearance, color="tab:orange", lw=1, ls=":", label=f"clearance {scene.clearance:g} mm")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("minimum body-obstacle gap (mm)")


def plot_run(log: Mapping[str, np.ndarray], scene: Scene, path: str | Path, title: str | None = None) -> Path:
    """Three panels of one run: gaps, tip and mid tracking errors, commanded vs measured actuation."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 10), sharex=True)
    _clearance_axes(axes[0], log, scene)
    axes[0].legend(loc="best", fontsize=8)
    t = log["t"]
    tip = _xyz(log, "true_tip") if np.any(np.isfinite(log["true_tip_x"])) else _xyz(log, "tip")
    axes[1].plot(t, np.linalg.norm(tip - _xyz(log, "ref_tip"), axis=1), label="tip (true or measured)")
    axes[1].plot(t, np.linalg.norm(_xyz(log, "est_mid") - _xyz(log, "ref_mid"), axis=1),
                 label="mid (estimated)")
    axes[1].set_ylabel("distance to the plan (mm)")
    axes[1].legend(loc="best", fontsize=8)
    _actuation_axes(axes[2], log)
    fig.suptitle(title or "closed-loop run")
    return save_figure(fig, path)


#: How the actuation panel draws each series of an actuator (its colour is the actuator's).
#: (log column, series name, line style, line width, opacity).
_ACTUATION_STYLES = (("cmd_{}", "command", "-", 1.5, 1.0), ("{}", "measured", ":", 1.0, 1.0),
                     ("ref_{}", "plan", "--", 0.8, 0.6))


def _actuation_axes(ax: Axes, log: Mapping[str, np.ndarray]) -> None:
    """Commanded, measured and planned actuation over time: colour = actuator, line style = series,
    each said by its own legend (the y-label names the quantity only)."""
    from matplotlib.lines import Line2D

    t = log["t"]
    for i, a in enumerate(_ACT):
        for column, _, ls, lw, alpha in _ACTUATION_STYLES:
            ax.plot(t, log[column.format(a)], color=f"C{i}", ls=ls, lw=lw, alpha=alpha)
    ax.set_ylabel("actuation (mm)")
    ax.set_xlabel("t (s)")
    actuators = ax.legend([Line2D([], [], color=f"C{i}") for i in range(len(_ACT))], list(_ACT),
                          title="actuator", loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
                          title_fontsize=7)
    ax.add_artist(actuators)
    series = [Line2D([], [], color="k", ls=ls, lw=lw, alpha=alpha) for *_, ls, lw, alpha in _ACTUATION_STYLES]
    ax.legend(series, [style[1] for style in _ACTUATION_STYLES], title="series", loc="lower left",
              bbox_to_anchor=(1.01, 0.0), fontsize=7, title_fontsize=7)


def figure11(log: Mapping[str, np.ndarray], path: str | Path, period_ms: float = 40.0,
             title: str | None = None) -> Path:
    """Compute time per control cycle, estimator and refiner stacked (paper Fig. 11)."""
    fig, ax = plt.subplots(figsize=(11, 4))
    k = log["cycle"]
    est, ref = log["estimator_ms"], log["refiner_ms"]
    ax.bar(k, est, width=1.0, color="tab:blue", label=f"UKF estimator (mean {np.mean(est):.2f} ms)")
    ax.bar(k, ref, width=1.0, bottom=est, color="tab:orange",
           label=f"refiner (mean {np.mean(ref):.2f} ms)")
    total = est + ref
    ax.axhline(np.mean(total), color="k", lw=1, label=f"mean total {np.mean(total):.2f} ms")
    ax.axhline(np.percentile(total, 99), color="k", ls=":", lw=1,
               label=f"p99 {np.percentile(total, 99):.2f} ms")
    ax.set_xlabel("control cycle")
    ax.set_ylabel("compute time (ms)")
    ax.set_title(title or f"Figure 11: compute time per cycle (period {period_ms:g} ms, paper mean 25.8 ms)")
    # Beside the bars, not over them: inside, it hid the tallest spike wherever that fell.
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return save_figure(fig, path)


def figure13(log: Mapping[str, np.ndarray], scene: Scene, path: str | Path, title: str | None = None) -> Path:
    """Planned vs actual tip and mid paths in 3D, and the actuation over time (paper Fig. 13)."""
    fig = plt.figure(figsize=(13, 6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    label_axes_mm(ax)
    scene = scene.at(0.0)  # one still picture: moving obstacles where the run started
    if scene.n_obstacles:
        draw_obstacles(ax, scene.obstacles)
    truth = np.any(np.isfinite(log["true_tip_x"]))
    tip = _xyz(log, "true_tip") if truth else _xyz(log, "tip")
    ref_tip, ref_mid, mid = _xyz(log, "ref_tip"), _xyz(log, "ref_mid"), _xyz(log, "est_mid")
    ax.plot(*ref_tip.T, color=palette.PLANNED_TIP, ls="--", label="planned tip")
    ax.plot(*ref_mid.T, color=palette.PLANNED_MID, ls="--", label="planned mid")
    ax.plot(*tip.T, color=palette.TRUE if truth else palette.MEASURED,
            label="actual tip (true)" if truth else "actual tip (measured)")
    ax.plot(*mid.T, color=palette.ESTIMATED, label="mid (estimated)")
    pts = [ref_tip, ref_mid, tip[np.all(np.isfinite(tip), axis=1)]]
    if scene.n_obstacles:
        pts.append(obstacle_extent(scene.obstacles))
    set_equal_aspect(ax, np.concatenate(pts))
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    t = log["t"]
    for i, a in enumerate(_ACT):
        ax2.plot(t, log[a], color=f"C{i}", label=f"{a} measured")
        ax2.plot(t, log[f"ref_{a}"], color=f"C{i}", ls="--", lw=0.8)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("actuation (mm); plan dashed")
    ax2.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Figure 13: planned (dashed) vs actual paths and actuation")
    return save_figure(fig, path)


def figure14(logs: Mapping[str, Mapping[str, np.ndarray]], scene: Scene, path: str | Path,
             title: str | None = None) -> Path:
    """True minimum body-obstacle gap over time for each method (paper Fig. 14)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, log in logs.items():
        ax.plot(log["t"], log["true_min_clearance_mm"], label=name)
    ax.axhspan(min(0.0, *(np.nanmin(lg["true_min_clearance_mm"]) for lg in logs.values())) - 1.0, 0.0,
               color="tab:red", alpha=0.15, label="inside an obstacle")
    ax.axhline(scene.clearance, color="tab:orange", lw=1, ls=":", label=f"clearance {scene.clearance:g} mm")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("minimum true gap body-obstacle (mm)")
    ax.set_title(title or "Figure 14: minimum distance to the obstacles per method")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)
