"""Writing flight logs: :class:`LogWriter`.

JSON messages get the packaged JSON schemas (:mod:`.schemas`), ROS 2 messages the standard
definitions and mcap_ros2's CDR encoding; either way the file is written by
:class:`.mcap_writer.McapWriter`. The per-step writers of the simulator (``write_pose``,
``write_command``, ...) write one message; the batch writers of the replay
(``write_commands``, ``write_diagnostics_batch``, ``write_scene_arrows_batch``) render
whole blocks (:mod:`.render`); ``copy_log`` copies another log (:mod:`.copy`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from ..atomic import atomic_path
from ..errors import InputError, LogError
from ._ros2compat import cdr_encoder, library_identifier
from .copy import LogCopier
from .mcap_writer import McapWriter, payload_block
from .payloads import column as _column
from .payloads import gate_base as _gate_base
from .payloads import leaf_numbers as _leaf_numbers
from .payloads import odometry as _odometry
from .payloads import quat as _quat
from .payloads import ros_stamp as _ros_stamp
from .payloads import rows as _rows
from .payloads import stamp as _stamp
from .payloads import stamps as _stamps
from .payloads import vec as _vec
from .render import (
    CMD_JSON,
    DIAG_CDR_TEMPLATE,
    DIAG_JSON,
    Texts,
    arrow_geometry,
    arrows_template,
    cdr_block,
    diagnostics_cdr_columns,
    fixed_command_block,
    float_texts,
    int_texts,
    markers_cdr_block,
    member_texts,
    render_args,
    str_texts,
    table_texts,
)
from .schemas import (
    BOUNDS_METADATA,
    OUTPUT_MSGDEFS,
    ROS2_MSGDEFS,
    ROS_BODY_FRAME,
    ROS_WORLD_FRAME,
    canonical_type,
    gate_frame_name,
    schema_bytes,
)
from .tf_messages import TF_TYPE, is_static_topic
from .types import DEFAULT_OUTPUTS, DEFAULT_TOPICS, ChannelInfo, LogMessage, LogTopics, OutputTopics

#: command types the writer writes (``like`` an input command channel of one of them)
COMMAND_TYPES = (
    "sbc.VelocityCommand",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/Twist",
    "nav_msgs/msg/Odometry",
    "px4_msgs/msg/TrajectorySetpoint",
)

__all__ = ["LogWriter"]

#: the ROS 2 types of the filter's outputs in a ROS 2 log (JSON logs: sbc.FilterDiagnostics, foxglove.SceneUpdate)
DIAGNOSTICS_TYPE = "sbc_msgs/msg/FilterDiagnostics"
ARROWS_TYPE = "visualization_msgs/msg/MarkerArray"

_NS = 1_000_000_000
# sbc's frame names -> the REP 103/105 frames its ROS 2 messages are expressed in
_ROS_FRAMES = {"world": ROS_WORLD_FRAME, "body": ROS_BODY_FRAME, "drone": ROS_BODY_FRAME}


class LogWriter:
    """Write a flight log (MCAP), atomically: nothing appears at ``path`` unless it completes.

    Use as a context manager::

        with LogWriter("out.mcap", encoding="json") as log:
            log.write_pose(t_ns, position_m, quat_xyzw)
            log.write_command(t_ns, velocity_mps, "body")

    Parameters
    ----------
    path : str or Path
    encoding : {"json", "ros2"}
        How the drone, command and gate messages are written: JSON with JSON schemas
        (empty profile) or ROS 2 CDR (``ros2`` profile, as mcap_ros2's Writer). The
        filter's diagnostics and scene arrows are JSON in both (Foxglove schemas).
    force : bool
        Overwrite ``path`` if it exists.
    compression : {"zstd", "lz4", "none"}
    chunk_size : int
        Bytes of records per chunk before compression; smaller chunks lose less to
        damage or truncation, larger ones compress a little better.
    topics, outputs : LogTopics, OutputTopics
        Default topics of the ``write_*`` methods.
    """

    def __init__(
        self,
        path: str | Path,
        encoding: str = "json",
        *,
        force: bool = False,
        compression: str = "zstd",
        chunk_size: int = 256 * 1024,
        topics: LogTopics = DEFAULT_TOPICS,
        outputs: OutputTopics = DEFAULT_OUTPUTS,
    ):
        if encoding not in ("json", "ros2"):
            raise InputError(f"log encoding must be 'json' or 'ros2', not {encoding!r}")
        if compression not in ("zstd", "lz4", "none"):
            raise InputError(f"compression must be 'zstd', 'lz4' or 'none', not {compression!r}")
        self.path = Path(path)
        self.encoding = encoding
        self.topics = topics
        self.outputs = outputs
        self._force = force
        self._compression = compression
        self._chunk_size = int(chunk_size)
        self._atomic = None
        self._file = None
        self._mcap: McapWriter | None = None
        self._copier: LogCopier | None = None
        self._ros = None  # True in ros2 mode, once open
        self._json_schema_ids: dict[str, int] = {}
        self._channels: dict[tuple, int] = {}
        self._ros_schemas: dict[tuple[str, str], Any] = {}
        self._ros_channels: dict[str, int] = {}
        self._copied: dict[int, tuple[ChannelInfo, int]] = {}
        self._raw_schemas: dict[tuple, int] = {}
        self._sequence: dict[int | str, int] = {}
        self.message_count = 0

    # -- lifecycle
    def __enter__(self) -> LogWriter:
        self._atomic = atomic_path(self.path, self._force)
        tmp = self._atomic.__enter__()
        try:
            if self.encoding == "ros2":  # what mcap_ros2's Writer writes: the ros2 profile, its library
                profile, library = "ros2", library_identifier()
                self._ros = True
            else:
                profile, library = "", "sbc"
            self._file = open(tmp, "wb")
            self._mcap = McapWriter(
                self._file,
                chunk_size=self._chunk_size,
                compression="" if self._compression == "none" else self._compression,
                profile=profile,
                library=library,
            )
            self._mcap.add_metadata("sbc.log", {"format": "sbc-flight-log", "version": "1", "encoding": self.encoding})
            self._copier = LogCopier(self._mcap, self.copy_channel, self._count_copied)
        except BaseException as exc:
            self._abort(exc)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None:
            self._abort(exc)
            return
        try:
            self._mcap.finish()
            self._file.close()
        except BaseException as err:
            self._abort(err)
            raise
        self._atomic.__exit__(None, None, None)

    def _abort(self, exc: BaseException) -> None:
        if self._file is not None:
            self._file.close()
        if self._atomic is not None:
            self._atomic.__exit__(type(exc), exc, exc.__traceback__)

    def _require_open(self) -> None:
        if self._mcap is None:
            raise LogError("LogWriter used outside its 'with' block", self.path)

    # -- low level
    def _count(self, key) -> int:
        seq = self._sequence.get(key, 0)
        self._sequence[key] = seq + 1
        self.message_count += 1
        return seq

    def _refuse_non_finite(self, topic: str, values: np.ndarray) -> None:
        if not np.isfinite(values).all():
            bad = float(values[~np.isfinite(values)][0])
            raise LogError(f"cannot write a non-finite value on {topic}: {bad}", self.path)

    def _refuse_non_finite_leaves(self, topic: str, message) -> None:
        # per message, in Python: numpy costs more than it saves on a dozen numbers
        for v in _leaf_numbers(message):
            if not math.isfinite(v):
                raise LogError(f"cannot write a non-finite value on {topic}: {v}", self.path)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add an MCAP metadata record (string keys and values)."""
        self._require_open()
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_json(self, topic: str, schema_name: str, payload: dict, time_ns: int) -> None:
        """Write one JSON message with one of :data:`JSON_SCHEMAS` on ``topic`` (floats in
        orjson's formatting; a non-finite one is refused)."""
        channel_id = self._json_channel(topic, schema_name)
        data = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
        if b"null" in data:  # orjson writes NaN and infinities as null: look for them
            self._refuse_non_finite_leaves(topic, payload)
        time_ns = int(time_ns)
        self._mcap.add_message(channel_id, time_ns, data, time_ns, self._count(channel_id))

    def write_ros2(self, topic: str, type_name: str, message: dict, time_ns: int, msgdef: str | None = None) -> None:
        """Write one ROS 2 (CDR) message; ``msgdef`` defaults to :data:`ROS2_MSGDEFS`."""
        encoder, channel_id = self._ros_channel(topic, type_name, msgdef)
        self._refuse_non_finite_leaves(topic, message)
        time_ns = int(time_ns)
        self._mcap.add_message(channel_id, time_ns, encoder(message), time_ns, self._count(topic))

    def _ros_channel(self, topic: str, type_name: str, msgdef: str | None) -> tuple:
        """(CDR encoder, channel id) for messages of ``type_name`` with ``msgdef`` on ``topic``.

        As mcap_ros2's Writer: one schema per (type, definition), one encoder per schema,
        and one channel per topic, with the schema of its first message.
        """
        self._require_open()
        if self._ros is None:
            raise LogError(f"cannot write ROS 2 type {type_name} into a JSON log (use encoding='ros2')", self.path)
        msgdef = msgdef if msgdef is not None else ROS2_MSGDEFS[type_name]
        schema = self._ros_schemas.get((type_name, msgdef))
        if schema is None:
            schema_id = self._mcap.register_schema(type_name, "ros2msg", msgdef.encode())
            encoder = cdr_encoder(type_name, msgdef)
            if encoder is None:
                raise LogError(f"schema parsing failed for {type_name!r}", self.path)
            schema = self._ros_schemas[(type_name, msgdef)] = (schema_id, encoder)
        schema_id, encoder = schema
        channel_id = self._ros_channels.get(topic)
        if channel_id is None:
            channel_id = self._ros_channels[topic] = self._mcap.register_channel(topic, "cdr", schema_id)
        return encoder, channel_id

    def _json_channel(self, topic: str, schema_name: str) -> int:
        """The channel of JSON messages with schema ``schema_name`` on ``topic``."""
        self._require_open()
        key = ("json", topic, schema_name)
        channel_id = self._channels.get(key)
        if channel_id is None:
            schema_id = self._json_schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(schema_name, "jsonschema", schema_bytes(schema_name))
                self._json_schema_ids[schema_name] = schema_id
            channel_id = self._mcap.register_channel(topic, "json", schema_id)
            self._channels[key] = channel_id
        return channel_id

    # -- copies
    def copy_channel(self, ch: ChannelInfo) -> int:
        """The output channel for copies of messages on the input channel ``ch`` (the same
        topic, encoding, schema and metadata), registered at the first call."""
        # iter_log_messages gives all messages of a channel the same ChannelInfo object:
        # remember it (kept alive, so that its id is not reused) to skip building the key
        known = self._copied.get(id(ch))
        if known is not None and known[0] is ch:
            return known[1]
        key = (
            "raw",
            ch.topic,
            ch.message_encoding,
            ch.schema_name,
            ch.schema_encoding,
            ch.schema_data,
            tuple(sorted(ch.metadata.items())),
        )
        channel_id = self._channels.get(key)
        if channel_id is None:
            schema_key = (ch.schema_name, ch.schema_encoding, ch.schema_data)
            schema_id = self._raw_schemas.get(schema_key)
            if schema_id is None:
                schema_id = (
                    0
                    if not ch.schema_encoding and not ch.schema_name
                    else self._mcap.register_schema(ch.schema_name, ch.schema_encoding, ch.schema_data)
                )
                self._raw_schemas[schema_key] = schema_id
            channel_id = self._mcap.register_channel(ch.topic, ch.message_encoding, schema_id, dict(ch.metadata))
            self._channels[key] = channel_id
        self._copied[id(ch)] = (ch, channel_id)
        return channel_id

    def _count_copied(self, channels: np.ndarray) -> int:
        """Count copied messages (their output channels (n,)) into the sequences; return n."""
        for channel_id, count in zip(*np.unique(channels, return_counts=True)):
            self._sequence[int(channel_id)] = self._sequence.get(int(channel_id), 0) + int(count)
        self.message_count += len(channels)
        return len(channels)

    def copy_messages(self, messages: Iterable[LogMessage]) -> int:
        """Copy messages from :func:`iter_log_messages` unchanged (same channel, schema,
        bytes, times and sequence numbers); return how many were copied."""
        self._require_open()
        return self._copier.copy_messages(messages)

    def copy_log(
        self,
        path: str | Path,
        *,
        topics: Iterable[str] | None = None,
        strict: bool = False,
        report: list[str] | None = None,
        cancel=None,
        keep_chunks: bool = False,
        fast: bool = True,
    ) -> int:
        """Copy every message of the log ``path`` (only ``topics``, if given) unchanged.

        The same as ``copy_messages(iter_log_messages(path, topics=topics, decode=False,
        strict=strict, report=report))`` (same output bytes, same warnings), without
        making a :class:`LogMessage` per message. Return how many were copied.

        ``cancel``: a ``threading.Event``; once it is set the copy stops between two batches
        of messages and returns early (for a copy running in a thread whose output is
        being abandoned).

        ``keep_chunks``: a chunk of the input that holds only messages, all copied to output
        channels of the same ids, is written as it is (compressed bytes, compression and
        CRC), after it was decompressed, checked and scanned as usual. The messages are the
        same, in the same order, with new message indexes; only the chunking differs from
        the default, and nothing is compressed twice.

        ``fast``: scan the input with the compiled record kernel (False: record by record;
        the same output, for testing).
        """
        self._require_open()
        return self._copier.copy_log(
            Path(path), topics=topics, strict=strict, report=report, cancel=cancel, keep_chunks=keep_chunks, fast=fast
        )

    # -- drone, policy, perception
    def write_pose(
        self,
        time_ns: int,
        position_m,
        quat_xyzw,
        *,
        topic: str | None = None,
        ros2_type: str = "geometry_msgs/msg/PoseStamped",
    ) -> None:
        """Write the drone pose (world frame): position (3,) m, orientation (4,) x, y, z, w.

        ROS 2: ``header.frame_id`` ``world`` (REP 105); an Odometry's ``child_frame_id`` ``base_link``."""
        topic = topic or self.topics.pose
        pose = {"position": _vec(position_m), "orientation": _quat(quat_xyzw)}
        if self.encoding == "json":
            payload = {"timestamp": _stamp(time_ns), "frame_id": "world", "pose": pose}
            self.write_json(topic, "foxglove.PoseInFrame", payload, time_ns)
        elif ros2_type == "nav_msgs/msg/Odometry":
            odometry = _odometry(time_ns, ROS_WORLD_FRAME, ROS_BODY_FRAME, pose, (0, 0, 0))
            self.write_ros2(topic, ros2_type, odometry, time_ns)
        else:
            message = {"header": {"stamp": _ros_stamp(time_ns), "frame_id": ROS_WORLD_FRAME}, "pose": pose}
            self.write_ros2(topic, "geometry_msgs/msg/PoseStamped", message, time_ns)

    def write_command(
        self,
        time_ns: int,
        velocity_mps,
        frame: str,
        *,
        topic: str | None = None,
        like: ChannelInfo | None = None,
        frame_id: str | None = None,
    ) -> None:
        """Write a velocity command (3,) m/s in ``frame`` ("world" or "body").

        ``like`` is the channel of an input command: the message is then written with the
        same encoding and type (and, for ROS 2, the same message definition text). The
        message is :meth:`write_commands`'s for one row, written as the other per-step
        messages are (a block costs more to set up than one message takes). ``frame_id``:
        the frame name written (``header.frame_id``, an Odometry's ``child_frame_id``; default
        the REP 105 frame of ``frame``: ``world`` or ``base_link``), e.g. the input's own name.
        """
        topic = topic or self.topics.command
        kind, type_name, msgdef = self._command_kind(frame, like)
        if kind in ("geometry_msgs/msg/Twist", "px4_msgs/msg/TrajectorySetpoint"):  # the batch writer's messages
            self.write_commands([time_ns], [velocity_mps], frame, topic=topic, like=like, frame_id=frame_id)
            return
        name = _ROS_FRAMES[frame] if frame_id is None else frame_id
        velocity = _vec(velocity_mps)
        if kind == "sbc.VelocityCommand":
            self.write_json(topic, kind, {"timestamp": _stamp(time_ns), "frame_id": frame, "linear": velocity}, time_ns)
        elif kind == "geometry_msgs/msg/TwistStamped":
            twist = {"linear": velocity, "angular": _vec((0, 0, 0))}
            message = {"header": {"stamp": _ros_stamp(time_ns), "frame_id": name}, "twist": twist}
            self.write_ros2(topic, type_name, message, time_ns, msgdef)
        else:  # nav_msgs/msg/Odometry
            pose = {"position": _vec((0, 0, 0)), "orientation": _quat((0, 0, 0, 1))}
            odometry = _odometry(time_ns, ROS_WORLD_FRAME, name, pose, velocity_mps)
            self.write_ros2(topic, type_name, odometry, time_ns, msgdef)

    def write_commands(
        self,
        times_ns,
        velocities_mps,
        frame: str,
        *,
        topic: str | None = None,
        like: ChannelInfo | None = None,
        frame_id: str | None = None,
    ) -> None:
        """Write k velocity commands at once: times (k,) ns, velocities (k, 3) m/s in ``frame``.

        The same messages as :meth:`write_command` on each row, in that order; ``like`` and
        ``frame_id`` as there. The JSON payloads are rendered from a template, the ROS 2 ones
        with the type's CDR encoder (built once). A ``Twist`` has no frame (nor stamp); a px4
        ``TrajectorySetpoint`` is written in NED (world commands only), its ``timestamp`` the
        time in microseconds, every other field NaN (PX4: not controlled).
        """
        self._require_open()
        topic = topic or self.topics.command
        kind, type_name, msgdef = self._command_kind(frame, like)
        name = _ROS_FRAMES[frame] if frame_id is None else frame_id
        times, secs, nsecs = _stamps(times_ns)
        k = len(times)
        v = _rows(velocities_mps, k, 3, "velocities_mps")
        if kind == "sbc.VelocityCommand":
            channel_id = self._json_channel(topic, kind)
            self._refuse_non_finite(topic, v)
            columns = [int_texts(secs), int_texts(nsecs), table_texts([json.dumps(frame)], np.zeros(k, np.int64))]
            columns += [float_texts(v[:, j]) for j in range(3)]
            self._add_rendered(channel_id, channel_id, times, CMD_JSON, columns)
            return
        encoder, channel_id = self._ros_channel(topic, type_name, msgdef)
        self._refuse_non_finite(topic, v)
        if kind in ("geometry_msgs/msg/Twist", "px4_msgs/msg/TrajectorySetpoint"):
            if kind != "geometry_msgs/msg/Twist" and frame != "world":
                raise InputError(f"a px4_msgs TrajectorySetpoint is in the NED world frame, not {frame!r}")
            self._add_payloads(channel_id, topic, times, *fixed_command_block(kind, encoder, times, v))
            return
        if kind == "geometry_msgs/msg/TwistStamped":

            def build(s, ns, x, y, z):
                return {
                    "header": {"stamp": {"sec": s, "nanosec": ns}, "frame_id": name},
                    "twist": {"linear": {"x": x, "y": y, "z": z}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                }

        else:
            pose = {"position": _vec((0, 0, 0)), "orientation": _quat((0, 0, 0, 1))}

            def build(s, ns, x, y, z):
                return _odometry(s * _NS + ns, ROS_WORLD_FRAME, name, pose, (x, y, z))

        block = cdr_block(encoder, build, secs, nsecs, v) if k > 8 else None
        if block is None:  # few messages (probing costs three encodings), or an odd layout
            rows = zip(secs.tolist(), nsecs.tolist(), v.tolist())
            block = payload_block([encoder(build(s, ns, x, y, z)) for s, ns, (x, y, z) in rows])
        self._add_payloads(channel_id, topic, times, *block)

    def _command_kind(self, frame: str, like: ChannelInfo | None) -> tuple[str, str, str | None]:
        """(canonical type, type name to write, ROS 2 message definition or None)."""
        if frame not in ("world", "body"):
            raise InputError(f"command frame must be 'world' or 'body', not {frame!r}")
        if like is not None:
            kind = canonical_type(like.schema_name)
        else:
            kind = "sbc.VelocityCommand" if self.encoding == "json" else "geometry_msgs/msg/TwistStamped"
        msgdef = like.schema_data.decode() if like is not None and like.schema_encoding == "ros2msg" else None
        if kind not in COMMAND_TYPES:
            raise LogError(f"cannot write a command like schema {kind!r}", self.path)
        return kind, (like.schema_name if like else kind), msgdef

    def write_safe_command(
        self,
        time_ns: int,
        velocity_mps,
        frame: str,
        *,
        like: ChannelInfo | None = None,
        topic: str | None = None,
        frame_id: str | None = None,
    ) -> None:
        """Write the filter's safe command, same type (and ``frame_id``) as the input command ``like``."""
        topic = topic or self.outputs.safe_command
        self.write_command(time_ns, velocity_mps, frame, topic=topic, like=like, frame_id=frame_id)

    def write_safe_commands(
        self,
        times_ns,
        velocities_mps,
        frame: str,
        *,
        like: ChannelInfo | None = None,
        topic: str | None = None,
        frame_id: str | None = None,
    ) -> None:
        """:meth:`write_safe_command` for k commands: times (k,) ns, velocities (k, 3) m/s."""
        topic = topic or self.outputs.safe_command
        self.write_commands(times_ns, velocities_mps, frame, topic=topic, like=like, frame_id=frame_id)

    def write_gate_estimate(
        self,
        time_ns: int,
        gate_id: int,
        position_m,
        quat_xyzw,
        frame: str,
        *,
        translation_bound_m=(math.nan,) * 3,
        yaw_bound_deg: float = math.nan,
        topic: str | None = None,
    ) -> None:
        """Write a perceived gate pose in ``frame`` ("drone" or "world") with its error bounds.

        JSON: ``sbc.GateEstimate`` on ``topic`` (default: the first of ``topics.gate`` that is no glob).
        ROS 2: a ``PoseStamped`` topic per gate, ``<topic>/gate_<id>``, in ``base_link`` (FLU body,
        REP 105) or ``world``; the bounds once, by :meth:`write_gate_error_bounds`.
        """
        topic = topic or _gate_base(self.topics.gate)
        if frame not in ("world", "drone"):
            raise InputError(f"gate estimate frame must be 'world' or 'drone', not {frame!r}")
        pose = {"position": _vec(position_m), "orientation": _quat(quat_xyzw)}
        if self.encoding == "json":
            bounds = [float(b) for b in np.asarray(translation_bound_m, dtype=float).reshape(3)]
            payload = {
                "timestamp": _stamp(time_ns),
                "gate_id": int(gate_id),
                "frame_id": frame,
                "pose": pose,
                "error_bounds": {"translation_m": bounds, "yaw_deg": float(yaw_bound_deg)},
            }
            self.write_json(topic, "sbc.GateEstimate", payload, time_ns)
        else:
            gate_topic = f"{topic.rstrip('/')}/{gate_frame_name(gate_id)}"
            header = {"stamp": _ros_stamp(time_ns), "frame_id": _ROS_FRAMES[frame]}
            self.write_ros2(gate_topic, "geometry_msgs/msg/PoseStamped", {"header": header, "pose": pose}, time_ns)

    def write_gate_error_bounds(self, translation_bound_m, yaw_bound_deg: float) -> None:
        """Record the gate-estimate error bounds as metadata (how ROS 2 logs carry them)."""
        tb = np.asarray(translation_bound_m, dtype=float).reshape(3)
        self.add_metadata(
            BOUNDS_METADATA,
            {
                "translation_m": ",".join(repr(float(b)) for b in tb),
                "yaw_deg": repr(float(yaw_bound_deg)),
                "axes": "gate frame x (normal), y (lateral), z (up)",
            },
        )

    def write_gate_truth(self, time_ns: int, gate_ids, positions_m, quats_xyzw, *, topic: str | None = None) -> None:
        """Write the true poses of all gates: ids (g,), positions (g, 3) m, quaternions (g, 4), world frame.

        JSON: one ``sbc.GateTruth`` on ``topic`` (default ``topics.truth``). ROS 2: one TFMessage on
        ``topic`` (default the ``tf_static`` of ``topics.tf_topics``: latched) with ``world -> gate_<id>``
        per gate; written once (a later static transform of a gate replaces the earlier, as in tf2).
        """
        ids = np.asarray(gate_ids, dtype=np.int64).reshape(-1)
        pos = np.asarray(positions_m, dtype=float).reshape(-1, 3)
        quat = np.asarray(quats_xyzw, dtype=float).reshape(-1, 4)
        if not (len(ids) == len(pos) == len(quat)):
            raise InputError("gate ids, positions and quaternions differ in length")
        if self.encoding == "json":
            gates = [
                {"gate_id": int(i), "pose": {"position": _vec(p), "orientation": _quat(q)}}
                for i, p, q in zip(ids, pos, quat, strict=True)
            ]
            payload = {"timestamp": _stamp(time_ns), "frame_id": "world", "gates": gates}
            self.write_json(topic or self.topics.truth, "sbc.GateTruth", payload, time_ns)
            return
        if topic is None:
            topic = next((t for t in self.topics.tf_topics if is_static_topic(t)), "/tf_static")
        header = {"stamp": _ros_stamp(time_ns), "frame_id": ROS_WORLD_FRAME}
        transforms = [
            {
                "header": header,
                "child_frame_id": gate_frame_name(i),
                "transform": {"translation": _vec(p), "rotation": _quat(q)},
            }
            for i, p, q in zip(ids, pos, quat, strict=True)
        ]
        self.write_ros2(topic, TF_TYPE, {"transforms": transforms}, time_ns)

    # -- safety filter outputs (JSON in both encodings)
    def write_diagnostics_batch(
        self,
        times_ns,
        *,
        d_m,
        h,
        margin,
        modified,
        feasible,
        status,
        gate_id=-1,
        topic: str | None = None,
    ) -> None:
        """Write k ``sbc.FilterDiagnostics`` messages (a non-finite ``d_m``, ``h`` or ``margin`` is
        unknown: the member is left out); in a ROS 2 log ``sbc_msgs/msg/FilterDiagnostics`` (CDR,
        NaN: unknown).

        Parameters
        ----------
        times_ns : (k,) int
        d_m, h, margin : (k,) float, or one value for all
        modified, feasible : (k,) bool, or one value for all
        status : (k,) str, or one ``str`` for all
        gate_id : (k,) int, or one value for all (-1: no gate)
        topic : str, optional
            Default ``outputs.diagnostics``.
        """
        self._require_open()
        times, secs, nsecs = _stamps(times_ns)
        k = len(times)
        gate_ids = _column(gate_id, k, "gate_id", dtype=np.int64)
        numbers, flags = [], []
        for name, values in (("d_m", d_m), ("h", h), ("margin", margin)):
            column = np.asarray(values, dtype=float)
            column = np.full(k, float(column)) if column.ndim == 0 else column.reshape(-1)
            if len(column) != k:
                raise InputError(f"{name} has {len(column)} values for {k} messages")
            numbers.append(column)
        for name, values in (("modified", modified), ("feasible", feasible)):
            flags.append(np.asarray(_column(values, k, name, dtype=object), dtype=bool))
        if isinstance(status, str):
            names, code = np.array([status]), np.zeros(k, np.int64)
        else:
            if not (isinstance(status, np.ndarray) and status.dtype.kind == "U"):
                status = np.array([str(s) for s in status], dtype=str)
            if len(status) != k:
                raise InputError(f"status has {len(status)} values for {k} messages")
            names, code = np.unique(status.reshape(-1), return_inverse=True)
        topic = topic or self.outputs.diagnostics
        if self._ros:  # CDR, as every topic of a ROS 2 log (rosbag2 plays no file of mixed encodings)
            encoder, channel_id = self._ros_channel(topic, DIAGNOSTICS_TYPE, OUTPUT_MSGDEFS[DIAGNOSTICS_TYPE])
            fixed = [secs, nsecs, np.asarray(gate_ids), *numbers, *flags]
            fields, messages = diagnostics_cdr_columns(encoder, fixed, names.tolist(), code)
            if fields is None:
                self._add_payloads(channel_id, topic, times, *payload_block([encoder(m) for m in messages]))
            else:
                self._add_rendered(channel_id, topic, times, DIAG_CDR_TEMPLATE, fields)
            return
        columns = [int_texts(secs), int_texts(nsecs), int_texts(gate_ids)]
        for name, column in zip(("d_m", "h", "margin"), numbers, strict=True):
            columns.extend(member_texts(name, column))
        columns += [table_texts(["false", "true"], f.astype(np.int64)) for f in flags]
        columns.append(table_texts([json.dumps(n) for n in names.tolist()], code))
        channel_id = self._json_channel(topic, "sbc.FilterDiagnostics")
        self._add_rendered(channel_id, channel_id, times, DIAG_JSON, columns)

    def write_scene_arrows_batch(
        self,
        times_ns,
        origins_m,
        nominal_mps,
        safe_mps,
        *,
        frame_id: str = "world",
        arrow_time_s: float = 0.25,
        topic: str | None = None,
    ) -> None:
        """Write k ``foxglove.SceneUpdate`` messages (ROS 2 logs: ``visualization_msgs/msg/MarkerArray``,
        ARROW markers from tail to tip) with the nominal (red) and safe (green) commands as arrows.

        Arrows start at ``origins_m`` (k, 3) and point along the velocities ``nominal_mps``,
        ``safe_mps`` (k, 3) m/s, given in ``frame_id``; an arrow is ``arrow_time_s`` × |v| long
        (the distance flown in that time). Entities keep their ids (``cmd/nominal``,
        ``cmd/safe``), so each update replaces the previous arrows.
        """
        self._require_open()
        topic = topic or self.outputs.arrows
        times, secs, nsecs = _stamps(times_ns)
        k = len(times)
        origin = _rows(origins_m, k, 3, "origins_m")
        rows = [origin]
        speeds = []
        arrow_time_s = float(arrow_time_s)
        if k and arrow_time_s == 0.0:
            raise ZeroDivisionError("float division by zero")  # the speed, length / time
        if self._ros:  # CDR markers, as every topic of a ROS 2 log (rosbag2 plays no file of mixed encodings)
            v = [_rows(x, k, 3, n) for n, x in (("nominal_mps", nominal_mps), ("safe_mps", safe_mps))]
            encoder, channel_id = self._ros_channel(topic, ARROWS_TYPE, OUTPUT_MSGDEFS[ARROWS_TYPE])
            for values in (origin, *v):
                self._refuse_non_finite(topic, values)
            tips = [origin + arrow_time_s * x for x in v]
            self._add_payloads(
                channel_id, topic, times, *markers_cdr_block(encoder, frame_id, secs, nsecs, origin, *tips)
            )
            return
        for name, velocity in (("nominal_mps", nominal_mps), ("safe_mps", safe_mps)):
            length, shaft, head, quat = arrow_geometry(_rows(velocity, k, 3, name), arrow_time_s)
            rows.append(np.column_stack([quat, shaft, head]))
            with np.errstate(all="ignore"):
                speeds.append(str_texts(length / arrow_time_s, "{:.3f}".format))
        channel_id = self._json_channel(topic, "foxglove.SceneUpdate")
        for values in rows:
            self._refuse_non_finite(topic, values)
        # one template for the whole message; every number is rendered column by column
        o = [float_texts(c) for c in origin.T]
        a = [float_texts(c) for c in rows[1].T]
        b = [float_texts(c) for c in rows[2].T]
        st, nst = int_texts(secs), int_texts(nsecs)
        columns = [st, nst, speeds[0], *o, *a, st, nst, speeds[1], *o, *b]
        self._add_rendered(channel_id, channel_id, times, arrows_template(frame_id), columns)

    # -- blocks of messages
    def _add_payloads(self, channel_id: int, key, times, payload: np.ndarray, offsets: np.ndarray) -> None:
        """Messages ``payload[offsets[i]:offsets[i + 1]]`` at ``times[i]`` (also the publish time)
        on ``channel_id``, numbered on in sequence ``key`` (see _count)."""
        from ._record_kernels import pack_records

        head = self._headers(channel_id, key, times)
        self._mcap.add_block(*pack_records(payload, np.asarray(offsets, np.int64), *head), head[0], head[2])

    def _add_rendered(self, channel_id: int, key, times, template: str, columns: list[Texts]) -> None:
        """:meth:`_add_payloads` of the JSON payloads ``template`` % the texts ``columns``."""
        from ._record_kernels import render_records

        head = self._headers(channel_id, key, times)
        pieces, piece_off, table, table_off, index = render_args(template, columns)
        step = 8192  # slices that stay in cache, and whose chunks compress while the next renders
        for a in range(0, index.shape[1], step):
            part = tuple(h[a : a + step] for h in head)
            records = render_records(pieces, piece_off, table, table_off, index[:, a : a + step], *part)
            self._mcap.add_block(*records, part[0], part[2])

    def _headers(self, channel_id: int, key, times) -> tuple:
        """(channel, sequence, log time, publish time) (n,) int64 of n new messages; the
        sequence numbers are taken (see _count)."""
        t = np.asarray(times, dtype=np.int64)
        n = len(t)
        first = self._sequence.get(key, 0)
        self._sequence[key] = first + n
        self.message_count += n
        seq = (np.arange(n, dtype=np.int64) + first) & 0xFFFFFFFF  # uint32 in the record
        return np.full(n, channel_id, np.int64), seq, t, t
