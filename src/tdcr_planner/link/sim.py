"""The in-process simulated robot behind the :class:`~tdcr_planner.link.base.RobotLink` interface."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..sim.factory import make_plant
from ..sim.sensors import Sensors, reset_sensors
from .base import Feedback, LinkError, RobotLink, TrueState

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..sim.factory import Plant
    from ..world.tracking import ObstacleReport

__all__ = ["SimLink", "sim_link"]


class SimLink(RobotLink):
    """A simulated robot (:func:`~tdcr_planner.sim.make_plant`) measured by :class:`Sensors`.

    One period of the plant per :meth:`receive`.

    Parameters
    ----------
    robot : Robot
    plant : FrictionPlant or CosseratPlant, optional
        Default: a plant of ``robot`` with its ``[plant]`` parameters.
    sensors : Sensors, optional
        Default: :class:`Sensors` with the default noise.
    period : float
        Control period, s.
    rng : None, int or numpy.random.Generator
        Seeds the default plant and sensors (independent streams).
    q_a0 : array_like, shape (5,), optional
        Initial actuation of the default plant, mm.
    model : {"friction", "cosserat"}, optional
        The default plant's model (:func:`tdcr_planner.sim.make_plant`; default: the robot file's).
    """

    realtime = False

    def __init__(self, robot: Robot, plant: Plant | None = None, sensors: Sensors | None = None,
                 period: float = 0.04, rng: int | np.random.Generator | None = None,
                 q_a0: ArrayLike | None = None, model: str | None = None) -> None:
        if not period > 0:
            raise InputError(f"period must be > 0, got {period!r}")
        plant_rng, sensor_rng = np.random.default_rng(rng).spawn(2)
        self.robot = robot
        self.plant = make_plant(robot, model, rng=plant_rng, q_a0=q_a0) if plant is None else plant
        self.sensors = Sensors(rng=sensor_rng) if sensors is None else sensors
        self.period = float(period)
        self.t = 0.0
        self._target = self.plant.encoders()
        self._seq = -1
        self._open = False

    def open(self) -> Feedback:
        """Start the session: feedback of the initial state at t = 0, acknowledging no command."""
        self._open = True
        self.t = 0.0
        reset_sensors(self.sensors)
        self._target = self.plant.encoders()
        self._seq = -1  # a new session numbers its commands afresh, as a robot on UDP answers a hello
        return self._measure()

    def send(self, q_a: ArrayLike) -> None:
        """Set the actuation target q_A (5,), mm; applied from the next :meth:`receive`."""
        if not self._open:
            raise LinkError("send() before open()")
        q_a = np.asarray(q_a, dtype=float)
        if q_a.shape != (5,) or not np.all(np.isfinite(q_a)):
            raise InputError(f"actuation target must be 5 finite numbers, got {q_a!r}")
        self._target = q_a.copy()
        self._seq += 1

    @property
    def sent_seq(self) -> int:
        return self._seq

    def receive(self) -> Feedback:
        """Advance the plant one period toward the last target and measure it."""
        if not self._open:
            raise LinkError("receive() before open()")
        self.plant.step(self._target, self.period)
        self.t += self.period
        return self._measure()

    def _measure(self) -> Feedback:
        return dataclasses.replace(self.sensors.measure(self.plant, self.t), ack_seq=self._seq)

    def close(self) -> None:
        """End the session; the plant keeps its state."""
        self._open = False

    def truth(self) -> TrueState:
        """The plant's true backbone at ``robot.backbone_arc_lengths(20)``."""
        return TrueState(backbone=self.true_body(self.robot.backbone_arc_lengths(20)))

    def true_body(self, arc_lengths: ArrayLike) -> np.ndarray:
        """The plant's true body points (K, 3) mm at ``arc_lengths`` (K,) mm (its ``backbone``)."""
        return self.plant.backbone(arc_lengths)

    def obstacle_report(self) -> ObstacleReport | None:
        """None: the in-process world's obstacles are tracked beside the link, by
        :class:`~tdcr_planner.world.tracking.SimulatedTracker` on the run's clock."""
        return None


def sim_link(url: str, robot: Robot, *, period: float, start: ArrayLike | None = None, seed: int = 0,
             plant: str | None = None) -> SimLink:
    """The link ``sim`` of :data:`~tdcr_planner.link.LINKS`: a new simulated robot seeded with
    ``seed``, standing at ``start`` (default: its plant's rest actuation), its model ``plant``
    (default: the robot file's, :func:`~tdcr_planner.sim.make_plant`)."""
    if url != "sim":
        raise InputError(f"link {url!r}: the simulated robot's link is just 'sim'")
    return SimLink(robot, rng=seed, q_a0=start, period=period, model=plant)
