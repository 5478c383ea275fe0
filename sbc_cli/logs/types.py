"""The public types of flight logs: topics, channels, messages and the arrays read."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "DEFAULT_OUTPUTS",
    "DEFAULT_TOPICS",
    "ChannelInfo",
    "FlightLog",
    "LogMessage",
    "LogTopics",
    "LogWarning",
    "OutputTopics",
]


class LogWarning(UserWarning):
    """A log was read only in part (truncated, corrupted chunk, skipped messages)."""


class LogTopics(NamedTuple):
    """Topics :func:`read_log` reads. ``gate`` or ``truth`` set to None is not read."""

    pose: str = "/drone/pose"
    command: str = "/policy/cmd"
    gate: str | None = "/perception/gate"
    truth: str | None = "/truth/gates"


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
        ``reader.SKIP_REASONS`` (``"malformed"``, ``"non-finite"``, ``"zero quaternion"``,
        ``"unknown frame"``); the counts of a topic add up to ``skipped[topic]``
    metadata : dict, MCAP metadata records, name -> {key: value}
    warnings : tuple of str, what was not read and why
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

    @property
    def has_truth(self) -> bool:
        """True if the log carries the true gate poses."""
        return len(self.truth_gate_id) > 0

    @property
    def start_time_ns(self) -> int:
        """Earliest pose or command time."""
        return int(min(self.pose_time_ns[:1].tolist() + self.cmd_time_ns[:1].tolist()))
