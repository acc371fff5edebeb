"""A calibrated shape model (``model.toml``) and the UKF's model of a robot calibrated with it.

The model (written by ``tdcr-planner calibrate``, :mod:`.calibration`) is the
cubic-bending backbone of :mod:`.cubic_model` with a *prior*: its twelve
parameters ``beta`` as a function of the encoders, a ridge regression on
polynomial features of the actuation (:func:`actuation_features`). The UKF
over :class:`CalibratedModel` (:class:`CalibratedEstimator`, the shape UKF of
:mod:`.ukf` with this model) estimates the residual ``delta = beta -
prior(q_a)`` from the tip pose: a first-order autoregressive process
``delta_{k+1} = a delta_k + w``, ``w ~ N(0, Q)``, with ``Q = (1 - a^2) C`` so
that a direction the tip pose does not observe stays at the calibration's
spread ``C`` of the residual instead of drifting (a random walk would let it
grow without bound). Twelve parameters and a six-number measurement: the
prior's covariance is what makes the richer model observable.

``model.toml`` fields (``format = "tdcr-shape-model"``, ``version = 1``)::

    model = "cubic-bending"            the shape model (.cubic_model)
    parameters = [...]                  PARAMETER_NAMES, the order of every 12-vector
    [prior]
    kind = "ridge-polynomial"
    degree = 3                          monomials of the features up to this degree
    ridge = 0.01                        ridge weight on the standardised features
    feature_mean, feature_scale = [...] standardisation of the P monomials
    intercept = [12 numbers]            rad
    coefficients = [[12 numbers] x P]   rad per standardised monomial
    [ukf]
    decay = a                           per-step autoregression coefficient of the residual
    P0 = [[12 x 12]]                    residual covariance C, rad^2 (the start and the stationary spread)
    Q = [[12 x 12]]                     (1 - a^2) C, rad^2 per step
    R = [6 numbers]                     tip position mm^2 x 3, tip direction x 3 (diagonal)
    gain_P0, gain_Q                     variance of the robot's persistent states (bending gains,
                                        profile, twists: CalibratedModel) at the start and of
                                        their random walk per step (one calibration cannot measure
                                        them: stated defaults 0.15^2, 0.002^2)
    [calibration]                       what it was fitted on and how well (informative)
    log, robot, rows, late_tip_pose_rows, marker_arc_lengths_mm, runs, marker_fit_rmse_mm,
    prior_cv_rmse_mm, cv_degree, cv_ridge, cv_rmse_mm

The process step is one row of the calibration log: a model calibrated at
the control rate (25 Hz) is meant for that rate.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError
from ..io.toml import FileTable, check_header, load_toml, take_table, toml_value
from .cubic_model import N_PARAMETERS, PARAMETER_NAMES, frames_of_configuration
from .ukf import ShapeEstimator

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["FORMAT", "ShapeModel", "CalibratedModel", "CalibratedEstimator", "actuation_features",
           "polynomial_features", "load_shape_model", "make_estimator", "PAPER_MODEL", "ROBOT_STATES"]

FORMAT = "tdcr-shape-model"
VERSION = 1
#: ``--shape-model paper``: the paper's UKF (:class:`~tdcr_planner.estimation.ukf.ShapeEstimator`).
PAPER_MODEL = "paper"
#: The persistent states of :class:`CalibratedModel` after the residual, in state order.
ROBOT_STATES = ("gain1", "gain2", "profile1", "twist1", "twist2")


def actuation_features(robot: Robot, q_a: ArrayLike) -> np.ndarray:
    """The regression's variables of the encoders (..., 5) -> (..., 6).

    ``(theta1, theta2, theta1 cos d, theta1 sin d, theta2 cos d, theta2 sin d)``
    with ``d = phi2 - phi1``: the bending angles and each segment's bending in
    the other's plane frame, where the parameters live. They are invariant to
    a rotation of the whole robot about its axis (no gravity term: a plant
    with gravity leaves that to the UKF) and vanish on the straight robot,
    where the plane frames are arbitrary.
    """
    return configuration_features(robot.to_configuration(np.asarray(q_a, dtype=float)))


def configuration_features(c: np.ndarray) -> np.ndarray:
    """:func:`actuation_features` from the encoders' constant-curvature configuration (..., 5)."""
    th1, th2, d = c[..., 0], c[..., 2], c[..., 3] - c[..., 1]
    cd, sd = np.cos(d), np.sin(d)
    return np.stack([th1, th2, th1 * cd, th1 * sd, th2 * cd, th2 * sd], axis=-1)


@lru_cache(maxsize=8)
def _monomials(n_vars: int, degree: int) -> np.ndarray:
    """Index rows (P, degree) of the monomials of degree 1..degree; index n_vars stands for a factor 1."""
    rows = [c + (n_vars,) * (degree - d) for d in range(1, degree + 1)
            for c in itertools.combinations_with_replacement(range(n_vars), d)]
    return np.array(rows, dtype=int)


def polynomial_features(x: np.ndarray, degree: int) -> np.ndarray:
    """All monomials of the variables x (..., V) of degree 1..degree, (..., P) (no constant)."""
    ones = np.ones(x.shape[:-1] + (1,))
    return np.prod(np.concatenate([x, ones], axis=-1)[..., _monomials(x.shape[-1], degree)], axis=-1)


@dataclass(frozen=True)
class ShapeModel:
    """A calibrated shape prior and UKF noise (the content of ``model.toml``, module docstring).

    Arrays: ``feature_mean``, ``feature_scale`` (P,); ``intercept`` (12,);
    ``coefficients`` (P, 12); ``P0``, ``Q`` (12, 12); ``R`` (6,).
    """

    degree: int
    ridge: float
    feature_mean: np.ndarray
    feature_scale: np.ndarray
    intercept: np.ndarray
    coefficients: np.ndarray
    decay: float
    P0: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    gain_P0: float = 0.15**2
    gain_Q: float = 0.002**2
    calibration: dict[str, Any] = field(default_factory=dict)

    def prior(self, robot: Robot, q_a: ArrayLike) -> np.ndarray:
        """Prior shape parameters ``beta`` (..., 12) rad at encoders (..., 5) mm."""
        return self.prior_of_configuration(robot.to_configuration(np.asarray(q_a, dtype=float)))

    def prior_of_configuration(self, config: np.ndarray) -> np.ndarray:
        """:meth:`prior` from the encoders' constant-curvature configuration (..., 5)."""
        f = polynomial_features(configuration_features(config), self.degree)
        return self.intercept + ((f - self.feature_mean) / self.feature_scale) @ self.coefficients

    @property
    def calibration_runs(self) -> tuple[str, ...]:
        """Ids of the runs the model was calibrated on (the held-out evaluation refuses them)."""
        return tuple(str(r) for r in self.calibration.get("runs", []))

    def to_toml(self) -> str:
        """The ``model.toml`` text (floats written exactly, see :func:`toml_value`)."""
        def val(a: Any) -> str:
            return toml_value(np.asarray(a).tolist() if isinstance(a, np.ndarray) else a)

        lines = [f'format = "{FORMAT}"', f"version = {VERSION}", 'model = "cubic-bending"',
                 f"parameters = {val(list(PARAMETER_NAMES))}", "", "[prior]", 'kind = "ridge-polynomial"',
                 f"degree = {self.degree}", f"ridge = {val(float(self.ridge))}",
                 f"feature_mean = {val(self.feature_mean)}", f"feature_scale = {val(self.feature_scale)}",
                 f"intercept = {val(self.intercept)}", f"coefficients = {val(self.coefficients)}", "",
                 "[ukf]",
                 f"decay = {val(float(self.decay))}", f"P0 = {val(self.P0)}", f"Q = {val(self.Q)}",
                 f"R = {val(self.R)}", f"gain_P0 = {val(float(self.gain_P0))}",
                 f"gain_Q = {val(float(self.gain_Q))}", "", "[calibration]"]
        lines += [f"{k} = {val(v)}" for k, v in self.calibration.items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, path: str | Path) -> ShapeModel:
        """Read and check a ``model.toml``; ConfigError naming the file and the key."""
        where = str(path)
        data = load_toml(path)
        check_header(data, FORMAT, VERSION, where)
        if data.get("model") != "cubic-bending":
            raise ConfigError(f"{where}: model must be 'cubic-bending', got {data.get('model')!r}")
        parameters = data.get("parameters", [])
        if not isinstance(parameters, list) or parameters != list(PARAMETER_NAMES):
            raise ConfigError(f"{where}: parameters must be {list(PARAMETER_NAMES)}")
        prior, ukf = take_table(data, "prior", where), take_table(data, "ukf", where)
        degree = prior.get("degree")
        if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 4:
            raise ConfigError(f"{where} [prior]: degree must be an integer in 1..4, got {degree!r}")
        n_features = len(_monomials(6, degree))
        mean = _array(prior, "feature_mean", (n_features,), f"{where} [prior]")
        scale = _array(prior, "feature_scale", (n_features,), f"{where} [prior]")
        if np.any(scale <= 0):
            raise ConfigError(f"{where} [prior]: feature_scale must be > 0")
        P0 = _array(ukf, "P0", (N_PARAMETERS, N_PARAMETERS), f"{where} [ukf]")
        Q = _array(ukf, "Q", (N_PARAMETERS, N_PARAMETERS), f"{where} [ukf]")
        R = _array(ukf, "R", (6,), f"{where} [ukf]")
        decay = float(_array(ukf, "decay", (), f"{where} [ukf]"))
        if not 0.0 <= decay <= 1.0:
            raise ConfigError(f"{where} [ukf]: decay = {decay:g} is out of range (must be in [0, 1])")
        for name, M in (("P0", P0), ("Q", Q)):
            if not np.allclose(M, M.T) or np.any(np.linalg.eigvalsh(0.5 * (M + M.T)) <= 0):
                raise ConfigError(f"{where} [ukf]: {name} must be symmetric positive definite")
        gains = [float(_array(ukf, k, (), f"{where} [ukf]")) for k in ("gain_P0", "gain_Q")]
        if np.any(R <= 0) or min(gains) <= 0:
            raise ConfigError(f"{where} [ukf]: R, gain_P0 and gain_Q must be > 0")
        return cls(degree=degree, ridge=float(_array(prior, "ridge", (), f"{where} [prior]")),
                   feature_mean=mean, feature_scale=scale,
                   intercept=_array(prior, "intercept", (N_PARAMETERS,), f"{where} [prior]"),
                   coefficients=_array(prior, "coefficients", (n_features, N_PARAMETERS), f"{where} [prior]"),
                   decay=decay, P0=P0, Q=Q, R=R, gain_P0=gains[0], gain_Q=gains[1],
                   calibration=dict(take_table(data, "calibration", where, required=False)))


def _array(table: FileTable, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    if key not in table:
        raise ConfigError(f"{where}: missing key {key!r}")
    try:
        a = np.array(table[key], dtype=float)
    except (TypeError, ValueError):
        a = np.array(np.nan)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ConfigError(f"{where}: {key} must be finite numbers of shape {shape}, got shape {a.shape}")
    return a


def _state_maps() -> tuple[np.ndarray, np.ndarray]:
    """How :data:`ROBOT_STATES` act on ``beta`` (:class:`CalibratedModel`): ``G`` (5, 12), the columns
    each gain scales, and ``T_k`` (2, 5, 12), what each state adds per radian of ``theta_bar_k``."""
    r = len(ROBOT_STATES)
    gain, by_theta = np.zeros((r, N_PARAMETERS)), np.zeros((2, r, N_PARAMETERS))
    for k, first in enumerate((0, 6)):
        # In-plane bending (theta_bar + a1) t + a2 t^2 + a3 t^3, scaled by 1 + g (beta holds a1, the
        # part beyond theta_bar).
        gain[k, first:first + 3] = 1.0
        by_theta[k, k, first] = 1.0
    by_theta[0, 2, :2] = -1.0, 1.0  # profile1: a1, a2 of segment 1 by theta_bar_1 (t^2 - t)
    by_theta[0, 3, 4] = by_theta[1, 4, 10] = 1.0  # twist_k: b2 of segment k by theta_bar_k t^2
    return gain, by_theta


_GAIN, _BY_THETA = _state_maps()


class CalibratedModel:
    """The UKF's model of a calibrated robot (an :class:`~.shape_model.EstimatorModel`): the residual
    ``delta`` (12,) of the cubic-bending parameters from a calibrated prior, and five persistent
    states of the robot (:data:`ROBOT_STATES`).

    Parameters
    ----------
    robot : Robot
    shape_model : ShapeModel
        The calibration (``model.toml``): the prior and the noise.

    State ``x = (delta, h)`` (17,). ``delta`` is the autoregressive residual
    of the module docstring. ``h`` holds what one calibration cannot know:
    how this robot's body differs from the calibrated one's for as long as it
    lasts, which the autoregressive residual would pull back to the prior.
    Each is a random walk (``model.gain_P0`` at the start, ``model.gain_Q``
    per step) acting through the encoders' bending ``theta_bar_k`` (a gain
    also through the prior's in-plane bending), so that on a straight segment
    the profile and the twists change nothing:

    - ``gain1``, ``gain2``: segment k's in-plane bending (prior plus residual)
      scaled by ``1 + g_k`` (tendons that stretch more, a stiffer backbone);
    - ``profile1``: segment 1's in-plane bending plus ``p theta_bar_1 (t^2 - t)``,
      curvature moved between its base and its end at the same total bending
      (other friction along the tendons);
    - ``twist1``, ``twist2``: segment k's out-of-plane bending plus ``r_k
      theta_bar_k t^2``, a bending plane that turns along the segment (twist,
      other routing).

    Chosen on held-out draws of ``bench_shape.py``'s calibration and
    evaluation parameter sets (``docs/calibration.md``): these five beat the
    gains alone on both plants, and a profile state for segment 2 too, or
    turned planes (``r t``) instead of the twists, did worse. The shape
    parameters (:meth:`parameters`) are the full ``beta`` (12,).
    """

    dim_x = N_PARAMETERS + len(ROBOT_STATES)
    state_names: tuple[str, ...] = PARAMETER_NAMES
    # The robot's states are random walks of a small Q: a filter started afresh is far from the running
    # one's covariance for thousands of rows, so lanes would refilter most of a log at their seams and
    # estimate runs this filter serially.
    forgets_start = False

    def __init__(self, robot: Robot, shape_model: ShapeModel) -> None:
        self.robot, self.shape_model = robot, shape_model
        n, m = N_PARAMETERS, self.dim_x
        self.Q, self.P0 = np.zeros((m, m)), np.zeros((m, m))
        self.Q[:n, :n], self.P0[:n, :n] = shape_model.Q, shape_model.P0
        self.Q[n:, n:] = shape_model.gain_Q * np.eye(m - n)
        self.P0[n:, n:] = shape_model.gain_P0 * np.eye(m - n)
        self.x0, self.R = np.zeros(m), shape_model.R
        # The process's transition: the residual decays, the robot's states persist.
        self._F = np.append(np.full(n, shape_model.decay), np.ones(m - n))
        self._cached: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def transition(self, x: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x <- F x``, ``P <- F P F + Q`` with ``F = diag(a, ..., a, 1, ..., 1)``, for k lanes (k, 17)."""
        F = self._F
        return F * x, F[:, None] * P * F + Q

    def _at(self, encoders: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The configuration (5,) and the prior (12,) at encoders (5,); kept for the next call, as an
        update and the backbone after it ask for the same encoders."""
        key = np.asarray(encoders, dtype=float).tobytes()
        if self._cached is None or self._cached[0] != key:
            config = self.robot.to_configuration(np.asarray(encoders, dtype=float))
            self._cached = (key, config, self.shape_model.prior_of_configuration(config))
        return self._cached[1], self._cached[2]

    def _parameters(self, config: np.ndarray, prior: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``beta`` (k, 12) of states (k, 17) at a configuration (5,) and its prior (12,).

        ``(prior + delta) (1 + h G) + h (theta_bar_1 T_1 + theta_bar_2 T_2)`` for the robot's states
        ``h`` (k, 5) with the maps of :data:`_GAIN`, :data:`_BY_THETA`: two matrix products over
        all the sigma points instead of a column operation per state.
        """
        h = states[:, N_PARAMETERS:]
        by_theta = config[0] * _BY_THETA[0] + config[2] * _BY_THETA[1]
        return (prior + states[:, :N_PARAMETERS]) * (1.0 + h @ _GAIN) + h @ by_theta

    def _by_encoders(self, encoders: ArrayLike, states: np.ndarray,
                     at: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """``at(config, prior, states)`` for states (k, 17) at encoders (5,) or, row by row, (k, 5):
        once per distinct encoders (the sigma points of a lane share theirs)."""
        enc = np.asarray(encoders, dtype=float)
        if enc.ndim == 1:
            return at(*self._at(enc), states)
        distinct, which = np.unique(enc, axis=0, return_inverse=True)
        if len(distinct) == 1:
            return at(*self._at(distinct[0]), states)
        which = which.reshape(-1)
        parts = [at(*self._at(e), states[which == i]) for i, e in enumerate(distinct)]
        out = np.empty((len(states), *parts[0].shape[1:]))
        for i, part in enumerate(parts):
            out[which == i] = part
        return out

    def measure(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Tip position mm and unit direction (k, 6) of states (k, 17) at encoders (5,) or (k, 5)."""
        def at(config: np.ndarray, prior: np.ndarray, x: np.ndarray) -> np.ndarray:
            pts, R = frames_of_configuration(self.robot, config[None], self._parameters(config, prior, x),
                                             [self.robot.total_length])
            return np.concatenate([pts[:, 0], R[:, :, 2]], axis=1)

        return self._by_encoders(encoders, states, at)

    def parameters(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``beta`` (k, 12) of states (k, 17) at encoders (k, 5), row by row."""
        return self._by_encoders(encoders, states, self._parameters)

    def body_points(self, encoders: ArrayLike, states: np.ndarray, s: ArrayLike) -> np.ndarray:
        """Body points (k, m, 3) mm of states (k, 17) at arc lengths s (m,), at encoders (5,) or (k, 5)."""
        def at(config: np.ndarray, prior: np.ndarray, x: np.ndarray) -> np.ndarray:
            return frames_of_configuration(self.robot, config[None], self._parameters(config, prior, x), s)[0]

        return self._by_encoders(encoders, states, at)


class CalibratedEstimator(ShapeEstimator):
    """The shape UKF over a calibrated model: ``ShapeEstimator(robot, model=CalibratedModel(robot,
    model), **estimator)``, its filter and interface (:attr:`shape_parameters` is ``beta`` (12,)).

    ``estimator`` keywords (``alpha``, ``gate``, ``Q``, ...) go to :class:`ShapeEstimator`.
    """

    # A class, not a function returning a ShapeEstimator, so that isinstance and annotations that
    # name it keep working.
    def __init__(self, robot: Robot, model: ShapeModel, **estimator: Any) -> None:
        super().__init__(robot, model=CalibratedModel(robot, model), **estimator)


def load_shape_model(spec: str | Path | ShapeModel | None) -> ShapeModel | None:
    """The shape model ``--shape-model`` names: None for the paper's, else a calibrated one.

    Parameters
    ----------
    spec : str, path, ShapeModel or None
        ``"paper"`` or None (the paper's model), the path of a ``model.toml`` that
        ``tdcr-planner calibrate`` wrote (module docstring), or a model (returned as it is).

    Returns
    -------
    ShapeModel or None
        None stands for the paper's model (:class:`~tdcr_planner.estimation.ukf.ShapeEstimator`'s
        default); a model goes to :class:`CalibratedEstimator`.

    Raises
    ------
    ConfigError
        The file is missing, is not a ``tdcr-shape-model`` or holds a bad field (named).

    Examples
    --------
    >>> import tdcr_planner as tp
    >>> tp.load_shape_model("paper") is None   # the paper's model: nothing to read
    True

    A calibrated model needs a calibration run recorded with markers first (the gallery's
    shape-estimation example records one), so these lines are not run here:

    >>> model = tp.load_shape_model("model.toml")                    # doctest: +SKIP
    >>> estimator = tp.CalibratedEstimator(tp.load_robot(), model)   # doctest: +SKIP
    """
    if spec is None or isinstance(spec, ShapeModel):
        return spec
    if str(spec) == PAPER_MODEL:
        return None
    return ShapeModel.from_toml(spec)


def make_estimator(robot: Robot, shape_model: str | Path | ShapeModel | None = None,
                   **estimator: Any) -> ShapeEstimator:
    """The shape UKF for ``--shape-model``: the paper's (default) or a calibrated one."""
    model = load_shape_model(shape_model)
    if model is None:
        return ShapeEstimator(robot, **estimator)
    return CalibratedEstimator(robot, model, **estimator)
