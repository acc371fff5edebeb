"""Valid-but-unusual inputs from robots, plants and logs the project has not seen.

Each test pins one bug found by driving the contracts (PROTOCOL.md, the run and
estimate CLIs) with input the other tests do not make.
"""

from __future__ import annotations

import numpy as np

from tdcr_planner import Robot
from tdcr_planner.control import MPCRefiner, Reference
from tdcr_planner.scene import Scene


def _reference(robot, act, period=0.04):
    q = robot.to_configuration(act)
    return Reference(period, act, robot.tip_position(q), robot.mid_position(q), len(act) - 1)


def test_refiner_solves_a_full_speed_reference_that_reverses_within_its_horizon():
    # `run --speed 1` times the plan at the full rate limits; a reversal of z_T inside the held
    # move's steps left that move lo = hi = 0 up to round-off, and lo > hi made every such cycle
    # a "QP data invalid" fallback.
    robot, T = Robot.default(), 0.04
    ctl = MPCRefiner(robot, Scene(name="empty"), period=T)
    step = robot.actuation_rate_max[4] * T
    z = 20.0 + np.concatenate([np.arange(6) * step, 5 * step - np.arange(1, 10) * step])
    act = np.tile([-1.0, -1.5, -0.5, -0.7, 0.0], (len(z), 1))
    act[:, 4] = z
    ref = _reference(robot, act, T)
    for k in range(4):
        points = robot.body_points(robot.to_configuration(act[k]), ctl.arc_lengths)
        res = ctl.step(act[k], points, ref.window(k, ctl.horizon))
        assert res.success and res.status != "fallback", res.message
        np.testing.assert_allclose(res.command, act[k + 1], atol=1e-6)


def _raw_feedback(status, encoders, tip, direction, seq=1):
    import struct
    import zlib

    head = struct.pack("<4sBBHI", b"TDCR", 1, 2, 0, seq)
    body = struct.pack("<QII5d3d3dQ", 123, 0, status, *encoders, *tip, *direction, 123)
    return head + body + struct.pack("<I", zlib.crc32(head + body))


def test_sensor_invalid_feedback_may_hold_nan_in_its_tip_fields():
    # A robot that marks a missing tracker sample with status bit 3 may fill the unused tip
    # fields with NaN: its encoders are still good. Decoding dropped the whole datagram as
    # "nonfinite", so a run against such a robot could not even start (no answer to hello).
    from tdcr_planner.link import protocol as p

    nan3 = (float("nan"),) * 3
    out = p.decode(_raw_feedback(8, [1.0, 2.0, 3.0, 4.0, 5.0], nan3, nan3))
    assert isinstance(out, p.FeedbackMessage)
    assert out.tip_position is None and out.tip_direction is None
    assert out.encoders.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    # Values in use must still be finite: NaN tips without bit 3, or NaN encoders, are dropped.
    assert p.decode(_raw_feedback(0, [0.0] * 5, nan3, nan3)) == p.Rejected("nonfinite")
    assert p.decode(_raw_feedback(8, [0.0, float("inf"), 0, 0, 0], nan3, nan3)) == p.Rejected("nonfinite")


class _ScaledDirection:
    """A simulated robot whose tracker reports tip directions that are not unit vectors."""

    def __init__(self, inner, scale):
        self.inner, self.scale = inner, scale
        self.period, self.realtime = inner.period, False

    def _scaled(self, fb):
        import dataclasses

        return dataclasses.replace(fb, tip_direction=self.scale * np.asarray(fb.tip_direction))

    def open(self):
        return self._scaled(self.inner.open())

    def send(self, q_a):
        self.inner.send(q_a)

    def receive(self):
        return self._scaled(self.inner.receive())

    def close(self):
        self.inner.close()

    def truth(self):
        return self.inner.truth()


def test_loop_takes_no_tip_direction_far_from_unit_length_and_normalises_near_ones(tmp_path):
    # The UKF fitted a direction of length 2 (or 0) as it came: gated 5 times, then accepted, and
    # the estimate bent to match it (an 8.8 mm final tip error against such a robot over UDP).
    from control_plans import CASE1_TIGHT_VIA, via_plan
    from tdcr_planner.control import OpenLoop
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.link.sim import SimLink
    from tdcr_planner.runlog import read_run_log

    plan = via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA)
    for scale, status in ((2.0, "missing"), (0.0, "missing"), (1.02, "ok")):
        link = _ScaledDirection(SimLink(plan.robot, rng=1, q_a0=plan.actuations[0]), scale)
        res = run_closed_loop(plan, link, OpenLoop(plan.robot), log_path=tmp_path / "run.csv",
                              max_cycles=10)
        log = read_run_log(tmp_path / "run.csv")
        assert res.cycles == 10
        assert set(log["ukf_status"]) == {status}, scale
        assert res.missing_feedback == (10 if status == "missing" else 0)


class RawRobot:
    """A robot written from PROTOCOL.md alone (struct and socket, no project codec), in a thread.

    ``answer(n_hello, hello_seq) -> status`` decides the status of the feedback that answers the
    n-th hello (None: do not answer); it then streams at ``rate`` Hz with that status.
    """

    def __init__(self, q_a0, *, answer=lambda n, seq: 0, rate=50.0, host="127.0.0.1"):
        import socket
        import threading

        self.q = [float(v) for v in q_a0]
        self.answer, self.rate, self.stream_status = answer, rate, 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.settimeout(0.002)
        self.address = self.sock.getsockname()
        self.commands, self.hellos, self.seq = 0, 0, 0
        self.peer, self._next = None, None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _feedback(self, status):
        self.sock.sendto(_raw_feedback(status, self.q, (0.0, 0.0, 300.0), (0.0, 0.0, 1.0), self.seq),
                         self.peer)
        self.seq += 1

    def _serve(self):
        import struct
        import time

        while not self._stop.is_set():
            now = time.monotonic()
            if self._next is not None and now >= self._next:
                self._feedback(self.stream_status)
                self._next += 1.0 / self.rate
            try:
                data, addr = self.sock.recvfrom(2048)
            except OSError:  # timeout included
                continue
            kind, seq = data[5], struct.unpack_from("<I", data, 8)[0]
            if kind == 3:
                self.hellos += 1
                status = self.answer(self.hellos, seq)
                if status is not None:
                    self.peer, self.stream_status = addr, status
                    self._feedback(status)
                    self._next = time.monotonic() + 1.0 / self.rate
            elif kind == 1 and addr == self.peer:
                self.commands += 1
                self.q = list(struct.unpack_from("<5d", data, 20))
            elif kind == 4:
                self._next = None


def test_link_never_starts_a_robot_that_reports_estop_and_waits_for_it_to_rearm():
    # The answer to hello was taken as it came: a robot in estop started a run that was then
    # stopped after one command. Now open() waits (re-sending hello) for feedback without estop;
    # a robot whose first answer still flags estop (hello re-arms it) starts normally.
    import pytest

    from tdcr_planner.link.base import STATUS_ESTOP, LinkError
    from tdcr_planner.link.udp import UdpLink

    robot = Robot.default()
    q0 = [0.0, 0.0, 0.0, 0.0, 10.0]
    with RawRobot(q0, answer=lambda n, seq: STATUS_ESTOP) as raw:
        link = UdpLink(robot, *raw.address, period=0.02, open_timeout=0.3)
        with pytest.raises(LinkError, match="reports estop"):
            link.open()
        assert raw.commands == 0 and link._sock is None
    with RawRobot(q0, answer=lambda n, seq: STATUS_ESTOP if n == 1 else 0) as raw:
        with UdpLink(robot, *raw.address, period=0.02, open_timeout=2.0) as link:
            first = link.open()
            assert not first.status & STATUS_ESTOP and raw.hellos >= 2


_HEADER = "t,q11,q12,q21,q22,z_T,tip_x,tip_y,tip_z,dir_x,dir_y,dir_z"


def _example_rows(n):
    from pathlib import Path

    lines = (Path(__file__).parents[1] / "examples" / "recorded_run.csv").read_text().splitlines()
    return [r for r in lines[1:] if "" not in r.split(",")][:n]


def _estimate(tmp_path, data: bytes, capsys):
    import csv

    from tdcr_planner.cli import main

    log, out = tmp_path / "log.csv", tmp_path / "shapes.csv"
    log.write_bytes(data)
    code = main(["estimate", "--log", str(log), "--out", str(out), "--points", "2"])
    err = capsys.readouterr().err
    rows = list(csv.DictReader(out.open(newline=""))) if out.exists() else None
    return code, err, rows


def test_estimate_reads_a_log_with_a_utf8_bom_or_in_utf16(tmp_path, capsys):
    # Spreadsheet exports start with a BOM: the first column was read as "\ufefft" and the file
    # refused for a missing column t.
    text = "\r\n".join([_HEADER] + _example_rows(3)) + "\r\n"
    for data in (b"\xef\xbb\xbf" + text.encode(), text.encode("utf-16")):
        code, err, rows = _estimate(tmp_path, data, capsys)
        assert code == 0, err
        assert [r["line"] for r in rows] == ["2", "3", "4"]


def test_estimate_ignores_undecodable_bytes_in_columns_it_does_not_read(tmp_path, capsys):
    # A latin-1 name of an extra column refused the whole file ("not a CSV file: 'utf-8' codec").
    lines = [_HEADER + ",temp\xe9rature"] + [r + ",\xe9" for r in _example_rows(2)]
    code, err, rows = _estimate(tmp_path, "\n".join(lines).encode("latin-1"), capsys)
    assert code == 0, err
    assert len(rows) == 2


def test_estimate_accepts_a_trailing_delimiter_and_rows_without_unread_trailing_cells(tmp_path, capsys):
    # Every row ending in "," (13 cells for 12 header names) was skipped; so was a row that left
    # out the empty cell of an extra column after the read ones.
    rows = _example_rows(3)
    lines = [_HEADER + ",note", rows[0] + ",", rows[1] + ",,", rows[2]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 0, err
    assert [r["line"] for r in out] == ["2", "3", "4"]
    # a cell with a value beyond the header, or a read cell missing, is still a bad row
    lines = [_HEADER, rows[0] + ",7", rows[1].rsplit(",", 1)[0], rows[2]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 1
    assert "line 2: 13 cells, the header has 12 (row skipped)" in err
    assert "line 3: 11 cells, the header has 12 (row skipped)" in err
    assert [r["line"] for r in out] == ["4"]


def test_estimate_reports_the_line_a_row_starts_on_and_goes_on_after_a_csv_error(tmp_path, capsys):
    # A quoted cell spanning lines was reported at its last line; a row the csv module cannot
    # parse (a cell over its field limit) ended the whole run with nothing written.
    rows = _example_rows(4)
    first, *rest = rows[1].split(",")
    split_t = '"' + first + '\n7"'  # a quoted t over lines 3-4: not a number
    huge = "9" * 200_000 + ",1,2,3,4,5,,,,,,"  # line 5: a cell over the csv module's field limit
    lines = [_HEADER, rows[0], split_t + "," + ",".join(rest), huge, rows[2], rows[3]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 1
    assert "line 3: t = " in err and "line 5: not valid CSV" in err
    assert [r["line"] for r in out] == ["2", "6", "7"]


def test_estimate_writes_times_to_full_precision(tmp_path, capsys):
    # t was written with 6 significant digits: clock times like 1.7e9 s all came out as 1.7e+09.
    rows = [",".join([repr(1.7e9 + 0.04 * i)] + r.split(",")[1:]) for i, r in enumerate(_example_rows(2))]
    code, err, out = _estimate(tmp_path, "\n".join([_HEADER] + rows).encode(), capsys)
    assert code == 0, err
    assert [float(r["t"]) for r in out] == [1.7e9, 1.7e9 + 0.04]


def test_link_says_why_a_robot_that_answers_was_not_heard():
    # A robot answering from another port (or with another version, a wrong CRC...) got "no
    # answer ... is the robot running there?", although it was; the message now names the drops.
    import socket
    import threading

    import pytest

    from tdcr_planner.link.base import LinkError
    from tdcr_planner.link.udp import UdpLink

    rx, tx = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    rx.bind(("127.0.0.1", 0))
    tx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    done = threading.Event()

    def serve():  # answers every hello, from its second socket
        while not done.is_set():
            try:
                _, addr = rx.recvfrom(64)
            except OSError:
                return
            tx.sendto(_raw_feedback(0, [0.0] * 5, (0.0, 0.0, 300.0), (0.0, 0.0, 1.0)), addr)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        link = UdpLink(Robot.default(), *rx.getsockname(), period=0.02, open_timeout=0.2)
        with pytest.raises(LinkError, match=r"every datagram received was dropped \(\d+ foreign_peer\)"):
            link.open()
    finally:
        done.set()
        rx.close()
        tx.close()
        thread.join(2.0)


def test_link_can_send_to_a_robot_that_is_not_on_the_loopback():
    # The client always bound 127.0.0.1, from where no datagram can leave the machine: against a
    # robot at a network address every send failed ("cannot send ...: Invalid argument", exit 5).
    import pytest

    from tdcr_planner.link.base import LinkError
    from tdcr_planner.link.udp import UdpLink, local_address_for

    assert local_address_for(("127.0.0.1", 47600)) == "127.0.0.1"
    remote = ("203.0.113.1", 47600)  # TEST-NET-3: routable, never answers
    if local_address_for(remote) == "0.0.0.0":
        pytest.skip("no route off this machine")
    link = UdpLink(Robot.default(), *remote, period=0.02, open_timeout=0.1)
    assert not link.bind_host.startswith("127.")
    with pytest.raises(LinkError, match="no answer from") as info:
        link.open()  # the hellos went out; nobody answers
    assert "cannot send" not in str(info.value)
    for host in ("localhost", "127.0.0.1"):
        assert UdpLink(Robot.default(), host, 47600).bind_host == "127.0.0.1"
