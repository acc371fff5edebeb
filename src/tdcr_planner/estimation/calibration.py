"""Calibration of the shape model from a recorded run with body markers (``tdcr-planner calibrate``).

Input: an experiment log (:mod:`.csvlog`'s contract: ``t``, encoders, tip pose)
plus K markers ``m1_x, m1_y, m1_z, ..., mK_z`` (mm, base frame), marker k at
arc length ``s_k`` mm from the start of segment 1; three empty cells: the
marker was not seen in that row. A motion-capture session records exactly
this; the simulated robots write it with :func:`record_calibration_log`'s
arrays (and ``run --markers``).

Fitting, in three steps:

1. Per row, the cubic-bending parameters ``beta`` (:mod:`.cubic_model`) that
   best fit the markers seen and the tip pose (batched Levenberg-Marquardt
   over all rows at once; the tip direction weighted by
   :data:`DIRECTION_WEIGHT_MM`, a tiny ridge :data:`FIT_RIDGE` keeping the
   parameters of a straight segment, which no marker observes, at 0). The
   markers are compared with the body at the row's encoders, the tip pose
   with the model at the encoders it was measured at (the log's optional
   ``pose_*`` columns, which ``run`` writes: a tracker's latency), with the
   row's ``beta``.
2. The prior ``beta(q_a)``: ridge regression on the monomials of
   :func:`~.calibrated_model.actuation_features`, degree (1..3) and ridge weight
   chosen by 5-fold cross-validation over contiguous blocks of rows (blocks,
   not random rows: neighbouring rows of a run are nearly the same sample),
   scored by the held-out marker error of the prior alone. The scores are
   written to ``model.toml`` (``cv_*``).
3. The UKF noise: the residual ``delta = beta - prior`` gives its covariance
   ``C`` (``P0``), the slow decay ``a`` per row of the prior's error at the
   markers (:func:`_autoregression`) and ``Q = (1 - a^2) C``; the tip pose
   gives ``R`` (:func:`_tip_noise`).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ConfigError, InputError
from ..io.ranges import MARKER_ARC_LENGTH
from .calibrated_model import ShapeModel, actuation_features, polynomial_features
from .csvlog import LOG_COLUMNS, LogProblem, _log_text, iter_experiment_log, marker_columns
from .cubic_model import N_PARAMETERS, cubic_frames

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["CalibrationLog", "parse_arc_lengths", "read_calibration_log",
           "fit_shape_parameters", "fit_shape_model", "calibrate", "DIRECTION_WEIGHT_MM", "FIT_RIDGE"]

#: A tip direction error of 1 (unit vector) weighs as this many mm of marker error.
DIRECTION_WEIGHT_MM = 100.0
#: Ridge of the per-row fit, mm^2 per rad^2.
FIT_RIDGE = 1.0
#: Fewest rows with a marker seen that a calibration accepts.
MIN_ROWS = 20
CV_DEGREES = (1, 2, 3)
CV_RIDGES = (1e-3, 1e-2, 1e-1, 1.0, 10.0)
CV_FOLDS = 5
_MARKER = re.compile(r"^m(\d+)_([xyz])$")


def parse_arc_lengths(text: str | ArrayLike, robot: Robot, flag: str = "--marker-arc-lengths") -> np.ndarray:
    """Marker arc lengths (K,) mm from ``"s1,...,sK"`` (or numbers); InputError naming ``flag``.

    Each in :data:`~tdcr_planner.io.ranges.MARKER_ARC_LENGTH` and on the body, ``(0, L]`` with
    ``L = robot.total_length``; distinct, in any order (marker k is the k-th given: two markers
    at one arc length would be one marker seen twice).
    """
    if isinstance(text, str):
        items = [c.strip() for c in text.split(",")]
        values = []
        for c in items:
            try:
                values.append(float(c))
            except ValueError:
                raise InputError(f"{flag}: {c!r} is not a number (expected s1,...,sK in mm)") from None
    else:
        values = [float(v) for v in np.atleast_1d(np.asarray(text, dtype=float))]
    if not values:
        raise InputError(f"{flag}: give at least one arc length")
    on_body = replace(MARKER_ARC_LENGTH, hi=min(MARKER_ARC_LENGTH.hi, robot.total_length))
    for v in values:
        if on_body.outside(v):
            raise InputError(f"{flag}: arc length {v:g} mm is outside the robot {on_body}")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise InputError(f"{flag}: arc length {twice[0]:g} mm is given twice (each marker has its own)")
    return np.array(values)


@dataclass(frozen=True)
class CalibrationLog:
    """The usable rows of a calibration log.

    Attributes
    ----------
    lines : ndarray (n,) int, file lines; t : (n,) s; encoders : (n, 5) mm;
    tips : (n, 6) tip position mm and unit direction, NaN where missing;
    markers : (n, K, 3) mm, NaN where not seen; arc_lengths : (K,) mm;
    problems : list of LogProblem (rows skipped or tip pose dropped);
    pose_encoders : (n, 5) mm, the encoders when each tip pose was measured (a tracker's latency:
    the log's ``pose_*`` columns), or None: ``encoders``. The markers are the body at the row's
    encoders; the tip pose is compared with the model at these.
    """

    lines: np.ndarray
    t: np.ndarray
    encoders: np.ndarray
    tips: np.ndarray
    markers: np.ndarray
    arc_lengths: np.ndarray
    problems: list[LogProblem]
    pose_encoders: np.ndarray | None = None


def read_calibration_log(path: str | Path, robot: Robot, arc_lengths: ArrayLike) -> CalibrationLog:
    """Read a calibration log; ConfigError naming the file and the column when it cannot be used.

    Refused: a missing marker column, marker columns for more markers than
    arc lengths, a marker cell that is not a number (or a marker with some of
    its three cells empty), a marker never seen, fewer than :data:`MIN_ROWS`
    rows with a marker. Bad time, encoder or tip cells are problems of their
    row, as for ``estimate``.
    """
    path = Path(path)
    s = parse_arc_lengths(arc_lengths, robot)
    K = len(s)
    try:
        fh = path.open("rb")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    with fh:
        reader = csv.reader(_log_text(fh))
        try:
            header = [h.strip() for h in next(reader)]
        except (StopIteration, csv.Error):
            raise ConfigError(f"{path}: empty file or no CSV header row") from None
        missing = [c for c in LOG_COLUMNS if c not in header]
        if missing:
            raise ConfigError(f"{path}: missing column(s) {', '.join(missing)}")
        found = {int(m.group(1)) for h in header if (m := _MARKER.match(h))}
        extra = sorted(k for k in found if k > K)
        if extra:
            raise ConfigError(f"{path}: column m{extra[0]}_x: the log has marker columns for marker "
                              f"{extra[0]} but --marker-arc-lengths gives {K} arc length(s)")
        cols = marker_columns(K)
        absent = [c for c in cols if c not in header]
        if absent:
            raise ConfigError(f"{path}: missing marker column {absent[0]} (--marker-arc-lengths gives {K} "
                              f"markers: expected {cols[0]} .. {cols[-1]})")
        m_index = [header.index(c) for c in cols]
        marks_at: dict[int, np.ndarray] = {}  # file line a record starts on -> its markers
        while True:
            line = reader.line_num + 1
            try:
                cells = next(reader)
            except StopIteration:
                break
            except csv.Error:  # reported by the log reader below, as estimate reports it
                continue
            if cells and any(c.strip() for c in cells):
                marks_at[line] = _markers(path, line, cells, m_index, cols)
    # The time, encoder and tip cells are read as estimate reads them (the same problems, the same
    # line numbers), and joined to the markers by line.
    lines, ts, encs, poses, tips, marks, problems = [], [], [], [], [], [], []
    with path.open("rb") as fh:
        for item in iter_experiment_log(fh, str(path), robot):
            if isinstance(item, LogProblem):
                problems.append(item)
                continue
            lines.append(item.line)
            ts.append(item.t)
            encs.append(item.encoders)
            poses.append(item.encoders if item.pose_encoders is None else item.pose_encoders)
            tips.append(np.full(6, np.nan) if item.z is None else item.z)
            marks.append(marks_at[item.line])
    if not lines:
        raise ConfigError(f"{path}: no usable rows")
    markers = np.array(marks).reshape(-1, K, 3)
    seen = np.isfinite(markers[..., 0])
    for k in range(K):
        if not seen[:, k].any():
            raise ConfigError(f"{path}: marker {k + 1} (column m{k + 1}_x, s = {s[k]:g} mm) is never seen")
    if seen.any(axis=1).sum() < MIN_ROWS:
        raise ConfigError(f"{path}: only {int(seen.any(axis=1).sum())} rows with a marker seen "
                          f"(a calibration needs at least {MIN_ROWS})")
    return CalibrationLog(np.array(lines), np.array(ts), np.array(encs), np.array(tips), markers, s, problems,
                          np.array(poses))


def _markers(path: Path, line: int, cells: list[str], index: list[int], names: list[str]) -> np.ndarray:
    """The row's markers (K * 3,), NaN for a marker not seen; ConfigError naming a bad cell's column."""
    out = np.full(len(index), np.nan)
    texts = [cells[i].strip() if i < len(cells) else "" for i in index]
    for k in range(0, len(index), 3):
        group = texts[k:k + 3]
        if all(not c for c in group):
            continue
        for j, c in enumerate(group):
            name = names[k + j]
            if not c:
                raise ConfigError(f"{path}: line {line}: {name} is empty but not the rest of its marker "
                                  "(a marker not seen has all three cells empty)")
            try:
                v = float(c)
            except ValueError:
                v = math.nan
            if not math.isfinite(v) or abs(v) > 1e6:
                raise ConfigError(f"{path}: line {line}: {name} = {c!r} is not a finite number of mm")
            out[k + j] = v
    return out


def _model_tips(robot: Robot, encoders: np.ndarray, beta: np.ndarray,
                pose_encoders: np.ndarray | None) -> np.ndarray:
    """The model's tip pose (n, 6), position mm and direction, at each row's tip pose time: at
    ``pose_encoders`` (n, 5) mm with the row's parameters ``beta`` (n, 12), or at ``encoders``."""
    pts, R = cubic_frames(robot, encoders if pose_encoders is None else pose_encoders, beta,
                          [robot.total_length])
    return np.concatenate([pts[:, 0], R[:, :, 2]], axis=1)


def _fit_residuals(robot: Robot, encoders: np.ndarray, beta: np.ndarray, markers: np.ndarray,
                   s: np.ndarray, tips: np.ndarray, ridge: float,
                   pose_encoders: np.ndarray | None = None) -> np.ndarray:
    """Weighted residuals (n, 3 K + 6 + 12) of the per-row fit; unseen markers and missing tips give 0."""
    if pose_encoders is None:  # the poses are the rows' own: markers and tip in one evaluation
        pts, R = cubic_frames(robot, encoders, beta, np.append(s, robot.total_length))
        pts, model = pts[:, :-1], np.concatenate([pts[:, -1], R[:, :, 2]], axis=1)
    else:
        pts, _ = cubic_frames(robot, encoders, beta, s)
        model = _model_tips(robot, encoders, beta, pose_encoders)
    r_m = np.nan_to_num(pts - markers).reshape(len(beta), -1)
    d = model - tips
    r_tip = np.nan_to_num(np.concatenate([d[:, :3], DIRECTION_WEIGHT_MM * d[:, 3:]], axis=1))
    return np.concatenate([r_m, r_tip, math.sqrt(ridge) * beta], axis=1)


def fit_shape_parameters(robot: Robot, encoders: np.ndarray, markers: np.ndarray, s: np.ndarray,
                         tips: np.ndarray, iterations: int = 30, ridge: float = FIT_RIDGE,
                         pose_encoders: np.ndarray | None = None) -> np.ndarray:
    """Per-row cubic-bending parameters (n, 12) fitted to markers (n, K, 3) at s (K,) and tips (n, 6).

    The markers are compared with the body at ``encoders`` (n, 5) mm, the tips with the model at
    ``pose_encoders`` (n, 5) mm, the encoders when each pose was measured (None: ``encoders``), with
    the row's parameters: a late pose of a moving robot is the tip of where it was then.

    ``ridge`` (mm^2 per rad^2) holds the combinations the markers barely see near 0: it biases
    them (on a synthetic body, 4 markers and ridge 1 leave the parameters 0.3 rad off, the
    body 0.4 mm) but keeps the markers' noise out of them, which does better on held-out runs of
    both plants (``benchmarks/README.md``, measurement history).

    Levenberg-Marquardt on all rows at once, forward-difference Jacobian; a row's step is kept only
    when it lowers that row's cost (its damping grows otherwise).
    """
    n = len(encoders)
    beta = np.zeros((n, N_PARAMETERS))
    damping = np.full(n, 1e-3)
    r = _fit_residuals(robot, encoders, beta, markers, s, tips, ridge, pose_encoders)
    cost = np.einsum("ni,ni->n", r, r)
    h = 1e-6
    for _ in range(iterations):
        J = np.stack([(_fit_residuals(robot, encoders, beta + h * e, markers, s, tips, ridge, pose_encoders)
                       - r) / h
                      for e in np.eye(N_PARAMETERS)], axis=2)  # (n, m, 12)
        JtJ = np.einsum("nmi,nmj->nij", J, J)
        g = np.einsum("nmi,nm->ni", J, r)
        diag = np.einsum("nii->ni", JtJ)
        A = JtJ + (damping[:, None] * (diag + 1e-9))[:, :, None] * np.eye(N_PARAMETERS)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        trial = beta + step
        r_new = _fit_residuals(robot, encoders, trial, markers, s, tips, ridge, pose_encoders)
        cost_new = np.einsum("ni,ni->n", r_new, r_new)
        better = cost_new < cost
        beta = np.where(better[:, None], trial, beta)
        r = np.where(better[:, None], r_new, r)
        cost = np.where(better, cost_new, cost)
        damping = np.where(better, damping * 0.3, damping * 10.0)
        if np.all(damping > 1e6):  # no row can improve any more
            break
    return beta


def _marker_rmse(robot: Robot, encoders: np.ndarray, beta: np.ndarray, markers: np.ndarray,
                 s: np.ndarray) -> float:
    """RMS distance (mm) of the markers seen from the body of parameters beta (n, 12)."""
    pts, _ = cubic_frames(robot, encoders, beta, s)
    d2 = np.sum((pts - markers) ** 2, axis=-1)
    return float(np.sqrt(np.nanmean(d2)))


def _ridge(F: np.ndarray, Y: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ridge fit on standardised features: (mean, scale, intercept, coefficients)."""
    mean = F.mean(axis=0)
    scale = F.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    X = (F - mean) / scale
    y0 = Y.mean(axis=0)
    W = np.linalg.solve(X.T @ X + lam * len(X) * np.eye(X.shape[1]), X.T @ (Y - y0))
    return mean, scale, y0, W


#: Lags (rows) of the autocovariances the residual's decay is read from: beyond the fast part.
DECAY_LAG = 4


def _autoregression(body: np.ndarray, delta: np.ndarray, rows: np.ndarray) -> tuple[float, np.ndarray]:
    """Decay a per row and stationary covariance C (12, 12) of the residual.

    The decay is read from the body, not from the parameters: the prior's error at the
    markers ``body`` (r, 3 K) mm of rows r. Its autocovariance ``gamma(k)`` falls fast over the
    first rows (the per-row fit's noise, the prior's misfit along a motion) and then slowly
    (friction states and shape errors that last through holds and motions): the slow part is
    what the filter can carry from one step to the next, so ``a = (gamma(2 L) / gamma(L))^(1/L)``
    with ``L =`` :data:`DECAY_LAG`. The parameters themselves are dominated by combinations the
    markers barely see (the per-row fit's noise), so their lagged covariances say nothing;
    ``C`` is their whole covariance (the start and the stationary spread of the filter).
    """
    C = np.cov(delta.T) + 1e-8 * np.eye(N_PARAMETERS)
    r = body - body.mean(axis=0)

    def gamma(k: int) -> float:
        pairs = np.nonzero(rows[k:] - rows[:-k] == k)[0]
        return float(np.mean(np.sum(r[pairs] * r[pairs + k], axis=1))) if len(pairs) > 1 else 0.0

    g1, g2 = gamma(DECAY_LAG), gamma(2 * DECAY_LAG)
    if g1 <= 0.0 or g2 <= 0.0:
        return 0.0, C
    return float(np.clip((g2 / g1) ** (1.0 / DECAY_LAG), 0.0, 0.999)), C


def _tip_noise(robot: Robot, encoders: np.ndarray, beta: np.ndarray, tips: np.ndarray,
               pose_encoders: np.ndarray | None = None) -> np.ndarray:
    """R (6,): the tracker's noise plus the model's error at the tip, per group (position, direction).

    The noise from second differences ``d2`` of consecutive tip samples (``var = E[d2^2] / 6`` for
    white noise; a smooth motion cancels in them); the model's error from the tip's residual against the
    fitted body at the pose's time (``pose_encoders``, as :func:`fit_shape_parameters`), which is at
    most that (the fit used the tip pose).
    """
    model = _model_tips(robot, encoders, beta, pose_encoders)
    d2 = tips[2:] - 2 * tips[1:-1] + tips[:-2]
    d2 = d2[np.all(np.isfinite(d2), axis=1)]
    res = (model - tips)[np.all(np.isfinite(tips), axis=1)]
    if len(d2) < 2 or len(res) < 2:
        return np.array([0.25] * 3 + [2.5e-5] * 3)  # no tip pose to learn from: a 0.5 mm, 5 mrad tracker
    # The median, not the mean, of d2^2: starts and stops of the motion do not cancel; 0.4549 is
    # the median of a chi-square of one degree of freedom.
    var = np.median(d2**2, axis=0) / (6.0 * 0.4549) + np.mean(res**2, axis=0)
    return np.array([max(float(var[:3].mean()), 1e-4)] * 3 + [max(float(var[3:].mean()), 1e-8)] * 3)


def fit_shape_model(robot: Robot, log: CalibrationLog, runs: list[str] | None = None,
                    fit_ridge: float = FIT_RIDGE) -> ShapeModel:
    """The calibrated model of a calibration log (module docstring's three steps).

    ``runs`` are the ids of the runs the log holds (:attr:`ShapeModel.calibration_runs`);
    ``fit_ridge`` goes to :func:`fit_shape_parameters`.
    """
    enc, s, markers, tips = log.encoders, log.arc_lengths, log.markers, log.tips
    pose = None if log.pose_encoders is None or np.array_equal(log.pose_encoders, enc) else log.pose_encoders
    beta = fit_shape_parameters(robot, enc, markers, s, tips, ridge=fit_ridge, pose_encoders=pose)
    x = actuation_features(robot, enc)
    fit_rmse = _marker_rmse(robot, enc, beta, markers, s)
    use = np.isfinite(markers[..., 0]).any(axis=1)
    rows = np.nonzero(use)[0]
    folds = np.array_split(rows, CV_FOLDS)
    scores = []
    for degree in CV_DEGREES:
        F = polynomial_features(x, degree)
        for lam in CV_RIDGES:
            pred = np.empty_like(beta)
            for fold in folds:
                train = np.setdiff1d(rows, fold)
                mean, scale, y0, W = _ridge(F[train], beta[train], lam)
                pred[fold] = y0 + ((F[fold] - mean) / scale) @ W
            scores.append((_marker_rmse(robot, enc[rows], pred[rows], markers[rows], s), degree, lam))
    best, degree, lam = min(scores)
    F = polynomial_features(x, degree)
    mean, scale, y0, W = _ridge(F[rows], beta[rows], lam)
    prior = y0 + ((F - mean) / scale) @ W
    body = (cubic_frames(robot, enc[rows], beta[rows], s)[0]
            - cubic_frames(robot, enc[rows], prior[rows], s)[0]).reshape(len(rows), -1)
    decay, C = _autoregression(body, (beta - prior)[rows], rows)
    Q = (1.0 - decay**2) * C + 1e-10 * np.eye(N_PARAMETERS)
    R = _tip_noise(robot, enc, beta, tips, pose)
    calibration = {
        "rows": int(len(rows)), "marker_arc_lengths_mm": [float(v) for v in s],
        "runs": list(runs or []), "marker_fit_rmse_mm": fit_rmse, "prior_cv_rmse_mm": best,
        "cv_degree": [d for _, d, _ in scores], "cv_ridge": [float(v) for _, _, v in scores],
        "cv_rmse_mm": [float(v) for v, _, _ in scores],
        # the rows whose tip pose was compared with the model at other encoders than the row's
        "late_tip_pose_rows": 0 if pose is None else int(np.sum(np.any(pose != enc, axis=1)))}
    return ShapeModel(degree=degree, ridge=lam, feature_mean=mean, feature_scale=scale, intercept=y0,
                      coefficients=W, decay=decay, P0=C, Q=Q, R=R, calibration=calibration)


def calibrate(robot: Robot, log_path: str | Path,
              arc_lengths: str | ArrayLike) -> tuple[ShapeModel, CalibrationLog]:
    """Read a calibration log and fit the model; the run id recorded is the log's file name."""
    log = read_calibration_log(log_path, robot, arc_lengths)
    model = fit_shape_model(robot, log, runs=[Path(log_path).name])
    return model, log
