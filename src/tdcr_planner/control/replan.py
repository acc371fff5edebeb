"""Online replanning among moving obstacles: check the reference's remainder, find another, splice it.

The closed loop (:class:`~tdcr_planner.control.loop.ClosedLoop`) asks a :class:`Replanner`, in the
background so that its cycles keep their period, whether the remainder of its reference (from
the progress it will have reached when the answer is due to the goal) is still certified against
the obstacles as the tracker predicts them (:func:`~tdcr_planner.planning.certify.certify_moving`
with the prediction's balls, :class:`~tdcr_planner.world.tracking.PredictedBalls`, over the
remainder's own timing). When it is not, the replanner looks for another remainder within the
deadline and returns the best certified one found by then (anytime).

The default planner (:func:`detours`) composes remainders from the reference itself, so that each
is certified against the still obstacles by the reference's own certificate and is continuous in
actuation where it joins (a remainder is a sequence of the reference's own cycles):

- *wait*: hold the current reference point for a while, then go on;
- *retreat*: go back along the reference (the way it came), wait there, then go on.

All candidates are certified in one batch; the one that reaches the goal soonest wins. A planner
is any callable ``planner(request, settings) -> Answer`` (:class:`ReplanRequest`); a slow one is
cut off at the deadline (its late answer is dropped, :class:`ReplanOutcome` says so).

Measured alternatives (the project's results page): an OMPL ``cspace-rrtconnect`` search from
the current configuration did not return a plan within a 150 ms deadline on case 3, so a search
is not the default.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..errors import InputError
from ..planning.certify import MovingClearance, certify_moving
from .reference import Reference

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..world.tracking import MovingBalls

__all__ = ["ReplanSettings", "ReplanRequest", "Candidate", "Answer", "ReplanOutcome", "Replanner", "detours"]


@dataclass(frozen=True)
class ReplanSettings:
    """How the loop replans among moving obstacles.

    Attributes
    ----------
    enabled : bool
        False (``--no-replan``): the reference is never checked nor replaced.
    deadline_ms : float
        How long a replan may take, ms (``--replan-ms``, default 150): its answer is applied this
        long after it was asked for, in whole periods, and a planner still running then is cut off.
    timeout_s : float
        How long progress may stay held without a certified remainder before the run stops with
        :class:`~tdcr_planner.errors.ClearanceLostError` (``--replan-timeout-s``, default 5).
    check_every : int
        Cycles between checks of the remainder while it is certified.
    waits_s, retreats_s : tuple of float
        The waits and the retreats :func:`detours` tries, s.
    tolerance_mm : float
        The certificate's tolerance for these decisions, mm.
    points_per_segment : int
        Backbone samples per segment of these certificates (fewer than a plan's: the bound stays a
        lower bound, looser by the chords' sagitta, and the checks fit the deadline).
    planner : callable(request, settings) -> Answer, optional
        What looks for a remainder (default :func:`detours`).
    """

    enabled: bool = True
    deadline_ms: float = 150.0
    timeout_s: float = 5.0
    check_every: int = 2
    waits_s: tuple[float, ...] = (0.4, 0.8, 1.6, 2.4, 3.2, 4.0)
    retreats_s: tuple[float, ...] = (0.8, 1.6)
    tolerance_mm: float = 0.25
    points_per_segment: int = 6
    planner: Callable[[ReplanRequest, ReplanSettings], Answer] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.deadline_ms, int | float) and 0 < self.deadline_ms <= 60_000):
            raise InputError(f"replan deadline must be in (0, 60000] ms, got {self.deadline_ms!r}")
        if not (isinstance(self.timeout_s, int | float) and 0 < self.timeout_s <= 3600):
            raise InputError(f"replan timeout must be in (0, 3600] s, got {self.timeout_s!r}")
        if not (isinstance(self.check_every, int) and self.check_every >= 1):
            raise InputError(f"check_every must be a whole number >= 1, got {self.check_every!r}")


@dataclass(frozen=True)
class ReplanRequest:
    """What a replan starts from.

    Attributes
    ----------
    cycle : int
        The loop cycle that asked.
    apply_cycle : int
        The cycle the answer is for (``cycle`` plus the deadline in periods).
    t_apply : float
        Run time of that cycle, s.
    progress : int
        The reference cycle the loop will track at ``apply_cycle`` (if it goes on, or holds).
    reference : Reference
    robot : Robot
    balls : MovingBalls
        The moving obstacles' prediction, frozen at the request.
    clearance_mm : float
        The required gap, mm.
    deformation : tuple of ndarray, optional
        ``(arc_lengths (m,), offsets (m, 3))`` mm: how far the estimated body is from the model's
        at the request (:func:`~tdcr_planner.planning.certify.certify_moving`; taken to persist).
    deadline : float
        ``time.monotonic()`` by which the answer is due.
    """

    cycle: int
    apply_cycle: int
    t_apply: float
    progress: int
    reference: Reference
    robot: Robot
    balls: MovingBalls
    clearance_mm: float
    deadline: float
    deformation: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Candidate:
    """A remainder: ``indices`` into the reference's cycles, from the request's progress on (the
    first is that progress, so the actuation is continuous), and what it is."""

    indices: np.ndarray
    kind: str


class Answer(NamedTuple):
    """A planner's answer: the certified gap of the remainder as it was to the moving obstacles
    (mm) and the obstacle holding it (-1: none), and the remainder to splice in when that gap is
    below the clearance (None: none found)."""

    remainder_mm: float
    obstacle: int
    candidate: Candidate | None


@dataclass(frozen=True)
class ReplanOutcome:
    """A replan's answer as the loop takes it.

    Attributes
    ----------
    request : ReplanRequest
    answer : Answer or None
        None: the planner was still running at the deadline (cut off, its answer dropped).
    latency_ms : float
        Compute time of the replan, ms (NaN when cut off).
    """

    request: ReplanRequest
    answer: Answer | None
    latency_ms: float

    @property
    def certified(self) -> bool:
        """The remainder as it was is still certified (nothing to change)."""
        return self.answer is not None and self.answer.remainder_mm >= self.request.clearance_mm


def _remainders(reference: Reference, p: int, settings: ReplanSettings) -> list[tuple[str, np.ndarray]]:
    """The candidate remainders from reference cycle ``p`` (kind, indices into the reference's
    cycles): as it is first, then with waits and with retreats and waits, shortest first."""
    period, last = reference.period, reference.cycles - 1
    ahead = np.arange(p, last + 1)
    waits = [max(1, round(w / period)) for w in settings.waits_s]
    out = [(f"wait {m * period:.1f} s", np.concatenate([np.full(m, p), ahead])) for m in waits]
    for r_s in settings.retreats_s:
        r = min(round(r_s / period), p)
        if r < 1:
            continue
        back = np.arange(p, p - r - 1, -1)  # p, p-1, ..., p-r
        out += [(f"retreat {r * period:.1f} s, wait {m * period:.1f} s",
                 np.concatenate([back, np.full(m, p - r), np.arange(p - r + 1, last + 1)])) for m in waits]
    return [("keep", ahead)] + sorted(out, key=lambda option: len(option[1]))


#: Candidates certified together: small batches, so that the first certified one (the soonest)
#: ends the search early and the deadline is checked often.
_BATCH = 4


def detours(request: ReplanRequest, settings: ReplanSettings) -> Answer:
    """The default planner (module docstring): the remainder's certified gap and, when it is below
    the clearance, the certified candidate that ends soonest (None when none does by the deadline).

    The candidates are certified shortest first, a few at a time, the deadline checked between:
    the first certified one is the answer.
    """
    ref, p = request.reference, request.progress
    q = request.robot.to_configuration(ref.actuation)
    options = _remainders(ref, p, settings)

    def certified(batch: list[tuple[str, np.ndarray]]) -> MovingClearance:
        motions = [(q[idx], request.t_apply + ref.period * np.arange(len(idx))) for _, idx in batch]
        return certify_moving(request.robot, request.balls, motions, required_mm=request.clearance_mm,
                              tolerance_mm=settings.tolerance_mm, deformation=request.deformation,
                              points_per_segment=settings.points_per_segment)

    keep = certified(options[:1])
    gap, obstacle = float(keep.min_clearance_mm[0]), int(keep.obstacle[0])
    if gap >= request.clearance_mm:
        return Answer(gap, obstacle, None)
    for start in range(1, len(options), _BATCH):
        if time.monotonic() > request.deadline:
            break
        batch = options[start:start + _BATCH]
        ok = np.flatnonzero(certified(batch).min_clearance_mm >= request.clearance_mm)
        if len(ok):
            kind, idx = batch[ok[0]]
            return Answer(gap, obstacle, Candidate(idx, kind))
    return Answer(gap, obstacle, None)


class Replanner:
    """Runs replans one at a time (:meth:`submit`, :meth:`outcome`).

    On a real-time link a replan runs in a background thread while the loop keeps its period, and
    a planner still running at the deadline is cut off (its answer dropped). In simulation (not
    real time) it runs when its answer is due, with its whole deadline to itself, so that a run
    does not depend on the machine's speed or load; an answer that took longer than the deadline
    is dropped as well.

    Parameters
    ----------
    settings : ReplanSettings
        With its planner (default :func:`detours`).
    realtime : bool
        Whether the loop runs in real time (its link's ``realtime``).
    """

    def __init__(self, settings: ReplanSettings, realtime: bool) -> None:
        self.settings = settings
        self.realtime = realtime
        self.planner = detours if settings.planner is None else settings.planner
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tdcr-replan") if realtime else None
        self._request: ReplanRequest | None = None
        self._future: Future[tuple[Answer, float]] | None = None
        self._late: Future[tuple[Answer, float]] | None = None  # a cut-off planner still running

    @property
    def busy(self) -> bool:
        """A request is pending (its answer not yet taken by :meth:`outcome`), or a planner cut off
        at its deadline still runs (a new request would only wait behind it)."""
        if self._late is not None and self._late.done():
            self._late = None
        return self._request is not None or self._late is not None

    def _work(self, request: ReplanRequest) -> tuple[Answer, float]:
        t0 = time.perf_counter()
        answer = self.planner(request, self.settings)
        return answer, 1e3 * (time.perf_counter() - t0)

    def submit(self, request: ReplanRequest) -> None:
        """Start a replan (RuntimeError when one is pending)."""
        if self._request is not None:
            raise RuntimeError("a replan is pending: take its outcome() first")
        self._request = request
        if self._pool is not None:
            self._future = self._pool.submit(self._work, request)

    def outcome(self, cycle: int) -> ReplanOutcome | None:
        """The pending replan's answer once ``cycle`` has reached its ``apply_cycle`` (None before,
        and on a real-time link while it runs before its deadline). A planner still running at the
        deadline, or whose answer came later, is cut off (``answer`` None)."""
        request = self._request
        if request is None or cycle < request.apply_cycle:
            return None
        budget = 1e-3 * self.settings.deadline_ms
        if self._future is None:  # simulation: the replan runs now, with its deadline from now
            request = dataclasses.replace(request, deadline=time.monotonic() + budget)
            answer, ms = self._work(request)
            self._request = None
            return ReplanOutcome(request, None if ms > 1e3 * budget else answer, ms)
        future = self._future
        if not future.done():
            if time.monotonic() < request.deadline:
                return None
            # Its thread runs on (a thread cannot be stopped): no request is made until it ends.
            self._request, self._future, self._late = None, None, future
            return ReplanOutcome(request, None, math.nan)
        self._request = self._future = None
        answer, ms = future.result()
        return ReplanOutcome(request, answer, ms)

    def close(self) -> None:
        """Stop taking requests; a running planner is not waited for."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
