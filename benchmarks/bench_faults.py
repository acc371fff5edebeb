"""A fault-injecting robot over UDP: how soon each fault stops a run, and honest runs' false faults.

Each fault run drives the case-3 plan open loop against ``SimServer`` (friction plant and
sensors) over loopback; from ``ONSET`` feedbacks on, the robot or its feedback goes wrong. A
fault is caught when the run stops with a :class:`LinkError` (``tdcr-planner run``: exit 5)
that names it; ``latency_s`` is from the first faulty feedback sent to the stop (the delay ramp's:
from when its delay reaches 0.2 s). ``held_bye``:
the robot got the controller's bye and holds a target the controller sent; ``log_complete``:
the log has every cycle before the stop (a robot fault's cycle; for a link's own error, which
names none, every row the recorder reported written, as ``run`` counts them to name the cycle).
Honest runs (the in-process simulated robot, the same
checks) count any fault at all; ``honest_late_tracker``: the same with a tip tracker 40-160 ms
late (``SensorParams.mocap_latency_s``, each pose stamped with its own time), ``LATE_RUNS`` runs
per latency. The tip biases (:data:`HYBRID`) run once more under the hybrid (``*_mpc``: the
``mpc`` refiner instead of open loop). Goals (issue 31): each fault within 0.5 s (a tip bias
within 1 s), no false fault in 100 honest runs. Prints one JSON line.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tdcr_planner.control import MPCRefiner, OpenLoop
from tdcr_planner.control.loop import run_closed_loop
from tdcr_planner.control.reference import Reference
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.link import protocol as p
from tdcr_planner.link.base import STATUS_ESTOP, LinkError
from tdcr_planner.link.server import SimServer
from tdcr_planner.link.sim import SimLink
from tdcr_planner.link.udp import UdpLink
from tdcr_planner.planning.plan import Plan
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import SensorParams, Sensors

PLAN = Path(__file__).resolve().parent.parent / "tests" / "data" / "case3_plan_seed1.json"
ONSET = 25  # feedbacks (1 s at 25 Hz) before the fault starts; the robot is moving by then
#: Honest runs counted for false faults (the first command-line argument overrides it).
HONEST_RUNS = 100
#: Honest runs per tracker latency (ms) of ``honest_late_tracker``.
LATE_RUNS, LATENCIES_MS = 20, (40, 80, 120, 160)
PERIOD = 0.04
#: Faults run once more under the hybrid (the ``mpc`` refiner, with this benchmark's reference and
#: checks): the refiner answers a biased tip by moving the robot, and its commands must not hide
#: the bias from the consistency check.
HYBRID = ("tip_bias_5mm", "tip_bias_10mm")
RAMP = 0.015  # s of delay per s, the delay ramp's
#: The delay ramp is measured from when its delay reaches PROTOCOL.md's 0.2 s (stale), not its start.
RAMP_STALE_S = 0.2 / RAMP


def _shift(m, dx):
    return dataclasses.replace(m, tip_position=m.tip_position + np.array([dx, 0.0, 0.0]))


#: Feedback corruptions by name: (message, feedbacks since the onset, the onset's message) -> message.
CORRUPT = {
    "frozen_encoders": lambda m, k, first: dataclasses.replace(m, encoders=first.encoders),
    "ack_frozen_at_hello": lambda m, k, first: dataclasses.replace(m, ack_seq=0),
    "ack_lag": lambda m, k, first: dataclasses.replace(m, ack_seq=max(0, m.ack_seq - 20)),
    "tip_bias_5mm": lambda m, k, first: _shift(m, 5.0),
    "tip_bias_10mm": lambda m, k, first: _shift(m, 10.0),
    "tip_jump_100mm": lambda m, k, first: _shift(m, 100.0),
    # the delay grows by 0.015 s per s of the run since the onset
    "delay_ramp": lambda m, k, first: dataclasses.replace(m, t_ns=m.t_ns - int(RAMP * 1e9 * k * PERIOD)),
    "nan_encoders": lambda m, k, first: dataclasses.replace(m, encoders=np.full(5, np.nan)),
    "inf_encoders": lambda m, k, first: dataclasses.replace(m, encoders=np.full(5, np.inf)),
    "estop": lambda m, k, first: dataclasses.replace(m, status=m.status | STATUS_ESTOP),
    "clock_backwards": lambda m, k, first: dataclasses.replace(m, t_ns=first.t_ns - 10**9),
    "clock_frozen": lambda m, k, first: dataclasses.replace(m, t_ns=first.t_ns),
}


class StuckPlant(FrictionPlant):
    """Stops moving (whatever it is told) once ``stuck`` is set."""

    stuck = False

    def step(self, q_a_command, dt):
        if not self.stuck:
            super().step(q_a_command, dt)


class FaultyServer(SimServer):
    """The simulated robot whose feedback goes wrong from the ONSET-th on (``mode``)."""

    def __init__(self, robot, q_a0, mode):
        rngs = np.random.SeedSequence(1).spawn(2)
        self.plant_ = StuckPlant(robot, rng=np.random.default_rng(rngs[0]), q_a0=q_a0)
        super().__init__(robot, self.plant_, Sensors(rng=np.random.default_rng(rngs[1])), rate=25.0)
        self.mode, self.count, self.first, self.onset_t = mode, 0, None, None

    def _network(self, direction, data, addr, now):
        msg = p.decode(data, key=self.key, from_robot=True) if direction == "out" else None
        if isinstance(msg, p.FeedbackMessage):
            self.count += 1
            if self.count > ONSET:
                if self.onset_t is None:
                    self.onset_t, self.first, self.plant_.stuck = time.monotonic(), msg, self.mode == "stuck"
                if self.mode in CORRUPT:
                    msg = CORRUPT[self.mode](msg, self.count - ONSET, self.first)
                    data = _encode(msg, self.key)
        super()._network(direction, data, addr, now)


def _encode(msg, key):
    """The datagram of ``msg``, non-finite encoders included (the codec refuses to send them; a
    faulty robot sends them anyway): the body packed here, framed by the protocol's ``frame``."""
    if np.all(np.isfinite(msg.encoders)):
        return p.encode(msg, key)
    tip = msg.tip_position if msg.tip_position is not None else np.full(3, np.nan)
    direction = msg.tip_direction if msg.tip_direction is not None else np.full(3, np.nan)
    body = (np.array([msg.t_ns], "<u8").tobytes() + np.array([msg.ack_seq, msg.status], "<u4").tobytes()
            + np.concatenate([msg.encoders, tip, direction]).astype("<f8").tobytes()
            + np.array([msg.mocap_t_ns], "<u8").tobytes())
    return p.frame(p.KIND_FEEDBACK, msg.seq, body, key=key, nonces=msg.nonces)


def fault_run(plan, mode, log, controller=None):
    """One fault run of ``mode`` (a key of CORRUPT, or "stuck"), open loop unless ``controller``."""
    robot, q0 = plan.robot, plan.actuations[0]
    server = FaultyServer(robot, q0, mode)
    ramp = mode == "delay_ramp"
    reference = Reference.from_plan(plan, PERIOD, speed=1.0, tip_speed=80.0,
                                    hold_s=RAMP_STALE_S + 3.0 if ramp else 2.0)
    out = {"caught": False}
    logged = []  # cycles the recorder reported written (the CLI names a link error's cycle so)
    with server:
        link = UdpLink(robot, *server.address, period=PERIOD, start=q0)
        try:
            run_closed_loop(plan, link, controller or OpenLoop(robot), reference=reference, log_path=log,
                            callback=lambda i, row: logged.append(i))
        except LinkError as exc:
            stopped = time.monotonic()
            fault = getattr(exc, "fault", None)
            out = {"caught": True, "fault": fault or str(exc).split(":")[0][:60],
                   "latency_s": round(stopped - server.onset_t - (RAMP_STALE_S if ramp else 0.0), 3)
                   if server.onset_t else None}
            deadline = time.monotonic() + 2.0
            while server.state().peer is not None and time.monotonic() < deadline:
                time.sleep(0.01)
            out["held_bye"] = server.state().peer is None
            if log.exists():
                cycle = getattr(exc, "cycle", None)  # a link's own error names none: the rows reported
                out["log_complete"] = len(read_run_log(log)["cycle"]) == (len(logged) if cycle is None
                                                                          else cycle)
    return out


def honest_runs(plan, n, latency_s=0.0):
    """False faults in ``n`` honest runs (seeds 0..n-1), the tip tracker ``latency_s`` late."""
    false = 0
    for seed in range(n):
        sensors = None if latency_s == 0.0 else Sensors(SensorParams(mocap_latency_s=latency_s),
                                                        rng=np.random.default_rng([seed, 1]))
        link = SimLink(plan.robot, sensors=sensors, rng=seed, q_a0=plan.actuations[0])
        reference = Reference.from_plan(plan, PERIOD, speed=1.0, tip_speed=80.0, hold_s=0.5)
        try:
            run_closed_loop(plan, link, OpenLoop(plan.robot), reference=reference)
        except LinkError:
            false += 1
    return false


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else HONEST_RUNS
    plan = Plan.load(PLAN)
    faults = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ["stuck", *CORRUPT]:
            faults[mode] = fault_run(plan, mode, Path(tmp) / f"{mode}.csv")
        for mode in HYBRID:
            faults[f"{mode}_mpc"] = fault_run(plan, mode, Path(tmp) / f"{mode}_mpc.csv",
                                              MPCRefiner(plan.robot, plan.scene, period=PERIOD))
    t = time.perf_counter()
    false = honest_runs(plan, runs)
    late = {f"{ms}ms": honest_runs(plan, LATE_RUNS, 1e-3 * ms) for ms in LATENCIES_MS}
    goal = {m: (1.0 if m.startswith("tip_bias") else 0.5) for m in faults}
    print(json.dumps({"faults": faults,
                      "within_goal": sorted(m for m, r in faults.items()
                                            if r["caught"] and r.get("latency_s") is not None
                                            and r["latency_s"] <= goal[m]),
                      "honest_runs": runs, "honest_false_faults": false,
                      "honest_late_tracker": {"runs_each": LATE_RUNS, "false_faults": late},
                      "honest_s": round(time.perf_counter() - t, 1)}))


if __name__ == "__main__":
    main()
