"""A plan in 3D (the paper's Figure 8 panels): obstacles, body snapshots, tip and mid paths."""

from __future__ import annotations

import numpy as np

from .robot3d import draw_robot, draw_spheres, new_axes, plt, set_equal_aspect

__all__ = ["draw_plan", "plan_figure", "close"]


def draw_plan(ax, plan, snapshots: int = 7, color: str = "C0") -> None:
    """Draw ``plan`` (a :class:`~tdcr_planner.planning.plan.Plan`) on a 3D axes.

    ``snapshots`` bodies evenly spaced along the dense configuration sequence,
    fading from the start (light) to the goal (full colour); the tip path in
    red, the mid path dashed; obstacles as grey spheres.
    """
    scene, robot = plan.scene, plan.robot
    q = plan.configurations
    draw_spheres(ax, scene.centers, scene.radii)
    idx = np.unique(np.linspace(0, len(q) - 1, max(snapshots, 2)).round().astype(int))
    for k, i in enumerate(idx):
        draw_robot(ax, robot, q[i], color=color, alpha=0.25 + 0.75 * k / max(len(idx) - 1, 1))
    tip, mid = plan.tip_path, plan.mid_path
    ax.plot(*tip.T, color="C3", lw=1.8, label="tip path")
    ax.plot(*mid.T, color="C2", lw=1.2, ls="--", label="mid path")
    ax.scatter(*tip[0], color="k", marker="o", s=25, label="start")
    ax.scatter(*tip[-1], color="k", marker="*", s=60, label="end")
    body = robot.backbone(q[idx], 8).reshape(-1, 3)
    extent = [body, tip, mid]
    if scene.n_obstacles:
        extent += [scene.centers - scene.radii[:, None], scene.centers + scene.radii[:, None]]
    pts = np.concatenate(extent)
    # The view frames the bent part of the body and the obstacles, not the long straight stem.
    set_equal_aspect(ax, pts[pts[:, 2] >= robot.base_length - 10.0])


def plan_figure(plan, title: str | None = None, snapshots: int = 7):
    """A figure of one plan with its key metrics in the title; returns the matplotlib figure."""
    fig, ax = new_axes((6.5, 6.5))
    draw_plan(ax, plan, snapshots)
    m = plan.metrics
    head = title or f"{plan.method} on {plan.scene.name}"
    ok = "collision-free" if m["collision_free"] else "COLLIDES"
    ax.set_title(f"{head}\nlength {m['tip_path_length_mm']:.1f} mm, gamma {m['curvature_std']:.2e} /mm, "
                 f"{m['time_s']:.1f} s, {ok}", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    return fig


def close(fig) -> None:
    """Release a figure made by :func:`plan_figure`."""
    plt.close(fig)
