"""A run recorder that also writes an MCAP recording and serves the live view (``run --mcap``, ``--live``).

:class:`StreamRecorder` is a :class:`~tdcr_planner.control.recorder.RunRecorder` (the CSV log,
when given, is written as always) that hands each cycle's log row, once its command has left,
to a :class:`~tdcr_planner.recording.worker.StreamWorker`: the messages are built, encoded, written
and served in that worker's process, off the control path.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from numpy.typing import ArrayLike

from ..control.recorder import RunRecorder
from .worker import StreamWorker, parse_live

if TYPE_CHECKING:
    from ..control.cycle import Cycle, LoopView
    from ..io.runlog import LogRow

__all__ = ["StreamRecorder"]


class StreamRecorder(RunRecorder):
    """Record a session to the CSV log (optional), an MCAP file and/or a live Foxglove view.

    Parameters
    ----------
    log_path, overwrite, markers, callback
        As :class:`RunRecorder`'s; ``overwrite`` applies to ``mcap`` too.
    mcap : path, optional
        MCAP file of the channels :data:`~tdcr_planner.recording.run_messages.CHANNELS`.
    live : str, optional
        ``[HOST:]PORT`` of the Foxglove WebSocket server (default host 127.0.0.1; port 0: a free
        one, :attr:`live_port`). It listens from construction, so a viewer can connect before the
        run starts, and stops at :meth:`close`.

    Raises
    ------
    InputError
        ``live`` is not an address, cannot be served, or ``mcap`` exists without ``overwrite``.
    """

    def __init__(self, log_path: str | Path | None = None, *, mcap: str | Path | None = None,
                 live: str | None = None, overwrite: bool = True, markers: ArrayLike | None = None,
                 callback: Callable[[int, LogRow], None] | None = None) -> None:
        self._user_callback = callback
        # The parent's callback is how a row reaches a hook once its command has left.
        super().__init__(log_path, overwrite=overwrite, markers=markers, callback=self._forward)
        self.mcap_path = None if mcap is None else Path(mcap)
        self._worker = StreamWorker(mcap, None if live is None else parse_live(live), overwrite)

    @property
    def live_port(self) -> int | None:
        """The port the live view listens on (None without ``live``)."""
        return self._worker.live_port

    def begin(self, loop: LoopView) -> None:
        super().begin(loop)
        self._worker.start_run(loop.plan.robot.to_dict(), loop.scene.to_dict(), loop.link.period)

    def close(self) -> None:
        """Close the log, then let the worker finish the MCAP file and stop the server (idempotent)."""
        try:
            super().close()
        finally:
            self._worker.close()

    def settling(self, cycle: Cycle) -> LogRow:
        # The recording holds the pre-flight's rows as the CSV log does.
        row = super().settling(cycle)
        self._worker.put(row)
        return row

    def _forward(self, k: int, row: LogRow) -> None:
        self._worker.put(row)
        if self._user_callback is not None:
            self._user_callback(k, row)
