"""
Describe your own robot
=======================

A robot is a TOML file: its geometry (mm) and its limits. Everything else, the kinematics, the
planner's search space, the controller's rate limits, follows from it. Here we write a robot with
longer segments than the paper's, load it (every value is checked against its physical range,
see :doc:`/RANGES`), and look at a few of its configurations.

A configuration is ``q = (theta1, phi1, theta2, phi2, z_T)``: each segment's bending angle and
bending-plane azimuth (rad), and the linear stage's translation (mm).
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.viz.robot3d import draw_robot, label_axes_mm, new_axes, set_equal_aspect

# %%
# The robot file
# --------------
# The same keys as ``examples/robot.toml``; the segments are 90 mm instead of 75 mm.
robot_toml = """
format = "tdcr-robot"
version = 1

[geometry]
base_length = 140.0
segment1_length = 90.0
link_length = 10.0
segment2_length = 90.0
tip_length = 5.0
outer_diameter = 12.0
tendon_radius = 5.0

[limits]
bend_max = 1.5707963267948966
z_min = 0.0
z_max = 60.0
tendon_rate_max = 20.0
translation_rate_max = 20.0
"""
path = Path(tempfile.mkdtemp()) / "robot.toml"
path.write_text(robot_toml)
robot = tp.load_robot(path)
print(f"total length {robot.total_length:.0f} mm, tendon travel up to {robot.tendon_max:.1f} mm")

# %%
# A bad value is refused with the file, the key and the allowed range.
try:
    bad = path.with_name("bad.toml")
    bad.write_text(robot_toml.replace("outer_diameter = 12.0", "outer_diameter = -12.0"))
    tp.load_robot(bad)
except tp.InputError as err:
    print(err)

# %%
# Configurations, actuation and the tip
# -------------------------------------
# :meth:`~tdcr_planner.Robot.to_actuation` gives the tendon displacements (mm) and the stage
# that realise a configuration; :meth:`~tdcr_planner.Robot.tip_position` its tip (mm). Both
# take batches of shape ``(..., 5)``.
q = np.array([[0.0, 0.0, 0.0, 0.0, 0.0],
              [0.6, 0.0, 0.6, 0.0, 20.0],
              [0.9, np.pi / 2, -0.6, np.pi / 2, 40.0],
              [1.2, np.pi, 0.8, 0.0, 60.0]])
print("actuation (q11, q12, q21, q22, z_T), mm:\n", robot.to_actuation(q).round(2) + 0.0)
print("tips, mm:\n", robot.tip_position(q).round(1))

fig, ax = new_axes((6, 6))
for i, qi in enumerate(q):
    draw_robot(ax, robot, qi, color=f"C{i}", label=f"q[{i}]")
set_equal_aspect(ax, np.concatenate([robot.backbone(q).reshape(-1, 3), [[0.0, 0.0, 0.0]]]))
label_axes_mm(ax)
ax.legend(loc="upper left", fontsize=8)
ax.set_title("Four configurations of the robot with 90 mm segments")
plt.show()
