"""The PROTOCOL.md codec: exact layout, every validity rule, round trip and corruption properties."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr_planner.link import protocol as p

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
vec = lambda n: st.lists(finite, min_size=n, max_size=n).map(np.array)  # noqa: E731

commands = st.builds(p.Command, seq=u32, t_ns=u64, q_a=vec(5))
feedbacks = st.builds(
    p.FeedbackMessage, seq=u32, t_ns=u64, ack_seq=u32, status=st.integers(0, 7), encoders=vec(5),
    tip_position=vec(3), tip_direction=vec(3), mocap_t_ns=u64)

@st.composite
def obstacle_reports(draw):
    """Obstacles datagrams: 1-48 positions within a total, some rows NaN (unseen)."""
    n = draw(st.integers(1, p.OBSTACLES_PER_DATAGRAM))
    total = draw(st.integers(n, p.OBSTACLES_MAX))
    rows = np.array([[np.nan] * 3 if r is None else r for r in
                     draw(st.lists(st.one_of(st.none(), st.lists(finite, min_size=3, max_size=3)),
                                   min_size=n, max_size=n))], dtype=float)
    t_ns = draw(u64)
    return p.ObstaclesMessage(draw(u32), t_ns, draw(st.integers(0, t_ns)), total,
                              draw(st.integers(0, total - n)), rows)


messages = st.one_of(commands, feedbacks, st.builds(p.Hello, seq=u32), st.builds(p.Bye, seq=u32),
                     obstacle_reports())


def _same(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for name, x in vars(a).items():
        y = getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y, equal_nan=True):
                return False
        elif x != y:
            return False
    return True


def test_sizes_match_protocol():
    assert (p.HEADER_SIZE, p.COMMAND_SIZE, p.FEEDBACK_SIZE, p.HELLO_SIZE, p.BYE_SIZE) == (12, 64, 128, 16, 16)


def test_command_layout_is_little_endian_with_zlib_crc():
    data = p.encode(p.Command(seq=0x01020304, t_ns=0x1122334455667788, q_a=np.arange(5.0)))
    assert data[:12] == b"TDCR" + bytes([1, 1, 0, 0, 4, 3, 2, 1])
    assert data[12:20] == bytes([0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11])
    assert struct.unpack("<5d", data[20:60]) == (0.0, 1.0, 2.0, 3.0, 4.0)
    assert struct.unpack("<I", data[60:])[0] == zlib.crc32(data[:60])


def test_feedback_layout():
    msg = p.FeedbackMessage(seq=9, t_ns=5, ack_seq=8, status=2, encoders=np.arange(5.0),
                            tip_position=np.array([1.0, 2.0, 3.0]), tip_direction=np.array([0.0, 0.0, 1.0]),
                            mocap_t_ns=4)
    data = p.encode(msg)
    assert len(data) == 128 and data[5] == 2
    assert struct.unpack("<QII5d3d3dQ", data[12:124]) == (5, 8, 2, 0, 1, 2, 3, 4, 1, 2, 3, 0, 0, 1, 4)


def test_hello_and_bye():
    assert p.encode(p.Hello(3))[5] == 3 and p.encode(p.Bye(3))[5] == 4
    assert p.decode(p.encode(p.Hello(3))) == p.Hello(3)
    assert p.decode(p.encode(p.Bye(2**32 - 1))) == p.Bye(2**32 - 1)


def test_missing_tip_travels_as_sensor_invalid():
    msg = p.FeedbackMessage(1, 2, 3, 0, np.zeros(5), None, None, 0)
    out = p.decode(p.encode(msg))
    assert out.status == 8 and out.tip_position is None and out.tip_direction is None


@pytest.mark.parametrize(("data", "reason"), [
    (b"", "length"),
    (b"TDCR" + bytes(11), "length"),
    (b"TDCX" + bytes(60), "magic"),
    (b"TDCR" + bytes([2, 1]) + bytes(58), "version"),
    (b"TDCR" + bytes([1, 0]) + bytes(58), "kind"),
    (b"TDCR" + bytes([1, 6]) + bytes(58), "kind"),
    (p.frame(p.KIND_COMMAND, 1, bytes(40)), "length"),
    (p.frame(p.KIND_HELLO, 1, bytes(48)), "length"),
    (p.encode(p.Hello(1)) + b"\0", "length"),
    (p.encode(p.Hello(1))[:-1] + b"\0", "crc"),
    (p.frame(p.KIND_COMMAND, 1, struct.pack("<Q5d", 0, 0, float("nan"), 0, 0, 0)), "nonfinite"),
    (p.frame(p.KIND_COMMAND, 1, struct.pack("<Q5d", 0, 0, 0, 0, 0, float("-inf"))), "nonfinite"),
    (p.frame(p.KIND_FEEDBACK, 1, struct.pack("<QII5d3d3dQ", *[0] * 3, *[0.0] * 10, float("inf"), 0)),
     "nonfinite"),
])
def test_every_rule_has_its_reason(data, reason):
    out = p.decode(data)
    assert out == p.Rejected(reason)
    assert reason in p.REASONS


def test_accept_filters_kinds():
    fb = p.encode(p.FeedbackMessage(1, 2, 3, 0, np.zeros(5), np.zeros(3), np.ones(3), 0))
    assert p.decode(fb, accept=(p.KIND_COMMAND, p.KIND_HELLO)) == p.Rejected("kind")
    assert isinstance(p.decode(fb, accept=(p.KIND_FEEDBACK,)), p.FeedbackMessage)


def test_encode_refuses_bad_values():
    with pytest.raises(ValueError, match=r"q_a must be 5 finite numbers"):
        p.encode(p.Command(1, 0, np.array([0, 0, np.nan, 0, 0])))
    with pytest.raises(ValueError, match=r"seq must be in \[0, 2\^32\), got 4294967296"):
        p.encode(p.Hello(2**32))
    with pytest.raises(ValueError, match=r"encoders must be 5 finite numbers"):
        p.encode(p.FeedbackMessage(1, 0, 0, 0, np.zeros(4), None, None, 0))


def test_seq_wraps():
    assert p.next_seq(2**32 - 1) == 0
    assert p.seq_after(0, 2**32 - 1) and p.seq_after(10, 2**32 - 5)
    assert not p.seq_after(2**32 - 5, 10)
    assert not p.seq_after(7, 7) and not p.seq_after(6, 7)
    assert p.seq_after(7 + 2**31 - 1, 7) and not p.seq_after(7 + 2**31, 7)


@settings(max_examples=300, deadline=None)
@given(messages)
def test_round_trip(msg):
    assert _same(p.decode(p.encode(msg)), msg)


@settings(max_examples=300, deadline=None)
@given(messages, st.data())
def test_any_single_corrupted_byte_is_rejected(msg, data):
    raw = bytearray(p.encode(msg))
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    raw[i] ^= data.draw(st.integers(1, 255), label="xor")
    assert isinstance(p.decode(bytes(raw)), p.Rejected)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise(data):
    out = p.decode(data)
    assert isinstance(out, p.Rejected) or p.encode(out) == data


def _obstacles(**kw):
    fields = dict(seq=3, t_ns=2_000_000_000, stamp_ns=1_960_000_000, total=4, first=1,
                  positions=np.array([[1.0, 2.0, 3.0], [np.nan] * 3, [4.0, 5.0, 6.0]]))
    return p.ObstaclesMessage(**{**fields, **kw})


def test_obstacles_layout_and_unseen_rows():
    data = p.encode(_obstacles())
    assert len(data) == p.obstacles_size(3) == 52 + 3 * 24 and data[5] == p.KIND_OBSTACLES
    assert struct.unpack("<QQIIIQ", data[12:48]) == (2_000_000_000, 1_960_000_000, 4, 1, 3, 0b101)
    # an unseen obstacle travels as zeros and a clear bit, and comes back as NaN
    assert struct.unpack("<9d", data[48:120]) == (1, 2, 3, 0, 0, 0, 4, 5, 6)
    out = p.decode(data)
    assert _same(out, _obstacles()) and np.isnan(out.positions[1]).all()
    assert p.obstacles_size(p.OBSTACLES_PER_DATAGRAM) == 1204
    assert p.obstacles_size(p.OBSTACLES_PER_DATAGRAM, authenticated=True) == 1248


def _obstacles_frame(t_ns=10, stamp_ns=5, total=4, first=0, count=2, seen=0b11, rows=None, n=None):
    rows = np.ones((count if n is None else n, 3)) if rows is None else rows
    body = struct.pack("<QQIIIQ", t_ns, stamp_ns, total, first, count, seen) + rows.astype("<f8").tobytes()
    return p.frame(p.KIND_OBSTACLES, 1, body)


@pytest.mark.parametrize(("data", "reason"), [
    (_obstacles_frame(n=3), "length"),  # a count that is not the datagram's
    (_obstacles_frame()[:40], "length"),  # too short to hold a count
    (_obstacles_frame(count=0), "malformed"),
    (_obstacles_frame(count=49, total=100), "malformed"),
    (_obstacles_frame(total=0), "malformed"),
    (_obstacles_frame(total=p.OBSTACLES_MAX + 1), "malformed"),
    (_obstacles_frame(first=3), "malformed"),  # past the total
    (_obstacles_frame(seen=0b111), "malformed"),  # a bit beyond the count
    (_obstacles_frame(stamp_ns=11), "malformed"),  # measured after it was sent
    (_obstacles_frame(rows=np.array([[1.0, np.nan, 2.0], [0.0, 0.0, 0.0]])), "nonfinite"),
    (_obstacles_frame(rows=np.array([[1.0, 2.0, 3.0], [np.inf, 0.0, 0.0]])), "nonfinite"),
])
def test_every_obstacles_rule_has_its_reason(data, reason):
    assert p.decode(data) == p.Rejected(reason)


def test_an_unseen_row_may_hold_anything():
    out = p.decode(_obstacles_frame(seen=0b01, rows=np.array([[1.0, 2.0, 3.0], [np.nan, np.inf, 0.0]])))
    assert out.positions[0].tolist() == [1, 2, 3] and np.isnan(out.positions[1]).all()


def test_a_receiver_that_does_not_take_obstacles_drops_them_as_kind():
    # the robot's accept list, and every receiver before the kind existed: rejected before the
    # length, whatever the length, so a peer that does not know the kind just counts it
    data = p.encode(_obstacles())
    assert p.decode(data, accept=(p.KIND_COMMAND, p.KIND_HELLO, p.KIND_BYE)) == p.Rejected("kind")
    assert p.decode(data, accept=(p.KIND_FEEDBACK, p.KIND_BYE)) == p.Rejected("kind")


@pytest.mark.parametrize(("kw", "message"), [
    (dict(positions=np.zeros((0, 3))), r"positions must be \(n, 3\) with 1 <= n <= 48"),
    (dict(positions=np.zeros((49, 3)), total=100), r"1 <= n <= 48, got shape \(49, 3\)"),
    (dict(positions=np.zeros(3)), r"positions must be \(n, 3\)"),
    (dict(first=2), r"first = 2 with 3 positions must lie in total = 4"),
    (dict(total=10001, first=0), r"total = 10001 obstacles \(1 to 10000\)"),
    (dict(stamp_ns=3_000_000_000), r"stamp_ns = 3000000000 must be in \[0, t_ns"),
    (dict(positions=np.array([[1.0, np.nan, 3.0]])), r"3 finite numbers, or 3 NaN when not seen"),
    (dict(positions=np.array([[1.0, np.inf, 3.0]])), r"3 finite numbers"),
])
def test_encode_refuses_bad_obstacles(kw, message):
    with pytest.raises(ValueError, match=message):
        p.encode(_obstacles(**kw))
