"""The robot: geometry and limits of a two-segment TDCR, its file format and kinematics.

File format (``format = "tdcr-robot"``, ``version = 1``), every length in mm::

    [geometry]  base_length, segment1_length, link_length, segment2_length,
                tip_length, outer_diameter, tendon_radius
    [limits]    bend_max (rad), z_min, z_max, tendon_rate_max (mm/s),
                translation_rate_max (mm/s)
    [plant]     optional; parameters of the simulated friction robot, kept as given
                for the simulator (:mod:`tdcr_planner.sim`, which checks them;
                :func:`tdcr_planner.load_robot` checks them with the file)

The default robot is inferred from the paper (``docs/method.md``, section 1) and
reaches both of its test points.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.ranges import scalars
from ..io.toml import (
    FileTable,
    check_header,
    check_no_unknown,
    load_toml,
    take_number,
    take_table,
    toml_value,
)
from . import kinematics as kin
from .ik import IKResult, inverse

__all__ = ["Robot", "PAPER_START", "PAPER_GOAL"]

#: The paper's start tip test point P_ST, mm (shape (3,)).
PAPER_START = np.array([48.5, 65.0, 292.8])
#: The paper's goal tip test point P_ED, mm (shape (3,)).
PAPER_GOAL = np.array([98.5, 81.2, 232.0])

_GEOMETRY = scalars("robot [geometry]")
_LIMITS = scalars("robot [limits]")
_GEOMETRY_KEYS = tuple(_GEOMETRY)
_LIMIT_KEYS = tuple(_LIMITS)


@dataclass(frozen=True)
class Robot:
    """Geometry (mm) and limits of a two-segment TDCR.

    Configurations are ``q = (theta1, phi1, theta2, phi2, z_T)`` with shape
    ``(..., 5)``; actuations ``q_A = (q11, q12, q21, q22, z_T)`` in mm.
    """

    base_length: float = 140.0
    segment1_length: float = 75.0
    link_length: float = 10.0
    segment2_length: float = 75.0
    tip_length: float = 5.0
    outer_diameter: float = 12.0
    tendon_radius: float = 5.0
    bend_max: float = math.pi / 2
    z_min: float = 0.0
    z_max: float = 60.0
    tendon_rate_max: float = 20.0
    translation_rate_max: float = 20.0
    plant: dict[str, Any] = field(default_factory=dict, compare=False)
    source: str = field(default="<default>", compare=False)

    def __post_init__(self) -> None:
        for section, table in (("[geometry]", _GEOMETRY), ("[limits]", _LIMITS)):
            for key, allowed in table.items():
                take_number({key: getattr(self, key)}, key, f"{self.source} {section}", allowed)
        if self.z_max < self.z_min:
            raise ConfigError(f"{self.source} [limits]: z_max = {self.z_max:g} is below "
                              f"z_min = {self.z_min:g}")

    # ------------------------------------------------------------------ files
    @classmethod
    def default(cls) -> Robot:
        """The paper-like default robot (``docs/method.md``, section 1)."""
        return cls()

    @classmethod
    def from_toml(cls, path: str | Path) -> Robot:
        """Load a ``tdcr-robot`` TOML file; invalid content raises ConfigError naming the key."""
        return cls.from_dict(load_toml(path), where=str(path))

    @classmethod
    def from_dict(cls, data: FileTable, where: str = "<robot>") -> Robot:
        """Build a robot from the parsed TOML structure (same checks as :meth:`from_toml`)."""
        check_header(data, "tdcr-robot", 1, where)
        check_no_unknown(data, {"format", "version", "geometry", "limits", "plant"}, where)
        geo, lim = take_table(data, "geometry", where), take_table(data, "limits", where)
        check_no_unknown(geo, set(_GEOMETRY_KEYS), f"{where} [geometry]")
        check_no_unknown(lim, set(_LIMIT_KEYS), f"{where} [limits]")
        values: dict[str, Any] = {}
        for section, given, ranges in (("[geometry]", geo, _GEOMETRY), ("[limits]", lim, _LIMITS)):
            for key, allowed in ranges.items():
                values[key] = take_number(given, key, f"{where} {section}", allowed)
        plant = take_table(data, "plant", where, required=False)
        # The robot model does not read [plant]: it belongs to the simulator, which checks it
        # (tdcr_planner.load_robot checks it with the rest of the file).
        return cls(**values, plant=dict(plant), source=where)

    def to_dict(self) -> dict[str, object]:
        """The robot as the TOML structure (what plan files store under ``robot``)."""
        values = asdict(self)
        out: dict[str, Any] = {
            "format": "tdcr-robot",
            "version": 1,
            "geometry": {k: values[k] for k in _GEOMETRY_KEYS},
            "limits": {k: values[k] for k in _LIMIT_KEYS},
        }
        if self.plant:
            out["plant"] = dict(self.plant)
        return out

    def to_toml(self) -> str:
        """The robot as TOML text, readable by :meth:`from_toml`."""
        lines = ['format = "tdcr-robot"', "version = 1"]
        for name, table in self.to_dict().items():
            if isinstance(table, dict):
                lines.append(f"\n[{name}]")
                lines.extend(f"{k} = {toml_value(v)}" for k, v in table.items())
        return "\n".join(lines) + "\n"

    # -------------------------------------------------------------- geometry
    @property
    def geometry(self) -> kin.Geometry:
        """The kinematic chain lengths used by :mod:`tdcr_planner.model.kinematics`."""
        return kin.Geometry(
            self.base_length, self.segment1_length, self.link_length,
            self.segment2_length, self.tip_length,
        )

    @property
    def total_length(self) -> float:
        """Manipulator length from the start of segment 1 to the tip end, mm."""
        return self.geometry.total_length

    @property
    def mid_arc_length(self) -> float:
        """Arc length of the mid position (centre of the rigid link), mm."""
        return self.geometry.mid_arc_length

    def backbone_arc_lengths(self, points_per_segment: int = 20) -> np.ndarray:
        """Arc lengths of :meth:`backbone` points, shape (2 n + 1,), mm.

        ``n`` points evenly over segment 1 (from its start), ``n`` evenly over
        segment 2 (from its start, after the link), then the tip end.
        """
        n = int(points_per_segment)
        if n < 2:
            raise InputError(f"points_per_segment must be >= 2, got {points_per_segment}")
        g = self.geometry
        return np.concatenate([
            np.linspace(0.0, g.L1, n),
            g.L1 + g.Lmid + np.linspace(0.0, g.L2, n),
            [g.total_length],
        ])

    # ------------------------------------------------------------ kinematics
    def body_points(self, q: ArrayLike, s: ArrayLike) -> np.ndarray:
        """Backbone points at arc lengths ``s`` (m,), mm; q (..., 5) -> (..., m, 3)."""
        return kin.body_points(self.geometry, kin.configuration_to_uv(q), s)

    def body_jacobian(self, q: ArrayLike, s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Points (..., m, 3) and ``d points / d q`` (..., m, 3, 5) at arc lengths s (m,)."""
        return kin.body_jacobian(self.geometry, q, s)

    def backbone(self, q: ArrayLike, points_per_segment: int = 20) -> np.ndarray:
        """Centreline from the start of segment 1 to the tip, (..., 2 n + 1, 3), mm.

        See :meth:`backbone_arc_lengths` for where the points lie.
        """
        return self.body_points(q, self.backbone_arc_lengths(points_per_segment))

    def tip_position(self, q: ArrayLike) -> np.ndarray:
        """Tip position f_wc(q) (eq. 2), (..., 5) -> (..., 3), mm."""
        return self.body_points(q, [self.total_length])[..., 0, :]

    def mid_position(self, q: ArrayLike) -> np.ndarray:
        """Mid position (eq. 5): centre of the rigid link, (..., 5) -> (..., 3), mm."""
        return self.body_points(q, [self.mid_arc_length])[..., 0, :]

    def tip_direction(self, q: ArrayLike) -> np.ndarray:
        """Unit tip direction R1 R2 z (eq. 6), (..., 5) -> (..., 3)."""
        return kin.tip_direction(kin.configuration_to_uv(q))

    def tip_rotation(self, q: ArrayLike) -> np.ndarray:
        """Tip frame orientation R1 R2, (..., 5) -> (..., 3, 3)."""
        return kin.tip_rotation(kin.configuration_to_uv(q))

    def tip_jacobian(self, q: ArrayLike) -> np.ndarray:
        """``d tip / d q``, (..., 5) -> (..., 3, 5); mm/rad and 1 for z_T."""
        return self.body_jacobian(q, [self.total_length])[1][..., 0, :, :]

    def mid_jacobian(self, q: ArrayLike) -> np.ndarray:
        """``d mid / d q``, (..., 5) -> (..., 3, 5)."""
        return self.body_jacobian(q, [self.mid_arc_length])[1][..., 0, :, :]

    # ------------------------------------------------------------- actuation
    def to_actuation(self, q: ArrayLike, coupled: bool = False) -> np.ndarray:
        """Configuration to tendon displacements (eq. 7), (..., 5) -> (..., 5), mm.

        ``q_k,i = -r theta_k cos(phi_k - beta_i)`` with ``beta = (0, pi/2)``:
        ``q_k1 = -r u_k``, ``q_k2 = -r v_k`` (the antagonistic partner of each
        tendon moves by the opposite amount). By default (``coupled=False``)
        segment-2 values are the segment-local displacements, the convention of
        plan files, run logs and the UDP protocol: the drive is assumed to
        compensate the routing of segment-2 tendons through segment 1. With
        ``coupled=True`` the segment-2 values are what a drive without that
        compensation must pull: segment 1's term is added (the segment-2
        tendons pass segment 1 at the same angles and radius).
        """
        qa = self._uv_to_actuation(kin.configuration_to_uv(q))
        if coupled:
            qa[..., 2:4] += qa[..., 0:2]
        return qa

    def _uv_to_actuation(self, w: ArrayLike) -> np.ndarray:
        """Bending vectors and z_T (..., 5) to decoupled actuation: q_k = -r (u_k, v_k)."""
        w = np.asarray(w, dtype=float)
        return np.concatenate([-self.tendon_radius * w[..., :4], w[..., 4:]], axis=-1)

    def _actuation_to_uv(self, q_a: ArrayLike, coupled: bool = False) -> np.ndarray:
        """Inverse of :meth:`_uv_to_actuation` (after removing segment 1's term when coupled)."""
        q_a = np.array(q_a, dtype=float)
        if coupled:
            q_a[..., 2:4] -= q_a[..., 0:2]
        return np.concatenate([-q_a[..., :4] / self.tendon_radius, q_a[..., 4:]], axis=-1)

    def to_configuration(self, q_a: ArrayLike, coupled: bool = False) -> np.ndarray:
        """Inverse of :meth:`to_actuation` (eq. 8-9); phi in [-pi, pi), phi = 0 when straight."""
        return kin.uv_to_configuration(self._actuation_to_uv(q_a, coupled))

    def actuation_jacobian(
        self, q_a: ArrayLike, s: ArrayLike, coupled: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Body points and ``d points / d q_A`` at arc lengths s (m,), for q_A (..., 5).

        Smooth through the straight configuration (no division by theta).

        Returns
        -------
        points : ndarray, shape (..., m, 3)
        J : ndarray, shape (..., m, 3, 5), mm/mm
        """
        pts, J = kin.body_jacobian_uv(self.geometry, self._actuation_to_uv(q_a, coupled), s)
        J[..., :4] *= -1.0 / self.tendon_radius
        if coupled:  # q21 = q21' + q11: d/dq11 of the decoupled value is -1 times d/dq21
            J[..., 0:2] -= J[..., 2:4]
        return pts, J

    def tip_jacobian_actuation(self, q_a: ArrayLike, coupled: bool = False) -> np.ndarray:
        """``d tip / d q_A``, (..., 5) -> (..., 3, 5)."""
        return self.actuation_jacobian(q_a, [self.total_length], coupled)[1][..., 0, :, :]

    def mid_jacobian_actuation(self, q_a: ArrayLike, coupled: bool = False) -> np.ndarray:
        """``d mid / d q_A``, (..., 5) -> (..., 3, 5)."""
        return self.actuation_jacobian(q_a, [self.mid_arc_length], coupled)[1][..., 0, :, :]

    # ---------------------------------------------------------------- limits
    @property
    def tendon_max(self) -> float:
        """Largest per-segment tendon displacement magnitude ``r * bend_max``, mm."""
        return self.tendon_radius * self.bend_max

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> np.ndarray:
        """Whether configurations respect theta in [0, bend_max] and z_T in [z_min, z_max]."""
        q = np.asarray(q, dtype=float)
        th = q[..., [0, 2]]
        return (
            np.all((th >= -tol) & (th <= self.bend_max + tol), axis=-1)
            & (q[..., 4] >= self.z_min - tol)
            & (q[..., 4] <= self.z_max + tol)
        )

    def clip_configuration(self, q: ArrayLike) -> np.ndarray:
        """Project configurations onto the limits (negative theta flips phi), phi wrapped."""
        w = kin.configuration_to_uv(q)
        return kin.uv_to_configuration(self.clip_uv(w))

    def clip_uv(self, w: ArrayLike) -> np.ndarray:
        """Project bending vectors (..., 5) onto the limits: ``|(u, v)| <= bend_max``, z in range."""
        w = np.array(w, dtype=float)
        for k in (0, 2):
            n = np.hypot(w[..., k], w[..., k + 1])
            scale = np.where(n > self.bend_max, self.bend_max / np.maximum(n, 1e-300), 1.0)
            w[..., k] *= scale
            w[..., k + 1] *= scale
        w[..., 4] = np.clip(w[..., 4], self.z_min, self.z_max)
        return w

    def clip_actuation(self, q_a: ArrayLike) -> np.ndarray:
        """Project decoupled actuations (..., 5) onto the actuation limits, mm."""
        return self._uv_to_actuation(self.clip_uv(self._actuation_to_uv(q_a)))

    @property
    def actuation_rate_max(self) -> np.ndarray:
        """Rate limits of ``q_A``, (5,), mm/s."""
        t, z = self.tendon_rate_max, self.translation_rate_max
        return np.array([t, t, t, t, z])

    # -------------------------------------------------------------- inverse
    def inverse(self, tip: ArrayLike, mid: ArrayLike | None = None, **options: Any) -> IKResult:
        """Inverse kinematics; see :func:`tdcr_planner.model.ik.inverse` (batched over (..., 3))."""
        return inverse(self, tip, mid, **options)

