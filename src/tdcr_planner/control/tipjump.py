"""A step in the tip pose that the encoders do not explain: a change-point test for :class:`RobotChecks`.

A tracker whose markers slip, or a link that adds a bias, moves the measured tip by a step. The
estimator takes such a step up into its shape state within an update or two, and what is left
of it in the innovations is of the size honest runs show (a friction robot's body lags its
encoders by millimetres where they reverse), so the windowed innovation test sees a bias late.
A step is still plain in the *offset* of the measured tip from the model's tip at the encoders
(the nominal, undeformed model: no estimated state, whose meaning turns with the bending plane):
an honest body deforms continuously as it moves, so its offset bends over time but does not jump.

Per fresh tip measurement, the last ``2 m`` offsets (``m`` = ``CheckSettings.jump_window``) are
fitted by two straight lines in time, one through the first ``m`` and one through the last ``m``;
the step is the difference of the two lines at the boundary. It is compared with

``B = hypot(floor, c * sigma * g) + share * (A_tip + gain * A_enc)``

- ``sigma``: the tracker's noise, mm, the median over recent windows of each window's typical
  residual (the median residual's length, scaled to a standard deviation: a glitch, which stays
  in 2 m windows, moves it little; the robot's own, whatever its tracker), ``g`` the fits'
  extrapolation gain (the step's standard deviation over ``sigma``) and ``c`` the
  3-degree-of-freedom chi quantile at ``consistency_p``;
- ``floor`` (``jump_floor_mm``): how much an honest offset bends within a window when the
  motion does not;
- ``A_tip`` and ``A_enc``: how far the model's tip (mm) and the encoders (mm) depart from two
  straight lines themselves over the same windows (their step plus their largest residual), with
  ``share`` (``jump_motion_share``) and ``gain`` (``jump_encoder_gain``, mm of tip offset per mm of
  actuation): a command that jumps or reverses (a refiner pushing off, a retreat, a z_T reversal)
  bends the honest offset in proportion, a tracker's bias does not move the encoders at all.

A window whose own scatter (the root mean square of its residuals) is over three times ``sigma``
(a single outlier) is not judged;
neither is one spanning more than twice the usual time (a dropout's gap). A step beyond ``B`` is
the ``consistency`` fault.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2

from ..errors import InputError

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["TipJumpTest", "TipJump"]

_HISTORY = 50  # windows whose scatter and spacing make the reference
_MIN_HISTORY = 10  # windows seen before the first judgement
_OUTLIER = 3.0  # a window scattered this many times the reference is not judged
_SPAN = 2.0  # nor one spanning this many times the usual time
_ENCODERS_CAP = 4096  # feedbacks kept at most for a late tip pose (a bound on memory)
_SCATTER_FLOOR_MM = 0.05  # the reference's least value for that comparison (an exact tracker)
_CHI3_MEDIAN = math.sqrt(float(chi2.ppf(0.5, 3)))  # median length of a 3-D standard normal vector


@dataclass(frozen=True)
class TipJump:
    """A step found by :class:`TipJumpTest`: its size and bound, mm, and the tip measurements
    since it (the test's window)."""

    size_mm: float
    bound_mm: float
    since: int


def _two_lines(t: np.ndarray, y: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Lines through the first m and the last len(t) - m rows of y (n, k) at times t (n,) s.

    Returns the step at the boundary (k,), the residuals (n, k) and the step's variance gain
    (its variance over that of one sample's noise)."""
    tb = 0.5 * (t[m - 1] + t[m])
    steps, residuals, gain = [], [], 0.0
    for part in (slice(0, m), slice(m, None)):
        a = np.stack([np.ones(len(t[part])), t[part] - tb], axis=1)
        coef, *_ = np.linalg.lstsq(a, y[part], rcond=None)
        steps.append(coef[0])
        residuals.append(y[part] - a @ coef)
        gain += float(np.linalg.inv(a.T @ a)[0, 0])
    return steps[1] - steps[0], np.vstack(residuals), gain


def _departure(step: np.ndarray, residuals: np.ndarray) -> float:
    """How far a motion departs from two straight lines: its step (k,) plus its largest residual
    (n, k), in their unit."""
    return float(np.linalg.norm(step) + np.max(np.linalg.norm(residuals, axis=1)))


class TipJumpTest:
    """The streaming test of the module docstring, for one run.

    Parameters
    ----------
    robot : Robot
        The model whose tip at the encoders the offsets are taken from.
    window : int
        Measurements per line, ``m`` (``CheckSettings.jump_window``).
    floor_mm, motion_share, encoder_gain : float
        ``floor``, ``share`` and ``gain`` of the bound (``CheckSettings.jump_floor_mm``,
        ``jump_motion_share``, ``jump_encoder_gain``).
    p : float
        False-alarm probability of one step from the tracker's noise (``consistency_p``).
    keep_s : float
        How long the feedbacks' encoders are kept for a late tip pose, s (``stale_s``: a pose
        older than that is stale and never reaches the test).

    :func:`tdcr_planner.control.watchdog.tip_jump_test` builds one from a ``CheckSettings``.
    """

    def __init__(self, robot: Robot, *, window: int, floor_mm: float, motion_share: float,
                 encoder_gain: float, p: float, keep_s: float = 0.2) -> None:
        self.robot = robot
        self._m = window
        self._floor, self._share, self._gain = floor_mm, motion_share, encoder_gain
        self._rows: deque[tuple[float, np.ndarray]] = deque(maxlen=2 * self._m)  # (t s, (11,))
        self._encoders: deque[tuple[float, np.ndarray]] = deque(maxlen=_ENCODERS_CAP)  # (t s, (5,))
        self._keep_s = keep_s
        self._scatter: deque[float] = deque(maxlen=_HISTORY)
        self._span: deque[float] = deque(maxlen=_HISTORY)
        self._c = math.sqrt(float(chi2.ppf(1.0 - p, 3)))
        #: The last window judged (its step and bound, beyond it or not); None before the first.
        self.last: TipJump | None = None

    def add(self, t: float, encoders: np.ndarray, tip: np.ndarray | None,
            tip_t: float | None = None) -> TipJump | None:
        """Take a fresh feedback: robot time t s, encoders (5,) mm, and its tip position (3,) mm
        (None: none) measured at robot time ``tip_t`` s (None: at t).

        Returns the step when it is beyond its bound, else None. A tip pose no later than the
        last one taken (a slower tracker's pose sent again) is not a new measurement: it is
        ignored. One older than ``t`` is compared with the encoders interpolated to its time
        (the feedbacks' encoders are kept for that); one older than those kept is ignored."""
        if self._encoders and t < self._encoders[-1][0]:
            raise InputError(f"feedback time {t!r} s is before the last one's, {self._encoders[-1][0]!r} s")
        if self._encoders and t == self._encoders[-1][0]:
            self._encoders.pop()  # one time, one reading: the interpolation needs increasing times
        self._encoders.append((float(t), np.asarray(encoders, dtype=float)))
        while self._encoders[0][0] < t - 2.0 * self._keep_s and len(self._encoders) > 2:  # with room
            self._encoders.popleft()
        at = float(t) if tip_t is None or not math.isfinite(tip_t) else min(float(tip_t), float(t))
        if tip is None or (self._rows and at <= self._rows[-1][0]):
            return None
        enc = self.encoders_at(at)
        return None if enc is None else self._take(at, enc, np.asarray(tip, dtype=float))

    def encoders_at(self, t: float) -> np.ndarray | None:
        """The encoders (5,) mm at robot time t s, linear between the kept feedbacks, the last
        ones after them (None: before them, or none kept)."""
        if not self._encoders:
            return None
        times = np.array([e[0] for e in self._encoders])
        if t < times[0]:
            return None
        values = np.array([e[1] for e in self._encoders])
        return np.array([np.interp(t, times, values[:, j]) for j in range(values.shape[1])])

    def _take(self, t: float, encoders: np.ndarray, tip: np.ndarray) -> TipJump | None:
        nominal = self.robot.tip_position(self.robot.to_configuration(encoders))
        self._rows.append((t, np.concatenate([tip - nominal, nominal, encoders])))
        if len(self._rows) < 2 * self._m:
            return None
        times = np.array([r[0] for r in self._rows])
        step, res, gain = _two_lines(times, np.array([r[1] for r in self._rows]), self._m)
        scatter = math.sqrt(float(np.sum(res[:, :3] ** 2)) / (3 * (2 * self._m - 4)))
        # a residual of a line through m points has (m - 2) / m of a sample's variance on average
        typical = float(np.median(np.linalg.norm(res[:, :3], axis=1))) / (
            _CHI3_MEDIAN * math.sqrt(1.0 - 2.0 / self._m))
        span = float(times[-1] - times[0])
        judged = len(self._scatter) >= _MIN_HISTORY
        sigma = float(np.median(self._scatter)) if judged else 0.0
        if judged:
            usual = float(np.median(self._span))
            judged = scatter <= _OUTLIER * max(sigma, _SCATTER_FLOOR_MM) and span <= _SPAN * usual
        self._scatter.append(typical)
        self._span.append(span)
        if not judged:
            return None
        motion = _departure(step[3:6], res[:, 3:6]) + self._gain * _departure(step[6:], res[:, 6:])
        bound = math.hypot(self._floor, self._c * sigma * math.sqrt(gain)) + self._share * motion
        self.last = TipJump(float(np.linalg.norm(step[:3])), bound, self._m)
        return self.last if self.last.size_mm > bound else None
