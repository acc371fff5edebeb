"""The execution engine of campaigns and ``reproduce``: in-process, or on a ``dask.distributed`` cluster.

:class:`Engine` runs one function over many items and hands the results back
to the client as they finish (:meth:`Engine.run`) or in order
(:meth:`Engine.map`). ``Engine()`` (one worker) runs in this process, one item
after the other; ``Engine(workers=N)`` starts a LocalCluster of N worker
processes with one thread each; ``Engine(scheduler="tcp://host:8786")``
uses a running cluster. The function and its items are pickled to the
workers, so they must be importable there (``tdcr_planner`` installed) and
carry their data by value.

On a cluster, an item whose worker dies, or that runs longer than
``timeout_s``, is reported as a failed attempt and run once more; the
worker process of a timed-out item is ended (a thread cannot be stopped)
and its nanny starts a fresh one. The LocalCluster is set up so that a
worker holds only the item it is running and a single worker death fails
the item at once (Dask's own retries are off: the engine's one retry is the
one the caller sees). In process there is
no timeout and no retry: a planner's own time budget is the only limit.
"""

from __future__ import annotations

import ctypes
import logging
import os
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from ..errors import ConfigError

__all__ = ["Engine", "TaskResult", "TaskFailed"]

_T = TypeVar("_T")  # an item
_R = TypeVar("_R")  # what the function returns for it

_START_TOPIC = "tdcr-planner-task-start"


@dataclass
class TaskResult:
    """One finished attempt of an item.

    Attributes
    ----------
    index : int
        Position of the item in the input.
    value : Any
        The function's return value (None for a failed attempt).
    failure : str
        "" on success, "timeout" or "crash" (the worker died) otherwise.
    message : str
        What happened, for a failure.
    attempt : int
        1 for the first run of the item, 2 for its retry.
    final : bool
        False for a failed first attempt that is being retried.
    """

    index: int
    value: Any = None
    failure: str = ""
    message: str = ""
    attempt: int = 1
    final: bool = True


class TaskFailed(RuntimeError):
    """An item failed (worker death or timeout) on its retry too."""


def _run_task(func: Callable[[Any], Any], item: Any, token: str) -> Any:
    """On a worker: announce the start (the client times the item from it), then run it."""
    from distributed import get_worker

    worker = get_worker()
    worker.log_event(_START_TOPIC, {"token": token, "worker": worker.address})
    return func(item)


#: glibc's mallopt parameters (malloc.h) as a worker sets them. M_MMAP_THRESHOLD (-3): blocks from
#: this size up are mapped and unmapped one by one (glibc starts at 128 KiB and raises it as mapped
#: blocks are freed, unless any of these options is set, as Dask's MALLOC_TRIM_THRESHOLD_ does).
#: M_TRIM_THRESHOLD (-1): free memory at a heap's top above which it is handed back (Dask: 64 KiB).
#: M_TOP_PAD (-2): the slack the main heap grows by (glibc: 128 KiB). The values are where glibc's own
#: dynamic thresholds end (mmap at most 32 MiB, trim twice that): a lower mmap threshold brings the
#: fresh mappings back once the planners' batched arrays outgrow it.
_HEAP_OPTIONS = {-3: 32 << 20, -1: 64 << 20, -2: 16 << 20}


def _tune_heap() -> bool:
    """Make glibc reuse its heaps for the planners' arrays (``_HEAP_OPTIONS``); False if not glibc.

    On a Dask worker plan() ran slower than in the client process on the
    same runs (``benchmarks/README.md``, measurement history): its mmap
    threshold is frozen at 128 KiB (Dask sets a trim threshold), so every
    array of 128 KiB or more was a fresh mapping, zeroed page by page, and
    the heaps were trimmed and regrown at every free. With these options a
    worker alone plans at the client's speed (two side by side: see
    :data:`_TIMERS_MS`).
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl): nothing to tune
        return False
    return all([bool(mallopt(option, value)) for option, value in _HEAP_OPTIONS.items()])


#: Periods (ms) of the Dask servers' housekeeping timers during a campaign: the event loop's health
#: tick (Dask: 20 ms), the system monitor (500 ms) and the memory monitor (100 ms). At Dask's
#: periods the scheduler, the nannies and the workers of a 2-worker LocalCluster woke about 300
#: times a second, and each wake-up on a full machine preempts a planner, so two workers side by
#: side planned slower than two plain processes; these periods take most of that back
#: (``benchmarks/README.md``, measurement history). The dashboard's figures get coarser; the
#: memory limit is still checked every second.
_TIMERS_MS = {"tick": 1000, "monitor": 5000, "memory_monitor": 1000}
#: The same as Dask configuration, for the servers of a LocalCluster the engine starts (its nannies
#: hand it to the worker processes they start again after a crash or a timeout too), with the
#: workers' profiler off.
_CLUSTER_CONFIG = {"distributed.admin.tick.interval": f"{_TIMERS_MS['tick']}ms",
                 "distributed.admin.system-monitor.interval": f"{_TIMERS_MS['monitor']}ms",
                 "distributed.worker.memory.monitor-interval": f"{_TIMERS_MS['memory_monitor']}ms",
                 "distributed.worker.profile.enabled": False}


def _setup_worker(dask_worker: Any) -> bool:
    """On a worker's event loop: set the process up for planning (``Client.run`` passes ``dask_worker``).

    The worker's statistical profiler is stopped (a stack sample every 10 ms,
    for a dashboard nobody reads here, taking the interpreter from the
    planner), its housekeeping timers slowed to :data:`_TIMERS_MS`, glibc is
    told to reuse its heaps, and the planners are imported (seconds the first
    item would otherwise pay). Done here rather than in the LocalCluster's
    configuration so that the workers of a cluster the campaign did not start
    get the same. It reaches the workers of the moment only: a worker that a
    nanny starts again after a crash or a timeout has the LocalCluster's
    configuration (:data:`_CLUSTER_CONFIG`) but glibc's default heap, and on a
    cluster the campaign did not start, Dask's defaults throughout (a
    WorkerPlugin would reach it, but with one registered an item of the
    engine's retry test died with its restarted worker).
    Returns whether the heap was tuned (:func:`_tune_heap`).
    """
    from . import worker  # noqa: F401

    for name in ("profile", "profile-cycle"):
        if name in dask_worker.periodic_callbacks:
            dask_worker.periodic_callbacks[name].stop()
    for name, period in _TIMERS_MS.items():
        if name in dask_worker.periodic_callbacks:  # tornado reads the period at every rescheduling
            dask_worker.periodic_callbacks[name].callback_time = period
    return _tune_heap()


async def _end_worker() -> None:
    """On a worker's event loop: end its process now (a coroutine, so that the client need not wait)."""
    os._exit(1)


class Engine:
    """Runs ``func(item)`` for many items, in process or on a Dask cluster.

    Parameters
    ----------
    workers : int, optional
        Worker processes of an embedded LocalCluster (default: this machine's
        cores). 1 runs in this process.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``); then
        ``workers`` must not be given.
    timeout_s : float, optional
        Longest run of one item on a cluster, s (None: no limit).

    Use it as a context manager (re-entrant): the cluster stops at the end of the outermost block.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 timeout_s: float | None = None) -> None:
        if scheduler is not None and workers is not None:
            raise ConfigError("give --workers or --scheduler, not both")
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        if timeout_s is not None and not 0 < timeout_s < float("inf"):
            raise ConfigError(f"the run timeout must be a finite number > 0 s, got {timeout_s}")
        self.scheduler = scheduler
        self.workers = workers if workers is not None else (None if scheduler else os.cpu_count() or 1)
        self.timeout_s = timeout_s
        self._client: Any = None
        self._cluster: Any = None
        self._starts: dict[str, tuple[float, str]] = {}
        self._depth = 0

    @property
    def in_process(self) -> bool:
        """Whether items run in this process (one worker, no scheduler)."""
        return self.scheduler is None and self.workers == 1

    def describe(self) -> str:
        """One phrase: where the items run."""
        if self.in_process:
            return "in process"
        if self.scheduler is not None:
            return f"Dask cluster at {self.scheduler}"
        return f"local Dask cluster of {self.workers} worker processes"

    def __enter__(self) -> Engine:
        # Re-entrant: a caller may hold the cluster open across several campaigns or tables.
        if not self.in_process and self._client is None:
            self._start()
        self._depth += 1
        return self

    def _start(self) -> None:
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler, timeout="5s")
            except OSError as exc:
                raise ConfigError(f"--scheduler {self.scheduler}: cannot connect ({exc})") from None
        else:
            # allowed-failures 0: one worker death fails the item (the engine retries it once, visibly);
            # worker-saturation 1.0: what the scheduler holds waits there, not on the workers; no work
            # stealing (a worker never holds a second item to steal, see _run_dask); the servers' timers
            # slowed (_TIMERS_MS: the scheduler and the nannies run in this process, on the cores the
            # workers plan on). The workers themselves are set up by _setup_worker.
            with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                                  "distributed.scheduler.worker-saturation": 1.0,
                                  "distributed.scheduler.work-stealing": False, **_CLUSTER_CONFIG}):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=":0", silence_logs=logging.CRITICAL)
            self._client = Client(self._cluster)
        self._client.subscribe_topic(_START_TOPIC, self._on_start)
        self._client.run(_setup_worker)

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth > 0:
            return
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def _on_start(self, event: tuple[float, dict[str, str]]) -> None:
        # Runs on the client's event-loop thread; the dict update is atomic.
        msg = event[1]
        self._starts[msg["token"]] = (time.monotonic(), msg["worker"])

    def run(self, func: Callable[[_T], object], items: Iterable[_T]) -> Iterator[TaskResult]:
        """``func(item)`` for every item, yielded as they finish (failed attempts included).

        An exception raised by ``func`` is raised here, as it would be in a
        loop. ``func`` must be a module-level function (it is pickled by name).
        """
        items = list(items)
        if self.in_process:
            for i, item in enumerate(items):
                yield TaskResult(i, func(item))
            return
        if self._client is None:
            raise RuntimeError("use the Engine in a with block")
        yield from self._run_dask(func, items)

    def _submit(self, func: Callable[[Any], Any], item: Any, index: int, attempt: int) -> Any:
        token = f"tdcr-{index}-{attempt}-{uuid.uuid4().hex}"
        return self._client.submit(_run_task, func, item, token, key=token, pure=False)

    def _run_dask(self, func: Callable[[Any], Any], items: list[Any]) -> Iterator[TaskResult]:
        from distributed import KilledWorker, wait

        # Items are handed to the scheduler only as workers are free (no more in flight than live
        # worker threads): a worker then never holds an item behind the one it runs, which would die
        # with it when it crashes or is ended for a timeout, and a campaign of any size costs the
        # scheduler only what runs.
        waiting = deque((i, 1) for i in range(len(items)))
        pending: dict[Any, tuple[int, int]] = {}
        poll = 1.0 if self.timeout_s is None else min(1.0, self.timeout_s / 10)
        try:
            while waiting or pending:
                self._fill(func, items, waiting, pending)
                if not pending:
                    time.sleep(poll)  # no worker yet (one is starting, or the cluster has none)
                    continue
                try:
                    done = wait(list(pending), timeout=poll, return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    done = set()
                out: list[TaskResult] = []
                failed: list[tuple[int, int, str, str]] = []
                for fut in done:
                    if fut.status not in ("finished", "error"):
                        continue  # "lost": its worker died before the result was fetched; Dask reruns it
                    index, attempt = pending.pop(fut)
                    self._starts.pop(fut.key, None)
                    if fut.status == "finished":
                        out.append(TaskResult(index, fut.result(), attempt=attempt))
                        fut.release()  # the worker forgets it: a worker lost later has nothing to recompute
                        continue
                    exc = fut.exception()
                    fut.release()
                    if not isinstance(exc, KilledWorker):
                        raise exc
                    failed.append((index, attempt, "crash",
                                   f"the worker running it died ({exc.last_worker.address})"))
                for fut in self._timed_out(pending):
                    index, attempt = pending.pop(fut)
                    self._starts.pop(fut.key, None)
                    failed.append((index, attempt, "timeout",
                                   f"stopped after the run timeout of {self.timeout_s:g} s"))
                for index, attempt, failure, message in failed:
                    out.append(TaskResult(index, None, failure, message, attempt, attempt >= 2))
                    if attempt < 2:
                        waiting.appendleft((index, attempt + 1))
                # The freed workers get their next items before the caller handles these results (writes
                # a database row, a plan file): they need not wait for it.
                self._fill(func, items, waiting, pending)
                yield from out
        finally:
            for fut in pending:  # an abandoned campaign leaves nothing running
                fut.cancel()

    def _fill(self, func: Callable[[Any], Any], items: list[Any], waiting: deque[tuple[int, int]],
              pending: dict[Any, tuple[int, int]]) -> None:
        """Submit waiting (index, attempt) items while live worker threads outnumber the items in flight."""
        free = sum(self._client.nthreads().values()) - len(pending)
        for _ in range(min(free, len(waiting))):
            index, attempt = waiting.popleft()
            pending[self._submit(func, items[index], index, attempt)] = (index, attempt)

    def _timed_out(self, pending: dict[Any, tuple[int, int]]) -> list[Any]:
        """Futures running longer than the timeout: cancelled, and their worker processes ended."""
        if self.timeout_s is None:
            return []
        now, out, workers = time.monotonic(), [], set()
        for fut in pending:
            started = self._starts.get(fut.key)
            if started is not None and now - started[0] > self.timeout_s and fut.status == "pending":
                out.append(fut)
                workers.add(started[1])
        if workers:
            # Ended at once, from its event loop (the running thread cannot be stopped); its nanny starts
            # a fresh one. Client.restart_workers would first wait for the running item to finish.
            self._client.run(_end_worker, workers=sorted(workers), wait=False)
            # Cancelled only once the worker is gone: cancelled while it still ran, the item would free
            # it in the scheduler's eyes, and the next item sent there would die with it.
            deadline = time.monotonic() + 30.0
            while workers & set(self._client.nthreads()) and time.monotonic() < deadline:
                time.sleep(0.05)
        for fut in out:
            fut.cancel()
        return out

    def map(self, func: Callable[[_T], _R], items: Iterable[_T],
            progress: Callable[[float, str], None] | None = None) -> list[_R]:
        """``[func(item) for item in items]``, on the engine; ``progress(fraction, text)`` per finished item.

        Raises TaskFailed when an item's retry fails too.
        """
        items = list(items)
        out: list[Any] = [None] * len(items)
        done = 0
        for res in self.run(func, items):
            if res.failure and res.final:
                raise TaskFailed(f"item {res.index} failed twice: {res.message}")
            if not res.failure:
                out[res.index] = res.value
                done += 1
                if progress is not None:
                    progress(done / max(len(items), 1), f"{done}/{len(items)} done")
        return out
