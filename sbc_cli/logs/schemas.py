"""Message types of flight logs: the JSON schemas, the ROS 2 definitions, and which types
each role (pose, command, gate, truth) accepts. See ``docs/log-format.md``."""

from __future__ import annotations

import json
import re
from functools import cache
from importlib import resources

from ..errors import InputError

__all__ = [
    "BOUNDS_METADATA",
    "JSON_SCHEMAS",
    "ROLE_TYPES",
    "ROS2_MSGDEFS",
    "canonical_type",
    "command_frame",
    "gate_frame",
    "load_schema",
    "schema_bytes",
]

#: JSON schema names this package writes; the texts are files in ``sbc_cli/data/``.
JSON_SCHEMAS = (
    "foxglove.PoseInFrame",
    "foxglove.FrameTransform",
    "foxglove.SceneUpdate",
    "sbc.VelocityCommand",
    "sbc.GateEstimate",
    "sbc.GateTruth",
    "sbc.FilterDiagnostics",
)


@cache
def schema_bytes(name: str) -> bytes:
    """The text of JSON schema ``name``, minified (the summary section repeats schemas
    uncompressed, and SceneUpdate is ~50 kB pretty-printed)."""
    if name not in JSON_SCHEMAS:
        raise InputError(f"no JSON schema named {name!r}")
    text = resources.files("sbc_cli.data").joinpath(f"{name}.json").read_bytes()
    return json.dumps(json.loads(text), separators=(",", ":")).encode()


def load_schema(name: str) -> dict:
    """Return the JSON schema ``name`` (one of :data:`JSON_SCHEMAS`) as a dict."""
    return json.loads(schema_bytes(name))


_SEP = "=" * 80
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
_VEC3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_TWIST = "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"


def _msgdef(top: str, *deps: str) -> str:
    return top + "".join(f"{_SEP}\n{d}" for d in deps)


#: ROS 2 message definitions (field layouts of ros2/common_interfaces, comments dropped).
ROS2_MSGDEFS = {
    "geometry_msgs/msg/PoseStamped": _msgdef(
        "std_msgs/Header header\nPose pose\n", _HEADER, _TIME, _POSE, _POINT, _QUAT
    ),
    "geometry_msgs/msg/TwistStamped": _msgdef("std_msgs/Header header\nTwist twist\n", _HEADER, _TIME, _TWIST, _VEC3),
    "nav_msgs/msg/Odometry": _msgdef(
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
        _HEADER,
        _TIME,
        "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n",
        _POSE,
        _POINT,
        _QUAT,
        "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n",
        _TWIST,
        _VEC3,
    ),
}

#: role -> message encoding -> the (canonical) type names read for it
ROLE_TYPES = {
    "pose": {"json": ("foxglove.PoseInFrame",), "cdr": ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")},
    "command": {"json": ("sbc.VelocityCommand",), "cdr": ("geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry")},
    "gate": {"json": ("sbc.GateEstimate",), "cdr": ("geometry_msgs/msg/PoseStamped",)},
    "truth": {"json": ("sbc.GateTruth",), "cdr": ("geometry_msgs/msg/PoseStamped",)},
}

#: MCAP metadata record with the gate-estimate error bounds of a ROS 2 log
BOUNDS_METADATA = "sbc.gate_error_bounds"

# ROS 2 frame names accepted for the command frame
_WORLD_FRAMES = {"world", "map", "odom"}
_BODY_FRAMES = {"body", "base_link", "drone"}
_GATE_FRAME_RE = re.compile(r"^(world|drone)/gate_(\d{1,18})$")  # an id that fits int64 (the reader bounds it)


def canonical_type(name: str) -> str:
    """The ROS 2 name of a type: ROS 1 style names ("geometry_msgs/PoseStamped") mean the same."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and "." not in name else name


def command_frame(name: str, where: str) -> str:
    """``"world"`` or ``"body"`` for a ROS 2 frame name; ValueError (naming ``where``) otherwise."""
    if name in _WORLD_FRAMES:
        return "world"
    if name in _BODY_FRAMES:
        return "body"
    raise ValueError(
        f"{where}: command frame {name!r} is neither a world frame "
        f"({', '.join(sorted(_WORLD_FRAMES))}) nor a body frame ({', '.join(sorted(_BODY_FRAMES))})"
    )


def gate_frame(frame_id: str) -> tuple[str, int] | None:
    """(frame, gate id) of a ROS 2 gate frame name ``"drone/gate_3"``, or None."""
    match = _GATE_FRAME_RE.match(frame_id)
    return (match.group(1), int(match.group(2))) if match else None
