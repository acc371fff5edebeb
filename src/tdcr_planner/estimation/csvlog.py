"""Experiment logs in CSV and the shape estimates written from them (``tdcr-planner estimate``).

An experiment log holds what a robot measured (encoders and tracked tip pose);
it is not the closed-loop run log of :mod:`tdcr_planner.control.runlog`.

Input contract: a header row naming at least the columns of :data:`LOG_COLUMNS`
(``t`` s; ``q11 q12 q21 q22 z_T`` encoder actuation, mm; ``tip_x tip_y tip_z``
mm; ``dir_x dir_y dir_z`` unit tip direction), in any order; other columns
are ignored, but for the optional ``pose_q11 pose_q12 pose_q21 pose_q22 pose_z_T``
(:data:`POSE_COLUMNS`, the run log writes them): the encoders at the time the row's tip
pose was measured, which the filter's update then compares the pose with (the output
shape is at the row's encoders); where absent or all five empty, the row's own encoders, and
where only some are empty, the row's tip pose is missing (a problem of the row). Six empty
tip cells mean the tracker had no sample (a missing
measurement). UTF-8 with or without a BOM (or UTF-16 with one), any line
endings. A row with a bad time or encoder value (not a finite number, beyond
:data:`~tdcr_planner.model.plausibility.ABSURD_MM`, or, given the robot, outside its
actuation limits by more than :data:`~tdcr_planner.model.plausibility.ACTUATION_TOL_MM`)
is skipped; a row with a bad tip pose (some cells empty, not a number, beyond
the robot's reach, or a direction far from unit length) is used as a missing
measurement. Either way the problem is reported with the row's line number and
the run goes on. The file is read as a stream (:func:`iter_log_chunks`, rows as
numpy arrays; :func:`iter_experiment_log`, one row at a time), so its size does
not matter. The estimation itself is :mod:`tdcr_planner.estimation.offline`.

Output (:func:`shapes_header`): per used row its input line, ``t``, the
filter's update status, the shape parameters (``psi`` = ``eta1 sigma1 eta2
sigma2`` of the paper's model; the twelve ``beta`` of a calibrated model,
:mod:`.cubic_model`) and the estimated backbone at ``N`` arc
lengths ``s_i = i L / N`` (i = 1..N, L the manipulator length: the last is
the tip), ``p1_x .. pN_z``, then the constant-curvature backbone of the
encoders at the same arc lengths, ``cc1_x .. ccN_z`` (mm); written by
:func:`format_shape_rows`.
"""

from __future__ import annotations

import csv
import functools
import io
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.runlog import marker_columns
from ..model.plausibility import ABSURD_MM, ACTUATION_TOL_MM, actuation_excess, reachable_mask
from .shape_model import VariableCurvatureModel
from .ukf import tip_measurements

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["LOG_COLUMNS", "POSE_COLUMNS", "LogRow", "LogProblem", "LogChunk", "read_experiment_log",
           "iter_experiment_log", "iter_log_chunks", "write_experiment_log", "shapes_header",
           "format_shape_rows", "observation_arc_lengths", "marker_columns"]

LOG_COLUMNS = ("t", "q11", "q12", "q21", "q22", "z_T", "tip_x", "tip_y", "tip_z", "dir_x", "dir_y", "dir_z")
#: Optional: the encoders at the tip pose's measurement time (module docstring).
POSE_COLUMNS = ("pose_q11", "pose_q12", "pose_q21", "pose_q22", "pose_z_T")
#: Values parsed per row (the pose's are the row's encoders when the log has none).
_WIDTH = len(LOG_COLUMNS) + len(POSE_COLUMNS)
#: Rows per :class:`LogChunk` (about 7 MB of a typical log).
CHUNK_ROWS = 1 << 16


@dataclass(frozen=True)
class LogRow:
    """One usable row: its 1-based line number, time (s), encoders (5,) mm, tip pose (6,) or None,
    and the encoders (5,) mm at the tip pose's time (:data:`POSE_COLUMNS`; None: ``encoders``)."""

    line: int
    t: float
    encoders: np.ndarray
    z: np.ndarray | None
    pose_encoders: np.ndarray | None = None


@dataclass(frozen=True)
class LogProblem:
    """A bad value: the line number and what was wrong (``skipped`` when the row was dropped)."""

    line: int
    message: str
    skipped: bool

    def __str__(self) -> str:
        what = "row skipped" if self.skipped else "used as a missing measurement"
        return f"line {self.line}: {self.message} ({what})"


@dataclass(frozen=True)
class LogChunk:
    """Consecutive usable rows of a log as arrays, and the problems met among them.

    ``line`` (n,) 1-based line numbers, ``t`` (n,) s, ``encoders`` (n, 5) mm, ``z``
    (n, 6) tip position mm and unit direction, a NaN row for a missing measurement;
    ``problems`` in line order; ``pose_encoders`` (n, 5) mm the encoders at each tip pose's
    time (:data:`POSE_COLUMNS`; None: ``encoders``).
    """

    line: np.ndarray
    t: np.ndarray
    encoders: np.ndarray
    z: np.ndarray
    problems: list[LogProblem]
    pose_encoders: np.ndarray | None = None

    def items(self) -> Iterator[LogRow | LogProblem]:
        """The rows and problems one at a time, in line order (a row's problem before the row)."""
        problems = iter(self.problems)
        nxt = next(problems, None)
        for k, line in enumerate(self.line.tolist()):
            while nxt is not None and nxt.line <= line:
                yield nxt
                nxt = next(problems, None)
            z = None if np.isnan(self.z[k, 0]) else self.z[k].copy()
            pose = None if self.pose_encoders is None else self.pose_encoders[k].copy()
            yield LogRow(line, float(self.t[k]), self.encoders[k].copy(), z, pose)
        if nxt is not None:
            yield nxt
        yield from problems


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

    See :func:`iter_log_chunks` (which this takes apart).
    """
    for chunk in iter_log_chunks(raw, name, robot):
        yield from chunk.items()


def iter_log_chunks(raw: IO[bytes], name: str = "<log>", robot: Robot | None = None,
                    rows: int = CHUNK_ROWS) -> Iterator[LogChunk]:
    """Read an experiment log from the binary stream ``raw``, ``rows`` rows at a time.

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
    given = [c for c in POSE_COLUMNS if c in header]
    if given and len(given) < len(POSE_COLUMNS):
        absent = [c for c in POSE_COLUMNS if c not in header]
        raise ConfigError(f"{path}: has {', '.join(given)} but not {', '.join(absent)}: the encoders "
                          "at the tip pose's time are all five or none")
    posed = bool(given)
    if posed:
        index += [header.index(c) for c in POSE_COLUMNS]
    lines: list[int] = []
    values = np.empty((rows, _WIDTH))  # a list of rows would hold a float object a value, 5 times the memory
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
            values[len(lines)] = row
            lines.append(line)
            if len(lines) == rows:
                yield _chunk(lines, values, problems, robot, posed)
                lines, values, problems = [], np.empty((rows, _WIDTH)), []
    if lines or problems:
        yield _chunk(lines, values[:len(lines)], problems, robot, posed)


def _parse_row(cells: list[str], index: list[int], width: int, line: int
               ) -> tuple[list[float] | None, LogProblem | None]:
    """The :data:`_WIDTH` values read (the tip NaN where it is missing or bad; the pose's encoders
    the row's where their cells are absent or all empty, and where some of them are empty, the
    tip then missing too), or None for a skipped row, and the row's problem if any; the robot's
    limits are checked later, chunk by chunk."""
    # Extra cells may be empty (a trailing delimiter); missing ones only beyond the columns read.
    if (len(cells) > width and any(c.strip() for c in cells[width:])) or len(cells) <= max(index):
        return None, LogProblem(line, f"{len(cells)} cells, the header has {width}", True)
    try:  # the common row: ordinary numbers only (a NaN or inf makes the sum non-finite)
        row = [float(cells[i]) for i in index]
        if math.isfinite(sum(row)) and -ABSURD_MM <= min(row[1:]) and max(row[1:]) <= ABSURD_MM:
            return row + row[1:6] if len(index) == len(LOG_COLUMNS) else row, None
    except ValueError:
        pass
    values, problem = _parse_slow(cells, index[:len(LOG_COLUMNS)], line)
    texts = [cells[i].strip() for i in index[len(LOG_COLUMNS):]]
    if values is None or not any(texts):
        return None if values is None else values + values[1:6], problem
    pose: list[float] = []
    for name, text in zip(POSE_COLUMNS, texts, strict=True):
        value, why = _number(name, text) if text else (math.nan, "")
        if value is None:  # an encoder reading, as bad as a bad encoder
            return None, LogProblem(line, why, True)
        pose.append(value)
    if not all(texts):  # no such encoders: the pose cannot be compared with anything
        empty = ", ".join(name for name, text in zip(POSE_COLUMNS, texts, strict=True) if not text)
        return values[:6] + [math.nan] * 6 + values[1:6], problem or LogProblem(
            line, f"{empty} empty but not the rest of the tip pose's encoders", False)
    return values + pose, problem


def _parse_slow(cells: list[str], index: list[int], line: int
                ) -> tuple[list[float] | None, LogProblem | None]:
    """The 12 values of :data:`LOG_COLUMNS` of a row with some cell that is not an ordinary number."""
    texts = [cells[i].strip() for i in index]
    head = []
    for name, text in zip(LOG_COLUMNS[:6], texts[:6], strict=True):
        value, why = _number(name, text)
        if value is None:
            return None, LogProblem(line, why, True)
        head.append(value)
    no_tip = [math.nan] * 6
    if all(not c for c in texts[6:]):
        return head + no_tip, None
    tip = []
    for name, text in zip(LOG_COLUMNS[6:], texts[6:], strict=True):
        value, why = _number(name, text)
        if value is None:
            return head + no_tip, LogProblem(line, why, False)
        tip.append(value)
    return head + tip, None


def _chunk(lines: list[int], v: np.ndarray, problems: list[LogProblem], robot: Robot | None,
           posed: bool) -> LogChunk:
    """The chunk of parsed rows (n, :data:`_WIDTH`), after the checks against the robot (vectorised
    over the rows); ``posed``: the log has the :data:`POSE_COLUMNS`."""
    line = np.array(lines, dtype=int)
    keep = np.ones(len(v), dtype=bool)
    by_line = {p.line: p for p in problems}
    if robot is not None:  # the encoders, then those of the tip pose's time: the same limits and rule
        for names, first in [(LOG_COLUMNS[1:6], 1)] + ([(POSE_COLUMNS, len(LOG_COLUMNS))] if posed else []):
            off = actuation_excess(robot, v[:, first:first + 5])
            worst = np.argmax(off, axis=1)
            for i in np.flatnonzero(keep & (off[np.arange(len(v)), worst] > ACTUATION_TOL_MM)):
                k = worst[i]
                keep[i] = False
                bad = f"{names[k]} = {v[i, first + k]:g} is {off[i, k]:.3g} mm outside the robot's " \
                      "actuation limits"
                by_line[line[i]] = LogProblem(int(line[i]), bad, True)
    tip = keep & ~np.isnan(v[:, 6])
    if robot is not None:
        far = tip & ~reachable_mask(robot, np.where(tip[:, None], v[:, 6:9], 0.0))
        for i in np.flatnonzero(far):
            by_line[line[i]] = LogProblem(int(line[i]), f"tip position {v[i, 6:9].tolist()} mm is beyond "
                                          "the robot's reach", False)
        tip &= ~far
    z = np.full((len(v), 6), np.nan)
    z[tip], why = tip_measurements(v[tip, 6:9], v[tip, 9:12])
    for i, w in zip(np.flatnonzero(tip), why, strict=True):
        if w:
            by_line[line[i]] = LogProblem(int(line[i]), w, False)
    problems = sorted(by_line.values(), key=lambda p: p.line)
    pose = v[keep, len(LOG_COLUMNS):] if posed else None
    return LogChunk(line[keep], v[keep, 0], v[keep, 1:6], z[keep], problems, pose)


def write_experiment_log(path: str | Path, t: ArrayLike, encoders: ArrayLike, tips: ArrayLike,
                         markers: ArrayLike | None = None) -> Path:
    """Write an experiment log in the input contract.

    ``t`` (n,) s, ``encoders`` (n, 5) mm, ``tips`` (n, 6) tip position mm and
    unit direction, a row with a NaN for a missing sample (written as six
    empty cells). ``markers`` (n, K, 3) mm adds the calibration log's marker
    columns ``m1_x .. mK_z`` (:mod:`.calibration`; NaN: not seen, three empty
    cells). Times are printed to 4 decimals, the rest to 6.
    """
    from ..io.files import atomic_write_text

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


def observation_arc_lengths(robot: Robot, n_points: int) -> np.ndarray:
    """Arc lengths ``i L / n`` (i = 1..n) of the output points, (n,), mm."""
    if int(n_points) < 1:
        raise InputError(f"number of points must be >= 1, got {n_points}")
    return np.arange(1, int(n_points) + 1) * robot.total_length / int(n_points)


def shapes_header(n_points: int,
                  state_names: Iterable[str] = VariableCurvatureModel.state_names) -> list[str]:
    """Column names of the estimate output for n points and the estimator's shape parameters (default
    the paper's)."""
    cols = ["line", "t", "status", *state_names]
    for prefix in ("p", "cc"):
        cols += [f"{prefix}{i}_{a}" for i in range(1, n_points + 1) for a in "xyz"]
    return cols


@functools.cache
def _digit_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For k in 0..999999, as 8 bytes viewed as one uint64: ``"-dddddd."`` (the integer part k),
    which of those bytes to keep (no leading zeros), and ``"dddddd,"`` + a pad byte (the decimals)."""
    k = np.arange(1_000_000, dtype=np.int32)
    integer = np.empty((len(k), 8), dtype=np.uint8)
    decimals = np.empty((len(k), 8), dtype=np.uint8)
    keep = np.ones((len(k), 8), dtype=bool)
    integer[:, 0], integer[:, 7], decimals[:, 6], decimals[:, 7] = ord("-"), ord("."), ord(","), 0
    for j in range(6):  # digit j from the left, a column at a time (the tables are 24 MB; no more)
        integer[:, 1 + j] = decimals[:, j] = k // 10 ** (5 - j) % 10 + ord("0")
        if j < 5:  # no leading zeros: the units digit always stays
            keep[:, 1 + j] = k >= 10 ** (5 - j)
    return integer.view(np.uint64)[:, 0], keep.view(np.uint64)[:, 0], decimals.view(np.uint64)[:, 0]


def format_shape_rows(line: np.ndarray, t: np.ndarray, status: list[str], numbers: np.ndarray) -> str:
    """CSV text of output rows (:func:`shapes_header`), one line each with a final newline.

    ``line`` (n,); ``t`` (n,) s as read, to full precision (6 significant digits turned clock
    times, 1.7e9 s, into one value); ``status`` (n,); ``numbers`` (n, k) to 6 decimals, exactly
    as ``f"{v:.6f}"`` writes them. Formatting 40 numbers a row one by one took longer than
    estimating the row, so the digits are looked up in numpy; a row with a value that way could
    get wrong (beyond 1e6, not finite, or within round-off of a rounding tie) is written by
    Python's formatting.
    """
    prefix = [f"{a},{b!r},{c}," for a, b, c in zip(line.tolist(), t.tolist(), status, strict=True)]
    fmt = ",".join(["%.6f"] * numbers.shape[1]) + "\n"
    scaled = np.abs(numbers) * 1e6
    # rint(scaled) is the correctly rounded decimal unless the product's round-off (below
    # 1.2e-16 scaled) could cross a half: then Python decides
    with np.errstate(invalid="ignore"):
        fast = np.all((scaled < 1e12) & (np.abs(scaled - np.floor(scaled) - 0.5) > 4e-16 * scaled), axis=1)
    if not fast.any():
        return "".join(p + fmt % tuple(r) for p, r in zip(prefix, numbers.tolist(), strict=True))
    integer, keep_integer, decimals = _digit_tables()
    whole, frac = np.divmod(np.rint(scaled[fast]).astype(np.int64), 1_000_000)
    n, k = whole.shape
    cells = np.empty((n, k, 2), dtype=np.uint64)  # 16 bytes a number: "-dddddd." "dddddd," pad
    cells[..., 0], cells[..., 1] = integer[whole], decimals[frac]
    keep = np.empty((n, k, 2), dtype=np.uint64)
    keep[..., 0] = keep_integer[whole]
    keep[..., 1] = np.array([True] * 7 + [False]).view(np.uint64)[0]
    cell_bytes = cells.view(np.uint8).reshape(n, k, 16)
    cell_bytes[:, -1, 14] = ord("\n")
    keep_bytes = keep.view(bool).reshape(n, k, 16)
    keep_bytes[..., 0] = np.signbit(numbers[fast])  # as Python: "-0.000000" for a negative that rounds to 0
    head = np.array([p for p, f in zip(prefix, fast.tolist(), strict=True) if f], dtype="S")
    head_bytes = np.frombuffer(head.tobytes(), dtype=np.uint8).reshape(n, head.itemsize)
    mask = np.concatenate([head_bytes != 0, keep_bytes.reshape(n, -1)], axis=1)
    text = np.concatenate([head_bytes, cell_bytes.reshape(n, -1)], axis=1)[mask].tobytes().decode("ascii")
    if fast.all():
        return text
    ends = np.cumsum(mask.sum(axis=1)).tolist()
    fast_rows = iter([text[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)])
    return "".join(next(fast_rows) if f else p + fmt % tuple(r)
                   for p, f, r in zip(prefix, fast.tolist(), numbers.tolist(), strict=True))
