"""Experiment logs in CSV, and offline shape estimation over them (``tdcr-planner estimate``).

An experiment log holds what a robot measured (encoders and tracked tip pose);
it is not the closed-loop run log of :mod:`tdcr_planner.control.runlog`.

Input contract: a header row naming at least the columns of :data:`LOG_COLUMNS`
(``t`` s; ``q11 q12 q21 q22 z_T`` encoder actuation, mm; ``tip_x tip_y tip_z``
mm; ``dir_x dir_y dir_z`` unit tip direction), in any order; other columns
are ignored. Six empty tip cells mean the tracker had no sample (a missing
measurement). UTF-8 with or without a BOM (or UTF-16 with one), any line
endings. A row with a bad time or encoder value is skipped; a row with
a bad tip pose (some cells empty, not a number, or a direction far from unit
length) is used as a missing measurement. Either way the problem is reported
with the row's line number and the run goes on.

Output (:func:`shapes_header`): per used row its input line, ``t``, the
filter's update status, ``psi`` and the estimated backbone at ``N`` arc
lengths ``s_i = i L / N`` (i = 1..N, L the manipulator length: the last is
the tip), ``p1_x .. pN_z``, then the constant-curvature backbone of the
encoders at the same arc lengths, ``cc1_x .. ccN_z`` (mm).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from .ukf import ShapeEstimator, tip_measurement

if TYPE_CHECKING:
    from ..robot import Robot

__all__ = ["LOG_COLUMNS", "LogRow", "LogProblem", "read_experiment_log", "write_experiment_log",
           "estimate_rows", "shapes_header", "observation_arc_lengths"]

LOG_COLUMNS = ("t", "q11", "q12", "q21", "q22", "z_T", "tip_x", "tip_y", "tip_z", "dir_x", "dir_y", "dir_z")


@dataclass(frozen=True)
class LogRow:
    """One usable row: its 1-based line number, time (s), encoders (5,) mm, tip pose (6,) or None."""

    line: int
    t: float
    encoders: np.ndarray
    z: np.ndarray | None


@dataclass(frozen=True)
class LogProblem:
    """A bad value: the line number and what was wrong (``skipped`` when the row was dropped)."""

    line: int
    message: str
    skipped: bool

    def __str__(self) -> str:
        what = "row skipped" if self.skipped else "used as a missing measurement"
        return f"line {self.line}: {self.message} ({what})"


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def _log_text(path: Path) -> str:
    """The file's text: UTF-8 with or without a BOM (or UTF-16 with one).

    Undecodable bytes become U+FFFD instead of refusing the file: the columns
    read are numbers, so such bytes only matter in a cell read, which is then
    reported with its line like any other bad value (a non-UTF-8 name of an
    ignored extra column costs nothing).
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc}") from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        return data.decode("utf-16", errors="replace")
    return data.decode("utf-8-sig", errors="replace")


def read_experiment_log(path: str | Path) -> tuple[list[LogRow], list[LogProblem]]:
    """Read an experiment log; ConfigError (naming the file) when it cannot be used at all.

    Returns the usable rows and the problems found, in line order. A row's line
    is the file line it starts on (a quoted cell may span lines). Rows may
    carry empty cells beyond the header (a trailing delimiter) and may lack
    cells of columns that are not read; a row that cannot be parsed as CSV
    is reported and skipped like any other bad row.
    """
    path = Path(path)
    reader = csv.reader(io.StringIO(_log_text(path), newline=""))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ConfigError(f"{path}: empty file (expected a header row)") from None
    except csv.Error as exc:
        raise ConfigError(f"{path}: line 1: not a CSV header row: {exc}") from None
    missing = [c for c in LOG_COLUMNS if c not in header]
    if missing:
        raise ConfigError(f"{path}: missing column(s) {', '.join(missing)} "
                          f"(required: {', '.join(LOG_COLUMNS)})")
    index = [header.index(c) for c in LOG_COLUMNS]
    rows: list[LogRow] = []
    problems: list[LogProblem] = []
    while True:
        line = reader.line_num + 1  # where the next record starts
        try:
            cells = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            problems.append(LogProblem(line, f"not valid CSV: {exc}", True))
            continue
        if not cells or all(not c.strip() for c in cells):
            continue
        row, problem = _parse_row(cells, index, len(header), line)
        if problem is not None:
            problems.append(problem)
        if row is not None:
            rows.append(row)
    return rows, problems


def _parse_row(
    cells: list[str], index: list[int], width: int, line: int
) -> tuple[LogRow | None, LogProblem | None]:
    # Extra cells may be empty (a trailing delimiter); missing ones only beyond the columns read.
    if (len(cells) > width and any(c.strip() for c in cells[width:])) or len(cells) <= max(index):
        return None, LogProblem(line, f"{len(cells)} cells, the header has {width}", True)
    values = [cells[i].strip() for i in index]
    head = []
    for name, text in zip(LOG_COLUMNS[:6], values[:6], strict=True):
        value = _number(text)
        if value is None:
            return None, LogProblem(line, f"{name} = {text!r} is not a finite number", True)
        head.append(value)
    tip = values[6:]
    if all(not c for c in tip):
        return LogRow(line, head[0], np.array(head[1:]), None), None
    z = []
    for name, text in zip(LOG_COLUMNS[6:], tip, strict=True):
        value = _number(text)
        if value is None:
            row = LogRow(line, head[0], np.array(head[1:]), None)
            return row, LogProblem(line, f"{name} = {text!r} is not a finite number", False)
        z.append(value)
    pose, why = tip_measurement(z[:3], z[3:])
    if pose is None:
        return LogRow(line, head[0], np.array(head[1:]), None), LogProblem(line, why, False)
    return LogRow(line, head[0], np.array(head[1:]), pose), None


def write_experiment_log(path: str | Path, t: ArrayLike, encoders: ArrayLike, tips: ArrayLike) -> Path:
    """Write an experiment log in the input contract.

    ``t`` (n,) s, ``encoders`` (n, 5) mm, ``tips`` (n, 6) tip position mm and
    unit direction, a row with a NaN for a missing sample (written as six
    empty cells). Times are printed to 4 decimals, the rest to 6.
    """
    from ..io import atomic_write_text

    lines = [",".join(LOG_COLUMNS)]
    arrays = (np.asarray(t, dtype=float), np.asarray(encoders, dtype=float), np.asarray(tips, dtype=float))
    for ti, enc, z in zip(*arrays, strict=True):
        tip_cells = [""] * 6 if not np.all(np.isfinite(z)) else [f"{v:.6f}" for v in z]
        lines.append(",".join([f"{ti:.4f}"] + [f"{v:.6f}" for v in enc] + tip_cells))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def observation_arc_lengths(robot: Robot, n_points: int) -> np.ndarray:
    """Arc lengths ``i L / n`` (i = 1..n) of the output points, (n,), mm."""
    if int(n_points) < 1:
        raise InputError(f"number of points must be >= 1, got {n_points}")
    return np.arange(1, int(n_points) + 1) * robot.total_length / int(n_points)


def shapes_header(n_points: int) -> list[str]:
    """Column names of the estimate output for n points."""
    cols = ["line", "t", "status", "eta1", "sigma1", "eta2", "sigma2"]
    for prefix in ("p", "cc"):
        cols += [f"{prefix}{i}_{a}" for i in range(1, n_points + 1) for a in "xyz"]
    return cols


def estimate_rows(robot: Robot, rows: Iterable[LogRow], n_points: int = 6,
                  estimator: ShapeEstimator | None = None) -> Iterator[list[int | float | str]]:
    """Run the shape UKF over log rows (one predict + update each) and yield output rows.

    Each yielded row follows :func:`shapes_header` (numbers as floats).
    """
    est = ShapeEstimator(robot) if estimator is None else estimator
    s = observation_arc_lengths(robot, n_points)
    for row in rows:
        est.predict()
        est.update(row.z, row.encoders)
        shape = est.backbone(s)
        cc = robot.body_points(robot.to_configuration(row.encoders), s)
        yield [row.line, row.t, est.last_update_status, *est.x, *shape.ravel(), *cc.ravel()]
