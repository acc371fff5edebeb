"""Obstacle motion: a displacement of an obstacle's pose over the run's time.

An obstacle of a scene file may carry a ``motion`` table (``[obstacle.motion]``): its offset
from the position the file gives, in mm, as a function of time t in s with t = 0 at the start of
a run (the first motion command). Three kinds, in :data:`MOTIONS`:

``type = "linear"``
    ``velocity = [vx, vy, vz]`` mm/s from ``start_s`` (default 0) to ``stop_s`` (default: never
    stops), still before and after.
``type = "waypoints"``
    ``times_s = [t0, t1, ...]`` (increasing, s) and ``offsets = [[dx, dy, dz], ...]`` (mm), one
    per time: linear between them, held at the first before ``t0`` and at the last after the end.
``type = "periodic"``
    ``amplitude = [ax, ay, az]`` mm, ``period_s`` and ``phase_deg`` (default 0):
    ``offset(t) = amplitude sin(2 pi t / period_s + phase)``, as breathing moves tissue.

Motion only translates: the shape and its rotation stay. :meth:`Motion.box` bounds the offset
over a time interval exactly (the smallest axis-aligned box holding every offset in it), which
is what a certificate of a motion among moving obstacles needs.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.ranges import scalars
from ..io.toml import FileTable, as_table, check_no_unknown, take_number, take_text, take_vector
from ..registry import Registry

__all__ = ["Motion", "LinearMotion", "WaypointMotion", "PeriodicMotion", "MOTIONS", "motion_from_dict"]

_RANGES = scalars("scene [[obstacle]] motion")


def _vector3(value: ArrayLike, what: str) -> np.ndarray:
    out = np.array(value, dtype=float)
    if out.shape != (3,) or not np.all(np.isfinite(out)):
        raise InputError(f"{what} must be 3 finite numbers, got {value!r}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Motion(abc.ABC):
    """Base of the motions: an offset (mm) of an obstacle's position as a function of time (s).

    A new kind is a frozen dataclass subclass registered in :data:`MOTIONS` under its ``kind``,
    implementing :meth:`offset`, :meth:`box`, :meth:`from_table` and :meth:`table_fields`.
    """

    kind: ClassVar[str] = "motion"

    @abc.abstractmethod
    def offset(self, t: ArrayLike) -> np.ndarray:
        """Offset at times ``t`` (...,) s, shape (..., 3) mm."""

    @abc.abstractmethod
    def box(self, t0: ArrayLike, t1: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest offset (..., 3) mm over each interval [t0, t1] (...,) s (t0 <= t1)."""

    @classmethod
    @abc.abstractmethod
    def from_table(cls, table: FileTable, where: str) -> Motion:
        """The motion of a ``[obstacle.motion]`` table; ConfigError naming ``where`` and the field."""

    @abc.abstractmethod
    def table_fields(self) -> dict[str, object]:
        """The table's own fields (without ``type``), to write it back."""

    def to_dict(self) -> dict[str, object]:
        """The ``[obstacle.motion]`` table of this motion."""
        return {"type": self.kind, **self.table_fields()}

    def max_speed(self) -> float:
        """Largest speed of the offset over all time, mm/s (a bound a tracker's prediction may use)."""
        return float("inf")


def _check(table: FileTable, where: str, fields: set[str]) -> None:
    check_no_unknown(table, {"type"} | fields, where)


def _polyline_box(times: np.ndarray, points: np.ndarray, t0: np.ndarray, t1: np.ndarray,
                  at: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Box of a piecewise-linear offset (``points`` (n, 3) at ``times`` (n,)) over [t0, t1]: its
    values at the ends (``at``, (..., 2, 3)) and at the knots inside."""
    ends = np.asarray(at, dtype=float)
    lo, hi = ends.min(axis=-2), ends.max(axis=-2)
    inside = (times >= t0[..., None]) & (times <= t1[..., None])  # (..., n)
    if inside.any():
        big = np.where(inside[..., None], points, np.inf).min(axis=-2)
        small = np.where(inside[..., None], points, -np.inf).max(axis=-2)
        lo, hi = np.minimum(lo, big), np.maximum(hi, small)
    return lo, hi


@dataclass(frozen=True)
class LinearMotion(Motion):
    """Constant ``velocity`` (3,) mm/s from ``start_s`` to ``stop_s`` (inf: never stops), else still."""

    velocity: np.ndarray
    start_s: float = 0.0
    stop_s: float = math.inf
    kind: ClassVar[str] = "linear"

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", _vector3(self.velocity, "velocity"))
        if not (math.isfinite(self.start_s) and self.start_s >= 0 and self.stop_s > self.start_s):
            raise InputError(f"linear motion needs 0 <= start_s < stop_s, got start_s={self.start_s!r}, "
                             f"stop_s={self.stop_s!r}")

    def offset(self, t: ArrayLike) -> np.ndarray:
        moving = np.clip(np.asarray(t, dtype=float) - self.start_s, 0.0, self.stop_s - self.start_s)
        return moving[..., None] * self.velocity

    def box(self, t0: ArrayLike, t1: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.offset(t0), self.offset(t1)  # a straight segment: its ends bound it
        return np.minimum(a, b), np.maximum(a, b)

    def max_speed(self) -> float:
        return float(np.linalg.norm(self.velocity))

    @classmethod
    def from_table(cls, table: FileTable, where: str) -> LinearMotion:
        _check(table, where, {"velocity", "start_s", "stop_s"})
        if "velocity" not in table:
            raise ConfigError(f"{where}: a linear motion needs velocity = [vx, vy, vz] (mm/s)")
        velocity = take_vector(table, "velocity", where, 3, _RANGES["velocity"])
        start = take_number(table, "start_s", where, _RANGES["start_s"], default=0.0)
        stop = take_number(table, "stop_s", where, _RANGES["stop_s"], default=math.inf)
        if stop <= start:
            raise ConfigError(f"{where}: stop_s ({stop:g} s) must be after start_s ({start:g} s)")
        return cls(np.array(velocity), start, stop)

    def table_fields(self) -> dict[str, object]:
        out: dict[str, object] = {"velocity": [float(v) for v in self.velocity],
                                  "start_s": float(self.start_s)}
        if math.isfinite(self.stop_s):
            out["stop_s"] = float(self.stop_s)
        return out


@dataclass(frozen=True)
class WaypointMotion(Motion):
    """Offsets (n, 3) mm at increasing ``times`` (n,) s: linear between, held outside."""

    times: np.ndarray
    offsets: np.ndarray
    kind: ClassVar[str] = "waypoints"

    def __post_init__(self) -> None:
        times = np.array(self.times, dtype=float).reshape(-1)
        offsets = np.array(self.offsets, dtype=float)
        if offsets.shape != (len(times), 3) or not len(times):
            raise InputError(f"waypoints need one offset [dx, dy, dz] per time, got {len(times)} times "
                             f"and offsets of shape {offsets.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(offsets)) and np.all(np.diff(times) > 0)):
            raise InputError("waypoint times_s must be finite and increasing, offsets finite")
        for name, a in (("times", times), ("offsets", offsets)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def offset(self, t: ArrayLike) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.times, self.offsets[:, i]) for i in range(3)], axis=-1)

    def box(self, t0: ArrayLike, t1: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        t0, t1 = np.asarray(t0, dtype=float), np.asarray(t1, dtype=float)
        ends = np.stack([self.offset(t0), self.offset(t1)], -2)
        return _polyline_box(self.times, self.offsets, t0, t1, ends)

    def max_speed(self) -> float:
        if len(self.times) < 2:
            return 0.0
        return float((np.linalg.norm(np.diff(self.offsets, axis=0), axis=1) / np.diff(self.times)).max())

    @classmethod
    def from_table(cls, table: FileTable, where: str) -> WaypointMotion:
        _check(table, where, {"times_s", "offsets"})
        for key in ("times_s", "offsets"):
            if not isinstance(table.get(key), list) or not table[key]:
                raise ConfigError(f"{where}: a waypoints motion needs {key} = [...] (a non-empty list)")
        times_raw = table["times_s"]
        offsets_raw = table["offsets"]
        assert isinstance(times_raw, list) and isinstance(offsets_raw, list)
        times = take_vector(table, "times_s", where, len(times_raw), _RANGES["times_s"])
        if len(offsets_raw) != len(times):
            raise ConfigError(f"{where}: offsets has {len(offsets_raw)} entries, times_s {len(times)}: "
                              "give one offset [dx, dy, dz] per time")
        offsets = [take_vector({f"offsets[{i}]": row}, f"offsets[{i}]", where, 3, _RANGES["offsets"])
                   for i, row in enumerate(offsets_raw)]
        if any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ConfigError(f"{where}: times_s must be increasing, got {times}")
        return cls(np.array(times), np.array(offsets))

    def table_fields(self) -> dict[str, object]:
        return {"times_s": [float(t) for t in self.times],
                "offsets": [[float(x) for x in r] for r in self.offsets]}


@dataclass(frozen=True)
class PeriodicMotion(Motion):
    """``amplitude sin(2 pi t / period_s + phase_deg)``: amplitude (3,) mm, period s, phase degrees."""

    amplitude: np.ndarray
    period_s: float
    phase_deg: float = 0.0
    kind: ClassVar[str] = "periodic"
    _omega: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _vector3(self.amplitude, "amplitude"))
        if not (math.isfinite(self.period_s) and self.period_s > 0 and math.isfinite(self.phase_deg)):
            raise InputError(f"periodic motion needs period_s > 0 and a finite phase_deg, got "
                             f"{self.period_s!r}, {self.phase_deg!r}")
        object.__setattr__(self, "_omega", 2.0 * math.pi / self.period_s)

    def _angle(self, t: ArrayLike) -> np.ndarray:
        return self._omega * np.asarray(t, dtype=float) + math.radians(self.phase_deg)

    def offset(self, t: ArrayLike) -> np.ndarray:
        return np.sin(self._angle(t))[..., None] * self.amplitude

    def box(self, t0: ArrayLike, t1: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        a0, a1 = self._angle(t0), self._angle(t1)
        s0, s1 = np.sin(a0), np.sin(a1)
        lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
        # sin reaches +1 at pi/2 + 2 pi n and -1 at 3 pi/2 + 2 pi n: inside the interval, they bound it.
        peak = np.floor((a1 - 0.5 * np.pi) / (2 * np.pi)) * 2 * np.pi + 0.5 * np.pi >= a0
        trough = np.floor((a1 - 1.5 * np.pi) / (2 * np.pi)) * 2 * np.pi + 1.5 * np.pi >= a0
        hi, lo = np.where(peak, 1.0, hi), np.where(trough, -1.0, lo)
        ends = np.stack([lo[..., None] * self.amplitude, hi[..., None] * self.amplitude], axis=-2)
        return ends.min(axis=-2), ends.max(axis=-2)

    def max_speed(self) -> float:
        return float(self._omega * np.linalg.norm(self.amplitude))

    @classmethod
    def from_table(cls, table: FileTable, where: str) -> PeriodicMotion:
        _check(table, where, {"amplitude", "period_s", "phase_deg"})
        for key in ("amplitude", "period_s"):
            if key not in table:
                raise ConfigError(f"{where}: a periodic motion needs {key}")
        amplitude = take_vector(table, "amplitude", where, 3, _RANGES["amplitude"])
        return cls(np.array(amplitude), take_number(table, "period_s", where, _RANGES["period_s"]),
                   take_number(table, "phase_deg", where, _RANGES["phase_deg"], default=0.0))

    def table_fields(self) -> dict[str, object]:
        return {"amplitude": [float(a) for a in self.amplitude], "period_s": float(self.period_s),
                "phase_deg": float(self.phase_deg)}


#: Motion kinds by their ``type``: ``MOTIONS.add("spline", SplineMotion)`` makes ``type = "spline"`` load.
MOTIONS: Registry[type[Motion]] = Registry("obstacle motion")
for _kind in (LinearMotion, WaypointMotion, PeriodicMotion):
    MOTIONS.add(_kind.kind, _kind)
del _kind


def motion_from_dict(raw: object, where: str) -> Motion:
    """An ``[obstacle.motion]`` table as a :class:`Motion`; ConfigError naming ``where`` and the field."""
    table = as_table(raw, where)
    kind = take_text(table, "type", where)
    if kind not in MOTIONS:
        raise ConfigError(f"{where}: type must be one of {', '.join(map(repr, MOTIONS))}, got {kind!r}")
    try:
        return MOTIONS[kind].from_table(table, where)
    except ConfigError:
        raise
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None
