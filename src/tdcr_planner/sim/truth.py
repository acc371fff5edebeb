"""The true (simulated) body's clearance over time: per-obstacle minima and intrusions.

A simulated robot knows where its body really is. Both places that judge a run by that body use
this module: the closed loop (:mod:`tdcr_planner.control.loop`, over the in-process link) and the
simulated robot behind UDP (:class:`tdcr_planner.link.server.SimServer`), so a run over UDP is
judged exactly as a run in process. The gaps are the scene's exact ones
(:meth:`tdcr_planner.world.clearance.ObstacleSet.gaps`, capsules of the body's radius around the
backbone).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypedDict

import numpy as np

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["true_gaps", "GapRecord", "GapFields"]


class GapFields(TypedDict):
    """:meth:`GapRecord.to_dict`: a record's JSON fields, mm (K obstacles).

    ``cycles_measured`` cycles added; ``min_true_clearance_mm`` the smallest
    gap to any obstacle (NaN before a cycle, inf without obstacles);
    ``min_true_clearance_per_obstacle_mm`` (K,) (empty before a cycle);
    ``intruded_obstacles`` and ``margin_violated_obstacles`` obstacle indices
    (gap below 0, below the clearance); ``intrusion_cycles_per_obstacle`` (K,).
    """

    cycles_measured: int
    min_true_clearance_mm: float
    min_true_clearance_per_obstacle_mm: list[float]
    intruded_obstacles: list[int]
    intrusion_cycles_per_obstacle: list[int]
    margin_violated_obstacles: list[int]


def true_gaps(scene: Scene, robot: Robot, backbone: np.ndarray) -> np.ndarray:
    """Gap of the body around ``backbone`` (m, 3) mm to every obstacle of ``scene``, shape (K,), mm."""
    return scene.geometry.gaps(np.asarray(backbone, dtype=float), 0.5 * robot.outer_diameter)


class GapRecord:
    """The smallest gap to each obstacle and the cycles spent inside it, over the cycles added.

    Parameters
    ----------
    n_obstacles : int
        K.
    clearance : float
        The scene's required clearance, mm: an obstacle whose gap fell below it is "margin violated".
    """

    def __init__(self, n_obstacles: int, clearance: float) -> None:
        self.clearance = float(clearance)
        self.cycles = 0
        self.min_per_obstacle = np.full(int(n_obstacles), np.inf)
        self.intrusion_cycles = np.zeros(int(n_obstacles), dtype=np.int64)

    def add(self, gaps: np.ndarray) -> None:
        """One cycle's gaps (K,), mm."""
        gaps = np.asarray(gaps, dtype=float).reshape(self.min_per_obstacle.shape)
        self.cycles += 1
        np.minimum(self.min_per_obstacle, gaps, out=self.min_per_obstacle)
        self.intrusion_cycles += gaps < 0

    @property
    def intruded(self) -> tuple[int, ...]:
        """Obstacles the body entered (gap < 0) in any cycle."""
        return tuple(int(j) for j in np.nonzero(self.intrusion_cycles)[0])

    @property
    def margin_violated(self) -> tuple[int, ...]:
        """Obstacles whose gap fell below the required clearance in any cycle."""
        return tuple(int(j) for j in np.nonzero(self.min_per_obstacle < self.clearance)[0])

    @property
    def min_clearance_mm(self) -> float:
        """Smallest gap to any obstacle over the cycles, mm (inf without obstacles, NaN before a cycle)."""
        if not self.cycles:
            return float("nan")
        return float(self.min_per_obstacle.min()) if self.min_per_obstacle.size else float("inf")

    def to_dict(self) -> GapFields:
        """The record as JSON fields (``sim-server --report``; NaN and inf are written as null)."""
        measured = self.cycles > 0
        return {
            "cycles_measured": self.cycles,
            "min_true_clearance_mm": self.min_clearance_mm,
            "min_true_clearance_per_obstacle_mm": self.min_per_obstacle.tolist() if measured else [],
            "intruded_obstacles": list(self.intruded),
            "intrusion_cycles_per_obstacle": self.intrusion_cycles.tolist(),
            "margin_violated_obstacles": list(self.margin_violated),
        }
