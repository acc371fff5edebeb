"""Plan figures: the scene with the robot along a plan (paper Fig. 8 d-f) and convergence curves (Fig. 7).

The plan figure pairs its 3D view with the three projections and the gap along the motion: a
single 3D view cannot show whether a path passes beside a sphere or through it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PatchCollection, PolyCollection
from matplotlib.colors import Normalize
from matplotlib.patches import Circle

from ..planning.timing import sample_times
from . import palette
from .figures import save_figure
from .robot3d import draw_body, draw_obstacles, label_axes_mm, obstacle_extent, plt, set_equal_aspect

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from mpl_toolkits.mplot3d import Axes3D

    from ..planning.plan import Plan

__all__ = ["draw_plan", "draw_projection", "draw_clearance", "plot_plan", "plot_convergence",
           "pose_indices", "pose_colours"]


def pose_indices(plan: Plan, poses: int = 6) -> np.ndarray:
    """The dense samples drawn as poses, shape (<= poses,): ``poses`` (at least 2) evenly along the
    plan, its start and end included."""
    return np.unique(np.linspace(0, len(plan.configurations) - 1, max(poses, 2)).round().astype(int))


def pose_colours(plan: Plan) -> ScalarMappable:
    """The poses' colours: viridis over the planned time (``sample_times``, s), for a colour bar too."""
    end = float(sample_times(plan)[-1])
    return ScalarMappable(Normalize(0.0, max(end, 1e-9)), plt.get_cmap("viridis"))


def draw_plan(ax: Axes3D, plan: Plan, poses: int = 6) -> ScalarMappable:
    """Draw obstacles (at t = 0, what the plan is for), ``poses`` configurations evenly along the plan
    at the body's diameter, and its tip and mid paths; returns the poses' colours by planned time
    (for a colour bar)."""
    robot, scene, q = plan.robot, plan.scene.at(0.0), plan.configurations
    if scene.n_obstacles:
        draw_obstacles(ax, scene.obstacles)
    idx, colours, times = pose_indices(plan, poses), pose_colours(plan), sample_times(plan)
    for i in idx:
        colour = tuple(colours.to_rgba(times[i]))
        draw_body(ax, robot, q[i], color=colour, alpha=0.9 if i in (0, len(q) - 1) else 0.45)
        if i in (0, len(q) - 1):  # a line in the legend: a shaded surface's entry shows another colour
            ax.plot([], [], [], color=colour, lw=5, label="start pose" if i == 0 else "final pose")
    tip, mid = plan.tip_path, plan.mid_path
    ax.plot(*tip.T, color=palette.PLANNED_TIP, lw=1.5, label="tip path")
    ax.plot(*mid.T, color=palette.PLANNED_MID, lw=1.2, ls="--", label="mid path")
    keys = robot.tip_position(plan.key_frames)
    # The OMPL planners' key frames are the tree's waypoints, not the optimised key frames of CoDE/DE.
    what = "waypoints" if "ompl_planner" in plan.info else "key frames"
    ax.scatter(*keys.T, color="k", marker="s", s=18, label=f"{what} (tip)")
    if scene.goal is not None:
        ax.scatter(*scene.goal, color=palette.GOAL, marker="*", s=120, label="goal")
    set_equal_aspect(ax, _extent(plan, idx))
    return colours


def _extent(plan: Plan, idx: np.ndarray) -> np.ndarray:
    """The points a view of the plan frames (n, 3), mm: the drawn poses, tip path, base and obstacles."""
    robot, scene = plan.robot, plan.scene
    pts = [robot.backbone(plan.configurations[idx]).reshape(-1, 3), plan.tip_path,
           [[0.0, 0.0, robot.base_length]]]
    if scene.n_obstacles:
        pts.append(obstacle_extent(scene.obstacles))
    return np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in pts])


def draw_projection(ax: Axes, plan: Plan, dims: tuple[int, int], poses: int = 6) -> None:
    """The plan seen along the third axis: the obstacles' outlines (their triangles projected), the
    poses as discs of the body's diameter along the backbone, the tip path and the goal.

    A projection shows a gap a 3D view hides; where an outline and a body overlap, the body passes
    in front of or behind the obstacle (the clearance panel says how far).
    """
    robot, scene, q = plan.robot, plan.scene, plan.configurations
    d = list(dims)
    colours, times, r = pose_colours(plan), sample_times(plan), 0.5 * robot.outer_diameter
    s = np.arange(0.0, robot.total_length + r, r)  # discs one radius apart: the tube's outline
    for i in pose_indices(plan, poses):  # opaque (overlapping discs of one pose would darken), later on top
        centres = robot.body_points(q[i], np.minimum(s, robot.total_length))[:, d]
        ax.add_collection(PatchCollection([Circle(c, r) for c in centres], edgecolor="none", zorder=2,
                                          facecolor=colours.to_rgba(times[i])))
    for ob in scene.obstacles:  # over the bodies, see-through: both show where they overlap
        mesh = ob.surface()
        ax.add_collection(PolyCollection(list(mesh.vertices[mesh.faces][..., d]), facecolor=palette.OBSTACLE,
                                         edgecolor="none", alpha=0.35, zorder=3))
    ax.plot(*plan.tip_path[:, d].T, color=palette.PLANNED_TIP, lw=1.2, zorder=4)
    if scene.goal is not None:
        ax.scatter(scene.goal[d[0]], scene.goal[d[1]], color=palette.GOAL, marker="*", s=80, zorder=5)
    box = _extent(plan, pose_indices(plan, poses))[:, d]
    lo, hi = box.min(axis=0) - 2 * r, box.max(axis=0) + 2 * r
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"{'xyz'[d[0]]} (mm)")
    ax.set_ylabel(f"{'xyz'[d[1]]} (mm)")
    ax.set_title(f"{'xyz'[d[0]]}-{'xyz'[d[1]]} projection", fontsize=9)


def draw_clearance(ax: Axes, plan: Plan, poses: int = 6) -> None:
    """The body's gap to the nearest obstacle along the plan (its dense samples) over planned time,
    with the scene's required clearance, contact and the certified minimum of the continuous motion."""
    scene, m, times = plan.scene, plan.metrics, sample_times(plan)
    ax.set_xlabel("planned time (s)")
    ax.set_ylabel("body-obstacle gap (mm)")
    if not scene.n_obstacles:
        ax.text(0.5, 0.5, "no obstacles", ha="center", va="center", transform=ax.transAxes)
        return
    gap = scene.clearance_of(plan.robot, plan.configurations).minimum
    ax.plot(times, gap, color="k", lw=1.2, label="gap to the nearest obstacle (samples)")
    idx, colours = pose_indices(plan, poses), pose_colours(plan)
    ax.scatter(times[idx], gap[idx], c=[colours.to_rgba(times[i]) for i in idx], s=30, zorder=3,
               edgecolors="k", linewidths=0.5, label="drawn poses")
    ax.axhline(m["min_clearance_mm"], color=palette.PLANNED, ls="--", lw=1,
               label=f"certified minimum {m['min_clearance_mm']:.2f} mm (continuous motion)")
    ax.axhline(scene.clearance, color="tab:orange", ls=":", lw=1,
               label=f"required clearance {scene.clearance:g} mm")
    ax.axhline(0.0, color=palette.OBSTACLE, lw=1, label="contact")
    ax.set_ylim(bottom=min(-0.5, float(np.min(gap)) - 0.5))
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=3, fontsize=7)


def plot_plan(plan: Plan, path: str | Path, poses: int = 6, title: str | None = None) -> Path:
    """Write the figure of a plan and return its path.

    A 3D view (the bodies at their diameter, coloured by planned time with a colour bar), the
    x-y, x-z and y-z projections, and the gap to the nearest obstacle along the motion. The
    format is the file's suffix: ``.png``, or ``.pdf`` / ``.svg`` for vector output (what a paper
    prints; ``plan --plot plan.pdf``).
    """
    fig = plt.figure(figsize=(13, 10), layout="constrained")
    try:
        grid = fig.add_gridspec(3, 3, height_ratios=(1, 1, 0.8))
        ax = fig.add_subplot(grid[0:2, 0:2], projection="3d")
        label_axes_mm(ax)
        colours = draw_plan(ax, plan, poses)
        fig.colorbar(colours, ax=ax, shrink=0.6, pad=0.08, label="planned time of the pose (s)")
        m = plan.metrics
        state = "certified collision-free" if m["collision_free"] else "NOT certified collision-free"
        ax.set_title(title or (f"{plan.method} on {plan.scene.name}: tip path {m['tip_path_length_mm']:.1f} "
                               f"mm, certified min gap {m['min_clearance_mm']:.1f} mm, {state}"), fontsize=9)
        ax.legend(loc="upper left", fontsize=7)
        for row, dims in enumerate(((0, 1), (0, 2), (1, 2))):
            draw_projection(fig.add_subplot(grid[row, 2]), plan, dims, poses)
        draw_clearance(fig.add_subplot(grid[2, 0:2]), plan, poses)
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
