"""The shape estimator's models: what the UKF needs from one, and the paper's (eq. 24-29).

:class:`EstimatorModel` is the protocol :class:`~tdcr_planner.estimation.ukf.ShapeEstimator`
takes its model by (filterpy's UKF takes ``fx`` and ``hx``; ours takes one object that holds
them with the state they act on, its noise and the body a state stands for).
:class:`VariableCurvatureModel` is the paper's, the filter's default; the calibrated model is
:class:`~tdcr_planner.estimation.calibrated_model.CalibratedModel`.

The paper's variable-curvature backbone (``docs/method.md`` section 5): segment
k bends with a linearly varying curvature and a linearly drifting azimuth
around the constant-curvature values ``(theta_bar_k, phi_bar_k)`` that the
encoders give::

    theta_k(t) = theta_bar_k t + eta_k t**2 / 2        (eq. 24)
    phi_k(t)   = phi_bar_k - sigma_k t                  (eq. 25)
    p_k(t)     = L_k * integral_0^t [sin th cos ph, sin th sin ph, cos th] dt'   (eq. 26)

with ``t = s / L_k`` the *normalised* arc length of the segment. The paper
does not state the units of ``eta`` and ``sigma``; with ``s`` in mm its
``Q_UKF = 1e-3 I`` would be a random walk of tens of radians per step, so the
project reads ``s`` as normalised: ``eta_k`` and ``sigma_k`` are in rad (the
change of the segment's end bending angle is ``eta_k / 2``, of its end azimuth
``-sigma_k``). The segment's end frame is ``Rot_z(phi) Rot_y(theta) Rot_z(-phi)``
at the end values (eq. 27), so the z axis is the backbone tangent and the
chain is the constant-curvature one of :mod:`tdcr_planner.model.kinematics` exactly
when ``psi = 0``.

Integration: eq. 26 is evaluated at each requested arc length with
``GAUSS_NODES``-point Gauss-Legendre quadrature on ``[0, t]``. The integrand
is analytic with angles below a few radians, so the quadrature error is below
1e-9 mm for the project's robots (tested against a 20 000-interval Simpson
reference), far inside the 0.01 mm required.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..model import kinematics as kin

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["EstimatorModel", "VariableCurvatureModel", "PAPER_Q", "PAPER_R", "GAUSS_NODES", "shape_points",
           "shape_tip_pose", "shape_frames"]

#: The paper's process and measurement noise covariances (``docs/method.md``, section 5).
PAPER_Q = 1e-3 * np.eye(4)
PAPER_R = 1e-3 * np.diag([27.0, 27.0, 27.0, 0.025, 0.025, 0.025])

GAUSS_NODES = 10
_X, _W = np.polynomial.legendre.leggauss(GAUSS_NODES)
_X01 = 0.5 * (_X + 1.0)  # nodes on [0, 1]
_W01 = 0.5 * _W


def _segments(theta_bar: np.ndarray, phi_bar: np.ndarray, eta: np.ndarray, sigma: np.ndarray, t: np.ndarray,
              length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both segments at once.

    theta_bar, phi_bar : (2, 1) or (2, n); eta, sigma : (2, n); length : (2,); t : (2, m)
    normalised arc lengths. Returns local positions (2, n, m, 3) and end rotations (2, n, 3, 3).
    """
    tau = (t[..., None] * _X01)[:, None]  # (2, 1, m, G) quadrature nodes on [0, t]
    th = tau * (theta_bar[..., None, None] + 0.5 * eta[..., None, None] * tau)
    ph = phi_bar[..., None, None] - sigma[..., None, None] * tau
    sin_th = np.sin(th)
    weights = (length[:, None] * t)[..., None] * _W01  # (2, m, G): dt' = t dx, times L_k
    # one weighted sum per component: cheaper than stacking the tangents first (this is the
    # estimator's inner loop)
    pos = np.stack([np.einsum("knmg,kmg->knm", f, weights)
                    for f in (sin_th * np.cos(ph), sin_th * np.sin(ph), np.cos(th))], axis=-1)
    # End frame Rot_z(phi) Rot_y(theta) Rot_z(-phi) at the end values (the foundation's arc rotation).
    return pos, kin.bending_rotation(theta_bar + 0.5 * eta, phi_bar - sigma)


def shape_frames(robot: Robot, q_a: ArrayLike, psi: ArrayLike, s: ArrayLike
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Body points at arc lengths s and the tip frame of the variable-curvature model.

    Parameters
    ----------
    robot : Robot
    q_a : array_like, shape (5,) or (n, 5)
        Encoder actuation ``(q11, q12, q21, q22, z_T)``, mm (decoupled convention): one for
        every psi, or row k for psi row k.
    psi : array_like, shape (4,) or (n, 4)
        ``(eta1, sigma1, eta2, sigma2)``, rad.
    s : array_like, shape (m,)
        Arc lengths from the start of segment 1, mm (clipped to the body).

    Returns
    -------
    points : ndarray, shape (m, 3) or (n, m, 3)
        Base frame, mm.
    R_tip : ndarray, shape (3, 3) or (n, 3, 3)
        Tip frame orientation ``R1 R2``.
    """
    psi = np.asarray(psi, dtype=float)
    if psi.shape[-1:] != (4,) or psi.ndim > 2:
        raise InputError(f"psi must have shape (4,) or (n, 4), got {psi.shape}")
    q_a = np.asarray(q_a, dtype=float)
    if q_a.shape != (5,) and not (q_a.ndim == 2 and psi.ndim == 2 and q_a.shape == (len(psi), 5)):
        raise InputError(f"q_a must have shape (5,) or, for psi (n, 4), (n, 5), got {q_a.shape}")
    single = psi.ndim == 1
    psi = np.atleast_2d(psi)
    th1, ph1, th2, ph2, z = np.atleast_2d(robot.to_configuration(q_a)).T  # each (1,) or (n,)
    g = robot.geometry
    s1, sl, s2, st = kin.split_arc_lengths(g, np.atleast_1d(np.asarray(s, dtype=float)))
    lengths = np.array([g.L1, g.L2])
    p, R = _segments(np.stack([th1, th2]), np.stack([ph1, ph2]), psi[:, 0::2].T, psi[:, 1::2].T,
                     np.stack([s1, s2]) / lengths[:, None], lengths)
    p1, p2, R1, R2 = p[0], p[1], R[0], R[1]
    # Points before the end of segment 1 have s2 = st = sl = 0: the R1 term is then 0,
    # so one chained formula serves the whole body (as in kinematics.body_points).
    inner = p2 + R2[:, None, :, 2] * st[:, None]
    inner[..., 2] += sl
    pts = p1 + np.einsum("nij,nmj->nmi", R1, inner)
    pts[..., 2] += (g.L0 + z)[:, None]
    R_tip = R1 @ R2
    if single:
        return pts[0], R_tip[0]
    return pts, R_tip


def shape_points(robot: Robot, q_a: ArrayLike, psi: ArrayLike, s: ArrayLike) -> np.ndarray:
    """Variable-curvature body points (eq. 24-29); see :func:`shape_frames` for shapes."""
    return shape_frames(robot, q_a, psi, s)[0]


def shape_tip_pose(robot: Robot, q_a: ArrayLike, psi: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Tip position (mm) and unit tip direction, each (3,) or (n, 3) for psi (4,) or (n, 4)."""
    pts, R = shape_frames(robot, q_a, psi, [robot.total_length])
    return pts[..., 0, :], R[..., :, 2]


@runtime_checkable
class EstimatorModel(Protocol):
    """What :class:`~tdcr_planner.estimation.ukf.ShapeEstimator` needs from a shape model.

    The state ``x`` (n,) is the model's; the measurement is the tip pose
    ``z = (position mm, unit direction)`` (6,). The functions take a stack of
    k states at once (the sigma points of every lane in one call: the filter's
    inner loop), at one set of encoders (5,) for all or, row by row, (k, 5)
    (decoupled actuation, mm). A model is built for one robot, the filter's.

    Attributes
    ----------
    dim_x : int
        n, the size of the state.
    state_names : tuple of str
        Names of the shape parameters :meth:`parameters` gives (``estimate``'s columns).
    forgets_start : bool
        Whether a filter started afresh reaches the running filter's state within a short
        burn-in, so that ``estimate`` may filter stretches of a log side by side
        (:mod:`~tdcr_planner.estimation.offline`); False: it filters the log serially.
    x0 : ndarray, shape (n,)
        Initial state.
    P0, Q : ndarray, shape (n, n) or (n,) diagonal
        Initial covariance and process noise per step.
    R : ndarray, shape (6, 6) or (6,) diagonal
        Measurement noise, mm^2 and unit-vector^2.

    ``x0``, ``P0``, ``Q`` and ``R`` are the filter's defaults: its own arguments replace them.

    Two members are optional (the filter does without): ``plausible(states (k, n)) -> (k,)
    bool``, whether a state is a robot's shape (the filter restarts from an implausible one
    when that explains the measurement as well), and ``carry(before (k, 5), after (k, 5),
    states (k, n), P (k, n, n)) -> (states, P)``, the state re-expressed at new encoders where
    its meaning jumps with them; :class:`VariableCurvatureModel` has both.
    """

    dim_x: int
    state_names: tuple[str, ...]
    forgets_start: bool
    x0: np.ndarray
    P0: np.ndarray
    Q: np.ndarray
    R: np.ndarray

    def transition(self, x: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The prediction of k states: mean x (k, n), covariance P (k, n, n) and the process
        noise Q (n, n) -> predicted x (k, n) and P (k, n, n).

        For a linear process ``x <- F x + w`` that is ``F x`` and ``F P F^T + Q``, exactly what
        the unscented transform returns, without its sigma points."""

    def measure(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The measurement model h: tip position mm and unit direction (k, 6) of states (k, n)."""

    def body_points(self, encoders: ArrayLike, states: np.ndarray, s: ArrayLike) -> np.ndarray:
        """Body points (k, m, 3) mm of states (k, n) at arc lengths s (m,) mm from the start of
        segment 1."""

    def parameters(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The shape parameters (k, len(state_names)) of states (k, n) at encoders (k, 5)."""


class VariableCurvatureModel:
    """The paper's model for the UKF: state ``psi = (eta1, sigma1, eta2, sigma2)`` rad (module
    docstring), a random walk ``psi_{k+1} = psi_k + w``, ``w ~ N(0, Q)``, measured through
    :func:`shape_tip_pose`. An :class:`EstimatorModel`.

    Defaults: ``x0 = 0`` (constant curvature), ``P0 = 0.1 I`` (about 0.3 rad of uncertainty),
    the paper's :data:`PAPER_Q` and :data:`PAPER_R`.
    """

    dim_x = 4
    state_names: tuple[str, ...] = ("eta1", "sigma1", "eta2", "sigma2")
    # A random walk observed at every row: the start is forgotten within the burn-in, which
    # estimation.offline checks seam by seam.
    forgets_start = True

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.x0 = np.zeros(4)
        self.P0 = 0.1 * np.eye(4)
        self.Q, self.R = PAPER_Q, PAPER_R

    def transition(self, x: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The random walk of k states: x unchanged, ``P + Q``."""
        return x, P + Q

    def measure(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Tip position and direction (k, 6) of states (k, 4) (see :class:`EstimatorModel`)."""
        pos, direction = shape_tip_pose(self.robot, encoders, states)
        return np.concatenate([pos, direction], axis=1)

    def body_points(self, encoders: ArrayLike, states: np.ndarray, s: ArrayLike) -> np.ndarray:
        """Body points (k, m, 3) mm of states (k, 4) at arc lengths s (m,) (:func:`shape_points`)."""
        return shape_points(self.robot, encoders, states, s)

    def parameters(self, encoders: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The shape parameters (k, 4): psi itself."""
        return np.array(states[:, :len(self.state_names)], dtype=float)

    def carry(self, before: np.ndarray, after: np.ndarray, states: np.ndarray,
              P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (k, 4) and covariances (k, 4, 4) at encoders ``before`` (k, 5), expressed at
        encoders ``after`` (k, 5).

        ``eta_k`` bends in the segment's nominal plane, whose azimuth ``phi_bar_k`` (from the
        encoders, ``theta_bar_k >= 0``) turns by pi where the segment passes through straight:
        ``(theta, phi, eta, sigma)`` and ``(-theta, phi + pi, -eta, sigma)`` are one shape. So
        where the azimuth turns by more than a quarter turn between two updates, ``eta_k``
        changes sign (and its covariances with it): the estimated deviation stays on the side
        of the body it was on, instead of jumping to the other.
        """
        turn = kin.wrap_angles(self.robot.to_configuration(after)[:, 1:4:2]
                               - self.robot.to_configuration(before)[:, 1:4:2])
        flip = np.abs(turn) > 0.5 * np.pi  # (k, 2)
        if not flip.any():
            return states, P
        sign = np.ones(np.shape(states))
        sign[:, 0::2] = np.where(flip, -1.0, 1.0)
        return states * sign, P * sign[:, :, None] * sign[:, None, :]

    def plausible(self, states: np.ndarray) -> np.ndarray:
        """Whether each of states (k, 4) is a tendon robot's shape (k,) bool: no segment's azimuth
        drifts by more than a quarter turn along it (``|sigma_k| <= pi / 2``)."""
        return np.all(np.abs(np.asarray(states, dtype=float)[:, 1::2]) <= 0.5 * np.pi, axis=1)
