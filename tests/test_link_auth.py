"""Protocol version 2 (docs/PROTOCOL.md): the document's test vectors, tags, replay and takeover attempts."""

from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link_helpers import IdealPlant, IdealSensors, run_cycles, wait_for
from tdcr_planner.errors import ConfigError
from tdcr_planner.link import protocol as p
from tdcr_planner.link.base import LinkError
from tdcr_planner.link.keys import read_key_file
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.model.robot import Robot

ROBOT = Robot.default()
Q0 = ROBOT.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))
DOC = Path(__file__).parents[1] / "docs" / "PROTOCOL.md"
KEY = bytes(range(32))
NONCE_C = bytes.fromhex("a0a1a2a3a4a5a6a7a8a9aaabacadaeaf")
NONCE_R = bytes.fromhex("b0b1b2b3b4b5b6b7b8b9babbbcbdbebf")
SESSION = NONCE_C + NONCE_R


def doc_vectors() -> dict[str, bytes]:
    """The hex datagrams of PROTOCOL.md's "Test vectors" block, by their label."""
    text = DOC.read_text()
    block = text[text.index("### Test vectors"):]
    body = block[block.index("```text") + 7:block.index("```", block.index("```text") + 7)]
    vectors, name = {}, None
    for line in body.strip().splitlines():
        if re.fullmatch(r"[0-9a-f]+", line.strip()):
            vectors[name] += bytes.fromhex(line.strip())
        elif line.strip():
            name = line.split(":")[0]
            vectors[name] = b""
            size = int(re.search(r"; (\d+) bytes$", line).group(1))
            vectors[name + " size"] = size
    return vectors


EXPECTED = {
    "hello": p.Hello(0, NONCE_C + p.NO_NONCE),
    "feedback": p.FeedbackMessage(0, 1_000_000_000, 0, 0, np.array([1.0, 2.0, 3.0, 4.0, 5.0]),
                                  np.array([10.0, 20.0, 300.0]), np.array([0.0, 0.0, 1.0]), 999_000_000,
                                  SESSION),
    "command": p.Command(1, 123_456_789, np.array([1.5, -1.5, 0.5, -0.5, 12.0]), SESSION),
    "bye from the controller": p.Bye(2, SESSION),
    "bye from the robot": p.Bye(1, SESSION, from_robot=True),
    "obstacles": p.ObstaclesMessage(2, 1_040_000_000, 1_000_000_000, 2, 0,
                                    np.array([[40.0, -30.0, 250.0], [np.nan] * 3]), SESSION),
}


def _same(a, b) -> bool:
    return type(a) is type(b) and all(
        np.array_equal(x, getattr(b, k), equal_nan=True) if isinstance(x, np.ndarray) else x == getattr(b, k)
        for k, x in vars(a).items())


def test_doc_key_is_the_vectors_key():
    assert "Key `000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f`" in DOC.read_text()


@pytest.mark.parametrize("name", list(EXPECTED))
def test_document_test_vectors(name):
    vectors = doc_vectors()
    data = vectors[name]
    assert len(data) == vectors[name + " size"]
    assert p.encode(EXPECTED[name], KEY) == data
    from_robot = isinstance(EXPECTED[name], p.FeedbackMessage | p.ObstaclesMessage) or \
        getattr(EXPECTED[name], "from_robot", False)
    assert _same(p.decode(data, key=KEY, from_robot=from_robot), EXPECTED[name])
    assert data[4] == 2 and data[12:28] == NONCE_C
    # the tag is the truncated HMAC-SHA256 of every byte before it, as the document says
    import hashlib
    import hmac
    assert data[-16:] == hmac.new(KEY, data[:-16], hashlib.sha256).digest()[:16]


def test_sizes_of_version_2():
    assert [p.auth_size(k) for k in (p.KIND_HELLO, p.KIND_BYE, p.KIND_COMMAND, p.KIND_FEEDBACK)] == \
        [60, 60, 108, 172]


def test_every_version_2_rule_has_its_reason():
    cmd = p.encode(EXPECTED["command"], KEY)
    v1 = p.encode(p.Command(1, 0, np.zeros(5)))
    robot_bye = p.encode(EXPECTED["bye from the robot"], KEY)
    forged_fb = p.frame(p.KIND_FEEDBACK, 0, p.encode(EXPECTED["feedback"], KEY)[44:-16], 0, key=KEY,
                        nonces=SESSION)  # feedback without the robot's direction bit
    cases = [
        (cmd[:11], "length"), (cmd[:-1], "length"), (v1, "version"),
        (cmd[:-1] + bytes([cmd[-1] ^ 1]), "tag"), (cmd[:30] + b"\0" + cmd[31:], "tag"),
        (p.encode(EXPECTED["command"], bytes(32)), "tag"),
        (robot_bye, "direction"), (forged_fb, "direction"),
        (p.frame(p.KIND_COMMAND, 1, np.array([0, 0, 0, 0, np.nan], "<f8").tobytes().rjust(48, b"\0"),
                 key=KEY, nonces=SESSION), "nonfinite"),
    ]
    for data, reason in cases:
        assert p.decode(data, key=KEY, from_robot=False) == p.Rejected(reason), reason
    obstacles = p.encode(EXPECTED["obstacles"], KEY)
    unsigned = p.frame(p.KIND_OBSTACLES, 2, obstacles[44:-16], p.FLAG_FROM_ROBOT, key=bytes(32),
                       nonces=SESSION)  # tagged with another key
    toward_robot = p.frame(p.KIND_OBSTACLES, 2, obstacles[44:-16], 0, key=KEY, nonces=SESSION)
    for data, reason in [(unsigned, "tag"), (obstacles[:-1] + bytes([obstacles[-1] ^ 1]), "tag"),
                         (toward_robot, "direction"), (p.encode(p.ObstaclesMessage(
                             2, 1, 0, 1, 0, np.zeros((1, 3)))), "version")]:
        assert p.decode(data, key=KEY, from_robot=True) == p.Rejected(reason), reason
    assert p.decode(cmd) == p.Rejected("version")  # a version 1 receiver drops version 2
    assert p.decode(robot_bye, key=KEY, from_robot=True) == EXPECTED["bye from the robot"]


def test_encode_refuses_nonces_without_key_and_short_keys():
    with pytest.raises(ValueError, match="nonces travel in version 2 only"):
        p.encode(EXPECTED["command"])
    with pytest.raises(ValueError, match="needs 32 bytes of nonces, got 0"):
        p.encode(p.Hello(1), KEY)
    with pytest.raises(ValueError, match="at least 16 bytes, got 8"):
        UdpLink(ROBOT, key=bytes(8))


nonces = st.binary(min_size=32, max_size=32)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec = lambda n: st.lists(finite, min_size=n, max_size=n).map(np.array)  # noqa: E731
messages = st.one_of(
    st.builds(p.Command, seq=st.integers(0, 2**32 - 1), t_ns=st.integers(0, 2**64 - 1), q_a=vec(5),
              nonces=nonces),
    st.builds(p.FeedbackMessage, seq=st.integers(0, 2**32 - 1), t_ns=st.integers(0, 2**64 - 1),
              ack_seq=st.integers(0, 2**32 - 1), status=st.integers(0, 7), encoders=vec(5),
              tip_position=vec(3), tip_direction=vec(3), mocap_t_ns=st.integers(0, 2**64 - 1),
              nonces=nonces),
    st.builds(p.Hello, seq=st.integers(0, 2**32 - 1), nonces=nonces),
    st.builds(p.Bye, seq=st.integers(0, 2**32 - 1), nonces=nonces, from_robot=st.booleans()),
    st.builds(p.ObstaclesMessage, seq=st.integers(0, 2**32 - 1), t_ns=st.integers(2**40, 2**64 - 1),
              stamp_ns=st.integers(0, 2**40), total=st.integers(48, 10000), first=st.integers(0, 10000 - 48),
              positions=st.integers(1, 48).flatmap(lambda n: st.lists(vec(3), min_size=n, max_size=n))
              .map(np.array), nonces=nonces).filter(lambda m: m.first + len(m.positions) <= m.total))


@settings(max_examples=200, deadline=None)
@given(messages, st.data())
def test_round_trip_and_any_corrupted_byte_is_rejected(msg, data):
    raw = bytearray(p.encode(msg, KEY))
    assert _same(p.decode(bytes(raw), key=KEY), msg)
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    raw[i] ^= data.draw(st.integers(1, 255), label="xor")
    assert isinstance(p.decode(bytes(raw), key=KEY), p.Rejected)


# ------------------------------------------------------------------ sessions over loopback
def make_server(**options):
    options = {"rate": 50.0, "watchdog_s": 0.3, "key": KEY, **options}
    plant = IdealPlant(Q0)
    return SimServer(ROBOT, plant, IdealSensors(), **options), plant


class Raw:
    """A bare version 2 speaker with its own socket (an attacker, or a replaying recorder)."""

    def __init__(self, server, key=KEY):
        self.addr, self.key = server.address, key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.3)

    def send(self, data):
        self.sock.sendto(data, self.addr)

    def answers(self):
        out = []
        try:
            while True:
                out.append(p.decode(self.sock.recv(4096), key=self.key, from_robot=True))
        except (TimeoutError, BlockingIOError):
            return out

    def close(self):
        self.sock.close()


def recording(link):
    """Make ``link`` remember every datagram it sends."""
    sent, orig = [], link._send

    def capture(data, sock=None):
        sent.append(data)
        orig(data, sock)

    link._send = capture
    return sent


def test_version_2_session_moves_the_robot_and_version_1_cannot():
    server, plant = make_server()
    with server:
        with UdpLink(ROBOT, *server.address, period=0.02, key=KEY) as link:
            first = link.open()
            assert first.ack_seq == -1 and first.status == 0
            goal = Q0 + np.array([0.1, -0.1, 0.05, 0.0, 0.2])
            fbs = run_cycles(link, 10, lambda k: goal)
            assert sum(f is not None for f in fbs) >= 8 and fbs[-1].ack_seq == 10
            np.testing.assert_allclose(plant.q_a, goal, atol=1e-12)
        assert wait_for(lambda: server.counters()["byes"] == 1)
        assert server.counters()["commands"] == 10 and server.dropped() == 0
        for key, reason, hint in ((None, "version", "need its key: --key-file?"),
                                  (bytes(32), "tag", "with the same key file?")):
            other = UdpLink(ROBOT, *server.address, period=0.02, key=key, open_timeout=0.15)
            with pytest.raises(LinkError, match=r"no answer from .* within 0\.15 s") as info:
                other.open()
            assert str(info.value).endswith(f"{hint})")
            assert server.counters()[reason] >= 1
    assert server.counters()["hellos"] == 1 and server.state().peer is None


def test_a_stranger_cannot_start_end_or_take_over_a_session():
    server, plant = make_server()
    stranger = Raw(server, key=bytes(32))
    with server:
        # before the controller: a hello with a wrong tag is dropped and locks nothing
        stranger.send(p.encode(p.Hello(1, bytes(16) + p.NO_NONCE), bytes(32)))
        assert wait_for(lambda: server.counters()["tag"] == 1)
        assert server.state().peer is None and not stranger.answers()
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        sent = recording(link)
        link.open()
        run_cycles(link, 5, lambda k: Q0 + 0.02 * k)
        # during the session: the controller's own hello and commands, replayed from elsewhere,
        # and forged datagrams (wrong key) are all dropped; the peer stays the controller
        for data in sent:
            stranger.send(data)
        stranger.send(p.encode(p.Bye(99, link._nonces), bytes(32)))
        assert wait_for(lambda: server.counters()["foreign_peer"] == len(sent) + 1)
        assert server.state().peer == link._sock.getsockname()
        run_cycles(link, 5, lambda k: Q0 + 0.1)
        assert server.counters()["commands"] == 10
        link.close()
    stranger.close()


def test_replays_from_the_controller_address_are_stale_or_of_another_session():
    server, plant = make_server()
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        sent = recording(link)
        link.open()
        run_cycles(link, 5, lambda k: Q0 + 0.02 * k)
        sock, address = link._sock, link._sock.getsockname()
        # within the session: old commands (and the session's own hello) again, from the peer's address
        for data in sent[:6]:
            sock.send(data)
        assert wait_for(lambda: server.counters()["stale"] == 6)
        # a forged command far ahead in seq does not push the session's seq on (its tag is wrong)
        sock.send(p.encode(p.Command(2**31 - 1, 0, Q0 + 1.0, link._nonces), bytes(32)))
        assert wait_for(lambda: server.counters()["tag"] == 1)
        run_cycles(link, 3, lambda k: Q0 + 0.15)
        assert server.counters()["commands"] == 8
        link.close()
        assert wait_for(lambda: server.state().peer is None)
        # after the session, from the same address: its recorded hello gets a new offer, but none of
        # its commands starts a session (they carry the old robot nonce)
        replayer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        replayer.bind(address)
        for data in sent:
            replayer.sendto(data, server.address)
        assert wait_for(lambda: server.counters()["session"] >= len(sent) - 2)
        time.sleep(0.05)
        assert server.state().peer is None and server.counters()["commands"] == 8
        np.testing.assert_allclose(plant.q_a, Q0 + 0.15, atol=1e-12)
        replayer.close()


def test_a_replayed_hello_during_the_safe_state_does_not_rearm_the_robot():
    server, plant = make_server(watchdog_s=0.15)
    attacker = Raw(server)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        sent = recording(link)
        link.open()
        run_cycles(link, 3, lambda k: Q0 + 0.05)
        link._sock.close()  # the controller dies; the watchdog trips
        link._sock = None
        assert wait_for(lambda: server.state().estop, timeout=2.0)
        attacker.send(sent[0])  # its hello (valid tag), from another address: the session's own hello
        assert not attacker.answers() and server.counters()["stale"] == 1
        for data in sent[1:]:
            attacker.send(data)  # its commands, valid for a session that is not the sender's
        assert wait_for(lambda: server.counters()["session"] >= len(sent) - 1)
        assert server.state().estop and server.counters()["hellos"] == 1
        # a controller with the key re-arms it
        with UdpLink(ROBOT, *server.address, period=0.02, key=KEY) as again:
            again.open()
            run_cycles(again, 2, lambda k: Q0 + 0.05)
            assert not server.state().estop and server.counters()["hellos"] == 2
    attacker.close()


def test_hello_rate_limit():
    server, _ = make_server()
    attacker = Raw(server)
    with server:
        for i in range(50):
            attacker.send(p.encode(p.Hello(i, bytes([i]) * 16 + p.NO_NONCE), KEY))
        assert wait_for(lambda: server.counters()["received"] == 50)
        c = server.counters()
        assert c["hello_rate"] >= 40 and c["hello_rate"] + len(attacker.answers()) == 50
    attacker.close()


def test_key_files(tmp_path):
    good = tmp_path / "robot.key"
    good.write_text(KEY.hex() + "\n")
    assert read_key_file(good) == KEY
    cases = [("short.key", "00" * 8, "the key must be 16 to 64 bytes (32 to 128 hex digits), got 8 bytes"),
             ("text.key", "not a key", "the key must be hexadecimal text"),
             ("big.key", "0" * 1000, "not a key file (more than 256 bytes)")]
    for name, text, message in cases:
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / name}: {message}")):
            read_key_file(tmp_path / name)
    with pytest.raises(ConfigError, match="key file not found"):
        read_key_file(tmp_path / "none.key")


def test_cli_key_file_errors(tmp_path, capsys):
    from tdcr_planner.cli import main

    plan = Path(__file__).parent / "data" / "case3_plan_seed1.json"
    key = tmp_path / "k.key"
    key.write_text(KEY.hex())
    log = str(tmp_path / "r.csv")
    assert main(["run", "--plan", str(plan), "--link", "sim", "--key-file", str(key), "--log", log]) == 2
    assert "--key-file applies to a udp:// link only" in capsys.readouterr().err
    assert main(["sim-server", "--key-file", str(tmp_path / "none.key")]) == 2
    assert capsys.readouterr().err.strip().endswith("none.key: key file not found")


def test_the_answer_to_an_earlier_hello_of_the_hand_shake_acknowledges_no_command():
    # On a slow network the controller re-sends its hello before the first answer arrives; the robot
    # answers a re-sent hello as the first (same offer, its hello's seq): still "no command yet".
    server, _ = make_server(latency_ms=30.0)  # answers arrive after the hello is re-sent (period 20 ms)
    with server, UdpLink(ROBOT, *server.address, period=0.02, key=KEY) as link:
        first = link.open()
        assert first.ack_seq == -1 and len(link._hello_seqs) >= 2
        fbs = run_cycles(link, 10, lambda k: Q0)
        assert all(fb is None or fb.ack_seq != -1 or k < 3 for k, fb in enumerate(fbs))
        assert server.counters()["commands"] >= 7


def test_a_replayed_hello_neither_replaces_the_offer_nor_uses_up_the_allowance():
    server, plant = make_server()
    replayer = Raw(server)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        sent = recording(link)
        link.open()  # answered: the robot holds an offer until the first command
        for _ in range(20):  # the captured hello, from another port, faster than any rate limit
            replayer.send(sent[0])
        assert wait_for(lambda: server.counters()["stale"] == 20)
        assert server.counters()["hello_rate"] == 0 and not replayer.answers()
        run_cycles(link, 5, lambda k: Q0 + 0.02 * k)
        assert server.counters()["commands"] == 5 and server.state().peer == link._sock.getsockname()
        link.close()
        # a new session starts while the replayer keeps replaying the old hello
        # (1 s of silence before the link gives up: the test is of the handshake, not of timing,
        # and a loaded machine once starved the server's thread for 0.26 s)
        with UdpLink(ROBOT, *server.address, period=0.02, key=KEY, max_missing=50) as again:
            replayer.send(sent[0])
            again.open()
            replayer.send(sent[0])
            run_cycles(again, 3, lambda k: Q0)
        assert server.counters()["commands"] == 8
    replayer.close()


def test_hello_rate_limits_are_per_source():
    server, _ = make_server()
    greedy, other = Raw(server), Raw(server)
    with server:
        for i in range(20):
            greedy.send(p.encode(p.Hello(i, bytes([i]) * 16 + p.NO_NONCE), KEY))
        assert wait_for(lambda: server.counters()["received"] == 20)
        assert server.counters()["hello_rate"] >= 14
        other.send(p.encode(p.Hello(0, bytes([99]) * 16 + p.NO_NONCE), KEY))
        assert len(other.answers()) == 1  # its own allowance is untouched
    greedy.close()
    other.close()


def test_an_offer_taken_by_another_client_is_named_in_the_error():
    server, _ = make_server()
    other = Raw(server)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        link.open()
        other.send(p.encode(p.Hello(0, bytes([7]) * 16 + p.NO_NONCE), KEY))  # a new offer, to it
        assert wait_for(lambda: len(other.answers()) == 1)
        with pytest.raises(LinkError, match=r"no valid feedback from .*holding position; the hello was "
                                            r"answered but no session feedback followed: is another "
                                            r"client or a replayer on this robot\?"):
            run_cycles(link, 40, lambda k: Q0)
        link.close()
    other.close()
