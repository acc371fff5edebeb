"""benchmarks/bench_loop.py's stepping comparison on a stored plan (nothing timed)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from tdcr_planner.planning.plan import Plan

_PATH = Path(__file__).parent.parent / "benchmarks" / "bench_loop.py"
_spec = importlib.util.spec_from_file_location("bench_loop", _PATH)
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
sys.modules["bench_loop"] = bench
_spec.loader.exec_module(bench)


def test_the_stepped_session_is_the_simulated_one():
    # The loop stepped by hand with simulate's settings and reference runs the same session, cycle
    # for cycle (with the bare ClosedLoop defaults it skipped the pre-flight and timed the plan at
    # full speed: another run, and "same_run" was false).
    plan = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
    out = bench.stepping(plan, 25.0)
    assert out["same_run"] is True and out["cycles"] > 0
