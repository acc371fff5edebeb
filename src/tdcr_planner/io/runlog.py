"""The run-log file format: the per-cycle CSV of a closed-loop run and its ``.meta.json``.

``run.csv``: a header row, then one row per control cycle (the header is the
format, :func:`log_columns`: the columns ``t, q11, q12, q21, q22, z_T,
tip_x .. dir_z`` are the run-log contract that ``tdcr-planner estimate``
reads, see the user guide's File formats page; with body markers, ``run --markers``, the columns ``m1_x ..
mK_z`` of the true body at the markers' arc lengths follow, the calibration
log that ``tdcr-planner calibrate`` reads). Empty fields are missing values (e.g. the measured tip in
a cycle without a tracker sample). Every row is flushed to the operating
system as soon as it is written, so a run that is killed keeps every
completed cycle; :func:`read_run_log` ignores a last line cut off mid-write.

``run.meta.json`` (:func:`meta_path`, ``format = "tdcr-run"``, version 1): the
robot, scene and settings of the run (``loop_settings``:
:meth:`LoopSettings.to_dict <tdcr_planner.control.loop.LoopSettings.to_dict>`), so that a log can
be viewed, replayed and judged on its own.

The loop (:mod:`tdcr_planner.control.loop`) hands each cycle over as a
:class:`CycleRecord`; :func:`log_row` turns it into a row.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError
from .files import read_json, write_json
from .toml import FileTable, check_header

if TYPE_CHECKING:
    from .feedback import Feedback

__all__ = ["RunLog", "LogRow", "read_run_log", "check_new_log", "ACTUATION_COLUMNS", "BODY_POINTS",
           "CycleRecord", "log_columns", "log_row", "logged_points", "meta_path", "write_meta", "read_meta"]

#: Names of the actuation (encoder) columns, in q_A order: the contract ``estimate`` reads.
ACTUATION_COLUMNS = ("q11", "q12", "q21", "q22", "z_T")
#: Body points logged per cycle for the estimated and the true shape (evenly along the body).
BODY_POINTS = 11
#: The UKF's shape parameters psi, as logged.
PSI_COLUMNS = ("psi_eta1", "psi_sigma1", "psi_eta2", "psi_sigma2")
_XYZ = ("x", "y", "z")

#: Columns holding text; every other column is numeric.
TEXT_COLUMNS = ("status", "message", "ukf_status")


def log_columns(n_obstacles: int, n_markers: int = 0, tracked: bool = False) -> list[str]:
    """Header of the run log for a scene with ``n_obstacles`` obstacles and ``n_markers`` body markers.

    With ``tracked`` (a run among moving obstacles, or with an obstacle tracker), per obstacle j
    ``obs_j_x, obs_j_y, obs_j_z`` hold where the loop had it that cycle (tracked and predicted to
    the cycle's time, mm), and ``remainders`` how many replanned remainders it had spliced in.

    ``pose_q11 .. pose_z_T`` are the encoders at the time the row's tip pose was measured, which
    the estimator compared it with (interpolated to a late pose's stamp; the row's encoders for an
    unstamped pose or none), mm: what ``tdcr-planner estimate`` replaying the log takes.

    Per obstacle j, ``est_gap_sigma_j`` and ``est_gap_lo_j`` are the estimated gap's standard
    deviation and its lower bound ``est_gap_j - k est_gap_sigma_j`` (mm, k of the run's
    confidence: :class:`~tdcr_planner.control.loop.LoopSettings`). The markers' columns
    ``m1_x .. mK_z`` (the true body at the marker arc lengths, mm: what
    ``tdcr-planner calibrate`` reads, :func:`marker_columns`) come
    last, after the columns every run log has, so that readers of those see the same header.
    """
    cols = ["cycle", "t", "status", "message", "measured", "link_status", "ukf_status",
            "est_min_clearance_mm", "true_min_clearance_mm", "estimator_ms", "refiner_ms", "sqp_iterations"]
    # Measured encoders under their bare names: the run-log contract `tdcr-planner estimate` reads.
    act = ACTUATION_COLUMNS
    cols += list(act) + [f"cmd_{a}" for a in act] + [f"ref_{a}" for a in act] + [f"sent_{a}" for a in act]
    cols += [f"tip_{c}" for c in _XYZ] + [f"dir_{c}" for c in _XYZ]
    cols += list(PSI_COLUMNS)
    for name in ("est_tip", "est_mid", "ref_tip", "ref_mid", "true_tip"):
        cols += [f"{name}_{c}" for c in _XYZ]
    cols += [f"est_gap_{j}" for j in range(n_obstacles)] + [f"true_gap_{j}" for j in range(n_obstacles)]
    for name in ("est_body", "true_body"):
        cols += [f"{name}_{i}_{c}" for i in range(BODY_POINTS) for c in _XYZ]
    # after the columns of earlier versions, so that a reader of those finds them where it did
    cols += [f"est_gap_sigma_{j}" for j in range(n_obstacles)]
    cols += [f"est_gap_lo_{j}" for j in range(n_obstacles)]
    if tracked:
        cols += [f"obs_{j}_{c}" for j in range(n_obstacles) for c in _XYZ] + ["remainders"]
    cols += [f"pose_{a}" for a in act]
    if n_markers:
        cols += marker_columns(n_markers)
    return cols


def marker_columns(k: int) -> list[str]:
    """The calibration log's marker columns ``m1_x, m1_y, m1_z, ..., mk_z``."""
    return [f"m{i}_{a}" for i in range(1, k + 1) for a in "xyz"]


@dataclass(frozen=True)
class CycleRecord:
    """Everything one control cycle logs (lengths in mm, times in ms unless named).

    Attributes
    ----------
    cycle : int
    t : float
        Reference time of the cycle, s.
    feedback : Feedback or None
        What the robot reported this period (None: nothing arrived).
    status, message : str
        The controller's status and, when it did not succeed, its message.
    sqp_iterations : int
    encoders : ndarray, shape (5,)
        Measured actuation used this cycle (the last one when feedback was missing).
    pose_encoders : ndarray, shape (5,) or None
        The actuation at the time the tip pose was measured (:attr:`Cycle.pose_encoders
        <tdcr_planner.control.cycle.Cycle.pose_encoders>`); None: ``encoders``.
    command, reference : ndarray, shape (5,)
        Actuation the controller asked for, and the reference actuation of this cycle.
    ukf_status : str
    psi : ndarray, shape (4,) or (17,)
        UKF state (eta1, sigma1, eta2, sigma2) of the paper's model (logged); a calibrated
        estimator's state (its ``dim_x``: residual and robot states) leaves the ``psi_*`` columns empty.
    est_body : ndarray, shape (m, 3)
        Estimated backbone points (the controller's arc lengths).
    est_tip, est_mid, ref_tip, ref_mid : ndarray, shape (3,)
    est_gaps : ndarray, shape (K,)
        Estimated gap to each obstacle.
    true_body : ndarray, shape (m', 3) or None
        Ground-truth backbone (simulation only).
    true_gaps : ndarray, shape (K,) or None
    estimator_ms, refiner_ms : float
        Compute time of the estimator and the controller.
    est_gap_sigma, est_gap_lower : ndarray, shape (K,) or None
        Standard deviation of each estimated gap and its lower bound.
    """

    cycle: int
    t: float
    feedback: Feedback | None
    status: str
    message: str | None
    sqp_iterations: int
    encoders: np.ndarray
    command: np.ndarray
    reference: np.ndarray
    ukf_status: str
    psi: np.ndarray
    est_body: np.ndarray
    est_tip: np.ndarray
    est_mid: np.ndarray
    ref_tip: np.ndarray
    ref_mid: np.ndarray
    est_gaps: np.ndarray
    true_body: np.ndarray | None
    true_gaps: np.ndarray | None
    estimator_ms: float
    refiner_ms: float
    sent: np.ndarray | None = None  # (5,): the command as it goes on the wire (after the link's limits)
    markers: np.ndarray | None = None  # (K, 3) mm: the true body at the logged markers' arc lengths
    est_gap_sigma: np.ndarray | None = None
    est_gap_lower: np.ndarray | None = None
    obstacles: np.ndarray | None = None  # (K, 3) mm: where the loop had each obstacle (a moving world)
    remainders: int | None = None  # replanned remainders spliced in so far (a moving world)
    pose_encoders: np.ndarray | None = None


def _even(points: np.ndarray) -> np.ndarray:
    """BODY_POINTS rows evenly spread over a (m, 3) polyline's points."""
    return points[np.linspace(0, len(points) - 1, BODY_POINTS).round().astype(int)]


def _named(prefix: str, names: Iterable[str], values: Any) -> dict[str, float]:
    """``{prefix_name: value}``, or nothing when ``values`` is None."""
    if values is None:
        return {}
    return {f"{prefix}_{n}": float(v) for n, v in zip(names, values, strict=True)}


#: One run-log row as ``log_row`` makes it and a run's ``callback`` receives it: column -> value
#: (numbers, the text columns of :data:`TEXT_COLUMNS`, ``measured`` a bool, None where unknown).
LogRow = dict[str, float | str | bool | None]


def log_row(rec: CycleRecord) -> LogRow:
    """The run-log row (column -> value, :func:`log_columns`) of one cycle."""
    fb = rec.feedback
    row: LogRow = {
        "cycle": rec.cycle, "t": rec.t, "status": rec.status, "message": rec.message,
        "measured": fb is not None, "link_status": None if fb is None else int(fb.status),
        "ukf_status": rec.ukf_status,
        "est_min_clearance_mm": float(rec.est_gaps.min()) if rec.est_gaps.size else None,
        "true_min_clearance_mm": None if rec.true_gaps is None or not rec.true_gaps.size
        else float(rec.true_gaps.min()),
        "estimator_ms": rec.estimator_ms, "refiner_ms": rec.refiner_ms, "sqp_iterations": rec.sqp_iterations}
    row.update({a: float(v) for a, v in zip(ACTUATION_COLUMNS, rec.encoders, strict=True)})
    row.update(_named("cmd", ACTUATION_COLUMNS, rec.command))
    row.update(_named("ref", ACTUATION_COLUMNS, rec.reference))
    row.update(_named("sent", ACTUATION_COLUMNS, rec.sent))
    row.update(_named("tip", _XYZ, None if fb is None else fb.tip_position))
    row.update(_named("dir", _XYZ, None if fb is None else fb.tip_direction))
    if len(rec.psi) == len(PSI_COLUMNS):  # the paper's psi; another shape model's state is not logged
        row.update({c: float(v) for c, v in zip(PSI_COLUMNS, rec.psi, strict=True)})
    true_tip = None if rec.true_body is None else rec.true_body[-1]
    for name, values in (("est_tip", rec.est_tip), ("est_mid", rec.est_mid), ("ref_tip", rec.ref_tip),
                         ("ref_mid", rec.ref_mid), ("true_tip", true_tip)):
        row.update(_named(name, _XYZ, values))
    row.update({f"est_gap_{j}": float(g) for j, g in enumerate(rec.est_gaps)})
    if rec.true_gaps is not None:
        row.update({f"true_gap_{j}": float(g) for j, g in enumerate(rec.true_gaps)})
    for name, values in (("est_gap_sigma", rec.est_gap_sigma), ("est_gap_lo", rec.est_gap_lower)):
        if values is not None:
            row.update({f"{name}_{j}": float(g) for j, g in enumerate(values)})
    for name, pts in (("est_body", rec.est_body), ("true_body", rec.true_body)):
        if pts is not None:
            row.update({f"{name}_{i}_{c}": float(v) for i, p in enumerate(_even(np.asarray(pts)))
                        for c, v in zip(_XYZ, p, strict=True)})
    if rec.obstacles is not None:
        row.update({f"obs_{j}_{c}": float(v) for j, p in enumerate(np.asarray(rec.obstacles, dtype=float))
                    for c, v in zip(_XYZ, p, strict=True)})
        row["remainders"] = rec.remainders
    row.update(_named("pose", ACTUATION_COLUMNS, rec.encoders if rec.pose_encoders is None
                      else rec.pose_encoders))
    if rec.markers is not None:
        values = np.asarray(rec.markers, dtype=float).ravel().tolist()
        row.update(zip(marker_columns(len(rec.markers)), values, strict=True))
    return row


def logged_points(log: dict[str, np.ndarray], prefix: str) -> np.ndarray | None:
    """The logged body points ``prefix_i_x..z`` of every cycle, (cycles, n, 3); None when absent.

    ``n`` is read from the header (``BODY_POINTS`` for logs this version writes).
    """
    n = 0
    while f"{prefix}_{n}_x" in log:
        n += 1
    if n == 0:
        return None
    a = np.stack([np.column_stack([log[f"{prefix}_{i}_{c}"] for c in _XYZ]) for i in range(n)], axis=1)
    return None if np.all(np.isnan(a)) else a


def meta_path(log_path: str | Path) -> Path:
    """The run's description beside its log: ``run.csv`` -> ``run.meta.json``."""
    return Path(log_path).with_suffix(".meta.json")


def write_meta(log_path: str | Path, meta: Mapping[str, object]) -> None:
    """Write ``run.meta.json`` beside ``log_path``: the format header, the log's name and ``meta``.

    ``meta`` holds at least ``robot`` and ``scene`` (their file structures);
    the loop adds ``controller``, ``period_s``, ``realtime_link``,
    ``plan_method``, ``plan_seed``, ``plan_metrics`` and ``body_points`` (and, with body
    markers, ``marker_arc_lengths_mm``).
    """
    write_json(meta_path(log_path), {"format": "tdcr-run", "version": 1, "log": Path(log_path).name, **meta})


def read_meta(path: str | Path) -> FileTable:
    """The ``run.meta.json`` written beside a run log, checked; ConfigError naming what is wrong."""
    path = Path(path)
    meta = read_json(path, "JSON run description")
    check_header(meta, "tdcr-run", 1, str(path))
    for key in ("robot", "scene"):
        if key not in meta:
            raise ConfigError(f"{path}: missing field {key!r}")
    return meta


def _field(value) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    value = float(value)
    return "" if math.isnan(value) else repr(round(value, 6)) if math.isfinite(value) else str(value)


def check_new_log(path: str | Path) -> None:
    """InputError when the log at ``path`` or its ``.meta.json`` already exists (a run must not
    silently replace an earlier one; ``run --overwrite`` does)."""
    from ..errors import InputError

    for p in (Path(path), meta_path(path)):
        if p.exists():
            raise InputError(f"{p} already exists: give another --log, or --overwrite to replace it")


class RunLog:
    """Writes the log; use as a context manager.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        Header; every :meth:`write` gives a value (or None) for each.
    overwrite : bool
        Replace an existing file (else FileExistsError).
    """

    def __init__(self, path: str | Path, columns: Iterable[str], overwrite: bool = True) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "w" if overwrite else "x", newline="")  # noqa: SIM115 - closed by close()
        self._writer = csv.writer(self._fh)
        self._writer.writerow(self.columns)
        self._fh.flush()
        self.rows = 0

    def write(self, row: dict) -> None:
        """Append one row (missing keys are empty) and flush it."""
        self._writer.writerow([_field(row.get(c)) for c in self.columns])
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_run_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a run log into column arrays (float, NaN for empty; text columns as str arrays).

    A last row with the wrong number of fields (a run killed mid-write) is dropped;
    any other malformed content raises ConfigError naming the line.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    rows = list(csv.reader(lines))
    if not rows:
        raise ConfigError(f"{path}: missing header row")
    header, body = rows[0], rows[1:]
    if "t" not in header:
        raise ConfigError(f"{path}: not a run log (the header row has no 't' column)")
    if body and len(body[-1]) != len(header):
        body = body[:-1]
    out: dict[str, list] = {c: [] for c in header}
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise ConfigError(f"{path}: line {i + 2} has {len(r)} fields, the header has {len(header)}")
        for c, v in zip(header, r, strict=True):
            if c in TEXT_COLUMNS:
                out[c].append(v)
            else:
                try:
                    out[c].append(float(v) if v else math.nan)
                except ValueError:
                    raise ConfigError(f"{path}: line {i + 2} column {c!r}: {v!r} is not a number") from None
    return {c: np.array(v, dtype=str if c in TEXT_COLUMNS else float) for c, v in out.items()}
