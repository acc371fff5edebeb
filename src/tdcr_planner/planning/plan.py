"""The plan file (``format = "tdcr-plan"``, ``version = 1``): one format for every method.

JSON fields: ``format``, ``version``, ``method``, ``seed``, ``robot`` (the
robot's TOML structure), ``scene`` (the scene's), ``key_frames`` (N x 5),
``configurations`` (M x 5 dense), ``actuations`` (M x 5), ``tip_path`` (M x 3),
``mid_path`` (M x 3), ``history`` (best fitness per generation), ``metrics``
{``fitness``, ``tip_path_length_mm``, ``curvature_std``, ``min_clearance_mm``,
``collision_free``, ``goal_error_mm``, ``time_s``, ``evaluations``, plus
``kappa``}, ``certificate`` (how ``min_clearance_mm`` and ``collision_free``
were certified: :meth:`Certificate.to_dict
<tdcr_planner.planning.certify.Certificate.to_dict>`; optional on reading,
files written before it have none) and ``info`` (method-specific details,
e.g. RRT*'s exact or approximate solution). Configurations in rad/mm,
actuations and paths in mm. ``hashes`` {``robot``, ``scene``}: the SHA-256
(:func:`~tdcr_planner.io.files.content_sha256`) of the two structures as
planned; a file whose robot or scene no longer matches is refused ("changed
after planning"). Files written before it have none and are read as they are.

``min_clearance_mm`` and ``collision_free`` are properties of the continuous
motion the controller executes (actuation interpolated linearly between the
dense configurations), certified by :func:`~tdcr_planner.planning.certify.certify`:
the clearance is a lower bound of the true one at every instant, not only at
the samples.

In Python the metrics are a :class:`PlanMetrics` (typed, frozen; also read
as a mapping, ``plan.metrics["min_clearance_mm"]``), written back field for
field.

A plan is usable (:attr:`Plan.ok`) when its motion is certified
collision-free, it ends within :data:`GOAL_TOLERANCE_MM` of the goal, and
the method that made it did not reject it; :attr:`Plan.failure_reason` says
why not. A method that checks its own result gives its :class:`Verdict`
(:attr:`Plan.verdict`), which the file keeps in ``info``: ``info["valid"]``
(false when the method rejects the plan) and ``info["invalid_reason"]`` (the
OMPL methods: "goal not reached (X mm)", IK continuation failed, certified
clearance below the required one).

A :class:`Plan` is frozen, its arrays read-only: change one with
:func:`dataclasses.replace`.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.files import content_sha256, read_json, write_json
from ..io.ranges import FILE_RANGES, Range, describe, element, scalars
from ..io.toml import FileTable, as_table, check_header, short_repr, take_number
from ..model.robot import Robot
from ..world.scene import Scene
from . import metrics as pm
from .certify import Certificate, certify

__all__ = ["Plan", "PlanMetrics", "Verdict", "plan_metrics", "GOAL_TOLERANCE_MM"]

#: Largest tip distance from the goal at which a plan counts as reaching it, mm.
GOAL_TOLERANCE_MM = 0.5

_REQUIRED = ("method", "seed", "robot", "scene", "key_frames", "configurations", "actuations",
             "tip_path", "mid_path", "history", "metrics")
#: The keys of ``info`` that hold the method's verdict in a plan file.
_VERDICT_KEYS = ("valid", "invalid_reason")
_METRICS = ("fitness", "tip_path_length_mm", "curvature_std", "min_clearance_mm", "collision_free",
            "goal_error_mm", "time_s", "evaluations")


@dataclass(frozen=True)
class PlanMetrics(Mapping[str, Any]):
    """The metrics every plan carries (the plan file's ``metrics`` object), lengths in mm.

    Also a read-only mapping of the JSON fields (``m["tip_path_length_mm"]``).

    Attributes
    ----------
    fitness : float
        The method's own cost of the plan (NaN or 0 for methods without one).
    tip_path_length_mm : float
        Length of the dense tip path.
    curvature_std : float
        Standard deviation gamma of the dense tip path's discrete curvature, 1/mm.
    min_clearance_mm : float
        Certified lower bound of the continuous motion's clearance (+inf without obstacles).
    collision_free : bool
        Certified: the clearance stays at or above the scene's and every configuration within limits.
    goal_error_mm : float
        Distance of the final tip to the scene's goal (NaN without a goal).
    time_s : float
        Planning time.
    evaluations : int
        Cost or validity evaluations the method made.
    kappa : float or None
        Path length times planning time (the paper's comprehensive index); None when the file has none.
    extra : Mapping
        Other fields of the file's ``metrics``, kept and written back unchanged.
    """

    fitness: float
    tip_path_length_mm: float
    curvature_std: float
    min_clearance_mm: float
    collision_free: bool
    goal_error_mm: float
    time_s: float
    evaluations: int
    kappa: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        """The JSON object of the plan file (``kappa`` only when known, then the extra fields)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("kappa", "extra")}
        if self.kappa is not None:
            out["kappa"] = self.kappa
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, raw: FileTable, where: str = "<metrics>") -> PlanMetrics:
        """Read a plan file's ``metrics`` (JSON nulls back as the inf/NaN they were written from).

        ConfigError naming the field when one is missing or has the wrong type.
        """
        missing = [k for k in _METRICS if k not in raw]
        if missing:
            raise ConfigError(f"{where}: metrics is missing {missing[0]!r}")
        values = _read_metrics(dict(raw), where)
        evaluations = values["evaluations"]
        if isinstance(evaluations, bool) or not isinstance(evaluations, int):
            raise ConfigError(f"{where}: metrics.evaluations must be an integer in "
                              f"{_METRIC_RANGES['evaluations']}, got {short_repr(evaluations)}")
        take_number(values, "evaluations", f"{where} metrics", _METRIC_RANGES["evaluations"])
        known = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in values.items() if k in known},
                   extra={k: v for k, v in values.items() if k not in known})

    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())


@dataclass(frozen=True)
class Verdict:
    """A planning method's own judgement of the plan it made (the OMPL methods give one).

    Attributes
    ----------
    valid : bool
        False when the method rejects its plan.
    reason : str
        Why it rejects it ("" when valid); plan files keep it as ``info["invalid_reason"]``.
    """

    valid: bool
    reason: str = ""


def plan_metrics(robot: Robot, scene: Scene, configurations: ArrayLike, *, fitness: float, time_s: float,
                 evaluations: int, goal: ArrayLike | None = None,
                 certificate: Certificate | None = None) -> PlanMetrics:
    """The metrics every plan carries, computed the same way for every method.

    ``collision_free`` and ``min_clearance_mm`` are those of ``certificate``
    (by default :func:`~tdcr_planner.planning.certify.certify` of the whole
    continuous motion), independent of the sampling the planner itself used.
    """
    q = np.asarray(configurations, dtype=float)
    tip = robot.tip_position(q)
    cert = certify(robot, scene, q) if certificate is None else certificate
    goal_tip = scene.goal if goal is None else np.asarray(goal, float)
    length = pm.path_length(tip)
    return PlanMetrics(
        fitness=float(fitness), tip_path_length_mm=length, curvature_std=pm.curvature_std(tip),
        min_clearance_mm=float(cert.min_clearance_mm), collision_free=bool(cert.collision_free),
        goal_error_mm=float(np.linalg.norm(tip[-1] - goal_tip)) if goal_tip is not None else float("nan"),
        time_s=float(time_s), evaluations=int(evaluations), kappa=pm.kappa(length, time_s))


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned motion, as stored in a plan file; frozen, its arrays read-only.

    Attributes
    ----------
    method : str
    seed : int or None
    robot : Robot
    scene : Scene
    key_frames : ndarray, shape (N, 5)
    configurations : ndarray, shape (M, 5)
    metrics : PlanMetrics
    history : ndarray, shape (G,)
        Best fitness per generation (empty for methods without generations).
    info : dict
        Method-specific details, free-form (what the file's ``info`` holds
        besides the verdict).
    certificate : Certificate or None
        How the metrics' clearance was certified; None for a file written
        before certification (:meth:`certify` makes one).
    verdict : Verdict or None
        The method's own judgement of the plan; None when the method gives
        none (CoDE and DE: the shared checks of :attr:`failure_reason` are theirs).
    """

    method: str
    seed: int | None
    robot: Robot
    scene: Scene
    key_frames: np.ndarray
    configurations: np.ndarray
    metrics: PlanMetrics
    history: np.ndarray = field(default_factory=lambda: np.zeros(0))
    info: dict[str, Any] = field(default_factory=dict)
    certificate: Certificate | None = None
    verdict: Verdict | None = None

    def __post_init__(self) -> None:
        for name in ("key_frames", "configurations", "history"):
            array = np.array(getattr(self, name), dtype=float)
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        object.__setattr__(self, "info", dict(self.info))
        held = [key for key in _VERDICT_KEYS if key in self.info]
        if held:  # one place for the verdict: two could disagree
            raise InputError(f"info[{held[0]!r}] is the plan's verdict: give it as "
                             "Plan(verdict=Verdict(...))")

    @classmethod
    def build(cls, method: str, seed: int | None, robot: Robot, scene: Scene, key_frames: ArrayLike,
              configurations: ArrayLike, *, fitness: float, time_s: float, evaluations: int,
              history: ArrayLike = (), info: Mapping[str, Any] | None = None,
              certificate: Certificate | None = None, verdict: Verdict | None = None) -> Plan:
        """A plan with its metrics computed by :func:`plan_metrics` (certified unless given)."""
        q = np.asarray(configurations, dtype=float)
        cert = certify(robot, scene, q) if certificate is None else certificate
        metrics = plan_metrics(robot, scene, q, fitness=fitness, time_s=time_s, evaluations=evaluations,
                               certificate=cert)
        return cls(method=method, seed=seed, robot=robot, scene=scene,
                   key_frames=np.asarray(key_frames, float),
                   configurations=q, history=np.asarray(history, float), metrics=metrics,
                   info=dict(info or {}), certificate=cert, verdict=verdict)

    def certify(self, scene: Scene | None = None, **options: Any) -> Certificate:
        """Certify this plan's continuous motion against ``scene`` (default: its own at t = 0), anew.

        Options of :func:`~tdcr_planner.planning.certify.certify`. What ``run``
        does before it moves: a plan file is not trusted for its own claim. A
        scene whose obstacles move is taken where they are at t = 0
        (:meth:`Scene.at`), what :func:`~tdcr_planner.planning.planner.plan` planned for.
        """
        return certify(self.robot, self.scene.at(0.0) if scene is None else scene, self.configurations,
                       **options)

    @property
    def ok(self) -> bool:
        """Certified collision-free, ends at the goal, and not rejected by its method.

        The one test of a usable plan (:attr:`failure_reason` says why not).
        """
        return self.failure_reason is None

    @property
    def failure_reason(self) -> str | None:
        """Why the plan is not :attr:`ok`; None when it is.

        The planning method's own reason when it rejected the plan (it checked
        everything it names); otherwise what the shared checks found.
        """
        if self.verdict is not None and not self.verdict.valid:
            return self.verdict.reason or "rejected by the planning method"
        m = self.metrics
        reasons = []
        if self.certificate is None:
            reasons.append("not certified (a plan file written before certification: use Plan.certify())")
        elif not m.collision_free:
            within = self.certificate.within_limits
            reasons.append("a configuration is outside the robot's limits" if not within else
                           f"certified clearance {m.min_clearance_mm:.3f} mm is below the required "
                           f"{self.scene.clearance:g} mm")
        if not m.goal_error_mm <= GOAL_TOLERANCE_MM:  # NaN (no goal) is not reaching it either
            reasons.append(f"goal not reached ({m.goal_error_mm:.2f} mm from the goal, tolerance "
                           f"{GOAL_TOLERANCE_MM:g} mm)")
        return "; ".join(reasons) or None

    @property
    def actuations(self) -> np.ndarray:
        """Dense actuation sequence (M, 5), mm."""
        return self.robot.to_actuation(self.configurations)

    @property
    def tip_path(self) -> np.ndarray:
        """Dense tip positions (M, 3), mm."""
        return self.robot.tip_position(self.configurations)

    @property
    def mid_path(self) -> np.ndarray:
        """Dense mid positions (M, 3), mm."""
        return self.robot.mid_position(self.configurations)

    def to_dict(self) -> dict[str, object]:
        """The JSON structure of the plan file."""
        return {
            "format": "tdcr-plan", "version": 1, "method": self.method, "seed": self.seed,
            "robot": self.robot.to_dict(), "scene": self.scene.to_dict(),
            "key_frames": self.key_frames, "configurations": self.configurations,
            "actuations": self.actuations, "tip_path": self.tip_path, "mid_path": self.mid_path,
            "history": self.history, "metrics": self.metrics.to_dict(), "info": self._file_info(),
            **({} if self.certificate is None else {"certificate": self.certificate.to_dict()}),
            "hashes": {"robot": content_sha256(self.robot.to_dict()),
                       "scene": content_sha256(self.scene.to_dict())},
        }

    def _file_info(self) -> dict[str, Any]:
        """The file's ``info``: :attr:`info`, then the verdict (where the methods always wrote it)."""
        if self.verdict is None:
            return self.info
        return {**self.info, "valid": self.verdict.valid, "invalid_reason": self.verdict.reason}

    def save(self, path: str | Path) -> Path:
        """Write the plan file atomically (temporary file and rename)."""
        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        """Read a plan file; ConfigError naming the field when it is invalid."""
        path = Path(path)
        where = str(path)
        data = read_json(path, "JSON plan file")
        return cls.from_dict(data, where)

    @classmethod
    def from_dict(cls, data: FileTable, where: str = "<plan>") -> Plan:
        """Build a plan from its JSON structure (the dense arrays are checked, not recomputed)."""
        check_header(data, "tdcr-plan", 1, where)
        for key in _REQUIRED:
            if key not in data:
                raise ConfigError(f"{where}: missing field {key!r}")
        robot = Robot.from_dict(as_table(data["robot"], f"{where} robot"), f"{where} robot")
        scene = Scene.from_dict(as_table(data["scene"], f"{where} scene"), f"{where} scene")
        _check_hashes(data.get("hashes"), robot, scene, where)
        arrays = {}
        for key, width in (("key_frames", 5), ("configurations", 5), ("actuations", 5),
                           ("tip_path", 3), ("mid_path", 3)):
            _only_numbers(data[key], key, where)
            try:
                a = np.asarray(data[key], dtype=float)
            except (TypeError, ValueError):
                raise ConfigError(f"{where}: {key} must be a list of rows of numbers") from None
            except OverflowError:  # JSON integers have no bound
                raise ConfigError(f"{where}: {key} holds a number beyond any float "
                                  f"(allowed: {describe(FILE_RANGES['plan'][key])})") from None
            if a.ndim != 2 or a.shape[1] != width or len(a) == 0:
                raise ConfigError(f"{where}: {key} must be a non-empty N x {width} array of numbers, "
                                  f"got shape {a.shape}")
            _check_array(a, key, where, FILE_RANGES["plan"][key])
            arrays[key] = a
        m = len(arrays["configurations"])
        for key in ("actuations", "tip_path", "mid_path"):
            if len(arrays[key]) != m:
                raise ConfigError(f"{where}: {key} has {len(arrays[key])} rows, configurations has {m}")
        q = arrays["configurations"]
        for key, derived in (("actuations", robot.to_actuation(q)), ("tip_path", robot.tip_position(q)),
                             ("mid_path", robot.mid_position(q))):
            worst = float(np.max(np.abs(arrays[key] - derived)))
            if worst > 1e-3:
                raise ConfigError(f"{where}: {key} disagrees with configurations by {worst:.3g} mm "
                                  "(recompute it from the configurations)")
        if not isinstance(data["metrics"], dict):
            raise ConfigError(f"{where}: metrics must be an object")
        metrics = PlanMetrics.from_dict(data["metrics"], where)
        if not isinstance(data["method"], str) or not data["method"]:
            raise ConfigError(f"{where}: method must be a non-empty string, got {data['method']!r}")
        info = data.get("info", {})
        if info is None:
            info = {}
        if not isinstance(info, dict):
            raise ConfigError(f"{where}: info must be an object, got {type(info).__name__}")
        info, verdict = _take_verdict(info, where)
        try:
            history = np.asarray(data["history"] or [], float)
        except (TypeError, ValueError):
            history = None
        except OverflowError:
            raise ConfigError(f"{where}: history holds a number beyond any float "
                              f"(allowed: {element('plan', 'history')})") from None
        if history is None or history.ndim != 1:
            raise ConfigError(f"{where}: history must be a list of numbers (best fitness per generation)")
        _check_array(history, "history", where, FILE_RANGES["plan"]["history"])
        seed = data["seed"]
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ConfigError(f"{where}: seed must be an integer in {element('plan', 'seed')} or null, "
                              f"got {short_repr(seed)}")
        if seed is not None:
            take_number(data, "seed", where, element("plan", "seed"))
        certificate = data.get("certificate")
        if certificate is not None and not isinstance(certificate, dict):
            raise ConfigError(f"{where}: certificate must be an object, got {type(certificate).__name__}")
        return cls(method=str(data["method"]), seed=seed, robot=robot, scene=scene,
                   key_frames=arrays["key_frames"], configurations=q, history=history, metrics=metrics,
                   info=info, verdict=verdict,
                   certificate=None if certificate is None else Certificate.from_dict(certificate, where))


#: Values a metric written as JSON null (JSON has no inf or NaN) stands for: the minimum clearance
#: of a scene without obstacles is +inf; any other undefined number (a goal error without a goal,
#: kappa of a zero-time plan) is NaN.
_NULL_METRIC = {"min_clearance_mm": float("inf")}
_NUMBER_METRICS = ("fitness", "tip_path_length_mm", "curvature_std", "min_clearance_mm", "goal_error_mm",
                   "time_s", "kappa")


_METRIC_RANGES = scalars("plan metrics")


def _take_verdict(info: dict[str, Any], where: str) -> tuple[dict[str, Any], Verdict | None]:
    """A plan file's ``info`` without the verdict, and the verdict (None when it holds none)."""
    rest = {k: v for k, v in info.items() if k not in _VERDICT_KEYS}
    if "valid" not in info:
        if "invalid_reason" in info:
            raise ConfigError(f"{where}: info.invalid_reason is given without info.valid")
        return rest, None
    valid, reason = info["valid"], info.get("invalid_reason", "")
    if not isinstance(valid, bool):
        raise ConfigError(f"{where}: info.valid must be true or false, got {short_repr(valid)}")
    if not isinstance(reason, str):
        raise ConfigError(f"{where}: info.invalid_reason must be a string, got {short_repr(reason)}")
    return rest, Verdict(valid, reason)


def _check_hashes(hashes: object, robot: Robot, scene: Scene, where: str) -> None:
    """ConfigError when the file's robot or scene is not the one it was planned with (its ``hashes``)."""
    if hashes is None:
        return  # written before plans recorded them
    if not isinstance(hashes, dict) or set(hashes) != {"robot", "scene"}:
        raise ConfigError(f"{where}: hashes must be an object with the keys robot and scene")
    for key, now in (("robot", content_sha256(robot.to_dict())), ("scene", content_sha256(scene.to_dict()))):
        if hashes[key] != now:
            raise ConfigError(f"{where}: the plan's {key} changed after planning (its SHA-256 {now[:16]}... "
                              f"is not hashes.{key}, {short_repr(hashes[key])}): plan again for it")


def _only_numbers(value: object, key: str, where: str) -> None:
    """ConfigError unless ``value`` is a list of lists of JSON numbers (numpy would parse strings)."""
    if not isinstance(value, list):
        raise ConfigError(f"{where}: {key} must be a list of rows of numbers, got {type(value).__name__}")
    for i, row in enumerate(value):
        items = row if isinstance(row, list) else [row]
        for item in items:
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise ConfigError(f"{where}: {key}[{i}] must hold numbers only, got {short_repr(item)}")


def _check_array(a: np.ndarray, key: str, where: str, allowed: Range | tuple[Range, ...]) -> None:
    """ConfigError naming the first element of ``a`` (n,) or (n, k) outside ``allowed`` (one range,
    or one per column)."""
    rows = a if a.ndim == 2 else a[:, None]
    ranges = allowed if isinstance(allowed, tuple) else (allowed,) * rows.shape[1]
    for j, r in enumerate(ranges):
        bad = r.outside(rows[:, j])
        if bad.any():
            i = int(np.argmax(bad))
            at = f"{key}[{i}][{j}]" if a.ndim == 2 else f"{key}[{i}]"
            raise ConfigError(f"{where}: {at} = {rows[i, j]:g} {r.problem(rows[i, j])} (allowed: {r})")


def _read_metrics(raw: dict, where: str) -> dict[str, Any]:
    """The metrics of a plan file with JSON nulls back as the inf/NaN they were written from."""
    metrics = dict(raw)
    for key in _NUMBER_METRICS:
        if key not in metrics:
            continue
        value = metrics[key]
        if value is None:
            metrics[key] = _NULL_METRIC.get(key, float("nan"))
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: metrics.{key} must be a number in {_METRIC_RANGES[key]} or null, "
                              f"got {short_repr(value)}")
        else:
            metrics[key] = take_number(metrics, key, f"{where} metrics", _METRIC_RANGES[key])
    if not isinstance(metrics["collision_free"], bool):
        raise ConfigError(f"{where}: metrics.collision_free must be true or false, "
                          f"got {metrics['collision_free']!r}")
    return metrics
