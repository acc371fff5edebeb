"""Online configuration refiner: condensed MPC with an obstacle penalty, solved by SQP on OSQP.

Paper section 5 (``docs/method.md``, section 6). State x = (p_tip, p_mid) in R^6, input
u = actuation rate in R^5 (mm/s). Linearised, forward-Euler model (eq. 33-36)
around the measured actuation q_A(k):

    x(k+i+1) = x(k+i) + B u(k+i),   B = J_q T,   J_q = d(tip, mid)/d q_A   (analytic)

with x(k) the tip and mid of the *estimated* shape (by default its tracking state: "Tracking
state" below). The inputs are
u = u_ref + Delta u, u_ref the rate of the timed plan (:mod:`.reference`).
The reference part of the motion is taken from the plan itself,
``x(k+i) = x(k) + (x_ref(k+i) - x_ref(k)) + B sum_{l<i} Delta u(k+l)``, so
that a robot on its plan is predicted to stay on it (B held constant over
0.4 s would otherwise predict a drift the refiner would "correct").
Condensed over N_p steps with N_c free moves (eq. 37-38; the last move is held
to the end of the prediction horizon)::

    J(dU) = sum_{i=1}^{N_p} |x(k+i) - x_ref(k+i)|^2_Q + sum_{i=0}^{N_c-1} |T du(k+i)|^2_R
            + k_obs sum_i sum_j phi(rho_j(k+i)),   phi(rho) = 1 / (rho^2 + eps)
          = dU' H dU + 2 f' dU + const + k_obs P_obs(dU),   H = Theta' Qbar Theta + Rbar

Obstacle distances (eq. 39-42). For each obstacle j the closest point P_j on
the estimated shape and its arc length s_j are found (whole-body capsule
query), and that body point itself is moved by its own analytic actuation
Jacobian ``robot.actuation_jacobian(q_A, s_j)`` -- not only the tip and mid --
i.e. the predicted estimated body = constant-curvature body + the current
estimated deformation offset: ``P_j(k+i) = P_j + J_j T sum_{l<i} u(k+l)``.
rho_j is the gap between the body's surface and the obstacle's surface,
``|P_j - c_j| - R_j - d/2`` (the scene's clearance), so that one k_obs serves
every obstacle size; the paper's gradient ``-2 rho v / (rho^2 + eps)^2``,
v the unit vector from the obstacle centre to P_j, holds as written. An
obstacle of another shape is replaced, each cycle, by the sphere of radius
``FLAT_RADIUS_MM`` tangent to it at its point nearest the body (exact gap and
normal from coal, :mod:`tdcr_planner.world.clearance`): the same formulas, with
the shape's own gap and normal at the current shape. Below
``rho_f = sqrt(eps / 3)`` (where |phi'| peaks) phi is continued linearly so
that the push never fades inside an obstacle.

Tracking state: with ``MPCSettings.tracking_filter_s`` = tau > 0 (the default), the x(k) that the
tracking term steers is the nominal (constant-curvature) tip and mid at the measured actuation
plus the estimated body's offset from them, smoothed by Brown's double exponential smoothing
with time constant tau: ``s1 += w (offset - s1)``, ``s2 += w (s1 - s2)``, ``w = 1 - exp(-T /
tau)``, the offset taken as ``2 s1 - s2``, which follows a steady change of the offset without
the lag of a single average (the body's deformation grows as it moves; lagging it, the body
strayed towards the obstacles that the plan passes). The estimate follows the tracker's noise almost
fully, and a refiner steering it sends that noise, amplified, to the actuators: commands that
chatter cycle to cycle, a model tip whose acceleration hides a tip sensor's bias from the
consistency check (:mod:`.tipjump`), and actuator wear. The deformation the offset stands for
changes as the robot moves, slowly against the noise; the obstacle terms keep the estimated
body as it is, unfiltered, and its gaps' lower bounds. 0 steers the estimate as it is (the
paper's). The price is the response to a jump of the estimate (a tracker back after a dropout):
a third of it the first cycle, all of it after about 1.2 tau, then an overshoot of about 11 %
at 2.2 tau (for T / tau = 0.2) that decays; the tracking term alone sees it. The log's ``est_tip``
and ``est_mid`` are the estimate's, not the tracking state.

At the goal (the reference's final hold, :attr:`Controller.settled_tip` set) the tip is steered
from the settled measured tip, the mid's error is left out (the deformed body cannot meet the
model's mid and tip together, and the trade held the tip off its goal; the mid's weight then keeps
the body where it is), and the barrier acts only within ``influence_mm`` beyond the scene's
clearance: 0 past ``rho_0`` = clearance + influence, continued there with its value and slope
(``phi(rho) - phi(rho_0) - phi'(rho_0) (rho - rho_0)``), as Khatib's (1986) potential fields act
within an influence distance. Without it every obstacle, however far, pushes on every step, and
the sum of those pushes held the tip 1-2 mm off its goal. During the motion the barrier is the
paper's, everywhere, as the gaps' uncertainty was calibrated with it.

Units of k_obs: the paper's 9e4 belongs to units the paper does not state. In
mm it dominates the tracking terms at every distance: on case 3 it held the
tip 9 mm off the goal and the mid 8 mm off its path with every obstacle more
than 7 mm away. The default ``k_obs = 1e3`` (mm^2) makes the penalty a local
barrier: at a 10 mm gap it moves the equilibrium by under 1 mm, at 2 mm it
outweighs any tracking error. ``MPCSettings(k_obs=9e4)`` restores the paper's
number.

SQP: each QP subproblem is the quadratic part plus the penalty's gradient and
a Gauss-Newton (positive semi-definite) Hessian at the current iterate; a
backtracking line search on J accepts the step. The QPs go to one OSQP solver
set up once: P (dense upper triangle) and A keep a fixed sparsity pattern and
are updated in place each iteration, and the solver is warm-started from the
previous cycle's solution shifted by one step.

Constraints: rate limits ``|u| <= robot.actuation_rate_max`` on every step,
and the predicted actuation within the position limits: z_T in
[z_min, z_max] and, per segment, the tendon disk |(q_k1, q_k2)| <= r bend_max
linearised as the tangent half-space at the current direction (the command is
finally clamped to the exact limits).

Units of the paper's R: applied to mm/s, R = 20 would make a 5 mm tracking
error take tens of seconds to correct; the project applies R to the per-cycle
actuation increment ``T du`` (mm), which gives a sub-second response with the
paper's Q and R unchanged.

A QP that OSQP does not solve makes the cycle fall back to the plan's next
actuation (rate-limited, clamped); ``status == "fallback"`` and the message
name OSQP's status.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, overload

import numpy as np
import osqp
from numpy.typing import ArrayLike
from scipy import sparse

from ..errors import InputError
from .base import Controller, RefinerResult, rate_limited
from .reference import ReferenceWindow

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.scene import Scene

__all__ = ["MPCSettings", "MPCRefiner", "CondensedProblem", "barrier"]

_OK = ("solved", "solved inaccurate")


@dataclass(frozen=True)
class MPCSettings:
    """Refiner parameters: the paper's N_p, Q and R (6.3.3); k_obs see the module docstring.

    Attributes
    ----------
    horizon : int
        Prediction horizon N_p, steps.
    control_horizon : int
        N_c <= N_p free moves: steps 0 .. N_c - 2 each have their own
        correction, the last is held to the end of the horizon (the paper
        does not give N_c; 3 keeps the QP at 15 variables).
    q_weights : tuple of 6 floats
        Diagonal of Q for (tip, mid), 1/mm^2.
    r_weights : tuple of 5 floats
        Diagonal of R for the per-cycle actuation increment, 1/mm^2.
    k_obs : float
        Obstacle penalty weight, mm^2 (the paper's 9e4 is in unstated units).
    influence_mm : float
        At the goal, how far beyond the scene's clearance the obstacle penalty acts, mm
        (``math.inf``: at any distance, as during the motion).
    epsilon : float
        Regulariser of 1 / (rho^2 + eps), mm^2 (not given by the paper).
    max_iterations : int
        SQP iterations per cycle.
    tolerance : float
        Relative objective decrease below which SQP stops.
    osqp_eps : float
        OSQP absolute and relative tolerance.
    osqp_max_iter : int
    tracking_filter_s : float
        Time constant of the tracking state's filter, s (the module docstring, "Tracking
        state"); 0: the paper's, the estimated body's tip and mid as they are.
    """

    horizon: int = 10
    control_horizon: int = 3
    q_weights: tuple = (2.0, 2.0, 2.0, 0.8, 0.8, 0.8)
    r_weights: tuple = (20.0, 20.0, 20.0, 20.0, 6.0)
    k_obs: float = 1e3
    epsilon: float = 1.0
    influence_mm: float = 4.0
    max_iterations: int = 3
    tolerance: float = 1e-3
    osqp_eps: float = 1e-5
    osqp_max_iter: int = 4000
    tracking_filter_s: float = 0.2

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise InputError(f"horizon must be a positive integer, got {self.horizon!r}")
        if int(self.control_horizon) != self.control_horizon or self.control_horizon < 1:
            raise InputError(f"control_horizon must be a positive integer, got {self.control_horizon!r}")
        if len(self.q_weights) != 6 or min(self.q_weights) < 0:
            raise InputError(f"q_weights must be 6 numbers >= 0, got {self.q_weights!r}")
        if len(self.r_weights) != 5 or min(self.r_weights) <= 0:
            raise InputError(f"r_weights must be 5 numbers > 0, got {self.r_weights!r}")
        if self.k_obs < 0 or self.epsilon <= 0:
            raise InputError(f"need k_obs >= 0 and epsilon > 0, got {self.k_obs!r}, {self.epsilon!r}")
        if not self.influence_mm > 0:
            raise InputError(f"influence_mm must be > 0 (math.inf: everywhere), got {self.influence_mm!r}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations must be >= 1, got {self.max_iterations!r}")
        if not (isinstance(self.tracking_filter_s, int | float) and 0.0 <= self.tracking_filter_s <= 60.0):
            raise InputError(f"tracking_filter_s must be a number of seconds in [0, 60], "
                             f"got {self.tracking_filter_s!r}")


@dataclass(frozen=True)
class CondensedProblem:
    """One refiner cycle's condensed MPC problem in the moves dU (Nc, 5), mm/s (module docstring).

    The tracking and input cost is ``dU' H dU + 2 f' dU + const`` (dU
    flattened to (5 Nc,)); the obstacle penalty moves each obstacle's closest
    body point by ``Jc`` (:meth:`MPCRefiner.penalty`). N is the prediction
    horizon, Nc the free moves, K the obstacles.

    Attributes
    ----------
    H : ndarray, shape (5 Nc, 5 Nc)
        Quadratic term, cost per (mm/s)^2.
    f : ndarray, shape (5 Nc,)
        Linear term, cost per mm/s.
    const : float
        Tracking cost with dU = 0.
    B : ndarray, shape (6, 5)
        ``J_q T``: how one period's actuation rate moves the state (tip, mid), mm per mm/s.
    x0 : ndarray, shape (6,)
        The state the tracking term steers: tip and mid of the estimated shape, or the tracking
        state (:meth:`MPCRefiner.tracking_state`), mm.
    U_ref : ndarray, shape (N, 5)
        The plan's actuation rate over the horizon, mm/s.
    ref_sum : ndarray, shape (N, 5)
        Its running sum over the steps (times T: the plan's actuation since now), mm/s.
    closest : ndarray, shape (K, 3)
        Per obstacle, the closest point of the estimated shape, mm.
    centre : ndarray, shape (K, 3) or (N, K, 3)
        Per obstacle, the centre of the sphere tangent to it at its point nearest the body, mm;
        per prediction step when the obstacles move (:attr:`Controller.obstacle_velocity`).
    Jc : ndarray, shape (K, 3, 5)
        Per obstacle, the actuation Jacobian of its closest body point times T, mm per mm/s.
    margin : ndarray, shape (K,)
        Per obstacle, what the penalty's gap leaves out below the body's: the uncertainty
        margin k sigma (:attr:`Controller.gap_margin`), so that rho is the gap's lower bound, mm.
    influence : float
        The rho from which the barrier is 0 (:func:`barrier`): the scene's clearance plus
        ``influence_mm`` at the goal, ``math.inf`` during the motion, mm.
    """

    H: np.ndarray
    f: np.ndarray
    const: float
    B: np.ndarray
    x0: np.ndarray
    U_ref: np.ndarray
    ref_sum: np.ndarray
    closest: np.ndarray
    centre: np.ndarray
    Jc: np.ndarray
    margin: np.ndarray | None = None
    influence: float = math.inf


def barrier(rho: ArrayLike, epsilon: float, influence: float = math.inf
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi(rho) = 1 / (rho^2 + eps), continued linearly below sqrt(eps / 3), 0 from ``influence``
    (mm of rho) on, less its value and slope there below it (the module docstring).

    Returns
    -------
    phi, dphi, d2phi : ndarray
        Value and first two derivatives with respect to rho, same shape as rho.
    """
    rho = np.asarray(rho, dtype=float)
    rf = math.sqrt(epsilon / 3.0)
    r = np.maximum(rho, rf)
    den = r * r + epsilon
    phi = 1.0 / den
    dphi = -2.0 * r / den**2
    d2phi = (6.0 * r * r - 2.0 * epsilon) / den**3
    below = rho < rf
    phi = np.where(below, phi + dphi * (rho - rf), phi)
    d2phi = np.where(below, 0.0, d2phi)
    if not math.isfinite(influence):
        return phi, dphi, d2phi
    p0, d0, _ = barrier(max(influence, rf), epsilon)
    inside = rho < influence
    return (np.where(inside, phi - p0 - d0 * (rho - influence), 0.0), np.where(inside, dphi - d0, 0.0),
            np.where(inside, d2phi, 0.0))


class MPCRefiner(Controller):
    """The hybrid framework's online refiner (MPC/SQP on OSQP).

    Parameters
    ----------
    robot : Robot
    scene : Scene
    settings : MPCSettings, optional
    period : float
        Control period T, s.
    points_per_segment : int
        Estimated body points per segment used for the closest-point query.
    """

    name = "mpc"
    restores_clearance = True
    scene: Scene

    def __init__(self, robot: Robot, scene: Scene, settings: MPCSettings | None = None, period: float = 0.04,
                 points_per_segment: int = 10) -> None:
        super().__init__(robot, period, points_per_segment)
        self.scene = scene
        self.settings = s = settings or MPCSettings()
        self.horizon = N = int(s.horizon)
        self.control_horizon = Nc = min(int(s.control_horizon), N)
        self._Q = np.asarray(s.q_weights, float)
        self._R = np.asarray(s.r_weights, float)
        self._jac_s = np.array([robot.total_length, robot.mid_arc_length])
        # Each obstacle is a sphere tangent to it at its nearest point (exact for spheres, a flat
        # face for the other shapes: see tdcr_planner.world.clearance.FLAT_RADIUS_MM).
        self._local_radius = scene.geometry.local_radii
        self._gap_offset = self._local_radius + 0.5 * robot.outer_diameter
        # Move blocking: step i uses free move min(i, Nc - 1); C[i, j] counts the steps l <= i
        # using move j, so the actuation after step i is a0 + T (cumsum(U_ref)_i + sum_j C[i, j] du_j).
        block = np.minimum(np.arange(N), Nc - 1)
        self._block_of_step = block
        self._C = np.cumsum(np.eye(Nc)[block], axis=0)  # (N, Nc)
        self._CtC = self._C.T @ self._C
        # The input weight's part of H, the same every cycle: kron(I, diag(T^2 R)).
        self._H_input = np.kron(np.eye(Nc), np.diag(self.period * self.period * self._R))
        n = 5 * Nc
        self._n_var = n
        # Fixed sparsity patterns. P: the dense upper triangle, column by column (CSC order).
        self._p_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self._p_cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        P0 = sparse.csc_matrix((np.where(self._p_rows == self._p_cols, 1.0, 0.0), self._p_rows,
                                np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])), shape=(n, n))
        # A: identity (rate bounds of the moves), then per step the z row and the two tendon
        # half-space rows: kron(C, G), G (3, 5) holding T and the current tendon directions.
        g_mask = np.zeros((3, 5), dtype=bool)
        g_mask[0, 4] = g_mask[1, 0:2] = g_mask[2, 2:4] = True
        mask = np.vstack([np.eye(n, dtype=bool), np.kron(self._C > 0, g_mask)])
        cols, rows = np.nonzero(mask.T)  # column-major = CSC order
        self._a_rows, self._a_cols = rows, cols
        self._A = mask.astype(float)
        indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=0))])
        A0 = sparse.csc_matrix((self._A[rows, cols], rows, indptr), shape=mask.shape)
        self._solver = osqp.OSQP()
        self._solver.setup(P0, np.zeros(n), A0, -np.ones(mask.shape[0]), np.ones(mask.shape[0]),
                           warm_starting=True, verbose=False, eps_abs=s.osqp_eps, eps_rel=s.osqp_eps,
                           max_iter=s.osqp_max_iter, polishing=False)
        self._previous: np.ndarray = np.zeros((Nc, 5))
        # the tracking state's offset smoothed once and twice, (6,) each, mm
        self._smoothed: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._previous = np.zeros((self.control_horizon, 5))
        self._smoothed = None

    @property
    def tracking_offset(self) -> np.ndarray | None:
        """The last tracking state less the model's tip and mid (6,) mm (:meth:`tracking_state`;
        None before its first call, or with ``tracking_filter_s`` 0: the estimate as it is)."""
        return None if self._smoothed is None else 2.0 * self._smoothed[0] - self._smoothed[1]

    def tracking_state(self, q_a: ArrayLike, points: ArrayLike) -> np.ndarray:
        """The state x(k) = (tip, mid) (6,) mm the tracking term steers, from the measured actuation
        ``q_a`` (5,) mm and the estimated body ``points`` (P, 3) mm; one call per cycle, as it
        advances the filter (the module docstring, "Tracking state")."""
        x = self.shape_state(np.asarray(points, dtype=float))
        tau = self.settings.tracking_filter_s
        if tau == 0:
            return x
        # the model's tip and mid, the points whose Jacobian B is (the mid: the rigid link's centre)
        nominal = self.robot.body_points(self.robot.to_configuration(q_a), self._jac_s).reshape(6)
        offset = x - nominal
        if not np.all(np.isfinite(offset)):  # this cycle falls back; the filter keeps what it had
            return x
        if self._smoothed is None:
            self._smoothed = (offset, offset.copy())
        else:
            w = -math.expm1(-self.period / tau)
            s1 = self._smoothed[0] + w * (offset - self._smoothed[0])
            self._smoothed = (s1, self._smoothed[1] + w * (s1 - self._smoothed[1]))
        return nominal + 2.0 * self._smoothed[0] - self._smoothed[1]

    # --------------------------------------------------------------- problem
    def linearise(self, q_a: ArrayLike, points: ArrayLike, window: ReferenceWindow,
                  state: ArrayLike | None = None) -> CondensedProblem:
        """The cycle's condensed problem in the moves dU (Nc, 5), mm/s, at actuation ``q_a`` (5,) mm
        and estimated body ``points`` (P, 3) mm, tracking ``state`` (6,) mm (None: the body's tip
        and mid, :meth:`shape_state`; :meth:`step` passes :meth:`tracking_state`, so that a
        call after a step rebuilds its problem only given the same state). Exposed for tests and
        diagnostics."""
        robot, scene, T = self.robot, self.scene, self.period
        points = np.asarray(points, dtype=float)
        x0 = self.shape_state(points) if state is None else np.asarray(state, dtype=float)
        goal = self.settled_tip is not None  # the reference holds its goal: steer the settled tip there
        if goal:
            x0 = np.concatenate([np.asarray(self.settled_tip, dtype=float), x0[3:]])
        clr = scene.clearance_of_points(points, self.arc_lengths, 0.5 * robot.outer_diameter)
        _, J = robot.actuation_jacobian(q_a, np.concatenate([self._jac_s, clr.closest_arc_length]))
        B = T * np.concatenate([J[0], J[1]], axis=0)  # (6, 5)
        # kron(CtC, B' Q B) as one broadcast product (np.kron costs more than the rest of this line)
        n = self._n_var
        H = (self._CtC[:, None, :, None] * (B.T @ (self._Q[:, None] * B))[None, :, None, :]).reshape(n, n) \
            + self._H_input
        U_ref = window.rate
        # Errors with dU = 0: the reference's own motion moves the state as the plan says (exact on the
        # plan, where B's constant linearisation would drift over the horizon), the corrections by B.
        # At the goal the mid's error is left out (the module docstring): its weight then keeps the
        # body where it is, its error being its motion from now.
        error = x0 - window.current
        if goal:
            error[3:] = 0.0
        E = np.broadcast_to(error, window.state.shape)
        f = (self._C.T @ (E * self._Q) @ B).reshape(-1)
        centre = clr.closest_point - (clr.per_obstacle + self._gap_offset)[:, None] * clr.normal
        v = self.obstacle_velocity
        if v is not None:  # moving obstacles: each step's centre where it will be (constant velocity)
            centre = centre + (T * np.arange(1, self.horizon + 1))[:, None, None] * np.asarray(v, float)
        return CondensedProblem(
            H=H, f=f, const=float(np.sum(E * E * self._Q)), B=B, x0=x0, U_ref=U_ref,
            ref_sum=np.cumsum(U_ref, axis=0), closest=clr.closest_point, centre=centre,
            Jc=T * J[2:], margin=self._margin(len(clr.per_obstacle)),
            influence=scene.clearance + self.settings.influence_mm if goal else math.inf)

    @overload
    def penalty(self, prob: CondensedProblem, dU: ArrayLike,
                derivatives: Literal[False] = False) -> tuple[float, np.ndarray]: ...

    @overload
    def penalty(self, prob: CondensedProblem, dU: ArrayLike,
                derivatives: Literal[True]) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]: ...

    def penalty(
        self, prob: CondensedProblem, dU: ArrayLike, derivatives: bool = False
    ) -> tuple[float, np.ndarray] | tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """k_obs sum_ij phi(rho_ij) at moves dU (Nc, 5).

        Returns the value and rho (N, K); with ``derivatives`` also the
        gradient (5 Nc,) and the Gauss-Newton Hessian (5 Nc, 5 Nc).
        """
        s, C = self.settings, self._C
        dU = np.asarray(dU, float).reshape(-1, 5)
        moved = np.einsum("kcm,im->ikc", prob.Jc, prob.ref_sum + C @ dU)
        d = prob.closest + moved - prob.centre  # (N, K, 3)
        dist = np.sqrt(np.einsum("ikc,ikc->ik", d, d))
        rho = dist - self._gap_offset - (0.0 if prob.margin is None else prob.margin)
        phi, dphi, d2phi = barrier(rho, s.epsilon, prob.influence)
        value = s.k_obs * float(phi.sum())
        if not derivatives:
            return value, rho
        a = np.einsum("ikc,kcm->ikm", d / np.maximum(dist, 1e-12)[..., None], prob.Jc)  # d rho/d u_i
        grad = (C.T @ np.einsum("ik,ikm->im", s.k_obs * dphi, a)).reshape(-1)
        S = np.einsum("ik,ikm,ikn->imn", s.k_obs * np.maximum(d2phi, 0.0), a, a)
        n = self._n_var
        hess = np.einsum("ij,il,imn->jmln", C, C, S).reshape(n, n)
        return value, rho, grad, hess

    def _evaluate(self, prob: CondensedProblem, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Objective, penalty gradient and penalty Gauss-Newton Hessian at x (5 Nc,)."""
        value, _, grad, hess = self.penalty(prob, x, derivatives=True)
        return float(x @ prob.H @ x + 2.0 * prob.f @ x + prob.const) + value, grad, hess

    def objective(self, prob: CondensedProblem, dU: ArrayLike) -> float:
        """Full SQP objective J(dU) (tracking + input + obstacle penalty)."""
        x = np.asarray(dU, float).reshape(-1)
        return float(x @ prob.H @ x + 2.0 * prob.f @ x + prob.const) + self.penalty(prob, x)[0]

    def _bounds(self, q_a: np.ndarray, prob: CondensedProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """l, u of A dU (move rate rows, then per step z and tendon half-space rows) and A's values."""
        robot, T, n = self.robot, self.period, self._n_var
        rmax = robot.actuation_rate_max
        U_ref = prob.U_ref
        # A move held over several steps must respect the rate limit at each of them.
        lo = np.full((self.control_horizon, 5), -np.inf)
        hi = np.full((self.control_horizon, 5), np.inf)
        np.maximum.at(lo, self._block_of_step, -rmax - U_ref)
        np.minimum.at(hi, self._block_of_step, rmax - U_ref)
        # A reference at the full rate limit (speed = 1) that reverses within a held move's steps
        # leaves that move a single feasible value, du = 0 (lo = hi), which round-off can turn into
        # lo > hi: an infeasible QP and a fallback. Only move 0 is ever sent (and it is limited
        # again), so where the held steps disagree the move takes the middle of the two bounds.
        crossed = lo > hi
        lo[crossed] = hi[crossed] = 0.5 * (lo[crossed] + hi[crossed])
        a_ref = q_a + T * prob.ref_sum  # (N, 5) predicted actuation with dU = 0
        G = np.zeros((3, 5))
        G[0, 4] = T
        pos_lo = np.full((len(a_ref), 3), -np.inf)
        pos_hi = np.empty((len(a_ref), 3))
        pos_lo[:, 0] = robot.z_min - a_ref[:, 4]
        pos_hi[:, 0] = robot.z_max - a_ref[:, 4]
        for j, k in enumerate((0, 2)):
            v = q_a[k:k + 2]
            nv = math.hypot(v[0], v[1])
            normal = v / nv if nv > 1e-9 else np.array([1.0, 0.0])
            G[1 + j, k:k + 2] = T * normal
            pos_hi[:, 1 + j] = robot.tendon_max - a_ref[:, k:k + 2] @ normal
        self._A[n:] = (self._C[:, None, :, None] * G[None, :, None, :]).reshape(-1, n)  # kron(C, G)
        return (np.concatenate([lo.reshape(-1), pos_lo.reshape(-1)]),
                np.concatenate([hi.reshape(-1), pos_hi.reshape(-1)]), self._A[self._a_rows, self._a_cols])

    # ------------------------------------------------------------------ solve
    def _fallback(self, q_a: np.ndarray, window: ReferenceWindow, nit: int, qp_iter: int, reason: str,
                  t0: float) -> RefinerResult:
        """The plan's next command, rate-limited and clamped, reported as a failed refinement."""
        T, Nc = self.period, self.control_horizon
        self._previous = np.zeros((Nc, 5))
        cmd = rate_limited(self.robot, q_a, window.actuation[1], T)
        return RefinerResult(x=np.zeros((Nc, 5)), fun=float("nan"), nit=nit, status="fallback",
                             success=False, message=f"{reason}; sent the plan's command",
                             solve_time=time.perf_counter() - t0, command=cmd, rate=(cmd - q_a) / T,
                             info={"qp_iterations": qp_iter})

    def step(self, q_a: ArrayLike, points: ArrayLike, window: ReferenceWindow) -> RefinerResult:
        """One refiner cycle; see the module docstring."""
        t0 = time.perf_counter()
        s, T, N, Nc = self.settings, self.period, self.horizon, self.control_horizon
        if window.horizon != N:
            raise InputError(f"reference window has {window.horizon} steps, the refiner needs {N}")
        q_a = np.asarray(q_a, dtype=float)
        prob = self.linearise(q_a, points, window, self.tracking_state(q_a, points))
        lo, hi, Ax = self._bounds(q_a, prob)
        # OSQP refuses such data with a message printed on stdout (its C library's printf), which
        # would corrupt the CLI's JSON output: check here and fall back with the reason instead.
        invalid = _invalid_qp_data(lo, hi, Ax, prob)
        if invalid:
            return self._fallback(q_a, window, 0, 0, f"QP data invalid ({invalid})", t0)
        solver = self._solver
        solver.update(l=lo, u=hi, Ax=Ax)
        n = self._n_var
        dU: np.ndarray = np.concatenate([self._previous[1:], self._previous[-1:]]).reshape(-1)
        dU = np.clip(dU, lo[:n], hi[:n])
        H2 = 2.0 * prob.H
        fun = np.inf
        status, nit, qp_iter, message = "max_iterations", 0, 0, ""
        lin = self._evaluate(prob, dU)  # (objective, penalty gradient, penalty GN Hessian) at dU
        for it in range(s.max_iterations):
            _, grad, hess = lin
            P = H2 + hess
            q = 2.0 * prob.f + grad - hess @ dU
            if not (np.all(np.isfinite(P)) and np.all(np.isfinite(q))):
                return self._fallback(q_a, window, nit, qp_iter, "QP data invalid (non-finite obstacle "
                                      "penalty: is the estimated shape finite?)", t0)
            solver.update(Px=P[self._p_rows, self._p_cols], q=q)
            solver.warm_start(x=dU)
            res = solver.solve(raise_error=False)
            qp_iter += int(res.info.iter)
            nit = it + 1
            if res.info.status not in _OK:
                message = f"OSQP: {res.info.status}"
                break
            candidate = np.asarray(res.x, dtype=float)
            lin = self._evaluate(prob, candidate)
            new = lin[0]
            if it > 0 and new > fun:  # backtrack toward the QP point (after the first, which is taken:
                alpha = 1.0            # the warm start may violate the new position rows)
                while new > fun and alpha > 0.1:
                    alpha *= 0.5
                    new = self.objective(prob, dU + alpha * (candidate - dU))
                if new > fun:
                    status, message = "solved", f"no further decrease after {it} SQP iterations"
                    break
                candidate = dU + alpha * (candidate - dU)
                lin = self._evaluate(prob, candidate)
            dU = candidate
            decrease, fun = fun - new, new
            if decrease <= s.tolerance * (1.0 + abs(fun)):
                status, message = "solved", f"converged in {nit} SQP iterations"
                break
        if message.startswith("OSQP") or not np.isfinite(fun):
            return self._fallback(q_a, window, nit, qp_iter, message or "OSQP gave no solution", t0)
        if status == "max_iterations":
            message = f"stopped after {nit} SQP iterations"
        dU = dU.reshape(Nc, 5)
        self._previous = dU
        # OSQP meets the bounds to its tolerance only: limit so that the command never exceeds them.
        cmd = rate_limited(self.robot, q_a, q_a + T * (prob.U_ref[0] + dU[0]), T)
        return RefinerResult(x=dU, fun=fun, nit=nit, status=status, success=True, message=message,
                             solve_time=time.perf_counter() - t0, command=cmd, rate=(cmd - q_a) / T,
                             info={"qp_iterations": qp_iter})


def _invalid_qp_data(lo: np.ndarray, hi: np.ndarray, Ax: np.ndarray, prob: CondensedProblem) -> str:
    """Why OSQP would refuse this cycle's data ('' when it is valid)."""
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or not np.all(np.isfinite(Ax)):
        return "non-finite bounds or constraint matrix"
    if not (np.all(np.isfinite(prob.H)) and np.all(np.isfinite(prob.f))):
        return "non-finite cost"
    if np.any(lo > hi):
        k = int(np.argmax(lo > hi))
        return f"lower bound above upper bound in row {k}"
    return ""
