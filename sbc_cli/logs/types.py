"""The public types of flight logs: topics, channels, messages and the arrays read."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "DEFAULT_GATE_FRAMES",
    "DEFAULT_OUTPUTS",
    "DEFAULT_TOPICS",
    "ChannelInfo",
    "FlightLog",
    "LogMessage",
    "LogTopics",
    "LogWarning",
    "OutputTopics",
    "SKIP_REASONS",
    "skip_reason",
]


class LogWarning(UserWarning):
    """A log was read only in part (truncated, corrupted chunk, skipped messages)."""


#: the TF frames read as the true gates when ``gate_frames`` is not given (sbc's ROS 2 logs: ``/tf_static``
#: ``world -> gate_<id>``), only where they are static, the log has gate estimates and no truth topic
DEFAULT_GATE_FRAMES = "gate_*"


class LogTopics(NamedTuple):
    """Topics :func:`read_log` reads. ``gate`` or ``truth`` set to None is not read.

    ``gate`` may be several topics and globs (``"/gates/*/pose"``: ``*`` within one path segment,
    the gate id being the trailing integer of what it matched); the default reads sbc's JSON
    estimates (and old ROS 2 logs) on ``/perception/gate`` and its ROS 2 per-gate topics
    ``/perception/gate/gate_<id>``. ``cmd_field``: a dotted path to
    the command's 3-vector (``"twist.linear"``, ``"velocity"``) in messages of any type.
    ``time_source``: ``"log"`` (MCAP log time) or ``"stamp"`` (the messages' own ``header.stamp``,
    px4 ``timestamp``).
    TF (:mod:`sbc_cli.logs.tf`): ``pose_frame`` set, the drone pose is the transform
    world -> ``pose_frame`` at the command times (``pose`` is not read); ``gate_frames``, a
    glob of TF frames that are the gates (id: the trailing integer; not given, static frames
    :data:`DEFAULT_GATE_FRAMES` are the truth of a log with estimates); ``world_frame`` (None:
    ``world``, else ``map``, else the tree's root); ``tf_topics``, the TFMessage topics
    (a topic named ``.../tf_static`` is latched).
    """

    pose: str = "/drone/pose"
    command: str = "/policy/cmd"
    gate: str | tuple[str, ...] | None = ("/perception/gate", "/perception/gate/gate_*")
    truth: str | None = "/truth/gates"
    cmd_field: str | None = None
    time_source: str = "log"
    pose_frame: str | None = None
    gate_frames: str | None = None
    world_frame: str | None = None
    tf_topics: tuple[str, ...] = ("/tf", "/tf_static")


class OutputTopics(NamedTuple):
    """Topics the safety filter adds when it replays a log."""

    safe_command: str = "/sbc/safe_cmd"
    diagnostics: str = "/sbc/diagnostics"
    arrows: str = "/sbc/arrows"


DEFAULT_TOPICS = LogTopics()
DEFAULT_OUTPUTS = OutputTopics()


class ChannelInfo(NamedTuple):
    """One MCAP channel with its schema (enough to re-create it in another file)."""

    channel_id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: Mapping[str, str]


class LogMessage(NamedTuple):
    """One message of a log, as :func:`iter_log_messages` yields it."""

    topic: str
    log_time_ns: int
    schema_name: str
    encoding: str
    #: decoded message: a dict for JSON, a ROS 2 message object for CDR, None if not decoded
    payload: Any
    publish_time_ns: int
    sequence: int
    data: bytes
    channel: ChannelInfo


@dataclass(frozen=True, eq=False)
class FlightLog:
    """A flight log as whole arrays (see :func:`read_log`).

    Attributes
    ----------
    pose_time_ns : (n,) int64
    pose_position_m : (n, 3) float64, world frame
    pose_quat_xyzw : (n, 4) float64, body-to-world rotation
    cmd_time_ns : (k,) int64
    cmd_velocity_mps : (k, 3) float64, in ``cmd_frame``
    cmd_frame : str, ``"world"`` or ``"body"``
    gate_time_ns : (m,) int64
    gate_id : (m,) int64
    gate_position_m : (m, 3) float64, in ``gate_frame``
    gate_quat_xyzw : (m, 4) float64, gate-to-``gate_frame`` rotation
    gate_frame : str, ``"drone"`` or ``"world"`` (``""`` if no estimates were read)
    gate_translation_bound_m : (m, 3) float64, error half-widths along the gate's axes
        (NaN: unknown)
    gate_yaw_bound_deg : (m,) float64 (NaN: unknown)
    truth_gate_id : (g,) int64, empty if the log has no true gate poses
    truth_position_m : (g, 3) float64, world frame
    truth_quat_xyzw : (g, 4) float64
    encoding : str, ``"json"`` or ``"ros2"`` (the command channel's)
    channels : tuple of ChannelInfo, every channel in the file
    command_channel : ChannelInfo, the channel the commands came from
    message_counts : dict, topic -> messages read
    skipped : dict, topic -> messages skipped (non-finite values, zero quaternions, unknown
        frames or undecodable)
    skipped_reasons : dict, topic -> {reason: messages skipped}, reasons from
        ``SKIP_REASONS`` (``"malformed"``, ``"non-finite"``, ``"zero quaternion"``,
        ``"unknown frame"``); the counts of a topic add up to ``skipped[topic]``
    metadata : dict, MCAP metadata records, name -> {key: value}
    warnings : tuple of str, what was not read and why
    fixed_gate_id : (f,) int64, gates whose pose holds for the whole log (a track file, static
        TF), empty by default
    fixed_gate_position_m : (f, 3) float64, world frame
    fixed_gate_quat_xyzw : (f, 4) float64, gate-to-world rotation
    fixed_gate_translation_bound_m : (f, 3) float64, error half-widths along the gate's axes
        (NaN: unknown)
    fixed_gate_yaw_bound_deg : (f,) float64 (NaN: unknown)
    gate_map : dict, gate id -> the name of its object's map (``""`` or absent: the default map)
    cmd_frame_id : str, the input command's ``header.frame_id`` (``""`` if unstamped)
    world_frame : str, the name of the world frame (``"world"``, or the TF tree's world frame,
        e.g. ``"map"``): world-frame outputs (the replay's arrows) are expressed in it
    cmd_type : str, the input command's type (``"geometry_msgs/msg/Twist"``, ``"sbc.VelocityCommand"``, ...)
    """

    path: Path
    pose_time_ns: np.ndarray
    pose_position_m: np.ndarray
    pose_quat_xyzw: np.ndarray
    cmd_time_ns: np.ndarray
    cmd_velocity_mps: np.ndarray
    cmd_frame: str
    gate_time_ns: np.ndarray
    gate_id: np.ndarray
    gate_position_m: np.ndarray
    gate_quat_xyzw: np.ndarray
    gate_frame: str
    gate_translation_bound_m: np.ndarray
    gate_yaw_bound_deg: np.ndarray
    truth_gate_id: np.ndarray
    truth_position_m: np.ndarray
    truth_quat_xyzw: np.ndarray
    encoding: str
    channels: tuple[ChannelInfo, ...]
    command_channel: ChannelInfo
    message_counts: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    skipped_reasons: dict[str, dict[str, int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    fixed_gate_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    fixed_gate_position_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    fixed_gate_quat_xyzw: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    fixed_gate_translation_bound_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    fixed_gate_yaw_bound_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gate_map: dict[int, str] = field(default_factory=dict)
    cmd_frame_id: str = ""
    world_frame: str = "world"
    cmd_type: str = ""

    @property
    def has_truth(self) -> bool:
        """True if the log carries the true gate poses."""
        return len(self.truth_gate_id) > 0

    @property
    def start_time_ns(self) -> int:
        """Earliest pose or command time."""
        return int(min(self.pose_time_ns[:1].tolist() + self.cmd_time_ns[:1].tolist()))


#: why a message is skipped, as ``FlightLog.skipped_reasons`` counts it
SKIP_REASONS = ("malformed", "non-finite", "zero quaternion", "unknown frame", "bad gate id")
_FRAME_PROBLEM = re.compile(r"frame(_id)? '[^']*' is (not|neither)\b|unknown frame")


def skip_reason(why: str) -> str:
    """The :data:`SKIP_REASONS` entry of a skipped message's explanation ``why``.

    A frame the role does not read (``frame_id 'x' is not ...``, ``command frame 'x' is
    neither ...``, ``unknown frame``) is ``"unknown frame"``; any other decode or field problem
    (a missing ``frame_id`` field included) is ``"malformed"``.
    """
    if why.startswith("non-finite"):
        return "non-finite"
    if why.startswith(("zero quaternion", "zero-length quaternion")):
        return "zero quaternion"
    if why.startswith("gate id "):
        return "bad gate id"
    if _FRAME_PROBLEM.search(why):
        return "unknown frame"
    return "malformed"
