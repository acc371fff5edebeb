"""What the interactive page shows for each kind of file (plan or run)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError
from ..io.toml import as_table
from ..planning.timing import sample_times
from . import palette
from .interactive import Shape, ViewData

if TYPE_CHECKING:
    from ..planning.plan import Plan

__all__ = ["view_data", "plan_view", "run_view"]


def plan_view(plan: Plan) -> ViewData:
    """Planned body at every dense step, tip and mid paths, obstacles (where they are at t = 0).

    A frame's time is when a run's timed reference (default speeds,
    :func:`~tdcr_planner.planning.timing.sample_times`) reaches that step. Obstacles that move are
    drawn still, at t = 0: what the plan was planned for (a run's view moves them).
    """
    robot, q = plan.robot, plan.configurations
    body = robot.backbone(q, 16)
    m = plan.metrics
    # The clearance shown is certified for the continuous motion: a file written before plans carried
    # a certificate (its min_clearance_mm judged the samples only) is certified here.
    cert = plan.certify() if plan.certificate is None else None
    clear = m["min_clearance_mm"] if cert is None else cert.min_clearance_mm
    free = m["collision_free"] if cert is None else cert.collision_free
    title = (f"{plan.method} plan on {plan.scene.name}: tip path {m['tip_path_length_mm']:.1f} mm, "
             f"certified min clearance {clear:.2f} mm, {'collision-free' if free else 'COLLIDES'}")
    return ViewData(
        title=title, times=sample_times(plan), shapes=[Shape("planned body", body, palette.PLANNED)],
        paths={"planned tip path": (plan.tip_path, palette.PLANNED_TIP),
               "planned mid path": (plan.mid_path, palette.PLANNED_MID)},
        obstacles=plan.scene.at(0.0).obstacles, stem_top=robot.base_length + q[:, 4])


def _columns(log: dict, prefix: str) -> np.ndarray | None:
    """Stack the ``prefix_x, _y, _z`` columns, (cycles, 3); None when absent or empty."""
    names = [f"{prefix}_{c}" for c in "xyz"]
    if not all(c in log for c in names):
        return None
    a = np.column_stack([log[c] for c in names])
    return None if np.all(np.isnan(a)) else a


def run_view(path: Path) -> ViewData:
    """Planned, estimated and (in simulation) true body at every cycle; planned and actual paths.

    Robot and scene come from the run's ``.meta.json`` beside the log (written
    by ``tdcr-planner run``); without it, the default robot and no obstacles. Obstacles that move
    are drawn in each frame where their motion has them at the log's ``t`` (the run's clock).
    """
    from ..io.runlog import ACTUATION_COLUMNS as _ACT
    from ..io.runlog import logged_points, meta_path, read_meta, read_run_log
    from ..model.robot import Robot
    from ..world.scene import Scene

    log = read_run_log(path)
    if not len(log["t"]):
        raise ConfigError(f"{path}: the run log has no rows")
    missing = [c for c in _ACT if c not in log]
    if missing:
        raise ConfigError(f"{path}: not a run log of tdcr-planner run (no column {missing[0]!r})")
    meta_file = meta_path(path)
    robot, scene, note = Robot.default(), Scene(), " (no .meta.json: default robot, no obstacles)"
    if meta_file.exists():
        meta = read_meta(meta_file)
        robot = Robot.from_dict(as_table(meta["robot"], f"{meta_file} robot"), f"{meta_file} robot")
        scene = Scene.from_dict(as_table(meta["scene"], f"{meta_file} scene"), f"{meta_file} scene")
        note = f" with {meta.get('controller', '?')}"
    measured = np.column_stack([log[c] for c in _ACT])
    q_meas = robot.to_configuration(np.nan_to_num(measured))
    shapes = []
    ref = np.column_stack([log[f"ref_{c}"] for c in _ACT]) if f"ref_{_ACT[0]}" in log else None
    if ref is not None:
        shapes.append(Shape("planned body", robot.backbone(robot.to_configuration(ref), 8), palette.PLANNED,
                            width=5, dash="dash"))
    shapes.append(Shape("constant curvature of encoders", robot.backbone(q_meas, 8),
                        palette.CONSTANT_CURVATURE, width=4, dash="dot"))
    for prefix, name, color in (("est_body", "estimated body (UKF)", palette.ESTIMATED),
                                ("true_body", "true body (simulation)", palette.TRUE)):
        pts = logged_points(log, prefix)
        if pts is not None:
            shapes.append(Shape(name, np.nan_to_num(pts), color))
    paths = {}
    for prefix, name, color in (("ref_tip", "planned tip path", palette.PLANNED_TIP),
                                ("ref_mid", "planned mid path", palette.PLANNED_MID),
                                ("true_tip", "true tip path", palette.TRUE),
                                ("tip", "measured tip", palette.MEASURED),
                                ("est_tip", "estimated tip path", palette.ESTIMATED)):
        pts = _columns(log, prefix)
        if pts is not None:
            paths[name] = (pts[~np.any(np.isnan(pts), axis=1)], color)
    title = f"run {Path(path).name}{note}"
    if "true_min_clearance_mm" in log and not np.all(np.isnan(log["true_min_clearance_mm"])):
        title += f": min true clearance {np.nanmin(log['true_min_clearance_mm']):.2f} mm"
    return ViewData(title=title, times=log["t"], shapes=shapes, paths=paths, obstacles=scene.obstacles,
                    stem_top=robot.base_length + q_meas[:, 4])


def view_data(path: Path) -> ViewData:
    """ViewData for a plan file (JSON) or a run log (CSV)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        from ..planning.plan import Plan

        return plan_view(Plan.load(path))
    if path.suffix.lower() == ".csv":
        return run_view(path)
    raise ConfigError(f"{path}: view takes a plan (.json) or a run log (.csv)")
