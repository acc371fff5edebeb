"""The UDP robot link over loopback: codec cost, hello round trip, and a paced 25 Hz exchange.

Side by side in one run: a clean link and one with 10 % loss and 20 ms jitter injected by the
simulated robot server (real FrictionPlant and Sensors behind it). The exchange is the
closed loop's I/O skeleton (send, wait for the next period, receive) without estimator or
refiner, so it measures the link alone. Prints one JSON line.
"""

from __future__ import annotations

import json
import time

import numpy as np

from tdcr_planner.link import protocol as p
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.model.robot import Robot
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import Sensors

CODEC_REPEATS = 20_000
RTT_SAMPLES = 200
EXCHANGE_S = 4.0
PERIOD = 0.04
HELLO_RATE = 50.0  # the server's default hello rate limit, per s


def _server(robot, q_a0, **faults):
    plant_rng, sensor_rng, net_rng = np.random.SeedSequence(0).spawn(3)
    plant = FrictionPlant(robot, rng=np.random.default_rng(plant_rng), q_a0=q_a0)
    return SimServer(robot, plant, Sensors(rng=np.random.default_rng(sensor_rng)),
                     rng=np.random.default_rng(net_rng), **faults)


def codec_us() -> dict:
    cmd = p.Command(1, 123, np.arange(5.0))
    fb = p.FeedbackMessage(1, 2, 3, 0, np.arange(5.0), np.ones(3), np.array([0, 0, 1.0]), 4)
    out = {}
    for name, msg in (("command", cmd), ("feedback", fb)):
        data = p.encode(msg)
        t = time.perf_counter()
        for _ in range(CODEC_REPEATS):
            p.encode(msg)
        enc = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(CODEC_REPEATS):
            p.decode(data)
        dec = time.perf_counter() - t
        out[f"encode_{name}_us"] = round(enc / CODEC_REPEATS * 1e6, 2)
        out[f"decode_{name}_us"] = round(dec / CODEC_REPEATS * 1e6, 2)
    return out


def hello_rtt_ms(robot, q_a0) -> dict:
    """Hello -> first feedback, a fresh session each time (the server answers at once).

    The sessions are paced at half the server's hello rate limit: back to back, the limit drops
    every other hello after its burst and the client's re-send a period later is what gets
    timed (about 40 ms; measured). ``hello_rate_drops`` says that none was dropped.
    """
    samples = []
    with _server(robot, q_a0, hello_rate=HELLO_RATE) as server:
        gap = 2.0 / HELLO_RATE
        for _ in range(RTT_SAMPLES):
            link = UdpLink(robot, *server.address, period=PERIOD)
            t = time.perf_counter()
            link.open()
            samples.append(time.perf_counter() - t)
            link.close()
            time.sleep(gap)
        drops = server.counters()["hello_rate"]
    s = np.array(samples) * 1e3
    return {"hello_rtt_ms_p50": round(float(np.median(s)), 3),
            "hello_rtt_ms_p99": round(float(np.percentile(s, 99)), 3), "hello_rate_drops": drops}


def exchange(robot, q_a0, **faults) -> dict:
    goal = q_a0 + np.array([2.0, -1.0, 1.5, 0.5, 5.0])
    with _server(robot, q_a0, **faults) as server:
        link = UdpLink(robot, *server.address, period=PERIOD, max_missing=10)
        link.open()
        n = int(EXCHANGE_S / PERIOD)
        fresh, t0 = 0, time.monotonic()
        for k in range(n):
            link.send(q_a0 + (goal - q_a0) * min(1.0, k / (n / 2)))
            deadline = t0 + (k + 1) * PERIOD
            time.sleep(max(0.0, deadline - time.monotonic()))
            fresh += link.receive() is not None
        timing = link.timing()
        link.close()
        counters = server.counters()
    return {"achieved_rate_hz": round(timing.achieved_rate_hz, 2),
            "missed_deadlines": timing.missed_deadlines, "cycles": timing.cycles,
            "fresh_feedback_fraction": round(fresh / n, 3),
            "server_lost_in": counters["lost_in"], "server_lost_out": counters["lost_out"],
            "server_commands_applied": counters["commands"]}


def main() -> None:
    robot = Robot.default()
    q_a0 = robot.to_actuation(np.array([0.3, 0.5, 0.2, -1.0, 10.0]))
    result = {"benchmark": "udp_link", **codec_us(), **hello_rtt_ms(robot, q_a0),
              "clean": exchange(robot, q_a0),
              "loss10_jitter20ms": exchange(robot, q_a0, loss=0.1, jitter_ms=20.0)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
