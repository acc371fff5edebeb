"""The hybrid pipeline from Python: plan a certified motion, run it in closed loop, view it.

    python examples/pipeline.py [OUT_DIR]

Writes ``plan.json``, ``run.csv`` (with ``run.meta.json``) and ``run.html`` into OUT_DIR
(default ``pipeline-out``) and prints the plan's and the run's verdicts.
"""

import sys
from pathlib import Path

import tdcr_planner as tp

out = Path(sys.argv[1] if len(sys.argv) > 1 else "pipeline-out")
out.mkdir(parents=True, exist_ok=True)

robot, scene = tp.load_robot(), tp.load_scene("case3")     # or your robot.toml and scene.toml
plan = tp.plan(robot, scene, method="code", rng=0)          # CoDE, default preset, certified
plan.save(out / "plan.json")
print(f"plan ok: {plan.ok}, certified clearance {plan.metrics.min_clearance_mm:.2f} mm, "
      f"tip path {plan.metrics.tip_path_length_mm:.1f} mm")
run = tp.simulate(plan, refiner="mpc", seed=0, log=out / "run.csv")   # UKF + MPC/SQP at 25 Hz
summary = run.summary()
print(f"run {summary.result}: min true clearance {summary.min_true_clearance_mm:.2f} mm, "
      f"final tip error {summary.final_tip_error_mm:.2f} mm")
print(f"wrote {tp.view(run, out / 'run.html')}")
