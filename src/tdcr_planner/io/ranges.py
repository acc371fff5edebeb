"""Physical ranges of every numeric file field and command-line flag, in one table per file section.

A value outside its range is not of a robot, a scene or a plan (a 1e308 mass overflows the
simulation to NaN, 1e9 vertebrae or iterations never finish), so readers refuse it with a
:class:`~tdcr_planner.errors.ConfigError` naming the file, the key and the range, through
:func:`tdcr_planner.io.toml.take_number` and :func:`~tdcr_planner.io.toml.take_vector`; command-line
flags through :func:`flag`. ``docs/RANGES.md`` is :func:`markdown` of these tables (a test keeps
them equal). Bounds are generous: the largest robot or scene anyone builds, not the default's.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from .files import MESH_FILE_MAX, TEXT_FILE_MAX

__all__ = ["Range", "FILE_RANGES", "FLAG_RANGES", "CONFIGURATION", "CYLINDER_LENGTH", "POSITION", "MUTATION",
           "MARKER_ARC_LENGTH",
           "VECTOR_FLAG_RANGES", "describe", "scalars",
           "element", "flag", "markdown"]


@dataclass(frozen=True)
class Range:
    """``lo <= value <= hi`` in ``unit`` (``lo_open``, ``hi_open``: strictly); ``integer`` for counts."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    integer: bool = False
    hi_open: bool = False

    def __str__(self) -> str:
        text = f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.integer:
            text = f"an integer in {text}"
        return f"{text} {self.unit}".rstrip()

    def outside(self, values: ArrayLike) -> np.ndarray:
        """Which of ``values`` (any shape) are not in the range (NaN and infinities never are)."""
        v = np.asarray(values, dtype=float)
        with np.errstate(invalid="ignore"):
            above = v > self.lo if self.lo_open else v >= self.lo
            ok = above & (v < self.hi if self.hi_open else v <= self.hi)
            if self.integer:
                ok &= v == np.round(v)
        return ~ok

    def problem(self, value: float) -> str | None:
        """Why ``value`` is not in the range (None when it is)."""
        try:
            value = float(value)
        except OverflowError:  # an integer beyond any float (TOML and JSON allow them)
            return "is out of range"
        if not math.isfinite(value):
            return "is not a finite number"
        if not self.outside(np.array(value)):
            return None
        in_bounds = not replace(self, integer=False).outside(np.array(value))
        return "is not an integer" if in_bounds else "is out of range"


_WORLD = 1e5  # mm: positions anywhere within 100 m of the base
_LENGTH = 1e4  # mm: a robot part up to 10 m
_TURN = 2 * math.pi
POSITION = Range(-_WORLD, _WORLD, "mm")
_POSITION = POSITION
_ACTUATION = Range(-_LENGTH, _LENGTH, "mm")
#: The configuration (theta1, phi1, theta2, phi2, z_T), column by column.
CONFIGURATION = (Range(-_TURN, _TURN, "rad"), Range(-_TURN, _TURN, "rad"), Range(-_TURN, _TURN, "rad"),
                 Range(-_TURN, _TURN, "rad"), Range(-_LENGTH, _LENGTH, "mm"))
_FITNESS = Range(0, 1e12)

#: Ranges by file section and key; a vector's range holds for each of its elements (a tuple:
#: one range per column).
FILE_RANGES: dict[str, dict[str, Range | tuple[Range, ...]]] = {
    "robot [geometry]": {
        "base_length": Range(0, _LENGTH, "mm"), "segment1_length": Range(0, _LENGTH, "mm", lo_open=True),
        "link_length": Range(0, _LENGTH, "mm"), "segment2_length": Range(0, _LENGTH, "mm", lo_open=True),
        "tip_length": Range(0, _LENGTH, "mm"), "outer_diameter": Range(0, 1000, "mm", lo_open=True),
        "tendon_radius": Range(0, 500, "mm", lo_open=True),
    },
    "robot [limits]": {
        "bend_max": Range(0, math.pi, "rad", lo_open=True), "z_min": Range(-_LENGTH, _LENGTH, "mm"),
        "z_max": Range(-_LENGTH, _LENGTH, "mm"), "tendon_rate_max": Range(0, 1e4, "mm/s", lo_open=True),
        "translation_rate_max": Range(0, 1e4, "mm/s", lo_open=True),
    },
    "robot [plant] (friction)": {
        "vertebrae_per_segment": Range(0, 500, lo_open=True, integer=True),
        "joint_stiffness": Range(0, 1e6, "N mm/rad", lo_open=True),
        "stiffness_spread": Range(0, 0.5, hi_open=True),
        "friction_coefficient": Range(0, 2),
        "wrap_per_vertebra": Range(0, 1, "rad"),
        "friction_travel_mm": Range(0, 100, "mm", lo_open=True),
        "tendon_stiffness": Range(0, 1e9, "N", lo_open=True),
        "twist": Range(0, 3.2, "rad"),
        "vertebra_mass_g": Range(0, 1e4, "g"),
        "iterations": Range(0, 100, lo_open=True, integer=True),
    },
    "robot [plant] (cosserat)": {
        "bending_stiffness": Range(0, 1e12, "N mm^2", lo_open=True),
        "torsional_stiffness": Range(0, 1e12, "N mm^2", lo_open=True),
        "tendon_stiffness": Range(0, 1e9, "N", lo_open=True),
        "pretension": Range(0, 1e4, "N"),
        "friction_coefficient": Range(0, 2),
        "routing_wrap_per_mm": Range(0, 1, "rad/mm"),
        "routing_helix_per_mm": Range(-1, 1, "rad/mm"),  # either handedness
        "friction_travel_mm": Range(0, 100, "mm", lo_open=True),
        "mass_per_length_g": Range(0, 1e3, "g/mm"),
        "tolerance": Range(0, 1e-2, lo_open=True),
    },
    "scene": {
        "clearance": Range(0, 1000, "mm"), "start": _POSITION, "goal": _POSITION,
        "start_configuration": CONFIGURATION, "certificate_motion": CONFIGURATION,
    },
    "scene [[obstacle]]": {
        "center": _POSITION, "position": _POSITION, "radius": Range(0, _WORLD, "mm", lo_open=True),
        "size": Range(0, 2 * _WORLD, "mm", lo_open=True), "length": Range(0, 2 * _WORLD, "mm"),
        "rotation": Range(-1, 1), "rpy_deg": Range(-360, 360, "deg"),
        "scale": Range(0, 1e4, lo_open=True),
    },
    "scene [[obstacle]] motion": {
        "velocity": Range(-1e4, 1e4, "mm/s"), "start_s": Range(0, 1e6, "s"),
        "stop_s": Range(0, 1e6, "s", lo_open=True), "times_s": Range(0, 1e6, "s"),
        "offsets": Range(-_WORLD, _WORLD, "mm"), "amplitude": Range(-_WORLD, _WORLD, "mm"),
        "period_s": Range(0, 1e6, "s", lo_open=True), "phase_deg": Range(-360, 360, "deg"),
    },
    "plan": {
        "seed": Range(0, 2**63 - 1, integer=True), "key_frames": CONFIGURATION,
        "configurations": CONFIGURATION, "actuations": _ACTUATION, "tip_path": _POSITION,
        "mid_path": _POSITION, "history": _FITNESS,
    },
    "plan metrics": {
        "fitness": _FITNESS, "tip_path_length_mm": Range(0, 1e7, "mm"),
        "curvature_std": Range(0, 1e6, "1/mm"),
        "min_clearance_mm": Range(-_WORLD, _WORLD, "mm"), "goal_error_mm": Range(0, _WORLD, "mm"),
        "time_s": Range(0, 1e7, "s"), "evaluations": Range(0, 1e15, integer=True), "kappa": Range(0, 1e12),
    },
}
# The cylinder's length must be > 0 (a capsule's may be 0: a sphere).
CYLINDER_LENGTH = Range(0, 2 * _WORLD, "mm", lo_open=True)

_SEED = Range(0, 2**63 - 1, integer=True)
#: Ranges of the numeric command-line flags (``"command --flag"`` where one command's differs).
FLAG_RANGES: dict[str, Range] = {
    "--seed": _SEED, "--runs": Range(1, 1e6, integer=True), "--workers": Range(1, 1024, integer=True),
    "--time-budget": Range(0, 86400, "s", lo_open=True),
    "--run-timeout": Range(0, 86400 * 7, "s", lo_open=True),
    "--max-frames": Range(2, 1e5, integer=True), "--fps": Range(1, 1000, integer=True),
    "estimate --points": Range(1, 1000, integer=True), "fk --points": Range(0, 1e5, integer=True),
    "--iterations": Range(1, 1e6, integer=True), "--popsize": Range(4, 1e5, integer=True),
    "--recombination": Range(0, 1), "--key-frames": Range(3, 1e3, integer=True),
    "--rate": Range(0, 1000, "Hz", lo_open=True), "--speed": Range(0, 1, lo_open=True),
    "--tip-speed": Range(0, 1e4, "mm/s", lo_open=True), "--max-speed": Range(0, 1e4, "mm/s", lo_open=True),
    "--hold": Range(0, 3600, "s"),
    "--k-obs": Range(0, 1e6), "--tracking-filter-s": Range(0, 60, "s"),
    "--port": Range(0, 65535, integer=True),
    "--watchdog-s": Range(0, 60, "s", lo_open=True), "--loss": Range(0, 1, hi_open=True),
    "--latency-ms": Range(0, 1e4, "ms"), "--jitter-ms": Range(0, 1e4, "ms"),
    "--max-seconds": Range(0, 1e7, "s", lo_open=True), "--count": Range(1, 1e6, integer=True),
    "--obstacles": Range(0, 1e4, integer=True), "--clearance": Range(0, 1000, "mm"),
    "--tol-mm": Range(0, 1e3, "mm", lo_open=True),
    "--confidence": Range(0.5, 1, lo_open=True, hi_open=True), "--settle-s": Range(0, 60, "s"),
    "--settle-max-s": Range(0, 60, "s"),
    "--recover-s": Range(0, 600, "s", lo_open=True),
    "--tracker-latency-ms": Range(0, 10000, "ms"), "--tracker-noise-mm": Range(0, 1000, "mm"),
    "--mocap-latency-ms": Range(0, 10000, "ms"), "--mocap-registration-mm": Range(0, 100, "mm"),
    "--replan-ms": Range(0, 60000, "ms", lo_open=True),
    "--replan-timeout-s": Range(0, 3600, "s", lo_open=True),
}


def describe(allowed: Range | tuple[Range, ...]) -> str:
    """A range, or a vector's ranges column by column, as text."""
    return ", ".join(map(str, allowed)) if isinstance(allowed, tuple) else str(allowed)


def scalars(section: str) -> dict[str, Range]:
    """The ranges of the single numbers of a file section (its vectors left out)."""
    return {k: v for k, v in FILE_RANGES[section].items() if isinstance(v, Range)}


def element(section: str, key: str) -> Range:
    """The range of a vector field all of whose elements share one."""
    allowed = FILE_RANGES[section][key]
    if not isinstance(allowed, Range):
        raise KeyError(f"{section} {key} has one range per column")
    return allowed


#: The differential weight F of DE (scipy's bound).
MUTATION = Range(0, 2, lo_open=True)
#: A body marker's arc length from the start of segment 1; at most the robot's total length too
#: (checked against the robot, :func:`tdcr_planner.estimation.calibration.parse_arc_lengths`).
MARKER_ARC_LENGTH = Range(0, _LENGTH, "mm", lo_open=True)
#: Ranges of the flags that take comma-separated numbers (each element; a configuration's by column).
VECTOR_FLAG_RANGES: dict[str, Range | tuple[Range, ...]] = {
    "--q": CONFIGURATION, "--to": _ACTUATION, "--tip": POSITION, "--mid": POSITION, "--start": POSITION,
    "--goal": POSITION,
    "--mutation": MUTATION,
    "--markers": MARKER_ARC_LENGTH, "--marker-arc-lengths": MARKER_ARC_LENGTH,
}


def flag(name: str, command: str | None = None) -> Callable[[str], float]:
    """The argparse ``type`` of the numeric flag ``name`` (of ``command`` where its range differs):
    the number (an int for a count; ``1e9`` is read as one) or an error naming the range."""
    allowed = FLAG_RANGES.get(f"{command} {name}", FLAG_RANGES.get(name))
    if allowed is None:
        raise KeyError(f"{name} has no range in FLAG_RANGES")
    rng = allowed

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number (allowed: {rng})") from None
        why = rng.problem(value)
        if why is not None:
            raise argparse.ArgumentTypeError(f"{text} {why} (allowed: {rng})")
        return int(value) if rng.integer else value

    return convert


#: Most scenes one ``--scenes generated:FAMILY:COUNT`` item makes (each is built and planned).
GENERATED_MAX = 100_000
#: Most lattice nodes a signed-distance grid may have (12 bytes each, and 24 per node of the largest
#: obstacle's block while it is built): obstacles spread far beyond any robot's reach are refused,
#: not a MemoryError or gigabytes of swap.
GRID_NODES_MAX = 2**25

#: Most obstacles a scene may have (each is an exact-distance query per body point and a shape in
#: the collision checker: far more than any robot's workspace holds would run for minutes).
OBSTACLES_MAX = 10_000
#: Most triangles one mesh obstacle may have (the clearance checks query every one).
MESH_TRIANGLES_MAX = 200_000

#: Largest input file read, bytes, by kind (``docs/RANGES.md`` states them).
FILE_SIZE_MAX = {"TOML or JSON (robot, scene, plan, run description, shape model)": TEXT_FILE_MAX,
                 "mesh (STL, OBJ, PLY)": MESH_FILE_MAX}


def markdown() -> str:
    """``docs/RANGES.md``: every range, a table per file section, then the flags."""
    lines = ["# Physical ranges of file fields and command-line flags", "",
             "Generated from `tdcr_planner.io.ranges` (a test keeps this file equal to it). A value outside "
             "its range, NaN or infinity is refused with an error naming the file, the key and the range "
             "(exit 2). A vector's range holds for each element; a configuration's for each column (theta1, "
             "phi1, theta2, phi2, z_T). Plan-file metrics may be `null` (undefined); the plan's `info` and "
             "`certificate` are records of how it was made, read by nothing, and carry no ranges; its "
             "`hashes` are checked against its robot and scene.", ""]
    for section, table in FILE_RANGES.items():
        lines += [f"## {section}", "", "| key | allowed |", "|---|---|"]
        for key, allowed in table.items():
            lines.append(f"| `{key}` | {describe(allowed)} |")
        lines.append("")
    lines += ["A cylinder's `length` is in " + str(CYLINDER_LENGTH) + " (a capsule's may be 0).", "",
              "## Command-line flags", "", "| flag | allowed |", "|---|---|"]
    lines += [f"| `{name}` | {allowed} |" for name, allowed in FLAG_RANGES.items()]
    lines += [f"| `{name}` (each number) | {describe(allowed)} |"
              for name, allowed in VECTOR_FLAG_RANGES.items()]
    lines += ["", "## Input files", "",
              "Every file read (robot, scene, plan, key, run description, mesh) must be a regular file "
              "(not a folder, FIFO or device); a larger one is refused without being read, and a number "
              f"written with more than {sys.get_int_max_str_digits()} digits is refused.", "",
              "| file | largest |", "|---|---|"]
    lines += [f"| {what} | {size >> 20} MiB |" for what, size in FILE_SIZE_MAX.items()]
    lines += ["", "## Sizes", "",
              f"- `--scenes generated:FAMILY:COUNT[:SEED]`: COUNT at most {GENERATED_MAX}.",
              f"- A scene: at most {OBSTACLES_MAX} obstacles; a mesh obstacle: at most "
              f"{MESH_TRIANGLES_MAX} triangles.",
              f"- The signed-distance grid of a scene's non-spherical obstacles: at most {GRID_NODES_MAX} "
              "nodes (their bounding box widened by 12 mm, at 2 mm spacing: about 640 mm a side); "
              "obstacles spread wider are refused."]
    return "\n".join(lines) + "\n"
