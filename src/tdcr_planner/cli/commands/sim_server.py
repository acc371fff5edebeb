"""``tdcr-planner sim-server``: the simulated friction robot behind the UDP protocol (docs/PROTOCOL.md).

With ``--scene``, the true (simulated) body's clearance to the scene's obstacles is recorded every
tick (:meth:`SimServer.report <tdcr_planner.link.server.SimServer.report>`): one line per session
when it ends (bye), the whole serve's when the server stops (``--max-seconds``, Ctrl-C, SIGTERM),
and with ``--report FILE`` the JSON report, rewritten at every session's end and at the stop, so a
run over UDP can be judged by its true body as a run on the in-process link is.

When the scene's obstacles move (``[obstacle.motion]``), the server moves them on each session's
run clock (t = 0 at its first motion command) and reports their positions in ``obstacles``
datagrams (docs/PROTOCOL.md), ``--tracker-latency-ms`` old and with ``--tracker-noise-mm`` of noise.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...io.ranges import flag
from ...io.wording import plural
from ...planning.endpoints import resolved_start
from .. import (
    CliError,
    add_plant_option,
    add_robot_option,
    load_robot,
    make_output_folder,
    obstacles_touched,
)

if TYPE_CHECKING:
    from ...link.server import SessionReport
    from ...model.robot import Robot
    from ...sim.truth import GapFields
    from ...world.scene import Scene


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim-server", help="serve the simulated robot over UDP (stands in for hardware)")
    add_robot_option(p)
    add_plant_option(p)
    p.add_argument("--scene", default=None, metavar="S",
                   help="built-in scene name or scene file: the robot starts at its start "
                        "(default: straight, z_T at its lower limit)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=flag("--port"), default=None, metavar="P",
                   help="UDP port (default 47600; 0: any free port, printed)")
    p.add_argument("--rate", type=flag("--rate"), default=25.0, help="feedback and simulation rate, Hz")
    p.add_argument("--watchdog-s", type=flag("--watchdog-s"), default=0.5, metavar="S",
                   help="time without a valid command before the safe state, s")
    p.add_argument("--loss", type=flag("--loss"), default=0.0, metavar="P",
                   help="probability a datagram is lost, each direction, in [0, 1)")
    p.add_argument("--latency-ms", type=flag("--latency-ms"),
                   default=0.0, metavar="M", help="one-way delay, ms")
    p.add_argument("--jitter-ms", type=flag("--jitter-ms"), default=0.0, metavar="J",
                   help="extra one-way delay drawn uniformly from [0, J], ms")
    p.add_argument("--seed", type=flag("--seed"), default=None, metavar="N",
                   help="seed of plant, sensors and network faults")
    p.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                   help="pre-shared key (hex): speak protocol version 2 (authenticated) only; "
                        "default: version 1")
    p.add_argument("--tracker-latency-ms", type=flag("--tracker-latency-ms"), default=40.0, metavar="MS",
                   help="with a --scene whose obstacles move: age of each obstacle report sent, ms "
                        "(default 40)")
    p.add_argument("--tracker-noise-mm", type=flag("--tracker-noise-mm"), default=0.5, metavar="MM",
                   help="standard deviation of each reported obstacle coordinate, mm (default 0.5)")
    p.add_argument("--mocap-latency-ms", type=flag("--mocap-latency-ms"), default=0.0, metavar="MS",
                   help="the tip tracker's latency: each feedback carries the newest tip pose measured "
                        "at least MS before it, with its own time as mocap_t_ns, ms (default 0; the "
                        "controller takes a pose over 200 ms old as stale: keep it a period below)")
    p.add_argument("--max-seconds", type=flag("--max-seconds"), default=None, metavar="T",
                   help="stop after T seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="write the JSON report here (true clearance per obstacle, intrusions, cycles, "
                        "commands applied, drops; per session too) at every session's end and at the stop")
    p.set_defaults(func=run)


def start_actuation(robot: Robot, scene: Scene | str | Path | None) -> np.ndarray:
    """The robot's initial actuation (5,) mm: the scene's (a Scene, a file or a built-in name) start,
    or straight at z_min.

    The start is resolved by the scene as the planner resolves it, so a run of a
    plan of that scene starts where the robot is.
    """
    from ...world.scene import Scene, load_scene

    if scene is not None and not isinstance(scene, Scene):
        scene = load_scene(scene)
    q0 = None if scene is None else resolved_start(robot, scene)
    if q0 is None:
        q0 = np.array([0.0, 0.0, 0.0, 0.0, robot.z_min])
    return robot.to_actuation(q0)


def run(args: argparse.Namespace) -> int:
    from ...io.files import check_output_path, write_json
    from ...link.keys import read_key_file
    from ...link.server import SimServer
    from ...link.udp import DEFAULT_PORT
    from ...sim.factory import make_plant
    from ...sim.sensors import SensorParams, Sensors
    from ...world.scene import load_scene

    robot = load_robot(args.robot)
    port = DEFAULT_PORT if args.port is None else args.port
    key = None if args.key_file is None else read_key_file(args.key_file)
    scene = None if args.scene is None else load_scene(args.scene)
    if args.report is not None:
        check_output_path(make_output_folder(args.report))
    q_a0 = start_actuation(robot, scene)
    plant_rng, sensor_rng, net_rng = np.random.SeedSequence(args.seed).spawn(3)
    plant = make_plant(robot, args.plant, rng=np.random.default_rng(plant_rng), q_a0=q_a0)
    sensors = Sensors(SensorParams(mocap_latency_s=1e-3 * args.mocap_latency_ms),
                      rng=np.random.default_rng(sensor_rng))
    server: SimServer | None = None

    def session_ended(entry: SessionReport) -> None:
        print(f"session {entry['session']} ({entry['peer']}) ended ({entry['ended']}): "
              f"{plural(entry['cycles'], 'cycle')}, {plural(entry['commands_applied'], 'command')} applied; "
              f"{_clearance_text(entry, scene)}", flush=True)
        if args.report is not None and server is not None:
            write_json(args.report, server.report())

    try:
        server = SimServer(robot, plant, sensors, host=args.host, port=port, rate=args.rate,
                           watchdog_s=args.watchdog_s, loss=args.loss, latency_ms=args.latency_ms,
                           jitter_ms=args.jitter_ms, rng=np.random.default_rng(net_rng), key=key,
                           scene=scene, tracker_latency_ms=args.tracker_latency_ms,
                           tracker_noise_mm=args.tracker_noise_mm, on_session_end=session_ended)
    except OSError as exc:
        raise CliError(str(exc), 1) from None

    def on_signal(signum, frame):
        server.request_stop()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"sim-server listening on {server.url} (protocol version {1 if key is None else 2}, "
          f"rate {args.rate:g} Hz, watchdog {args.watchdog_s:g} s, "
          f"start q_A {np.round(q_a0, 3).tolist()} mm)", flush=True)
    if scene is not None and scene.moving.any():
        print(f"moving {plural(int(scene.moving.sum()), 'obstacle')} of {scene.n_obstacles} on each "
              f"session's run clock; reporting all {scene.n_obstacles} (tracker latency "
              f"{args.tracker_latency_ms:g} ms, noise {args.tracker_noise_mm:g} mm)", flush=True)
    try:
        server.serve(args.max_seconds)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        server.stop()
    counts = {k: v for k, v in server.counters().items() if v}
    report = server.report()
    print(f"sim-server stopped: {json.dumps(counts)}", flush=True)
    print(f"over the whole serve, {plural(report['cycles'], 'cycle')}, "
          f"{plural(report['commands_applied'], 'command')} applied, "
          f"{plural(report['dropped'], 'datagram')} dropped: {_clearance_text(report, scene)}", flush=True)
    if args.report is not None:
        write_json(args.report, report)
        print(f"report: {args.report}", flush=True)
    sys.stdout.flush()
    return 0


def _clearance_text(record: GapFields, scene: Scene | None) -> str:
    """One session's or the whole serve's true clearance (the clearance fields of ``SimServer.report``)."""
    if scene is None:
        return "true clearance not measured (no --scene)"
    if not record["cycles_measured"]:
        return "true clearance not measured (no cycle)"
    return (f"minimum true clearance {record['min_true_clearance_mm']:.2f} mm; "
            f"{obstacles_touched(record['intruded_obstacles'], record['margin_violated_obstacles'], scene)}")
