"""
Compare planners on generated scenes
====================================

Every planning method returns the same :class:`tdcr_planner.Plan` with the same metrics, so
methods compare on equal terms: the paper's CoDE, plain DE and workspace RRT* (OMPL) here,
on scenes of the ``dense`` family that :func:`~tdcr_planner.campaign.generator.generate_scenes`
draws. Each generated scene comes with a certified motion through it, so it can be solved.

Each search gets a 1 s budget to keep the build fast, which favours none of them; for a
measured comparison use ``tdcr-planner benchmark`` or :func:`tdcr_planner.run_campaign`, which
run many seeds into OMPL's results database.
"""

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.campaign.generator import generate_scenes

robot = tp.load_robot()
scenes = generate_scenes(robot, "dense", 3, rng=0)
methods = ["code", "de", "rrtstar"]

# %%
# Plan every scene with every method
# ----------------------------------
rows = []
for scene in scenes:
    for method in methods:
        p = tp.plan(robot, scene, method, rng=0, time_budget_s=1.0)
        m = p.metrics
        rows.append((scene.name, method, p.ok, m.tip_path_length_mm, m.curvature_std, m.min_clearance_mm))
        print(f"{scene.name} {method:8s} tip path {m.tip_path_length_mm:6.1f} mm  curvature std "
              f"{m.curvature_std:.4f} 1/mm  clearance {m.min_clearance_mm:5.2f} mm  "
              f"{p.failure_reason or 'ok'}")

# %%
# Tip path length and smoothness per method. A hollow marker is a plan that is not ``ok``
# (:attr:`~tdcr_planner.Plan.failure_reason` says why): in 1 s RRT* finds only approximate
# solutions, which end short of the goal.
fig, (left, right) = plt.subplots(1, 2, figsize=(8, 3.5))
for j, method in enumerate(methods):
    mine = [r for r in rows if r[1] == method]
    x = np.arange(len(mine)) + 0.25 * (j - 1)
    ok = np.array([r[2] for r in mine])
    for ax, k in ((left, 3), (right, 4)):
        y = np.array([r[k] for r in mine])
        ax.scatter(x[ok], y[ok], color=f"C{j}", label=method)
        ax.scatter(x[~ok], y[~ok], facecolors="none", edgecolors=f"C{j}")
for ax, label in ((left, "tip path length (mm)"), (right, "curvature std (1/mm)")):
    ax.set_xticks(range(len(scenes)), [s.name for s in scenes], fontsize=8)
    ax.set_ylabel(label)
right.set_yscale("log")
left.legend(fontsize=8)
fig.suptitle("CoDE, DE and RRT* on three generated dense scenes (1 s each)")
fig.tight_layout()
plt.show()
