"""
Obstacles of every shape, a mesh included
=========================================

A scene's obstacles are spheres, boxes, cylinders, capsules and triangle meshes (STL, OBJ or
PLY), each with a pose: a ``position`` (mm) and an optional rotation (``rpy_deg`` or a unit
quaternion ``rotation = [w, x, y, z]``). Clearance is exact for every shape: the gap between
the robot's body surface (its backbone swept by the outer radius) and the obstacle's surface.

Here one scene holds one obstacle of each kind, the mesh being the phantom that
``examples/scenes/make_meshes.py`` writes, and we query the clearance of a configuration to each.
"""

import shutil
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.viz.robot3d import (
    draw_obstacles,
    draw_robot,
    label_axes_mm,
    new_axes,
    obstacle_extent,
    set_equal_aspect,
)

# sphinx-gallery runs each script from its own folder; examples/scenes is next to it.
SCENES = Path("..", "scenes").resolve()

# %%
# The scene file
# --------------
# A mesh's ``file`` is relative to the scene file, so the scene goes beside a copy of the mesh.
folder = Path(tempfile.mkdtemp())
shutil.copy(SCENES / "phantom.stl", folder)
scene_toml = """
format = "tdcr-scene"
version = 1
name = "shapes"
clearance = 2.0

[[obstacle]]
type = "sphere"
center = [70.0, 75.0, 270.0]
radius = 12.0

[[obstacle]]
type = "box"
position = [-60.0, 0.0, 300.0]
size = [20.0, 60.0, 8.0]
rpy_deg = [0.0, 20.0, 0.0]

[[obstacle]]
type = "cylinder"
position = [0.0, -70.0, 260.0]
radius = 6.0
length = 40.0
rotation = [0.9238795325112867, 0.3826834323650898, 0.0, 0.0]  # 45 degrees about x

[[obstacle]]
type = "capsule"
position = [0.0, 70.0, 330.0]
radius = 6.0
length = 40.0
rpy_deg = [90.0, 0.0, 0.0]

[[obstacle]]
type = "mesh"
file = "phantom.stl"
position = [100.0, -40.0, 300.0]
"""
(folder / "shapes.toml").write_text(scene_toml)
scene = tp.load_scene(folder / "shapes.toml")
for k, ob in enumerate(scene.obstacles):
    print(k, type(ob).__name__, "bounds (mm):", ob.bounds.round(1).tolist())

# %%
# Clearance of a configuration
# ----------------------------
# :meth:`~tdcr_planner.Scene.clearance_of` gives the gap to each obstacle (mm) and the backbone
# point nearest it; :meth:`~tdcr_planner.Scene.collision_free` whether the scene's clearance
# (2 mm here) holds to all of them.
robot = tp.load_robot()
q = np.array([0.7, 0.5, 0.4, -0.3, 30.0])
c = scene.clearance_of(robot, q)
for k, gap in enumerate(c.per_obstacle):
    print(f"obstacle {k} ({type(scene.obstacles[k]).__name__}): gap {gap:.1f} mm")
print("keeps the clearance:", bool(scene.collision_free(robot, q)))

fig, ax = new_axes((7, 7))
draw_obstacles(ax, scene.obstacles)
draw_robot(ax, robot, q, label="q")
ax.scatter(*c.closest_point.T, color="k", s=10, label="nearest backbone points")
set_equal_aspect(ax, np.concatenate([obstacle_extent(scene.obstacles), robot.backbone(q),
                                     [[0.0, 0.0, robot.base_length]]]))
label_axes_mm(ax)
ax.legend(loc="upper left", fontsize=8)
ax.set_title("A sphere, a box, a cylinder, a capsule and a mesh")
plt.show()
