"""A simulated robot behind the UDP protocol (PROTOCOL.md), standing in for hardware.

:class:`SimServer` wraps a plant (anything with ``step(q_a, dt)``, ``q_a`` and
optionally ``limit_hit`` and ``backbone(s)``, normally
:class:`tdcr_planner.sim.plant.FrictionPlant`) and a sensor model (``measure(plant, t) ->
Feedback``, normally :class:`tdcr_planner.sim.sensors.Sensors`). It runs the robot
side of the protocol:

- **peer lock**: the first hello's address is the session peer; datagrams from
  any other address are dropped (``foreign_peer``). The lock is released by a
  bye from the peer, or by a hello from another address once the robot is in
  its safe state (so a crashed controller can be replaced without a restart).
  During a session, commands and hellos whose seq is not newer than the last
  applied one (modulo 2^32) are dropped (``stale``): replays cannot rewind it.
- **limits**: a target outside the actuation limits is clamped onto them
  (status bit 1); a target farther from the current set point than the robot
  can travel in ``reject_s`` seconds is rejected (status bit 2, last valid
  target kept). The set point moves to the target at most at the rate limits,
  along a straight line, so it never leaves the (convex) limit set.
- **watchdog**: after ``watchdog_s`` without a valid command the robot holds
  its position and sets estop; only a new hello re-arms it.
- **network faults**: independent loss (probability ``loss``) and one-way delay
  ``latency_ms + U(0, jitter_ms)`` in both directions, drawn from ``rng``.

Use it as a library object (``start()`` / ``stop()`` run it in a background
thread) or in the foreground with :meth:`serve` (``tdcr-planner sim-server``).
"""

from __future__ import annotations

import heapq
import itertools
import math
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..errors import InputError
from ..rate_limit import limit_step
from . import protocol as p
from .base import STATUS_ESTOP, STATUS_LIMIT, STATUS_REJECTED, TrueState

if TYPE_CHECKING:
    from ..robot import Robot
    from ..sim.plant import FrictionPlant
    from ..sim.sensors import Sensors

__all__ = ["SimServer", "ServerState", "DROP_REASONS"]

#: Counter names of datagrams the server drops without acting on them.
DROP_REASONS = p.REASONS + ("no_session", "estop")
_MAX_BATCH = 256  # datagrams drained before the loop checks its clocks again
_EPS = 1e-9


@dataclass(frozen=True)
class ServerState:
    """A snapshot of the robot side of the session.

    Attributes
    ----------
    peer : (host, port) or None
        The locked session peer.
    streaming : bool
        Whether feedback is being sent to the peer.
    estop : bool
        Safe state (watchdog tripped): holding position, commands ignored.
    target, setpoint : ndarray, shape (5,)
        Last valid (clamped) target and the rate-limited set point given to the plant, mm.
    last_seq : int
        Seq of the last applied command (the hello's seq before the first command).
    watchdog_trip_s : float or None
        Time between the last valid command and the last watchdog trip, s.
    """

    peer: tuple[str, int] | None
    streaming: bool
    estop: bool
    target: np.ndarray
    setpoint: np.ndarray
    last_seq: int
    watchdog_trip_s: float | None


class SimServer:
    """Serve one simulated robot over UDP.

    Parameters
    ----------
    robot : Robot
        Limits (``clip_actuation``, ``actuation_rate_max``).
    plant : object
        Simulated robot, already at its initial actuation ``plant.q_a`` (5,) mm.
    sensors : object
        ``measure(plant, t) -> Feedback``.
    host, port : str, int
        Address to bind (port 0: any free port; see :attr:`address`).
    rate : float
        Feedback and simulation rate, Hz.
    watchdog_s : float
        Time without a valid command before the safe state, s.
    reject_s : float, optional
        A target farther than ``actuation_rate_max * reject_s`` (per axis) from the
        set point is rejected. Default: ``watchdog_s``.
    loss : float
        Probability in [0, 1) that a datagram (either direction) is lost.
    latency_ms, jitter_ms : float
        One-way delay ``latency_ms + U(0, jitter_ms)``, ms.
    rng : None, int or Generator
        Randomness of loss and delay.
    """

    def __init__(self, robot: Robot, plant: FrictionPlant, sensors: Sensors, *, host: str = "127.0.0.1",
                 port: int = 0, rate: float = 25.0, watchdog_s: float = 0.5, reject_s: float | None = None,
                 loss: float = 0.0, latency_ms: float = 0.0, jitter_ms: float = 0.0,
                 rng: int | np.random.Generator | None = None) -> None:
        reject_s = watchdog_s if reject_s is None else reject_s
        for name, value, ok in (("rate", rate, rate > 0), ("watchdog_s", watchdog_s, watchdog_s > 0),
                                ("reject_s", reject_s, reject_s > 0), ("loss", loss, 0 <= loss < 1),
                                ("latency_ms", latency_ms, latency_ms >= 0),
                                ("jitter_ms", jitter_ms, jitter_ms >= 0)):
            if not (math.isfinite(value) and ok):
                raise InputError(f"{name} = {value!r} is out of range")
        self.robot, self.plant, self.sensors = robot, plant, sensors
        self.period = 1.0 / rate
        self.watchdog_s = float(watchdog_s)
        self._reject_step = robot.actuation_rate_max * reject_s
        self.loss, self._latency, self._jitter = float(loss), latency_ms / 1e3, jitter_ms / 1e3
        self._rng = np.random.default_rng(rng)

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind udp://{host}:{port}: {exc.strerror or exc}") from None
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()[:2]

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queue: list = []  # (due, order, direction, data, addr): delayed datagrams
        self._order = itertools.count()
        self._counters = dict.fromkeys(
            DROP_REASONS + ("received", "commands", "hellos", "byes", "rejected", "clamped",
                            "feedback_sent", "lost_in", "lost_out", "watchdog_trips", "ticks",
                            "overruns"), 0)

        q0 = np.asarray(plant.q_a, dtype=float).reshape(5)
        self._setpoint = robot.clip_actuation(q0)
        self._target = self._setpoint.copy()
        self._peer: tuple[str, int] | None = None
        self._streaming = False
        self._estop = False
        self._last_seq = 0
        self._last_valid = 0.0
        self._clamped = False
        self._rejected = False
        self._limit_now = False  # rate limiting active or the plant at a limit, this tick
        self._trip_s: float | None = None
        self._seq = 0
        self._t0 = time.monotonic()

    # ------------------------------------------------------------ lifecycle
    def start(self) -> SimServer:
        """Serve in a background thread until :meth:`stop`."""
        if self._thread is not None:
            raise RuntimeError("server already started")
        self._thread = threading.Thread(target=self.serve, name="tdcr-sim-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving (a bye goes to the peer) and close the socket."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._sock.close()

    def request_stop(self) -> None:
        """Ask :meth:`serve` to return (safe from signal handlers and other threads)."""
        self._stop.set()

    def __enter__(self) -> SimServer:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> Literal[False]:
        self.stop()
        return False

    # --------------------------------------------------------------- status
    @property
    def url(self) -> str:
        """``udp://HOST:PORT`` of the bound socket."""
        return f"udp://{self.address[0]}:{self.address[1]}"

    def counters(self) -> dict[str, int]:
        """Datagram and event counts (drops by reason in :data:`DROP_REASONS`)."""
        with self._lock:
            return dict(self._counters)

    def dropped(self) -> int:
        """Total datagrams dropped for a rule (excludes injected losses)."""
        c = self.counters()
        return sum(c[k] for k in DROP_REASONS)

    def state(self) -> ServerState:
        """A consistent snapshot of the session state."""
        with self._lock:
            return ServerState(self._peer, self._streaming, self._estop, self._target.copy(),
                               self._setpoint.copy(), self._last_seq, self._trip_s)

    def truth(self) -> TrueState | None:
        """The plant's true backbone at ``robot.backbone_arc_lengths(20)``, when it has one."""
        if not hasattr(self.plant, "backbone"):
            return None
        s = self.robot.backbone_arc_lengths(20)  # as SimLink.truth
        with self._lock:
            return TrueState(np.asarray(self.plant.backbone(s), dtype=float))

    # ------------------------------------------------------------ main loop
    def serve(self, max_seconds: float | None = None) -> None:
        """Run the robot until :meth:`request_stop`/:meth:`stop` or ``max_seconds`` (s)."""
        start = time.monotonic()
        next_tick = start
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if max_seconds is not None and now - start >= max_seconds:
                    break
                self._release_due(now)
                self._check_watchdog(now)
                if now >= next_tick:
                    self._tick(now)
                    next_tick += self.period
                    if now - next_tick > self.period:  # fell behind: count it, do not catch up in a burst
                        self._count("overruns")
                        next_tick = now + self.period
                    continue
                wake = min(next_tick, self._queue[0][0] if self._queue else math.inf,
                           self._watchdog_deadline())
                ready, _, _ = select.select([self._sock], [], [], max(0.0, min(wake - now, 0.05)))
                if ready:
                    self._drain(time.monotonic())
        finally:
            self._goodbye()

    def _drain(self, now: float) -> None:
        for _ in range(_MAX_BATCH):
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on a later recv: not ours to act on
                continue
            self._count("received")
            self._network("in", data, addr[:2], now)

    def _network(self, direction: str, data: bytes, addr, now: float) -> None:
        """Apply injected loss and delay to one datagram, then deliver it (now or later)."""
        if self.loss and self._rng.random() < self.loss:
            self._count("lost_" + direction)
            return
        delay = self._latency + (self._rng.uniform(0.0, self._jitter) if self._jitter else 0.0)
        if delay > 0:
            heapq.heappush(self._queue, (now + delay, next(self._order), direction, data, addr))
        else:
            self._deliver(direction, data, addr, now)

    def _release_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data, addr = heapq.heappop(self._queue)
            self._deliver(direction, data, addr, now)

    def _deliver(self, direction: str, data: bytes, addr, now: float) -> None:
        if direction == "out":
            try:
                self._sock.sendto(data, addr)
            except OSError:
                return
            self._count("feedback_sent")
        else:
            self._handle(data, addr, now)

    # ------------------------------------------------------------- protocol
    def _handle(self, data: bytes, addr, now: float) -> None:
        msg = p.decode(data, accept=(p.KIND_COMMAND, p.KIND_HELLO, p.KIND_BYE))
        if isinstance(msg, p.Rejected):
            self._count(msg.reason)
            return
        if self._peer is not None and addr != self._peer:
            if isinstance(msg, p.Hello) and self._estop:
                self._hello(msg, addr, now)  # safe state: a new controller may take over
            else:
                self._count("foreign_peer")
            return
        if isinstance(msg, p.Hello):
            if self._peer is not None and not self._estop and not p.seq_after(msg.seq, self._last_seq):
                self._count("stale")  # a replayed hello must not rewind the session's seq
            else:
                self._hello(msg, addr, now)
        elif isinstance(msg, p.Bye):
            if self._peer is None:
                self._count("no_session")
                return
            with self._lock:
                self._count_locked("byes")
                self._peer, self._streaming = None, False
                self._target = self._setpoint.copy()
        elif self._peer is None:
            self._count("no_session")
        elif not p.seq_after(msg.seq, self._last_seq):
            self._count("stale")
        elif self._estop:
            self._count("estop")
        else:
            assert isinstance(msg, p.Command)  # accept= let only command, hello and bye through
            self._command(msg, now)

    def _hello(self, msg: p.Hello, addr, now: float) -> None:
        with self._lock:
            self._count_locked("hellos")
            self._peer, self._streaming, self._estop = addr, True, False
            self._last_seq, self._last_valid = msg.seq, now
            self._target = self._setpoint.copy()
            self._clamped = self._rejected = False
        self._send_feedback(now)

    def _command(self, msg: p.Command, now: float) -> None:
        target = self.robot.clip_actuation(msg.q_a)
        with self._lock:
            if np.any(np.abs(target - self._setpoint) > self._reject_step):
                self._count_locked("rejected")
                self._rejected = True
                return
            clamped = bool(np.any(np.abs(target - msg.q_a) > _EPS))
            self._count_locked("commands")
            if clamped:
                self._count_locked("clamped")
            self._target, self._clamped, self._rejected = target, clamped, False
            self._last_seq, self._last_valid = msg.seq, now

    def _watchdog_deadline(self) -> float:
        if self._peer is None or self._estop:
            return math.inf
        return self._last_valid + self.watchdog_s

    def _check_watchdog(self, now: float) -> None:
        if now >= self._watchdog_deadline():
            with self._lock:
                self._estop = True
                self._target = self._setpoint.copy()
                self._trip_s = now - self._last_valid
                self._count_locked("watchdog_trips")

    def _tick(self, now: float) -> None:
        with self._lock:
            # straight: the set point moves on the line to the target, never leaving the limit set
            self._setpoint, rate_limited = limit_step(self.robot, self._setpoint, self._target,
                                                      self.period, straight=True)
            self.plant.step(self._setpoint.copy(), self.period)
            self._count_locked("ticks")
            self._limit_now = rate_limited or bool(getattr(self.plant, "limit_hit", False))
        if self._streaming:
            self._send_feedback(now)

    def _send_feedback(self, now: float) -> None:
        t = now - self._t0
        with self._lock:
            fb = self.sensors.measure(self.plant, t)
            status = int(fb.status)
            if self._estop:
                status |= STATUS_ESTOP
            if self._clamped or self._limit_now:
                status |= STATUS_LIMIT
            if self._rejected:
                status |= STATUS_REJECTED
            t_ns = int(round(t * 1e9))
            msg = p.FeedbackMessage(self._seq, t_ns, self._last_seq, status, np.asarray(fb.encoders),
                                    fb.tip_position, fb.tip_direction, t_ns)
            self._seq = p.next_seq(self._seq)
            peer = self._peer
        if peer is not None:
            self._network("out", p.encode(msg), peer, now)

    def _goodbye(self) -> None:
        with self._lock:
            peer, self._peer, self._streaming = self._peer, None, False
            bye = p.encode(p.Bye(self._seq))
        if peer is not None:
            try:
                self._sock.sendto(bye, peer)
            except OSError:
                pass

    def _count(self, key: str) -> None:
        with self._lock:
            self._counters[key] += 1

    def _count_locked(self, key: str) -> None:
        self._counters[key] += 1
