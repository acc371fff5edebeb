"""Codec of the robot link protocol, version 1 (``PROTOCOL.md``): bytes <-> typed datagrams.

Every datagram is a 12-byte little-endian header (magic ``TDCR``, version,
kind, flags, seq), a kind-specific body and a zlib CRC-32 of every byte before
it. :func:`decode` never raises: a datagram that breaks a rule comes back as
:class:`Rejected` with the reason a receiver counts it under.

>>> data = encode(Command(seq=7, t_ns=1000, q_a=np.array([1.0, 2.0, 3.0, 4.0, 5.0])))
>>> len(data), decode(data).q_a.tolist()
(64, [1.0, 2.0, 3.0, 4.0, 5.0])
>>> decode(data[:-1] + bytes([data[-1] ^ 1])).reason
'crc'
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

__all__ = [
    "MAGIC", "VERSION", "KIND_COMMAND", "KIND_FEEDBACK", "KIND_HELLO", "KIND_BYE",
    "HEADER_SIZE", "COMMAND_SIZE", "FEEDBACK_SIZE", "HELLO_SIZE", "BYE_SIZE", "SEQ_MOD",
    "REASONS", "Command", "FeedbackMessage", "Hello", "Bye", "Rejected", "Message",
    "frame", "encode", "decode", "seq_after", "next_seq",
]

MAGIC = b"TDCR"
VERSION = 1
KIND_COMMAND, KIND_FEEDBACK, KIND_HELLO, KIND_BYE = 1, 2, 3, 4
SEQ_MOD = 1 << 32

_HEADER = struct.Struct("<4sBBHI")
_CRC = struct.Struct("<I")
_COMMAND = struct.Struct("<Q5d")
_FEEDBACK = struct.Struct("<QII5d3d3dQ")

HEADER_SIZE = _HEADER.size  # 12
COMMAND_SIZE = HEADER_SIZE + _COMMAND.size + _CRC.size  # 64
FEEDBACK_SIZE = HEADER_SIZE + _FEEDBACK.size + _CRC.size  # 128
HELLO_SIZE = BYE_SIZE = HEADER_SIZE + _CRC.size  # 16
_SIZES = {KIND_COMMAND: COMMAND_SIZE, KIND_FEEDBACK: FEEDBACK_SIZE, KIND_HELLO: HELLO_SIZE,
          KIND_BYE: BYE_SIZE}

#: Reasons a receiver drops a datagram (counter names). ``length`` ... ``nonfinite`` come from
#: :func:`decode`; the others from the session logic of the receiver.
REASONS = ("length", "magic", "version", "kind", "crc", "nonfinite", "foreign_peer", "stale")

_STATUS_SENSOR_INVALID = 1 << 3  # tdcr_planner.link.base.STATUS_SENSOR_INVALID


@dataclass(frozen=True)
class Command:
    """Controller -> robot: absolute actuation target ``q_a`` (5,), mm, at controller time ``t_ns``."""

    seq: int
    t_ns: int
    q_a: np.ndarray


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


@dataclass(frozen=True)
class Hello:
    """Controller -> robot: start a session (the robot answers with feedback)."""

    seq: int


@dataclass(frozen=True)
class Bye:
    """Either way: stop streaming, end the session."""

    seq: int


@dataclass(frozen=True)
class Rejected:
    """A datagram that broke a rule; ``reason`` is one of :data:`REASONS`."""

    reason: str


Message = Command | FeedbackMessage | Hello | Bye


def frame(kind: int, seq: int, body: bytes = b"", flags: int = 0) -> bytes:
    """Header + ``body`` + CRC-32, without checking the body (for encoders and test tools)."""
    data = _HEADER.pack(MAGIC, VERSION, kind, flags, seq) + body
    return data + _CRC.pack(zlib.crc32(data))


def _finite(name: str, values: ArrayLike, n: int) -> list[float]:
    out = np.asarray(values, dtype=float).reshape(-1).tolist()
    if len(out) != n or not all(map(math.isfinite, out)):
        raise InputError(f"{name} must be {n} finite numbers, got {values!r}")
    return out


def _u32(name: str, value: int) -> int:
    if not 0 <= int(value) < SEQ_MOD:
        raise InputError(f"{name} must be in [0, 2^32), got {value}")
    return int(value)


def encode(message: Message) -> bytes:
    """The datagram of a message; ValueError for out-of-range integers or non-finite values."""
    seq = _u32("seq", message.seq)
    if isinstance(message, Command):
        body = _COMMAND.pack(int(message.t_ns), *_finite("q_a", message.q_a, 5))
        return frame(KIND_COMMAND, seq, body)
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
        return frame(KIND_FEEDBACK, seq, body)
    if isinstance(message, Hello):
        return frame(KIND_HELLO, seq)
    if isinstance(message, Bye):
        return frame(KIND_BYE, seq)
    raise TypeError(f"cannot encode {type(message).__name__}")


def decode(data: bytes, accept: Iterable[int] | None = None) -> Message | Rejected:
    """Parse one datagram; never raises.

    Parameters
    ----------
    data : bytes
        The datagram as received.
    accept : iterable of int, optional
        Kinds this receiver takes (the robot takes command, hello, bye; the
        controller feedback, bye); others are rejected as ``kind``. Default: all.

    Returns
    -------
    Command, FeedbackMessage, Hello, Bye or Rejected
        Checks in order: ``length`` (shorter than a header + CRC), ``magic``,
        ``version``, ``kind``, ``length`` (wrong for the kind), ``crc``,
        ``nonfinite``.
    """
    data = bytes(data)
    if len(data) < HELLO_SIZE:
        return Rejected("length")
    magic, version, kind, _flags, seq = _HEADER.unpack_from(data)
    if magic != MAGIC:
        return Rejected("magic")
    if version != VERSION:
        return Rejected("version")
    if kind not in _SIZES or (accept is not None and kind not in set(accept)):
        return Rejected("kind")
    if len(data) != _SIZES[kind]:
        return Rejected("length")
    if _CRC.unpack_from(data, len(data) - _CRC.size)[0] != zlib.crc32(data[:-_CRC.size]):
        return Rejected("crc")
    if kind == KIND_HELLO:
        return Hello(seq)
    if kind == KIND_BYE:
        return Bye(seq)
    if kind == KIND_COMMAND:
        t_ns, *q_a = _COMMAND.unpack_from(data, HEADER_SIZE)
        if not all(map(math.isfinite, q_a)):
            return Rejected("nonfinite")
        return Command(seq, t_ns, np.array(q_a))
    t_ns, ack_seq, status, *values, mocap_t_ns = _FEEDBACK.unpack_from(data, HEADER_SIZE)
    valid = not status & _STATUS_SENSOR_INVALID
    # With status bit 3 (sensor invalid) the tip fields carry no value: a robot may fill them with
    # NaN rather than zeros, and its encoders are still good, so only the fields in use must be finite.
    if not all(map(math.isfinite, values if valid else values[:5])):
        return Rejected("nonfinite")
    v = np.array(values)
    return FeedbackMessage(seq, t_ns, ack_seq, status, v[:5], v[5:8] if valid else None,
                           v[8:11] if valid else None, mocap_t_ns)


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
