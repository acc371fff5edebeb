"""One control cycle as the closed loop hands it on, and the view of the loop its recorder reads.

Apart from :mod:`.loop` so that the recorder (:mod:`.recorder`) and the loop that drives it do
not import each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..estimation.ukf import ShapeEstimator
    from ..io.feedback import Feedback
    from ..link.base import RobotLink
    from ..planning.plan import Plan
    from ..world.scene import Scene
    from .base import Controller, RefinerResult
    from .moving import MovingWorld
    from .reference import Reference, ReferenceWindow

__all__ = ["Cycle", "LoopView", "SettingsView"]


class SettingsView(Protocol):
    """What a recorder reads of the loop's settings (:class:`~tdcr_planner.control.loop.LoopSettings`)."""

    def to_dict(self) -> dict[str, object]: ...


class LoopView(Protocol):
    """What a recorder reads of the running loop (:class:`~tdcr_planner.control.loop.ClosedLoop`)."""

    plan: Plan
    scene: Scene
    link: RobotLink
    controller: Controller
    reference: Reference
    estimator: ShapeEstimator
    world: MovingWorld | None

    @property
    def settings(self) -> SettingsView: ...  # read-only, so that any settings with to_dict() will do


@dataclass(frozen=True)
class Cycle:
    """One control cycle, as :meth:`ClosedLoop.step <tdcr_planner.control.loop.ClosedLoop.step>`
    returns it.

    Attributes
    ----------
    index : int
        Cycle k, from 0.
    progress : int
        The reference cycle it tracked (its window starts there).
    feedback : Feedback or None
        The checked feedback it used (None: none arrived).
    measurement : ndarray, shape (6,) or None
        The UKF's tip measurement (position mm, unit direction); None: prediction only.
    encoders : ndarray, shape (5,)
        Measured actuation it used (the last one when feedback was missing), mm.
    pose_encoders : ndarray, shape (5,) or None
        The actuation at the time its tip pose was measured, which the estimator's update
        compared the pose with (the feedbacks' encoders interpolated to a late pose's stamp;
        ``encoders`` for an unstamped pose or none), mm; None: ``encoders``.
    est_body : ndarray, shape (m, 3)
        Estimated body points at the controller's arc lengths, mm.
    window : ReferenceWindow
    result : RefinerResult
        The controller's solve; ``result.command`` is what was asked for.
    sent : ndarray, shape (5,)
        The command as it went on the wire (``link.limit``), mm.
    est_gaps : ndarray, shape (K,)
        Estimated gap to each obstacle, mm.
    true_body : ndarray, shape (m', 3) or None
        Ground-truth backbone (simulation only), mm.
    true_gaps : ndarray, shape (K,) or None
    estimator_ms, refiner_ms : float
        Compute time of the estimator and of the controller, ms.
    est_gap_sigma, est_gap_lower : ndarray, shape (K,) or None
        Standard deviation of each estimated gap (the estimator's covariance through the body)
        and its lower bound ``est_gaps - k sigma`` (:class:`LoopSettings
        <tdcr_planner.control.loop.LoopSettings>`), mm.
    obstacles : ndarray, shape (K, 3) or None
        Where the loop had each obstacle this cycle (a moving world's tracked and predicted
        positions), mm; None in a still world.
    """

    index: int
    progress: int
    feedback: Feedback | None
    measurement: np.ndarray | None
    encoders: np.ndarray
    est_body: np.ndarray
    window: ReferenceWindow
    result: RefinerResult
    sent: np.ndarray
    est_gaps: np.ndarray
    true_body: np.ndarray | None
    true_gaps: np.ndarray | None
    estimator_ms: float
    refiner_ms: float
    est_gap_sigma: np.ndarray | None = None
    est_gap_lower: np.ndarray | None = None
    obstacles: np.ndarray | None = None
    pose_encoders: np.ndarray | None = None
