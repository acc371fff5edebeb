"""UDP link over loopback: client, simulated robot server, faults. Ephemeral ports only."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import error_line
from link_helpers import IdealPlant, IdealSensors, run_cycles, wait_for
from tdcr_planner import Robot
from tdcr_planner.link import protocol as p
from tdcr_planner.link.base import STATUS_ESTOP, STATUS_LIMIT, STATUS_REJECTED, LinkError
from tdcr_planner.link.server import DROP_REASONS, SimServer
from tdcr_planner.link.udp import UdpLink, check_start, link_from_url
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import Sensors

ROBOT = Robot.default()
Q0 = ROBOT.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))


class RecordingPlant(FrictionPlant):
    """The real simulated robot, remembering every set point it was given and where it went."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps, self.positions, self.limit_history = [], [], []

    def step(self, q_a, dt):
        self.steps.append(np.array(q_a))
        super().step(q_a, dt)
        self.positions.append(self.q_a.copy())
        self.limit_history.append(self.limit_hit)


def make_friction_server(q_a0=Q0, seed=0, **options):
    plant_rng, sensor_rng = np.random.default_rng(seed).spawn(2)
    plant = RecordingPlant(ROBOT, rng=plant_rng, q_a0=q_a0)
    return SimServer(ROBOT, plant, Sensors(rng=sensor_rng), **options), plant


def make_server(q_a0=Q0, **options):
    options = {"rate": 50.0, "watchdog_s": 0.3, **options}
    plant = IdealPlant(q_a0)
    return SimServer(ROBOT, plant, IdealSensors(), **options), plant


def within(q_a):
    return np.allclose(ROBOT.clip_actuation(q_a), q_a, atol=1e-9, rtol=0)


def test_open_send_receive_and_ack():
    server, plant = make_server()
    with server, UdpLink(ROBOT, *server.address, period=0.02) as link:
        first = link.open()
        np.testing.assert_allclose(first.encoders, Q0)
        assert first.ack_seq == -1 and first.status == 0
        goal = Q0 + np.array([0.1, -0.1, 0.05, 0.0, 0.2])
        fbs = run_cycles(link, 10, lambda k: goal)
        last = [f for f in fbs if f is not None][-1]
        np.testing.assert_allclose(last.encoders, goal, atol=1e-12)
        assert last.ack_seq == 10  # hello had seq 0, commands 1..10
        assert server.counters()["commands"] == 10 and server.dropped() == 0
        assert link.counters()["clamped_commands"] == 0
    assert server.state().peer is None


def test_client_clamps_and_rate_limits_before_sending():
    server, plant = make_server()
    with server, UdpLink(ROBOT, *server.address, period=0.02) as link:
        link.open()
        far = np.array([100.0, 0.0, 0.0, 0.0, 500.0])  # outside both tendon and z limits
        run_cycles(link, 3, lambda k: far)
        assert wait_for(lambda: server.counters()["commands"] == 3)
        target = server.state().target
        step = ROBOT.actuation_rate_max * 0.02
        direction = ROBOT.clip_actuation(far) - Q0
        scale = np.min(step / np.abs(direction))
        np.testing.assert_allclose(target, Q0 + 3 * scale * direction, atol=1e-9)
        assert link.counters()["clamped_commands"] == 3
        assert server.counters()["clamped"] == 0 and server.counters()["rejected"] == 0


class RawController:
    """A bare protocol speaker, to send what UdpLink never would."""

    def __init__(self, server):
        self.addr = server.address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.seq = 0

    def send(self, msg):
        self.sock.sendto(p.encode(msg), self.addr)

    def hello(self):
        self.seq += 1
        self.send(p.Hello(self.seq))
        return self.feedback()

    def command(self, q_a):
        self.seq += 1
        self.send(p.Command(self.seq, time.monotonic_ns(), np.asarray(q_a, float)))
        return self.seq

    def feedback(self, after_seq=None):
        """Next feedback (optionally the first acknowledging ``after_seq`` or later)."""
        while True:
            msg = p.decode(self.sock.recv(2048))
            if isinstance(msg, p.FeedbackMessage) and (after_seq is None or msg.ack_seq >= after_seq):
                return msg

    def fresh(self):
        """The next feedback sent after everything already queued."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(2048)
        except BlockingIOError:
            pass
        self.sock.settimeout(2.0)
        return self.feedback()

    def close(self):
        self.sock.close()


def test_server_clamps_out_of_limit_targets_and_rejects_jumps():
    edge = ROBOT.clip_actuation(np.array([ROBOT.tendon_max, 0, 0, 0, ROBOT.z_max]))
    server, plant = make_server(q_a0=edge)
    raw = RawController(server)
    with server:
        raw.hello()
        seq = raw.command(edge + np.array([0.05, 0, 0, 0, 0.05]))  # just outside: clamp
        fb = raw.feedback(seq)
        assert fb.status & STATUS_LIMIT and not fb.status & STATUS_REJECTED
        np.testing.assert_allclose(server.state().target, edge, atol=1e-9)
        jump = edge - np.array([8.0, 0, 0, 0, 20.0])  # 20 mm in one command: more than 0.3 s of travel
        raw.command(jump)
        assert wait_for(lambda: server.counters()["rejected"] == 1)
        fb = raw.fresh()
        assert fb.status & STATUS_REJECTED and fb.ack_seq == seq
        np.testing.assert_allclose(server.state().target, edge, atol=1e-9)
        ok = raw.command(edge - np.array([1.0, 0, 0, 0, 1.0]))
        fb = raw.feedback(ok)
        assert not fb.status & STATUS_REJECTED
        assert wait_for(lambda: np.allclose(plant.q_a, edge - np.array([1.0, 0, 0, 0, 1.0])))
    raw.close()
    steps = np.array(plant.steps)
    assert all(within(q) for q in steps)
    assert np.all(np.abs(np.diff(steps, axis=0)) <= ROBOT.actuation_rate_max / 50.0 + 1e-9)
    assert server.counters()["clamped"] == 1


def test_peer_lock_and_watchdog_safe_state():
    server, plant = make_server(watchdog_s=0.2)
    owner, intruder = RawController(server), RawController(server)
    with server:
        owner.hello()
        intruder.send(p.Hello(1))
        intruder.send(p.Command(2, 0, Q0 + 0.5))
        assert wait_for(lambda: server.counters()["foreign_peer"] == 2)
        assert server.state().peer == owner.sock.getsockname()
        seq = owner.command(Q0 + 0.1)
        t_last = time.monotonic()
        owner.feedback(seq)
        # the owner goes silent: estop within the watchdog time, position held
        assert wait_for(lambda: server.state().estop, timeout=2.0)
        elapsed = time.monotonic() - t_last
        state = server.state()
        assert state.watchdog_trip_s >= 0.2  # never early (how late is the OS scheduler's, not asserted)
        assert elapsed >= 0.2
        held = state.setpoint.copy()
        np.testing.assert_allclose(state.target, held)
        assert owner.fresh().status & STATUS_ESTOP
        owner.command(Q0 + 0.3)
        assert wait_for(lambda: server.counters()["estop"] == 1)
        np.testing.assert_allclose(server.state().target, held)
        # a new controller may take over a robot in its safe state; hello clears estop
        fb = intruder.hello()
        assert not fb.status & STATUS_ESTOP
        assert server.state().peer == intruder.sock.getsockname()
        assert server.counters()["watchdog_trips"] == 1
    owner.close()
    intruder.close()


def test_stopping_the_controller_mid_run_trips_watchdog():
    server, plant = make_friction_server(rate=25.0, watchdog_s=0.25)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.04)
        link.open()
        fbs = run_cycles(link, 10, lambda k: Q0 + 0.02 * k)
        assert sum(f is not None for f in fbs) >= 5
        link._sock.close()  # the controller dies: no bye, no more commands
        link._sock = None
        assert wait_for(lambda: server.state().estop, timeout=2.0)
        assert server.state().watchdog_trip_s >= 0.25  # never early
        held = server.state().setpoint
        n = len(plant.steps)
        time.sleep(0.1)
        np.testing.assert_allclose(server.state().setpoint, held)
        assert len(plant.steps) > n  # still simulating, at the held set point
        np.testing.assert_allclose(plant.steps[-1], held)


def test_link_raises_on_estop_and_rearms_with_hello():
    server, _ = make_server(watchdog_s=0.15)
    with server, UdpLink(ROBOT, *server.address, period=0.02) as link:
        link.open()
        time.sleep(0.3)  # no command within the watchdog time
        with pytest.raises(LinkError, match=r"is in its safe state \(estop"):
            for _ in range(5):
                link.receive()
                time.sleep(0.02)
    with server.__class__(ROBOT, IdealPlant(Q0), IdealSensors(), rate=50.0) as again:
        with UdpLink(ROBOT, *again.address, period=0.02) as link:
            assert not link.open().status & STATUS_ESTOP


class SilentRobot:
    """Answers the hello with one feedback, then reads commands and says nothing."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)

    def answer_hello(self):
        data, addr = self.sock.recvfrom(2048)
        hello = p.decode(data)
        assert isinstance(hello, p.Hello)
        self.sock.sendto(p.encode(p.FeedbackMessage(0, 0, hello.seq, 0, Q0, None, None, 0)), addr)

    def commands(self):
        out = []
        self.sock.settimeout(0.0)
        try:
            while True:
                out.append(p.decode(self.sock.recv(2048)))
        except BlockingIOError:
            return out


def test_missing_feedback_stops_motion_and_holds():
    robot = SilentRobot()
    link = UdpLink(ROBOT, *robot.sock.getsockname(), period=0.01, max_missing=5)

    t = threading.Thread(target=robot.answer_hello)
    t.start()
    first = link.open()
    t.join()
    assert first.tip_position is None and first.ack_seq == -1
    link.send(Q0 + 0.05)
    with pytest.raises(LinkError, match=r"no valid feedback from udp://127\.0\.0\.1:\d+ for 0\.\d\d s "
                                        r"\(more than 5 control periods\): motion stopped, holding position"):
        for _ in range(100):
            assert link.receive() is None
            time.sleep(0.01)
    assert link.counters()["missing_periods"] >= 5  # stopped after 5 (how many more: the scheduler's)
    link.close()
    cmds = robot.commands()
    assert [type(m).__name__ for m in cmds] == ["Command", "Command", "Bye"]
    np.testing.assert_allclose(cmds[1].q_a, cmds[0].q_a)  # the hold re-sends the last target
    robot.sock.close()


def test_open_times_out_with_clear_message():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # bound but never answering
    link = UdpLink(ROBOT, *s.getsockname(), period=0.02, open_timeout=0.1)
    with pytest.raises(LinkError, match=r"no answer from udp://127\.0\.0\.1:\d+ within 0\.1 s \(is the"):
        link.open()
    with pytest.raises(LinkError, match="is not open"):
        link.send(Q0)
    s.close()


def test_link_from_url_and_start_check():
    link = link_from_url("udp://127.0.0.1:5005", ROBOT, 0.04)
    assert link.peer == ("127.0.0.1", 5005) and link.period == 0.04 and link.realtime
    for bad in ("127.0.0.1:5005", "tcp://127.0.0.1:5005", "udp://127.0.0.1", "udp://h:99999", "udp://h:1/x"):
        with pytest.raises(ValueError, match=r"--link must be udp://HOST:PORT, got "):
            link_from_url(bad, ROBOT)
    check_start(Q0 + 0.4, Q0)
    with pytest.raises(LinkError, match=r"robot encoders differ from the plan's start by 0\.60 mm on q21 "):
        check_start(Q0 + np.array([0, 0.1, 0.6, 0, 0]), Q0)


def test_injected_loss_is_seeded():
    counts = []
    for _ in range(2):
        server, _ = make_server(loss=0.3, rng=7)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with server:
            for i in range(200):
                s.sendto(bytes([i % 256]) * 8, server.address)
            assert wait_for(lambda srv=server: srv.counters()["received"] == 200)
        s.close()
        c = server.counters()
        counts.append(c["lost_in"])
        assert c["lost_in"] + c["length"] == 200
    expected = int(np.sum(np.random.default_rng(7).random(200) < 0.3))
    assert counts == [expected, expected]


def test_latency_delays_feedback():
    server, _ = make_server(latency_ms=60.0)
    raw = RawController(server)
    with server:
        t0 = time.monotonic()
        raw.hello()
        assert time.monotonic() - t0 >= 0.12  # hello in, feedback out: two one-way delays
    raw.close()


def hostile_datagrams(rng, replays):
    """The k-th hostile datagram: random bytes, bad CRC, NaN payload, replay, bad header."""
    kinds = rng.integers(0, 6, size=10_000)
    for k in kinds:
        if k == 0:
            yield "own", rng.bytes(int(rng.integers(0, 200)))
        elif k == 1:
            good = bytearray(p.encode(p.Command(int(rng.integers(2**32)), 0, Q0)))
            good[int(rng.integers(12, 64))] ^= 0xFF
            yield "own", bytes(good)
        elif k == 2:
            q = Q0.copy()
            q[int(rng.integers(5))] = [np.nan, np.inf, -np.inf][int(rng.integers(3))]
            body = np.array([0], "<u8").tobytes() + q.astype("<f8").tobytes()
            yield "own", p.frame(p.KIND_COMMAND, 2**31, body)
        elif k == 3:
            yield "own", replays[int(rng.integers(len(replays)))]  # includes the session's hello
        elif k == 4:
            yield "other", p.encode(p.Command(int(rng.integers(2**32)), 0, Q0 + 1.0))
        else:
            yield "other", p.encode(p.Hello(int(rng.integers(2**32))))


@pytest.mark.slow
def test_ten_thousand_hostile_datagrams_do_not_disturb_the_controller():
    server, plant = make_friction_server(rate=25.0, watchdog_s=0.5)
    link = UdpLink(ROBOT, *server.address, period=0.04)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    rng = np.random.default_rng(1)
    goal = Q0 + np.array([2.0, -1.0, 1.5, 0.5, 3.0])
    with server:
        # record the real hello and commands to replay them later from the controller's own address
        captured = []
        orig_send = link._send

        def capture(data, sock=None):
            captured.append(data)
            orig_send(data, sock)

        link._send = capture
        link.open()

        fbs, errors = [], []
        stop = threading.Event()

        def controller():
            k = 0
            try:
                while not stop.is_set():
                    link.send(Q0 + (goal - Q0) * min(1.0, k / 50))
                    time.sleep(0.04)
                    fbs.append(link.receive())
                    k += 1
            except Exception as exc:  # surfaces in the main thread
                errors.append(exc)

        thread = threading.Thread(target=controller)
        thread.start()
        assert wait_for(lambda: len(captured) > 4)
        replays = list(captured[:4])
        assert p.decode(replays[0]) == p.Hello(0)
        sent = 0
        for i, (source, data) in enumerate(hostile_datagrams(rng, replays)):
            (link._sock if source == "own" else other).sendto(data, server.address)
            sent += 1
            if i % 200 == 199:  # pace so the kernel's receive buffer never overflows
                assert wait_for(lambda n=sent: server.dropped() >= n - 10, timeout=5.0)
        assert wait_for(lambda: server.dropped() == sent, timeout=5.0)
        time.sleep(0.2)
        stop.set()
        thread.join()
        link.close()
    other.close()
    assert not errors
    c = server.counters()
    assert server.dropped() == 10_000
    assert c["received"] == 10_000 + c["commands"] + c["hellos"] + c["byes"]
    assert c["rejected"] == 0 and c["watchdog_trips"] == 0 and not server.state().estop
    for reason in ("length", "crc", "nonfinite", "stale", "foreign_peer"):
        assert c[reason] > 0, reason
    assert set(k for k in DROP_REASONS if c[k]) <= {"length", "magic", "version", "kind", "crc",
                                                     "nonfinite", "stale", "foreign_peer", "hello_rate"}
    # the real controller kept being served: every command applied (the share of periods with fresh
    # feedback depends on the machine's load: benchmarks/bench_flood.py measures it)
    assert c["commands"] == link.counters()["sent"] - 2  # all but hello and bye
    assert any(f is not None for f in fbs)
    assert all(within(q) for q in plant.steps) and all(within(q) for q in plant.positions)
    assert not any(server_limit for server_limit in plant.limit_history)
    assert np.all(np.abs(np.diff(np.array(plant.steps), axis=0)) <= ROBOT.actuation_rate_max / 25 + 1e-9)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_server_cli_shuts_down_cleanly(sig, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "tdcr_planner.cli", "sim-server", "--port", "0",
                             "--max-seconds", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 15.0)
        assert ready
        line = proc.stdout.readline()
        assert line.startswith("sim-server listening on udp://127.0.0.1:")
        link = link_from_url(line.split()[3], ROBOT, 0.04)
        first = link.open()
        np.testing.assert_allclose(first.encoders, np.zeros(5), atol=0.05)  # straight without a scene
        link.send(first.encoders)
        link.close()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "sim-server stopped" in out and '"hellos": 1' in out


def test_sim_server_starts_where_the_planner_starts(tmp_path):
    from tdcr_planner.cli.commands.sim_server import start_actuation
    from tdcr_planner.world.scene import load_scene

    q0_plan, _ = endpoints(ROBOT, load_scene("case3"))
    np.testing.assert_allclose(start_actuation(ROBOT, "case3"), ROBOT.to_actuation(q0_plan), atol=1e-9)
    scene = tmp_path / "s.toml"
    scene.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n'
                     'start_configuration = [0.4, 1.0, 0.3, -2.0, 12.0]\n')
    np.testing.assert_allclose(start_actuation(ROBOT, scene),
                               ROBOT.to_actuation(np.array([0.4, 1.0, 0.3, -2.0, 12.0])))
    np.testing.assert_allclose(start_actuation(ROBOT, None), [0, 0, 0, 0, ROBOT.z_min])


@pytest.mark.parametrize(("argv", "message"), [
    (["--loss", "1"], "tdcr-planner sim-server: error: argument --loss: 1 is out of range (allowed: [0, 1))"),
    (["--rate", "0"], "tdcr-planner sim-server: error: argument --rate: 0 is out of range"
        " (allowed: (0, 1000] Hz)"),
    (["--jitter-ms", "-2"], "tdcr-planner sim-server: error: argument --jitter-ms: -2 is out of range"
        " (allowed: [0, 10000] ms)"),
    (["--port", "70000"], "tdcr-planner sim-server: error: argument --port: 70000 is out of range"
        " (allowed: an integer in [0, 65535])"),
    (["--max-seconds", "0"], "tdcr-planner sim-server: error: argument --max-seconds: 0 is out of range"
        " (allowed: (0, 1e+07] s)"),
    (["--scene", "nowhere.toml"],
     "nowhere.toml: no such scene file (and not a built-in scene: case1, case2, case3)"),
])
def test_sim_server_cli_errors(argv, message, capsys):
    from tdcr_planner.cli import main

    assert main(["sim-server", *argv]) == 2
    assert capsys.readouterr().err.strip() == error_line(message)


def test_open_refuses_when_robot_is_not_at_the_plan_start():
    server, plant = make_server()
    with server:
        far = Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.8])
        link = UdpLink(ROBOT, *server.address, period=0.02, start=far)
        with pytest.raises(LinkError, match=r"robot encoders differ from the plan's start by 0\.80 mm on z_T "
                                            r".*tolerance 0\.5 mm\): move the robot to the plan's start"):
            link.open()
        assert wait_for(lambda: server.counters()["byes"] == 1)
        assert server.counters()["commands"] == 0
        near = UdpLink(ROBOT, *server.address, period=0.02, start=Q0 + 0.3)
        near.open()
        near.close()


# ------------------------------------------------------------------ the closed loop over UDP
@pytest.fixture(scope="module")
def case3_plan():
    """A collision-free case-3 plan, frozen so these link tests do not move with the planner.

    Written by ``tdcr-planner plan --scene case3 --seed 1`` at commit 2d1cb44 (min clearance 5.4 mm).
    """
    from tdcr_planner.planning.plan import Plan

    result = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
    assert result.metrics["collision_free"]
    return result


def _fast_reference(plan):
    from tdcr_planner.control.reference import Reference

    return Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.4)  # short real-time runs


def _udp_run(plan, seed, log_path=None, callback=None, **faults):
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.control.refiner import MPCRefiner

    q0 = plan.actuations[0]
    server, plant = make_friction_server(q_a0=q0, seed=seed, rng=11, **faults)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.04, start=q0, truth=server.truth)
        try:
            result = run_closed_loop(plan, link, MPCRefiner(ROBOT, plan.scene),
                                     reference=_fast_reference(plan), log_path=log_path, callback=callback)
        finally:
            counters = server.counters()
    return result, link, counters, server, plant


@pytest.mark.slow
def test_udp_run_gives_the_in_process_verdict_on_case3(case3_plan):
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.control.refiner import MPCRefiner
    from tdcr_planner.link.sim import SimLink

    q0 = case3_plan.actuations[0]
    local = run_closed_loop(case3_plan, SimLink(ROBOT, rng=3, q_a0=q0), MPCRefiner(ROBOT, case3_plan.scene),
                            reference=_fast_reference(case3_plan))
    remote, link, counters, _, plant = _udp_run(case3_plan, seed=3)
    assert all(within(q) for q in plant.positions)
    # Paced: never faster than 25 Hz (the loop sleeps to each deadline). How close to 25 Hz it stays
    # depends on the machine's load: benchmarks/bench_udp.py measures it.
    assert 0 < remote.achieved_rate_hz < 26.0
    if remote.missed_deadlines or link.counters().get("missing_periods"):
        pytest.skip(f"the machine did not give the real-time loop its periods ({remote.missed_deadlines} "
                    "missed deadlines): no like-for-like comparison with the in-process run")
    assert local.collided is False and remote.collided is False
    assert remote.cycles == local.cycles
    assert abs(remote.min_true_clearance_mm - local.min_true_clearance_mm) < 1.0
    assert abs(remote.final_tip_error_mm - local.final_tip_error_mm) < 1.0
    assert counters["commands"] == remote.cycles and counters["watchdog_trips"] == 0


@pytest.mark.slow
def test_hybrid_loop_stays_safe_with_loss_and_jitter(case3_plan):
    result, link, counters, _, plant = _udp_run(case3_plan, seed=4, loss=0.1, jitter_ms=20.0)
    assert result.collided is False and not result.interrupted
    assert counters["lost_in"] > 0 and counters["lost_out"] > 0
    assert result.missing_feedback >= counters["lost_out"] // 2
    assert result.final_tip_error_mm < 5.0
    assert all(within(q) for q in plant.positions)


@pytest.mark.slow
def test_network_outage_stops_the_run_and_keeps_the_log(case3_plan, tmp_path):
    from tdcr_planner.control.loop import run_closed_loop
    from tdcr_planner.control.refiner import MPCRefiner
    from tdcr_planner.io.runlog import read_run_log

    q0 = case3_plan.actuations[0]
    server, plant = make_friction_server(q_a0=q0, seed=5, rate=25.0, watchdog_s=0.5)

    def outage(k, row):
        if k == 20:
            server.loss = 0.999999  # from now on nothing gets through, either way

    with server:
        link = UdpLink(ROBOT, *server.address, period=0.04, start=q0, max_missing=10)
        with pytest.raises(LinkError, match=r"no valid feedback from .* \(more than 10 control periods\): "
                                            r"motion stopped, holding position"):
            run_closed_loop(case3_plan, link, MPCRefiner(ROBOT, case3_plan.scene),
                            reference=_fast_reference(case3_plan), log_path=tmp_path / "run.csv",
                            callback=outage)
        # the robot, cut off from its controller, goes to its safe state on its own
        assert wait_for(lambda: server.state().estop, timeout=2.0)
        held = server.state().setpoint
    log = read_run_log(tmp_path / "run.csv")
    # Silence is timed from the last feedback received, which can precede the outage by up to two
    # periods (the feedback in flight when it began): 10 silent periods end 8 to 14 cycles later.
    assert 21 + 8 <= len(log["cycle"]) <= 21 + 14
    np.testing.assert_array_equal(log["cycle"], np.arange(len(log["cycle"])))
    np.testing.assert_allclose(plant.steps[-1], held)


def _start_sim_server(*argv):
    proc = subprocess.Popen([sys.executable, "-m", "tdcr_planner.cli", "sim-server", "--port", "0",
                             "--max-seconds", "60", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    ready, _, _ = select.select([proc.stdout], [], [], 30.0)
    assert ready, "sim-server did not start"
    line = proc.stdout.readline()
    assert line.startswith("sim-server listening on udp://127.0.0.1:"), line
    return proc, line.split()[3]


@pytest.mark.slow
def test_run_command_over_udp_against_sim_server(tmp_path, capfd, monkeypatch):
    import json

    from tdcr_planner.cli import main
    from tdcr_planner.io.runlog import read_run_log
    from tdcr_planner.link import udp

    # The command's workflow is under test, not the link's timing (the tests above): both ends
    # tolerate the stalls of a loaded machine (2 s without feedback, 2 s without commands).
    monkeypatch.setattr(udp, "MAX_MISSING_PERIODS", 50)

    plan = Path(__file__).parent / "data" / "case3_plan_seed1.json"
    key = tmp_path / "robot.key"  # both ends speak protocol version 2
    key.write_text("00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n")
    proc, url = _start_sim_server("--scene", "case3", "--seed", "2", "--key-file", str(key),
                                  "--watchdog-s", "2")
    try:
        code = main(["run", "--plan", str(plan), "--use-plan-scene", "--link", url, "--key-file", str(key),
                     "--log", str(tmp_path / "run.csv"),
                     "--speed", "1", "--tip-speed", "80", "--hold", "0.2", "--json"])
        out = capfd.readouterr().out  # capfd: also what C libraries (OSQP) print on fd 1
        proc.send_signal(signal.SIGINT)
        server_out, _ = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert code == 0
    assert len(out.strip().splitlines()) == 1, out  # --json: exactly one JSON line, nothing else
    summary = json.loads(out)
    assert summary["result"] == "unknown"  # no ground truth over the wire
    assert summary["final_tip_error_mm"] < 5.0
    # Paced, never faster than 25 Hz; the rate under load is bench_udp.py's to measure, not a test's.
    assert 0 < summary["achieved_rate_hz"] < 26.0  # paced; how close to 25 Hz: bench_udp.py
    held = 12  # the pre-flight's 0.5 s at the start: commands and log rows before the run's cycles
    assert summary["link_counters"]["sent"] == held + summary["cycles"] + 2  # hello, commands, bye
    assert len(read_run_log(tmp_path / "run.csv")["cycle"]) == held + summary["cycles"]
    assert f'"commands": {held + summary["cycles"]}' in server_out and '"watchdog_trips"' not in server_out


def test_run_command_refuses_a_robot_away_from_the_plan_start(tmp_path, capsys):
    from tdcr_planner.cli import main

    plan = Path(__file__).parent / "data" / "case3_plan_seed1.json"
    server, plant = make_server(q_a0=np.array([0.0, 0.0, 0.0, 0.0, 0.0]))  # straight, not the plan's start
    with server:
        code = main(["run", "--plan", str(plan), "--use-plan-scene",
                     "--link", server.url, "--log", str(tmp_path / "run.csv")])
    hashed, err = capsys.readouterr().err.split("\n", 1)  # the scene, then the error
    assert hashed.startswith("tdcr-planner: scene ") and " SHA-256 " in hashed
    assert code == 5
    assert err.startswith("tdcr-planner: error: run stopped: robot encoders differ from the plan's start by ")
    assert "tolerance 0.5 mm): move the robot to the plan's start configuration first (no cycle ran)" in err
    assert not (tmp_path / "run.csv").exists()  # so the message names no log
    assert server.counters()["commands"] == 0 and np.all(plant.q_a == 0.0)


def test_run_command_link_errors(tmp_path, capsys):
    from tdcr_planner.cli import main

    plan = Path(__file__).parent / "data" / "case3_plan_seed1.json"
    log = str(tmp_path / "r.csv")
    assert main(["run", "--plan", str(plan), "--link", "udp://127.0.0.1", "--log", log]) == 2
    assert "--link must be udp://HOST:PORT, got 'udp://127.0.0.1'" in capsys.readouterr().err


def test_sim_server_cli_reports_a_bind_failure(capsys):
    from tdcr_planner.cli import main

    assert main(["sim-server", "--host", "192.0.2.1", "--port", "0"]) == 1  # TEST-NET-1: not ours
    assert capsys.readouterr().err.startswith("tdcr-planner: error: cannot bind udp://192.0.2.1:0: ")


@pytest.mark.parametrize(("option", "value"), [("rate", 0.0), ("watchdog_s", -1.0), ("reject_s", 0.0),
                                               ("loss", 1.0), ("latency_ms", np.nan), ("jitter_ms", -1.0)])
def test_server_refuses_bad_settings(option, value):
    with pytest.raises(ValueError, match=rf"^{option} = {value!r} is out of range$"):
        SimServer(ROBOT, IdealPlant(Q0), IdealSensors(), **{option: value})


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
