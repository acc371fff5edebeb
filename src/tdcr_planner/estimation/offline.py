"""Offline shape estimation over a long log: stretches of it filtered side by side, checked seam by seam.

The UKF is a recursion, so a log is filtered row after row; done one row at a
time, the numpy overhead of a 4-state filter (about 2 ms a row) makes a
1.8-million-row log take an hour. The filter forgets its start quickly: on the
example recording two filters started 0.3 rad apart agree to 1e-10 rad
after 10 measurements and to the round-off floor (about 1e-11 rad, 1e-14 in
``P``) after 20. So :func:`filter_rows` cuts a block of rows into lanes of
:data:`LANE_ROWS` rows and steps all of them at once
(:meth:`~tdcr_planner.estimation.ukf.ShapeEstimator.step_lanes`): the first
lane continues from the state the block starts in, every other lane starts
:data:`BURN_IN_ROWS` rows early from the filter's initial state, and those
burn-in rows are not written.

That a lane has forgotten its start is checked, not assumed: at every seam
the state a lane reached at the end of its burn-in is compared with the state
the lane before it ended in (``x`` within :data:`SEAM_TOL_X`, ``P`` within
:data:`SEAM_TOL_P`, the same gate count). Where they differ (a burn-in the
filter could not converge in, e.g. with the tracker lost), the lane's rows
are filtered again one at a time from the state before it, until that state
agrees with the lane's own again (``refiltered`` counts those rows). A
written row is thus the serial filter's to within the seam tolerance, which
moves a body point by less than 1e-6 mm (the output's printed precision);
a block of one lane is the serial filter exactly.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .ukf import STATUSES, LaneState, ShapeEstimator

if TYPE_CHECKING:
    from ..model.robot import Robot
    from .csvlog import LogChunk

__all__ = ["LANE_ROWS", "BURN_IN_ROWS", "SEAM_TOL_X", "SEAM_TOL_P", "Filtered", "filter_rows",
           "ShapeBlock", "estimate_chunks"]

#: Rows written per lane.
LANE_ROWS = 512
#: Rows a lane (all but a block's first) is filtered for before its first written row.
BURN_IN_ROWS = 32
#: Largest difference in psi (rad) and in its covariance (rad^2) at which two states agree at a seam.
SEAM_TOL_X = 1e-9
SEAM_TOL_P = 1e-12
#: Rows times body points per output block (bounds the memory of the shape evaluation).
_POINTS_PER_BLOCK = 1 << 13


@dataclass(frozen=True)
class Filtered:
    """The filter over a block of n rows: per row the state ``x`` (n, dim_x), ``status`` (n,) codes into
    :data:`~tdcr_planner.estimation.ukf.STATUSES`, ``refiltered`` (n,) whether the row was
    filtered again serially at a seam that did not agree; ``state`` after the last row (one lane)."""

    x: np.ndarray
    status: np.ndarray
    refiltered: np.ndarray
    state: LaneState


def _agree(a: LaneState, b: LaneState) -> bool:
    return bool(np.abs(a.x - b.x).max() <= SEAM_TOL_X and np.abs(a.P - b.P).max() <= SEAM_TOL_P
                and np.array_equal(a.gated, b.gated))


def filter_rows(est: ShapeEstimator, state: LaneState, fresh: LaneState, z: np.ndarray,
                encoders: np.ndarray, lane_rows: int = LANE_ROWS,
                burn_in: int = BURN_IN_ROWS) -> Filtered:
    """Filter n consecutive rows in lanes (module docstring), one predict + update each.

    ``state`` the state before the first row and ``fresh`` the one burn-in lanes start from (one
    lane each); ``z`` (n, 6) measurements, a NaN row where missing; ``encoders`` (n, 5) mm. An
    estimator that does not forget its start (``est.forgets_start``) runs as one lane: serially.
    """
    n = len(z)
    if not est.forgets_start:
        lane_rows = max(n, 1)
    lanes = max(1, -(-n // lane_rows))
    first = np.arange(lanes) * lane_rows  # each lane's first written row
    lead = burn_in if lanes > 1 else 0
    X = np.empty((n, est.dim_x))
    P = np.empty((n, est.dim_x, est.dim_x))
    gated = np.empty(n, dtype=int)
    status = np.empty(n, dtype=int)
    cur = LaneState(np.concatenate([state.x, np.repeat(fresh.x, lanes - 1, axis=0)]),
                    np.concatenate([state.P, np.repeat(fresh.P, lanes - 1, axis=0)]),
                    np.concatenate([state.gated, np.repeat(fresh.gated, lanes - 1)]),
                    None if state.encoders is None else np.concatenate(
                        [state.encoders, np.full((lanes - 1, 5), np.nan)]))
    seam = cur
    for i in range(lead + min(n, lane_rows)):
        rows = first - lead + i
        active = (rows >= 0) & (rows < n)  # the first lane waits out the others' burn-in
        r = np.clip(rows, 0, n - 1)
        cur, codes = est.step_lanes(cur, z[r], encoders[r], active)
        if i == lead - 1:
            seam = cur
        out = active & (rows >= first)
        w = rows[out]
        X[w], P[w], gated[w], status[w] = cur.x[out], cur.P[out], cur.gated[out], codes[out]
    refiltered = np.zeros(n, dtype=bool)
    for k in range(1, lanes):
        b = int(first[k])
        at = LaneState(X[b - 1:b], P[b - 1:b], gated[b - 1:b], encoders[b - 1:b])
        if _agree(at, seam.lane(k)):
            continue
        for j in range(b, min(b + lane_rows, n)):
            at, codes = est.step_lanes(at, z[j:j + 1], encoders[j:j + 1], np.ones(1, bool))
            refiltered[j] = True
            agreed = _agree(at, LaneState(X[j:j + 1], P[j:j + 1], gated[j:j + 1], encoders[j:j + 1]))
            X[j], P[j], gated[j], status[j] = at.x[0], at.P[0], at.gated[0], codes[0]
            if agreed:
                break
    end = LaneState(X[-1:], P[-1:], gated[-1:], encoders[-1:]) if n else state
    return Filtered(X, status, refiltered, end)


@dataclass(frozen=True)
class ShapeBlock:
    """Output rows of :func:`estimate_chunks`: input ``line`` (n,), ``t`` (n,) s, ``status`` (n,)
    names, ``numbers`` (n, p + 6 m) the shape parameters (p: the estimator's ``state_names``),
    then the estimated and constant-curvature points (mm);
    ``refiltered`` how many of the rows were filtered again at a seam (module docstring)."""

    line: np.ndarray
    t: np.ndarray
    status: list[str]
    numbers: np.ndarray
    refiltered: int


def estimate_chunks(robot: Robot, chunks: Iterable[LogChunk], s: np.ndarray,
                    estimator: ShapeEstimator | None = None, lane_rows: int = LANE_ROWS,
                    burn_in: int = BURN_IN_ROWS) -> Iterator[ShapeBlock]:
    """Run the shape UKF over a log's chunks (:func:`filter_rows` each) and yield the output,
    in blocks of bounded size.

    ``s`` (m,) arc lengths of the output points, mm. ``estimator`` gives the filter's
    parameters and initial state (it is not advanced).
    """
    est = ShapeEstimator(robot) if estimator is None else estimator
    state = fresh = est.lanes(1)
    block = max(1, _POINTS_PER_BLOCK // len(s))
    for chunk in chunks:
        # the update compares each pose with the encoders of its own time (the output: the rows')
        pose = chunk.encoders if chunk.pose_encoders is None else chunk.pose_encoders
        f = filter_rows(est, state, fresh, chunk.z, pose, lane_rows, burn_in)
        state = f.state
        for a in range(0, len(chunk.line), block):
            sl = slice(a, a + block)
            enc = chunk.encoders[sl]
            x = f.x[sl] if chunk.pose_encoders is None else est.states_at(f.x[sl], pose[sl], enc)
            shape = est.model.body_points(enc, x, s)
            cc = robot.body_points(robot.to_configuration(enc), s)
            numbers = np.concatenate([est.model.parameters(enc, x), shape.reshape(len(enc), -1),
                                      cc.reshape(len(enc), -1)], axis=1)
            yield ShapeBlock(chunk.line[sl], chunk.t[sl], [STATUSES[c] for c in f.status[sl]], numbers,
                             int(f.refiltered[sl].sum()))
