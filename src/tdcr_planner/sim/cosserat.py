"""A second simulated robot: a static Cosserat rod bent by tendons with capstan friction.

The model (``docs/cosserat.md`` has the equations, units and validation) is the
tendon-driven Cosserat rod of Rucker and Webster (IEEE T-RO 27(6), 2011) for
straight or helical tendon routing, inextensible and unshearable, written in its
load-resultant form: cutting the robot at arc length ``s``, the distal part
with its pieces of tendon is loaded by the tendons' tensions at the cut, by
gravity and by any tip load, and the friction between tendon and backbone is
internal to it. So the internal moment is local in the tendons::

    m(s) = M(s) - sum_i T_i(s) (R r_i) x t_i(s),    M' = -p' x N(s),   M(L) = M_tip
    u = K^-1 R^T m,   R' = R [u]x,   p' = R e3

with ``N(s) = F_tip + w (L - s)`` the distal external force (``w`` the weight
per length) and ``M(s)`` its moment about ``p(s)``. Without gravity or a tip
load the problem is an initial-value problem in the tensions; with them the
base moment ``M(0)`` is a shooting unknown. Tendon i's tension follows the
capstan law ``T_i' = -lambda_i mu T_i alpha_i'`` with ``alpha_i`` its wrap
angle (the backbone's bending angle plus a routing wrap per mm) and
``lambda_i`` in [-1, 1] its mobilised friction (+1 pulled in: tension decays
distally; -1 paid out), which follows the tendon's travel (Dahl-type law, as
:class:`~tdcr_planner.sim.plant.FrictionPlant`).

Actuation to tension: each tendon is a linear spring of stiffness ``EA``
pre-tensioned to ``pretension`` when straight; its tension at the drive is
whatever makes its path-length change minus its displacement equal its
elastic stretch (``int T ds / EA``). The shooting unknowns (the 8 drive
tensions, and ``M(0)`` when loaded) are found by a quasi-Newton root finder
(Broyden updates of a finite-difference Jacobian computed by one batched
:func:`scipy.integrate.solve_ivp`), warm-started from the previous step's
solution and Jacobian.

``[plant]`` keys when ``model = "cosserat"`` (defaults in :class:`CosseratParams`):
``bending_stiffness``, ``torsional_stiffness``, ``tendon_stiffness``,
``pretension``, ``friction_coefficient``, ``routing_wrap_per_mm``, ``routing_helix_per_mm``,
``friction_travel_mm``, ``mass_per_length_g``, ``tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from ..io.ranges import scalars
from ..io.toml import FileTable, check_no_unknown, take_number
from .actuators import initial_actuation, move_actuators
from .models import plant_table

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["CosseratParams", "CosseratPlant", "RodSolution", "TENDON_ANGLES"]

_G = 9.81e-3  # N per gram
#: Angles of a segment's four tendons, rad: the tendons of q_k1 and q_k2, then their antagonists.
TENDON_ANGLES = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)
_NT = 8  # tendons: 4 per segment
# State layout of one rod: p (3), R row-major (9), M (3), wrap alpha (8), path length (8), stretch (8).
_P, _R, _M, _A, _L, _S = slice(0, 3), slice(3, 12), slice(12, 15), slice(15, 23), slice(23, 31), slice(31, 39)
_NY = 39
_MAX_ITERATIONS = 30
# The wrap angle grows as |curvature|, smoothed below _EPS (1/mm, a 1 m bending radius): |.| has a kink at
# the straight rod that stalls Newton there.
_EPS = 1e-3
_MAX_STEP = 0.5
_EPS2 = _EPS * _EPS


@dataclass(frozen=True)
class CosseratParams:
    """Parameters of :class:`CosseratPlant` (the robot TOML's ``[plant]`` with ``model = "cosserat"``).

    Attributes
    ----------
    bending_stiffness : float
        EI of the backbone, N mm^2 (143: the friction plant's 21 joints of 40 N mm/rad over 75 mm).
    torsional_stiffness : float
        GJ of the backbone, N mm^2.
    tendon_stiffness : float
        Axial stiffness EA of a tendon, N.
    pretension : float
        Tension of every tendon with the robot straight and the drives at zero, N.
    friction_coefficient : float
        Capstan friction coefficient mu between tendon and backbone.
    routing_wrap_per_mm : float
        Wrap angle of the tendon in its guides per mm of straight backbone, rad/mm.
    routing_helix_per_mm : float
        Helical routing: the tendons' angle about the backbone advances by this much per mm of the
        segments (straight through the rigid link), rad/mm; 0 is straight routing. Tension in helical
        tendons twists the rod (sign: right-handed about the backbone for > 0).
    friction_travel_mm : float
        Tendon travel over which the friction reverses after a change of direction, mm.
    mass_per_length_g : float
        Mass per mm of the manipulator (segments, link and tip), g/mm; 0 turns gravity (-z) off.
    tolerance : float
        Relative and absolute tolerance of the integration; the root finder stops at
        100 times it (mm of tendon length, N mm of moment).
    """

    bending_stiffness: float = 143.0
    torsional_stiffness: float = 110.0
    tendon_stiffness: float = 200.0
    pretension: float = 0.5
    friction_coefficient: float = 0.1
    routing_wrap_per_mm: float = 0.003
    routing_helix_per_mm: float = 0.0
    friction_travel_mm: float = 0.5
    mass_per_length_g: float = 0.0
    tolerance: float = 1e-6

    @classmethod
    def from_robot(cls, robot: Robot) -> CosseratParams:
        """Parameters from ``robot.plant`` when its model is cosserat (defaults otherwise)."""
        return cls.from_dict(plant_table(robot, "cosserat"), where=f"{robot.source} [plant]")

    @classmethod
    def from_dict(cls, table: FileTable, where: str = "[plant]") -> CosseratParams:
        """Parameters from a ``[plant]`` table without ``model``; ConfigError naming a bad key."""
        ranges = scalars("robot [plant] (cosserat)")
        check_no_unknown(table, set(ranges), where)
        defaults = cls()
        return cls(**{name: take_number(table, name, where, allowed, default=getattr(defaults, name))
                      for name, allowed in ranges.items()})


@dataclass(frozen=True)
class RodSolution:
    """One equilibrium of the rod.

    Attributes
    ----------
    x : ndarray, shape (8,) or (11,)
        Shooting unknowns: drive tensions (N; negative = slack by that virtual
        compression) and, with loads, the base moment M(0) (N mm, base frame).
    residual : ndarray, same shape
        Tendon length mismatch (mm) and tip moment mismatch (N mm).
    pieces : list of scipy OdeSolution
        Dense solutions of segment 1 and segment 2 (state layout in the module).
    link_state : ndarray, shape (39,)
        The state after the rigid link (segment 2's initial state).
    tip_state : ndarray, shape (39,)
        The state at the tip end.
    iterations : int
        Root-finder iterations of the step.
    """

    x: np.ndarray
    residual: np.ndarray
    pieces: list
    link_state: np.ndarray
    tip_state: np.ndarray
    iterations: int


class CosseratRod:
    """The static tendon-driven Cosserat rod: drive tensions in, shape out.

    Parameters
    ----------
    robot : Robot
        Lengths and tendon radius.
    params : CosseratParams
    tip_force, tip_moment : array_like, shape (3,), optional
        External load at the tip end, N and N mm, base frame (for validation; the plant has none).
    """

    def __init__(self, robot: Robot, params: CosseratParams, tip_force: ArrayLike | None = None,
                 tip_moment: ArrayLike | None = None):
        self.robot, self.params = robot, params
        g = robot.geometry
        self.g = g
        angles = np.array(TENDON_ANGLES * 2)
        r = robot.tendon_radius
        self.r_xy = r * np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (8, 2), body frame
        self.r_xy[np.abs(self.r_xy) < 1e-12 * r] = 0.0  # exact zeros keep the planar cases planar
        self._r_perp = np.stack([self.r_xy[:, 1], -self.r_xy[:, 0]])  # (2, 8): (u x r)_z = ux ry - uy rx
        self._r2 = r * r
        self._r_list = [tuple(v) for v in self.r_xy.tolist()]
        self.lam = np.ones(_NT)
        self.tip_force = np.zeros(3) if tip_force is None else np.asarray(tip_force, float)
        self.tip_moment = np.zeros(3) if tip_moment is None else np.asarray(tip_moment, float)
        self.weight = np.array([0.0, 0.0, -params.mass_per_length_g * _G])  # N per mm
        self.loaded = bool(np.any(self.tip_force) or np.any(self.tip_moment) or np.any(self.weight))
        self.n_unknowns = _NT + (3 if self.loaded else 0)
        self._tau = params.routing_helix_per_mm
        # Path length of each tendon from the base of segment 1 to its termination with the rod straight
        # (a helix of pitch rate tau over the segments, straight through the link), mm.
        helix = math.sqrt(1.0 + (self._tau * r) ** 2)
        self.path_straight = np.repeat([g.L1 * helix, (g.L1 + g.L2) * helix + g.Lmid], 4)
        # Whole tendon length (stem included), what its stretch is taken over, mm.
        self.tendon_length = g.L0 + self.path_straight
        self.pre_stretch = params.pretension * self.tendon_length / params.tendon_stiffness
        #: Paid-out length of each tendon, mm.
        self.displacement = np.zeros(_NT)
        self._first_step: dict[tuple[int, float], float] = {}  # per segment and tolerance, mm

    @property
    def lam(self) -> np.ndarray:
        """Mobilised friction of each tendon, (8,): +1 pulled in (tension decays distally), -1 paid out."""
        return self._lam

    @lam.setter
    def lam(self, value: np.ndarray) -> None:
        self._lam = np.asarray(value, float)
        self._decay = -self._lam * self.params.friction_coefficient

    # ------------------------------------------------------------- the ODE
    def _rhs(self, s: float, y_flat: np.ndarray, T0: np.ndarray, active: np.ndarray) -> np.ndarray:
        """d state / ds of a batch, flattened (B * 39,), for drive tensions T0 (B, 8)."""
        # Written for small batches, where numpy's per-call overhead is the cost: few, flat operations.
        p = self.params
        y = y_flat.reshape(-1, _NY)
        R = y[:, _R].reshape(-1, 3, 3)
        T = T0 * np.exp(self._decay * y[:, _A]) * active  # (B, 8)
        mb = (y[:, None, _M] @ R)[:, 0]  # R^T M, (B, 3)
        c, sn = self._helix(s)
        # Body-frame curvature: bending from M and the tendons' moment -T r x e3 (the tendons at their
        # helical angle: all rotated by the same angle from TENDON_ANGLES); the tendons' tangent to
        # first order in the twist adds sum T r^2 to the torsional stiffness, and the helix's tangent
        # the twisting moment -sum T r^2 tau.
        Tr0 = T @ self.r_xy  # (B, 2): sum T r_x, sum T r_y at the routing's base angles
        Tr = np.stack([c * Tr0[:, 0] - sn * Tr0[:, 1], sn * Tr0[:, 0] + c * Tr0[:, 1]], axis=1)
        T_sum = T.sum(axis=1)
        u = np.empty((len(y), 3))
        u[:, 0] = (mb[:, 0] - Tr[:, 1]) / p.bending_stiffness
        u[:, 1] = (mb[:, 1] + Tr[:, 0]) / p.bending_stiffness
        u[:, 2] = (mb[:, 2] - self._tau * self._r2 * T_sum) / (p.torsional_stiffness + T_sum * self._r2)
        dy = np.empty_like(y)
        tangent = y[:, 5:12:3]
        dy[:, _P] = tangent
        dy[:, _R] = (R @ _hat(u)).reshape(-1, 9)  # R' = R [u]x
        N = self.tip_force + self.weight * (self.g.total_length - s)
        dy[:, _M] = N[[1, 2, 0]] * tangent[:, [2, 0, 1]] - N[[2, 0, 1]] * tangent[:, [1, 2, 0]]  # N x t
        bend = np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2 + _EPS2) - _EPS
        dy[:, _A] = (bend[:, None] + p.routing_wrap_per_mm) * active
        # Tendon path-length rate |u x r_i + r_i' + e3| (to first order in the twist, as above), with
        # u_perp rotated back to the routing's base angles.
        u_base = np.stack([c * u[:, 0] + sn * u[:, 1], c * u[:, 1] - sn * u[:, 0]], axis=1)
        along = 1.0 + u_base @ self._r_perp
        spin = u[:, 2:3] + self._tau
        rate = np.sqrt(along * along + (spin * self._r2) * spin) * active
        dy[:, _L] = rate
        dy[:, _S] = T * rate / p.tendon_stiffness
        return dy.reshape(-1)

    def _helix(self, s: float) -> tuple[float, float]:
        """cos and sin of the tendons' helical angle at arc length s (on a segment), rad."""
        if self._tau == 0.0:
            return 1.0, 0.0
        flexible = s if s <= self.g.L1 else s - self.g.Lmid  # the helix does not advance in the link
        return math.cos(self._tau * flexible), math.sin(self._tau * flexible)

    def _rhs_one(self, s: float, y: np.ndarray, T0: np.ndarray, active: np.ndarray) -> np.ndarray:
        """:meth:`_rhs` of one rod (39,), in Python floats: for one state numpy's call overhead is most
        of the cost, and this is the integration the plant runs at every step."""
        p = self.params
        (_, _, _, r00, r01, r02, r10, r11, r12, r20, r21, r22, m0, m1, m2, *rest) = y.tolist()
        alpha, on_list = rest[0:8], active.tolist()
        T = [t0 * math.exp(d * a) if on else 0.0
             for t0, d, a, on in zip(T0.reshape(-1).tolist(), self._decay.tolist(), alpha, on_list,
                                     strict=True)]
        sx0 = sy0 = st = 0.0
        for Ti, (rx, ry) in zip(T, self._r_list, strict=True):
            sx0 += Ti * rx
            sy0 += Ti * ry
            st += Ti
        c, sn = self._helix(s)
        sx, sy = c * sx0 - sn * sy0, sn * sx0 + c * sy0
        b0 = r00 * m0 + r10 * m1 + r20 * m2
        b1 = r01 * m0 + r11 * m1 + r21 * m2
        b2 = r02 * m0 + r12 * m1 + r22 * m2
        u0 = (b0 - sy) / p.bending_stiffness
        u1 = (b1 + sx) / p.bending_stiffness
        u2 = (b2 - self._tau * self._r2 * st) / (p.torsional_stiffness + st * self._r2)
        n0, n1, n2 = (self.tip_force + self.weight * (self.g.total_length - s)).tolist()
        wrap = math.sqrt(u0 * u0 + u1 * u1 + _EPS2) - _EPS + p.routing_wrap_per_mm
        twist2 = ((u2 + self._tau) ** 2) * self._r2
        ub0, ub1 = c * u0 + sn * u1, c * u1 - sn * u0
        dl, ds = [], []
        for Ti, (rx, ry), on in zip(T, self._r_list, on_list, strict=True):
            if on:
                along = 1.0 + ub0 * ry - ub1 * rx
                rate = math.sqrt(along * along + twist2)
                dl.append(rate)
                ds.append(Ti * rate / p.tendon_stiffness)
            else:
                dl.append(0.0)
                ds.append(0.0)
        da = [wrap if on else 0.0 for on in on_list]
        return np.array([
            r02, r12, r22,
            r01 * u2 - r02 * u1, r02 * u0 - r00 * u2, r00 * u1 - r01 * u0,
            r11 * u2 - r12 * u1, r12 * u0 - r10 * u2, r10 * u1 - r11 * u0,
            r21 * u2 - r22 * u1, r22 * u0 - r20 * u2, r20 * u1 - r21 * u0,
            n1 * r22 - n2 * r12, n2 * r02 - n0 * r22, n0 * r12 - n1 * r02,
            *da, *dl, *ds])

    def _initial(self, X: np.ndarray) -> np.ndarray:
        """Base states (B, 39) for unknowns X (B, n)."""
        T0 = np.maximum(X[:, :_NT], 0.0)
        y = np.zeros((len(X), _NY))
        y[:, 2] = self.g.L0  # at z_T = 0: the translation stage moves the whole robot, tendons and all
        y[:, _R] = np.eye(3).reshape(-1)
        if self.loaded:
            y[:, _M] = X[:, _NT:]
        y[:, _S] = T0 * self.g.L0 / self.params.tendon_stiffness  # the straight stem
        return y

    def _rigid(self, y: np.ndarray, s0: float, length: float, T0: np.ndarray,
               active: np.ndarray) -> np.ndarray:
        """State after a rigid straight piece of ``length`` mm starting at arc length s0, (B, 39)."""
        y = y.copy()
        t = y[:, _R].reshape(-1, 3, 3)[:, :, 2]
        y[:, _P] += length * t
        rest = self.g.total_length - s0
        y[:, _M] -= np.cross(t, self.tip_force * length + self.weight * (rest * length - 0.5 * length**2))
        T = T0 * np.exp(self._decay * y[:, _A]) * active
        y[:, _L] += length * active
        y[:, _S] += T * length / self.params.tendon_stiffness
        return y

    def integrate(self, X: ArrayLike, dense: bool = True,
                  tolerance: float | None = None) -> tuple[np.ndarray, list, np.ndarray, np.ndarray]:
        """Integrate the rod for unknowns X (B, n): residuals (B, n), pieces, link and tip states.

        ``tolerance`` of the integration, default ``params.tolerance``.
        """
        X = np.atleast_2d(np.asarray(X, float))
        g = self.g
        tol = self.params.tolerance if tolerance is None else tolerance
        T0 = np.maximum(X[:, :_NT], 0.0)
        both, second = np.ones(_NT), np.repeat([0.0, 1.0], 4)
        y = self._initial(X)
        pieces = []
        starts = ((0.0, both), (g.L1 + g.Lmid, second))
        y_link = y
        for k, (s0, active) in enumerate(starts):
            L = (g.L1, g.L2)[k]
            rhs = self._rhs_one if len(X) == 1 else self._rhs
            # The rod is smooth at the scale of a segment: DOP853 meets the tolerance in 2-4 steps, but
            # its own first-step estimate starts far smaller and spends steps growing. The previous
            # integration's longest step is the warm start (the error control still rejects a step too big).
            sol = solve_ivp(rhs, (s0, s0 + L), y.reshape(-1), method="DOP853", rtol=tol, atol=tol,
                            args=(T0, active), dense_output=dense, first_step=self._first_step.get((k, tol)))
            if not sol.success:
                raise RuntimeError(f"Cosserat integration failed: {sol.message}")
            self._first_step[k, tol] = float(np.max(np.diff(sol.t)))
            pieces.append(sol.sol)
            y = sol.y[:, -1].reshape(-1, _NY)
            if k == 0:  # the rigid link carries segment 2's tendons only
                y = self._rigid(y, g.L1, g.Lmid, T0, second)
                y_link = y
        y_tip = self._rigid(y, g.L1 + g.Lmid + g.L2, g.Ltip, T0, np.zeros(_NT))
        F = self.residual(X, y_tip)
        return F, pieces, y_link, y_tip

    def residual(self, X: np.ndarray, y_tip: np.ndarray) -> np.ndarray:
        """Tendon length mismatch (mm) and tip moment mismatch (N mm) of end states (B, 39)."""
        elongation = y_tip[:, _L] - self.path_straight - self.displacement + self.pre_stretch
        slack = np.minimum(X[:, :_NT], 0.0) * self.tendon_length / self.params.tendon_stiffness
        F = elongation - y_tip[:, _S] - slack
        if self.loaded:
            F = np.concatenate([F, y_tip[:, _M] - self.tip_moment], axis=1)
        return F

    def jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Finite-difference d residual / d x (n, n) and the residual at x (n,).

        One batched integration of the rod and its n perturbed copies.
        """
        # Differences of 1e-4 N (N mm): the batch shares its steps, so the integration error is common to
        # the rod and its copies and cancels in the differences; a finer tolerance does not improve them.
        h = 1e-4 * np.maximum(1.0, np.abs(x))
        X = np.vstack([x, x + np.diag(h)])
        F = self.integrate(X, dense=False)[0]
        return ((F[1:] - F[0]) / h[:, None]).T, F[0]

    # ------------------------------------------------------------ the root
    def initial_guess(self) -> np.ndarray:
        """Cold start (n,): every tendon at the pretension and, with loads, the base moment of the
        loads on the straight rod."""
        x = np.full(self.n_unknowns, self.params.pretension)
        if self.loaded:
            L, e3 = self.g.total_length, np.array([0.0, 0.0, 1.0])
            x[_NT:] = np.cross(L * e3, self.tip_force + 0.5 * L * self.weight) + self.tip_moment
        return x

    def solve(self, x0: np.ndarray, J: np.ndarray | None) -> tuple[RodSolution, np.ndarray]:
        """Root of the residual from x0: Newton with Broyden updates of J (computed when None or stalled).

        Returns the solution and the updated Jacobian (the next solve's warm start).
        """
        stop = 100.0 * self.params.tolerance
        x = np.array(x0, float)
        fresh = J is None
        pieces: list | None = None
        if J is None:
            J, F = self.jacobian(x)
        else:
            F, pieces, y_link, y_tip = self._one(x, dense=False)
        for it in range(_MAX_ITERATIONS):
            if np.max(np.abs(F)) < stop:
                if pieces is None:  # the root is a trial integrated without its dense solution
                    F_all, pieces_all, y_links, y_tips = self.integrate(x)
                    return RodSolution(x, F_all[0], pieces_all, y_links[0], y_tips[0], it), J
                return RodSolution(x, F, pieces, y_link, y_tip, it), J
            dx = -np.linalg.solve(J, F)
            # A step of more than _MAX_STEP N (or N mm) leaves where the linearisation holds; the
            # virtual compression of a tendon that stays slack is linear, so it is not limited.
            bent = np.ones(len(x), bool)
            bent[:_NT] = np.maximum(x[:_NT], x[:_NT] + dx[:_NT]) > 0
            if bent.any():
                dx *= min(1.0, _MAX_STEP / max(np.max(np.abs(dx[bent])), 1e-300))
            x_new = x + dx
            try:
                # The dense solution (a fifth of an integration's cost) is kept only from the root: a trial
                # has it when Newton's usual contraction (1/30 or better) would bring it below the stop.
                F_new, pieces_new, y_link_new, y_tip_new = self._one(x_new, np.max(np.abs(F)) < 30 * stop)
            except RuntimeError:  # an absurd trial point (the integration diverged): halve the step
                F_new, dx = np.full_like(F, np.inf), 0.5 * dx
            if np.linalg.norm(F_new) < np.linalg.norm(F):
                J = J + np.outer(F_new - F - J @ dx, dx) / (dx @ dx)  # good Broyden
                x, F, pieces, y_link, y_tip = x_new, F_new, pieces_new, y_link_new, y_tip_new
                fresh = False
            elif not fresh:
                (J, F), fresh, pieces = self.jacobian(x), True, None
            elif np.all(np.isfinite(F_new)):  # a fresh Jacobian and no decrease: take the step anyway
                x, F, pieces, y_link, y_tip = x_new, F_new, pieces_new, y_link_new, y_tip_new
                J, fresh = self.jacobian(x)[0], True  # (the residual is nonsmooth where a tendon goes slack)
        raise RuntimeError(f"Cosserat rod did not converge in {_MAX_ITERATIONS} iterations "
                           f"(residual {np.max(np.abs(F)):.3g})")

    def _one(self, x: np.ndarray, dense: bool) -> tuple[np.ndarray, list | None, np.ndarray, np.ndarray]:
        """Residual (n,), dense pieces (None unless ``dense``), link and tip states (39,) of one rod."""
        F, pieces, y_link, y_tip = self.integrate(x, dense=dense)
        return F[0], pieces if dense else None, y_link[0], y_tip[0]


def _hat(u: np.ndarray) -> np.ndarray:
    """Cross-product matrices [u]x of vectors u (B, 3), (B, 3, 3)."""
    H = np.zeros((len(u), 3, 3))
    H[:, 0, 1], H[:, 0, 2], H[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    H[:, 1, 0], H[:, 2, 0], H[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    return H


class CosseratPlant:
    """A simulated two-segment TDCR: a Cosserat rod, tendons as springs, capstan friction.

    The same interface as :class:`~tdcr_planner.sim.plant.FrictionPlant`.

    Parameters
    ----------
    robot : Robot
    params : CosseratParams, optional
        Default: :meth:`CosseratParams.from_robot`.
    rng : None, int or numpy.random.Generator
        Accepted for the plant interface; the model has no random parameters.
    q_a0 : array_like, shape (5,), optional
        Initial actuation, mm (default straight at ``z_min``). Clipped to the limits.

    Attributes
    ----------
    q_a : ndarray, shape (5,)
        True actuator positions, mm.
    limit_hit : bool
        Whether the last command was outside the actuation limits (and clamped).
    solution : RodSolution
        The current equilibrium (``solution.x[:8]`` the drive tensions, N).
    """

    #: Change of a tendon's mobilised friction after which the root finder's Jacobian is recomputed.
    REFRESH_FRICTION = 0.5

    def __init__(self, robot: Robot, params: CosseratParams | None = None, rng: Any = None,
                 q_a0: ArrayLike | None = None):
        self.robot = robot
        self.params = CosseratParams.from_robot(robot) if params is None else params
        self.rod = CosseratRod(robot, self.params)
        self.limit_hit = False
        self.q_a = initial_actuation(robot, q_a0)
        x0 = self.rod.initial_guess()
        self._J: np.ndarray | None = None
        self._J_lam = self.rod.lam.copy()  # the friction state the Jacobians were taken at
        self.solution = self._settle(x0)

    def _tendon_displacements(self, q_a: np.ndarray) -> np.ndarray:
        """Paid-out length of the 8 tendons, mm: (q_k1, q_k2, -q_k1, -q_k2), segment 2 coupled."""
        d1 = np.array([q_a[0], q_a[1], -q_a[0], -q_a[1]])
        d2 = np.array([q_a[2], q_a[3], -q_a[2], -q_a[3]])
        # The drive compensates segment 1's routing (the decoupled convention): it pays out segment 1's
        # displacement on top of segment 2's.
        return np.concatenate([d1, d1 + d2])

    def _settle(self, x0: np.ndarray) -> RodSolution:
        self.rod.displacement = self._tendon_displacements(self.q_a)
        if self._J is None:
            self._J_lam = self.rod.lam.copy()
        sol, self._J = self.rod.solve(x0, self._J)
        return sol

    @classmethod
    def check(cls, robot: Robot) -> None:
        """ConfigError naming the key when ``robot``'s ``[plant]`` table is wrong for this plant."""
        CosseratParams.from_robot(robot)

    def step(self, q_a_command: ArrayLike, dt: float) -> None:
        """Move the actuators toward ``q_a_command`` (5,) mm for ``dt`` s and settle the rod.

        The command is clamped to the actuation limits (``limit_hit`` tells) and the
        motion to ``robot.actuation_rate_max``.
        """
        old = self._tendon_displacements(self.q_a)
        self.q_a, self.limit_hit = move_actuators(self.robot, self.q_a, q_a_command, dt)
        new = self._tendon_displacements(self.q_a)
        # Mobilised friction follows each tendon's travel: paying out (+) reverses it (Dahl-type law).
        travel = new - old
        direction = -np.sign(travel)
        decay = np.exp(-np.abs(travel) / self.params.friction_travel_mm)
        self.rod.lam = np.where(direction != 0, direction + (self.rod.lam - direction) * decay, self.rod.lam)
        # Warm start from the previous root. Its Jacobian depends on the friction state: it is recomputed
        # (at the new displacements and friction, so Newton starts from the previous root) when the
        # friction has moved far from where it was taken or the last solve needed more than three
        # iterations; otherwise the root is moved by its prediction for the new displacements.
        if not np.any(travel):  # the tendons did not move (z_T may have: it moves the whole rod)
            return
        x = self.solution.x
        stale = np.max(np.abs(self.rod.lam - self._J_lam)) > self.REFRESH_FRICTION
        if self._J is None or stale or self.solution.iterations > 3:
            self._J = None
        else:
            dF = np.zeros_like(x)
            dF[:_NT] = -travel
            x = x - np.linalg.solve(self._J, dF)
        self.solution = self._settle(x)

    # ------------------------------------------------------------- readings
    @property
    def tensions(self) -> np.ndarray:
        """Drive tensions of the 8 tendons, (8,), N (segment 1's four, then segment 2's)."""
        return np.maximum(self.solution.x[:_NT], 0.0)

    @property
    def friction_state(self) -> np.ndarray:
        """Mobilised friction of each segment's most tensioned tendon, (2,): +1 loading, -1 unloading."""
        T = self.tensions.reshape(2, 4)
        return self.rod.lam.reshape(2, 4)[np.arange(2), np.argmax(T, axis=1)]

    def encoders(self) -> np.ndarray:
        """True encoder values (the actuator positions), (5,), mm."""
        return self.q_a.copy()

    def _states(self, s: np.ndarray) -> np.ndarray:
        """Rod states (m, 39) at arc lengths s (m,), clipped to the body; positions at the true z_T."""
        g, sol = self.robot.geometry, self.solution
        s = np.clip(s, 0.0, g.total_length)
        s2 = g.L1 + g.Lmid
        end1 = sol.pieces[0](g.L1)
        # Segment 1, the link (straight on from segment 1's end), segment 2, the tip (back from its end).
        parts = [(s <= g.L1, lambda si: sol.pieces[0](si).T, None, None),
                 ((s > g.L1) & (s < s2), lambda si: np.tile(end1, (len(si), 1)), end1, g.L1),
                 ((s >= s2) & (s <= s2 + g.L2), lambda si: sol.pieces[1](si).T, None, None),
                 (s > s2 + g.L2, lambda si: np.tile(sol.tip_state, (len(si), 1)), sol.tip_state,
                  g.total_length)]
        out = np.empty((len(s), _NY))
        for mask, states, anchor, s_anchor in parts:
            if mask.any():
                out[mask] = states(s[mask])
                if anchor is not None:  # rigid: along the anchor's tangent
                    out[mask, _P] = anchor[_P] + (s[mask] - s_anchor)[:, None] * anchor[_R][2::3]
        out[:, 2] += self.q_a[4]
        return out

    def backbone(self, s: ArrayLike) -> np.ndarray:
        """True body points at arc lengths s (m,) from the start of segment 1, (m, 3), mm."""
        return self._states(np.atleast_1d(np.asarray(s, dtype=float)))[:, _P]

    def rotations(self, s: ArrayLike) -> np.ndarray:
        """Body frames at arc lengths s (m,), (m, 3, 3); the third column is the tangent."""
        return self._states(np.atleast_1d(np.asarray(s, dtype=float)))[:, _R].reshape(-1, 3, 3)

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True tip position (3,) mm and unit tip direction (3,)."""
        y = self.solution.tip_state
        return y[_P] + [0.0, 0.0, self.q_a[4]], y[_R][2::3].copy()
