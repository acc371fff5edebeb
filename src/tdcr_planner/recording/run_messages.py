"""The ROS 2 messages of one control cycle, built from its run-log row.

One row (:func:`tdcr_planner.io.runlog.log_row` while the loop runs, or a row of a CSV run log
read back) becomes the messages of the channels in :data:`CHANNELS`, each stamped with the
cycle's time ``t`` of the run. Built from the row, not from the loop's objects, so a recording
made live and one converted from the CSV afterwards hold the same values.

Units: actuation (``JointState.position``) and gaps in mm, as in the run log; poses and the 3D
scene in metres, the ROS convention (REP 103) that Foxglove's 3D panel draws in. Missing values
(an empty CSV field: no tracker sample, no true body on a real robot) are NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.runlog import ACTUATION_COLUMNS, BODY_POINTS
from ..model.robot import Robot
from ..world.obstacles import Box, Cylinder, Obstacle, Sphere
from ..world.scene import Scene
from .ros_messages import CLEARANCE, JOINT_STATE, POSE_STAMPED, SCENE_UPDATE

__all__ = ["CHANNELS", "FRAME", "Message", "RunMessages"]

#: Topic -> ROS 2 message type of every channel a run is recorded and served on.
CHANNELS = {
    "/tdcr/actuation/command": JOINT_STATE, "/tdcr/actuation/sent": JOINT_STATE,
    "/tdcr/actuation/measured": JOINT_STATE, "/tdcr/tip": POSE_STAMPED,
    "/tdcr/tip/estimated": POSE_STAMPED, "/tdcr/scene": SCENE_UPDATE, "/tdcr/clearance": CLEARANCE,
}
#: The frame every pose and entity is given in: the scene's (the robot's base frame).
FRAME = "world"
_M_PER_MM = 1e-3
_PLANNED_POINTS_PER_SEGMENT = (BODY_POINTS - 1) // 2
# Run-log column prefix of each actuation topic's values (measured: the bare encoder columns).
_ACTUATION = {"/tdcr/actuation/command": "cmd_", "/tdcr/actuation/sent": "sent_",
              "/tdcr/actuation/measured": ""}
_BODY_COLORS = {"planned": (0.55, 0.55, 0.55, 0.8), "estimated": (0.1, 0.45, 0.9, 1.0),
                "true": (0.1, 0.7, 0.2, 1.0)}
_OBSTACLE_COLOR = {"r": 0.85, "g": 0.2, "b": 0.15, "a": 0.6}


@dataclass(frozen=True)
class Message:
    """One message: its topic, its time (ns from the start of the run) and its fields (dicts, lists)."""

    topic: str
    log_time_ns: int
    fields: Mapping


def _value(row: Mapping, key: str) -> float:
    """The row's number under ``key``; NaN when empty or absent."""
    v = row.get(key)
    return math.nan if v is None or v == "" else float(v)


def _stamp(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _point(p: np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _pose(position: np.ndarray, xyzw: np.ndarray) -> dict:
    x, y, z, w = (float(v) for v in xyzw)
    return {"position": _point(position), "orientation": {"x": x, "y": y, "z": z, "w": w}}


def _z_to(d: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of the shortest rotation taking the z axis to direction ``d`` (3,)."""
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0.0:
        return np.full(4, np.nan)
    d = d / n
    q = np.array([-d[1], d[0], 0.0, 1.0 + d[2]])
    return np.array([1.0, 0.0, 0.0, 0.0]) if q @ q < 1e-18 else q / np.linalg.norm(q)


def _xyz(row: Mapping, prefix: str) -> np.ndarray:
    return np.array([_value(row, f"{prefix}_{c}") for c in "xyz"])


class RunMessages:
    """Turns the rows of one run into its messages.

    Parameters
    ----------
    robot : Robot
        For the planned body (the backbone of the row's reference actuation ``ref_*``).
    scene : Scene
        Its obstacles are drawn in their shapes; its clearance is the required one. A row that
        holds an obstacle's tracked position (``obs_j_x..z``, a run among moving obstacles) draws
        that obstacle there, every cycle.
    period : float
        Control period, s: the still obstacles are sent again every ``refresh_s`` of run time (a
        viewer that joins late, or seeks in a recording, sees them), the bodies every cycle.
    refresh_s : float
    """

    def __init__(self, robot: Robot, scene: Scene, period: float, refresh_s: float = 1.0) -> None:
        self.robot = robot
        self.scene = scene
        self.every = max(1, round(refresh_s / period))
        self._obstacles = [_obstacle_entity(j, o) for j, o in enumerate(scene.obstacles)]
        # MCAP and ROS times cannot be negative, and a run's pre-flight rows are (t < 0 while it
        # holds at the start): times count from the first row when it is before 0.
        self._t0: float | None = None

    def messages(self, row: Mapping) -> list[Message]:
        """The messages of one cycle's row (column -> value: numbers, or strings as read from CSV)."""
        if self._t0 is None:
            self._t0 = min(0.0, _value(row, "t"))
        t = _value(row, "t") - self._t0
        ns, stamp = round(t * 1e9), _stamp(t)
        header = {"stamp": stamp, "frame_id": FRAME}
        out = [Message(topic, ns, {"header": header, "name": list(ACTUATION_COLUMNS),
                                   "position": [_value(row, p + a) for a in ACTUATION_COLUMNS]})
               for topic, p in _ACTUATION.items()]
        tip = _xyz(row, "tip") * _M_PER_MM
        out.append(Message("/tdcr/tip", ns, {"header": header, "pose": _pose(tip, _z_to(_xyz(row, "dir")))}))
        est = self._body(row, "est_body")
        est_tip = _xyz(row, "est_tip") * _M_PER_MM
        out.append(Message("/tdcr/tip/estimated", ns,
                           {"header": header, "pose": _pose(est_tip, _z_to(est[-1] - est[-2]))}))
        out.append(Message("/tdcr/scene", ns, {"deletions": [], "entities": self._entities(row, stamp)}))
        n = self.scene.n_obstacles
        out.append(Message("/tdcr/clearance", ns, {
            "header": header, "required_mm": float(self.scene.clearance),
            "estimated_min_mm": _value(row, "est_min_clearance_mm"),
            "true_min_mm": _value(row, "true_min_clearance_mm"),
            "estimated_gaps_mm": [_value(row, f"est_gap_{j}") for j in range(n)],
            "true_gaps_mm": [_value(row, f"true_gap_{j}") for j in range(n)]}))
        return out

    def _body(self, row: Mapping, prefix: str) -> np.ndarray:
        """The body points ``prefix_i_x..z`` the row has (BODY_POINTS in a run log), (n, 3), m;
        two NaN points when it has none."""
        n = 0
        while f"{prefix}_{n}_x" in row:
            n += 1
        return np.array([_xyz(row, f"{prefix}_{i}") for i in range(max(n, 2))]) * _M_PER_MM

    def _entities(self, row: Mapping, stamp: dict[str, int]) -> list[dict]:
        ref = np.array([_value(row, "ref_" + a) for a in ACTUATION_COLUMNS])
        bodies = {"estimated": self._body(row, "est_body"), "true": self._body(row, "true_body")}
        if np.all(np.isfinite(ref)):
            # As many points as the logged bodies: the recording's size is mostly these lines.
            q = self.robot.to_configuration(ref)
            bodies["planned"] = self.robot.backbone(q, _PLANNED_POINTS_PER_SEGMENT) * _M_PER_MM
        width = self.robot.outer_diameter * _M_PER_MM
        entities = [_entity(f"body/{name}", stamp, lines=[{
            "type": 0, "pose": _pose(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])), "thickness": width,
            "scale_invariant": False, "points": [_point(p) for p in pts],
            "color": dict(zip("rgba", _BODY_COLORS[name], strict=True))}])
            for name, pts in bodies.items() if np.all(np.isfinite(pts))]
        tracked = {j: _xyz(row, f"obs_{j}") for j in range(self.scene.n_obstacles) if f"obs_{j}_x" in row}
        # Only the obstacles that are not where the scene has them (a still one's log repeats it).
        tracked = {j: p for j, p in tracked.items() if np.all(np.isfinite(p))
                   and not np.allclose(p, self.scene.obstacles[j].position, rtol=0.0, atol=1e-9)}
        if round(_value(row, "cycle")) % self.every == 0:
            entities += [{**e, "timestamp": stamp} for j, e in enumerate(self._obstacles) if j not in tracked]
        entities += [{**_obstacle_entity(j, self.scene.obstacles[j].placed(p)), "timestamp": stamp}
                     for j, p in tracked.items()]
        return entities


def _entity(entity_id: str, stamp: dict[str, int], **primitives: list[dict]) -> dict:
    """A SceneEntity in :data:`FRAME` that stays until replaced (lifetime 0)."""
    return {"timestamp": stamp, "frame_id": FRAME, "id": entity_id, "lifetime": {"sec": 0, "nanosec": 0},
            "frame_locked": True, "metadata": [], **primitives}


def _obstacle_entity(j: int, obstacle: Obstacle) -> dict:
    """Obstacle ``j`` in its own shape: a primitive of Foxglove's for spheres, boxes and cylinders,
    its triangle mesh (:meth:`Obstacle.local_surface`) for every other shape."""
    pose = _pose(obstacle.position * _M_PER_MM, Rotation.from_matrix(obstacle.rotation).as_quat())
    color, name, stamp = _OBSTACLE_COLOR, f"obstacle/{j}", {"sec": 0, "nanosec": 0}
    if isinstance(obstacle, Sphere):
        size = np.full(3, 2.0 * obstacle.radius * _M_PER_MM)
        return _entity(name, stamp, spheres=[{"pose": pose, "size": _point(size), "color": color}])
    if isinstance(obstacle, Box):
        size = obstacle.size * _M_PER_MM
        return _entity(name, stamp, cubes=[{"pose": pose, "size": _point(size), "color": color}])
    if isinstance(obstacle, Cylinder):
        size = np.array([2 * obstacle.radius, 2 * obstacle.radius, obstacle.length]) * _M_PER_MM
        return _entity(name, stamp, cylinders=[{"pose": pose, "size": _point(size), "bottom_scale": 1.0,
                                                "top_scale": 1.0, "color": color}])
    mesh = obstacle.local_surface()
    return _entity(name, stamp, triangles=[{
        "pose": pose, "points": [_point(v) for v in np.asarray(mesh.vertices) * _M_PER_MM], "color": color,
        "colors": [], "indices": np.asarray(mesh.faces, dtype=np.int64).ravel().tolist()}])
