"""What every online controller shares: its result, its interface, the open-loop baseline.

A controller is called once per control cycle with the measured actuation,
the *estimated* body points at its own ``arc_lengths`` and the reference
window of its horizon; it returns a :class:`RefinerResult` whose ``command``
is the absolute actuation target to send.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..model.rate_limit import limit_step
from .reference import ReferenceWindow

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["RefinerResult", "Controller", "OpenLoop", "rate_limited"]


@dataclass
class RefinerResult:
    """One control cycle's solve.

    Attributes
    ----------
    x : ndarray
        The decision variables: for the MPC the input corrections Delta u
        (N_p, 5), mm/s; for NSP and open loop the applied rate (1, 5).
    fun : float
        Objective value at ``x`` (0 when the method has none).
    nit : int
        Outer (SQP) iterations.
    status : str
        ``"solved"``, ``"max_iterations"``, ``"fallback"`` (QP failed, plan
        command sent), ``"nsp"`` or ``"open_loop"``.
    success : bool
        False when the method failed and the plan's command was sent instead.
    message : str
    solve_time : float
        Wall time of the solve, s.
    command : ndarray, shape (5,)
        Absolute actuation target for the next cycle, mm (within the limits).
    rate : ndarray, shape (5,)
        Commanded rate ``(command - q_a) / T``, mm/s.
    info : dict
        Method-specific details (e.g. OSQP iterations, predicted distances).
    """

    x: np.ndarray
    fun: float
    nit: int
    status: str
    success: bool
    message: str
    solve_time: float
    command: np.ndarray
    rate: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def rate_limited(robot: Robot, q_a: ArrayLike, target: ArrayLike, period: float) -> np.ndarray:
    """The command (5,) mm toward ``target`` (5,) mm from ``q_a`` (5,) mm for one period (s).

    Each axis moves at most its rate limit times ``period`` (the box the MPC
    plans in), then the command is clipped onto the actuation limits.
    """
    return robot.clip_actuation(limit_step(robot, q_a, target, period)[0])


class Controller(abc.ABC):
    """A per-cycle controller.

    Attributes
    ----------
    name : str
    robot : Robot
    period : float
        Control period T, s.
    horizon : int
        Reference steps the controller reads per cycle.
    arc_lengths : ndarray, shape (m,)
        Where the loop must evaluate the estimated body points it passes in;
        ``robot.backbone_arc_lengths(points_per_segment)`` (the tip last, the
        rigid link between indices ``points_per_segment - 1`` and
        ``points_per_segment``).
    gap_margin : ndarray, shape (K,) or None
        Set by the loop before each :meth:`step`: per obstacle, how far the estimated gap's
        lower bound lies below the gap of the estimated body (k sigma), mm. A controller that
        keeps obstacles away subtracts it from its gaps, so that it keeps the lower bound away;
        None (or one it ignores): the estimated body's own gaps.
    """

    name: str = "controller"
    horizon: int = 1
    gap_margin: np.ndarray | None = None
    #: The obstacles it keeps away from (those that read one); the loop replaces it each cycle when
    #: the world moves, with the obstacles where they are predicted now.
    scene: Scene | None = None
    #: Set by the loop when the world moves: each obstacle's predicted velocity (K, 3), mm/s.
    obstacle_velocity: np.ndarray | None = None
    #: Set by the loop while the reference holds its goal (its final hold): the tip position
    #: (3,) mm to steer from, the settled measured tip (:attr:`LoopSettings.goal_filter_s
    #: <tdcr_planner.control.loop.LoopSettings.goal_filter_s>`); None: the estimated body's tip.
    #: A controller that tracks the tip steers it to the goal from there and keeps the rest of the
    #: body where it is: the goal is the tip's.
    settled_tip: np.ndarray | None = None
    #: Whether it pushes the body away from obstacles on its own while the reference is held
    #: (the loop then holds the reference while a gap's lower bound is below the clearance).
    restores_clearance: bool = False

    def __init__(self, robot: Robot, period: float = 0.04, points_per_segment: int = 10) -> None:
        if not period > 0:
            raise InputError(f"period must be > 0, got {period!r}")
        self.robot = robot
        self.period = float(period)
        self.points_per_segment = int(points_per_segment)
        self.arc_lengths = robot.backbone_arc_lengths(points_per_segment)

    @property
    def tracking_offset(self) -> np.ndarray | None:
        """The tip and mid (6,) mm this controller last steered, less the model's at that cycle's
        actuation; None: it steers the estimated body as it is (the loop seeds the goal's settled
        tip from it, so that the tip steered does not step at the goal)."""
        return None

    def shape_state(self, points: np.ndarray) -> np.ndarray:
        """State x = (tip, mid) (6,) of body points at :attr:`arc_lengths`.

        The mid position is the centre of the rigid (straight) link, so it is
        exactly the midpoint of the link's two end points.
        """
        n = self.points_per_segment
        return np.concatenate([points[-1], 0.5 * (points[n - 1] + points[n])])

    @abc.abstractmethod
    def step(self, q_a: ArrayLike, points: ArrayLike, window: ReferenceWindow) -> RefinerResult:
        """One cycle.

        Parameters
        ----------
        q_a : ndarray, shape (5,)
            Measured actuation (encoders), mm.
        points : ndarray, shape (m, 3)
            Estimated body points at :attr:`arc_lengths`, mm.
        window : ReferenceWindow
            Reference over :attr:`horizon` steps from this cycle.
        """

    def reset(self) -> None:  # noqa: B027 - stateless controllers have nothing to forget
        """Forget warm-start state (a new run begins)."""

    def _margin(self, n_obstacles: int) -> np.ndarray:
        """:attr:`gap_margin` as K = ``n_obstacles`` finite values >= 0, mm (zeros when unset)."""
        m = self.gap_margin
        if m is None:
            return np.zeros(n_obstacles)
        m = np.asarray(m, dtype=float).reshape(-1)
        if m.shape != (n_obstacles,):
            raise InputError(f"gap_margin must have one value per obstacle ({n_obstacles}), "
                             f"got shape {m.shape}")
        return np.where(np.isfinite(m), np.maximum(m, 0.0), 0.0)


class OpenLoop(Controller):
    """The plan without refinement: sends the plan's next actuation, rate-limited and clamped."""

    name = "none"

    def step(self, q_a: ArrayLike, points: ArrayLike, window: ReferenceWindow) -> RefinerResult:
        t0 = time.perf_counter()
        cmd = rate_limited(self.robot, q_a, window.actuation[1], self.period)
        rate = (cmd - np.asarray(q_a, float)) / self.period
        return RefinerResult(x=rate[None, :], fun=0.0, nit=0, status="open_loop", success=True,
                             message="plan command", solve_time=time.perf_counter() - t0, command=cmd,
                             rate=rate)
