"""The reference reader of one message: its decoded payload to a row of numbers.

A payload is what :func:`json.loads` gives (a dict) or mcap_ros2's decoder (a message
object). Each function returns the row (and the frame, for roles that have one) or raises
ValueError, KeyError, TypeError, AttributeError or OverflowError naming what is wrong;
:mod:`.columns` must give exactly these rows for the messages it accepts.

Row layouts (:data:`ROW_WIDTH` numbers, float64):

* pose: x, y, z, qx, qy, qz, qw
* command: vx, vy, vz
* gate: gate id, x, y, z, qx, qy, qz, qw, bound x, bound y, bound z, bound yaw (NaN: unknown)
* truth: gate id, x, y, z, qx, qy, qz, qw (several rows per message)
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from .schemas import command_frame, gate_frame

__all__ = ["ROW_WIDTH", "command_row", "gate_row", "pose_row", "truth_rows"]

ROW_WIDTH = {"pose": 7, "command": 3, "gate": 12, "truth": 8}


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


def pose_row(schema: str, p) -> tuple[tuple, None]:
    """(row, None): the pose of a ``foxglove.PoseInFrame``, ``PoseStamped`` or ``Odometry``."""
    if schema == "foxglove.PoseInFrame":
        return (*_xyz(p["pose"]["position"]), *_xyzw(p["pose"]["orientation"])), None
    if schema == "nav_msgs/msg/Odometry":
        p = p.pose
    return (*_xyz(p.pose.position), *_xyzw(p.pose.orientation)), None


def command_row(schema: str, p) -> tuple[tuple, str]:
    """(row, frame ``"world"`` or ``"body"``) of a velocity command."""
    if schema == "sbc.VelocityCommand":
        frame = p["frame_id"]
        if frame not in ("world", "body"):
            raise ValueError(f"frame_id {frame!r} is not 'world' or 'body'")
        return _xyz(p["linear"]), frame
    if schema == "nav_msgs/msg/Odometry":
        # the twist of an Odometry message is expressed in child_frame_id
        frame = p.child_frame_id or p.header.frame_id
        return _xyz(p.twist.twist.linear), command_frame(frame, "Odometry twist")
    return _xyz(p.twist.linear), command_frame(p.header.frame_id, "TwistStamped")


def gate_row(schema: str, p) -> tuple[tuple, str]:
    """(row, frame ``"drone"`` or ``"world"``) of a gate estimate (ROS 2: bounds NaN)."""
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
    named = gate_frame(p.header.frame_id)
    if named is None:
        raise ValueError(f"frame_id {p.header.frame_id!r} is not 'drone/gate_<id>' or 'world/gate_<id>'")
    frame, gate_id = named
    return (gate_id, *_xyz(p.pose.position), *_xyzw(p.pose.orientation), *(math.nan,) * 4), frame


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
