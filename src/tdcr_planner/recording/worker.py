"""The recording and the live view of a running loop, in a process of their own.

Turning a cycle's row into ROS 2 messages and encoding them takes milliseconds of Python, as
long as a cycle's whole budget at 100 Hz; in a thread it would hold the interpreter lock the
control loop needs. :class:`StreamWorker` runs that work, the MCAP file
(:class:`~tdcr_planner.recording.mcap_log.McapLog`) and the Foxglove server
(:class:`~tdcr_planner.recording.live.LiveServer`) in a child process: the loop only pickles each
row (a dict of numbers) and writes it to a pipe. No thread of the loop's process takes part: a
``multiprocessing.Queue`` pickles in a feeder thread of its own, which competes with the loop for
the interpreter lock and, on a busy machine, may be descheduled while it holds it. The write never
blocks: what the pipe cannot take yet waits in the parent's buffer for the next row. Every row
put reaches the file: :meth:`close` sends the rest and waits for the child to read it all.
"""

from __future__ import annotations

import contextlib
import fcntl
import multiprocessing
import os
import pickle
import select
import struct
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = ["DEFAULT_HOST", "StreamWorker", "parse_live"]

# Forked, not spawned: a spawned child imports the caller's main module again, which a script
# without an ``if __name__ == "__main__"`` guard does not survive. The worker is started before
# the link opens (simulate, run), while the process runs no thread of its own.
_CONTEXT = multiprocessing.get_context("fork")
_STARTUP_TIMEOUT_S = 120.0
_DRAIN_TIMEOUT_S = 600.0
_NICENESS = 10
#: Capacity asked of the pipe to the child, bytes (Linux's F_SETPIPE_SZ; its default is 64 KiB),
#: so that a child busy for a moment leaves the rows in the kernel, not the parent's buffer.
_PIPE_BYTES = 1 << 20
_FRAME = struct.Struct("<Q")  # each pickled item is preceded by its length

#: Where ``--live PORT`` binds: this machine only; a viewer elsewhere needs ``--live 0.0.0.0:PORT``.
DEFAULT_HOST = "127.0.0.1"


def parse_live(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port), port 0 meaning any free one; InputError naming a bad value."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not host or not 0 <= number <= 65535:
        raise InputError(f"--live: expected [HOST:]PORT with PORT in 0..65535, got {text!r}")
    return host, number


class StreamWorker:
    """A child process writing the MCAP file and/or serving the live view of one run.

    Parameters
    ----------
    mcap : path, optional
        MCAP file to write.
    live : (host, port), optional
        Address of the Foxglove WebSocket server (port 0: a free one, see :attr:`live_port`).
    overwrite : bool
        Replace an existing ``mcap`` (else InputError here).

    Raises
    ------
    InputError
        The file exists (without ``overwrite``), or the address cannot be served (the child's
        word, awaited here); both before the run starts. The file itself is opened at
        :meth:`start_run`.
    """

    def __init__(self, mcap: str | Path | None = None, live: tuple[str, int] | None = None,
                 overwrite: bool = False) -> None:
        if mcap is not None and Path(mcap).exists() and not overwrite:
            raise InputError(f"{mcap} already exists: give another MCAP file, or --overwrite to replace it")
        read, self._write = os.pipe()
        resize = getattr(fcntl, "F_SETPIPE_SZ", None)  # Linux only
        if resize is not None:
            with contextlib.suppress(OSError):  # a smaller pipe only buffers more in this process
                fcntl.fcntl(self._write, resize, _PIPE_BYTES)
        os.set_blocking(self._write, False)
        self._pending = bytearray()  # framed items the pipe has not taken yet
        parent, child = _CONTEXT.Pipe()
        self._process = _CONTEXT.Process(target=_serve, name="tdcr-streams", daemon=True,
                                         args=(read, self._write, child, mcap, live, overwrite))
        self._process.start()
        os.close(read)
        child.close()
        if not parent.poll(_STARTUP_TIMEOUT_S):
            self._process.kill()
            raise InputError("the recording process did not start")
        status, value = parent.recv()
        self._results = parent
        if status == "error":
            self._process.join()
            raise InputError(value)
        self.live_port: int | None = value

    def start_run(self, robot: Mapping[str, object], scene: Mapping[str, object], period: float) -> None:
        """The run's robot and scene (their file structures) and control period, s."""
        self._send(("run", dict(robot), dict(scene), float(period)))

    def put(self, row: Mapping[str, object]) -> None:
        """One cycle's run-log row (returns at once; the child encodes and sends it)."""
        self._send(("row", dict(row)))

    def _send(self, item: tuple[object, ...]) -> None:
        """Frame ``item`` and write what the pipe takes now, without blocking."""
        if self._write < 0:
            raise RuntimeError("the recording is closed")
        data = pickle.dumps(item, pickle.HIGHEST_PROTOCOL)
        self._pending += _FRAME.pack(len(data)) + data
        self._send_pending()

    def _send_pending(self) -> None:
        """Write what the pipe takes of the pending bytes now."""
        try:
            while self._pending:
                del self._pending[:os.write(self._write, self._pending)]
        except BlockingIOError:  # the pipe is full: the rest goes with the next item
            pass
        except BrokenPipeError:  # the child has ended; close() reports why
            self._pending.clear()

    def close(self) -> None:
        """Let the child write what is queued, finish the file and stop the server (idempotent)."""
        deadline = time.monotonic() + _DRAIN_TIMEOUT_S
        if self._write >= 0:
            if self._process.is_alive():
                self._send(("stop",))
            # the rest, as fast as the child reads it; a child that stops reading is killed below
            while self._pending and self._process.is_alive() and time.monotonic() < deadline:
                if select.select([], [self._write], [], 0.1)[1]:
                    self._send_pending()
            os.close(self._write)
            self._write = -1
        if self._process.is_alive():
            self._process.join(max(0.0, deadline - time.monotonic()))
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        if self._results.closed:
            return
        try:
            report = self._results.recv() if self._results.poll() else None
        except EOFError:  # the child ended without a word: it was killed
            report = ("error", "the recording process ended early")
        self._results.close()
        if report is not None and report[0] == "error":
            raise InputError(f"recording failed: {report[1]}")


def _items(read: int) -> Iterator[tuple[Any, ...]]:
    """The items the parent writes to the pipe ``read``, up to its end."""
    with os.fdopen(read, "rb") as pipe:
        while len(head := pipe.read(_FRAME.size)) == _FRAME.size:
            yield pickle.loads(pipe.read(_FRAME.unpack(head)[0]))


def _serve(read: int, write: int, results: Any, mcap: str | Path | None, live: tuple[str, int] | None,
           overwrite: bool) -> None:
    """The child: start the server, report, then open the file at the run's start and turn each
    row read from the pipe into messages until "stop"."""
    from ..model.robot import Robot
    from ..world.scene import Scene
    from .live import LiveServer
    from .mcap_log import McapLog
    from .ros_messages import encoder
    from .run_messages import CHANNELS, RunMessages

    os.close(write)  # the parent's end: the pipe then ends when the parent closes it
    # Below the loop's priority: on a busy machine the control loop, not the viewer, gets the core.
    os.nice(_NICENESS)
    try:
        server = None if live is None else LiveServer(*live)
    except InputError as exc:
        results.send(("error", str(exc)))
        return
    results.send(("ready", None if server is None else server.port))
    builder, log = None, None
    report: tuple[str, str | None] = ("done", None)
    try:
        for item in _items(read):
            if item[0] == "stop":
                break
            if item[0] == "run":
                builder = RunMessages(Robot.from_dict(item[1]), Scene.from_dict(item[2]), item[3])
                # Opened only now, as the CSV log is: a link that fails to start must not have
                # cost an earlier recording its content.
                log = None if mcap is None else McapLog(mcap, overwrite=overwrite)
                continue
            assert builder is not None  # start_run comes first
            for m in builder.messages(item[1]):
                data = encoder(CHANNELS[m.topic])(m.fields)
                if log is not None:
                    log.write_encoded(m.topic, m.log_time_ns, data)
                if server is not None:
                    server.publish(m.topic, m.log_time_ns, data)
    except Exception as exc:  # reported to the parent at close; the control loop goes on
        report = ("error", f"{type(exc).__name__}: {exc}")
    finally:
        if log is not None:
            log.close()
        if server is not None:
            server.close()
    results.send(report)
