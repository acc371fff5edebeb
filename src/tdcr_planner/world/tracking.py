"""Obstacle tracking: where the obstacles are, as a tracker reports them, and where they will be.

A *tracker* is anything the closed loop can ask, each cycle, for the obstacles' positions at the
run's time t (s, 0 at the first motion command): a callable ``tracker(t)`` or an object with a
``report(t)`` method, returning an :class:`ObstacleReport` (or a bare (K, 3) array, taken as
measured at t), or None when it has nothing new. :func:`as_tracker` makes either one a function.

- :class:`SimulatedTracker`: the simulated world's tracker, which reports the scene's motion
  (:mod:`tdcr_planner.world.motion`) late by a latency and with Gaussian noise;
- a robot link's tracker reports what its robot sends (``obstacles`` datagrams,
  ``docs/PROTOCOL.md``; :meth:`tdcr_planner.link.base.RobotLink.obstacle_report`).

:class:`ObstaclePredictor` turns the reports into a constant-velocity prediction with a bound:
over any future interval each obstacle lies within a ball around the predicted path, which the
refiner's horizon and the certificate of the plan's remainder use.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

if TYPE_CHECKING:
    from .scene import Scene

__all__ = ["ObstacleReport", "SimulatedTracker", "ObstaclePredictor", "PredictionSettings", "as_tracker",
           "Tracker", "MovingBalls", "ScheduledBalls", "PredictedBalls"]


class ObstacleReport(NamedTuple):
    """Obstacle positions (K, 3) mm in the scene frame measured at ``stamp_s`` (run time, s); a row
    of NaN: that obstacle was not seen."""

    positions: np.ndarray
    stamp_s: float


class _Reports(Protocol):
    def report(self, t: float) -> ObstacleReport | np.ndarray | None: ...


#: What :func:`as_tracker` accepts.
Tracker = Callable[[float], "ObstacleReport | np.ndarray | None"] | _Reports


def as_tracker(tracker: Tracker, n_obstacles: int) -> Callable[[float], ObstacleReport | None]:
    """``tracker`` as a function of the run time t (s) giving a checked :class:`ObstacleReport` or None.

    InputError when ``tracker`` is neither callable nor has ``report``; a report of another shape
    than (K, 3), with ``n_obstacles`` = K, is refused when it arrives (InputError naming it).
    """
    call = getattr(tracker, "report", tracker)
    if not callable(call):
        raise InputError("tracker must be a callable tracker(t) or have report(t), "
                         f"got {type(tracker).__name__}")

    def report(t: float) -> ObstacleReport | None:
        out = call(t)
        if out is None:
            return None
        if not isinstance(out, ObstacleReport):
            out = ObstacleReport(np.asarray(out, dtype=float), float(t))
        positions = np.asarray(out.positions, dtype=float)
        if positions.shape != (n_obstacles, 3):
            raise InputError(f"the tracker reported positions of shape {positions.shape}, the scene has "
                             f"{n_obstacles} obstacles: give ({n_obstacles}, 3), NaN rows for unseen")
        if np.isinf(positions).any() or not np.isfinite(out.stamp_s) or out.stamp_s > t + 1e-9:
            raise InputError(f"the tracker's report at t = {t:g} s is not finite or is stamped in the "
                             f"future ({out.stamp_s!r} s)")
        return ObstacleReport(positions, float(out.stamp_s))

    return report


class SimulatedTracker:
    """A motion-capture tracker of the simulated world: the scene's obstacles where their motion has
    them ``latency_s`` ago, each coordinate with Gaussian noise of ``noise_mm``.

    Parameters
    ----------
    scene : Scene
        The true world (obstacles with motion, :mod:`tdcr_planner.world.motion`).
    latency_s : float
        Age of each report, s (``run --tracker-latency-ms``, default 40 ms).
    noise_mm : float
        Standard deviation of each reported coordinate, mm (``--tracker-noise-mm``, default 0.5).
    seed : int
    """

    def __init__(self, scene: Scene, latency_s: float = 0.04, noise_mm: float = 0.5, seed: int = 0) -> None:
        if not (0.0 <= latency_s <= 10.0 and 0.0 <= noise_mm <= 1000.0):
            raise InputError(f"tracker latency must be in [0, 10] s and noise in [0, 1000] mm, "
                             f"got {latency_s!r} s, {noise_mm!r} mm")
        self.scene, self.latency_s, self.noise_mm = scene, float(latency_s), float(noise_mm)
        self._rng = np.random.default_rng(seed)

    def report(self, t: float) -> ObstacleReport:
        stamp = float(t) - self.latency_s
        truth = np.array([ob.at(stamp).position for ob in self.scene.obstacles]).reshape(-1, 3)
        return ObstacleReport(truth + self.noise_mm * self._rng.standard_normal(truth.shape), stamp)


@dataclass(frozen=True)
class PredictionSettings:
    """How :class:`ObstaclePredictor` fits and bounds the obstacles' motion.

    Attributes
    ----------
    window_s : float
        Reports older than this (s) are dropped from the constant-velocity fit.
    noise_mm : float
        Standard deviation of a reported coordinate the bound assumes, mm.
    k_sigma : float
        The bound's radius is the fit's position and velocity errors times this many of their
        (per-coordinate) standard deviations: 3.6 holds 99.5 % of a 3-D Gaussian error (the
        chi distribution of 3 degrees of freedom).
    horizon_s : float
        The constant velocity is extrapolated this far past the last report (s); later the
        obstacle is predicted to stay there (a crossing obstacle does not cross forever).
    """

    window_s: float = 1.0
    noise_mm: float = 0.5
    k_sigma: float = 3.6
    horizon_s: float = 6.0

    def __post_init__(self) -> None:
        for name in ("window_s", "noise_mm", "k_sigma", "horizon_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= 1e4):
                raise InputError(f"PredictionSettings.{name} must be a number in [0, 1e4], got {value!r}")


class ObstaclePredictor:
    """Constant-velocity prediction of K obstacles from tracker reports, with a bounding ball.

    Each report updates a least-squares line per obstacle over the last ``window_s`` s of reports
    (an obstacle whose fitted speed is within ``k_sigma`` of its standard deviation is taken as
    still, at the reports' mean);
    :meth:`balls` gives, over time intervals, the centre and radius of a ball holding the obstacle
    under the prediction's assumptions (:class:`PredictionSettings`), around its *local-frame
    origin*: with a shape's bounding radius added, the whole shape.
    """

    def __init__(self, positions: ArrayLike, settings: PredictionSettings | None = None) -> None:
        p0 = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.settings = settings or PredictionSettings()
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self.position = p0.copy()  # (K, 3) at stamp
        self.velocity = np.zeros_like(p0)
        self.stamp = 0.0
        self.seen = np.zeros(len(p0), dtype=bool)  # a report has come for this obstacle
        # Standard deviations of the fit's position and velocity per obstacle, mm and mm/s: none
        # reported yet, the position is only the scene's (its noise), the velocity assumed 0.
        self.sigma = np.full((len(p0), 2), [self.settings.noise_mm, 0.0])

    def update(self, report: ObstacleReport) -> None:
        """Fit the reports of the last ``window_s`` s up to ``report`` (its NaN rows are skipped)."""
        s = self.settings
        if self._history and report.stamp_s <= self._history[-1][0]:
            return  # a report repeated or out of order says nothing new
        self._history.append((report.stamp_s, np.asarray(report.positions, dtype=float)))
        while self._history and self._history[0][0] < report.stamp_s - s.window_s:
            self._history.popleft()
        times = np.array([h[0] for h in self._history])
        pts = np.stack([h[1] for h in self._history])  # (n, K, 3)
        ok = np.isfinite(pts).all(axis=2)  # (n, K)
        for k in range(pts.shape[1]):
            t, p = times[ok[:, k]], pts[ok[:, k], k]
            if not len(t):
                continue
            self.seen[k] = True
            if len(t) == 1 or np.ptp(t) <= 0:
                self.position[k], self.velocity[k] = p[-1], 0.0
                self.sigma[k] = s.noise_mm, 0.0
                continue
            dt = t - t[-1]
            A = np.column_stack([np.ones_like(dt), dt])
            coef = np.linalg.lstsq(A, p, rcond=None)[0]  # at the newest stamp, and per second
            self.position[k], self.velocity[k] = coef[0], coef[1]
            self.sigma[k] = s.noise_mm * np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
            if np.linalg.norm(coef[1]) <= s.k_sigma * self.sigma[k, 1]:
                # No motion the noise could not explain: still, where the reports' mean has it (a
                # still obstacle's prediction does not grow with the time ahead).
                self.position[k], self.velocity[k] = p.mean(axis=0), 0.0
                self.sigma[k] = s.noise_mm / np.sqrt(len(t)), 0.0
        self.stamp = report.stamp_s

    def frozen(self) -> ObstaclePredictor:
        """A copy that later reports do not change (for a replan in another thread)."""
        out = copy.copy(self)
        out._history = deque()
        for name in ("position", "velocity", "seen", "sigma"):
            setattr(out, name, getattr(self, name).copy())
        return out

    def predict(self, t: ArrayLike) -> np.ndarray:
        """Predicted positions at times ``t`` (...,) s, shape (..., K, 3) mm."""
        tau = np.clip(np.asarray(t, dtype=float) - self.stamp, 0.0, self.settings.horizon_s)
        return self.position + tau[..., None, None] * self.velocity

    def balls(self, t0: ArrayLike, t1: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Balls holding each obstacle's origin over each interval [t0, t1] (...,) s: centres
        (..., K, 3) mm and radii (..., K) mm.

        The radius is half the predicted travel over the interval plus the prediction's error at
        its end, ``k_sigma`` times the fit's position sigma plus its velocity sigma times the time
        from the last report (up to the horizon).
        """
        s = self.settings
        t0, t1 = np.asarray(t0, dtype=float), np.asarray(t1, dtype=float)
        a, b = self.predict(t0), self.predict(t1)
        tau = np.clip(t1 - self.stamp, 0.0, s.horizon_s)[..., None]  # (..., 1)
        error = s.k_sigma * (self.sigma[:, 0] + tau * self.sigma[:, 1])  # (..., K)
        radius = 0.5 * np.linalg.norm(b - a, axis=-1) + error
        return 0.5 * (a + b), radius


class MovingBalls(Protocol):
    """Where moving obstacles may be over time, as balls (what
    :func:`~tdcr_planner.planning.certify.certify_moving` certifies against).

    Attributes
    ----------
    obstacles : ndarray, shape (Km,)
        The scene indices of the moving obstacles.
    """

    obstacles: np.ndarray

    def balls(self, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Over each interval [t0, t1] (n,) s, balls holding each moving obstacle's whole shape:
        centres (n, Km, 3) and radii (n, Km), mm."""
        ...


class ScheduledBalls:
    """The balls of a scene's own motion (:mod:`tdcr_planner.world.motion`): exact, the box of the
    offset over each interval (:meth:`Motion.box`) about the position, plus the shape's bounding
    radius (a sphere's: its own)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.obstacles = np.flatnonzero(scene.moving)
        self._radius = np.array([scene.obstacles[k].bounding_radius for k in self.obstacles])

    def balls(self, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        centres, radii = [], []
        for k in self.obstacles:
            ob = self.scene.obstacles[k]
            assert ob.motion is not None
            lo, hi = ob.motion.box(t0, t1)
            centres.append(ob.position + 0.5 * (lo + hi))
            radii.append(0.5 * np.linalg.norm(hi - lo, axis=-1))
        return np.stack(centres, axis=-2), np.stack(radii, axis=-1) + self._radius


class PredictedBalls:
    """The balls of a tracker's prediction (:meth:`ObstaclePredictor.balls`) for the obstacles
    ``moving`` (K,) bool marks, plus each shape's bounding radius and ``margin`` (K,) mm (the
    uncertainty of the robot's body's gap to it, say; default 0)."""

    def __init__(self, predictor: ObstaclePredictor, scene: Scene, moving: ArrayLike,
                 margin: ArrayLike | None = None) -> None:
        self.predictor = predictor
        self.obstacles = np.flatnonzero(np.asarray(moving, dtype=bool))
        extra = np.zeros(scene.n_obstacles) if margin is None else np.asarray(margin, dtype=float)
        self._radius = np.array([scene.obstacles[k].bounding_radius for k in self.obstacles]) \
            + extra[self.obstacles]

    def balls(self, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        centres, radii = self.predictor.balls(t0, t1)
        return centres[..., self.obstacles, :], radii[..., self.obstacles] + self._radius
