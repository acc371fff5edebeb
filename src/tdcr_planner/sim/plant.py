"""The simulated robot: a chain of vertebrae bent by tendons with capstan friction.

Each segment is ``n`` rigid vertebrae of pitch ``h = L_k / n`` joined by 2-DOF
bending joints (joint j at arc length ``(j + 1/2) h``) of rotational stiffness
``k_j`` (N mm/rad, spread per joint by manufacturing scatter drawn from ``rng``).
Quasi-static equilibrium per step, per segment:

* Tendons apply the bending moment vector ``m`` (N mm, tension times the
  tendon radius) at the proximal end. Along the segment the tension follows
  the capstan law ``T_j = T_0 exp(-lambda mu alpha_j)``, ``alpha_j`` the wrap
  angle accumulated up to joint j (a fixed wrap per vertebra passage plus the
  bending of the joints before it). ``lambda`` in [-1, 1] is the mobilised
  friction: +1 while the tendon is being pulled (tension decays distally),
  -1 while it is released (friction holds the distal tension up), moving
  between the two over ``friction_travel_mm`` of tendon travel (a Dahl-type
  law). Loading and unloading therefore give different shapes: hysteresis.
  The travel is that of the segment's bending magnitude ``|w_bar|`` (the
  pulled tendons); a pure change of bending plane at constant magnitude
  leaves the friction state as it was.
* Joint j bends by ``b_j = Rot(tau_j) (m g_j / k_j + c_j)``: ``g_j`` the
  tension profile, ``c_j`` the joint's bending by gravity (zero unless the
  vertebrae have mass), ``Rot(tau_j)`` a small azimuthal twist of the bending
  plane growing quadratically along the segment.
* The tendon displacement fixes the total bending seen in the tendon frame,
  less the tendon's elastic stretch ``T L_tendon / EA``:
  ``sum_j (m g_j / k_j + c_j) + m L_tendon / (EA r^2) = w_bar``, with ``w_bar``
  the constant-curvature bending vector of the encoders. Solved for ``m`` in
  closed form, iterating over the wrap angles (and gravity) a few times.

This is deliberately not the estimator's model (linear curvature, linear
azimuth drift): the curvature profile is exponential, history dependent and
discrete, and the total bending falls short of the command. With the default
parameters the constant-curvature model's tip error is about 5 % of the
manipulator length on average over the workspace (about 8 mm of 165 mm; up
to about 9 %; ``reproduce table4`` reports it). Most of it is the tendons'
elastic stretch; the friction mostly redistributes the curvature.

``[plant]`` keys (defaults in :class:`PlantParams`): ``vertebrae_per_segment``,
``joint_stiffness``, ``stiffness_spread``, ``friction_coefficient``,
``wrap_per_vertebra``, ``friction_travel_mm``, ``tendon_stiffness``, ``twist``,
``vertebra_mass_g``, ``iterations``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..io.ranges import scalars
from ..io.toml import FileTable, check_no_unknown, take_number
from ..model.kinematics import arc
from .actuators import initial_actuation, move_actuators
from .models import plant_table

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["PlantParams", "FrictionPlant"]

_G = 9.81e-3  # N per gram
@dataclass(frozen=True)
class PlantParams:
    """Parameters of :class:`FrictionPlant` (the robot TOML's ``[plant]`` table).

    Attributes
    ----------
    vertebrae_per_segment : int
        Joints per segment (21: 42 vertebrae in all, as the paper's robot).
    joint_stiffness : float
        Rotational stiffness of one joint, N mm/rad.
    stiffness_spread : float
        Relative standard deviation of the per-joint stiffness (drawn from rng).
    friction_coefficient : float
        Capstan friction coefficient mu between tendon and vertebra.
    wrap_per_vertebra : float
        Wrap angle of a tendon passing one vertebra hole with the joint straight, rad.
    friction_travel_mm : float
        Tendon travel over which the friction reverses after a change of direction, mm.
    tendon_stiffness : float
        Axial stiffness E A of a tendon, N.
    twist : float
        Azimuthal twist of the bending plane at a segment's end, rad.
    vertebra_mass_g : float
        Mass of one vertebra, g; 0 turns gravity (along -z of the base frame) off.
    iterations : int
        Fixed-point iterations of the equilibrium per step.
    """

    vertebrae_per_segment: int = 21
    joint_stiffness: float = 40.0
    stiffness_spread: float = 0.1
    friction_coefficient: float = 0.3
    wrap_per_vertebra: float = 0.03
    friction_travel_mm: float = 0.5
    tendon_stiffness: float = 200.0
    twist: float = 0.12
    vertebra_mass_g: float = 0.0
    iterations: int = 4

    @classmethod
    def from_robot(cls, robot: Robot) -> PlantParams:
        """Parameters from ``robot.plant`` (defaults if it names another model); ConfigError on a bad key."""
        return cls.from_dict(plant_table(robot, "friction"), where=f"{robot.source} [plant]")

    @classmethod
    def from_dict(cls, table: FileTable, where: str = "[plant]") -> PlantParams:
        """Parameters from a ``[plant]`` table (missing keys take the defaults)."""
        ranges = scalars("robot [plant] (friction)")  # beyond them the simulation is of no robot
        check_no_unknown(table, set(ranges), where)
        defaults = cls()
        values: dict[str, Any] = {}
        for name, allowed in ranges.items():
            value = take_number(table, name, where, allowed, default=getattr(defaults, name))
            values[name] = int(value) if allowed.integer else value
        return cls(**values)


class FrictionPlant:
    """A simulated two-segment TDCR with tendon friction, hysteresis and twist.

    Parameters
    ----------
    robot : Robot
    params : PlantParams, optional
        Default: :meth:`PlantParams.from_robot` (the robot's ``[plant]`` table).
    rng : None, int or numpy.random.Generator
        Draws the per-joint stiffness scatter; same seed, same robot.
    q_a0 : array_like, shape (5,), optional
        Initial actuation, mm (default straight at ``z_min``). Clipped to the limits.

    Attributes
    ----------
    q_a : ndarray, shape (5,)
        True actuator positions, mm.
    limit_hit : bool
        Whether the last command was outside the actuation limits (and clamped).
    joint_bending : ndarray, shape (2, n, 2)
        Bending vector (u, v) of every joint, rad.
    """

    def __init__(self, robot: Robot, params: PlantParams | None = None,
                 rng: int | np.random.Generator | None = None, q_a0: ArrayLike | None = None) -> None:
        self.robot = robot
        self.params = PlantParams.from_robot(robot) if params is None else params
        gen = np.random.default_rng(rng)
        p, g = self.params, robot.geometry
        n = p.vertebrae_per_segment
        scatter = np.clip(1.0 + p.stiffness_spread * gen.standard_normal((2, n)), 0.5, 1.5)
        self._k = p.joint_stiffness * scatter  # (2, n)
        self._h = np.array([g.L1, g.L2]) / n
        frac = (np.arange(n) + 0.5) / n
        tau = p.twist * frac**2
        self._twist = np.stack([[np.cos(tau), -np.sin(tau)], [np.sin(tau), np.cos(tau)]])  # (2,2,n)
        self._wrap0 = p.wrap_per_vertebra * (np.arange(n) + 0.5)  # (n,)
        r = robot.tendon_radius
        tendon_length = g.L0 + np.array([g.L1, g.L1 + g.Lmid + g.L2])
        self._compliance = tendon_length / (p.tendon_stiffness * r * r)  # rad per N mm
        self._mass = p.vertebra_mass_g * _G  # N per joint
        # Arc lengths of the chain's nodes: segment start, every joint, segment end (per segment).
        s_seg = np.concatenate([[0.0], (np.arange(n) + 0.5), [n]])
        self._node_s = np.concatenate([s_seg * self._h[0], g.L1 + g.Lmid + s_seg * self._h[1],
                                       [g.total_length]])
        self._lambda = np.ones(2)
        self.limit_hit = False
        self.q_a = initial_actuation(robot, q_a0)
        self.joint_bending = np.zeros((2, n, 2))
        self._solve()

    @classmethod
    def check(cls, robot: Robot) -> None:
        """ConfigError naming the key when ``robot``'s ``[plant]`` table is wrong for this plant."""
        PlantParams.from_robot(robot)

    # ---------------------------------------------------------------- motion
    def step(self, q_a_command: ArrayLike, dt: float) -> None:
        """Move the actuators toward ``q_a_command`` (5,) mm for ``dt`` s and settle the body.

        The command is clamped to the actuation limits (``limit_hit`` tells)
        and the motion to ``robot.actuation_rate_max``.
        """
        old = self.q_a
        self.q_a, self.limit_hit = move_actuators(self.robot, old, q_a_command, dt)
        # Mobilised friction follows the travel of the pulled tendon (Dahl-type law).
        travel = np.hypot(self.q_a[0:4:2], self.q_a[1:4:2]) - np.hypot(old[0:4:2], old[1:4:2])
        direction = np.sign(travel)
        decay = np.exp(-np.abs(travel) / self.params.friction_travel_mm)
        self._lambda = np.where(direction != 0, direction + (self._lambda - direction) * decay,
                                self._lambda)
        self._solve()

    def _solve(self) -> None:
        """Quasi-static joint bending for the current actuation and friction state."""
        p, r = self.params, self.robot.tendon_radius
        w_bar = -self.q_a[:4].reshape(2, 2) / r  # constant-curvature bending vectors (2, 2)
        b = np.repeat(w_bar[:, None, :] / p.vertebrae_per_segment, p.vertebrae_per_segment, axis=1)
        gravity = np.zeros_like(b)
        for _ in range(p.iterations):
            mag = np.hypot(b[..., 0], b[..., 1])
            wrap = self._wrap0 + np.cumsum(mag, axis=1) - 0.5 * mag
            profile = np.exp(-self._lambda[:, None] * p.friction_coefficient * wrap)  # (2, n)
            if self._mass > 0:
                gravity = self._gravity_bending(b)
            flex = profile / self._k
            m = (w_bar - gravity.sum(axis=1)) / (flex.sum(axis=1) + self._compliance)[:, None]
            local = m[:, None, :] * flex[..., None] + gravity  # tendon frame (2, n, 2)
            b = np.einsum("ijn,knj->kni", self._twist, local)
        self.joint_bending = b
        self._nodes, self._R_tip = self._chain(b)

    def _frames(self, b: np.ndarray) -> np.ndarray:
        """Cumulative rotations C_j = M_0 ... M_j of the 2 n joints in body order, (2 n, 3, 3)."""
        C = _rotations(b).reshape(-1, 3, 3)
        d = 1
        while d < len(C):  # inclusive prefix product in log2(2 n) batched steps (Hillis-Steele)
            C = np.concatenate([C[:d], C[:-d] @ C[d:]])
            d *= 2
        return C

    def _chain(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (2 n + 5, 3) and tip rotation of joint bendings b (2, n, 2)."""
        g = self.robot.geometry
        n = b.shape[1]
        C = self._frames(b)
        z = C[:, :, 2]  # tangent after each joint
        h1, h2 = self._h
        # Tangent and length of each straight piece between consecutive nodes.
        dirs = np.concatenate([[[0.0, 0.0, 1.0]], z[:n - 1], z[n - 1:n], z[n - 1:n], z[n - 1:n],
                               z[n:2 * n - 1], z[2 * n - 1:], z[2 * n - 1:]])
        lengths = np.concatenate([[0.5 * h1], np.full(n - 1, h1), [0.5 * h1, g.Lmid, 0.5 * h2],
                                  np.full(n - 1, h2), [0.5 * h2, g.Ltip]])
        nodes = np.empty((len(self._node_s), 3))
        nodes[0] = [0.0, 0.0, g.L0 + self.q_a[4]]
        nodes[1:] = nodes[0] + np.cumsum(dirs * lengths[:, None], axis=0)
        return nodes, C[-1]

    def _gravity_bending(self, b: np.ndarray) -> np.ndarray:
        """Joint bending by the weight of the distal vertebrae, tendon frame (2, n, 2)."""
        n = b.shape[1]
        C = self._frames(b)
        frames = np.concatenate([np.eye(3)[None], C[:-1]])  # frame before each joint
        nodes = self._chain(b)[0]
        joints = np.concatenate([nodes[1:n + 1], nodes[n + 3:2 * n + 3]])  # (2n, 3)
        weight = np.array([0.0, 0.0, -self._mass])
        # Moment at joint j of the joints distal to it: sum_i>j (p_i - p_j) x W.
        distal_sum = np.cumsum(joints[::-1], axis=0)[::-1]
        count = np.arange(2 * n, 0, -1)[:, None]
        arm = (distal_sum - joints * count)  # sum over i >= j, the i = j term is zero
        torque = np.cross(arm, weight)
        local = np.einsum("nji,nj->ni", frames, torque)  # R^T torque
        k = self._k.reshape(-1)
        uv = np.stack([local[:, 1], -local[:, 0]], axis=-1) / k[:, None]  # rotation (wx, wy) -> (u, v)
        uv = uv.reshape(2, n, 2)
        return np.einsum("jin,knj->kni", self._twist, uv)  # into the tendon frame: Rot(-tau)

    # ------------------------------------------------------------- readings
    @property
    def friction_state(self) -> np.ndarray:
        """Mobilised friction lambda of each segment's tendons, (2,): +1 loading, -1 unloading."""
        return self._lambda.copy()

    def encoders(self) -> np.ndarray:
        """True encoder values (the actuator positions), (5,), mm."""
        return self.q_a.copy()

    def backbone(self, s: ArrayLike) -> np.ndarray:
        """True body points at arc lengths s (m,) from the start of segment 1, (m, 3), mm."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.robot.total_length)
        idx = np.clip(np.searchsorted(self._node_s, s, side="right") - 1, 0, len(self._node_s) - 2)
        s0, s1 = self._node_s[idx], self._node_s[idx + 1]
        frac = np.where(s1 > s0, (s - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)
        return self._nodes[idx] + frac[:, None] * (self._nodes[idx + 1] - self._nodes[idx])

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True tip position (3,) mm and unit tip direction (3,)."""
        return self._nodes[-1].copy(), self._R_tip[:, 2].copy()


def _rotations(b: np.ndarray) -> np.ndarray:
    """Rotation matrices of bending vectors b (..., 2): about (-v, u, 0) by |b|."""
    return arc(b[..., 0], b[..., 1], 1.0)[1]
