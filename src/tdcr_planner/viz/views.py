"""What the interactive page shows for each kind of file (plan or run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .interactive import Shape, ViewData

__all__ = ["view_data", "plan_view"]


def plan_view(plan) -> ViewData:
    """Planned body at every dense step, tip and mid paths, obstacles."""
    robot, q = plan.robot, plan.configurations
    body = robot.backbone(q, 16)
    base = np.zeros((len(q), 2, 3))
    base[:, 1, 2] = robot.base_length + q[:, 4]
    m = plan.metrics
    title = (f"{plan.method} plan on {plan.scene.name}: tip path {m['tip_path_length_mm']:.1f} mm, "
             f"min clearance {m['min_clearance_mm']:.2f} mm, "
             f"{'collision-free' if m['collision_free'] else 'COLLIDES'}")
    return ViewData(
        title=title, times=np.arange(len(q), dtype=float), shapes=[Shape("planned body", body, "#1f77b4")],
        paths={"planned tip path": (plan.tip_path, "#d62728"),
               "planned mid path": (plan.mid_path, "#2ca02c")},
        centers=plan.scene.centers, radii=plan.scene.radii, base=base)


def view_data(path: Path) -> ViewData:
    """ViewData for a plan file (JSON) or a run log (CSV)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        from ..planning.plan import Plan

        return plan_view(Plan.load(path))
    raise ConfigError(f"{path}: view takes a plan (.json) or a run log (.csv)")
