"""Simulated sensors: motion-capture tip pose and motor encoders, with noise, dropouts, outliers."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..io.feedback import STATUS_LIMIT, STATUS_SENSOR_INVALID, Feedback

if TYPE_CHECKING:
    from .factory import Plant

__all__ = ["SensorParams", "Sensors", "reset_sensors"]


@dataclass(frozen=True)
class SensorParams:
    """Noise model of the measurements.

    Attributes
    ----------
    mocap_sigma_mm : float
        Standard deviation of each tip position coordinate, mm (paper: 0.52 mm calibration).
    direction_sigma : float
        Standard deviation of the tip direction's angular error about each of
        the two axes normal to it, rad.
    encoder_resolution_mm : float
        Encoder quantisation step, mm (0: exact).
    dropout_prob : float
        Probability that a sample has no tip pose (tracker lost the markers).
    outlier_prob : float
        Probability that the tip position jumps by ``outlier_mm`` in a random direction.
    outlier_mm : float
        Size of an outlier, mm.
    mocap_latency_s : float
        The tracker's latency, s: each feedback carries the tip pose of the newest sample taken
        at least this long before it, stamped with that sample's time (``Feedback.tip_t``; over
        UDP ``mocap_t_ns``); none before the first such sample, or when that sample was a
        dropout (0: measured with the encoders). The tracker samples at each feedback, so its
        poses are ``ceil(latency / period)`` periods old, which the controller takes as stale
        beyond ``CheckSettings.stale_s`` (0.2 s); on a real-time link (``sim-server``) the
        periods jitter, so keep the latency a period below that.
    """

    mocap_sigma_mm: float = 0.5
    direction_sigma: float = 0.005
    encoder_resolution_mm: float = 0.001
    dropout_prob: float = 0.0
    outlier_prob: float = 0.0
    outlier_mm: float = 20.0
    mocap_latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mocap_sigma_mm", "direction_sigma", "encoder_resolution_mm", "outlier_mm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"SensorParams.{name} must be a finite number >= 0, got {value!r}")
        latency = self.mocap_latency_s
        if not (np.isfinite(latency) and 0.0 <= latency <= 10.0):
            raise InputError(f"SensorParams.mocap_latency_s must be in [0, 10] s, got {latency!r}")
        for name in ("dropout_prob", "outlier_prob"):
            value = getattr(self, name)
            if not (0.0 <= value <= 1.0):
                raise InputError(f"SensorParams.{name} must be in [0, 1], got {value!r}")


class Sensors:
    """Measures a simulated robot (:func:`~tdcr_planner.sim.make_plant`).

    Parameters
    ----------
    params : SensorParams, optional
    rng : None, int or numpy.random.Generator
        Noise source; same seed, same measurements.
    """

    def __init__(self, params: SensorParams | None = None,
                 rng: int | np.random.Generator | None = None) -> None:
        self.params = SensorParams() if params is None else params
        self._rng = np.random.default_rng(rng)
        # the tracker's samples not yet delivered: (t s, tip, direction), None for a dropout
        self._poses: deque[tuple[float, np.ndarray | None, np.ndarray | None]] = deque()

    def reset(self) -> None:
        """Forget the samples not yet delivered (a late tracker's): a new session's feedback does
        not carry a pose from before it (:class:`~tdcr_planner.link.server.SimServer` calls it)."""
        self._poses.clear()

    def measure(self, plant: Plant, t: float) -> Feedback:
        """One sample of the plant at time t (s).

        The tip pose is None (status ``STATUS_SENSOR_INVALID``) on a dropout;
        ``STATUS_LIMIT`` is set when the plant's last command was clamped.
        """
        p, rng = self.params, self._rng
        enc = plant.encoders()
        if p.encoder_resolution_mm > 0:
            enc = np.round(enc / p.encoder_resolution_mm) * p.encoder_resolution_mm
        status = STATUS_LIMIT if plant.limit_hit else 0
        # Draw every random number each sample so the noise stream does not depend on the events.
        noise = rng.standard_normal(6)
        events = rng.random(2)
        jump = rng.standard_normal(3)
        if events[0] < p.dropout_prob:
            self._poses.append((float(t), None, None))
        else:
            tip, direction = plant.tip_pose()
            tip = tip + p.mocap_sigma_mm * noise[:3]
            if events[1] < p.outlier_prob:
                tip = tip + p.outlier_mm * jump / np.linalg.norm(jump)
            tilt = p.direction_sigma * noise[3:]
            tilt -= direction * (tilt @ direction)  # small rotation: perturb normal to the direction
            direction = direction + tilt
            self._poses.append((float(t), tip, direction / np.linalg.norm(direction)))
        return self._delivered(float(t), enc, status)

    def _delivered(self, t: float, enc: np.ndarray, status: int) -> Feedback:
        """The feedback at t s: the sample just taken, or the newest at least the latency old
        (no pose: a dropout, or no sample that old yet)."""
        latency = self.params.mocap_latency_s
        due = t - latency + 1e-9  # a latency of whole periods meets the sample times exactly
        while len(self._poses) > 1 and self._poses[1][0] <= due:
            self._poses.popleft()
        if not self._poses or self._poses[0][0] > due:
            return Feedback(t, enc, None, None, status | STATUS_SENSOR_INVALID)
        t_pose, tip, direction = self._poses.popleft()  # delivered once
        if tip is None:
            return Feedback(t, enc, None, None, status | STATUS_SENSOR_INVALID)
        return Feedback(t, enc, tip, direction, status, tip_t=None if latency == 0.0 else t_pose)


def reset_sensors(sensors: object) -> None:
    """Call ``sensors.reset()`` if it has one (:meth:`Sensors.reset`; a sensors object of a user's
    own may not): what a simulated robot does when a new session starts, so that a late
    tracker's samples of the last session are not the new one's."""
    reset = getattr(sensors, "reset", None)
    if reset is not None:
        reset()
