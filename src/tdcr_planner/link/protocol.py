"""Codec of the robot link protocol (``docs/PROTOCOL.md``): bytes <-> typed datagrams.

Version 1: a 12-byte little-endian header (magic ``TDCR``, version, kind,
flags, seq), a kind-specific body and a zlib CRC-32 of every byte before it.
Version 2 (with a pre-shared ``key``): the same header, then the session's two
nonces (controller's, robot's; 16 bytes each), the same body and a 16-byte
truncated HMAC-SHA256 tag instead of the CRC. Every kind has one length but
``obstacles``, whose length follows its count of obstacles. :func:`decode` never raises: a
datagram that breaks a rule comes back as :class:`Rejected` with the reason a
receiver counts it under.

>>> data = encode(Command(seq=7, t_ns=1000, q_a=np.array([1.0, 2.0, 3.0, 4.0, 5.0])))
>>> len(data), decode(data).q_a.tolist()
(64, [1.0, 2.0, 3.0, 4.0, 5.0])
>>> decode(data[:-1] + bytes([data[-1] ^ 1])).reason
'crc'
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

__all__ = [
    "MAGIC", "VERSION", "KIND_COMMAND", "KIND_FEEDBACK", "KIND_HELLO", "KIND_BYE", "KIND_OBSTACLES",
    "HEADER_SIZE", "COMMAND_SIZE", "FEEDBACK_SIZE", "HELLO_SIZE", "BYE_SIZE", "SEQ_MOD",
    "OBSTACLES_PER_DATAGRAM", "OBSTACLES_MAX", "obstacles_size",
    "REASONS", "Command", "FeedbackMessage", "Hello", "Bye", "ObstaclesMessage", "Rejected", "Message",
    "frame", "encode", "decode", "seq_after", "next_seq", "AUTH_VERSION", "NONCE_SIZE", "TAG_SIZE",
    "KEY_MIN_BYTES", "FLAG_FROM_ROBOT", "NO_NONCE", "auth_size", "tag", "check_key",
]

MAGIC = b"TDCR"
VERSION = 1
KIND_COMMAND, KIND_FEEDBACK, KIND_HELLO, KIND_BYE = 1, 2, 3, 4
#: Robot -> controller: the obstacles' tracked positions (a body of variable length).
KIND_OBSTACLES = 5
SEQ_MOD = 1 << 32

_HEADER = struct.Struct("<4sBBHI")
_CRC = struct.Struct("<I")
_COMMAND = struct.Struct("<Q5d")
_FEEDBACK = struct.Struct("<QII5d3d3dQ")
_OBSTACLES = struct.Struct("<QQIIIQ")  # t_ns, stamp_ns, total, first, count, seen; then count x 3 f64
_POSITION_SIZE = 24
#: Most obstacles one ``obstacles`` datagram carries; a report of more spans several datagrams. Its
#: largest datagram (1204 bytes in version 1, 1248 in version 2) fits a 1500-byte MTU unfragmented.
OBSTACLES_PER_DATAGRAM = 48
#: Most obstacles a report may hold (as many as a scene may, docs/RANGES.md).
OBSTACLES_MAX = 10000

HEADER_SIZE = _HEADER.size  # 12
COMMAND_SIZE = HEADER_SIZE + _COMMAND.size + _CRC.size  # 64
FEEDBACK_SIZE = HEADER_SIZE + _FEEDBACK.size + _CRC.size  # 128
HELLO_SIZE = BYE_SIZE = HEADER_SIZE + _CRC.size  # 16
_SIZES = {KIND_COMMAND: COMMAND_SIZE, KIND_FEEDBACK: FEEDBACK_SIZE, KIND_HELLO: HELLO_SIZE,
          KIND_BYE: BYE_SIZE}

#: Reasons a receiver drops a datagram (counter names). ``length`` ... ``nonfinite`` come from
#: :func:`decode`; the others from the session logic of the receiver.
REASONS = ("length", "magic", "version", "kind", "crc", "tag", "direction", "nonfinite", "foreign_peer",
           "session", "stale", "malformed")

#: Version 2: authenticated datagrams (pre-shared key, session nonces, HMAC-SHA256 tag).
AUTH_VERSION = 2
NONCE_SIZE = 16
TAG_SIZE = 16
#: Shortest pre-shared key, bytes (128 bits: the tag's strength).
KEY_MIN_BYTES = 16
#: Version 2 flags bit 0: the datagram goes robot -> controller (authenticated, so a datagram
#: cannot be reflected back to its sender).
FLAG_FROM_ROBOT = 1
#: The robot's nonce in a hello, which comes before the robot has chosen one.
NO_NONCE = bytes(NONCE_SIZE)
_NONCES = 2 * NONCE_SIZE
# Version 2 adds the nonces and trades the 4-byte CRC for the 16-byte tag.
_AUTH_EXTRA = _NONCES + TAG_SIZE - _CRC.size
_AUTH_SIZES = {kind: size + _AUTH_EXTRA for kind, size in _SIZES.items()}


def auth_size(kind: int) -> int:
    """Length of a version 2 datagram of ``kind``, bytes (hello and bye 60, command 108, feedback 172)."""
    return _AUTH_SIZES[kind]


def obstacles_size(count: int, authenticated: bool = False) -> int:
    """Length of an ``obstacles`` datagram carrying ``count`` obstacles, bytes: 52 + 24 count in
    version 1, 96 + 24 count in version 2 (``authenticated``)."""
    size = HEADER_SIZE + _OBSTACLES.size + _POSITION_SIZE * int(count) + _CRC.size
    return size + _AUTH_EXTRA if authenticated else size


_STATUS_SENSOR_INVALID = 1 << 3  # tdcr_planner.link.base.STATUS_SENSOR_INVALID


@dataclass(frozen=True)
class Command:
    """Controller -> robot: absolute actuation target ``q_a`` (5,), mm, at controller time ``t_ns``."""

    seq: int
    t_ns: int
    q_a: np.ndarray
    nonces: bytes = b""


@dataclass(frozen=True)
class FeedbackMessage:
    """Robot -> controller: one measurement.

    ``tip_position`` (3,) mm and ``tip_direction`` (3,) are None when status bit 3
    (sensor invalid) is set; they then travel as zeros (on decoding, whatever they hold, NaN
    included, is ignored).
    """

    seq: int
    t_ns: int
    ack_seq: int
    status: int
    encoders: np.ndarray
    tip_position: np.ndarray | None
    tip_direction: np.ndarray | None
    mocap_t_ns: int
    nonces: bytes = b""


@dataclass(frozen=True)
class Hello:
    """Controller -> robot: start a session (the robot answers with feedback).

    In version 2, ``nonces`` is the controller's fresh random nonce followed by :data:`NO_NONCE`.
    """

    seq: int
    nonces: bytes = b""


@dataclass(frozen=True)
class Bye:
    """Either way: stop streaming, end the session (``from_robot``: its direction, version 2)."""

    seq: int
    nonces: bytes = b""
    from_robot: bool = False


@dataclass(frozen=True)
class ObstaclesMessage:
    """Robot -> controller: tracked positions of obstacles ``first`` ... ``first + n - 1`` of the
    robot's ``total``, measured at ``stamp_ns`` and sent at ``t_ns`` (both the robot's clock, as
    feedback's ``mocap_t_ns`` and ``t_ns``).

    ``positions`` (n, 3) mm, 1 <= n <= :data:`OBSTACLES_PER_DATAGRAM`; a row of NaN is an obstacle
    not seen (it travels as a clear bit of ``seen`` and zeros).
    """

    seq: int
    t_ns: int
    stamp_ns: int
    total: int
    first: int
    positions: np.ndarray
    nonces: bytes = b""


@dataclass(frozen=True)
class Rejected:
    """A datagram that broke a rule; ``reason`` is one of :data:`REASONS`."""

    reason: str


Message = Command | FeedbackMessage | Hello | Bye | ObstaclesMessage

# Every message carries ``nonces``: empty in version 1, the session's 32 bytes (controller's nonce,
# robot's nonce) in version 2, where they are the authenticated part of the datagram after the header.


def check_key(key: bytes) -> bytes:
    """``key`` as bytes; InputError when it is shorter than :data:`KEY_MIN_BYTES`."""
    key = bytes(key)
    if len(key) < KEY_MIN_BYTES:
        raise InputError(f"the link key must be at least {KEY_MIN_BYTES} bytes, got {len(key)}")
    return key


def tag(key: bytes, data: bytes) -> bytes:
    """The version 2 tag of ``data`` (every byte before the tag): HMAC-SHA256 truncated to 16 bytes."""
    return hmac.new(key, data, hashlib.sha256).digest()[:TAG_SIZE]


def frame(kind: int, seq: int, body: bytes = b"", flags: int = 0, *, key: bytes | None = None,
          nonces: bytes = b"") -> bytes:
    """Header + ``body`` + CRC-32 (version 1), or with ``key`` header + ``nonces`` + ``body`` + tag
    (version 2), without checking the body (for encoders and test tools)."""
    if key is None:
        data = _HEADER.pack(MAGIC, VERSION, kind, flags, seq) + body
        return data + _CRC.pack(zlib.crc32(data))
    if len(nonces) != _NONCES:
        raise InputError(f"a version 2 datagram needs {_NONCES} bytes of nonces, got {len(nonces)}")
    data = _HEADER.pack(MAGIC, AUTH_VERSION, kind, flags, seq) + bytes(nonces) + body
    return data + tag(key, data)


def _finite(name: str, values: ArrayLike, n: int) -> list[float]:
    out = np.asarray(values, dtype=float).reshape(-1).tolist()
    if len(out) != n or not all(map(math.isfinite, out)):
        raise InputError(f"{name} must be {n} finite numbers, got {values!r}")
    return out


def _u32(name: str, value: int) -> int:
    if not 0 <= int(value) < SEQ_MOD:
        raise InputError(f"{name} must be in [0, 2^32), got {value}")
    return int(value)


def _obstacles_body(message: ObstaclesMessage) -> bytes:
    """The body of an ``obstacles`` datagram; InputError naming the field that is out of range."""
    rows = np.asarray(message.positions, dtype=float)
    n = len(rows) if rows.ndim == 2 and rows.shape[1] == 3 else 0
    if not 1 <= n <= OBSTACLES_PER_DATAGRAM:
        raise InputError(f"positions must be (n, 3) with 1 <= n <= {OBSTACLES_PER_DATAGRAM}, "
                         f"got shape {rows.shape}")
    total, first = int(message.total), int(message.first)
    if not (1 <= total <= OBSTACLES_MAX and 0 <= first and first + n <= total):
        raise InputError(f"obstacles first = {first} with {n} positions must lie in total = {total} "
                         f"obstacles (1 to {OBSTACLES_MAX})")
    if not 0 <= int(message.stamp_ns) <= int(message.t_ns):
        raise InputError(f"stamp_ns = {message.stamp_ns} must be in [0, t_ns = {message.t_ns}]: "
                         "a measurement is sent after it is made")
    seen = ~np.isnan(rows).all(axis=1)
    if not np.isfinite(rows[seen]).all():
        raise InputError("each obstacle's position must be 3 finite numbers, or 3 NaN when not seen")
    mask = int(np.sum(seen.astype(np.uint64) << np.arange(n, dtype=np.uint64)))
    return _OBSTACLES.pack(int(message.t_ns), int(message.stamp_ns), total, first, n, mask) + \
        np.where(seen[:, None], rows, 0.0).astype("<f8").tobytes()


def encode(message: Message, key: bytes | None = None) -> bytes:
    """The datagram of a message; InputError for out-of-range integers or non-finite values.

    Without ``key``: version 1 (``message.nonces`` must be empty). With ``key``: version 2,
    authenticated with it (``message.nonces`` must be 32 bytes).
    """
    seq = _u32("seq", message.seq)
    if key is None and message.nonces:
        raise InputError("nonces travel in version 2 only: give the key")

    def framed(kind: int, body: bytes = b"", from_robot: bool = False) -> bytes:
        flags = FLAG_FROM_ROBOT if key is not None and from_robot else 0
        return frame(kind, seq, body, flags, key=key, nonces=message.nonces)

    if isinstance(message, Command):
        body = _COMMAND.pack(int(message.t_ns), *_finite("q_a", message.q_a, 5))
        return framed(KIND_COMMAND, body)
    if isinstance(message, FeedbackMessage):
        status = _u32("status", message.status)
        if message.tip_position is None or message.tip_direction is None:
            status |= _STATUS_SENSOR_INVALID
            tip = direction = [0.0, 0.0, 0.0]
        else:
            tip = _finite("tip_position", message.tip_position, 3)
            direction = _finite("tip_direction", message.tip_direction, 3)
        body = _FEEDBACK.pack(int(message.t_ns), _u32("ack_seq", message.ack_seq), status,
                              *_finite("encoders", message.encoders, 5), *tip, *direction,
                              int(message.mocap_t_ns))
        return framed(KIND_FEEDBACK, body, from_robot=True)
    if isinstance(message, ObstaclesMessage):
        return framed(KIND_OBSTACLES, _obstacles_body(message), from_robot=True)
    if isinstance(message, Hello):
        return framed(KIND_HELLO)
    if isinstance(message, Bye):
        return framed(KIND_BYE, from_robot=message.from_robot)
    raise TypeError(f"cannot encode {type(message).__name__}")


def decode(data: bytes, accept: Iterable[int] | None = None, key: bytes | None = None,
           from_robot: bool | None = None) -> Message | Rejected:
    """Parse one datagram; never raises.

    Parameters
    ----------
    data : bytes
        The datagram as received.
    accept : iterable of int, optional
        Kinds this receiver takes (the robot takes command, hello, bye; the
        controller feedback, bye and obstacles); others are rejected as ``kind``,
        as a receiver that does not know a kind rejects it. Default: all.
    key : bytes, optional
        The pre-shared key: version 2 datagrams only (version 1 is rejected as
        ``version``, so a keyed receiver cannot be downgraded). Without it,
        version 1 only.
    from_robot : bool, optional
        Version 2: the direction the receiver takes (True at the controller,
        False at the robot); the other is rejected as ``direction``. Default: both.

    Returns
    -------
    Command, FeedbackMessage, Hello, Bye, ObstaclesMessage or Rejected
        Checks in order: ``length`` (shorter than the shortest datagram), ``magic``,
        ``version``, ``kind``, ``length`` (wrong for the kind, or for an obstacles
        datagram's count), ``crc`` (version 1) or ``tag`` (version 2), ``direction``
        (version 2), ``malformed`` (an obstacles datagram's fields out of their ranges),
        ``nonfinite``.
    """
    data = bytes(data)
    version, sizes = (VERSION, _SIZES) if key is None else (AUTH_VERSION, _AUTH_SIZES)
    # version 2 reads the header as soon as there is one, so a version 1 datagram is told as such
    if len(data) < (sizes[KIND_HELLO] if key is None else HEADER_SIZE):
        return Rejected("length")
    magic, got_version, kind, flags, seq = _HEADER.unpack_from(data)
    if magic != MAGIC:
        return Rejected("magic")
    if got_version != version:
        return Rejected("version")
    if (kind not in sizes and kind != KIND_OBSTACLES) or (accept is not None and kind not in set(accept)):
        return Rejected("kind")
    if len(data) != _length(kind, data, key is not None):
        return Rejected("length")
    offset, nonces = HEADER_SIZE, b""
    if key is None:
        if _CRC.unpack_from(data, len(data) - _CRC.size)[0] != zlib.crc32(data[:-_CRC.size]):
            return Rejected("crc")
    else:
        # compare_digest: the time taken must not tell a forger how many tag bytes were right
        if not hmac.compare_digest(data[-TAG_SIZE:], tag(key, data[:-TAG_SIZE])):
            return Rejected("tag")
        sent_by_robot = bool(flags & FLAG_FROM_ROBOT)
        if (from_robot is not None and sent_by_robot != from_robot) or \
                (kind in _FROM_ROBOT and not sent_by_robot) or (kind in (KIND_COMMAND, KIND_HELLO)
                                                                   and sent_by_robot):
            return Rejected("direction")
        nonces = data[HEADER_SIZE:HEADER_SIZE + _NONCES]
        offset += _NONCES
    if kind == KIND_HELLO:
        return Hello(seq, nonces)
    if kind == KIND_BYE:
        return Bye(seq, nonces, bool(key is not None and flags & FLAG_FROM_ROBOT))
    if kind == KIND_OBSTACLES:
        return _obstacles(data, offset, seq, nonces)
    if kind == KIND_COMMAND:
        t_ns, *q_a = _COMMAND.unpack_from(data, offset)
        if not all(map(math.isfinite, q_a)):
            return Rejected("nonfinite")
        return Command(seq, t_ns, np.array(q_a), nonces)
    t_ns, ack_seq, status, *values, mocap_t_ns = _FEEDBACK.unpack_from(data, offset)
    valid = not status & _STATUS_SENSOR_INVALID
    # With status bit 3 (sensor invalid) the tip fields carry no value: a robot may fill them with
    # NaN rather than zeros, and its encoders are still good, so only the fields in use must be finite.
    if not all(map(math.isfinite, values if valid else values[:5])):
        return Rejected("nonfinite")
    v = np.array(values)
    return FeedbackMessage(seq, t_ns, ack_seq, status, v[:5], v[5:8] if valid else None,
                           v[8:11] if valid else None, mocap_t_ns, nonces)


_FROM_ROBOT = (KIND_FEEDBACK, KIND_OBSTACLES)


def _length(kind: int, data: bytes, authenticated: bool) -> int:
    """The length a datagram of ``kind`` must have (-1: too short to say), bytes."""
    if kind != KIND_OBSTACLES:
        return (_AUTH_SIZES if authenticated else _SIZES)[kind]
    at = HEADER_SIZE + (_NONCES if authenticated else 0) + 24  # count: after t_ns, stamp_ns, total, first
    if len(data) < at + 4:
        return -1
    return obstacles_size(struct.unpack_from("<I", data, at)[0], authenticated)


def _obstacles(data: bytes, offset: int, seq: int, nonces: bytes) -> ObstaclesMessage | Rejected:
    """The body at ``offset`` of an authentic obstacles datagram of the right length, checked."""
    t_ns, stamp_ns, total, first, count, seen = _OBSTACLES.unpack_from(data, offset)
    if not (1 <= count <= OBSTACLES_PER_DATAGRAM and 1 <= total <= OBSTACLES_MAX
            and first + count <= total and seen >> count == 0 and stamp_ns <= t_ns):
        return Rejected("malformed")
    rows = np.frombuffer(data, "<f8", 3 * count, offset + _OBSTACLES.size).reshape(count, 3)
    mask = ((np.uint64(seen) >> np.arange(count, dtype=np.uint64)) & np.uint64(1)) == 1
    if not np.isfinite(rows[mask]).all():
        return Rejected("nonfinite")
    # an unseen obstacle's fields carry no value (as the tip's under sensor invalid): NaN says so
    return ObstaclesMessage(seq, t_ns, stamp_ns, total, first, np.where(mask[:, None], rows, np.nan),
                            nonces)


def seq_after(seq: int, last: int) -> bool:
    """Whether ``seq`` is newer than ``last`` modulo 2^32 (serial-number arithmetic, RFC 1982).

    Equal is not newer (a replay); a difference of 2^31 or more counts as older.

    >>> seq_after(0, 2**32 - 1), seq_after(5, 5), seq_after(4, 5)
    (True, False, False)
    """
    return 0 < (seq - last) % SEQ_MOD < SEQ_MOD // 2


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (wraps at 2^32)."""
    return (seq + 1) % SEQ_MOD
