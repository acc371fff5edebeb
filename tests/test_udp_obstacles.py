"""Obstacle reports over the UDP link (PROTOCOL.md, Obstacles): sim-server moving its scene, the
link's newest report on the run's clock, forged, replayed and malformed datagrams, old peers."""

from __future__ import annotations

import socket
import struct
import time
import tomllib

import numpy as np
import pytest

from link_helpers import IdealPlant, IdealSensors, run_cycles, wait_for
from tdcr_planner.errors import InputError
from tdcr_planner.link import protocol as p
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.model.robot import Robot
from tdcr_planner.world.scene import Scene

ROBOT = Robot.default()
Q0 = ROBOT.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))
KEY = bytes(range(32))
VELOCITY = np.array([0.0, 20.0, 0.0])  # mm/s of the moving sphere
MOVING = f"""
[[obstacle]]
type = "sphere"
center = [60.0, -40.0, 200.0]
radius = 5.0
[obstacle.motion]
type = "linear"
velocity = {VELOCITY.tolist()}
"""


def _scene(still: int = 1) -> Scene:
    """One sphere moving at VELOCITY from t = 0, then ``still`` spheres that do not move."""
    text = 'format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n' + MOVING + "".join(
        f'[[obstacle]]\ntype = "sphere"\ncenter = [{-80.0 + 2 * k}, 70.0, 150.0]\nradius = 3.0\n'
        for k in range(still))
    return Scene.from_dict(tomllib.loads(text))


def _positions(scene: Scene, t: float) -> np.ndarray:
    return np.array([ob.position for ob in scene.at(t).obstacles])


def _server(**options) -> SimServer:
    options = {"rate": 50.0, "watchdog_s": 0.5, "tracker_noise_mm": 0.0, **options}
    return SimServer(ROBOT, IdealPlant(Q0), IdealSensors(), **options)


def _hold_then_move(link: UdpLink, first, hold_cycles: int = 5, move_cycles: int = 25):
    """The loop's pattern: the pre-flight hold (the first feedback's encoders), then motion."""
    hold = np.asarray(first.encoders, dtype=float)
    run_cycles(link, hold_cycles, lambda k: hold)
    before = link.obstacle_report()
    step = np.array([0.0, 0.0, 0.0, 0.0, 0.02])
    run_cycles(link, move_cycles, lambda k: hold + (k + 1) * step)
    return before


@pytest.mark.parametrize("key", [None, KEY], ids=["v1", "v2"])
def test_sim_server_moves_its_scene_and_the_link_reports_it_on_the_run_clock(key):
    scene = _scene(still=49)  # 50 obstacles: a report spans two datagrams
    with _server(scene=scene, key=key) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=key)
        first = link.open()
        try:
            before = _hold_then_move(link, first)
            after = link.obstacle_report()
            elapsed = time.monotonic() - link._motion_t0
        finally:
            link.close()
        counts = server.counters()
    # before the first motion command the world waits at t = 0, and stamps count back from now
    assert before is not None and before.stamp_s <= 0.0
    np.testing.assert_allclose(before.positions, _positions(scene, 0.0), atol=1e-9)
    # then the sphere moves on the run's clock, reported the tracker's 40 ms late
    assert after is not None and after.positions.shape == (50, 3)
    assert 0.0 < after.stamp_s <= elapsed - 0.04 + 0.005
    np.testing.assert_allclose(after.positions, _positions(scene, after.stamp_s), atol=0.5)
    assert after.positions[0, 1] > -40.0 + 5.0  # it did move
    assert counts["obstacles_sent"] > 0 and link.counters()["obstacles"] > 0
    assert not any(link.counters()[r] for r in p.REASONS)


def test_noise_and_latency_of_the_reports():
    scene = _scene()
    with _server(scene=scene, tracker_latency_ms=100.0, tracker_noise_mm=2.0, rng=3) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02)
        first = link.open()
        try:
            _hold_then_move(link, first, hold_cycles=2, move_cycles=15)
            report = link.obstacle_report()
            elapsed = time.monotonic() - link._motion_t0
        finally:
            link.close()
    assert report is not None and report.stamp_s <= elapsed - 0.1 + 0.005
    error = report.positions - _positions(scene, report.stamp_s)
    assert 0.0 < np.abs(error).max() < 12.0  # noisy, within 6 sigma


def _from_the_robot(server: SimServer, link: UdpLink, data: bytes) -> None:
    """Send ``data`` to the link from the robot's own address (what a forger on the path can do)."""
    server._sock.sendto(data, link._sock.getsockname())


def test_forged_replayed_and_foreign_obstacles_datagrams_are_dropped_and_counted():
    scene = _scene()
    with _server(scene=scene, key=KEY, tracker_latency_ms=0.0) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02, key=KEY)
        first = link.open()
        try:
            _hold_then_move(link, first, hold_cycles=2, move_cycles=5)
            far = np.array([[0.0, 0.0, 900.0], [0.0, 0.0, 900.0]])
            newer = (link._obs_seq + 1000) % p.SEQ_MOD
            msg = p.ObstaclesMessage(newer, 2**62, 2**62, 2, 0, far, link._nonces)
            cases = {
                "tag": p.encode(msg, bytes(32)),  # not made with the key
                "version": p.encode(p.ObstaclesMessage(newer, 2**62, 2**62, 2, 0, far)),  # version 1
                "session": p.encode(p.ObstaclesMessage(newer, 2**62, 2**62, 2, 0, far, bytes(32)), KEY),
                "stale": p.encode(p.ObstaclesMessage(link._obs_seq, 2**62, 2**62, 2, 0, far, link._nonces),
                                  KEY),  # a replay: its seq was taken already
            }
            for reason, data in cases.items():
                before = link.counters()[reason]
                _from_the_robot(server, link, data)
                assert wait_for(lambda r=reason, b=before: (link.receive(), link.counters()[r])[1] > b)
            report = link.obstacle_report()
        finally:
            link.close()
    assert report is not None and np.all(report.positions[:, 2] < 900.0)  # none of them was taken


def test_a_malformed_obstacles_datagram_is_dropped_and_counted_and_the_link_goes_on():
    with _server(scene=_scene()) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02)
        first = link.open()
        try:
            run_cycles(link, 3, lambda k: first.encoders)
            # t_ns, stamp_ns, total 2, first 0, count 0 (the length of a count of 0), seen
            data = p.frame(p.KIND_OBSTACLES, (link._obs_seq + 10) % p.SEQ_MOD,
                           struct.pack("<QQIIIQ", 10, 5, 2, 0, 0, 0))
            assert p.decode(data) == p.Rejected("malformed")
            _from_the_robot(server, link, data)
            assert wait_for(lambda: (link.receive(), link.counters()["malformed"])[1] == 1)
            feedbacks = run_cycles(link, 5, lambda k: first.encoders)
        finally:
            link.close()
    assert sum(fb is not None for fb in feedbacks) >= 3


def _link_with() -> UdpLink:
    link = UdpLink(ROBOT, "127.0.0.1", 9, period=0.02)
    link._motion_t0 = time.monotonic()
    return link


def test_the_link_assembles_the_newest_report_from_its_datagrams():
    link = _link_with()
    rows = np.arange(9.0).reshape(3, 3)
    take = link._take_obstacles
    assert link.obstacle_report() is None
    take(p.ObstaclesMessage(1, 1_000_000_000, 960_000_000, 3, 0, rows[:2]))
    report = link.obstacle_report()
    np.testing.assert_array_equal(report.positions[:2], rows[:2])
    assert np.isnan(report.positions[2]).all()  # its datagram has not come (yet)
    assert report.stamp_s <= 0.0  # never after it arrived
    take(p.ObstaclesMessage(2, 1_000_000_000, 960_000_000, 3, 2, rows[2:]))
    np.testing.assert_array_equal(link.obstacle_report().positions, rows)
    # a newer stamp starts a new report: what it does not carry is unseen
    take(p.ObstaclesMessage(3, 1_040_000_000, 1_000_000_000, 3, 2, rows[2:] + 1))
    newest = link.obstacle_report()
    assert np.isnan(newest.positions[:2]).all() and newest.positions[2].tolist() == [7.0, 8.0, 9.0]
    # sent 40 ms after the first yet arriving with it: the first was 40 ms late, so the offset
    # (the smallest lag) drops by 40 ms and the newer stamp maps to the first one's time
    assert newest.stamp_s == pytest.approx(report.stamp_s, abs=5e-3) and newest.stamp_s <= 0.0
    # older stamps and replayed seqs are stale; one stamp with two totals is malformed
    take(p.ObstaclesMessage(4, 1_040_000_000, 960_000_000, 3, 0, rows[:1]))
    take(p.ObstaclesMessage(3, 1_080_000_000, 1_040_000_000, 3, 0, rows[:1]))
    take(p.ObstaclesMessage(5, 1_040_000_000, 1_000_000_000, 4, 0, rows[:1]))
    c = link.counters()
    assert (c["stale"], c["malformed"], c["obstacles"]) == (2, 1, 3)
    np.testing.assert_array_equal(link.obstacle_report().positions, newest.positions)


def test_a_controller_that_predates_obstacles_serves_its_feedback_and_counts_them(monkeypatch):
    # the link as it was before the kind: it does not take it (decode without it in accept=, which
    # rejects it as kind before its length, as the decoder of then did for every unknown kind)
    decode = p.decode
    monkeypatch.setattr(p, "decode", lambda data, accept=None, **kw: decode(
        data, accept=None if accept is None else tuple(k for k in accept if k != p.KIND_OBSTACLES), **kw))
    with _server(scene=_scene()) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02)
        first = link.open()
        try:
            feedbacks = run_cycles(link, 20, lambda k: first.encoders + [0, 0, 0, 0, 0.01 * k])
        finally:
            link.close()
        sent = server.counters()["obstacles_sent"]
    c = link.counters()
    assert sent > 0 and c["kind"] > 0 and c["obstacles"] == 0 and link.obstacle_report() is None
    assert sum(fb is not None for fb in feedbacks) >= 15


def test_the_robot_does_not_take_obstacles_datagrams():
    with _server() as server:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("127.0.0.1", 0))
            sock.sendto(p.encode(p.ObstaclesMessage(0, 1, 0, 1, 0, np.zeros((1, 3)))), server.address)
            assert wait_for(lambda: server.counters()["kind"] == 1)
        finally:
            sock.close()


def test_a_still_scene_sends_no_reports_and_the_in_process_link_has_none():
    from tdcr_planner.link.sim import SimLink
    from tdcr_planner.world.scene import load_scene

    assert SimLink(ROBOT, rng=0).obstacle_report() is None
    with _server(scene=load_scene("case3")) as server:
        link = UdpLink(ROBOT, *server.address, period=0.02)
        first = link.open()
        try:
            run_cycles(link, 5, lambda k: first.encoders)
        finally:
            link.close()
        assert server.counters()["obstacles_sent"] == 0 and link.obstacle_report() is None


@pytest.mark.parametrize(("option", "value"), [("tracker_latency_ms", -1.0), ("tracker_noise_mm", 2e3)])
def test_server_refuses_bad_tracker_settings(option, value):
    with pytest.raises(InputError, match=rf"{option} = {value!r} is out of range"):
        _server(scene=_scene(), **{option: value})


def test_sim_server_cli_tracker_options(tmp_path, capsys):
    from tdcr_planner.cli import main

    assert main(["sim-server", "--tracker-noise-mm", "-1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "tdcr-planner sim-server: error: argument --tracker-noise-mm: -1 is out of range "
        "(allowed: [0, 1000] mm)")
    scene = tmp_path / "moving.toml"
    scene.write_text('format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n' + MOVING)
    assert main(["sim-server", "--scene", str(scene), "--port", "0", "--max-seconds", "0.2",
                 "--tracker-latency-ms", "25"]) == 0
    out = capsys.readouterr().out
    assert "moving 1 obstacle of 1 on each session's run clock; reporting all 1 (tracker latency 25 ms, " \
           "noise 0.5 mm)" in out


@pytest.mark.slow
def test_the_closed_loop_and_sim_server_agree_on_when_the_run_starts():
    # The rule both sides apply (the first target off the pre-flight hold) holds for the loop as it
    # runs: friction plant, real sensors (quantised encoders), a pre-flight hold, then motion.
    from dataclasses import replace
    from pathlib import Path

    from tdcr_planner.control.loop import ClosedLoop, LoopSettings
    from tdcr_planner.control.reference import Reference
    from tdcr_planner.control.refiner import MPCRefiner
    from tdcr_planner.planning.plan import Plan
    from tdcr_planner.sim.plant import FrictionPlant
    from tdcr_planner.sim.sensors import Sensors
    from tdcr_planner.world.motion import LinearMotion

    plan = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
    obstacles = list(plan.scene.obstacles)
    obstacles[0] = replace(obstacles[0], motion=LinearMotion(np.array([0.0, 0.0, 5.0])))
    scene = replace(plan.scene, obstacles=tuple(obstacles))
    q0 = plan.actuations[0]
    plant_rng, sensor_rng = np.random.default_rng(3).spawn(2)
    server = SimServer(ROBOT, FrictionPlant(ROBOT, rng=plant_rng, q_a0=q0), Sensors(rng=sensor_rng),
                       scene=scene, rng=11)
    with server:
        link = UdpLink(ROBOT, *server.address, period=0.04, start=q0)
        reference = Reference.from_plan(plan, 0.04, speed=1.0, tip_speed=80.0, hold_s=0.4)
        ClosedLoop(plan, link, MPCRefiner(ROBOT, plan.scene), reference=reference,
                   settings=LoopSettings(settle_s=0.2, max_cycles=25)).run()
        report = link.obstacle_report()
    assert link._motion_t0 is not None and server._motion_t0 is not None
    assert abs(link._motion_t0 - server._motion_t0) < 0.02  # the command's trip, not a period
    assert report is not None and report.stamp_s > 0.0
    np.testing.assert_allclose(report.positions, _positions(scene, report.stamp_s), atol=3.0)
