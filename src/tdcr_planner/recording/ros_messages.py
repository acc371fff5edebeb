"""ROS 2 message definitions (``ros2msg``) of the channels a run is recorded and served on.

An MCAP file of the ``ros2`` profile carries, per channel, the full definition of its type: the
type's own fields, then each type it uses after a ``MSG: pkg/Type`` separator (what ``ros2 bag``
writes, and what the ``mcap`` ROS 2 reader and ``rosbags`` parse). The texts below are the
fields of the upstream definitions (``builtin_interfaces``, ``std_msgs``, ``geometry_msgs``,
``sensor_msgs``, and ``foxglove_msgs`` 3.x of foxglove/schemas), comments left out; the
clearance message is tdcr-planner's own (``tdcr_planner_msgs/msg/Clearance``).
"""

from __future__ import annotations

import re
from functools import cache

from mcap_ros2._dynamic import EncoderFunction, serialize_dynamic

__all__ = ["CLEARANCE", "JOINT_STATE", "POSE_STAMPED", "SCENE_UPDATE", "definition", "encoder"]

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
SCENE_UPDATE = "foxglove_msgs/msg/SceneUpdate"
CLEARANCE = "tdcr_planner_msgs/msg/Clearance"

_FIELDS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "sensor_msgs/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
                              "float64[] velocity\nfloat64[] effort",
    "foxglove_msgs/Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a",
    "foxglove_msgs/KeyValuePair": "string key\nstring value",
    "foxglove_msgs/ArrowPrimitive": "geometry_msgs/Pose pose\nfloat64 shaft_length\nfloat64 shaft_diameter\n"
                                    "float64 head_length\nfloat64 head_diameter\nfoxglove_msgs/Color color",
    "foxglove_msgs/CubePrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\n"
                                   "foxglove_msgs/Color color",
    "foxglove_msgs/SpherePrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\n"
                                     "foxglove_msgs/Color color",
    "foxglove_msgs/CylinderPrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 size\n"
                                       "float64 bottom_scale\nfloat64 top_scale\nfoxglove_msgs/Color color",
    "foxglove_msgs/LinePrimitive": "uint8 LINE_STRIP=0\nuint8 LINE_LOOP=1\nuint8 LINE_LIST=2\nuint8 type\n"
                                   "geometry_msgs/Pose pose\nfloat64 thickness\nbool scale_invariant\n"
                                   "geometry_msgs/Point[] points\nfoxglove_msgs/Color color\n"
                                   "foxglove_msgs/Color[] colors\nuint32[] indices",
    "foxglove_msgs/TriangleListPrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Point[] points\n"
                                           "foxglove_msgs/Color color\nfoxglove_msgs/Color[] colors\n"
                                           "uint32[] indices",
    "foxglove_msgs/TextPrimitive": "geometry_msgs/Pose pose\nbool billboard\nfloat64 font_size\n"
                                   "bool scale_invariant\nfoxglove_msgs/Color color\nstring text",
    "foxglove_msgs/ModelPrimitive": "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\n"
                                    "foxglove_msgs/Color color\nbool override_color\nstring url\n"
                                    "string media_type\nuint8[] data",
    "foxglove_msgs/SceneEntity": "builtin_interfaces/Time timestamp\nstring frame_id\nstring id\n"
                                 "builtin_interfaces/Duration lifetime\nbool frame_locked\n"
                                 "foxglove_msgs/KeyValuePair[] metadata\n"
                                 "foxglove_msgs/ArrowPrimitive[] arrows\n"
                                 "foxglove_msgs/CubePrimitive[] cubes\n"
                                 "foxglove_msgs/SpherePrimitive[] spheres\n"
                                 "foxglove_msgs/CylinderPrimitive[] cylinders\n"
                                 "foxglove_msgs/LinePrimitive[] lines\n"
                                 "foxglove_msgs/TriangleListPrimitive[] triangles\n"
                                 "foxglove_msgs/TextPrimitive[] texts\nfoxglove_msgs/ModelPrimitive[] models",
    "foxglove_msgs/SceneEntityDeletion": "builtin_interfaces/Time timestamp\n"
                                         "uint8 MATCHING_ID=0\nuint8 ALL=1\nuint8 type\nstring id",
    "foxglove_msgs/SceneUpdate": "foxglove_msgs/SceneEntityDeletion[] deletions\n"
                                 "foxglove_msgs/SceneEntity[] entities",
    # Gaps in mm (the run log's unit); NaN where a value is not known (no true body on a real robot).
    "tdcr_planner_msgs/Clearance": "std_msgs/Header header\nfloat64 required_mm\nfloat64 estimated_min_mm\n"
                                   "float64 true_min_mm\nfloat64[] estimated_gaps_mm\nfloat64[] true_gaps_mm",
}
_SEPARATOR = "=" * 80


def _short(name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg/Type`` (how definitions name the types they use)."""
    return name.replace("/msg/", "/")


def _used(short: str) -> list[str]:
    """The message types ``short`` uses, depth first, each once."""
    out: list[str] = []
    for line in _FIELDS[short].splitlines():
        base = re.sub(r"\[\d*\]$", "", line.split()[0])
        if "/" in base:
            for t in [base, *_used(base)]:
                if t not in out:
                    out.append(t)
    return out


@cache
def definition(name: str) -> str:
    """The full ``ros2msg`` definition of ``name`` (``pkg/msg/Type``), its used types appended."""
    short = _short(name)
    parts = [_FIELDS[short]] + [f"{_SEPARATOR}\nMSG: {t}\n{_FIELDS[t]}" for t in _used(short)]
    return "\n".join(parts)


@cache
def encoder(name: str) -> EncoderFunction:
    """CDR encoder of ``name`` (mcap-ros2-support's): message as nested dicts and lists -> bytes."""
    return serialize_dynamic(name, definition(name))[name]
