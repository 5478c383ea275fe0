"""Flight-log I/O: MCAP files with JSON (JSON-schema) or ROS 2 (CDR) messages.

The format is documented in ``docs/log-format.md``. In short, a log holds the drone pose,
the policy's velocity command, the perceived pose of the next gate (with its error
bounds) and, for simulated logs, the true gate poses:

=================== ============================ ==========================================
default topic       JSON schema                  ROS 2 type (CDR)
=================== ============================ ==========================================
``/drone/pose``     ``foxglove.PoseInFrame``     ``geometry_msgs/msg/PoseStamped`` or
                                                 ``nav_msgs/msg/Odometry``
``/policy/cmd``     ``sbc.VelocityCommand``      ``geometry_msgs/msg/TwistStamped`` or
                                                 ``nav_msgs/msg/Odometry`` (twist)
``/perception/gate`` ``sbc.GateEstimate``        ``geometry_msgs/msg/PoseStamped``, frame_id
                                                 ``"drone/gate_<id>"`` or ``"world/gate_<id>"``
``/truth/gates``    ``sbc.GateTruth``            ``geometry_msgs/msg/PoseStamped``, one per gate
=================== ============================ ==========================================

Reading is one linear pass over the records (no summary section needed), so a truncated
or partly corrupted file yields what is readable and a warning saying where it stopped.
Every chunk's declared decompressed size is checked *before* anything is decompressed, and
decompression is bounded by it, so a crafted file cannot make the reader allocate more
than :data:`MAX_CHUNK_BYTES`.

Times are integer nanoseconds (MCAP ``log_time``); quaternions are ``(x, y, z, w)``.
"""

from __future__ import annotations

import io
import json
import math
import re
import struct
import warnings
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .atomic import atomic_path
from .errors import InputError, LogError

__all__ = [
    "LogTopics",
    "OutputTopics",
    "DEFAULT_TOPICS",
    "DEFAULT_OUTPUTS",
    "ChannelInfo",
    "LogMessage",
    "FlightLog",
    "LogWriter",
    "LogWarning",
    "read_log",
    "iter_log_messages",
    "inspect_log",
    "load_schema",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "JSON_SCHEMAS",
    "ROS2_MSGDEFS",
]

# A chunk may not declare more than this decompressed size: the default mcap writer makes
# 1 MiB chunks, so anything near this is either a crafted file or not a flight log.
MAX_CHUNK_BYTES = 1 << 30
# ... nor expand more than this many times its compressed size (zstd on JSON gives ~10-50x);
# below MAX_RATIO_FLOOR_BYTES the ratio is not checked, since tiny chunks can compress oddly.
MAX_CHUNK_RATIO = 1000
MAX_RATIO_FLOOR_BYTES = 1 << 20

_MAGIC = b"\x89MCAP0\r\n"
_NS = 1_000_000_000

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x06, 0x0C, 0x0F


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
    skipped : dict, topic -> messages skipped (non-finite values or undecodable)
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


# --------------------------------------------------------------------------- schemas

#: JSON schema names this module writes; the texts are files in ``sbc_cli/schemas/``.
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
def _schema_bytes(name: str) -> bytes:
    if name not in JSON_SCHEMAS:
        raise InputError(f"no JSON schema named {name!r}")
    text = resources.files("sbc_cli").joinpath("schemas", f"{name}.json").read_bytes()
    # minified: the summary section repeats schemas uncompressed (SceneUpdate is ~50 kB pretty)
    return json.dumps(json.loads(text), separators=(",", ":")).encode()


def load_schema(name: str) -> dict:
    """Return the JSON schema ``name`` (one of :data:`JSON_SCHEMAS`) as a dict."""
    return json.loads(_schema_bytes(name))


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
    "geometry_msgs/msg/TwistStamped": _msgdef(
        "std_msgs/Header header\nTwist twist\n", _HEADER, _TIME, _TWIST, _VEC3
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

_POSE_TYPES = {
    "json": ("foxglove.PoseInFrame",),
    "cdr": ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"),
}
_CMD_TYPES = {
    "json": ("sbc.VelocityCommand",),
    "cdr": ("geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry"),
}
_GATE_TYPES = {"json": ("sbc.GateEstimate",), "cdr": ("geometry_msgs/msg/PoseStamped",)}
_TRUTH_TYPES = {"json": ("sbc.GateTruth",), "cdr": ("geometry_msgs/msg/PoseStamped",)}

# ROS 2 frame names accepted for the command frame
_WORLD_FRAMES = {"world", "map", "odom"}
_BODY_FRAMES = {"body", "base_link", "drone"}
_GATE_FRAME_RE = re.compile(r"^(world|drone)/gate_(\d+)$")

#: MCAP metadata record with the gate-estimate error bounds of a ROS 2 log
BOUNDS_METADATA = "sbc.gate_error_bounds"


def _canonical_type(name: str) -> str:
    # ROS 1 style names ("geometry_msgs/PoseStamped") mean the same ROS 2 type
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and "." not in name else name


# --------------------------------------------------------------------------- scanning


class _ChunkDamaged(Exception):
    """A chunk cannot be decompressed or parsed; the records after it may still be."""


@dataclass
class _ScanState:
    """What one linear pass learned besides the messages."""

    path: Path
    size: int = 0
    profile: str = ""
    library: str = ""
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False
    stopped: str | None = None
    problems: list[str] = field(default_factory=list)
    unknown_channel: int = 0

    def stop(self, offset: int, reason: str) -> None:
        self.stopped = f"read {self.messages} messages, stopped at byte offset {offset}: {reason}"

    def warnings(self) -> list[str]:
        out = list(self.problems)
        if self.unknown_channel:
            out.append(f"skipped {self.unknown_channel} messages on channels never defined")
        if self.stopped:
            out.append(self.stopped)
        return out


def _bounded_read(read, budget: int, partial: bool = False) -> bytes:
    # read() in pieces: asking for the whole budget at once would allocate it up front
    parts, total = [], 0
    while total < budget:
        try:
            piece = read(min(1 << 20, budget - total))
        except Exception:
            if partial:  # a cut-off stream: keep what came out before the cut
                break
            raise
        if not piece:
            break
        parts.append(piece)
        total += len(piece)
    return b"".join(parts)


def _inflate(chunk, offset: int, path: Path, partial_of: int | None = None) -> bytes:
    """Decompress a chunk's records, refusing absurd declared sizes before allocating.

    ``partial_of`` is the record length of a chunk cut off by truncation: then whatever
    prefix of the records decompresses is returned, without the size and CRC checks.
    """
    partial = partial_of is not None
    declared = chunk.uncompressed_size
    packed = partial_of if partial else len(chunk.data)
    if declared > MAX_CHUNK_BYTES or (
        declared > MAX_RATIO_FLOOR_BYTES and declared > MAX_CHUNK_RATIO * max(packed, 1)
    ):
        raise LogError(
            f"chunk at byte offset {offset} declares {declared} bytes decompressed from "
            f"{packed} (limit {MAX_CHUNK_BYTES} bytes, {MAX_CHUNK_RATIO}x); refusing to "
            "decompress (corrupted file or decompression bomb)",
            path,
        )
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        import zstandard

        # stream_reader, not decompress(): decompress() allocates whatever content size
        # the zstd frame header claims, which a crafted file can set to anything
        try:
            with zstandard.ZstdDecompressor().stream_reader(
                io.BytesIO(chunk.data), read_across_frames=True
            ) as reader:
                data = _bounded_read(reader.read, declared + 1, partial)
        except zstandard.ZstdError as exc:
            raise _ChunkDamaged(f"zstd: {exc}") from exc
    elif chunk.compression == "lz4":
        import lz4.frame

        try:
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=declared + 1)
        except RuntimeError as exc:
            raise _ChunkDamaged(f"lz4: {exc}") from exc
    else:
        raise _ChunkDamaged(f"unsupported compression {chunk.compression!r}")
    if partial:
        return data[:declared]
    if len(data) != declared:
        raise _ChunkDamaged(
            f"decompressed to {len(data)}{'+' if len(data) > declared else ''} bytes, "
            f"declared {declared}"
        )
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _ChunkDamaged("CRC mismatch")
    return data


def _chunk_records(data: bytes, partial: bool = False) -> list:
    """Schema, Channel and Message records inside decompressed chunk ``data``.

    A record that does not fit is damage, except with ``partial`` (a cut-off chunk), where
    the records before it are returned.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Message, Schema

    records, pos, end = [], 0, len(data)
    while pos < end:
        if end - pos < 9:
            if partial:
                break
            raise _ChunkDamaged(f"{end - pos} stray bytes at the end")
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if length > end - pos - 9:
            if partial:
                break
            raise _ChunkDamaged(f"inner record (opcode 0x{opcode:02x}) longer than the chunk")
        stream = ReadDataStream(io.BytesIO(data[pos + 9 : pos + 9 + length]))
        try:
            if opcode == _OP_MESSAGE:
                records.append(Message.read(stream, length))
            elif opcode == _OP_SCHEMA:
                records.append(Schema.read(stream))
            elif opcode == _OP_CHANNEL:
                records.append(Channel.read(stream))
        except Exception as exc:  # struct.error, EndOfFile, UnicodeDecodeError
            raise _ChunkDamaged(f"bad inner record (opcode 0x{opcode:02x}): {exc!r}") from exc
        pos += 9 + length
    return records


def _scan(path: Path, state: _ScanState) -> Iterator[Any]:
    """Yield every Message record of the data section in file order.

    Schemas, channels and metadata go into ``state``. A damaged chunk is skipped (its
    framing is intact, so the next record can still be found); damaged framing stops the
    scan. Either way the reason is recorded in ``state`` rather than raised, so callers
    keep whatever was readable.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema

    try:
        f = open(path, "rb")
    except OSError as exc:
        raise LogError(f"cannot open: {exc.strerror or exc}", path) from exc
    with f:
        state.size = f.seek(0, io.SEEK_END)
        f.seek(0)
        if f.read(8) != _MAGIC:
            raise LogError("not an MCAP file (bad magic bytes at the start)", path)
        offset = 8
        while True:
            head = f.read(9)
            if len(head) == 0:
                state.stop(offset, "file ends without a data-end record (truncated)")
                return
            if len(head) < 9:
                state.stop(offset, "file ends inside a record header (truncated)")
                return
            opcode, length = struct.unpack("<BQ", head)
            remaining = state.size - offset - 9
            if length > remaining:
                why = (
                    f"record (opcode 0x{opcode:02x}) claims {length} bytes but only "
                    f"{remaining} remain (truncated or corrupted)"
                )
                if opcode == _OP_CHUNK:
                    # the usual truncation: recover the messages of the cut-off last chunk
                    recovered = 0
                    try:
                        chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(remaining))))
                        for record in _chunk_records(
                            _inflate(chunk, offset, path, partial_of=length), partial=True
                        ):
                            if isinstance(record, Message):
                                recovered += 1
                            yield from _keep(record, state)
                    except LogError:
                        raise
                    except Exception:  # noqa: BLE001 - nothing more is readable
                        pass
                    why += f"; recovered {recovered} messages from the cut-off chunk"
                state.stop(offset, why)
                return
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == _OP_MESSAGE:
                    records = [Message.read(stream, length)]
                elif opcode == _OP_CHUNK:
                    chunk = Chunk.read(stream)
                    (declared_data,) = struct.unpack_from(
                        "<Q", body, 32 + len(chunk.compression.encode())
                    )
                    if declared_data != len(chunk.data):
                        raise _ChunkDamaged(f"chunk data length {declared_data} exceeds the record")
                    records = _chunk_records(_inflate(chunk, offset, path))
                elif opcode == _OP_SCHEMA:
                    records = [Schema.read(stream)]
                elif opcode == _OP_CHANNEL:
                    records = [Channel.read(stream)]
                elif opcode == _OP_METADATA:
                    meta = Metadata.read(stream)
                    state.metadata[meta.name] = dict(meta.metadata)
                    records = []
                elif opcode == _OP_HEADER:
                    header = Header.read(stream)
                    state.profile, state.library = header.profile, header.library
                    records = []
                elif opcode in (_OP_DATA_END, _OP_FOOTER):
                    # the data section is over; the summary repeats what we have already
                    state.complete = True
                    return
                else:
                    records = []  # indexes, attachments, unknown: not needed
            except _ChunkDamaged as exc:
                state.problems.append(f"skipped the chunk at byte offset {offset}: {exc}")
                records = []
            except LogError:
                raise
            except Exception as exc:  # corrupt record body (struct.error, EndOfFile, UnicodeError)
                state.stop(offset, f"corrupted record (opcode 0x{opcode:02x}): {exc!r}")
                return
            for record in records:
                yield from _keep(record, state)
            offset += 9 + length


def _keep(record, state: _ScanState) -> Iterator[Any]:
    """File a Schema or Channel in ``state``; yield a Message whose channel is known."""
    from mcap.records import Channel, Message, Schema

    if isinstance(record, Schema):
        state.schemas[record.id] = record
    elif isinstance(record, Channel):
        state.channels[record.id] = record
    elif isinstance(record, Message):
        if record.channel_id not in state.channels:
            state.unknown_channel += 1
            return
        state.messages += 1
        yield record


def _channel_info(state: _ScanState, channel_id: int) -> ChannelInfo:
    channel = state.channels[channel_id]
    schema = state.schemas.get(channel.schema_id)
    return ChannelInfo(
        channel_id=channel.id,
        topic=channel.topic,
        message_encoding=channel.message_encoding,
        schema_name=schema.name if schema else "",
        schema_encoding=schema.encoding if schema else "",
        schema_data=bytes(schema.data) if schema else b"",
        metadata=dict(channel.metadata),
    )


class _Decoders:
    """Payload decoders per channel: JSON, and CDR through mcap_ros2's DecoderFactory."""

    def __init__(self, state: _ScanState):
        self._state = state
        self._by_channel: dict[int, Any] = {}
        self._ros = None

    def decode(self, message) -> Any:
        """Decode one message; raise ValueError if it cannot be."""
        decoder = self._by_channel.get(message.channel_id)
        if decoder is None:
            decoder = self._make(message.channel_id)
            self._by_channel[message.channel_id] = decoder
        try:
            return decoder(message.data)
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            raise ValueError(f"cannot decode: {exc!r}") from exc

    def _make(self, channel_id: int):
        channel = self._state.channels[channel_id]
        schema = self._state.schemas.get(channel.schema_id)
        if channel.message_encoding == "json":
            return json.loads
        if (
            channel.message_encoding == "cdr"
            and schema is not None
            and schema.encoding == "ros2msg"
        ):
            if self._ros is None:
                from mcap_ros2.decoder import DecoderFactory

                self._ros = DecoderFactory()
            try:
                return self._ros.decoder_for("cdr", schema)
            except Exception as exc:  # noqa: BLE001
                msg = f"cannot parse ROS 2 schema {schema.name!r}: {exc}"

                def fail(_data, msg=msg):
                    raise ValueError(msg)

                return fail

        def unknown(_data):
            raise ValueError(f"no decoder for encoding {channel.message_encoding!r}")

        return unknown


def _report(problems: list[str], strict: bool, path: Path, report: list[str] | None) -> None:
    if not problems:
        return
    if strict:
        raise LogError(problems[-1] if len(problems) == 1 else "; ".join(problems), path)
    if report is not None:
        report.extend(problems)
    else:
        for problem in problems:
            warnings.warn(f"{path}: {problem}", LogWarning, stacklevel=3)


def iter_log_messages(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    decode: bool = True,
    strict: bool = False,
    report: list[str] | None = None,
) -> Iterator[LogMessage]:
    """Yield every message of a log in file order, with its channel, for copying.

    Parameters
    ----------
    path : str or Path
    topics : iterable of str, optional
        Only these topics (default: all).
    decode : bool
        Decode payloads (JSON to dict, CDR to a ROS 2 message object). A message that
        cannot be decoded is still yielded, with ``payload`` None.
    strict : bool
        Raise :class:`LogError` (after yielding what was readable) if the file is
        truncated or damaged, instead of warning.
    report : list of str, optional
        If given, problems are appended to it instead of being warned about.

    Yields
    ------
    LogMessage
    """
    path = Path(path)
    wanted = None if topics is None else set(topics)
    state = _ScanState(path)
    decoders = _Decoders(state)
    infos: dict[int, ChannelInfo] = {}
    undecodable = 0
    for message in _scan(path, state):
        info = infos.get(message.channel_id)
        if info is None:
            info = infos[message.channel_id] = _channel_info(state, message.channel_id)
        if wanted is not None and info.topic not in wanted:
            continue
        payload = None
        if decode:
            try:
                payload = decoders.decode(message)
            except ValueError:
                undecodable += 1
        yield LogMessage(
            topic=info.topic,
            log_time_ns=message.log_time,
            schema_name=info.schema_name,
            encoding=info.message_encoding,
            payload=payload,
            publish_time_ns=message.publish_time,
            sequence=message.sequence,
            data=bytes(message.data),
            channel=info,
        )
    problems = state.warnings()
    if undecodable:
        problems.insert(0, f"{undecodable} messages could not be decoded (payload None)")
    _report(problems, strict, path, report)


# --------------------------------------------------------------------------- extraction


def _f(value) -> float:
    # JSON writers disagree on non-finite numbers: NaN tokens, strings or null
    return math.nan if value is None else float(value)


def _xyz(obj) -> tuple[float, float, float]:
    return (_f(_get(obj, "x")), _f(_get(obj, "y")), _f(_get(obj, "z")))


def _xyzw(obj) -> tuple[float, float, float, float]:
    return (_f(_get(obj, "x")), _f(_get(obj, "y")), _f(_get(obj, "z")), _f(_get(obj, "w")))


def _get(obj, name: str):
    if isinstance(obj, Mapping):
        return obj[name]
    return getattr(obj, name)


def _frame_of_command(name: str, where: str) -> str:
    if name in _WORLD_FRAMES:
        return "world"
    if name in _BODY_FRAMES:
        return "body"
    raise ValueError(
        f"{where}: command frame {name!r} is neither a world frame "
        f"({', '.join(sorted(_WORLD_FRAMES))}) nor a body frame ({', '.join(sorted(_BODY_FRAMES))})"
    )


def _pose_row(schema: str, p) -> tuple:
    if schema == "foxglove.PoseInFrame":
        return (*_xyz(p["pose"]["position"]), *_xyzw(p["pose"]["orientation"]))
    if schema == "nav_msgs/msg/Odometry":
        p = p.pose
    return (*_xyz(p.pose.position), *_xyzw(p.pose.orientation))


def _cmd_row(schema: str, p) -> tuple[tuple, str]:
    if schema == "sbc.VelocityCommand":
        frame = p["frame_id"]
        if frame not in ("world", "body"):
            raise ValueError(f"frame_id {frame!r} is not 'world' or 'body'")
        return _xyz(p["linear"]), frame
    if schema == "nav_msgs/msg/Odometry":
        # the twist of an Odometry message is expressed in child_frame_id
        frame = p.child_frame_id or p.header.frame_id
        return _xyz(p.twist.twist.linear), _frame_of_command(frame, "Odometry twist")
    return _xyz(p.twist.linear), _frame_of_command(p.header.frame_id, "TwistStamped")


def _gate_row(schema: str, p) -> tuple[tuple, str]:
    """(gate_id, x, y, z, qx, qy, qz, qw, bx, by, bz, byaw), frame."""
    if schema == "sbc.GateEstimate":
        frame = p["frame_id"]
        if frame not in ("world", "drone"):
            raise ValueError(f"frame_id {frame!r} is not 'world' or 'drone'")
        bounds = p["error_bounds"]
        tb = bounds["translation_m"]
        if len(tb) != 3:
            raise ValueError("error_bounds.translation_m must have 3 numbers")
        gate_id = int(p["gate_id"])
        return (
            gate_id,
            *_xyz(p["pose"]["position"]),
            *_xyzw(p["pose"]["orientation"]),
            *map(_f, tb),
            _f(bounds["yaw_deg"]),
        ), frame
    match = _GATE_FRAME_RE.match(p.header.frame_id)
    if not match:
        raise ValueError(
            f"frame_id {p.header.frame_id!r} is not 'drone/gate_<id>' or 'world/gate_<id>'"
        )
    nan = math.nan
    return (
        int(match.group(2)),
        *_xyz(p.pose.position),
        *_xyzw(p.pose.orientation),
        nan,
        nan,
        nan,
        nan,
    ), match.group(1)


def _truth_rows(schema: str, p) -> list[tuple]:
    if schema == "sbc.GateTruth":
        return [
            (int(g["gate_id"]), *_xyz(g["pose"]["position"]), *_xyzw(g["pose"]["orientation"]))
            for g in p["gates"]
        ]
    match = _GATE_FRAME_RE.match(p.header.frame_id)
    if not match or match.group(1) != "world":
        raise ValueError(f"frame_id {p.header.frame_id!r} is not 'world/gate_<id>'")
    return [(int(match.group(2)), *_xyz(p.pose.position), *_xyzw(p.pose.orientation))]


def _fmt_ns(ns: int) -> str:
    return f"{ns / _NS:.9f} s"


def read_log(
    path: str | Path,
    topics: LogTopics = DEFAULT_TOPICS,
    *,
    strict: bool = False,
) -> FlightLog:
    """Read a flight log into whole arrays.

    Parameters
    ----------
    path : str or Path
        An MCAP file (JSON or ROS 2 encoding, see ``docs/log-format.md``).
    topics : LogTopics
        Topic names; ``gate`` / ``truth`` None are not read. The truth topic is optional.
    strict : bool
        Raise on a truncated or damaged file and on skipped messages instead of
        returning what was readable with ``warnings`` filled in.

    Returns
    -------
    FlightLog

    Raises
    ------
    LogError
        Not an MCAP file; a needed topic is missing (the message lists the topics present);
        a topic has an unknown schema or encoding; the log has no commands; times go
        backwards on a topic; a chunk declares an absurd decompressed size.
    """
    path = Path(path)
    state = _ScanState(path)
    decoders = _Decoders(state)
    roles = {"pose": topics.pose, "command": topics.command}
    if topics.gate:
        roles["gate"] = topics.gate
    if topics.truth:
        roles["truth"] = topics.truth
    by_topic = {topic: role for role, topic in roles.items()}
    allowed = {
        "pose": _POSE_TYPES,
        "command": _CMD_TYPES,
        "gate": _GATE_TYPES,
        "truth": _TRUTH_TYPES,
    }

    rows: dict[str, list] = {role: [] for role in roles}
    times: dict[str, list[int]] = {role: [] for role in roles}
    frames: dict[str, set[str]] = {role: set() for role in roles}
    schema_of: dict[str, str] = {}
    skipped: dict[str, int] = {}
    reasons: dict[str, str] = {}
    last_time: dict[str, tuple[int, int]] = {}
    counts: dict[str, int] = {}
    checked: dict[int, str] = {}  # channel id -> canonical type, once validated
    command_info: ChannelInfo | None = None

    def skip(topic: str, why: str) -> None:
        skipped[topic] = skipped.get(topic, 0) + 1
        reasons.setdefault(topic, why)

    for message in _scan(path, state):
        channel = state.channels[message.channel_id]
        topic = channel.topic
        counts[topic] = counts.get(topic, 0) + 1
        role = by_topic.get(topic)
        if role is None:
            continue
        kind = checked.get(channel.id)
        if kind is None:
            info = _channel_info(state, channel.id)
            kind = _canonical_type(info.schema_name)
            ok = allowed[role].get(info.message_encoding, ())
            if kind not in ok or (
                info.message_encoding == "cdr" and info.schema_encoding != "ros2msg"
            ):
                expected = ", ".join(
                    f"{n} ({e})" for e, names in allowed[role].items() for n in names
                )
                raise LogError(
                    f"topic {topic} has unknown schema {info.schema_name!r} "
                    f"(schema encoding {info.schema_encoding!r}, message encoding "
                    f"{info.message_encoding!r}); expected one of: {expected}",
                    path,
                )
            if schema_of.setdefault(role, kind) != kind:
                raise LogError(
                    f"topic {topic} mixes schemas {schema_of[role]!r} and {kind!r}", path
                )
            if role == "command":
                command_info = info
            checked[channel.id] = kind
        # time order is checked on every message, readable or not
        index = counts[topic] - 1
        previous = last_time.get(topic)
        backwards = previous is not None and (
            message.log_time < previous[1]
            or (message.log_time == previous[1] and role in ("pose", "command"))
        )
        if backwards:
            raise LogError(
                f"time does not increase on {topic}: message {index} at "
                f"{_fmt_ns(message.log_time)} "
                f"follows message {previous[0]} at {_fmt_ns(previous[1])}",
                path,
            )
        last_time[topic] = (index, message.log_time)
        try:
            payload = decoders.decode(message)
            if role == "pose":
                new, frame = [_pose_row(kind, payload)], None
            elif role == "command":
                row, frame = _cmd_row(kind, payload)
                new = [row]
            elif role == "gate":
                row, frame = _gate_row(kind, payload)
                new = [row]
            else:
                new, frame = _truth_rows(kind, payload), None
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            skip(topic, f"malformed message ({exc})")
            continue
        values = np.asarray(new, dtype=float)
        finite = values if role != "gate" else values[:, :8]  # bounds may be NaN = unknown
        if not np.all(np.isfinite(finite)):
            skip(topic, "non-finite values")
            continue
        if frame is not None:
            frames[role].add(frame)
        rows[role].extend(new)
        times[role].extend([message.log_time] * len(new))

    present = sorted(counts)
    # a missing topic in a damaged file is most likely the damage: say so
    damage = "; ".join(state.warnings())
    damage = f"; the file is damaged: {damage}" if damage else ""
    for role in ("pose", "command", "gate"):
        if role in roles and roles[role] not in counts:
            listed = ", ".join(present) if present else "none"
            what = "velocity commands" if role == "command" else f"{role} messages"
            raise LogError(
                f"no {what}: topic {roles[role]} is missing (topics present: {listed}){damage}",
                path,
            )
    if not rows["command"]:
        raise LogError(
            f"no usable velocity commands on {topics.command} "
            f"({skipped.get(topics.command, 0)} skipped: "
            f"{reasons.get(topics.command, 'none read')}){damage}",
            path,
        )
    for role in ("command", "gate"):
        if len(frames.get(role, ())) > 1:
            raise LogError(f"topic {roles[role]} mixes frames {sorted(frames[role])}", path)

    problems = [
        f"skipped {n} messages on {topic}: {reasons[topic]}" for topic, n in sorted(skipped.items())
    ] + state.warnings()
    if strict and problems:
        raise LogError("; ".join(problems), path)

    def arr(role: str, width: int) -> np.ndarray:
        return np.asarray(rows.get(role) or np.empty((0, width)), dtype=float).reshape(-1, width)

    pose = arr("pose", 7)
    cmd = arr("command", 3)
    gate = arr("gate", 12)
    truth = arr("truth", 8)
    metadata = state.metadata
    bounds = metadata.get(BOUNDS_METADATA)
    if bounds and len(gate) and np.isnan(gate[:, 8:]).all():
        # ROS 2 logs keep the error bounds in one metadata record
        try:
            tb = [float(v) for v in bounds["translation_m"].split(",")]
            gate[:, 8:11] = tb
            gate[:, 11] = float(bounds["yaw_deg"])
        except (KeyError, ValueError):
            problems.append(f"metadata {BOUNDS_METADATA} is malformed; gate error bounds unknown")
    # the truth topic lists every gate; keep the latest pose per gate id
    if len(truth):
        latest = {int(r[0]): r for r in truth}
        truth = np.asarray([latest[k] for k in sorted(latest)])
    infos = tuple(_channel_info(state, cid) for cid in sorted(state.channels))
    assert command_info is not None
    return FlightLog(
        path=path,
        pose_time_ns=np.asarray(times["pose"], dtype=np.int64),
        pose_position_m=pose[:, 0:3],
        pose_quat_xyzw=pose[:, 3:7],
        cmd_time_ns=np.asarray(times["command"], dtype=np.int64),
        cmd_velocity_mps=cmd,
        cmd_frame=next(iter(frames["command"])),
        gate_time_ns=np.asarray(times.get("gate", []), dtype=np.int64),
        gate_id=gate[:, 0].astype(np.int64),
        gate_position_m=gate[:, 1:4],
        gate_quat_xyzw=gate[:, 4:8],
        gate_frame=next(iter(frames.get("gate") or {""})),
        gate_translation_bound_m=gate[:, 8:11],
        gate_yaw_bound_deg=gate[:, 11],
        truth_gate_id=truth[:, 0].astype(np.int64),
        truth_position_m=truth[:, 1:4],
        truth_quat_xyzw=truth[:, 4:8],
        encoding="ros2" if command_info.message_encoding == "cdr" else "json",
        channels=infos,
        command_channel=command_info,
        message_counts=counts,
        skipped=skipped,
        metadata=metadata,
        warnings=tuple(problems),
    )


def inspect_log(path: str | Path) -> dict:
    """Summarise a log without decoding it: topics, schemas, encodings, counts, time range.

    Returns
    -------
    dict
        ``path``, ``size_bytes``, ``profile``, ``library``, ``complete`` (the data section
        ended properly), ``message_count``, ``start_time_ns``, ``end_time_ns``,
        ``duration_s``, ``topics`` (sorted), ``schemas`` (sorted names), ``encodings``
        (sorted message encodings), ``channels`` (one dict per channel: ``topic``,
        ``schema``, ``schema_encoding``, ``message_encoding``, ``message_count``,
        ``start_time_ns``, ``end_time_ns``), ``metadata`` and ``warnings``.
    """
    path = Path(path)
    state = _ScanState(path)
    per: dict[int, list[int]] = {}  # channel id -> [count, first, last]
    for message in _scan(path, state):
        entry = per.get(message.channel_id)
        if entry is None:
            per[message.channel_id] = [1, message.log_time, message.log_time]
        else:
            entry[0] += 1
            entry[1] = min(entry[1], message.log_time)
            entry[2] = max(entry[2], message.log_time)
    channels = []
    for cid in sorted(state.channels):
        info = _channel_info(state, cid)
        count, first, last = per.get(cid, [0, None, None])
        channels.append(
            {
                "topic": info.topic,
                "schema": info.schema_name,
                "schema_encoding": info.schema_encoding,
                "message_encoding": info.message_encoding,
                "message_count": count,
                "start_time_ns": first,
                "end_time_ns": last,
            }
        )
    channels.sort(key=lambda c: (c["topic"], c["schema"]))
    starts = [c["start_time_ns"] for c in channels if c["start_time_ns"] is not None]
    ends = [c["end_time_ns"] for c in channels if c["end_time_ns"] is not None]
    start, end = (min(starts), max(ends)) if starts else (None, None)
    return {
        "path": str(path),
        "size_bytes": state.size,
        "profile": state.profile,
        "library": state.library,
        "complete": state.complete,
        "message_count": state.messages,
        "start_time_ns": start,
        "end_time_ns": end,
        "duration_s": 0.0 if start is None else (end - start) / _NS,
        "topics": sorted({c["topic"] for c in channels}),
        "schemas": sorted({c["schema"] for c in channels if c["schema"]}),
        "encodings": sorted({c["message_encoding"] for c in channels}),
        "channels": channels,
        "metadata": state.metadata,
        "warnings": state.warnings(),
    }


# --------------------------------------------------------------------------- writing


def _stamp(time_ns: int) -> dict:
    time_ns = int(time_ns)
    if time_ns < 0:
        raise LogError(f"negative timestamp {time_ns} ns")
    return {"sec": time_ns // _NS, "nsec": time_ns % _NS}


def _ros_stamp(time_ns: int) -> dict:
    stamp = _stamp(time_ns)
    return {"sec": stamp["sec"], "nanosec": stamp["nsec"]}


def _vec(v) -> dict:
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return {"x": x, "y": y, "z": z}


def _quat(q) -> dict:
    x, y, z, w = (float(c) for c in np.asarray(q, dtype=float).reshape(4))
    return {"x": x, "y": y, "z": z, "w": w}


def _num_or_null(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _arrow_quat(direction: np.ndarray) -> np.ndarray:
    """(x, y, z, w) rotating +x onto ``direction`` (3,); identity for a zero vector."""
    n = np.linalg.norm(direction)
    if n < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    d = direction / n
    # half-way quaternion between +x and d: (x × d, 1 + x·d), normalised
    q = np.array([0.0, -d[2], d[1], 1.0 + d[0]])
    if q[3] < 1e-9:  # d is -x: any half turn about an axis normal to x
        return np.array([0.0, 0.0, 1.0, 0.0])
    return q / np.linalg.norm(q)


_RED = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
_GREEN = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}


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
        (mcap Writer, empty profile) or ROS 2 CDR (mcap_ros2 Writer, ``ros2`` profile).
        The filter's diagnostics and scene arrows are JSON in both (Foxglove schemas).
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
        self._mcap = None  # mcap.writer.Writer: JSON channels and raw copies
        self._ros = None  # mcap_ros2.writer.Writer, in ros2 mode
        self._json_schema_ids: dict[str, int] = {}
        self._channels: dict[tuple, int] = {}
        self._ros_schemas: dict[tuple[str, str], Any] = {}
        self._raw_schemas: dict[tuple, int] = {}
        self._sequence: dict[int | str, int] = {}
        self.message_count = 0

    # -- lifecycle
    def __enter__(self) -> LogWriter:
        from mcap.writer import CompressionType

        compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[self._compression]
        self._atomic = atomic_path(self.path, self._force)
        tmp = self._atomic.__enter__()
        try:
            self._file = open(tmp, "wb")
            if self.encoding == "ros2":
                from mcap_ros2.writer import Writer as Ros2Writer

                self._ros = Ros2Writer(
                    self._file, chunk_size=self._chunk_size, compression=compression
                )
                # the ROS 2 writer has no public way to add non-CDR channels or raw
                # messages; its underlying mcap Writer is the same file and stream
                self._mcap = getattr(self._ros, "_writer", None)
                if self._mcap is None:
                    raise LogError("this mcap-ros2-support version has no underlying mcap writer")
            else:
                from mcap.writer import Writer

                self._mcap = Writer(
                    self._file, chunk_size=self._chunk_size, compression=compression
                )
                self._mcap.start(profile="", library="sbc")
            self._mcap.add_metadata(
                "sbc.log", {"format": "sbc-flight-log", "version": "1", "encoding": self.encoding}
            )
        except BaseException as exc:
            self._abort(exc)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None:
            self._abort(exc)
            return
        try:
            (self._ros or self._mcap).finish()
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

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add an MCAP metadata record (string keys and values)."""
        self._require_open()
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_json(self, topic: str, schema_name: str, payload: dict, time_ns: int) -> None:
        """Write one JSON message with one of :data:`JSON_SCHEMAS` on ``topic``."""
        self._require_open()
        key = ("json", topic, schema_name)
        channel_id = self._channels.get(key)
        if channel_id is None:
            schema_id = self._json_schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(
                    schema_name, "jsonschema", _schema_bytes(schema_name)
                )
                self._json_schema_ids[schema_name] = schema_id
            channel_id = self._mcap.register_channel(topic, "json", schema_id)
            self._channels[key] = channel_id
        try:
            data = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
        except ValueError as exc:
            raise LogError(f"cannot write a non-finite value on {topic}: {exc}", self.path) from exc
        self._mcap.add_message(
            channel_id,
            log_time=int(time_ns),
            data=data,
            publish_time=int(time_ns),
            sequence=self._count(channel_id),
        )

    def write_ros2(
        self, topic: str, type_name: str, message: dict, time_ns: int, msgdef: str | None = None
    ) -> None:
        """Write one ROS 2 (CDR) message; ``msgdef`` defaults to :data:`ROS2_MSGDEFS`."""
        self._require_open()
        if self._ros is None:
            raise LogError(
                f"cannot write ROS 2 type {type_name} into a JSON log (use encoding='ros2')",
                self.path,
            )
        msgdef = msgdef if msgdef is not None else ROS2_MSGDEFS[type_name]
        schema = self._ros_schemas.get((type_name, msgdef))
        if schema is None:
            schema = self._ros_schemas[(type_name, msgdef)] = self._ros.register_msgdef(
                type_name, msgdef
            )
        for v in _leaf_numbers(message):
            if not math.isfinite(v):
                raise LogError(f"cannot write a non-finite value on {topic}", self.path)
        self._ros.write_message(
            topic,
            schema,
            message,
            log_time=int(time_ns),
            publish_time=int(time_ns),
            sequence=self._count(topic),
        )

    def copy_message(self, message: LogMessage) -> None:
        """Copy a message from :func:`iter_log_messages` unchanged (same channel, schema, bytes)."""
        self._require_open()
        ch = message.channel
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
                    else self._mcap.register_schema(
                        ch.schema_name, ch.schema_encoding, ch.schema_data
                    )
                )
                self._raw_schemas[schema_key] = schema_id
            channel_id = self._mcap.register_channel(
                ch.topic, ch.message_encoding, schema_id, dict(ch.metadata)
            )
            self._channels[key] = channel_id
        self._count(channel_id)
        self._mcap.add_message(
            channel_id,
            log_time=message.log_time_ns,
            data=message.data,
            publish_time=message.publish_time_ns,
            sequence=message.sequence,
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
        """Write the drone pose (world frame): position (3,) m, orientation (4,) x, y, z, w."""
        topic = topic or self.topics.pose
        pose = {"position": _vec(position_m), "orientation": _quat(quat_xyzw)}
        if self.encoding == "json":
            self.write_json(
                topic,
                "foxglove.PoseInFrame",
                {"timestamp": _stamp(time_ns), "frame_id": "world", "pose": pose},
                time_ns,
            )
        elif ros2_type == "nav_msgs/msg/Odometry":
            self.write_ros2(
                topic, ros2_type, _odometry(time_ns, "world", "body", pose, (0, 0, 0)), time_ns
            )
        else:
            self.write_ros2(
                topic,
                "geometry_msgs/msg/PoseStamped",
                {"header": {"stamp": _ros_stamp(time_ns), "frame_id": "world"}, "pose": pose},
                time_ns,
            )

    def write_command(
        self,
        time_ns: int,
        velocity_mps,
        frame: str,
        *,
        topic: str | None = None,
        like: ChannelInfo | None = None,
    ) -> None:
        """Write a velocity command (3,) m/s in ``frame`` ("world" or "body").

        ``like`` is the channel of an input command: the message is then written with the
        same encoding and type (and, for ROS 2, the same message definition text).
        """
        topic = topic or self.topics.command
        if frame not in ("world", "body"):
            raise InputError(f"command frame must be 'world' or 'body', not {frame!r}")
        kind = (
            _canonical_type(like.schema_name)
            if like is not None
            else (
                "sbc.VelocityCommand"
                if self.encoding == "json"
                else "geometry_msgs/msg/TwistStamped"
            )
        )
        msgdef = (
            like.schema_data.decode()
            if like is not None and like.schema_encoding == "ros2msg"
            else None
        )
        if kind == "sbc.VelocityCommand":
            self.write_json(
                topic,
                kind,
                {"timestamp": _stamp(time_ns), "frame_id": frame, "linear": _vec(velocity_mps)},
                time_ns,
            )
        elif kind == "geometry_msgs/msg/TwistStamped":
            self.write_ros2(
                topic,
                like.schema_name if like else kind,
                {
                    "header": {"stamp": _ros_stamp(time_ns), "frame_id": frame},
                    "twist": {"linear": _vec(velocity_mps), "angular": _vec((0, 0, 0))},
                },
                time_ns,
                msgdef,
            )
        elif kind == "nav_msgs/msg/Odometry":
            pose = {"position": _vec((0, 0, 0)), "orientation": _quat((0, 0, 0, 1))}
            self.write_ros2(
                topic,
                like.schema_name if like else kind,
                _odometry(time_ns, "world", frame, pose, velocity_mps),
                time_ns,
                msgdef,
            )
        else:
            raise LogError(f"cannot write a command like schema {kind!r}", self.path)

    def write_safe_command(
        self,
        time_ns: int,
        velocity_mps,
        frame: str,
        *,
        like: ChannelInfo | None = None,
        topic: str | None = None,
    ) -> None:
        """Write the filter's safe command, same type as the input command ``like``."""
        self.write_command(
            time_ns, velocity_mps, frame, topic=topic or self.outputs.safe_command, like=like
        )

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

        In ROS 2 logs the bounds are not per message: write them once with
        :meth:`write_gate_error_bounds`.
        """
        topic = topic or self.topics.gate
        if frame not in ("world", "drone"):
            raise InputError(f"gate estimate frame must be 'world' or 'drone', not {frame!r}")
        pose = {"position": _vec(position_m), "orientation": _quat(quat_xyzw)}
        if self.encoding == "json":
            bounds = [float(b) for b in np.asarray(translation_bound_m, dtype=float).reshape(3)]
            self.write_json(
                topic,
                "sbc.GateEstimate",
                {
                    "timestamp": _stamp(time_ns),
                    "gate_id": int(gate_id),
                    "frame_id": frame,
                    "pose": pose,
                    "error_bounds": {"translation_m": bounds, "yaw_deg": float(yaw_bound_deg)},
                },
                time_ns,
            )
        else:
            self.write_ros2(
                topic,
                "geometry_msgs/msg/PoseStamped",
                {
                    "header": {
                        "stamp": _ros_stamp(time_ns),
                        "frame_id": f"{frame}/gate_{int(gate_id)}",
                    },
                    "pose": pose,
                },
                time_ns,
            )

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

    def write_gate_truth(
        self, time_ns: int, gate_ids, positions_m, quats_xyzw, *, topic: str | None = None
    ) -> None:
        """Write the true poses of all gates: ids (g,), positions (g, 3) m, quaternions (g, 4)."""
        topic = topic or self.topics.truth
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
            self.write_json(
                topic,
                "sbc.GateTruth",
                {"timestamp": _stamp(time_ns), "frame_id": "world", "gates": gates},
                time_ns,
            )
        else:
            for i, p, q in zip(ids, pos, quat, strict=True):
                self.write_ros2(
                    topic,
                    "geometry_msgs/msg/PoseStamped",
                    {
                        "header": {
                            "stamp": _ros_stamp(time_ns),
                            "frame_id": f"world/gate_{int(i)}",
                        },
                        "pose": {"position": _vec(p), "orientation": _quat(q)},
                    },
                    time_ns,
                )

    # -- safety filter outputs (JSON in both encodings)
    def write_diagnostics(
        self,
        time_ns: int,
        *,
        d_m: float,
        h: float,
        margin: float,
        modified: bool,
        feasible: bool,
        status: str,
        gate_id: int = -1,
        topic: str | None = None,
    ) -> None:
        """Write one ``sbc.FilterDiagnostics`` message (non-finite numbers become null)."""
        self.write_json(
            topic or self.outputs.diagnostics,
            "sbc.FilterDiagnostics",
            {
                "timestamp": _stamp(time_ns),
                "gate_id": int(gate_id),
                "d_m": _num_or_null(d_m),
                "h": _num_or_null(h),
                "margin": _num_or_null(margin),
                "modified": bool(modified),
                "feasible": bool(feasible),
                "status": str(status),
            },
            time_ns,
        )

    def write_scene_arrows(
        self,
        time_ns: int,
        origin_m,
        nominal_mps,
        safe_mps,
        *,
        frame_id: str = "world",
        arrow_time_s: float = 0.25,
        topic: str | None = None,
    ) -> None:
        """Write a ``foxglove.SceneUpdate`` with the nominal (red) and safe (green) commands.

        Arrows start at ``origin_m`` (3,) and point along the velocities (3,) m/s, given in
        ``frame_id``; an arrow is ``arrow_time_s`` × |v| long (the distance flown in that
        time). Entities keep their ids (``cmd/nominal``, ``cmd/safe``), so each update
        replaces the previous arrows.
        """
        origin = np.asarray(origin_m, dtype=float).reshape(3)
        entities = []
        for name, velocity, color in (("nominal", nominal_mps, _RED), ("safe", safe_mps, _GREEN)):
            v = np.asarray(velocity, dtype=float).reshape(3)
            length = float(np.linalg.norm(v)) * arrow_time_s
            entities.append(
                {
                    "timestamp": _stamp(time_ns),
                    "frame_id": frame_id,
                    "id": f"cmd/{name}",
                    "lifetime": {"sec": 0, "nsec": 0},
                    "frame_locked": False,
                    "metadata": [{"key": "speed_mps", "value": f"{length / arrow_time_s:.3f}"}],
                    "arrows": [
                        {
                            "pose": {
                                "position": _vec(origin),
                                "orientation": _quat(_arrow_quat(v)),
                            },
                            "shaft_length": max(length - 0.15, 0.0) if length > 0.15 else length,
                            "shaft_diameter": 0.04,
                            "head_length": min(0.15, length),
                            "head_diameter": 0.1,
                            "color": color,
                        }
                    ],
                    "cubes": [],
                    "spheres": [],
                    "cylinders": [],
                    "lines": [],
                    "triangles": [],
                    "texts": [],
                    "models": [],
                }
            )
        self.write_json(
            topic or self.outputs.arrows,
            "foxglove.SceneUpdate",
            {"deletions": [], "entities": entities},
            time_ns,
        )


def _odometry(time_ns: int, frame: str, child: str, pose: dict, velocity) -> dict:
    return {
        "header": {"stamp": _ros_stamp(time_ns), "frame_id": frame},
        "child_frame_id": child,
        "pose": {"pose": pose, "covariance": [0.0] * 36},
        "twist": {
            "twist": {"linear": _vec(velocity), "angular": _vec((0, 0, 0))},
            "covariance": [0.0] * 36,
        },
    }


def _leaf_numbers(obj) -> Iterator[float]:
    if isinstance(obj, Mapping):
        for v in obj.values():
            yield from _leaf_numbers(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _leaf_numbers(v)
    elif isinstance(obj, float):
        yield obj
