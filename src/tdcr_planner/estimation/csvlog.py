"""Experiment logs in CSV, and offline shape estimation over them (``tdcr-planner estimate``).

An experiment log holds what a robot measured (encoders and tracked tip pose);
it is not the closed-loop run log of :mod:`tdcr_planner.control.runlog`.

Input contract: a header row naming at least the columns of :data:`LOG_COLUMNS`
(``t`` s; ``q11 q12 q21 q22 z_T`` encoder actuation, mm; ``tip_x tip_y tip_z``
mm; ``dir_x dir_y dir_z`` unit tip direction), in any order; other columns
are ignored. Six empty tip cells mean the tracker had no sample (a missing
measurement). UTF-8 with or without a BOM (or UTF-16 with one), any line
endings. A row with a bad time or encoder value (not a finite number, beyond
:data:`~tdcr_planner.plausibility.ABSURD_MM`, or, given the robot, outside its
actuation limits by more than :data:`~tdcr_planner.plausibility.ACTUATION_TOL_MM`)
is skipped; a row with a bad tip pose (some cells empty, not a number, beyond
the robot's reach, or a direction far from unit length) is used as a missing
measurement. Either way the problem is reported with the row's line number and
the run goes on. The file is read as a stream (:func:`iter_experiment_log`), so
its size does not matter.

Output (:func:`shapes_header`): per used row its input line, ``t``, the
filter's update status, the shape parameters (``psi`` = ``eta1 sigma1 eta2
sigma2`` of the paper's model; the twelve ``beta`` of a calibrated model,
:mod:`.cubic_model`) and the estimated backbone at ``N`` arc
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
from typing import IO, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..plausibility import ABSURD_MM, ACTUATION_TOL_MM, actuation_excess, reachable
from .ukf import ShapeEstimator, tip_measurement

if TYPE_CHECKING:
    from ..robot import Robot

__all__ = ["LOG_COLUMNS", "LogRow", "LogProblem", "read_experiment_log", "iter_experiment_log",
           "write_experiment_log", "estimate_rows", "shapes_header", "observation_arc_lengths",
           "marker_columns"]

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


def _number(name: str, text: str) -> tuple[float | None, str]:
    """The cell's value, or None and why not (a length beyond ABSURD_MM is no robot's; a clock
    time ``t`` may be large, 1.7e9 s)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        return None, f"{name} = {text!r} is not a finite number"
    if name != "t" and abs(value) > ABSURD_MM:
        return None, f"{name} = {text!r} is absurd (beyond {ABSURD_MM:g} mm)"
    return value, ""


def _log_text(raw: IO[bytes]) -> io.TextIOWrapper:
    """The file's text, as a stream: UTF-8 with or without a BOM (or UTF-16 with one).

    Undecodable bytes become U+FFFD instead of refusing the file: the columns
    read are numbers, so such bytes only matter in a cell read, which is then
    reported with its line like any other bad value (a non-UTF-8 name of an
    ignored extra column costs nothing).
    """
    buffered = raw if hasattr(raw, "peek") else io.BufferedReader(raw)  # type: ignore[type-var]
    utf16 = buffered.peek(2)[:2] in (b"\xff\xfe", b"\xfe\xff")
    return io.TextIOWrapper(buffered, encoding="utf-16" if utf16 else "utf-8-sig", errors="replace",
                            newline="")


def read_experiment_log(path: str | Path,
                        robot: Robot | None = None) -> tuple[list[LogRow], list[LogProblem]]:
    """Read a whole experiment log: the usable rows and the problems found, in line order.

    See :func:`iter_experiment_log` (which this collects).
    """
    path = Path(path)
    try:
        fh = path.open("rb")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc}") from None
    rows: list[LogRow] = []
    problems: list[LogProblem] = []
    with fh:
        for item in iter_experiment_log(fh, str(path), robot):
            if isinstance(item, LogProblem):
                problems.append(item)
            else:
                rows.append(item)
    return rows, problems


def iter_experiment_log(raw: IO[bytes], name: str = "<log>",
                        robot: Robot | None = None) -> Iterator[LogRow | LogProblem]:
    """Read an experiment log from the binary stream ``raw``, one row (or problem) at a time.

    ConfigError (naming the file ``name``) when it cannot be used at all: empty, or without
    the columns read. A row's line is the file line it starts on (a quoted cell may span
    lines). Rows may carry empty cells beyond the header (a trailing delimiter) and may lack
    cells of columns that are not read; a row that cannot be parsed as CSV is reported and
    skipped like any other bad row. With ``robot``, encoders outside its actuation limits
    and tips beyond its reach are bad values too.
    """
    path = name
    reader = csv.reader(_log_text(raw))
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
    while True:
        line = reader.line_num + 1  # where the next record starts
        try:
            cells = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            yield LogProblem(line, f"not valid CSV: {exc}", True)
            continue
        if not cells or all(not c.strip() for c in cells):
            continue
        row, problem = _parse_row(cells, index, len(header), line, robot)
        if problem is not None:
            yield problem
        if row is not None:
            yield row


def _parse_row(
    cells: list[str], index: list[int], width: int, line: int, robot: Robot | None
) -> tuple[LogRow | None, LogProblem | None]:
    # Extra cells may be empty (a trailing delimiter); missing ones only beyond the columns read.
    if (len(cells) > width and any(c.strip() for c in cells[width:])) or len(cells) <= max(index):
        return None, LogProblem(line, f"{len(cells)} cells, the header has {width}", True)
    values = [cells[i].strip() for i in index]
    head = []
    for name, text in zip(LOG_COLUMNS[:6], values[:6], strict=True):
        value, why = _number(name, text)
        if value is None:
            return None, LogProblem(line, why, True)
        head.append(value)
    encoders = np.array(head[1:])
    if robot is not None:
        off = actuation_excess(robot, encoders)
        k = int(np.argmax(off))
        if off[k] > ACTUATION_TOL_MM:
            return None, LogProblem(line, f"{LOG_COLUMNS[k + 1]} = {encoders[k]:g} is {off[k]:.3g} mm "
                                          "outside the robot's actuation limits", True)
    tip = values[6:]
    if all(not c for c in tip):
        return LogRow(line, head[0], encoders, None), None
    z = []
    for name, text in zip(LOG_COLUMNS[6:], tip, strict=True):
        value, why = _number(name, text)
        if value is None:
            return LogRow(line, head[0], encoders, None), LogProblem(line, why, False)
        z.append(value)
    if robot is not None and not reachable(robot, z[:3]):
        return LogRow(line, head[0], encoders, None), LogProblem(
            line, f"tip position {z[:3]} mm is beyond the robot's reach", False)
    pose, why = tip_measurement(z[:3], z[3:])
    if pose is None:
        return LogRow(line, head[0], encoders, None), LogProblem(line, why, False)
    return LogRow(line, head[0], encoders, pose), None


def write_experiment_log(path: str | Path, t: ArrayLike, encoders: ArrayLike, tips: ArrayLike,
                         markers: ArrayLike | None = None) -> Path:
    """Write an experiment log in the input contract.

    ``t`` (n,) s, ``encoders`` (n, 5) mm, ``tips`` (n, 6) tip position mm and
    unit direction, a row with a NaN for a missing sample (written as six
    empty cells). ``markers`` (n, K, 3) mm adds the calibration log's marker
    columns ``m1_x .. mK_z`` (:mod:`.calibration`; NaN: not seen, three empty
    cells). Times are printed to 4 decimals, the rest to 6.
    """
    from ..io import atomic_write_text

    tip_array = np.asarray(tips, dtype=float)
    # Cell groups that are empty together when one of them is NaN: the tip pose, then each marker.
    groups: list[list[np.ndarray]] = [[tip] for tip in tip_array]
    header = list(LOG_COLUMNS)
    if markers is not None:
        m = np.asarray(markers, dtype=float)
        header += marker_columns(m.shape[1])
        for g, row_markers in zip(groups, m, strict=True):
            g.extend(row_markers)
    lines = [",".join(header)]
    times, enc_array = np.asarray(t, dtype=float), np.asarray(encoders, dtype=float)
    for ti, enc, row in zip(times, enc_array, groups, strict=True):
        cells = [f"{ti:.4f}"] + [f"{v:.6f}" for v in enc]
        for part in row:
            cells += [""] * len(part) if not np.all(np.isfinite(part)) else [f"{v:.6f}" for v in part]
        lines.append(",".join(cells))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def marker_columns(k: int) -> list[str]:
    """The calibration log's marker columns ``m1_x, m1_y, m1_z, ..., mk_z``."""
    return [f"m{i}_{a}" for i in range(1, k + 1) for a in "xyz"]


def observation_arc_lengths(robot: Robot, n_points: int) -> np.ndarray:
    """Arc lengths ``i L / n`` (i = 1..n) of the output points, (n,), mm."""
    if int(n_points) < 1:
        raise InputError(f"number of points must be >= 1, got {n_points}")
    return np.arange(1, int(n_points) + 1) * robot.total_length / int(n_points)


def shapes_header(n_points: int, state_names: Iterable[str] = ShapeEstimator.state_names) -> list[str]:
    """Column names of the estimate output for n points and the estimator's shape parameters."""
    cols = ["line", "t", "status", *state_names]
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
        yield [row.line, row.t, est.last_update_status, *est.shape_parameters, *shape.ravel(), *cc.ravel()]
