"""The reference reader of one message: its decoded payload to a row of numbers.

A payload is what :func:`json.loads` gives (a dict) or mcap_ros2's decoder (a message
object). Each function returns the row (and the frame, for roles that have one) or raises
ValueError, KeyError, TypeError, AttributeError or OverflowError naming what is wrong;
:mod:`.columns` must give exactly these rows for the messages it accepts.

Row layouts (:data:`ROW_WIDTH` numbers, float64):

* pose: x, y, z, qx, qy, qz, qw (ENU world, FLU body -> world)
* command: vx, vy, vz (in the frame returned beside it, ``"world"`` ENU or ``"body"`` FLU)
* gate: gate id, x, y, z, qx, qy, qz, qw, bound x, bound y, bound z, bound yaw (NaN: unknown)
* truth: gate id, x, y, z, qx, qy, qz, qw (several rows per message)

px4_msgs messages are NED / FRD and are converted here (:mod:`sbc_cli.frames`): a
``VehicleOdometry`` pose to ENU / FLU, a ``TrajectorySetpoint`` velocity to ENU.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..frames import enu_from_ned_vectors, quaternion_wxyz_enu_flu_from_ned_frd, quaternion_xyzw_from_wxyz
from .schemas import TopicProblem, command_frame, gate_frame, gate_pose_frame

__all__ = [
    "MULTI_ROW_TYPES",
    "ROW_WIDTH",
    "command_row",
    "field_path",
    "frame_id_of",
    "gate_row",
    "gate_rows",
    "pose_row",
    "stamp_ns",
    "truth_rows",
]

ROW_WIDTH = {"pose": 7, "command": 3, "gate": 12, "truth": 8}
#: types with several rows per message (one per gate)
MULTI_ROW_TYPES = frozenset({"sbc.GateTruth", "geometry_msgs/msg/PoseArray"})
_NS = 1_000_000_000
# px4 VehicleOdometry.pose_frame values read: NED, and FRD world (NED with an arbitrary heading)
_PX4_POSE_FRAMES = {1: "NED", 2: "FRD"}


def _f(value) -> float:
    # JSON writers disagree on non-finite numbers: NaN tokens, strings or null
    return math.nan if value is None else float(value)


def _get(obj, name: str):
    if isinstance(obj, Mapping):
        return obj[name]
    return getattr(obj, name)


def _xyz(obj) -> tuple[float, float, float]:
    return (_f(_get(obj, "x")), _f(_get(obj, "y")), _f(_get(obj, "z")))


def _xyzw(obj) -> tuple[float, float, float, float]:
    return (_f(_get(obj, "x")), _f(_get(obj, "y")), _f(_get(obj, "z")), _f(_get(obj, "w")))


def _array(obj, size: int, name: str) -> tuple[float, ...]:
    values = tuple(_f(v) for v in obj)
    if len(values) != size:
        raise ValueError(f"{name} has {len(values)} numbers, not {size}")
    return values


def px4_pose(position_ned, q_ned_frd_wxyz) -> tuple:
    """The pose row (ENU position, FLU -> ENU xyzw quaternion) of a PX4 position (3,) and q (4,)."""
    position = enu_from_ned_vectors(np.asarray(position_ned, dtype=float))
    q = quaternion_xyzw_from_wxyz(quaternion_wxyz_enu_flu_from_ned_frd(np.asarray(q_ned_frd_wxyz, dtype=float)))
    return (*position.tolist(), *q.tolist())


def pose_row(schema: str, p) -> tuple[tuple, None]:
    """(row, None): the pose of a ``foxglove.PoseInFrame``, ``PoseStamped``, ``Odometry`` or px4 ``VehicleOdometry``."""
    if schema == "foxglove.PoseInFrame":
        return (*_xyz(p["pose"]["position"]), *_xyzw(p["pose"]["orientation"])), None
    if schema == "px4_msgs/msg/VehicleOdometry":
        if int(p.pose_frame) not in _PX4_POSE_FRAMES:
            raise ValueError(f"pose_frame {int(p.pose_frame)} is neither NED (1) nor FRD (2)")
        return px4_pose(_array(p.position, 3, "position"), _array(p.q, 4, "q")), None
    if schema == "nav_msgs/msg/Odometry":
        p = p.pose
    return (*_xyz(p.pose.position), *_xyzw(p.pose.orientation)), None


def field_path(path: str) -> tuple[str | int, ...]:
    """A dotted message path (``twist.linear``, ``velocity``, ``poses.0.position``) as keys and indexes."""
    parts = path.split(".")
    if not path or any(not part for part in parts):
        raise ValueError(f"field path {path!r} is not dotted names")
    return tuple(int(part) if part.isdigit() else part for part in parts)


def _field(p, path: tuple) -> object:
    for key in path:
        if isinstance(key, int):
            p = p[key]
        elif isinstance(p, Mapping):
            p = p[key]
        else:
            p = getattr(p, key)
    return p


def _vector3(value, name: str) -> tuple[float, float, float]:
    """A 3-vector: an object with x, y, z or a sequence of 3 numbers."""
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes)):
        return _array(value, 3, name)  # type: ignore[return-value]
    try:
        return _xyz(value)
    except (KeyError, AttributeError, TypeError):
        raise ValueError(f"field {name!r} is not a 3-vector (an object with x, y, z or 3 numbers)") from None


def _frame_id(p) -> str | None:
    """``header.frame_id`` (or a top-level ``frame_id``) of a message, None if it has none."""
    for path in (("header", "frame_id"), ("frame_id",)):
        try:
            value = _field(p, path)
        except (KeyError, AttributeError, TypeError, IndexError):
            continue
        if isinstance(value, str):
            return value
    return None


def command_row(
    schema: str, p, *, frame: str | None = None, topic_frame: str | None = None, field: tuple | None = None
) -> tuple[tuple, str]:
    """(row, frame ``"world"`` or ``"body"``) of a velocity command.

    ``frame``: the frame given by the user (cmd_frame), over the message's own; ``topic_frame``:
    the frame the topic implies (mavros: ``"world"``); ``field``: a :func:`field_path` to read
    the velocity from (any type; then the frame is the message's frame_id, or ``frame``).
    A ``TrajectorySetpoint`` (and any px4_msgs field) is NED: converted to ENU, world.
    """
    if field is not None:
        name = ".".join(map(str, field))
        try:
            value = _field(p, field)
        except (KeyError, AttributeError, IndexError, TypeError):
            raise ValueError(f"no field {name!r}") from None
        v = _vector3(value, name)
        if schema.startswith("px4_msgs/"):
            return tuple(enu_from_ned_vectors(np.asarray(v)).tolist()), _px4_frame(frame)
        if frame is not None:
            return v, frame
        if topic_frame is not None:
            return v, topic_frame
        frame_id = _frame_id(p)
        if frame_id is None:
            raise TopicProblem("the message has no frame_id: give cmd_frame")
        return v, command_frame(frame_id, f"field {name!r}")
    if schema == "px4_msgs/msg/TrajectorySetpoint":
        v = _array(p.velocity, 3, "velocity")
        return tuple(enu_from_ned_vectors(np.asarray(v)).tolist()), _px4_frame(frame)
    if schema == "sbc.VelocityCommand":
        own = p["frame_id"]
        if own not in ("world", "body"):
            raise ValueError(f"frame_id {own!r} is not 'world' or 'body'")
        return _xyz(p["linear"]), frame or own
    if schema == "nav_msgs/msg/Odometry":
        v = _xyz(p.twist.twist.linear)
        if frame or topic_frame:
            return v, frame or topic_frame
        # nav_msgs: the twist is in child_frame_id, the moving body (a world name: sbc's own world commands)
        child = p.child_frame_id
        if not child:
            return v, command_frame(p.header.frame_id, "Odometry twist")
        return v, "world" if command_frame_or_none(child) == "world" else "body"
    if schema == "geometry_msgs/msg/Twist":
        return _xyz(p.linear), frame or topic_frame or "body"  # unstamped: REP 103's cmd_vel is in the body
    v = _xyz(p.twist.linear)  # TwistStamped
    return v, frame or topic_frame or command_frame(p.header.frame_id, "TwistStamped")


def command_frame_or_none(name: str) -> str | None:
    """:func:`command_frame` of ``name``, None for a frame it does not know."""
    try:
        return command_frame(name, "")
    except ValueError:
        return None


def _px4_frame(frame: str | None) -> str:
    if frame not in (None, "world"):
        raise TopicProblem(f"px4_msgs setpoints are in the NED world frame, not {frame!r}")
    return "world"


def gate_row(schema: str, p, *, topic_id: int | None = None, topic_error: str | None = None) -> tuple[tuple, str]:
    """(row, frame ``"drone"`` or ``"world"``) of a gate estimate (ROS 2: bounds NaN).

    A ``PoseStamped`` named ``"world/gate_<id>"`` / ``"drone/gate_<id>"`` (sbc's convention) carries its
    id; one with a standard frame_id (``world``, ``map``, ``base_link``, ...) has the id of its topic,
    ``topic_id`` (``topic_error`` says why the topic has none).
    """
    if schema == "sbc.GateEstimate":
        frame = p["frame_id"]
        if frame not in ("world", "drone"):
            raise ValueError(f"frame_id {frame!r} is not 'world' or 'drone'")
        bounds = p["error_bounds"]
        tb = bounds["translation_m"]
        if len(tb) != 3:
            raise ValueError("error_bounds.translation_m must have 3 numbers")
        gate_id = float(p["gate_id"])  # not truncated: the reader refuses ids that are not whole
        pose = (*_xyz(p["pose"]["position"]), *_xyzw(p["pose"]["orientation"]))
        return (gate_id, *pose, *map(_f, tb), _f(bounds["yaw_deg"])), frame
    frame_id = p.header.frame_id
    named = gate_frame(frame_id)
    if named is not None:
        frame, gate_id = named
    else:
        frame = gate_pose_frame(frame_id, "PoseStamped")
        if topic_id is None:
            raise TopicProblem(topic_error or f"frame_id {frame_id!r} names no gate and the topic gives no gate id")
        gate_id = topic_id
    return (gate_id, *_xyz(p.pose.position), *_xyzw(p.pose.orientation), *(math.nan,) * 4), frame


def gate_rows(schema: str, p) -> tuple[list[tuple], str]:
    """(rows, frame) of a ``PoseArray`` of gates: the gate id is the index in ``poses``."""
    frame = gate_pose_frame(p.header.frame_id, "PoseArray")
    rows = [(i, *_xyz(g.position), *_xyzw(g.orientation), *(math.nan,) * 4) for i, g in enumerate(p.poses)]
    return rows, frame


def truth_rows(schema: str, p) -> list[tuple]:
    """The rows of a ``sbc.GateTruth`` (one per gate) or of a ``PoseStamped`` (one)."""
    if schema == "sbc.GateTruth":
        return [
            (float(g["gate_id"]), *_xyz(g["pose"]["position"]), *_xyzw(g["pose"]["orientation"])) for g in p["gates"]
        ]
    named = gate_frame(p.header.frame_id)
    if named is None or named[0] != "world":
        raise ValueError(f"frame_id {p.header.frame_id!r} is not 'world/gate_<id>'")
    return [(named[1], *_xyz(p.pose.position), *_xyzw(p.pose.orientation))]


def frame_id_of(schema: str, p) -> str:
    """The frame name a command message gives (``header.frame_id``; an ``Odometry``'s
    ``child_frame_id``, where its twist is), ``""`` if none (``Twist``, px4, sbc's JSON)."""
    if schema == "nav_msgs/msg/Odometry":
        return p.child_frame_id or p.header.frame_id
    if schema.startswith("px4_msgs/") or schema == "sbc.VelocityCommand":
        return ""
    return _frame_id(p) or ""


def stamp_ns(schema: str, p) -> int | None:
    """The message's own time in ns: ``header.stamp``, a px4 ``timestamp`` (us), a JSON
    ``timestamp`` {sec, nsec}; None for a type without one (``Twist``)."""
    if schema.startswith("px4_msgs/"):
        ns = int(p.timestamp) * 1000
        if ns >= 1 << 63:
            raise ValueError(f"timestamp {int(p.timestamp)} us is out of range")
        return ns
    if isinstance(p, Mapping):
        stamp = p.get("timestamp")
        if not isinstance(stamp, Mapping):
            return None
        return int(stamp["sec"]) * _NS + int(stamp["nsec"])
    header = getattr(p, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)
