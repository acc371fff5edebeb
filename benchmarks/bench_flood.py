"""A legitimate 25 Hz session against ``tdcr-planner sim-server`` while a second process floods both ends.

The flooder sends as fast as one Python process can, for ``FLOOD_S`` seconds, a mix of random
bytes, empty datagrams, version 1 commands with a valid CRC (far-ahead seqs, aiming at z = 0),
version 1 hellos and version 2 hellos with a wrong tag, to the robot's port and to the
controller's. The controller runs the closed loop's I/O skeleton (send, wait for the period,
receive), as ``bench_udp.py``, once with protocol version 1 and once with version 2 (key file).
With version 2 the hello goes out into the flood; with version 1 the session is opened before the
flood starts, since nothing in version 1 can tell a stranger's hello from the controller's.
Targets (issue 13): >= 95 % of the controller's commands applied, 0 watchdog trips, 0 takeovers
(the robot only ever had the one session). Prints one JSON line.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tdcr_planner.link import protocol as p
from tdcr_planner.link.base import LinkError
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.model.robot import Robot

FLOOD_S = 10.0
PERIOD = 0.04


def _flood(robot_address, controller_port, stop, counter) -> None:
    """Flood the robot, and the controller once ``controller_port`` is set, until ``stop``."""
    import socket

    rng = np.random.default_rng(0)
    datagrams = [rng.bytes(int(n)) for n in rng.integers(1, 200, 32)] + [b""] * 8
    datagrams += [p.encode(p.Command(2**31 + i, 0, np.array([0, 0, 0, 0, 0.0]))) for i in range(16)]
    datagrams += [p.encode(p.Hello(2**31 + i)) for i in range(8)]
    datagrams += [p.encode(p.Hello(i, rng.bytes(16) + p.NO_NONCE), bytes(32)) for i in range(8)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sent = 0
    while not stop.is_set():
        targets = [robot_address] + ([("127.0.0.1", controller_port.value)] if controller_port.value else [])
        for target in targets:
            for data in datagrams:
                try:
                    sock.sendto(data, target)
                except OSError:  # ICMP refusals reported back: keep going
                    continue
                sent += 1
    counter.value = sent


def kernel_drops(port: int) -> int | None:
    """Datagrams the kernel dropped for full buffers on UDP ``port`` (all its sockets; Linux only)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    return sum(int(f[-1]) for f in map(str.split, lines) if int(f[1].split(":")[1], 16) == port)


def _start_server(key_file: Path | None):
    argv = [sys.executable, "-m", "tdcr_planner.cli", "sim-server", "--port", "0", "--max-seconds", "120"]
    argv += [] if key_file is None else ["--key-file", str(key_file)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    ready, _, _ = select.select([proc.stdout], [], [], 30.0)
    if not ready:
        proc.kill()
        raise RuntimeError("sim-server did not start")
    url = proc.stdout.readline().split()[3]
    host, port = url.removeprefix("udp://").split(":")
    return proc, (host, int(port))


def session(robot, key_file: Path | None) -> dict:
    proc, address = _start_server(key_file)
    key = None if key_file is None else bytes.fromhex(key_file.read_text())
    counter, controller_port, stop = mp.Value("q", 0), mp.Value("i", 0), mp.Event()
    flooder = mp.Process(target=_flood, args=(address, controller_port, stop, counter))
    link = UdpLink(robot, *address, period=PERIOD, key=key)
    fresh, error, n = 0, None, int(FLOOD_S / PERIOD)
    t_flood = time.monotonic()
    try:
        if key is not None:
            flooder.start()
            time.sleep(0.5)  # the hello goes out into the flood
        first = link.open()
        controller_port.value = link._sock.getsockname()[1]
        if key is None:
            flooder.start()
        q0 = np.asarray(first.encoders, dtype=float)
        goal = q0 + np.array([2.0, -1.0, 1.5, 0.5, 5.0])
        t0 = time.monotonic()
        for k in range(n):
            link.send(q0 + (goal - q0) * min(1.0, k / (n / 2)))
            time.sleep(max(0.0, t0 + (k + 1) * PERIOD - time.monotonic()))
            fresh += link.receive() is not None
    except LinkError as exc:
        error = str(exc)
    timing = link.timing()
    commands = timing.cycles
    controller_drops = {k: v for k, v in link.counters().items() if k in p.REASONS and v}
    dropped_by_kernel = kernel_drops(address[1])
    stop.set()
    flooder.join()
    flood_s = time.monotonic() - t_flood
    # The robot stops before the controller's bye: after a bye, the flood's version 1 hellos still
    # queued in its buffer would start sessions (a robot without a session is anyone's in version 1),
    # and its counters must tell about the measured session only.
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=20)
    link.close()
    # The counters' line (the whole-serve clearance line and the report follow it)
    stopped = next(line for line in out.splitlines() if line.startswith("sim-server stopped: "))
    server = json.loads(stopped.removeprefix("sim-server stopped: "))
    return {"flood_rate_per_s": round(counter.value / flood_s), "flooded": counter.value,
            "commands_sent": commands, "commands_applied": server.get("commands", 0),
            "applied_fraction": round(server.get("commands", 0) / max(commands, 1), 4),
            "watchdog_trips": server.get("watchdog_trips", 0),
            "takeovers": server.get("hellos", 0) - 1, "link_error": error,
            "fresh_feedback_fraction": round(fresh / n, 3), "missed_deadlines": timing.missed_deadlines,
            "server_overruns": server.get("overruns", 0), "server_kernel_drops": dropped_by_kernel,
            "server_drops": {k: v for k, v in server.items() if k in p.REASONS + ("hello_rate",)},
            "controller_drops": controller_drops}


def main() -> None:
    robot = Robot.default()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "robot.key"
        key_file.write_text(os.urandom(32).hex())
        result = {"benchmark": "flood", "flood_s": FLOOD_S, "load_1min_before": round(load, 2),
                  "v1": session(robot, None), "v2": session(robot, key_file)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
