"""What a closed-loop session records: the run log's rows and the numbers its result sums up.

:class:`~tdcr_planner.control.loop.ClosedLoop` hands each cycle to a :class:`RunRecorder`, which
writes the run log (:mod:`tdcr_planner.io.runlog`: one flushed row per cycle, written before the
cycle's command leaves) and keeps what :class:`~tdcr_planner.control.loop.RunResult` reports
(compute times, controller statuses, missing feedback, the true gaps). To record more (a second
file, a live view), subclass it, override a hook and call ``super()``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..io.runlog import BODY_POINTS, CycleRecord, RunLog, check_new_log, log_columns, log_row, write_meta
from ..link.base import REAL_ROBOT_MARKERS
from ..sim.truth import GapRecord

if TYPE_CHECKING:
    from ..io.feedback import Feedback
    from ..io.runlog import LogRow
    from .cycle import Cycle, LoopView

__all__ = ["RunRecorder"]


class RunRecorder:
    """Record the cycles of one closed-loop session.

    Parameters
    ----------
    log_path : path, optional
        CSV run log (:func:`tdcr_planner.io.runlog.log_columns`) with its ``.meta.json``, opened
        once the robot answered and stood at the start (:meth:`begin`).
    overwrite : bool
        Replace an existing log (else InputError here, before anything moves).
    markers : array_like, shape (K,), optional
        Arc lengths of body markers, mm from the start of segment 1 (trusted: checked by
        :func:`tdcr_planner.simulate`): each row also holds the link's true body there
        (:meth:`RobotLink.true_body <tdcr_planner.link.base.RobotLink.true_body>`, columns
        ``m1_x .. mK_z``). InputError in :meth:`begin` when the link has no true body.
    callback : callable(k, row), optional
        Called with each cycle's log row once its command has left; an exception it raises
        ends the run.

    Attributes
    ----------
    estimator_ms, refiner_ms : list of float
        Compute time of each cycle, ms.
    status_counts : Counter
        Controller status -> cycles.
    missing_feedback : int
        Cycles without a tip measurement.
    min_est_clearance_mm, min_est_clearance_lower_mm : float
        Smallest estimated gap, and smallest gap lower bound, so far (inf without obstacles or
        cycles), mm.
    gaps : GapRecord or None
        The true gaps per obstacle (None before :meth:`begin`).
    true_gap_rows : list of ndarray, shape (K,)
        The true gaps of each cycle, and of the state after the last command.
    final_tip : ndarray, shape (3,) or None
        The last true tip, else the last measured one, mm.
    """

    def __init__(self, log_path: str | Path | None = None, *, overwrite: bool = True,
                 markers: ArrayLike | None = None,
                 callback: Callable[[int, LogRow], None] | None = None) -> None:
        if log_path is not None and not overwrite:
            check_new_log(log_path)  # before anything moves
        self.log_path = None if log_path is None else Path(log_path)
        self.overwrite = overwrite
        self.markers = None if markers is None else np.asarray(markers, dtype=float).reshape(-1)
        self.callback = callback
        self.estimator_ms: list[float] = []
        self.refiner_ms: list[float] = []
        self.status_counts: Counter = Counter()
        self.missing_feedback = 0
        self.min_est_clearance_mm = self.min_est_clearance_lower_mm = float("inf")
        self.gaps: GapRecord | None = None
        self.true_gap_rows: list[np.ndarray] = []
        self.final_tip: np.ndarray | None = None
        self._last_true_tip: np.ndarray | None = None
        self._loop: LoopView | None = None
        self._log: RunLog | None = None
        self._row: dict[str, Any] | None = None

    def begin(self, loop: LoopView) -> None:
        """The session is up (the robot answered at the plan's start): open the log."""
        self._loop = loop
        self.gaps = GapRecord(loop.scene.n_obstacles, loop.scene.clearance)
        if self.markers is not None and loop.link.true_body(self.markers) is None:
            raise InputError(f"markers: the robot link gives no true body; {REAL_ROBOT_MARKERS}")
        # Opened only now: a link that fails to start must not have cost an earlier log its content.
        if self.log_path is None:
            return
        n_markers = 0 if self.markers is None else len(self.markers)
        columns = log_columns(loop.scene.n_obstacles, n_markers, tracked=loop.world is not None)
        self._log = RunLog(self.log_path, columns, overwrite=self.overwrite)
        plan, link = loop.plan, loop.link
        marked = {} if self.markers is None else {"marker_arc_lengths_mm": self.markers.tolist()}
        write_meta(self.log_path, {"controller": loop.controller.name, "period_s": link.period,
                                   "realtime_link": link.realtime, "plan_method": plan.method,
                                   "plan_seed": plan.seed, "plan_metrics": plan.metrics.to_dict(),
                                   "robot": plan.robot.to_dict(), "scene": loop.scene.to_dict(),
                                   "body_points": BODY_POINTS, "loop_settings": loop.settings.to_dict(),
                                   **marked})

    def record(self, cycle: Cycle) -> None:
        """One cycle, before its command leaves (so the log holds every command that left)."""
        self.estimator_ms.append(cycle.estimator_ms)
        self.refiner_ms.append(cycle.refiner_ms)
        self.status_counts[cycle.result.status] += 1
        if cycle.measurement is None:
            self.missing_feedback += 1
        else:
            self.final_tip = cycle.measurement[:3]
        if cycle.est_gaps.size:
            self.min_est_clearance_mm = min(self.min_est_clearance_mm, float(cycle.est_gaps.min()))
        if cycle.est_gap_lower is not None and cycle.est_gap_lower.size:
            self.min_est_clearance_lower_mm = min(self.min_est_clearance_lower_mm,
                                                  float(cycle.est_gap_lower.min()))
        self._truth(cycle.true_gaps, cycle.true_body)
        self._row = None
        if self._log is not None or self.callback is not None:
            self._row = log_row(self._cycle_record(cycle))
            if self._log is not None:
                self._log.write(self._row)

    def settling(self, cycle: Cycle) -> LogRow:
        """One cycle of the pre-flight's settling window (negative index; its command holds the
        start): a log row, but none of the run's numbers (nor the callback's). The pre-flight logs
        its rows when it ends, however long it held (``ClosedLoop._preflight``). Returns the row."""
        row = log_row(self._cycle_record(cycle))
        if self._log is not None:
            self._log.write(row)
        return row

    def sent(self, cycle: Cycle) -> None:
        """The cycle's command has left: the callback sees its row."""
        if self.callback is not None and self._row is not None:
            self.callback(cycle.index, self._row)

    def final(self, feedback: Feedback | None, true_gaps: np.ndarray | None,
              true_body: np.ndarray | None) -> None:
        """The state after the last command (no row: no command follows it)."""
        self._truth(true_gaps, true_body)
        if feedback is not None and feedback.tip_position is not None:
            self.final_tip = np.asarray(feedback.tip_position, dtype=float)

    def close(self) -> None:
        """Close the log (idempotent); what was recorded stays readable."""
        if self._log is not None:
            self._log.close()
            self._log = None

    @property
    def tip(self) -> np.ndarray | None:
        """The run's last tip, mm: the true one when known, else the measured one."""
        return self._last_true_tip if self._last_true_tip is not None else self.final_tip

    def _truth(self, true_gaps: np.ndarray | None, true_body: np.ndarray | None) -> None:
        if true_gaps is not None and true_body is not None and self.gaps is not None:  # both or neither
            self.true_gap_rows.append(true_gaps)
            self.gaps.add(true_gaps)
            self._last_true_tip = true_body[-1]

    def _cycle_record(self, cycle: Cycle) -> CycleRecord:
        loop = self._loop
        assert loop is not None  # begin() came first
        res, ref = cycle.result, loop.reference
        x_est = loop.controller.shape_state(cycle.est_body)
        kk = min(max(cycle.progress, 0), ref.cycles - 1)
        markers = None if self.markers is None else loop.link.true_body(self.markers)
        est = loop.estimator
        # the state at the row's encoders, as its est_body (the update took a late pose's encoders)
        psi = est.states_at(est.x[None], est.encoders[None], np.asarray(cycle.encoders)[None])[0]
        return CycleRecord(
            cycle=cycle.index, t=cycle.index * ref.period, feedback=cycle.feedback, status=res.status,
            message=None if res.success else res.message, sqp_iterations=res.nit, encoders=cycle.encoders,
            command=res.command, sent=cycle.sent, reference=cycle.window.actuation[0],
            ukf_status=est.last_update_status, psi=psi, est_body=cycle.est_body,
            est_tip=x_est[:3], est_mid=x_est[3:], ref_tip=ref.tip[kk], ref_mid=ref.mid[kk],
            est_gaps=cycle.est_gaps, true_body=cycle.true_body, true_gaps=cycle.true_gaps,
            estimator_ms=cycle.estimator_ms, refiner_ms=cycle.refiner_ms, markers=markers,
            est_gap_sigma=cycle.est_gap_sigma, est_gap_lower=cycle.est_gap_lower, obstacles=cycle.obstacles,
            remainders=None if loop.world is None else loop.world.stats.used,
            pose_encoders=cycle.pose_encoders)
