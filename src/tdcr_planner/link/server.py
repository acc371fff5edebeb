"""A simulated robot behind the UDP protocol (PROTOCOL.md), standing in for hardware.

:class:`SimServer` wraps a plant (anything with ``step(q_a, dt)``, ``q_a`` and
optionally ``limit_hit`` and ``backbone(s)``, normally
one of :func:`tdcr_planner.sim.make_plant`) and a sensor model (``measure(plant, t) ->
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
- **moving obstacles and their tracker** (with a ``scene`` whose obstacles move): the scene runs on
  the session's run clock, t = 0 at its first motion command (PROTOCOL.md, Obstacles), and after
  every feedback an ``obstacles`` report gives each obstacle as measured ``tracker_latency_ms``
  earlier with Gaussian noise of ``tracker_noise_mm``
  (:class:`~tdcr_planner.world.tracking.SimulatedTracker`).
- **ground truth** (with a ``scene``): after every tick the true body's gap to each obstacle
  (:mod:`tdcr_planner.sim.truth`, as the in-process link's runs are judged) goes into a record of
  the whole serve and one of the current session; :meth:`report` gives both, and
  ``on_session_end`` receives each session's when it ends (bye, takeover or stop).
- **network faults**: independent loss (probability ``loss``) and one-way delay
  ``latency_ms + U(0, jitter_ms)`` in both directions, drawn from ``rng``.
- **authentication** (with a ``key``: protocol version 2, PROTOCOL.md): a hello
  tagged with the key gets one answer carrying the hello's nonce and a fresh
  robot nonce; the session (peer lock, streaming, re-arming) starts only with the
  first command tagged for those two nonces, so a replayed or forged hello cannot
  take the robot, and nothing from an earlier session is valid in a new one.
- **flood resistance**: while a session is live, a second socket on the same port,
  connected to the peer (``SO_REUSEPORT``), receives the peer's datagrams, which
  the kernel sorts out by address: a flood from anyone else lands in the listening
  socket, which is then read only once per tick, at most ``_MAX_BATCH`` datagrams,
  so the flood neither crowds the peer's commands out of a buffer nor delays a tick.
  Datagrams from an address that cannot start or hold a session are dropped before
  they are parsed, and hellos are rate-limited.

Use it as a library object (``start()`` / ``stop()`` run it in a background
thread) or in the foreground with :meth:`serve` (``tdcr-planner sim-server``).
"""

from __future__ import annotations

import heapq
import itertools
import math
import secrets
import select
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, TypedDict, cast

import numpy as np

from ..errors import InputError
from ..model.rate_limit import limit_step
from ..sim.sensors import reset_sensors
from ..sim.truth import GapFields, GapRecord, true_gaps
from ..world.tracking import SimulatedTracker
from . import protocol as p
from .base import STATUS_ESTOP, STATUS_LIMIT, STATUS_REJECTED, TrueState

if TYPE_CHECKING:
    from ..model.robot import Robot
    from ..sim.factory import Plant
    from ..sim.sensors import Sensors
    from ..world.scene import Scene

__all__ = ["SimServer", "ServerState", "ServerReport", "SessionReport", "SessionEnd", "DROP_REASONS",
           "REPORT_FORMAT"]

#: ``format`` of :meth:`SimServer.report` (``sim-server --report FILE``).
REPORT_FORMAT = "tdcr-sim-server-report"

#: Counter names of datagrams the server drops without acting on them.
DROP_REASONS = p.REASONS + ("no_session", "estop", "hello_rate")
_MAX_BATCH = 256  # datagrams drained before the loop checks its clocks again
_EPS = 1e-9
#: Hellos a server handles at once from one source before its hello rate limit applies.
HELLO_BURST = 5
#: Sources whose hello allowance is remembered (the least recently heard are forgotten first).
_HELLO_SOURCES = 256
#: Version 2: controller nonces remembered, so that a replayed hello is known as one.
_NONCES_KEPT = 4096

#: Why a session ended (:attr:`SessionReport.ended`).
SessionEnd = Literal["bye", "takeover", "server stopped"]


class _SessionStart(TypedDict):
    """A session's number, peer and the server's counters when it began."""

    session: int
    peer: str
    cycles: int
    commands_applied: int


class SessionReport(_SessionStart, GapFields):
    """One session's entry of :meth:`SimServer.report` (and of ``on_session_end``).

    ``session`` 1, 2, ...; ``peer`` ``HOST:PORT``; ``ended`` why it ended
    (None while live); ``cycles`` simulation ticks and ``commands_applied``
    during it; and the true clearance over it (:class:`~tdcr_planner.sim.truth.GapFields`, mm).
    """

    ended: SessionEnd | None


class ServerReport(GapFields):
    """:meth:`SimServer.report`, the ``sim-server --report`` JSON (clearance fields: the whole serve's, mm).

    ``format`` :data:`REPORT_FORMAT`, ``version`` 1; ``scene`` its name and
    ``clearance_mm`` the required clearance, mm (None without a scene);
    ``obstacles`` K; ``cycles`` simulation ticks; ``commands_applied``;
    ``dropped`` datagrams dropped for a rule, ``drops`` the non-zero counts by
    reason (:data:`DROP_REASONS`); ``lost`` injected losses; ``watchdog_trips``;
    ``sessions`` ended ones, then the live one.
    """

    format: str
    version: int
    scene: str | None
    clearance_mm: float | None
    obstacles: int
    cycles: int
    commands_applied: int
    dropped: int
    drops: dict[str, int]
    lost: int
    watchdog_trips: int
    sessions: list[SessionReport]


class _HelloGate:
    """Which hellos a robot handles: a token bucket per source address, and (version 2) no nonce twice.

    A bucket per source, so that one sender (a replayer) uses up its own allowance only, and an
    overall one of four sources' worth, so that many senders cannot make the server spend its
    time answering hellos.
    """

    def __init__(self, rate: float) -> None:
        self.rate = float(rate)
        self._buckets: OrderedDict[object, tuple[float, float]] = OrderedDict()
        self._seen: OrderedDict[bytes, object] = OrderedDict()  # nonce_c -> the address it came from

    def allowed(self, addr: object, now: float) -> bool:
        """Take one hello from ``addr`` at ``now`` (s) out of its bucket and the overall one."""
        return self._take(addr, now, self.rate, HELLO_BURST) and self._take(None, now, 4 * self.rate,
                                                                             4 * HELLO_BURST)

    def _take(self, key: object, now: float, rate: float, burst: int) -> bool:
        tokens, last = self._buckets.pop(key, (float(burst), now))
        tokens = min(float(burst), tokens + (now - last) * rate)
        ok = tokens >= 1.0
        self._buckets[key] = (tokens - 1.0 if ok else tokens, now)
        if len(self._buckets) > _HELLO_SOURCES:
            self._buckets.popitem(last=False)
        return ok

    def replayed(self, nonce_c: bytes, addr: object) -> bool:
        """Whether a hello with ``nonce_c`` came before from another address (the first is remembered).

        A controller re-sends its hello from its own address; only a copy comes from elsewhere, and
        the first to arrive is the controller's (a replayer must have seen it first)."""
        first = self._seen.setdefault(nonce_c, addr)
        if len(self._seen) > _NONCES_KEPT:
            self._seen.popitem(last=False)
        return first != addr


@dataclass(frozen=True)
class _Pending:
    """Version 2: a hello the robot answered; its session starts with the first command for ``nonces``."""

    addr: tuple[str, int]
    nonces: bytes
    hello_seq: int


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
        ``measure(plant, t) -> Feedback``; its ``reset()``, if it has one, is called when a new
        session starts (:meth:`Sensors.reset <tdcr_planner.sim.sensors.Sensors.reset>`).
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
    key : bytes, optional
        Pre-shared key: speak protocol version 2 only. Default: version 1.
    hello_rate : float
        Hellos handled per second at most from one source address (a burst of ``HELLO_BURST``
        first), four times that from all; more are dropped (``hello_rate``). Version 2: a hello
        whose controller nonce came first from another address is dropped before (``stale``).
    scene : Scene, optional
        Obstacles the true body's clearance is recorded against (:meth:`report`); none without.
        When some move, the server moves them and reports them in ``obstacles`` datagrams.
    tracker_latency_ms, tracker_noise_mm : float
        Age (ms) and per-coordinate noise standard deviation (mm) of those reports.
    on_session_end : callable(SessionReport), optional
        Called (in the serving thread) with the ended session's entry of :meth:`report`.
    """

    def __init__(self, robot: Robot, plant: Plant, sensors: Sensors, *, host: str = "127.0.0.1",
                 port: int = 0, rate: float = 25.0, watchdog_s: float = 0.5, reject_s: float | None = None,
                 loss: float = 0.0, latency_ms: float = 0.0, jitter_ms: float = 0.0,
                 rng: int | np.random.Generator | None = None, key: bytes | None = None,
                 hello_rate: float = 50.0, scene: Scene | None = None,
                 tracker_latency_ms: float = 40.0, tracker_noise_mm: float = 0.5,
                 on_session_end: Callable[[SessionReport], None] | None = None) -> None:
        reject_s = watchdog_s if reject_s is None else reject_s
        for name, value, ok in (("rate", rate, rate > 0), ("watchdog_s", watchdog_s, watchdog_s > 0),
                                ("reject_s", reject_s, reject_s > 0), ("loss", loss, 0 <= loss < 1),
                                ("latency_ms", latency_ms, latency_ms >= 0),
                                ("jitter_ms", jitter_ms, jitter_ms >= 0),
                                ("hello_rate", hello_rate, hello_rate > 0),
                                ("tracker_latency_ms", tracker_latency_ms, 0 <= tracker_latency_ms <= 1e4),
                                ("tracker_noise_mm", tracker_noise_mm, 0 <= tracker_noise_mm <= 1e3)):
            if not (math.isfinite(value) and ok):
                raise InputError(f"{name} = {value!r} is out of range")
        self.robot, self.plant, self.sensors = robot, plant, sensors
        self.period = 1.0 / rate
        self.watchdog_s = float(watchdog_s)
        self._reject_step = robot.actuation_rate_max * reject_s
        self.loss, self._latency, self._jitter = float(loss), latency_ms / 1e3, jitter_ms / 1e3
        self._rng = np.random.default_rng(rng)
        self.key = None if key is None else p.check_key(key)
        self._hellos = _HelloGate(hello_rate)

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if hasattr(socket, "SO_REUSEPORT"):  # for the session socket (see the module docstring)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind udp://{host}:{port}: {exc.strerror or exc}") from None
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        self._session_sock: socket.socket | None = None  # connected to the peer while a session is live

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queue: list = []  # (due, order, direction, data, addr): delayed datagrams
        self._order = itertools.count()
        self._counters = dict.fromkeys(
            DROP_REASONS + ("received", "commands", "hellos", "byes", "rejected", "clamped",
                            "feedback_sent", "obstacles_sent", "lost_in", "lost_out", "watchdog_trips",
                            "ticks", "overruns"), 0)

        q0 = np.asarray(plant.q_a, dtype=float).reshape(5)
        self._setpoint = robot.clip_actuation(q0)
        self._target = self._setpoint.copy()
        self._peer: tuple[str, int] | None = None
        self._nonces = b""  # version 2: the session's nonces (controller's + robot's)
        self._pending: _Pending | None = None  # version 2: a hello answered, its session not started
        self._streaming = False
        self._estop = False
        self._last_seq = 0
        self._last_valid = 0.0
        self._clamped = False
        self._rejected = False
        self._limit_now = False  # the plant at a limit, this tick
        self._trip_s: float | None = None
        self._seq = 0
        self._t0 = time.monotonic()

        self.scene = scene
        self._tracker_latency = tracker_latency_ms / 1e3
        # latency 0: the server stamps each report with its measurement time itself (on its clock)
        self._tracker = None if scene is None or not scene.moving.any() else SimulatedTracker(
            scene, 0.0, tracker_noise_mm, seed=int(self._rng.integers(2**63)))
        self._motion_t0: float | None = None  # the session's first motion command (monotonic), s
        self._previous: np.ndarray | None = None  # the session's last applied target, mm
        self._reported = self._setpoint.copy()  # the encoders of the last feedback, mm
        self._arc = robot.backbone_arc_lengths(20)  # as SimLink.truth
        self._record = self._new_record()  # the whole serve
        self._session: tuple[GapRecord, _SessionStart] | None = None  # the live session's, and its start
        self._sessions: list[SessionReport] = []
        self._on_session_end = on_session_end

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
        self._close_session_socket()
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
        with self._lock:
            return TrueState(np.asarray(self.plant.backbone(self._arc), dtype=float))

    def report(self) -> ServerReport:
        """What the simulated robot did, judged by its true body: the ``sim-server --report`` JSON.

        Returns
        -------
        ServerReport
            ``format`` (:data:`REPORT_FORMAT`), ``version`` 1, ``scene`` (name or None),
            ``clearance_mm`` (required), ``obstacles`` (K), ``cycles`` (simulation ticks),
            ``commands_applied``, ``dropped`` (datagrams dropped for a rule) with ``drops``
            (the non-zero counts by reason, :data:`DROP_REASONS`), ``lost`` (injected losses),
            ``watchdog_trips``, the whole serve's true clearance
            (:meth:`tdcr_planner.sim.truth.GapRecord.to_dict`: ``cycles_measured``,
            ``min_true_clearance_mm``, ``min_true_clearance_per_obstacle_mm``,
            ``intruded_obstacles``, ``intrusion_cycles_per_obstacle``,
            ``margin_violated_obstacles``; mm, NaN when nothing was measured), and
            ``sessions``: one entry per session (ended ones, then the live one) with
            ``session`` (1, 2, ...), ``peer`` (``HOST:PORT``), ``ended`` (``"bye"``,
            ``"takeover"``, ``"server stopped"`` or None while live), ``cycles``,
            ``commands_applied`` and the same clearance fields over that session.
        """
        with self._lock:
            c = dict(self._counters)
            sessions = list(self._sessions)
            if self._session is not None:
                sessions.append(self._session_entry(None))
            record = self._record.to_dict()
        return {"format": REPORT_FORMAT, "version": 1,
                "scene": None if self.scene is None else self.scene.name,
                "clearance_mm": None if self.scene is None else float(self.scene.clearance),
                "obstacles": 0 if self.scene is None else self.scene.n_obstacles,
                "cycles": c["ticks"], "commands_applied": c["commands"],
                "dropped": sum(c[k] for k in DROP_REASONS),
                "drops": {k: c[k] for k in DROP_REASONS if c[k]},
                "lost": c["lost_in"] + c["lost_out"], "watchdog_trips": c["watchdog_trips"],
                **record, "sessions": sessions}

    # ------------------------------------------------------------ main loop
    def serve(self, max_seconds: float | None = None) -> None:
        """Run the robot until :meth:`request_stop`/:meth:`stop` or ``max_seconds`` (s)."""
        start = time.monotonic()
        next_tick = next_listen = start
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
                session = self._session_sock
                sockets = [] if session is None else [session]
                # With the peer's datagrams on their own socket, the listening one (where a flood
                # lands) is read once per tick while the session is live: bounded work per period.
                if session is None or self._estop or now >= next_listen:
                    sockets.append(self._sock)
                else:
                    wake = min(wake, next_listen)
                ready, _, _ = select.select(sockets, [], [], max(0.0, min(wake - now, 0.05)))
                for sock in ready:
                    self._drain(sock, time.monotonic())
                    if sock is self._sock:
                        next_listen = time.monotonic() + self.period
        finally:
            self._goodbye()

    def _drain(self, sock: socket.socket, now: float) -> None:
        for _ in range(_MAX_BATCH):
            try:
                data, addr = sock.recvfrom(65536)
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
                self._send_to(data, addr)
            except OSError:
                return
            self._count("obstacles_sent" if data[5] == p.KIND_OBSTACLES else "feedback_sent")
        else:
            self._handle(data, addr, now)

    def _send_to(self, data: bytes, addr) -> None:
        session = self._session_sock
        if session is not None and addr == self._peer:
            session.send(data)  # same source port as the listening socket: the controller cannot tell
        else:
            self._sock.sendto(data, addr)

    def _connect_session_socket(self, addr) -> None:
        """A socket on the server's port connected to ``addr`` (none where the system cannot)."""
        self._close_session_socket()
        if not hasattr(socket, "SO_REUSEPORT"):
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind(self.address)
            sock.connect(addr)
        except OSError:
            sock.close()  # the listening socket serves the peer too, only without the flood shelter
            return
        sock.setblocking(False)
        self._session_sock = sock

    def _close_session_socket(self) -> None:
        if self._session_sock is not None:
            self._session_sock.close()
            self._session_sock = None

    # ------------------------------------------------------------- protocol
    def _handle(self, data: bytes, addr, now: float) -> None:
        # By address first, before any parsing: while a session is live only its peer (and the
        # address of an answered hello) can be heard, so a flood from elsewhere costs a comparison.
        if self._peer is not None and not self._estop and addr != self._peer and \
                (self._pending is None or addr != self._pending.addr):
            self._count("foreign_peer")
            return
        msg = p.decode(data, accept=(p.KIND_COMMAND, p.KIND_HELLO, p.KIND_BYE), key=self.key,
                       from_robot=False)
        if isinstance(msg, p.Rejected):
            self._count(msg.reason)
        elif isinstance(msg, p.Hello) and self._replayed(msg, addr):
            self._count("stale")  # before the rate limit: replays must not use up anyone's allowance
        elif isinstance(msg, p.Hello) and not self._hellos.allowed(addr, now):
            # after the checks: forged hellos (version 2: a wrong tag) must not use up the allowance
            self._count("hello_rate")
        elif self.key is not None:
            self._handle_v2(msg, addr, now)
        elif self._peer is not None and addr != self._peer:
            if isinstance(msg, p.Hello):  # safe state (see above): a new controller may take over
                self._hello(msg, addr, now)
            else:
                self._count("foreign_peer")
        elif isinstance(msg, p.Hello):
            if self._peer is not None and not self._estop and not p.seq_after(msg.seq, self._last_seq):
                self._count("stale")  # a replayed hello must not rewind the session's seq
            else:
                self._hello(msg, addr, now)
        elif isinstance(msg, p.Bye):
            self._bye()
        elif self._peer is None:
            self._count("no_session")
        else:
            self._session_command(cast(p.Command, msg), now)

    def _handle_v2(self, msg: p.Message, addr, now: float) -> None:
        """Version 2: every message here has a valid tag; its nonces say which session it is for."""
        in_session = self._peer is not None and addr == self._peer and msg.nonces == self._nonces
        pending = self._pending
        for_pending = pending is not None and addr == pending.addr and msg.nonces == pending.nonces
        if isinstance(msg, p.Hello):
            nonce_c = msg.nonces[:p.NONCE_SIZE]
            if msg.nonces[p.NONCE_SIZE:] != p.NO_NONCE:
                self._count("session")
            elif self._peer is not None and nonce_c == self._nonces[:p.NONCE_SIZE]:
                self._count("stale")  # the live session's own hello again: a replay or a late copy
            elif pending is not None and addr == pending.addr and nonce_c == pending.nonces[:p.NONCE_SIZE]:
                self._send_feedback(now, pending)  # the controller re-sent its hello: same answer
            else:
                self._pending = _Pending(addr, nonce_c + secrets.token_bytes(p.NONCE_SIZE), msg.seq)
                if self._peer is None:  # the answer is the offered session's first feedback
                    reset_sensors(self.sensors)
                self._send_feedback(now, self._pending)
        elif isinstance(msg, p.Bye):
            if in_session:
                self._bye()
            elif for_pending:
                self._pending = None
                self._count("byes")
            else:
                self._count("session")
        elif in_session:
            self._session_command(cast(p.Command, msg), now)
        elif for_pending and p.seq_after(msg.seq, cast(_Pending, pending).hello_seq):
            # the first command for the answered hello: only the key's holder can have made it
            offer = cast(_Pending, pending)
            self._hello(p.Hello(offer.hello_seq), offer.addr, now, offer.nonces, answer=False)
            self._command(cast(p.Command, msg), now)
        elif for_pending:
            self._count("stale")
        else:
            self._count("session")

    def _replayed(self, msg: p.Hello, addr) -> bool:
        """Version 2: a copy of a hello sent first from another address (a replayer must neither
        replace the offer nor use up anyone's allowance)."""
        if self.key is None or msg.nonces[p.NONCE_SIZE:] != p.NO_NONCE:
            return False
        return self._hellos.replayed(msg.nonces[:p.NONCE_SIZE], addr)

    def _bye(self) -> None:
        if self._peer is None:
            self._count("no_session")
            return
        with self._lock:
            self._count_locked("byes")
            self._peer, self._streaming, self._nonces = None, False, b""
            self._target = self._setpoint.copy()
            entry = self._end_session("bye")
        self._close_session_socket()
        self._session_ended(entry)

    def _session_command(self, msg: p.Command, now: float) -> None:
        if not p.seq_after(msg.seq, self._last_seq):
            self._count("stale")
        elif self._estop:
            self._count("estop")
        else:
            assert isinstance(msg, p.Command)  # accept= let only command, hello and bye through
            self._command(msg, now)

    def _hello(self, msg: p.Hello, addr, now: float, nonces: bytes = b"", answer: bool = True) -> None:
        with self._lock:
            self._count_locked("hellos")
            entry = None
            if addr != self._peer:  # the peer's hello again (re-sent, re-arming) continues its session
                self._motion_t0 = self._previous = None  # its scene starts afresh
                entry = self._end_session("takeover")
                self._session = (self._new_record(), {
                    "session": len(self._sessions) + 1, "peer": f"{addr[0]}:{addr[1]}",
                    "cycles": self._counters["ticks"], "commands_applied": self._counters["commands"]})
                reset_sensors(self.sensors)
            self._peer, self._streaming, self._estop = addr, True, False
            self._nonces, self._pending = nonces, None
            self._last_seq, self._last_valid = msg.seq, now
            self._target = self._setpoint.copy()
            self._clamped = self._rejected = False
        self._connect_session_socket(addr)
        self._session_ended(entry)
        if answer:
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
            # the run clock starts at the first target that differs from the one before (PROTOCOL.md)
            if self._motion_t0 is None and np.any(target != (self._reported if self._previous is None
                                                              else self._previous)):
                self._motion_t0 = now
            self._previous = target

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
            self._setpoint, _ = limit_step(self.robot, self._setpoint, self._target, self.period,
                                           straight=True)
            self.plant.step(self._setpoint.copy(), self.period)
            self._count_locked("ticks")
            self._record_truth(now)
            # Rate limiting alone is not reported: commands that keep to the rate limits still meet it
            # whenever two arrive within one tick, and the controller stops the run on status bit 1.
            self._limit_now = bool(getattr(self.plant, "limit_hit", False))
        if self._streaming:
            self._send_feedback(now)
            if self._tracker is not None:
                self._send_obstacles(now)

    def _scene_time(self, now: float) -> float:
        """The run time (s) of the monotonic time ``now``: 0 until the session's first motion command."""
        return 0.0 if self._motion_t0 is None else max(0.0, now - self._motion_t0)

    def _send_obstacles(self, now: float) -> None:
        """A report of every obstacle, measured the tracker's latency ago, to the peer (PROTOCOL.md)."""
        assert self._tracker is not None
        t = now - self._t0
        measured = max(0.0, t - self._tracker_latency)  # on the robot's clock, s
        with self._lock:
            positions = self._tracker.report(self._scene_time(self._t0 + measured)).positions
            t_ns, stamp_ns = int(round(t * 1e9)), int(round(measured * 1e9))
            peer, data = self._peer, []
            for first in range(0, len(positions), p.OBSTACLES_PER_DATAGRAM):
                rows = positions[first:first + p.OBSTACLES_PER_DATAGRAM]
                msg = p.ObstaclesMessage(self._seq, t_ns, min(stamp_ns, t_ns), len(positions), first, rows,
                                         self._nonces)
                data.append(p.encode(msg, self.key))
                self._seq = p.next_seq(self._seq)
        for datagram in data if peer is not None else ():
            self._network("out", datagram, peer, now)

    def _new_record(self) -> GapRecord:
        if self.scene is None:
            return GapRecord(0, 0.0)
        return GapRecord(self.scene.n_obstacles, self.scene.clearance)

    def _record_truth(self, now: float) -> None:
        """The true body's gaps at ``now`` (s, monotonic) into the serve's and the session's records,
        against the obstacles where they are then (lock held)."""
        if self.scene is None or not hasattr(self.plant, "backbone"):
            return
        body = np.asarray(self.plant.backbone(self._arc), dtype=float)
        if not np.all(np.isfinite(body)):  # a simulation gone wrong measures nothing
            return
        gaps = true_gaps(self.scene.at(self._scene_time(now)), self.robot, body)
        self._record.add(gaps)
        if self._session is not None:
            self._session[0].add(gaps)

    def _session_entry(self, ended: SessionEnd | None) -> SessionReport:
        """The live session's entry of :meth:`report` (lock held)."""
        assert self._session is not None
        record, start = self._session
        return {**start, "ended": ended, "cycles": self._counters["ticks"] - start["cycles"],
                "commands_applied": self._counters["commands"] - start["commands_applied"],
                **record.to_dict()}

    def _end_session(self, ended: SessionEnd) -> SessionReport | None:
        """Close the live session's record (lock held); its entry, or None without one."""
        if self._session is None:
            return None
        entry = self._session_entry(ended)
        self._sessions.append(entry)
        self._session = None
        return entry

    def _session_ended(self, entry: SessionReport | None) -> None:
        if entry is not None and self._on_session_end is not None:
            self._on_session_end(entry)

    def _send_feedback(self, now: float, pending: _Pending | None = None) -> None:
        """Feedback to the peer, or (version 2) the answer to the ``pending`` hello."""
        t = now - self._t0
        with self._lock:
            fb = self.sensors.measure(self.plant, t)
            status = int(fb.status)
            # the answer to a hello describes the session it offers, which starts re-armed
            if self._estop and pending is None:
                status |= STATUS_ESTOP
            if self._clamped or self._limit_now:
                status |= STATUS_LIMIT
            if self._rejected:
                status |= STATUS_REJECTED
            t_ns = int(round(t * 1e9))
            ack, nonces, peer = ((self._last_seq, self._nonces, self._peer) if pending is None
                                 else (pending.hello_seq, pending.nonces, pending.addr))
            self._reported = np.asarray(fb.encoders, dtype=float)
            # a pose the sensors stamped earlier (a tracker's latency) keeps its own time
            mocap_t_ns = t_ns if fb.tip_t is None else max(1, t_ns - round((fb.t - fb.tip_t) * 1e9))
            msg = p.FeedbackMessage(self._seq, t_ns, ack, status, np.asarray(fb.encoders),
                                    fb.tip_position, fb.tip_direction, mocap_t_ns, nonces)
            self._seq = p.next_seq(self._seq)
        if peer is not None:
            self._network("out", p.encode(msg, self.key), peer, now)

    def _goodbye(self) -> None:
        with self._lock:
            peer, self._peer, self._streaming = self._peer, None, False
            entry = self._end_session("server stopped")
        self._session_ended(entry)
        if peer is None:
            return
        with self._lock:
            bye = p.encode(p.Bye(self._seq, self._nonces, from_robot=True), self.key)
        try:
            self._sock.sendto(bye, peer)
        except OSError:
            pass
        self._close_session_socket()

    def _count(self, key: str) -> None:
        with self._lock:
            self._counters[key] += 1

    def _count_locked(self, key: str) -> None:
        self._counters[key] += 1
