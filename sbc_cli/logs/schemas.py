"""Message types of flight logs: the JSON schemas, the ROS 2 definitions, and which types
each role (pose, command, gate, truth) accepts. See ``docs/log-format.md``."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from functools import cache
from importlib import resources

from ..errors import InputError

__all__ = [
    "BOUNDS_METADATA",
    "TopicProblem",
    "JSON_SCHEMAS",
    "ROLE_TYPES",
    "ROS2_MSGDEFS",
    "OUTPUT_MSGDEFS",
    "PX4_TYPES",
    "ROS_BODY_FRAME",
    "ROS_WORLD_FRAME",
    "canonical_type",
    "command_frame",
    "gate_frame",
    "gate_frame_name",
    "gate_pose_frame",
    "gate_topic_id",
    "mavros_command_frame",
    "matches_gate_topic",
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
    "geometry_msgs/msg/Twist": _msgdef("Vector3 linear\nVector3 angular\n", _VEC3),
    "geometry_msgs/msg/PoseArray": _msgdef(
        "std_msgs/Header header\nPose[] poses\n", _HEADER, _TIME, _POSE, _POINT, _QUAT
    ),
    # px4_msgs (PX4/px4_msgs, release 1.15 and later, MESSAGE_VERSION 0), comments dropped
    "px4_msgs/msg/TrajectorySetpoint": (
        "uint32 MESSAGE_VERSION = 0\nuint64 timestamp\nfloat32[3] position\nfloat32[3] velocity\n"
        "float32[3] acceleration\nfloat32[3] jerk\nfloat32 yaw\nfloat32 yawspeed\n"
    ),
    "px4_msgs/msg/VehicleOdometry": (
        "uint32 MESSAGE_VERSION = 0\nuint64 timestamp\nuint64 timestamp_sample\n"
        "uint8 pose_frame\nuint8 POSE_FRAME_UNKNOWN = 0\nuint8 POSE_FRAME_NED = 1\nuint8 POSE_FRAME_FRD = 2\n"
        "float32[3] position\nfloat32[4] q\n"
        "uint8 velocity_frame\nuint8 VELOCITY_FRAME_UNKNOWN = 0\nuint8 VELOCITY_FRAME_NED = 1\n"
        "uint8 VELOCITY_FRAME_FRD = 2\nuint8 VELOCITY_FRAME_BODY_FRD = 3\n"
        "float32[3] velocity\nfloat32[3] angular_velocity\n"
        "float32[3] position_variance\nfloat32[3] orientation_variance\nfloat32[3] velocity_variance\n"
        "uint8 reset_counter\nint8 quality\n"
    ),
    "tf2_msgs/msg/TFMessage": _msgdef(
        "geometry_msgs/TransformStamped[] transforms\n",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\nTransform transform\n",
        _HEADER,
        _TIME,
        "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n",
        _VEC3,
        _QUAT,
    ),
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

# the filter's outputs in ROS 2 logs: rosbag2 plays a file only when every topic is CDR
_MARKER = (
    "MSG: visualization_msgs/Marker\n"
    "int32 ARROW=0\nint32 ADD=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
    "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
    "builtin_interfaces/Duration lifetime\nbool frame_locked\n"
    "geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\n"
    "string texture_resource\nsensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\n"
    "string text\nstring mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n"
)
#: the ROS 2 definitions of the filter's outputs (written, never read as a role)
OUTPUT_MSGDEFS = {}
OUTPUT_MSGDEFS["sbc_msgs/msg/FilterDiagnostics"] = (
    "# What the safety filter did at one step (sbc, docs/log-format.md); NaN: unknown\n"
    "builtin_interfaces/Time stamp\nint32 gate_id\nfloat64 d_m\nfloat64 h\nfloat64 margin\n"
    "bool modified\nbool feasible\nstring status\n" + _SEP + "\n" + _TIME
)
# visualization_msgs as of ROS 2 Iron and later (Jazzy, the LTS; Humble's Marker lacks the texture and mesh_file fields)
OUTPUT_MSGDEFS["visualization_msgs/msg/MarkerArray"] = _msgdef(
    "Marker[] markers\n",
    _MARKER,
    _HEADER,
    _TIME,
    _POSE,
    _POINT,
    _QUAT,
    _VEC3,
    "MSG: std_msgs/ColorRGBA\nfloat32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n",
    "MSG: sensor_msgs/CompressedImage\nstd_msgs/Header header\nstring format\nuint8[] data\n",
    "MSG: visualization_msgs/UVCoordinate\nfloat32 u\nfloat32 v\n",
    "MSG: visualization_msgs/MeshFile\nstring filename\nuint8[] data\n",
)

#: the px4_msgs types read (NED world, FRD body; converted to ENU / FLU by :mod:`sbc_cli.frames`)
PX4_TYPES = ("px4_msgs/msg/TrajectorySetpoint", "px4_msgs/msg/VehicleOdometry")

#: role -> message encoding -> the (canonical) type names read for it
ROLE_TYPES = {
    "pose": {
        "json": ("foxglove.PoseInFrame",),
        "cdr": ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "px4_msgs/msg/VehicleOdometry"),
    },
    "command": {
        "json": ("sbc.VelocityCommand",),
        "cdr": (
            "geometry_msgs/msg/TwistStamped",
            "geometry_msgs/msg/Twist",
            "nav_msgs/msg/Odometry",
            "px4_msgs/msg/TrajectorySetpoint",
        ),
    },
    "gate": {"json": ("sbc.GateEstimate",), "cdr": ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseArray")},
    "truth": {"json": ("sbc.GateTruth",), "cdr": ("geometry_msgs/msg/PoseStamped",)},
}

#: MCAP metadata record with the gate-estimate error bounds of a ROS 2 log
BOUNDS_METADATA = "sbc.gate_error_bounds"

#: the frames sbc's ROS 2 writer expresses data in (REP 103/105): the ENU world and the FLU body
ROS_WORLD_FRAME = "world"
ROS_BODY_FRAME = "base_link"

# ROS 2 frame names: world frames (REP 105), and the drone's body frame
_WORLD_FRAMES = {"world", "map"}
_BODY_FRAMES = {"body", "base_link", "drone"}
# commands also accept odom as a world frame (sbc always did: the drift of odom is small at a command's scale)
_COMMAND_WORLD_FRAMES = _WORLD_FRAMES | {"odom"}
_GATE_FRAME_RE = re.compile(r"^(world|drone)/gate_(\d{1,18})$")  # an id that fits int64 (the reader bounds it)
# mavros' setpoint_velocity plugin: the velocity is in the ENU local frame whatever header.frame_id
# says (its mav_frame parameter, default LOCAL_NED, which mavros converts from ENU)
_MAVROS_TOPIC_RE = re.compile(r"(^|/)setpoint_velocity/cmd_vel(_unstamped)?$")
_TRAILING_INT_RE = re.compile(r"(?<!\d)(\d{1,18})$")  # a whole trailing integer that fits int64 (the reader bounds it)


class TopicProblem(ValueError):
    """A problem of a whole topic, not of one message (a frame no reader knows, a topic without a
    gate id): :func:`read_log` raises it as a LogError naming the topic instead of skipping messages."""


def canonical_type(name: str) -> str:
    """The ROS 2 name of a type: ROS 1 style names ("geometry_msgs/PoseStamped") mean the same."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and "." not in name else name


def command_frame(name: str, where: str) -> str:
    """``"world"`` or ``"body"`` for a ROS 2 frame name; ValueError (naming ``where``) otherwise."""
    if name in _COMMAND_WORLD_FRAMES:
        return "world"
    if name in _BODY_FRAMES:
        return "body"
    raise TopicProblem(
        f"{where}: command frame {name!r} is neither a world frame "
        f"({', '.join(sorted(_COMMAND_WORLD_FRAMES))}) nor a body frame ({', '.join(sorted(_BODY_FRAMES))}); "
        "give cmd_frame, or read the TF tree"
    )


def gate_pose_frame(name: str, where: str) -> str:
    """``"world"`` or ``"drone"`` for the ``header.frame_id`` of a standard gate pose; ValueError otherwise.

    ``world`` / ``map``: the world frame; the drone's body frame (``base_link``, ``body``, ``drone``):
    relative to the drone. Any other frame needs the TF tree.
    """
    if name in _WORLD_FRAMES:
        return "world"
    if name in _BODY_FRAMES:
        return "drone"
    raise TopicProblem(
        f"{where}: frame_id {name!r} is neither a world frame ({', '.join(sorted(_WORLD_FRAMES))}) "
        f"nor the drone's body frame ({', '.join(sorted(_BODY_FRAMES))}); give world_frame, or read the TF tree"
    )


def mavros_command_frame(topic: str) -> str | None:
    """``"world"`` for mavros' velocity setpoint topics (``.../setpoint_velocity/cmd_vel`` and
    ``cmd_vel_unstamped``: ENU, whatever their frame_id), None for other topics."""
    return "world" if _MAVROS_TOPIC_RE.search(topic) else None


def _glob_regex(pattern: str) -> re.Pattern:
    # '*' matches within one path segment and is captured (the gate id is read from it); '?' one character
    parts = []
    for c in pattern:
        parts.append("([^/]*)" if c == "*" else "[^/]" if c == "?" else re.escape(c))
    return re.compile("^" + "".join(parts) + "$")


def matches_gate_topic(patterns: Iterable[str], topic: str) -> str | None:
    """The first of ``patterns`` (topics or globs: ``*`` within a path segment, ``?``) that
    matches ``topic``, or None."""
    for pattern in patterns:
        if pattern == topic or _glob_regex(pattern).match(topic):
            return pattern
    return None


def gate_topic_id(pattern: str, topic: str) -> int:
    """The gate id a per-gate topic carries: the trailing integer of the path segment the
    glob's first ``*`` matched (``/gates/*/pose``, ``/gates/gate_3/pose`` -> 3); for a topic given
    without a glob, of its last segment that ends in one. ValueError naming the topic otherwise."""
    match = _glob_regex(pattern).match(topic)
    if match is not None and match.groups():
        found = _TRAILING_INT_RE.search(match.group(1))
        where = f"the part {match.group(1)!r} that {pattern!r} matches"
    else:
        segments = [seg for seg in topic.split("/") if _TRAILING_INT_RE.search(seg)]
        found = _TRAILING_INT_RE.search(segments[-1]) if segments else None
        where = "any path segment"
    if found is None:
        raise ValueError(f"topic {topic}: no gate id (a trailing integer) in {where}")
    return int(found.group(1))


def gate_frame_name(gate_id: int) -> str:
    """The name sbc's ROS 2 writer gives gate ``gate_id``: its TF frame and its topic's last segment (``gate_3``).

    InputError for an id that is not a whole number >= 0 (``gate_-1`` would read back as gate 1).
    """
    try:
        gid = int(gate_id)
        whole = gid >= 0 and gid == gate_id
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole:
        raise InputError(f"gate id {gate_id!r} is not a whole number >= 0 (a ROS 2 gate's name)", parameter="gate_id")
    return f"gate_{gid}"


def gate_frame(frame_id: str) -> tuple[str, int] | None:
    """(frame, gate id) of the ``header.frame_id`` ``"drone/gate_3"`` of old sbc ROS 2 logs (their own
    convention, still read; sbc now writes the id in the topic or the TF ``child_frame_id``), or None."""
    match = _GATE_FRAME_RE.match(frame_id)
    return (match.group(1), int(match.group(2))) if match else None
