"""What a campaign runs: scenes, method configurations, seeds, and the key that names each run.

A run is one ``plan(robot, scene, method, rng=seed, **options)``. Its key is
a SHA-256 over the scene's content hash, the robot's content hash, the
method, its options and the seed: the same run has the same key on every
machine and in every campaign, which is what ``--resume`` looks up. Robot
and scene travel inside the :class:`RunSpec` as their TOML structures (by
value), so a worker on another machine needs neither file.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError, GenerationError
from ..io.ranges import GENERATED_MAX
from ..model.robot import Robot
from ..world.scene import BUILTIN_SCENES, Scene, load_scene

__all__ = ["MethodConfig", "RunSpec", "parse_methods", "parse_scenes", "content_hash", "build_runs"]

#: The methods whose options are checked before a campaign starts (their presets list them all).
_EVOLUTION_METHODS = ("code", "de")


def content_hash(data: Mapping[str, object]) -> str:
    """SHA-256 (hex) of a TOML/JSON structure, independent of key order; its ``name`` is left out.

    Two scene files with the same obstacles, clearance and endpoints are the
    same scene whatever they are called.
    """
    body = {k: v for k, v in data.items() if k not in ("name", "description")}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(frozen=True)
class MethodConfig:
    """One planner configuration: a registered method and its options.

    ``name`` is how the campaign writes it (``"code:preset=paper"``), the
    name of its row in ``plannerConfigs``.
    """

    method: str
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return ":".join([self.method, *(f"{k}={_format_value(v)}" for k, v in sorted(self.options.items()))])

    @property
    def settings(self) -> str:
        """The options as canonical JSON (``plannerConfigs.settings``)."""
        return json.dumps(self.options, sort_keys=True)

    @property
    def full_search(self) -> bool:
        """Whether this is the paper's one full search (CoDE or DE, ``preset=paper``, no budget of its own).

        A campaign's time budget does not cut it: the paper preset is there to
        reproduce the paper's searches, all ``maxiter`` generations of them.
        """
        return (self.method in _EVOLUTION_METHODS and self.options.get("preset") == "paper"
                and self.options.get("time_budget_s") is None)


def _format_value(value: Any) -> str:
    return "none" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


def _parse_value(text: str) -> Any:
    """``KEY=VALUE``'s value: int, float, true/false, none, or the text itself."""
    low = text.lower()
    if low in ("none", "null"):
        return None
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _check_options(method: str, options: dict[str, Any], item: str) -> None:
    """ConfigError for an option the evolutionary methods do not have, or an unknown preset.

    The OMPL methods' options are passed through as given: their planners
    take planner-specific settings, and a wrong one fails its runs with the
    method's own error (recorded in the database).
    """
    if method not in _EVOLUTION_METHODS:
        return
    from ..planning.planner import PRESETS, PlannerSettings

    preset = options.get("preset", "default")
    if preset not in PRESETS:
        raise ConfigError(f"--methods {item!r}: unknown preset {preset!r} (valid: {', '.join(PRESETS)})")
    valid = sorted((set(PlannerSettings.options()) | {"preset"}) - {"weights"})
    for key in options:
        if key not in valid:
            raise ConfigError(f"--methods {item!r}: {method} has no option {key!r} "
                              f"(valid: {', '.join(valid)})")


def parse_methods(text: str) -> list[MethodConfig]:
    """``"code,de:preset=paper,code:preset=paper:maxiter=50"`` -> method configurations.

    Items are separated by commas; each is a method name of
    :data:`~tdcr_planner.planning.planner.METHODS` followed by ``:KEY=VALUE``
    options (keywords of that method, e.g. ``preset``, ``maxiter``,
    ``key_frames``). ConfigError for an unknown method, a malformed option,
    an option the method does not have, or a configuration given twice.
    """
    from ..planning.planner import METHODS

    out: list[MethodConfig] = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            raise ConfigError(f"--methods {text!r}: empty method name")
        name, *pairs = item.split(":")
        if name not in METHODS:
            raise ConfigError(f"--methods: unknown method {name!r} (valid: {', '.join(METHODS.names())})")
        options: dict[str, Any] = {}
        for pair in pairs:
            key, sep, value = pair.partition("=")
            if not sep or not key or not value:
                raise ConfigError(f"--methods {item!r}: options are KEY=VALUE, got {pair!r}")
            options[key.replace("-", "_")] = _parse_value(value)
        _check_options(name, options, item)
        config = MethodConfig(name, options)
        if config in out:
            raise ConfigError(f"--methods: {config.name!r} is given twice")
        out.append(config)
    return out


def parse_scenes(items: list[str], robot: Robot) -> list[Scene]:
    """``--scenes`` values -> scenes, in order: folders (every ``*.toml``, sorted), files, built-in names
    (``case1``..), and ``generated:FAMILY:COUNT[:SEED]`` (:func:`.generator.generate_scenes`
    for ``robot``; SEED default 0).

    ConfigError for a missing path, an empty folder, a bad generated spec or a
    scene file that does not load (nothing is planned before every scene is read).
    """
    scenes: list[Scene] = []
    for item in items:
        if item.startswith("generated:"):
            scenes += _generated(item, robot)
            continue
        path = Path(item)
        if path.is_dir():
            files = sorted(path.glob("*.toml"))
            if not files:
                raise ConfigError(f"--scenes {item}: the folder holds no *.toml scene file")
            scenes += [Scene.from_toml(f) for f in files]
        elif path.is_file() or item in BUILTIN_SCENES:
            scenes.append(load_scene(item))
        else:
            raise ConfigError(f"--scenes {item}: no such file or folder (or built-in scene: "
                              f"{', '.join(BUILTIN_SCENES)}; or generated:FAMILY:COUNT[:SEED])")
    if not scenes:
        raise ConfigError("--scenes: no scene given")
    return scenes


def _generated(item: str, robot: Robot) -> list[Scene]:
    from .generator import FAMILIES, generate_scenes

    parts = item.split(":")[1:]
    try:
        family, count, seed = parts[0], int(parts[1]), int(parts[2]) if len(parts) == 3 else 0
        if len(parts) not in (2, 3):
            raise ValueError
    except (ValueError, IndexError):
        raise ConfigError(f"--scenes {item!r}: expected generated:FAMILY:COUNT[:SEED] "
                          "(COUNT and SEED integers)") from None
    if family not in FAMILIES:
        raise ConfigError(f"--scenes {item!r}: unknown family {family!r} (valid: {', '.join(FAMILIES)})")
    if not 1 <= count <= GENERATED_MAX:
        raise ConfigError(f"--scenes {item!r}: COUNT must be in 1..{GENERATED_MAX}, got {count}")
    try:
        return generate_scenes(robot, family, count, rng=seed)
    except GenerationError as exc:  # this robot cannot take the family
        raise ConfigError(f"--scenes {item!r}: {exc}") from None


@dataclass(frozen=True)
class RunSpec:
    """One run, everything a worker needs, by value.

    Attributes
    ----------
    robot, scene : dict
        TOML structures (:meth:`Robot.to_dict`, :meth:`Scene.to_dict`).
    method : MethodConfig
    seed : int
    time_budget_s : float or None
        The campaign's time budget, s: passed to the method as ``time_budget_s``
        (None: the method's default), but for the paper's full search
        (:attr:`MethodConfig.full_search`), which it does not cut.
    """

    robot: dict[str, Any]
    scene: dict[str, Any]
    method: MethodConfig
    seed: int
    time_budget_s: float | None = None

    @property
    def scene_hash(self) -> str:
        return content_hash(self.scene)

    @property
    def robot_hash(self) -> str:
        return content_hash(self.robot)

    @property
    def options(self) -> dict[str, Any]:
        """The keywords of ``plan()``: the method's options and the campaign's time budget (not for the
        paper's full search, whose runs and keys are then the same whatever the budget)."""
        cut = self.time_budget_s is not None and not self.method.full_search
        budget = {"time_budget_s": self.time_budget_s} if cut else {}
        return {**self.method.options, **budget}

    @property
    def key(self) -> str:
        """SHA-256 (hex) of scene hash, robot hash, method, options (with the time budget) and seed."""
        body = {"scene": self.scene_hash, "robot": self.robot_hash, "method": self.method.method,
                "options": self.options, "seed": self.seed}
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def build_runs(robot: Robot, scenes: list[Scene], methods: list[MethodConfig], runs: int,
               time_budget_s: float | None = None, seed: int = 0) -> list[RunSpec]:
    """Every (scene, method, seed) run, seeds ``seed .. seed + runs - 1``, scene-major order.

    ConfigError for ``runs`` < 1 or a time budget that is not a finite number > 0.
    """
    if runs < 1:
        raise ConfigError(f"--runs must be >= 1, got {runs}")
    if time_budget_s is not None and not 0 < time_budget_s < float("inf"):
        raise ConfigError(f"--time-budget must be a finite number > 0 s, got {time_budget_s}")
    robot_data = robot.to_dict()
    return [RunSpec(robot_data, scene.to_dict(), m, seed + r, time_budget_s)
            for scene in scenes for m in methods for r in range(runs)]
