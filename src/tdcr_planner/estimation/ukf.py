"""Unscented Kalman filter over a shape model's state (paper section 4, eq. 29-31).

The filter takes its model (:class:`~tdcr_planner.estimation.shape_model.EstimatorModel`):
the state, its process and measurement models, the body it stands for. The
default is the paper's (:class:`~tdcr_planner.estimation.shape_model.VariableCurvatureModel`):
state ``psi = (eta1, sigma1, eta2, sigma2)`` rad, random-walk prediction,
measurement ``z = (tip position mm, unit tip direction)`` in R^6 through the
variable-curvature model at the current encoders. Sigma points and weights are
Van der Merwe's scaled set, and with the paper's model the filter equals filterpy's
``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints`` (the tests check
equality to 1e-9): the update follows it operation for operation, but the
2 n + 1 sigma points go through the measurement model in one vectorised call;
the prediction is the model's closed form (the paper's ``P + Q``, x unchanged),
which is what the unscented transform through a linear process returns, to
round-off, without its Cholesky factorisation.

Lanes: the update is written over a stack of k independent filters
(:class:`LaneState`, :meth:`ShapeEstimator.step_lanes`), so that many
stretches of a long log can be filtered side by side at the cost of one
(:mod:`tdcr_planner.estimation.offline`); the single filter is the stack of one.

Outlier gate: a measurement whose innovation ``y`` has a squared Mahalanobis
distance ``y^T (S + M)^-1 y`` above the chi-square quantile of 6 degrees of
freedom at probability ``gate`` is not used (``last_update_status =
"outlier-gated"``; the state stays at the prior). ``M`` (``gate_margin``,
default ``diag(2 mm^2 x 3, 2e-4 x 3)``) stands for what ``S`` leaves out: the
estimator's model is not the robot's, and the paper's ``R`` (0.16 mm) is
below a tracker's real noise, so without it ordinary innovations of a moving
robot (up to about 3 mm) would be rejected. The default gate (probability
1 - 1e-6, threshold 38.3) rejects a 20 mm jump, not a 5 mm one; over 3 x 43
table-4 configurations (7743 updates) it rejected no clean measurement. So
that a persistent change (say a robot moved by hand) cannot lock the filter
out, the measurement is accepted anyway after ``max_gated`` consecutive
rejections.

Restart: the state is a random walk, and where the measurements say little about
part of it (the azimuth drift ``sigma_k`` of a nearly straight segment) it can
wander into a far branch that fits for a while (``sigma_k`` near pi: the segment's
bending plane turning half a turn along it) and then holds the filter in a local
minimum whose innovations keep growing, a fault for the consistency check although
the robot and its sensors are honest. A model may say which states are
``plausible`` (the paper's: ``|sigma_k| <= pi / 2``); a filter whose prior is not
re-initialises (``x0``, ``P0``) and updates from there when that estimate is
plausible and explains the measurement at least as well (``restart``). A
plausible state never restarts, so a biased sensor is not explained away by it.

Carry: a model may express its state relative to the encoders' nominal shape in a
way that jumps where the encoders cross a singularity (the paper's ``eta_k`` bends in
the nominal plane, whose azimuth turns by pi where a segment passes through straight);
its optional ``carry(before, after, x, P)`` re-expresses the state at the new
encoders, before each update (online and in lanes).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from ..errors import InputError

# PAPER_Q, PAPER_R: the paper model's noise, importable from here as before the model had its own
from .shape_model import PAPER_Q, PAPER_R, EstimatorModel, VariableCurvatureModel

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["ShapeEstimator", "LaneState", "STATUSES", "PAPER_Q", "PAPER_R", "merwe_weights",
           "tip_measurement", "tip_measurements", "DIRECTION_TOLERANCE"]

#: A measured tip direction may have length 1 +- this (rounded logs, single-precision trackers);
#: it is then normalised. Farther from unit length it is not a direction: no measurement.
DIRECTION_TOLERANCE = 0.05


def tip_measurement(position: ArrayLike, direction: ArrayLike,
                    tolerance: float = DIRECTION_TOLERANCE) -> tuple[np.ndarray | None, str]:
    """The UKF measurement z (6,) of a measured tip pose, or None and why it cannot be one.

    ``position`` (3,) mm and ``direction`` (3,) must be finite; the direction's
    length must be within ``tolerance`` of 1 and is normalised. A direction far
    from unit length (zero, or scaled) would otherwise be fitted as it is: the
    gate rejects it, but only ``max_gated`` times in a row, and then the filter
    takes it and bends the estimate to match.

    >>> z, why = tip_measurement([0, 0, 300], [0, 0, 1.01]); float(z[-1]), why
    (1.0, '')
    >>> tip_measurement([0, 0, 300], [0, 0, 2])
    (None, 'tip direction has length 2, not 1')
    """
    pos = np.asarray(position, dtype=float).reshape(-1)
    d = np.asarray(direction, dtype=float).reshape(-1)
    if pos.size != 3 or d.size != 3 or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(d))):
        return None, "tip pose must be 6 finite numbers"
    z, why = tip_measurements(pos[None], d[None], tolerance)
    return (None, why[0]) if why[0] else (z[0], "")


def tip_measurements(positions: np.ndarray, directions: np.ndarray,
                     tolerance: float = DIRECTION_TOLERANCE) -> tuple[np.ndarray, list[str]]:
    """:func:`tip_measurement` of n finite tip poses at once.

    ``positions``, ``directions`` (n, 3). Returns z (n, 6), a NaN row where
    the direction cannot be one, and per row why not (``""`` where it can).
    """
    norm = np.linalg.norm(directions, axis=1)
    bad = ~(np.abs(norm - 1.0) <= tolerance)
    z = np.concatenate([positions, directions / np.where(bad, 1.0, norm)[:, None]], axis=1)
    z[bad] = np.nan
    why = [""] * len(z)
    for i in np.flatnonzero(bad):
        why[i] = f"tip direction has length {norm[i]:.3g}, not 1"
    return z, why


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Van der Merwe's scaled sigma-point weights.

    Returns
    -------
    lam : float
        ``alpha^2 (n + kappa) - n``.
    Wm, Wc : ndarray, shape (2 n + 1,)
        Mean and covariance weights.
    """
    lam = alpha**2 * (n + kappa) - n
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - alpha**2 + beta)
    return lam, Wm, Wc


#: ``last_update_status`` by the status codes of :meth:`ShapeEstimator.step_lanes`.
STATUSES = ("ok", "missing", "outlier-gated", "accepted-after-gating")
_OK, _MISSING, _GATED, _ACCEPTED = range(4)


@dataclass(frozen=True)
class LaneState:
    """The state of k independent filters ("lanes") of one :class:`ShapeEstimator`.

    ``x`` (k, n) and ``P`` (k, n, n) estimate and covariance; ``gated`` (k,)
    consecutive outlier-gated measurements (the gate's memory); ``encoders`` (k, 5) those of
    each lane's last step, mm (None or a NaN row: not known, the next step carries nothing
    over; see the model's optional ``carry``).
    """

    x: np.ndarray
    P: np.ndarray
    gated: np.ndarray
    encoders: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.x)

    def lane(self, k: int) -> LaneState:
        """Lane k alone (a state of one lane)."""
        return LaneState(self.x[k:k + 1], self.P[k:k + 1], self.gated[k:k + 1],
                         None if self.encoders is None else self.encoders[k:k + 1])


class _Correction(NamedTuple):
    """The measurement update of k lanes (see :meth:`ShapeEstimator._correct`)."""

    x: np.ndarray
    P: np.ndarray
    gated: np.ndarray
    status: np.ndarray
    y: np.ndarray
    S: np.ndarray
    K: np.ndarray
    d2: np.ndarray
    restarted: np.ndarray


def _matrix(value: ArrayLike, n: int, name: str) -> np.ndarray:
    M = np.array(value, dtype=float)
    if M.ndim == 1 and M.shape == (n,):
        M = np.diag(M)
    if M.shape != (n, n) or not np.all(np.isfinite(M)):
        raise InputError(f"{name} must be a finite ({n}, {n}) matrix or ({n},) diagonal, got shape {M.shape}")
    if not np.allclose(M, M.T) or np.any(np.linalg.eigvalsh(0.5 * (M + M.T)) <= 0):
        raise InputError(f"{name} must be symmetric positive definite")
    return 0.5 * (M + M.T)


class ShapeEstimator:
    """UKF estimate of the robot's shape from tip pose and encoders, over the state of its model.

    Parameters
    ----------
    robot : Robot
    Q : array_like, shape (n, n) or (n,), optional
        Process noise covariance per step (default the model's; the paper's ``1e-3 I``).
    R : array_like, shape (6, 6) or (6,), optional
        Measurement noise covariance, mm^2 and unit-vector^2 (default the model's; the paper's
        ``1e-3 diag(27, 27, 27, 0.025, 0.025, 0.025)``).
    alpha, beta, kappa : float
        Sigma-point spread and prior parameters (paper: 0.01, 2; kappa 0).
    x0 : array_like, shape (n,), optional
        Initial state (default the model's; the paper's 0, constant curvature).
    P0 : array_like, shape (n, n) or (n,), optional
        Initial covariance (default the model's; the paper's ``0.1 I``).
    gate : float or None
        Chi-square probability of the outlier gate (None: no gating).
    gate_margin : array_like, shape (6, 6) or (6,), optional
        Covariance added to S for the gate only (see the module docstring).
    max_gated : int
        Consecutive gated measurements after which the next one is accepted.
    model : EstimatorModel, optional
        The shape model of ``robot`` (default the paper's,
        :class:`~tdcr_planner.estimation.shape_model.VariableCurvatureModel`); TypeError
        naming what it lacks when it is not an ``EstimatorModel``.
    restart : float or None
        A prior the model finds implausible (its optional ``plausible(states) -> bool``)
        re-initialises when the restarted estimate misses the measurement by at most this
        ratio (0..1] of the running one's squared distance (None: never; see the module
        docstring).

    Attributes
    ----------
    model : EstimatorModel
    dim_x, state_names, forgets_start
        The model's (:class:`~tdcr_planner.estimation.shape_model.EstimatorModel`).
    x, P : ndarray, shapes (n,), (n, n)
        Current estimate and covariance.
    x_prior, P_prior, x_post, P_post : ndarray
        After the last :meth:`predict` and :meth:`update`.
    y, S, K : ndarray or None
        Innovation, its covariance and the gain of the last update with a measurement.
    mahalanobis : float or None
        ``sqrt(y^T (S + M)^-1 y)`` of the last measurement (the gated distance).
    last_update_status : str
        ``"ok"``, ``"missing"``, ``"outlier-gated"`` or ``"accepted-after-gating"``.
    restarts : int
        Restarts so far.
    """

    dim_z = 6

    def __init__(self, robot: Robot, Q: ArrayLike | None = None, R: ArrayLike | None = None,
                 alpha: float = 0.01, beta: float = 2.0, kappa: float = 0.0, x0: ArrayLike | None = None,
                 P0: ArrayLike | None = None, gate: float | None = 1 - 1e-6,
                 gate_margin: ArrayLike | None = None, max_gated: int = 5, *,
                 model: EstimatorModel | None = None, restart: float | None = 1.0) -> None:
        self.robot = robot
        self.model: EstimatorModel = VariableCurvatureModel(robot) if model is None else _checked(model)
        self.dim_x, self.state_names = int(self.model.dim_x), tuple(self.model.state_names)
        self.forgets_start = bool(self.model.forgets_start)
        n = self.dim_x
        self.Q = _matrix(self.model.Q if Q is None else Q, n, "Q")
        self.R = _matrix(self.model.R if R is None else R, 6, "R")
        if not alpha > 0:
            raise InputError(f"alpha must be > 0, got {alpha!r}")
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self._lam, self.Wm, self.Wc = merwe_weights(n, self.alpha, self.beta, self.kappa)
        if self._lam + n <= 0:
            raise InputError(f"alpha^2 (n + kappa) must be > 0, got alpha={alpha}, kappa={kappa}")
        x = np.array(self.model.x0 if x0 is None else x0, dtype=float)
        if x.size != n:
            raise InputError(f"x0 must have the model's dim_x = {n} numbers, got shape {x.shape}")
        self.x = x.reshape(n)
        self.P = _matrix(self.model.P0 if P0 is None else P0, n, "P0")
        self._start = (self.x.copy(), self.P.copy())  # what a restart re-initialises to
        if gate is not None and not 0.0 < gate < 1.0:
            raise InputError(f"gate must be a probability in (0, 1) or None, got {gate!r}")
        self.gate = gate
        self.gate_threshold = None if gate is None else float(chi2.ppf(gate, self.dim_z))
        self.gate_margin = _matrix(np.array([2.0, 2.0, 2.0, 2e-4, 2e-4, 2e-4])
                                   if gate_margin is None else gate_margin, 6, "gate_margin")
        self.max_gated = int(max_gated)
        if restart is not None and not 0.0 < restart <= 1.0:
            raise InputError(f"restart must be a ratio in (0, 1] or None, got {restart!r}")
        self.restart = restart
        self.restarts = 0
        self._gated_in_row = 0
        self.encoders = np.array([0.0, 0.0, 0.0, 0.0, robot.z_min])
        self._have_encoders = False  # the encoders above are a placeholder: nothing to carry from
        self._carry = getattr(self.model, "carry", None)
        self._plausible = getattr(self.model, "plausible", None)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.sigmas_f = self.sigma_points(self.x, self.P)
        self.y: np.ndarray | None = None
        self.S: np.ndarray | None = None
        self.K: np.ndarray | None = None
        self.mahalanobis: float | None = None
        self.last_update_status = "none"

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Scaled sigma points (2 n + 1, n): x, then x plus and minus the rows of chol((lam + n) P)."""
        return self._sigma_stack(x[None], P[None])[0]

    def _sigma_stack(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """:meth:`sigma_points` of k lanes: x (k, n), P (k, n, n) -> (k, 2 n + 1, n)."""
        U = np.swapaxes(np.linalg.cholesky((self._lam + self.dim_x) * P), 1, 2)  # upper factor, as scipy's
        return np.concatenate([x[:, None], x[:, None] + U, x[:, None] - U], axis=1)

    def _transform(self, sigmas: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unscented transform of k lanes: sigmas (k, 2 n + 1, d) -> mean (k, d), covariance (k, d, d)."""
        mean = self.Wm @ sigmas
        d = sigmas - mean[:, None]
        return mean, np.swapaxes(d, 1, 2) @ (self.Wc[:, None] * d) + noise

    def predict(self) -> None:
        """The prediction of the model's ``transition`` (the paper's: the random walk
        ``psi_{k+1} = psi_k + w``, ``w ~ N(0, Q)``, which only adds ``Q``: see the module docstring).
        """
        x, P = self.model.transition(self.x[None], self.P[None], self.Q)
        self.x, self.P = x[0], P[0]
        self.sigmas_f = self.sigma_points(self.x, self.P)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update(self, z: ArrayLike | None, encoders: ArrayLike) -> None:
        """Correct with a measured tip pose z (6,) at encoders (5,); None: no measurement.

        The encoders are kept for :meth:`backbone` in either case.
        """
        enc = np.array(encoders, dtype=float).reshape(5)
        if not np.all(np.isfinite(enc)):
            raise InputError(f"encoders must be 5 finite numbers, got {encoders!r}")
        if self._carry is not None and self._have_encoders:
            prior = self.x[None]
            x, P = self._carry(self.encoders[None], enc[None], prior, self.P[None])
            if x is not prior:
                self.x, self.P = x[0], P[0]
                self.sigmas_f = self.sigma_points(self.x, self.P)
        self.encoders, self._have_encoders = enc, True
        if z is None:
            self.x_post, self.P_post = self.x.copy(), self.P.copy()
            self.last_update_status = "missing"
            return
        z = np.array(z, dtype=float).reshape(6)
        if not np.all(np.isfinite(z)):
            raise InputError(f"measurement must be 6 finite numbers, got {z!r}")
        c = self._correct(self.x[None], self.P[None], self.sigmas_f[None], z[None], enc[None],
                          np.array([self._gated_in_row]))
        self.y, self.S = c.y[0], c.S[0]
        self.mahalanobis = float(np.sqrt(max(float(c.d2[0]), 0.0)))
        self._gated_in_row = int(c.gated[0])
        self.restarts += int(c.restarted[0])
        status = int(c.status[0])
        if status != _GATED:
            self.K = c.K[0]
        self.x, self.P = c.x[0], c.P[0]
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.last_update_status = STATUSES[status]

    def _correct(self, x: np.ndarray, P: np.ndarray, sigmas: np.ndarray, z: np.ndarray, encoders: np.ndarray,
                 gated: np.ndarray, restart: bool = True) -> _Correction:
        """Measurement update with the outlier gate and the restart test of k lanes that each have a
        measurement.

        x (k, n), P (k, n, n), sigmas (k, 2 n + 1, n) the prior's, z (k, 6), encoders
        (k, 5), gated (k,). A gated lane keeps its prior x and P. With ``restart`` (and
        :attr:`restart` set), lanes whose prior the model finds implausible may restart
        (:meth:`_restarted`).
        """
        k, m = sigmas.shape[:2]
        # One lane (the online filter) measures all its sigma points at one set of encoders: given once,
        # the model converts them to a configuration once, not once per sigma point.
        at = encoders[0] if k == 1 else np.repeat(encoders, m, axis=0)
        sigmas_h = self.model.measure(at, sigmas.reshape(k * m, -1)).reshape(k, m, -1)
        zp, S = self._transform(sigmas_h, self.R)
        SI = np.linalg.inv(S)
        Pxz = np.swapaxes(sigmas - x[:, None], 1, 2) @ (self.Wc[:, None] * (sigmas_h - zp[:, None]))
        y = z - zp
        d2 = np.einsum("ki,ki->k", y, np.linalg.solve(S + self.gate_margin, y[..., None])[..., 0])
        over = np.zeros(k, bool) if self.gate_threshold is None else d2 > self.gate_threshold
        gate = over & (gated < self.max_gated)
        # that a persistent change cannot lock the filter out: taken after max_gated rejections
        status = np.where(gate, _GATED, np.where(over, _ACCEPTED, _OK))
        K = Pxz @ SI
        x_new = x + (K @ y[..., None])[..., 0]
        P_new = P - K @ (S @ np.swapaxes(K, 1, 2))
        P_new = _keep_positive(0.5 * (P_new + np.swapaxes(P_new, 1, 2)))
        c = _Correction(np.where(gate[:, None], x, x_new), np.where(gate[:, None, None], P, P_new),
                        np.where(gate, gated + 1, 0), status, y, S, K, d2, np.zeros(k, bool))
        plausible = self._plausible
        if not (restart and self.restart is not None and plausible):
            return c
        return self._restarted(c, plausible, np.flatnonzero(~plausible(x)), z, encoders, gated)

    def _restarted(self, c: _Correction, plausible: Callable[[np.ndarray], np.ndarray], lanes: np.ndarray,
                   z: np.ndarray, encoders: np.ndarray, gated: np.ndarray) -> _Correction:
        """The correction ``c`` of k lanes, with those of ``lanes`` (j,) (whose prior is not
        ``plausible``, the model's test of states (j, n) -> (j,) bool) restarted where that explains
        their measurement as well.

        A restart re-initialises the lane (the filter's ``x0``, ``P0``) and updates it with its z
        (k, 6) at encoders (k, 5), gated (k,); it is taken when its estimate is plausible, not
        gated, and misses the measurement by at most :attr:`restart` times the running update's
        squared distance (over ``R`` plus the gate margin). The innovation, its covariance and its
        distance stay the running filter's: what the measurement said about the filter as it was.
        """
        if not len(lanes):
            return c
        j, n = len(lanes), self.dim_x
        x = np.repeat(self._start[0][None], j, axis=0)
        P = np.repeat(self._start[1][None], j, axis=0)
        r = self._correct(x, P, self._sigma_stack(x, P), z[lanes], encoders[lanes], gated[lanes], False)
        at = encoders[lanes[0]] if len(z) == 1 else np.repeat(encoders[lanes], 2, axis=0)
        h = self.model.measure(at, np.stack([c.x[lanes], r.x], axis=1).reshape(2 * j, n)).reshape(j, 2, -1)
        miss = z[lanes][:, None] - h
        RM = self.R + self.gate_margin
        d2 = np.einsum("jai,jai->ja", miss, np.linalg.solve(RM, miss[..., None])[..., 0])
        better = plausible(r.x) & (d2[:, 1] <= self.restart * d2[:, 0]) & (r.status != _GATED)
        if not better.any():
            return c
        take = lanes[better]
        fields = c._asdict()
        for name in ("x", "P", "gated", "status"):
            fields[name] = fields[name].copy()
            fields[name][take] = getattr(r, name)[better]
        fields["restarted"] = np.isin(np.arange(len(z)), take)
        return _Correction(**fields)

    def lanes(self, k: int) -> LaneState:
        """k lanes, each a copy of the current state."""
        return LaneState(np.repeat(self.x[None], k, axis=0), np.repeat(self.P[None], k, axis=0),
                         np.full(k, self._gated_in_row),
                         np.repeat(self.encoders[None], k, axis=0) if self._have_encoders else None)

    def step_lanes(self, state: LaneState, z: np.ndarray, encoders: np.ndarray,
                   active: np.ndarray) -> tuple[LaneState, np.ndarray]:
        """One :meth:`step` of each active lane; the others keep their state.

        ``z`` (k, 6), a NaN row for no measurement; ``encoders`` (k, 5), finite
        where active; ``active`` (k,) bool. Returns the new state and each
        lane's status code (index into :data:`STATUSES`; inactive lanes: missing).
        """
        x_pred, P_pred = self.model.transition(state.x, state.P, self.Q)
        # the encoders each lane last saw (NaN: none, nothing to carry over), then this step's
        last = np.full(encoders.shape, np.nan) if state.encoders is None else state.encoders
        seen = np.where(active[:, None], encoders, last)
        if self._carry is not None:  # as update does after predict
            x_pred, P_pred = self._carry(last, seen, x_pred, P_pred)
        P = np.where(active[:, None, None], P_pred, state.P)
        x, gated = np.where(active[:, None], x_pred, state.x), state.gated.copy()
        status = np.full(len(x), _MISSING)
        idx = np.flatnonzero(active & ~np.isnan(z[:, 0]))
        if len(idx):
            sigmas = self._sigma_stack(x[idx], P[idx])
            c = self._correct(x[idx], P[idx], sigmas, z[idx], encoders[idx], gated[idx])
            x[idx], P[idx], gated[idx], status[idx] = c.x, c.P, c.gated, c.status
        return LaneState(x, P, gated, seen), status

    def _keep_positive(self, P: np.ndarray) -> np.ndarray:
        """Guard against round-off making P (n, n) indefinite: lift the smallest eigenvalues to 1e-12."""
        return _keep_positive(P[None])[0]

    def step(self, z: ArrayLike | None, encoders: ArrayLike) -> np.ndarray:
        """One filter cycle, :meth:`predict` then :meth:`update`; returns the new state (n,)."""
        self.predict()
        self.update(z, encoders)
        return self.x.copy()

    @property
    def shape_parameters(self) -> np.ndarray:
        """The estimated shape parameters (:attr:`state_names`) at the latest encoders."""
        return self.model.parameters(self.encoders[None], self.x[None])[0]

    def states_at(self, states: ArrayLike, before: ArrayLike, after: ArrayLike) -> np.ndarray:
        """States (k, n) of the filter at encoders ``before`` (k, 5) mm, expressed at encoders
        ``after`` (k, 5) mm, as :meth:`update` carries its state to new encoders (the paper
        model's ``eta_k`` changes sign where segment k passes through straight); unchanged for a
        model that has no ``carry``. The body at encoders other than those of the last update
        (a late tip pose's: :meth:`update` took the encoders of its time) is that of these."""
        x = np.asarray(states, dtype=float)
        if self._carry is None:
            return x
        n = x.shape[-1]
        return self._carry(np.asarray(before, dtype=float), np.asarray(after, dtype=float), x,
                           np.zeros((len(x), n, n)))[0]

    def _at(self, encoders: ArrayLike | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The encoders (5,) (the latest when None), and the state (n,) and covariance (n, n)
        expressed at them (:meth:`states_at`; the filter itself is not changed)."""
        if encoders is None or not self._have_encoders:
            return self.encoders if encoders is None else np.asarray(encoders, dtype=float), self.x, self.P
        enc = np.asarray(encoders, dtype=float)
        if self._carry is None or np.array_equal(enc, self.encoders):
            return enc, self.x, self.P
        x, P = self._carry(self.encoders[None], enc[None], self.x[None], self.P[None])
        return enc, x[0], P[0]

    def backbone(self, s: ArrayLike, encoders: ArrayLike | None = None) -> np.ndarray:
        """Estimated body points (m, 3) mm at arc lengths s (m,), for the latest (or given) encoders."""
        enc, x, _ = self._at(encoders)
        return self.model.body_points(enc, x[None], s)[0]

    def body_sigma_points(self, s: ArrayLike, encoders: ArrayLike | None = None) -> np.ndarray:
        """The body (2 n + 1, m, 3) mm of each sigma point of the current estimate at arc lengths s
        (m,) mm, for the latest (or given) encoders; row 0 is :meth:`backbone` (the estimate itself).

        What :meth:`spread` turns any function of the body (a gap per obstacle) into a mean and a
        standard deviation of.
        """
        enc, x, P = self._at(encoders)
        return self.model.body_points(enc, self.sigma_points(x, P), s)

    def spread(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation (d,) of a function of the state from its values (2 n + 1, d)
        at :meth:`body_sigma_points`' sigma points.

        The mean is the value at the estimate (row 0), and the variance the unscented one about
        it, ``sum_{i >= 1} Wc_i (v_i - v_0)^2``: with the filter's small ``alpha`` that is the
        linearised ``J P J^T``, never negative. The about-the-mean form would weigh row 0 by
        ``Wc_0`` (about -1e4 at ``alpha = 0.01``), which turns the kink of a minimum over the
        body's points (the nearest point changing) into a variance of any sign.
        """
        v = np.asarray(values, dtype=float)
        d = v[1:] - v[:1]
        return v[0].copy(), np.sqrt(self.Wc[1:] @ (d * d))

    def tip_pose(self, encoders: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Estimated tip position (3,) and direction (3,) for the latest (or given) encoders."""
        enc, x, _ = self._at(encoders)
        z = self.model.measure(enc, x[None])[0]
        return z[:3], z[3:]


#: What a model must have to be an EstimatorModel: the protocol's attributes and methods.
_MODEL_MEMBERS = tuple(EstimatorModel.__annotations__) + tuple(
    name for name, member in vars(EstimatorModel).items() if callable(member) and not name.startswith("_"))


def _checked(model: EstimatorModel) -> EstimatorModel:
    """The model, if it has every member of an :class:`EstimatorModel` and a positive integer dim_x."""
    missing = [name for name in _MODEL_MEMBERS if not hasattr(model, name)]
    if missing:
        raise TypeError(f"model {type(model).__name__} is not an EstimatorModel: it lacks "
                        f"{', '.join(missing)} (an EstimatorModel has {', '.join(_MODEL_MEMBERS)})")
    dim = model.dim_x
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise InputError(f"model {type(model).__name__}: dim_x must be a positive integer, got {dim!r}")
    return model


def _keep_positive(P: np.ndarray) -> np.ndarray:
    """:meth:`ShapeEstimator._keep_positive` of a stack (k, n, n), lifting only the matrices that need it."""
    try:
        np.linalg.cholesky(P)
        return P
    except np.linalg.LinAlgError:
        P = P.copy()
        for i, Pi in enumerate(P):
            try:
                np.linalg.cholesky(Pi)
            except np.linalg.LinAlgError:
                vals, vecs = np.linalg.eigh(Pi)
                P[i] = (vecs * np.maximum(vals, 1e-12)) @ vecs.T
        return P
