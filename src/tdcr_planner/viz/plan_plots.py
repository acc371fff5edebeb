"""Plan figures: the scene with the robot along a plan (paper Fig. 8 d-f) and convergence curves (Fig. 7)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import palette
from .figures import save_figure
from .robot3d import draw_obstacles, draw_robot, new_axes, obstacle_extent, plt, set_equal_aspect

if TYPE_CHECKING:
    from mpl_toolkits.mplot3d import Axes3D

    from ..planning.plan import Plan

__all__ = ["draw_plan", "plot_plan", "plot_convergence"]


def draw_plan(ax: Axes3D, plan: Plan, poses: int = 6) -> None:
    """Draw obstacles (at t = 0, what the plan is for), ``poses`` configurations evenly along the plan,
    and its tip and mid paths."""
    robot, scene, q = plan.robot, plan.scene.at(0.0), plan.configurations
    if scene.n_obstacles:
        draw_obstacles(ax, scene.obstacles)
    idx = np.unique(np.linspace(0, len(q) - 1, max(poses, 2)).round().astype(int))
    cmap = plt.get_cmap("viridis")
    for j, i in enumerate(idx):
        label = "start pose" if i == 0 else "final pose" if i == len(q) - 1 else None
        draw_robot(ax, robot, q[i], color=cmap(j / max(len(idx) - 1, 1)), label=label,
                   alpha=0.9 if i in (0, len(q) - 1) else 0.45)
    tip, mid = plan.tip_path, plan.mid_path
    ax.plot(*tip.T, color=palette.PLANNED_TIP, lw=1.5, label="tip path")
    ax.plot(*mid.T, color=palette.PLANNED_MID, lw=1.2, ls="--", label="mid path")
    keys = robot.tip_position(plan.key_frames)
    # The OMPL planners' key frames are the tree's waypoints, not the optimised key frames of CoDE/DE.
    what = "waypoints" if "ompl_planner" in plan.info else "key frames"
    ax.scatter(*keys.T, color="k", marker="s", s=18, label=f"{what} (tip)")
    if scene.goal is not None:
        ax.scatter(*scene.goal, color=palette.GOAL, marker="*", s=120, label="goal")
    pts = [robot.backbone(q[idx]).reshape(-1, 3), tip, [[0.0, 0.0, robot.base_length]]]
    if scene.n_obstacles:
        pts.append(obstacle_extent(scene.obstacles))
    set_equal_aspect(ax, np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in pts]))


def plot_plan(plan: Plan, path: str | Path, poses: int = 6, title: str | None = None) -> Path:
    """Write the 3D figure of a plan (PNG or any matplotlib format) and return its path."""
    fig, ax = new_axes((8, 7))
    try:
        draw_plan(ax, plan, poses)
        m = plan.metrics
        state = "certified collision-free" if m["collision_free"] else "NOT certified collision-free"
        ax.set_title(title or (f"{plan.method} on {plan.scene.name}: tip path {m['tip_path_length_mm']:.1f} "
                               f"mm, certified min gap {m['min_clearance_mm']:.1f} mm, {state}"), fontsize=9)
        ax.legend(loc="upper left", fontsize=7)
    except BaseException:
        plt.close(fig)
        raise
    return save_figure(fig, path, dpi=120, tight=False)


def plot_convergence(histories: Mapping[str, Sequence[Sequence[float]]], path: str | Path,
                     title: str = "Convergence (best fitness per generation)") -> Path:
    """Write convergence curves (paper Fig. 7): one thin line per run, the mean bold, per method.

    ``histories`` maps a method name to its runs' best-so-far fitness per generation.
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    try:
        for k, (name, runs) in enumerate(histories.items()):
            color = f"C{k}"
            arrays = [np.asarray(r, float) for r in runs]
            for r in arrays:
                ax.plot(np.arange(len(r)), r, color=color, lw=0.7, alpha=0.4)
            n = min(len(r) for r in arrays)
            ax.plot(np.arange(n), np.mean([r[:n] for r in arrays], axis=0), color=color, lw=2,
                    label=f"{name} (mean of {len(arrays)})")
        ax.set_xlabel("generation")
        ax.set_ylabel("best fitness g")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    except BaseException:
        plt.close(fig)
        raise
    return save_figure(fig, path, dpi=120)
