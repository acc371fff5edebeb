"""
Run the hybrid loop and read its log
====================================

The paper's hybrid scheme: the offline plan becomes a timed reference, and at every 40 ms
control cycle the UKF estimates the body's shape from the tip pose and the encoders, and the
MPC/SQP refiner corrects the actuation so that the *estimated* body keeps its clearance.
:func:`tdcr_planner.simulate` runs that loop on a simulated robot (here the 42-vertebra
friction chain, physically different from the estimator's model) and writes one CSV row per
cycle.

The plan's search has a 2 s budget to keep the build fast; the run itself is the full motion.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.io.runlog import read_run_log

robot, scene = tp.load_robot(), tp.load_scene("case3")
plan = tp.plan(robot, scene, rng=0, time_budget_s=2.0)
print(f"plan certified: {plan.ok}, clearance {plan.metrics.min_clearance_mm:.2f} mm")

# %%
# Run it in closed loop
# ---------------------
# ``refiner="mpc"`` is the paper's refiner (``"nsp"`` the null-space baseline, ``"none"``
# open loop). ``log=`` writes the run log and, beside it, ``run.meta.json``.
log_path = Path(tempfile.mkdtemp()) / "run.csv"
run = tp.simulate(plan, refiner="mpc", seed=0, log=log_path)
summary = run.summary()
print(f"result: {summary.result} after {summary.cycles} cycles")
print(f"minimum true clearance {summary.min_true_clearance_mm:.2f} mm, "
      f"estimated {summary.min_est_clearance_mm:.2f} mm; final tip error "
      f"{summary.final_tip_error_mm:.2f} mm")

# %%
# Read the log
# ------------
# :func:`tdcr_planner.io.runlog.read_run_log` gives one array per column. ``true_*`` columns
# exist because the robot is simulated; a real robot's log has them empty (NaN).
log = read_run_log(log_path)
print(len(log), "columns, e.g.", [c for c in log if c.startswith(("t", "est_min", "true_min"))][:6])
t = log["t"]
tip = np.column_stack([log[f"true_tip_{c}"] for c in "xyz"])
ref = np.column_stack([log[f"ref_tip_{c}"] for c in "xyz"])

fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
top.plot(t, log["true_min_clearance_mm"], label="true (simulated robot)")
top.plot(t, log["est_min_clearance_mm"], ls="--", label="estimated (UKF)")
top.axhline(scene.clearance, color="tab:orange", ls=":", label=f"required {scene.clearance:g} mm")
top.set_ylabel("minimum gap (mm)")
top.legend(fontsize=8)
bottom.plot(t, np.linalg.norm(tip - ref, axis=1))
bottom.set_ylabel("tip distance to the plan (mm)")
bottom.set_xlabel("t (s)")
fig.suptitle(f"MPC/SQP refiner on case3: {summary.result}")
plt.show()
