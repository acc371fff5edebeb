"""Campaign benchmark: the same campaign in process and on a LocalCluster, speed-up, overhead, identity.

40 generated scenes (``generated:sparse:40:0``) x 2 method configurations x
1 seed, in this process (``--workers 1``: one run after the other) and on an
embedded Dask LocalCluster of 2 worker processes, each into its own results
databases. The two are interleaved in ``--blocks`` blocks of consecutive
scenes (each block in process and on a fresh cluster, the order alternating
from block to block): this
machine's speed drifts by 10-20 % over minutes (the same serial runs took
1.6-2.0 s median a quarter of an hour apart, measured), so two whole phases
run one after the other compared two machines. The cluster's wall is its
first start plus the blocks' campaign walls: a single campaign starts once,
and each block still pays its own idle tail (conservative). The methods are
the paper presets of CoDE and DE: they have no time budget, so a run's
result cannot depend on the machine's load, and the two engines must record
identical results per run key (status, success, tip path length, gamma,
certified clearance, goal error, fitness).

Reported: both wall times (the cluster's includes starting it), the speed-up
(goal >= 1.7x on 2 cores; on the whole walls, and on the walls after the
cluster's start), the cluster's start (a one-time cost per campaign: worker
processes and their imports), the engine's overhead per run (scheduler,
serialisation, database and plan files: workers x the campaign's wall after
the start minus the summed plan() times, over the runs; it includes the idle
tails; goal <= 5 % of a 2 s plan), the same with the start spread over the
runs, the in-process overhead, each block's speed-up and walls, and the
1-minute load average at the first block and the highest seen around any
block (other processes on the machine slow both parts and depress the
speed-up).

    python benchmarks/bench_campaign.py [--count 40] [--workers 2] [--blocks 4]
        [--methods code:preset=paper,de:preset=paper] [--family sparse]
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one thread per process, as Dask's workers have
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from tdcr_planner import Robot  # noqa: E402
from tdcr_planner.campaign import Engine, parse_methods, parse_scenes, run_campaign  # noqa: E402

_COMPARED = "status, solved, solution_length, gamma, certified_clearance, goal_error, fitness, error"


def _results(db: Path) -> tuple[dict[str, tuple], list[float]]:
    """run_key -> the compared columns, and every run's plan() time."""
    with sqlite3.connect(db) as conn:
        rows = conn.execute(f"SELECT run_key, time, {_COMPARED} FROM runs").fetchall()
    return {r[0]: r[2:] for r in rows}, [r[1] for r in rows if r[1] is not None]


def _block(robot, scenes, methods, db: Path, workers: int) -> dict:
    """One block on one engine: its start (s), campaign wall (s), results and plan() times."""
    t0 = time.perf_counter()
    with Engine(workers=workers) as engine:
        t1 = time.perf_counter()
        run_campaign(robot, scenes, methods, db, engine=engine)
        t2 = time.perf_counter()
    results, times = _results(db)
    return {"start_s": t1 - t0, "campaign_wall_s": t2 - t1, "results": results, "times": times}


def _phase(blocks: list[dict], workers: int, loads: list[float]) -> dict:
    """A phase's figures from its blocks (one start, the first; the blocks' campaign walls) and the
    1-minute loads read around them."""
    start = blocks[0]["start_s"]
    campaign = sum(b["campaign_wall_s"] for b in blocks)
    times = [t for b in blocks for t in b["times"]]
    results = {k: v for b in blocks for k, v in b["results"].items()}
    return {"wall_s": start + campaign, "start_s": start, "campaign_wall_s": campaign, "results": results,
            "median_run_s": float(np.median(times)),
            "block_campaign_walls_s": [round(b["campaign_wall_s"], 2) for b in blocks],
            "overhead_per_run_s": (workers * campaign - sum(times)) / len(times),
            "overhead_with_start_per_run_s": (workers * (start + campaign) - sum(times)) / len(times),
            "load_1min_first": loads[0], "load_1min_max": max(loads)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--family", default="sparse")
    ap.add_argument("--methods", default="code:preset=paper,de:preset=paper")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--blocks", type=int, default=4, help="interleaved blocks of scenes (default 4)")
    args = ap.parse_args()
    if args.workers < 2 or not 1 <= args.blocks <= args.count:
        ap.error("--workers must be >= 2 and --blocks between 1 and --count")
    robot = Robot.default()
    scenes = parse_scenes([f"generated:{args.family}:{args.count}:0"], robot)
    methods = parse_methods(args.methods)
    parts: dict[int, list[dict]] = {1: [], args.workers: []}
    loads: dict[int, list[float]] = {1: [], args.workers: []}
    with tempfile.TemporaryDirectory() as tmp:
        for b, block in enumerate(np.array_split(np.arange(len(scenes)), args.blocks)):
            # serial first in even blocks, the cluster first in odd ones: a steady drift favours neither
            for workers in (1, args.workers)[::1 if b % 2 == 0 else -1]:
                loads[workers].append(os.getloadavg()[0])
                parts[workers].append(_block(robot, [scenes[i] for i in block], methods,
                                             Path(tmp) / f"w{workers}_b{b}.db", workers))
                loads[workers].append(os.getloadavg()[0])
    serial = _phase(parts[1], 1, loads[1])
    parallel = _phase(parts[args.workers], args.workers, loads[args.workers])
    differing = sorted(k for k in serial["results"] if serial["results"][k] != parallel["results"].get(k))
    speedup = serial["wall_s"] / parallel["wall_s"]
    line = {
        "benchmark": "campaign", "scenes": len(scenes), "family": args.family,
        "methods": [m.name for m in methods], "runs": len(serial["results"]), "workers": args.workers,
        "cores": os.cpu_count(), "blocks": args.blocks, "serial_wall_s": round(serial["wall_s"], 2),
        "parallel_wall_s": round(parallel["wall_s"], 2), "speedup": round(speedup, 3), "speedup_goal": 1.7,
        "speedup_met": speedup >= 1.7,
        "identical_results": not differing and serial["results"].keys() == parallel["results"].keys(),
        "differing_run_keys": len(differing),
        "median_run_s": {"serial": round(serial["median_run_s"], 3),
                         "parallel": round(parallel["median_run_s"], 3)},
        "block_speedups": [round(a / b, 3) for a, b in zip(serial["block_campaign_walls_s"],
                                                            parallel["block_campaign_walls_s"], strict=True)],
        "block_walls_s": {"serial": serial["block_campaign_walls_s"],
                          "parallel": parallel["block_campaign_walls_s"]},
        "cluster_start_s": round(parallel["start_s"], 2),
        "speedup_after_start": round(serial["campaign_wall_s"] / parallel["campaign_wall_s"], 3),
        "overhead_per_run_s": round(parallel["overhead_per_run_s"], 4),
        "overhead_share_of_2s_plan": round(parallel["overhead_per_run_s"] / 2.0, 4),
        "overhead_goal_share": 0.05, "overhead_met": parallel["overhead_per_run_s"] / 2.0 <= 0.05,
        "overhead_with_start_per_run_s": round(parallel["overhead_with_start_per_run_s"], 4),
        "serial_overhead_per_run_s": round(serial["overhead_per_run_s"], 4),
        "load_1min": {"serial_first": serial["load_1min_first"], "serial_max": serial["load_1min_max"],
                      "parallel_first": parallel["load_1min_first"],
                      "parallel_max": parallel["load_1min_max"]},
    }
    print(json.dumps(line))


if __name__ == "__main__":
    main()
