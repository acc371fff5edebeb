"""
Shape estimation from a recorded log, and calibration
=====================================================

The robot's real shape is not the constant-curvature shape its encoders imply: friction
between tendons and vertebrae deforms it. The UKF (:class:`tdcr_planner.ShapeEstimator`)
estimates it from the tip pose (position and direction, from a tracker) and the encoders, one
row at a time, as ``tdcr-planner estimate`` does over a whole log.

The second half fits a richer shape model to a session with body markers
(``tdcr-planner calibrate``, :doc:`/calibration`) and compares both estimators with the
markers. For speed the fit and the comparison use the same simulated session, so the
comparison is in-sample; :doc:`/calibration` gives the held-out figures.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.estimation.calibration import calibrate
from tdcr_planner.io.runlog import read_run_log

robot = tp.load_robot()
ACTUATION = ["q11", "q12", "q21", "q22", "z_T"]
TIP_POSE = ["tip_x", "tip_y", "tip_z", "dir_x", "dir_y", "dir_z"]

# %%
# Filter a recorded log
# ---------------------
# ``examples/recorded_run.csv`` holds, per 40 ms row, the encoders (mm) and the tracked tip pose.
# sphinx-gallery runs each script from its own folder.
log = read_run_log(Path("..", "recorded_run.csv"))
encoders = np.column_stack([log[c] for c in ACTUATION])
z = np.column_stack([log[c] for c in TIP_POSE])
ukf = tp.ShapeEstimator(robot)
tip_error, cc_error = [], []
for enc, zi in zip(encoders, z, strict=True):
    tracked = bool(np.all(np.isfinite(zi)))
    ukf.step(zi if tracked else None, enc)  # a row without a tip pose: predict only
    tip_error.append(np.linalg.norm(ukf.tip_pose()[0] - zi[:3]) if tracked else np.nan)
    # The constant-curvature shape the encoders imply, as a plain model would take it.
    cc_error.append(np.linalg.norm(robot.tip_position(robot.to_configuration(enc)) - zi[:3]))
print(f"{len(z)} rows, {np.isnan(tip_error).sum()} without a tip pose; mean tip residual: "
      f"UKF {np.nanmean(tip_error):.2f} mm, constant curvature {np.nanmean(cc_error):.2f} mm")

fig, ax = plt.subplots(figsize=(7, 3.5))
ax.plot(log["t"], cc_error, label="constant curvature from the encoders")
ax.plot(log["t"], tip_error, label="UKF estimate")
ax.set_xlabel("t (s)")
ax.set_ylabel("tip position error (mm)")
ax.legend(fontsize=8)
ax.set_title("Estimated vs tracked tip on the recorded log")
plt.show()

# %%
# Calibrate on a session with body markers
# ----------------------------------------
# On the simulated robot, ``SimulationSettings(markers=...)`` records the true body at those
# arc lengths (mm from the start of segment 1), columns ``m1_x .. m6_z``: a calibration log.
# On a real robot this is a motion-capture session merged into the log.
markers = (25.0, 50.0, 75.0, 110.0, 135.0, 160.0)
plan = tp.plan(robot, tp.load_scene("case3"), rng=1, time_budget_s=2.0)
calib_path = Path(tempfile.mkdtemp()) / "calib.csv"
tp.simulate(plan, seed=7, log=calib_path, settings=tp.SimulationSettings(markers=markers))
model, _ = calibrate(robot, calib_path, markers)
# What ``tdcr-planner calibrate --out model.toml`` writes, and ``--shape-model`` reads.
calib_path.with_name("model.toml").write_text(model.to_toml())

# %%
# Both estimators over the session, against the markers.
session = read_run_log(calib_path)
enc = np.column_stack([session[c] for c in ACTUATION])
zs = np.column_stack([session[c] for c in TIP_POSE])
truth = np.stack([np.column_stack([session[f"m{k}_{c}"] for c in "xyz"]) for k in range(1, 7)], axis=1)
errors = {}
estimators = {"paper's UKF": tp.ShapeEstimator(robot), "calibrated": tp.CalibratedEstimator(robot, model)}
for name, est in estimators.items():
    err = []
    for e, zi, true_points in zip(enc, zs, truth, strict=True):
        est.step(zi, e)
        err.append(np.linalg.norm(est.backbone(np.array(markers)) - true_points, axis=1).mean())
    errors[name] = np.array(err)
    print(f"{name}: mean marker error {errors[name].mean():.2f} mm")

fig, ax = plt.subplots(figsize=(7, 3.5))
for name, err in errors.items():
    ax.plot(session["t"], err, label=name)
ax.set_xlabel("t (s)")
ax.set_ylabel("mean body error at the markers (mm)")
ax.legend(fontsize=8)
ax.set_title("Shape estimate vs the simulated robot's true body")
plt.show()
