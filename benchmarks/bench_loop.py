"""Per-cycle compute time of the closed loop: UKF estimator + refiner, against the control period.

    python benchmarks/bench_loop.py [--rate HZ]     (default 25 Hz, the paper's; 40 ms)

The hybrid loop (UKF + MPC/SQP refiner) runs the CoDE plan of the built-in
``case3`` scene (seed 0, the default preset) on the simulated friction robot
(seed 0); the NSP baseline and the open loop run the same plan and robot side
by side, and the hybrid once more with the calibrated estimator
(``hybrid_calibrated``: calibrated on table 4's calibration run of the same
robot model, :func:`tdcr_planner.experiments.table4.calibrate_on_run`). Per
cycle the loop times the estimator (predict, update, estimated body) and the
controller (everything from the estimated body to the command);
the simulated robot, the log and the ground-truth check are not counted.
Goal at 25 Hz: mean <= 10 % (4 ms) and p99 <= 20 % (8 ms) of the period for
the hybrid, with either estimator (the paper: 25.8 ms mean); at a faster rate: p99 <= 50 % of the
period (100 Hz: 5 ms), and the run must stay safe. ``stepping``: the hybrid run once through
:func:`tdcr_planner.simulate` and once as a :class:`tdcr_planner.ClosedLoop` stepped by hand
(``start``, ``step`` until ``done``, ``finish``), wall time per cycle against the compute the loop
times (the rest: the simulated robot, the ground truth, the recorder; simulate's also certifies the
plan and its timed reference first), the cycles per wall-clock second either way (the simulated
link does not wait for the period), and whether the two runs agree. Prints one JSON line.

    python benchmarks/bench_loop.py --live [--rate HZ] [--pairs N]

instead runs the hybrid in ``N`` pairs (default 4), paced at the period as a robot paces it:
without a recorder of its own, and recording an MCAP file while serving the live view (``run
--mcap --live``) to a connected Foxglove client subscribed to every channel. The pairs alternate
their order and the cycles of each kind are pooled: one run's p99 is its second largest cycle,
which on a shared machine moves by milliseconds from run to run. Goal: the p99 compute grows by at
most 1 ms. Also the recording's size, and that of a 10-minute run at this rate projected from its
bytes per cycle (goal: under 50 MB).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import tdcr_planner as tp
from tdcr_planner.control import CONTROLLERS, Reference
from tdcr_planner.control.watchdog import RobotFault
from tdcr_planner.estimation.calibrated_model import CalibratedEstimator
from tdcr_planner.experiments.table4 import CALIBRATION_SEED, calibrate_on_run
from tdcr_planner.pipeline import open_link

#: Goals as fractions of the period: (mean, p99) at the paper's 25 Hz, and p99 at a faster rate.
GOAL_MEAN, GOAL_P99 = 0.10, 0.20
GOAL_P99_FAST = 0.50


def _per_cycle(res, wall_s: float) -> dict:
    """Wall time per cycle, its part outside the timed compute, and cycles per second of a run."""
    compute_s = float(np.sum(res.estimator_ms) + np.sum(res.refiner_ms)) / 1e3
    return {"wall_s": round(wall_s, 3), "wall_ms_per_cycle": round(1e3 * wall_s / res.cycles, 3),
            "outside_compute_ms_per_cycle": round(1e3 * (wall_s - compute_s) / res.cycles, 3),
            "cycles_per_s": round(res.cycles / wall_s, 1)}


def stepping(plan, rate: float) -> dict:
    """The hybrid through simulate and stepped by hand: the same session, timed both ways."""
    period = 1.0 / rate
    t = time.perf_counter()
    simulated = tp.simulate(plan, refiner="mpc", seed=0, rate=rate)
    simulate_s = time.perf_counter() - t
    link = open_link("sim", plan, seed=0, period=period)
    controller = CONTROLLERS["mpc"](plan.robot, plan.scene, period)
    # simulate's settings (its pre-flight, recovery) and reference timing, so that both run one session
    s = tp.SimulationSettings(progress=None)
    reference = Reference.from_plan(plan, period, speed=s.speed, tip_speed=s.tip_speed, hold_s=s.hold_s)
    t = time.perf_counter()
    with tp.ClosedLoop(plan, link, controller, reference=reference, settings=s) as loop:
        loop.start()
        while not loop.done:
            loop.step()
        stepped = loop.finish()
    stepped_s = time.perf_counter() - t
    same = (simulated.cycles == stepped.cycles and simulated.status_counts == stepped.status_counts
            and np.array_equal(simulated.true_gaps, stepped.true_gaps))
    return {"cycles": stepped.cycles, "simulate": _per_cycle(simulated, simulate_s),
            "stepped": _per_cycle(stepped, stepped_s), "same_run": bool(same)}


async def _subscribe_all(port: int, ready: Any, stop: Any, counts: Any) -> None:
    """A Foxglove client subscribed to every channel, counting the messages until ``stop``."""
    import websockets

    url = f"ws://127.0.0.1:{port}"
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], proxy=None) as ws:
        channels: list[int] = []
        while len(channels) < 7:
            msg = json.loads(await ws.recv())
            channels += [c["id"] for c in msg.get("channels", [])]
        subscriptions = [{"id": i, "channelId": c} for i, c in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        ready.set()
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), 0.2)
                counts.value += 1
            except TimeoutError:
                pass
            except websockets.ConnectionClosed:  # the run ended first
                return


def _client(port: int, ready: Any, stop: Any, counts: Any) -> None:
    asyncio.run(_subscribe_all(port, ready, stop, counts))


def _compute(res) -> np.ndarray:
    return res.estimator_ms + res.refiner_ms


def _p99(res) -> float:
    return float(np.percentile(_compute(res), 99))


def live_overhead(plan, rate: float, pairs: int) -> dict:
    """The hybrid's p99 compute without and with an MCAP recording and a live view with a client,
    over ``pairs`` interleaved pairs of runs (pooled cycles; the order alternates within pairs)."""
    from tdcr_planner.recording.recorder import StreamRecorder

    paced = [True]

    def paced_link():
        # Paced as a robot paces the loop (the simulated link does not wait for the period): the
        # worker then has the time a real run leaves it, and missed deadlines count. A machine too
        # slow for the rate trips the robot-clock check: then the runs go unpaced from there on.
        link = open_link("sim", plan, seed=0, period=1.0 / rate)
        link.realtime = paced[0]
        return link

    def live_run(tmp):
        mcap = Path(tmp) / "run.mcap"
        recorder = StreamRecorder(mcap=mcap, live="127.0.0.1:0", overwrite=True)
        # The viewer is a process of its own, as the Foxglove app is.
        ctx = multiprocessing.get_context("fork")
        ready, stop, counts = ctx.Event(), ctx.Event(), ctx.Value("i", 0)
        client = ctx.Process(target=_client, args=(recorder.live_port, ready, stop, counts))
        client.start()
        ready.wait(60)
        try:
            # simulate closes the recorder: the file is whole
            on = tp.simulate(plan, refiner="mpc", link=paced_link(), log=recorder)
        finally:
            stop.set()
            client.join(10)
        return on, counts.value, mcap.stat().st_size

    def pair(tmp, live_first):
        off = None if live_first else tp.simulate(plan, refiner="mpc", link=paced_link())
        on, messages, size = live_run(tmp)
        return (off or tp.simulate(plan, refiner="mpc", link=paced_link())), on, messages, size

    load = [round(os.getloadavg()[0], 2)]
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(pairs):
            try:
                runs.append(pair(tmp, k % 2 == 1))
            except RobotFault:  # a paced run fell behind the period: this pair and the rest unpaced
                paced[0] = False
                runs.append(pair(tmp, k % 2 == 1))
    load.append(round(os.getloadavg()[0], 2))
    off_ms = np.concatenate([_compute(r[0]) for r in runs])
    on_ms = np.concatenate([_compute(r[1]) for r in runs])
    on, size = runs[-1][1], runs[-1][3]
    ten_min_mb = size / on.cycles * 600.0 * rate / 1e6
    grew = float(np.percentile(on_ms, 99) - np.percentile(off_ms, 99))
    return {"paced": paced[0], "pairs": pairs, "cycles_per_run": on.cycles,
            "total_ms_p99_off": round(float(np.percentile(off_ms, 99)), 3),
            "total_ms_p99_live": round(float(np.percentile(on_ms, 99)), 3), "p99_growth_ms": round(grew, 3),
            "median_growth_ms": round(float(np.median(on_ms) - np.median(off_ms)), 3),
            "p99_growth_ms_per_pair": [round(_p99(b) - _p99(a), 3) for a, b, *_ in runs],
            "client_messages": [r[2] for r in runs], "mcap_bytes": size,
            "missed_deadlines_off": sum(r[0].missed_deadlines for r in runs),
            "missed_deadlines_live": sum(r[1].missed_deadlines for r in runs),
            "mcap_mb_10_min": round(ten_min_mb, 1),
            "same_run": all(a.cycles == b.cycles for a, b, *_ in runs),
            "load_average_1min": load, "cpus": os.cpu_count(),
            "goal": {"p99_growth_ms": 1.0, "mcap_mb_10_min": 50.0, "met": grew <= 1.0 and ten_min_mb < 50.0}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=25.0, help="control rate, Hz (default 25)")
    ap.add_argument("--live", action="store_true", help="the cost of run --mcap --live with a client instead")
    ap.add_argument("--pairs", type=int, default=4, help="--live: interleaved pairs of runs (default 4)")
    args = ap.parse_args()
    rate = args.rate
    p = tp.plan(tp.load_robot(), tp.load_scene("case3"), "code", rng=0)
    if args.live:
        live = live_overhead(p, rate, args.pairs)
        print(json.dumps({"bench": "loop_live", "scene": "case3", "rate_hz": rate, **live}))
        return
    out = {"bench": "loop", "scene": "case3", "rate_hz": rate,
           "plan_collision_free": p.metrics.collision_free}
    period_ms = 1e3 / rate
    model = calibrate_on_run(p.robot, 20, CALIBRATION_SEED)
    for key, name in (("hybrid", "mpc"), ("hybrid_calibrated", "mpc"), ("nsp", "nsp"), ("open_loop", "none")):
        estimator = CalibratedEstimator(p.robot, model) if key == "hybrid_calibrated" else None
        res = tp.simulate(p, refiner=name, seed=0, rate=rate, estimator=estimator)
        total = res.estimator_ms + res.refiner_ms
        out[key] = {
            "cycles": res.cycles, "result": res.summary().result,
            "estimator_ms_mean": round(float(np.mean(res.estimator_ms)), 3),
            "controller_ms_mean": round(float(np.mean(res.refiner_ms)), 3),
            "controller_ms_p99": round(float(np.percentile(res.refiner_ms, 99)), 3),
            "total_ms_mean": round(float(np.mean(total)), 3),
            "total_ms_p99": round(float(np.percentile(total, 99)), 3),
            "mean_fraction_of_period": round(float(np.mean(total)) / period_ms, 4),
            "p99_fraction_of_period": round(float(np.percentile(total, 99)) / period_ms, 4),
        }
    hybrids = (out["hybrid"], out["hybrid_calibrated"])
    if rate <= 25.0:
        met = all(h["mean_fraction_of_period"] <= GOAL_MEAN and h["p99_fraction_of_period"] <= GOAL_P99
                  for h in hybrids)
        out["goal"] = {"mean_fraction": GOAL_MEAN, "p99_fraction": GOAL_P99, "met": met}
    else:
        met = all(h["p99_fraction_of_period"] <= GOAL_P99_FAST and h["result"] == "safe" for h in hybrids)
        out["goal"] = {"p99_fraction": GOAL_P99_FAST, "safe": True, "met": met}
    out["paper_mean_ms"] = 25.8
    out["stepping"] = stepping(p, rate)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
