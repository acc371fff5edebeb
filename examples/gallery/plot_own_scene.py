"""
Plan on your own scene file
===========================

A scene file holds the obstacles, the clearance the body must keep from them (mm), and where the
motion starts and ends: ``start`` and ``goal`` as tip points (mm; the start's configuration is
then found by inverse kinematics) or ``start_configuration``. :func:`tdcr_planner.plan` plans
with the paper's CoDE and certifies the result against the continuous motion, not only its
samples: ``plan.ok`` is that certificate.

To keep the build fast this example gives the search a 2 s budget (``time_budget_s=2``);
the default preset uses 5 s, and ``preset="paper"`` runs the paper's full 150 generations.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import tdcr_planner as tp
from tdcr_planner.viz.plan_plots import draw_plan
from tdcr_planner.viz.robot3d import label_axes_mm, new_axes

# %%
# The scene file
# --------------
# Two spheres between the paper's test points, which the straight tip motion would cross.
scene_toml = """
format = "tdcr-scene"
version = 1
name = "two_spheres"
clearance = 2.0
start = [48.5, 65.0, 292.8]
goal = [98.5, 81.2, 232.0]

[[obstacle]]
type = "sphere"
center = [73.5, 73.0, 262.0]
radius = 10.0

[[obstacle]]
type = "sphere"
center = [90.0, 60.0, 280.0]
radius = 6.0
"""
path = Path(tempfile.mkdtemp()) / "two_spheres.toml"
path.write_text(scene_toml)
robot, scene = tp.load_robot(), tp.load_scene(path)

# %%
# Plan, and read the plan's metrics
# ---------------------------------
plan = tp.plan(robot, scene, rng=0, time_budget_s=2.0)
m = plan.metrics
print(f"certified: {plan.ok}; certified minimum clearance {m.min_clearance_mm:.2f} mm "
      f"(required {scene.clearance} mm)")
print(f"tip path {m.tip_path_length_mm:.1f} mm, goal error {m.goal_error_mm:.2f} mm, "
      f"{m.evaluations} cost evaluations in {m.time_s:.1f} s")

# %%
# The plan is a file: ``plan.save("plan.json")`` writes it, and ``tdcr-planner run --plan``,
# ``tdcr-planner view`` or :func:`tdcr_planner.simulate` take it from there.
fig, ax = new_axes((7, 7))
draw_plan(ax, plan, poses=6)
label_axes_mm(ax)
ax.legend(loc="upper left", fontsize=7)
ax.set_title(f"CoDE on {scene.name}: certified clearance {m.min_clearance_mm:.1f} mm")
plt.show()
