"""The controller's side of the UDP robot link (PROTOCOL.md): a :class:`RobotLink` to a remote robot.

The socket is non-blocking: :meth:`UdpLink.receive` drains whatever arrived
since the last call and returns the newest valid feedback, so the loop never
waits on the network. Safety on this side:

- every command is clipped onto the robot's actuation limits and its step from
  the previous command is scaled down to the rate limits (``actuation_rate_max *
  period``) before it is sent;
- each feedback is returned once, by the first :meth:`UdpLink.receive` after it
  arrived, so the loop never sees one older than about a period (PROTOCOL.md
  allows two; ages are taken on arrival because the robot's clock is not the
  controller's); a period without a new one returns None (prediction only);
- after ``max_missing`` periods without feedback, or when the robot reports its
  safe state (estop) or says bye, the link re-sends the last target (hold) and
  raises :class:`LinkError` so the loop stops the motion;
- once the robot has answered, the socket is connected to its address, so the
  kernel drops datagrams from anyone else before they take room in its buffer
  (a flood from another local process cannot crowd the robot's feedback out);
- with a ``key`` it speaks protocol version 2 (authenticated, PROTOCOL.md): a
  fresh random nonce in each hello, and only feedback tagged with the key and
  the session's two nonces counts.

Obstacle reports (``obstacles`` datagrams of a robot that tracks its obstacles, PROTOCOL.md) are
read by the same drain: :meth:`UdpLink.obstacle_report` gives the newest, its stamp mapped from the
robot's clock onto the run's (s since the first motion command this link sent).
"""

from __future__ import annotations

import math
import secrets
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..model.rate_limit import limit_step
from ..world.tracking import ObstacleReport
from . import protocol as p
from .base import STATUS_ESTOP, Feedback, LinkError, RobotLink, TrueState

if TYPE_CHECKING:
    from ..model.robot import Robot

__all__ = ["UdpLink", "LinkTiming", "link_from_url", "check_start", "local_address_for", "DEFAULT_PORT",
           "START_TOLERANCE_MM", "MAX_MISSING_PERIODS"]

#: Port ``tdcr-planner sim-server`` listens on unless told otherwise.
DEFAULT_PORT = 47600
#: Largest difference per actuation (tendon or translation) between the robot's encoders and the
#: plan's start before a run refuses to move, mm.
START_TOLERANCE_MM = 0.5
#: Control periods without feedback after which a run stops the motion (0.4 s at 25 Hz).
MAX_MISSING_PERIODS = 10
_NAMES = ("q11", "q12", "q21", "q22", "z_T")
# QP solvers overshoot a rate bound by micrometres (their tolerance); such a command is still
# clamped, but counted as clamped only when the change is larger than this, mm.
_CLAMP_COUNT_MM = 1e-4


@dataclass
class _Report:
    """The obstacle report being kept: its robot-clock stamp, positions (K, 3) mm (NaN: not seen
    or not arrived) and its stamp on the controller's monotonic clock, s."""

    stamp_ns: int
    positions: np.ndarray
    at_s: float


@dataclass(frozen=True)
class LinkTiming:
    """Timing of the commands sent so far.

    Attributes
    ----------
    cycles : int
        Commands sent.
    achieved_rate_hz : float
        ``(cycles - 1) / (last send - first send)``; nan with fewer than two.
    missed_deadlines : int
        Intervals between consecutive commands longer than 1.5 control periods.
    max_interval_s : float
        Longest interval between consecutive commands, s (0 with fewer than two).
    """

    cycles: int
    achieved_rate_hz: float
    missed_deadlines: int
    max_interval_s: float


class UdpLink(RobotLink):
    """Talk to a robot (or ``tdcr-planner sim-server``) at ``host:port``.

    Parameters
    ----------
    robot : Robot
        Limits used to clamp commands.
    host, port : str, int
        The robot's address.
    period : float
        Control period, s.
    bind_host : str, optional
        Local address to bind (an ephemeral port on it). Default: 127.0.0.1 for a
        robot on the loopback (PROTOCOL.md's default), else the local address the
        system routes to the robot by (a socket bound to 127.0.0.1 cannot send to a
        robot on the network: every send failed with "Invalid argument").
    open_timeout : float
        Time :meth:`open` waits for the first feedback, s (the hello is re-sent every period).
    max_missing : int, optional
        Control periods without feedback after which the motion is stopped
        (default :data:`MAX_MISSING_PERIODS`).
    start : array_like, shape (5,), optional
        The actuation the robot must be at (the plan's start, mm): :meth:`open` refuses
        (LinkError, see :func:`check_start`) when the first feedback's encoders differ by
        more than ``start_tolerance`` mm on any actuation.
    start_tolerance : float
        mm, per tendon displacement and for the translation.
    truth : callable, optional
        Returns a :class:`TrueState`; only for a simulated robot running in the same
        process (tests, benchmarks), since ground truth does not travel over the protocol.
    key : bytes, optional
        Pre-shared key (:func:`tdcr_planner.link.keys.read_key_file`): speak protocol
        version 2. Default: version 1 (no authentication).
    """

    realtime = True
    # the session's clocks and obstacle report (:meth:`_clock_reset`)
    _offset: float | None  # smallest lag (arrival less the robot's t_ns) this session, s
    _motion_t0: float | None  # when the first motion command was sent (monotonic clock), s
    _report: _Report | None
    _obs_seq: int | None  # seq of the last obstacles datagram taken

    def __init__(self, robot: Robot, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 period: float = 0.04, bind_host: str | None = None, open_timeout: float = 2.0,
                 max_missing: int | None = None, start: ArrayLike | None = None,
                 start_tolerance: float = START_TOLERANCE_MM,
                 truth: Callable[[], TrueState] | None = None, key: bytes | None = None) -> None:
        if not (math.isfinite(period) and period > 0):
            raise InputError(f"period = {period!r} s must be positive")
        max_missing = MAX_MISSING_PERIODS if max_missing is None else max_missing
        if int(max_missing) < 1:
            raise InputError(f"max_missing = {max_missing!r} must be >= 1")
        self.robot = robot
        self.peer = (socket.gethostbyname(host), int(port))
        self.period = float(period)
        self.bind_host = local_address_for(self.peer) if bind_host is None else bind_host
        self.open_timeout = float(open_timeout)
        self.max_missing = int(max_missing)
        self.start = None if start is None else np.asarray(start, dtype=float).reshape(5)
        self.start_tolerance = float(start_tolerance)
        self._truth = truth
        self.key = None if key is None else p.check_key(key)
        # version 2: this session's nonces (controller's + robot's), set by the hand-shake
        self._nonce_c = p.NO_NONCE
        self._nonces: bytes | None = None if key is not None else b""
        self._sock: socket.socket | None = None
        self._seq = 0
        self._hello_seqs: set[int] = set()  # of this hand-shake: an answer acknowledges any of them
        self._fb_seq: int | None = None
        self._answers = 0  # feedbacks taken by the hand-shake: none after them is no session at all
        self._last_arrival = 0.0
        self._last_sent: np.ndarray | None = None
        self._cmd_seq = -1
        self._send_times: list[float] = []
        self._counters = dict.fromkeys(p.REASONS + ("received", "feedback", "obstacles", "sent",
                                                    "clamped_commands", "missing_periods"), 0)
        self._clock_reset()

    @property
    def url(self) -> str:
        return f"udp://{self.peer[0]}:{self.peer[1]}"

    # ------------------------------------------------------------- session
    def open(self) -> Feedback:
        """Send hello and wait for the first feedback without estop (LinkError after ``open_timeout``).

        With ``start`` given, also LinkError when the robot is not at it (nothing is sent but bye).
        """
        if self._sock is not None:
            raise LinkError(f"link to {self.url} is already open")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.bind_host, 0))
        except OSError as exc:
            sock.close()
            raise LinkError(f"cannot bind {self.bind_host}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        self._sock = sock
        self._clock_reset()
        try:
            first = self._handshake()
            self._answers = self._counters["feedback"]
            # Connected only now: during the hand-shake an answer from the wrong address is still
            # read, so that the error can say so; from now on the kernel drops everyone else's.
            sock.connect(self.peer)
        except LinkError:
            self._shut()
            raise
        except OSError as exc:
            self._shut()
            raise LinkError(f"cannot reach {self.url}: {exc.strerror or exc}") from None
        if self.start is not None:
            try:
                check_start(first.encoders, self.start, self.start_tolerance)
            except LinkError:
                self.close()  # bye before anything moved
                raise
        return first

    def _handshake(self) -> Feedback:
        sock, deadline = self._sock, time.monotonic() + self.open_timeout
        estop = False
        if self.key is not None:  # a fresh session: nothing from an earlier one can be replayed into it
            self._nonce_c, self._nonces = secrets.token_bytes(p.NONCE_SIZE), None
        self._hello_seqs = set()
        while True:
            self._hello_seqs.add(self._seq)
            hello = p.Hello(self._next(), b"" if self.key is None else self._nonce_c + p.NO_NONCE)
            self._send(p.encode(hello, self.key))
            resend = min(time.monotonic() + self.period, deadline)
            while (now := time.monotonic()) < resend:
                select.select([sock], [], [], resend - now)
                msg = self._drain()
                # A robot in its safe state may still flag estop in the feedback that answers the
                # hello re-arming it: wait (re-sending hello) for one without; never start in estop.
                if msg is not None and msg.status & STATUS_ESTOP:
                    estop = True
                elif msg is not None:
                    self._last_sent = np.asarray(msg.encoders, dtype=float).copy()
                    return self._feedback(msg)
            if time.monotonic() >= deadline:
                if estop:
                    raise LinkError(f"robot at {self.url} answers but reports estop (status bit 0) for "
                                    f"{self.open_timeout:g} s: release its e-stop (nothing was moved)")
                dropped = self._dropped()
                if dropped:
                    hint = "" if self.key is None else "; does the robot speak version 2 with the same key?"
                    raise LinkError(f"no valid answer from {self.url} within {self.open_timeout:g} s: "
                                    f"every datagram received was dropped ({dropped}{hint})")
                # A version-2 robot drops a version-1 hello without a word: it cannot answer it.
                hint = ", with the same key file?" if self.key is not None else \
                    ", or does it speak protocol version 2 and need its key: --key-file?"
                raise LinkError(f"no answer from {self.url} within {self.open_timeout:g} s "
                                f"(is the robot or `tdcr-planner sim-server` running there{hint})")

    def send(self, q_a: np.ndarray) -> None:
        """Send target q_A (5,) mm, clipped to the limits and rate-limited from the last target."""
        sock = self._require()
        q = np.asarray(q_a, dtype=float).reshape(-1)
        target = self.limit(q)
        if np.any(np.abs(target - q) > _CLAMP_COUNT_MM):
            self._counters["clamped_commands"] += 1
        now = time.monotonic()
        # The run's clock starts at the first motion command (PROTOCOL.md, Obstacles): the first
        # target that differs from the one before, the pre-flight hold repeating the encoders.
        if self._motion_t0 is None and np.any(target != self._last_sent):
            self._motion_t0 = now
        self._last_sent = target
        self._send_times.append(now)
        self._send(self._command(target), sock)

    def limit(self, q_a: np.ndarray) -> np.ndarray:
        """``q_a`` (5,) mm clipped to the limits and rate-limited from the last target sent."""
        q = np.asarray(q_a, dtype=float).reshape(-1)
        if q.size != 5 or not np.all(np.isfinite(q)):
            raise InputError(f"q_a must be 5 finite numbers, got {q_a!r}")
        if self._last_sent is None:
            raise LinkError(f"link to {self.url} is not open")
        # straight: the step stays on the line to the clipped target, inside the convex limit set
        target, _ = limit_step(self.robot, self._last_sent, self.robot.clip_actuation(q), self.period,
                               straight=True)
        return target

    @property
    def sent_seq(self) -> int | None:
        """Seq of the last command sent (-1 before the first), as the feedback's ``ack_seq`` counts."""
        return self._cmd_seq


    def receive(self) -> Feedback | None:
        """The newest feedback that arrived since the last call, or None.

        Raises LinkError (after re-sending the last target) when no feedback came
        for ``max_missing`` periods, when the robot is in its safe state, or when
        it ended the session.
        """
        self._require()
        msg = self._drain()
        now = time.monotonic()
        if msg is None:
            self._counters["missing_periods"] += 1
            silent = now - self._last_arrival
            if silent > self.max_missing * self.period:
                self.hold()
                dropped = self._dropped()
                # The hello was answered and nothing came after: the offer (version 2) or the
                # session (version 1) went to someone else between the answer and the first command.
                lone = "; the hello was answered but no session feedback followed: is another client " \
                       "or a replayer on this robot?" if self._counters["feedback"] == self._answers else ""
                raise LinkError(f"no valid feedback from {self.url} for {silent:.2f} s (more than "
                                f"{self.max_missing} control periods): motion stopped, holding position"
                                + lone + (f"; dropped so far: {dropped}" if dropped else ""))
            return None
        if msg.status & STATUS_ESTOP:
            self.hold()
            raise LinkError(f"robot at {self.url} is in its safe state (estop, status bit 0: its e-stop or "
                            "its watchdog tripped); motion stopped")
        return self._feedback(msg)

    def close(self) -> None:
        """Say bye and close the socket (idempotent)."""
        if self._sock is not None:
            try:
                if self._nonces is not None:  # version 2 before the robot answered: no session to end
                    self._send(p.encode(p.Bye(self._next(), self._nonces), self.key))
            except (LinkError, OSError):
                pass  # the bye is a courtesy: a dead link must not hide why the run ended
            finally:
                self._shut()

    def truth(self) -> TrueState | None:
        return self._truth() if self._truth is not None else None

    def obstacle_report(self) -> ObstacleReport | None:
        """The newest obstacle report :meth:`receive` has read (PROTOCOL.md, obstacles), or None.

        Positions (K, 3) mm, NaN for an obstacle not seen (or whose datagram of the report did not
        arrive); the stamp in the run's time, s since the first motion command was sent (before
        it, since now: negative), with the robot's clock mapped by the smallest lag seen.
        """
        kept = self._report
        if kept is None:
            return None
        origin = time.monotonic() if self._motion_t0 is None else self._motion_t0
        return ObstacleReport(kept.positions.copy(), kept.at_s - origin)

    def counters(self) -> dict[str, int]:
        """Dropped datagrams by reason (:data:`protocol.REASONS`), plus traffic counts."""
        return dict(self._counters)

    def timing(self) -> LinkTiming:
        """Achieved command rate and missed deadlines so far."""
        t = np.asarray(self._send_times)
        if t.size < 2:
            return LinkTiming(int(t.size), math.nan, 0, 0.0)
        dt = np.diff(t)
        return LinkTiming(int(t.size), float((t.size - 1) / (t[-1] - t[0])),
                          int(np.sum(dt > 1.5 * self.period)), float(dt.max()))

    # ------------------------------------------------------------- helpers
    def _dropped(self) -> str:
        """Dropped datagrams by reason, for error messages ('' when none was dropped)."""
        counts = {r: self._counters[r] for r in p.REASONS if self._counters[r]}
        return ", ".join(f"{n} {r}" for r, n in counts.items())

    def _require(self) -> socket.socket:
        if self._sock is None:
            raise LinkError(f"link to {self.url} is not open")
        return self._sock

    def _next(self) -> int:
        seq, self._seq = self._seq, p.next_seq(self._seq)
        return seq

    def _command(self, q_a: np.ndarray) -> bytes:
        self._cmd_seq = self._seq
        return p.encode(p.Command(self._next(), time.monotonic_ns(), q_a, self._nonces or b""), self.key)

    def _send(self, data: bytes, sock: socket.socket | None = None) -> None:
        sock = sock or self._sock
        try:
            try:
                (sock or self._require()).sendto(data, self.peer)
            except ConnectionRefusedError:
                # A connected socket reports an earlier datagram's ICMP port-unreachable on the next
                # call (the robot was not there): that error is now cleared, so send this one again.
                (sock or self._require()).sendto(data, self.peer)
        except ConnectionRefusedError:
            return  # nobody listens there yet: as lost as a datagram on the network
        except OSError as exc:
            raise LinkError(f"cannot send to {self.url}: {exc.strerror or exc}") from None
        self._counters["sent"] += 1

    def _shut(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None

    def hold(self) -> None:
        """Re-send the last target so the robot stops there rather than waiting for its watchdog."""
        if self._sock is None or self._last_sent is None:  # not open, or no feedback yet: nothing commanded
            return
        try:
            self._send(self._command(self._last_sent))
        except LinkError:
            pass  # the robot's watchdog holds it anyway

    def _drain(self) -> p.FeedbackMessage | None:
        """Read every waiting datagram; the newest valid feedback, or None. LinkError on bye."""
        sock = self._require()
        newest = None
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable: the robot is not (yet) there
                continue
            self._counters["received"] += 1
            if addr[:2] != self.peer:
                self._counters["foreign_peer"] += 1
                continue
            msg = p.decode(data, accept=(p.KIND_FEEDBACK, p.KIND_BYE, p.KIND_OBSTACLES), key=self.key,
                           from_robot=True)
            if isinstance(msg, p.Rejected):
                self._counters[msg.reason] += 1
            elif not self._in_session(msg):
                self._counters["session"] += 1
            elif isinstance(msg, p.Bye):
                self.hold()
                raise LinkError(f"robot at {self.url} ended the session (bye)")
            elif isinstance(msg, p.ObstaclesMessage):
                self._take_obstacles(msg)
            elif self._fb_seq is not None and not p.seq_after(msg.seq, self._fb_seq):
                self._counters["stale"] += 1
            else:
                assert isinstance(msg, p.FeedbackMessage)  # accept= let only these kinds through
                self._fb_seq = msg.seq
                self._counters["feedback"] += 1
                self._lag(msg.t_ns)
                newest = msg
        if newest is not None:
            self._last_arrival = time.monotonic()
        return newest

    def _clock_reset(self) -> None:
        """A new session: no robot clock offset, no run clock, no obstacle report yet."""
        self._offset = self._motion_t0 = self._report = self._obs_seq = None

    def _lag(self, t_ns: int) -> float:
        """Take a datagram sent at robot time ``t_ns`` arriving now: the clock offset, s (the smallest
        lag, i.e. the least delayed datagram's: robot time + offset is never after an arrival)."""
        lag = time.monotonic() - t_ns * 1e-9
        self._offset = lag if self._offset is None else min(self._offset, lag)
        return self._offset

    def _take_obstacles(self, msg: p.ObstaclesMessage) -> None:
        """Fill the kept report with ``msg``'s rows, or start a newer one (PROTOCOL.md, Obstacles)."""
        kept = self._report
        if (self._obs_seq is not None and not p.seq_after(msg.seq, self._obs_seq)) or \
                (kept is not None and msg.stamp_ns < kept.stamp_ns):
            self._counters["stale"] += 1
            return
        if kept is not None and msg.stamp_ns == kept.stamp_ns and msg.total != len(kept.positions):
            self._counters["malformed"] += 1
            return
        offset = self._lag(msg.t_ns)
        if kept is None or msg.stamp_ns > kept.stamp_ns:
            kept = _Report(msg.stamp_ns, np.full((msg.total, 3), np.nan), msg.stamp_ns * 1e-9 + offset)
            self._report = kept
        kept.positions[msg.first:msg.first + len(msg.positions)] = msg.positions
        self._obs_seq = msg.seq
        self._counters["obstacles"] += 1

    def _in_session(self, msg: p.Message) -> bool:
        """Version 2: whether ``msg`` belongs to this session (the first answer to the hello sets it)."""
        if self._nonces is not None:
            return msg.nonces == self._nonces
        if isinstance(msg, p.FeedbackMessage) and msg.nonces[:p.NONCE_SIZE] == self._nonce_c \
                and msg.nonces[p.NONCE_SIZE:] != p.NO_NONCE:
            self._nonces = msg.nonces
            return True
        return False

    def _feedback(self, msg: p.FeedbackMessage) -> Feedback:
        # The answer to a re-sent hello may acknowledge an earlier one of the hand-shake (version 2
        # answers a re-sent hello as the first): "no command yet" either way.
        ack = -1 if msg.ack_seq in self._hello_seqs else msg.ack_seq
        # mocap_t_ns 0: a robot that does not stamp its tip poses (taken as measured at t_ns)
        tip_t = msg.mocap_t_ns * 1e-9 if msg.mocap_t_ns else None
        return Feedback(t=msg.t_ns * 1e-9, encoders=msg.encoders, tip_position=msg.tip_position,
                        tip_direction=msg.tip_direction, status=msg.status, ack_seq=ack, tip_t=tip_t)


def local_address_for(peer: tuple[str, int]) -> str:
    """The local address to bind for talking to ``peer`` (host, port).

    127.0.0.1 when the peer is on the loopback (PROTOCOL.md: both sides bind to it unless
    told otherwise); else the address of the interface the system routes to the peer by
    (found by connecting a UDP socket, which sends nothing), or all interfaces when there
    is no route yet.
    """
    host = peer[0]
    if host.startswith("127."):
        return "127.0.0.1"
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(peer)
        return probe.getsockname()[0]
    except OSError:
        return "0.0.0.0"
    finally:
        probe.close()


def link_from_url(url: str, robot: Robot, period: float = 0.04, *, start: ArrayLike | None = None,
                  seed: int = 0, key: bytes | None = None, open_timeout: float = 2.0,
                  max_missing: int | None = None) -> UdpLink:
    """A :class:`UdpLink` for ``udp://HOST:PORT`` (InputError naming the URL otherwise).

    The link ``udp`` of :data:`~tdcr_planner.link.LINKS`; ``seed`` is not used (a robot on UDP
    has none; every link factory is called with one). ``start``, ``key``, ``open_timeout`` and
    ``max_missing`` are :class:`UdpLink`'s.
    """
    parts = urlsplit(str(url))
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "udp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise InputError(f"--link must be udp://HOST:PORT, got {url!r}")
    try:
        return UdpLink(robot, parts.hostname, port, period=period, start=start, key=key,
                       open_timeout=open_timeout, max_missing=max_missing)
    except OSError as exc:
        raise InputError(f"--link {url!r}: cannot resolve host {parts.hostname!r} ({exc})") from None


def check_start(encoders: ArrayLike, q_a_start: ArrayLike, tol: float = START_TOLERANCE_MM) -> None:
    """Refuse to move when the robot is not at the plan's start.

    Raises LinkError naming the worst actuation when any of the five encoder
    readings (mm) differs from ``q_a_start`` (5,) by more than ``tol`` mm.
    """
    enc, start = np.asarray(encoders, dtype=float), np.asarray(q_a_start, dtype=float)
    diff = np.abs(enc - start)
    k = int(np.argmax(diff))
    if diff[k] > tol:
        raise LinkError(f"robot encoders differ from the plan's start by {diff[k]:.2f} mm on {_NAMES[k]} "
                        f"(encoders {np.round(enc, 3).tolist()}, plan start "
                        f"{np.round(start, 3).tolist()}, tolerance {tol:g} mm): move the robot to the "
                        "plan's start configuration first")
