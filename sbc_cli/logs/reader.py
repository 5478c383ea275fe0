"""Reading flight logs into whole arrays: :func:`read_log` (message by message: :mod:`.messages`).

In short (``docs/log-format.md`` has the details), a log holds the drone pose, the
policy's velocity command, the perceived pose of the next gate (with its error bounds)
and, for simulated logs, the true gate poses:

=================== ============================ ==========================================
default topic       JSON schema                  ROS 2 type (CDR)
=================== ============================ ==========================================
``/drone/pose``     ``foxglove.PoseInFrame``     ``geometry_msgs/msg/PoseStamped`` or
                                                 ``nav_msgs/msg/Odometry``
``/policy/cmd``     ``sbc.VelocityCommand``      ``geometry_msgs/msg/TwistStamped`` or
                                                 ``nav_msgs/msg/Odometry`` (twist)
``/perception/gate`` ``sbc.GateEstimate``        ``geometry_msgs/msg/PoseStamped`` on
                                                 ``/perception/gate/gate_<id>``, frame_id
                                                 ``base_link`` or ``world`` (old sbc logs: one
                                                 topic, frame_id ``"drone/gate_<id>"``)
``/truth/gates``    ``sbc.GateTruth``            ``/tf_static`` ``world -> gate_<id>`` (old sbc
                                                 logs: ``PoseStamped``, one per gate)
=================== ============================ ==========================================

Reading is one linear pass over the records (:class:`.scan.Scan`; no summary section
needed), so a truncated or partly corrupted file yields what is readable and a warning
saying where it stopped. Batches of messages are read by the compiled column reader
(:mod:`.columns`) where it applies, and message by message by the reference reader
(:mod:`.rows`) for the rest. Times are integer nanoseconds (MCAP ``log_time``);
quaternions are ``(x, y, z, w)``.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..errors import InputError, LogError
from ..frames import usable_quaternions
from .bag import LogSource, resolve_log, scans
from .columns import cdr_rows, cdr_stamps, cdr_standard, json_fields, json_rows
from .compression import ZSTD_MAGIC
from .decoders import Decoders as _Decoders
from .rows import (
    MULTI_ROW_TYPES,
    ROW_WIDTH,
    command_row,
    field_path,
    frame_id_of,
    gate_row,
    gate_rows,
    pose_row,
    stamp_ns,
    truth_rows,
)
from .scan import MessageBatch, Scan, first_seen, memory_errors_named, summary_message_counts
from .schemas import (
    BOUNDS_METADATA,
    ROLE_TYPES,
    TopicProblem,
    canonical_type,
    gate_topic_id,
    matches_gate_topic,
    mavros_command_frame,
)
from .tf_flight import apply_tf
from .tf_messages import TfCollector, pose_frame_id
from .topic_rows import TopicRows
from .types import DEFAULT_TOPICS, SKIP_REASONS, ChannelInfo, FlightLog, LogTopics, skip_reason

__all__ = ["MAX_GATE_ID", "SKIP_REASONS", "read_log", "skip_reason"]

#: gate ids are whole numbers 0..MAX_GATE_ID; a message with another is skipped and counted
#: (the replay keeps a column per distinct gate id, so that also bounds the gates of a log)
MAX_GATE_ID = 999

_NS = 1_000_000_000
TIME_SOURCES = ("log", "stamp")
#: bytes of one message listing gates (PoseArray, sbc.GateTruth): ~18 k poses
MAX_MULTI_ROW_BYTES = 1 << 20
# the per-gate globs of the default gate topics (sbc's ROS 2 logs), lenient with the topics of other logs
_DEFAULT_GATE_GLOBS = tuple(p for p in DEFAULT_TOPICS.gate if "*" in p)
# roles whose messages may share a time (several gates at once); the others strictly increase
_SAME_TIME_ROLES = ("gate", "truth")
_MALFORMED = (ValueError, KeyError, TypeError, AttributeError, OverflowError)
_QUATERNION = {"pose": slice(3, 7), "gate": slice(4, 8), "truth": slice(4, 8)}  # the (x, y, z, w) of a row


def _unusable(role: str, rows: np.ndarray) -> dict[int, str]:
    """Why rows (n, W) of ``role`` cannot be used, by row index: non-finite values (a gate's
    bounds may be NaN: unknown), a quaternion that is no rotation, a gate id that is not one."""
    finite = np.isfinite(rows[:, :8] if role == "gate" else rows).all(axis=1)
    why = dict.fromkeys(np.flatnonzero(~finite).tolist(), "non-finite values")
    rotation = usable_quaternions(rows[:, _QUATERNION[role]]) if role in _QUATERNION else finite
    for i in np.flatnonzero(finite & ~rotation).tolist():
        why[i] = "zero-length quaternion (no rotation)"
    if role in ("gate", "truth"):
        ids = rows[:, 0]
        whole = (ids >= 0) & (ids <= MAX_GATE_ID) & (ids == np.floor(ids))
        for i in np.flatnonzero(finite & rotation & ~whole).tolist():
            why[i] = f"gate id {ids[i]:g} is not a whole number in 0..{MAX_GATE_ID}"
    return why


class _Route(NamedTuple):
    """How the messages of one channel are read: None role: counted, not read."""

    topic: TopicRows
    role: str | None
    kind: str | None = None  # the canonical type name
    decode: Any = None  # the channel's decoder
    row: Any = None  # payload -> (rows, frame): the reference reader of this topic
    fast: bool = False  # the column reader may read it (one row a message, the standard fields)
    frame: str | None = None  # the command frame given or implied by the topic (mavros), over the messages'
    gate_id: int | None = None  # the gate id the topic carries (per-gate topics)

    tf: Any = None  # how the channel feeds the TF tree (tf_messages), if it does


def _one_row(fn):
    def row(payload):
        values, frame = fn(payload)
        return [values], frame

    return row


def _gate_patterns(gate) -> tuple[str, ...]:
    if not gate:
        return ()
    return (gate,) if isinstance(gate, str) else tuple(gate)


def _fmt_ns(ns: int) -> str:
    return f"{ns / _NS:.9f} s"


def _summary_counts(source: LogSource) -> dict[str, int]:
    """Messages per topic as the files' summaries state them, summed over the files ({}: unknown): a hint."""
    if source.storage != "mcap":
        return {}
    if len(source.files) == 1:
        return summary_message_counts(source.files[0])
    total: dict[str, int] = {}
    for file in source.files:
        for topic, n in summary_message_counts(file).items():
            total[topic] = total.get(topic, 0) + n
    return total


class _LogReader:
    """One :func:`read_log`: a :class:`Scan` of the file, routed topic by topic."""

    def __init__(
        self,
        path: Path,
        topics: LogTopics,
        strict: bool,
        fast: bool,
        cmd_frame: str | None = None,
        max_age_s: float = 0.25,
    ):
        self.path, self.topics, self.strict, self.fast, self.max_age_s = path, topics, strict, fast, max_age_s
        self.tf = TfCollector(topics.tf_topics, topics.time_source, fast)
        self.pose_frames: dict[int, str | None] = {}  # pose channel -> its first message's frame_id
        if topics.time_source not in TIME_SOURCES:
            raise InputError(
                f"time_source must be 'log' or 'stamp', got {topics.time_source!r}", parameter="time_source"
            )
        if cmd_frame not in (None, "world", "body"):
            raise InputError(f"cmd_frame must be 'world' or 'body', got {cmd_frame!r}", parameter="cmd_frame")
        self.stamped = topics.time_source == "stamp"
        self.cmd_frame = cmd_frame
        try:
            self.cmd_field = field_path(topics.cmd_field) if topics.cmd_field else None
        except ValueError:
            raise InputError(
                f"cmd_field {topics.cmd_field!r} is not a dotted path (names and indexes, e.g. twist.linear)",
                parameter="cmd_field",
            ) from None
        self.gate_patterns = _gate_patterns(topics.gate)
        self.cmd_frame_id: str | None = None
        self.source = resolve_log(path)
        self.hints = _summary_counts(self.source)
        self.file_size = 0
        for file in self.source.files:
            try:
                self.file_size += file.stat().st_size
            except OSError:
                pass
        self.file = self.source.files[0]  # the file being read (errors name it)
        self.scan: Scan | None = None
        self.decoders: _Decoders | None = None
        self.file_warnings: list[str] = []  # of the files read, each named when there are several
        self.channels: dict[tuple, ChannelInfo] = {}  # of every file, one per topic/schema/encoding/metadata
        self.metadata: dict[str, dict[str, str]] = {}
        self.roles = (
            {"command": topics.command} if topics.pose_frame else {"pose": topics.pose, "command": topics.command}
        )
        if self.gate_patterns:
            self.roles["gate"] = ", ".join(self.gate_patterns)
        if topics.truth:
            self.roles["truth"] = topics.truth
        self.role_of = {topic: role for role, topic in self.roles.items() if role != "gate"}
        self.skipped: dict[str, int] = {}
        self.skipped_reasons: dict[str, dict[str, int]] = {}  # topic -> reason -> count
        self.reasons: dict[str, str] = {}  # topic -> why its first message was skipped
        self.first_skipped: dict[str, tuple[int, int]] = {}  # topic -> (index on the topic, log time)
        self.topic_problems: dict[str, str] = {}  # topic -> a problem of the topic (TopicProblem)
        self.per_topic: dict[str, TopicRows] = {}  # in the order topics are first seen
        self.schema_of: dict[str, str] = {}  # topic -> canonical type
        self.command_info: ChannelInfo | None = None
        # per channel id; forgotten when channels are (re)defined (an id may then name
        # another topic, with another schema)
        self.routes: dict[int, _Route] = {}
        self.checked: dict[int, str] = {}  # channel id -> canonical type, once validated
        self.cdr_ok: dict[int, bool] = {}  # channel id -> its ROS 2 schema has the standard layout
        self.generation = 0

    def read(self) -> FlightLog:
        # the files of a bag are one log: the topics (counts, last times, rows) go on from file
        # to file, the per-channel caches start again with each file's channel ids
        for file, scan in scans(self.source, fast=self.fast):
            self.file, self.scan, self.decoders = file, scan, _Decoders(scan)
            self.routes.clear()
            self.checked.clear()
            self.cdr_ok.clear()
            self.generation = scan.generation
            with memory_errors_named(scan):
                self._read_file(scan)
            self._file_done(file, scan)
        return self._flight_log()

    def _read_file(self, scan) -> None:
        for batch in scan.batches():
            if scan.generation != self.generation:
                self.routes.clear()
                self.checked.clear()
                self.cdr_ok.clear()
                self.generation = scan.generation
            if type(batch) is MessageBatch:
                if self._read_columns(batch):
                    continue
                batch = batch.tuples()
            self._read_messages(batch)

    def _file_done(self, file: Path, scan) -> None:
        """Keep what the log needs of a file read: its warnings, channels and metadata records."""
        label = self.source.label(file)
        self.file_warnings.extend(f"{label}: {w}" if label else w for w in scan.warnings())
        for cid in sorted(scan.channels):
            info = scan.channel_info(cid)
            # the same channel in several files is one channel of the log
            key = (*info[1:6], tuple(sorted(info.metadata.items()))) if label else (cid,)
            self.channels.setdefault(key, info)
        for name, data in scan.metadata.items():
            self.metadata.setdefault(name, data)

    # -- per channel
    def _route(self, channel_id: int) -> _Route:
        route = self.routes.get(channel_id)
        if route is not None:
            return route
        channel = self.scan.channels[channel_id]
        topic = channel.topic
        acc = self.per_topic.get(topic)
        if acc is None:
            role = self.role_of.get(topic)
            if role is None and self._gate_topic(channel_id, topic):
                role = "gate"
            # an announced count beyond one message per 16 bytes of file is not believed
            capacity = min(self.hints.get(topic, 0), self.file_size // 16) if role is not None else 0
            acc = self.per_topic[topic] = TopicRows(topic, role, capacity)
        role = acc.role
        if role is None:
            tf = self.tf.channel(self.scan.channel_info(channel_id))
            if tf is not None:
                tf.decode = self.decoders.decoder(channel_id)
            route = _Route(acc, None, tf=tf)
        else:
            kind = self._check(channel_id, topic, role)
            route = self._reading(acc, role, kind, self.decoders.decoder(channel_id))
        self.routes[channel_id] = route
        return route

    def _gate_topic(self, channel_id: int, topic: str) -> bool:
        """``topic`` is read for gates: a gate topic or glob matches it, unless only the default per-gate glob
        does and it is no gate topic of sbc's (another type, no id): the defaults do not fail on other logs."""
        pattern = matches_gate_topic(self.gate_patterns, topic)
        if pattern is None:
            return False
        if pattern not in _DEFAULT_GATE_GLOBS or self.topics.gate != DEFAULT_TOPICS.gate:
            return True
        info = self.scan.channel_info(channel_id)
        if canonical_type(info.schema_name) not in ROLE_TYPES["gate"].get(info.message_encoding, ()):
            return False
        try:
            gate_topic_id(pattern, topic)
        except ValueError:
            return False
        return True

    def _reading(self, acc: TopicRows, role: str, kind: str, decode) -> _Route:
        """The route of a topic read for ``role``: its row reader, and whether the column reader applies."""
        topic = acc.topic
        if role == "pose":
            return _Route(acc, role, kind, decode, _one_row(partial(pose_row, kind)), True)
        if role == "command":
            frame = self.cmd_frame or mavros_command_frame(topic)
            row = partial(command_row, kind, frame=frame, field=self.cmd_field)
            return _Route(acc, role, kind, decode, _one_row(row), self.cmd_field is None, frame)
        if role == "truth":
            return _Route(acc, role, kind, decode, lambda p: (truth_rows(kind, p), None))
        if kind in MULTI_ROW_TYPES:  # a PoseArray of gates
            return _Route(acc, role, kind, decode, partial(gate_rows, kind))
        pattern = matches_gate_topic(self.gate_patterns, topic)
        gate_id, why = None, None
        try:
            gate_id = gate_topic_id(pattern, topic)
        except ValueError as exc:
            if "*" in pattern or "?" in pattern:  # a glob is for per-gate topics: each must name its gate
                raise LogError(f"{exc} (gate topics {', '.join(self.gate_patterns)})", self.path) from None
            why = str(exc)  # a single topic: old sbc logs' 'world/gate_<id>' frame names may give the ids
        row = partial(gate_row, kind, topic_id=gate_id, topic_error=why)
        return _Route(acc, role, kind, decode, _one_row(row), True, None, gate_id)

    def _check(self, channel_id: int, topic: str, role: str) -> str:
        """The canonical type of a channel read for ``role``; LogError if it is not one the role reads."""
        kind = self.checked.get(channel_id)
        if kind is not None:
            return kind
        info = self.scan.channel_info(channel_id)
        kind = canonical_type(info.schema_name)
        allowed = ROLE_TYPES[role]
        if role == "command" and self.cmd_field is not None:  # any type with that field
            known = info.message_encoding == "json" or (
                info.message_encoding == "cdr" and info.schema_encoding == "ros2msg"
            )
        else:
            known = kind in allowed.get(info.message_encoding, ())
        if not known or (info.message_encoding == "cdr" and info.schema_encoding != "ros2msg"):
            expected = ", ".join(f"{n} ({e})" for e, names in allowed.items() for n in names)
            hint = "; or give cmd_field, the path of its velocity" if role == "command" and known is False else ""
            raise LogError(
                f"topic {topic} has unknown schema {info.schema_name!r} (schema encoding {info.schema_encoding!r}, "
                f"message encoding {info.message_encoding!r}); expected one of: {expected}{hint}",
                self.file,
                parameter="cmd_field" if hint else None,
            )
        if self.schema_of.setdefault(topic, kind) != kind:
            raise LogError(f"topic {topic} mixes schemas {self.schema_of[topic]!r} and {kind!r}", self.file)
        if role == "command":
            self.command_info = info
        self.checked[channel_id] = kind
        return kind

    def _cdr_standard(self, channel_id: int, kind: str) -> bool:
        known = self.cdr_ok.get(channel_id)
        if known is None:
            channel = self.scan.channels[channel_id]
            schema = self.scan.schemas.get(channel.schema_id)
            known = self.cdr_ok[channel_id] = channel.message_encoding == "cdr" and cdr_standard(kind, schema)
        return known

    def _pose_frame(self, channel_id: int, route: _Route, data: bytes) -> None:
        """Keep the ``header.frame_id`` of a pose channel's first message (TF may move it to the world)."""
        frame = None
        try:
            frame = pose_frame_id(route.kind, route.decode(data))
        except Exception:  # noqa: BLE001 - a broken first message: it is skipped and counted by _take
            pass
        self.pose_frames[channel_id] = frame

    # -- per message (the reference)
    def _skip(self, topic: str, why: str, index: int, time_ns: int) -> None:
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        if topic not in self.reasons:
            self.reasons[topic] = why
            self.first_skipped[topic] = (index, time_ns)
        counts = self.skipped_reasons.setdefault(topic, {})
        reason = skip_reason(why)
        counts[reason] = counts.get(reason, 0) + 1

    def _take(self, route: _Route, data: bytes, log_time: int) -> tuple:
        """(rows, frame, None, time) of one message, or (None, None, why it is skipped, None).

        ``time`` is ``log_time``, or with time_source 'stamp' the message's own stamp."""
        if len(data) > MAX_MULTI_ROW_BYTES and route.kind in MULTI_ROW_TYPES:
            # a row per gate: a track has tens of gates, not the millions such a message could list
            return (
                None,
                None,
                f"message too large ({len(data)} bytes; at most {MAX_MULTI_ROW_BYTES} for a list of gates)",
                None,
            )
        try:
            payload = route.decode(data)
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            if data[:4] == ZSTD_MAGIC:  # the file of a message-compressed bag, read without its metadata.yaml
                return None, None, "a zstd frame (a message-compressed bag: give its folder or metadata.yaml)", None
            return None, None, f"malformed message (cannot decode: {exc!r})", None
        try:
            new, frame = route.row(payload)
            time = self._stamp(route, payload) if self.stamped else log_time
            if route.role == "command" and self.cmd_frame_id is None:
                self.cmd_frame_id = frame_id_of(route.kind, payload)
            if len(new) == 1:
                row = new[0]
                checked = row[:8] if route.role == "gate" else row  # bounds may be NaN: unknown
                finite = math.isfinite(sum(checked)) or all(map(math.isfinite, checked))
            else:
                finite = len(new) == 0 or bool(np.isfinite(np.asarray(new, dtype=float)[:, :8]).all())
        except TopicProblem as exc:  # skipped; an error at the end if the topic gave nothing else
            self.topic_problems.setdefault(route.topic.topic, str(exc))
            return None, None, f"malformed message ({exc})", None
        except _MALFORMED as exc:
            return None, None, f"malformed message ({exc})", None
        if not finite:
            return None, None, "non-finite values", None
        if route.role != "command" and new:
            why = _unusable(route.role, np.asarray(new, dtype=float).reshape(len(new), -1))
            if why:
                return None, None, why[min(why)], None
        return new, frame, None, time

    def _stamp(self, route: _Route, payload) -> int:
        """The message's own time (time_source 'stamp'); LogError for a type without one."""
        stamp = stamp_ns(route.kind, payload)
        if stamp is None:
            raise LogError(
                f"topic {route.topic.topic} ({route.kind}) has no header stamp: read it with time_source 'log'",
                self.path,
                parameter="time_source",
            )
        return stamp

    def _read_messages(self, batch: list[tuple]) -> None:
        for channel_id, log_time, data, _, _ in batch:
            route = self._route(channel_id)
            acc = route.topic
            acc.count += 1
            if route.role is None:
                if route.tf is not None:
                    self.tf.add_message(route.tf, data, log_time)
                continue
            # time order is checked on every message, readable or not
            previous = acc.last_time
            if previous is not None and (
                log_time < previous or (log_time == previous and route.role not in _SAME_TIME_ROLES)
            ):
                raise self._order_error(acc, acc.count - 1, log_time, previous)
            acc.last_time = log_time
            if route.role == "pose" and channel_id not in self.pose_frames:
                self._pose_frame(channel_id, route, data)
            new, frame, why, time = self._take(route, data, log_time)
            if why is not None:
                self._skip(acc.topic, why, acc.count - 1, log_time)
                continue
            if frame is not None:
                acc.frames.add(frame)
            acc.rows.extend(new)
            acc.times.extend([time] * len(new))

    # -- per batch (the column reader)
    def _read_columns(self, batch: MessageBatch) -> bool:
        """Read a batch channel by channel; False: it must be read message by message."""
        chan = batch.channel
        ids, first = first_seen(chan)
        plan, errors, topics_of = [], [], set()
        for k in range(len(ids)):  # channels in the order of their first message
            cid = int(ids[k])
            try:
                route = self._route(cid)
            except LogError as exc:
                errors.append((int(first[k]), exc))
                continue
            if route.topic.topic in topics_of:
                return False  # two channels on one topic: time order is per topic
            topics_of.add(route.topic.topic)
            sel = np.flatnonzero(chan == cid) if len(ids) > 1 else np.arange(len(chan))
            plan.append((route, sel))
        for route, sel in plan:  # the first error in file order is raised
            if route.role is not None:
                i = self._time_error(route.topic, batch.log_time[sel], route.role)
                if i >= 0:
                    errors.append((int(sel[i]), (route.topic, i, batch.log_time[sel])))
        if errors:
            _, err = min(errors, key=lambda e: e[0])
            if isinstance(err, LogError):
                raise err
            acc, i, times = err
            previous = int(times[i - 1]) if i > 0 else acc.last_time
            raise self._order_error(acc, acc.count + i, int(times[i]), previous)
        for route, sel in plan:
            route.topic.count += len(sel)
            if route.role is not None:
                self._read_channel(batch, route, sel)
            elif route.tf is not None:
                self.tf.add_batch(route.tf, batch.buf, batch.start[sel], batch.end[sel], batch.log_time[sel])
        return True

    def _read_channel(self, batch: MessageBatch, route: _Route, sel: np.ndarray) -> None:
        """Read the messages ``sel`` of ``batch``, all on one channel with a role."""
        acc, role, kind = route.topic, route.role, route.kind
        times = batch.log_time[sel]
        acc.last_time = int(times[-1])
        starts, ends = batch.start[sel], batch.end[sel]
        data = batch.data
        cid = int(batch.channel[sel[0]])
        if role == "pose" and cid not in self.pose_frames:
            self._pose_frame(cid, route, data[int(starts[0]) : int(ends[0])])
        base = acc.count - len(sel)  # the index of message sel[0] on its topic
        log_times = batch.log_time[sel]
        is_json = json_fields(kind) is not None
        if not route.fast or (self.stamped and is_json):  # message by message (JSON stamps: not in the tries)
            for k, (t, a, b) in enumerate(zip(times.tolist(), starts.tolist(), ends.tolist())):
                new, frame, why, time = self._take(route, data[a:b], t)
                if why is not None:
                    self._skip(acc.topic, why, base + k, t)
                else:
                    if frame is not None:
                        acc.frames.add(frame)
                    acc.rows.extend(new)
                    acc.times.extend([time] * len(new))
            return
        if role == "command" and self.cmd_frame_id is None:
            self._take(route, data[int(starts[0]) : int(ends[0])], int(times[0]))  # its frame_id, once
        frames = None
        standard = not is_json and self._cdr_standard(int(batch.channel[sel[0]]), kind)
        if is_json:
            rows, frames, ok = json_rows(kind, batch.buf, starts, ends)
            if route.frame is not None and frames is not None:  # cmd_frame given: over the messages'
                frames = (("world", "body"), np.full(len(sel), ("world", "body").index(route.frame)))
        elif standard:
            rows, frames, ok = cdr_rows(kind, role, batch.buf, starts, ends, route.frame, route.gate_id)
        else:
            rows, ok = np.zeros((len(sel), ROW_WIDTH[role])), np.zeros(len(sel), bool)
        if self.stamped:
            times = cdr_stamps(kind, batch.buf, starts, ends) if standard else times.copy()
            if times is None:  # a type without a stamp
                self._stamp(route, None)
        keep = ok.copy()
        why_of: dict[int, str] = {}
        frame_of: dict[int, str] = {}
        for i in np.flatnonzero(~ok).tolist():  # what the kernels left to the reference
            new, frame, why, time = self._take(route, data[int(starts[i]) : int(ends[i])], int(times[i]))
            if why is not None:
                why_of[i] = why
            else:
                rows[i] = new[0]
                times[i] = time
                keep[i] = True
                if frame is not None:
                    frame_of[i] = frame
        checked = np.flatnonzero(ok)  # (the others were checked by _take)
        for i, why in _unusable(role, rows[checked]).items():
            why_of[int(checked[i])] = why
        if why_of:
            for i in sorted(why_of):
                self._skip(acc.topic, why_of[i], base + i, int(log_times[i]))  # (times may be stamps)
            keep[list(why_of)] = False
        if frames is not None:
            names, code = frames
            acc.frames.update(names[c] for c in np.unique(code[keep & ok]).tolist())
        acc.frames.update(frame_of.values())
        if keep.all():
            acc.add(times, rows)
        else:
            acc.add(times[keep], rows[keep])

    @staticmethod
    def _time_error(acc: TopicRows, times: np.ndarray, role: str) -> int:
        """Index of the first message of ``times`` (after the topic's last) out of order, or -1."""
        before = acc.last_time is not None
        if before and acc.last_time > int(times[0]):
            return 0  # also when the last time is past int64 (read message by message)
        d = np.diff(np.concatenate([[acc.last_time], times]) if before else times)
        bad = (d < 0) if role in _SAME_TIME_ROLES else (d <= 0)
        if not bad.any():
            return -1
        return int(np.argmax(bad)) + (0 if before else 1)  # d[j] compares message j (+1)

    def _order_error(self, acc: TopicRows, index: int, time_ns: int, previous: int) -> LogError:
        return LogError(
            f"time does not increase on {acc.topic}: message {index} at "
            f"{_fmt_ns(time_ns)} follows message {index - 1} at {_fmt_ns(previous)}",
            self.file,
        )

    # -- the result
    def _flight_log(self) -> FlightLog:
        roles, topics, path = self.roles, self.topics, self.path
        counts = {topic: acc.count for topic, acc in self.per_topic.items()}
        rows = {role: np.empty((0, ROW_WIDTH[role])) for role in roles}
        times = {role: np.zeros(0, np.int64) for role in roles}
        frames: dict[str, set[str]] = {role: set() for role in roles}
        read: dict[str, list[TopicRows]] = {role: [] for role in roles}
        for acc in self.per_topic.values():
            if acc.role is not None:
                read[acc.role].append(acc)
                frames[acc.role] |= acc.frames
        n_rows: dict[str, int] = {}
        for role, accs in read.items():
            parts = [acc.arrays() for acc in accs]
            n_rows.update((acc.topic, len(p[0])) for acc, p in zip(accs, parts))
            if self.stamped:
                for acc, (t, _) in zip(accs, parts):
                    self._check_stamps(acc, t)
            if len(parts) == 1:
                times[role], rows[role] = parts[0]
            elif parts:  # several gate topics: one table in time order (stable: a topic's order kept)
                t = np.concatenate([p[0] for p in parts])
                order = np.argsort(t, kind="stable")
                times[role], rows[role] = t[order], np.concatenate([p[1] for p in parts])[order]

        # a missing topic in a damaged file is most likely the damage: say so
        damage = "; ".join(self.file_warnings)
        damage = f"; the file is damaged: {damage}" if damage else ""
        for role in ("pose", "command", "gate"):
            if role == "gate" and topics.gate_frames:
                continue  # the gates may all be TF frames
            if role in roles and not read[role] and not (role != "gate" and roles[role] in counts):
                listed = ", ".join(sorted(counts)) or "none"
                what = "velocity commands" if role == "command" else f"{role} messages"
                missing = f"topic {roles[role]} is missing"
                if role == "gate" and any("*" in p or "?" in p for p in self.gate_patterns):
                    missing = f"no topic matches {roles[role]}"
                raise LogError(f"no {what}: {missing} (topics present: {listed}){damage}", path)
        if not len(rows["command"]):
            why = self.reasons.get(topics.command, "none read")
            raise LogError(
                f"no usable velocity commands on {topics.command} ({self.skipped.get(topics.command, 0)} skipped: "
                f"{why}){damage}",
                path,
                parameter="cmd_frame" if "cmd_frame" in why else None,  # shown as the CLI's flag
            )
        for acc in read.get("gate", ()):
            # a gate topic none of whose messages could be read for a reason of the topic (a frame no
            # reader resolves, no gate id): an error, not gates silently missing
            if acc.topic in self.topic_problems and acc.count and not n_rows[acc.topic]:
                raise LogError(
                    f"topic {acc.topic}: none of its {acc.count} messages read: {self.topic_problems[acc.topic]}", path
                )
        for role in ("command", "gate"):
            if len(frames.get(role, ())) > 1:
                what = "topic" if len(read.get(role, ())) < 2 else "topics"
                raise LogError(f"{what} {roles[role]} mixes frames {sorted(frames[role])}", path)

        problems = [
            f"skipped {n} messages on {topic}: {self.reasons[topic]} (the first: message {self.first_skipped[topic][0]}"
            f" at {_fmt_ns(self.first_skipped[topic][1])})"
            for topic, n in sorted(self.skipped.items())
        ]
        problems += self.file_warnings
        if self.strict and problems:
            raise LogError("; ".join(problems), path)

        pose, cmd = rows.get("pose", np.empty((0, 7))), rows["command"]
        gate = rows.get("gate", np.empty((0, 12)))
        truth = rows.get("truth", np.empty((0, 8)))
        metadata = self.metadata
        bounds = metadata.get(BOUNDS_METADATA)
        if bounds and len(gate) and np.isnan(gate[:, 8:]).all():
            # ROS 2 logs keep the error bounds in one metadata record
            try:
                gate[:, 8:11] = [float(v) for v in bounds["translation_m"].split(",")]
                gate[:, 11] = float(bounds["yaw_deg"])
            except (KeyError, ValueError):
                problems.append(f"metadata {BOUNDS_METADATA} is malformed; gate error bounds unknown")
        if len(truth):  # the truth topic lists every gate; keep the latest pose per gate id
            latest = {int(r[0]): r for r in truth}
            truth = np.asarray([latest[k] for k in sorted(latest)])
        command_info = self.command_info
        assert command_info is not None
        flight = FlightLog(
            path=path,
            pose_time_ns=np.asarray(times.get("pose", []), dtype=np.int64),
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
            channels=tuple(self.channels.values()),
            command_channel=command_info,
            message_counts=counts,
            skipped=dict(sorted(self.skipped.items())),
            skipped_reasons={t: dict(sorted(c.items())) for t, c in sorted(self.skipped_reasons.items())},
            metadata=metadata,
            warnings=tuple(problems),
            cmd_frame_id=self.cmd_frame_id or "",
            cmd_type=self.schema_of.get(topics.command, ""),
        )
        tree = self.tf.tree(path)
        for topic, schema in sorted(self.tf.ignored.items()):
            problems.append(f"TF topic {topic} has type {schema!r}, not tf2_msgs/msg/TFMessage: not read")
        if self.strict and self.tf.skipped:
            topic = min(self.tf.skipped)
            raise LogError(f"skipped {self.tf.skipped[topic]} messages on {topic}: {self.tf.reasons[topic]}", path)
        flight = dataclasses.replace(flight, warnings=tuple(problems))
        pose_frames = {f for f in self.pose_frames.values() if f is not None}
        return apply_tf(flight, tree, topics, pose_frames, self.max_age_s, self.tf.skipped, self.tf.reasons)

    def _check_stamps(self, acc: TopicRows, times: np.ndarray) -> None:
        """With time_source 'stamp': the stamps of a topic must increase as its log times do."""
        d = np.diff(times)
        bad = (d < 0) if acc.role in _SAME_TIME_ROLES else (d <= 0)
        if bad.any():
            i = int(np.argmax(bad)) + 1
            raise LogError(
                f"header stamps do not increase on {acc.topic}: message {i} (of those read) stamped "
                f"{_fmt_ns(int(times[i]))} follows one stamped {_fmt_ns(int(times[i - 1]))}; "
                "read it with time_source 'log'",
                self.path,
                parameter="time_source",
            )


def read_log(
    path: str | Path,
    topics: LogTopics = DEFAULT_TOPICS,
    *,
    strict: bool = False,
    fast: bool = True,
    cmd_frame: str | None = None,
    max_age_s: float = 0.25,
) -> FlightLog:
    """Read a flight log into whole arrays.

    Parameters
    ----------
    path : str or Path
        An MCAP file (JSON or ROS 2 encoding, see ``docs/log-format.md``), a rosbag2 sqlite3
        file (.db3), or a rosbag2 folder or its metadata.yaml, whose files are read in order
        as one log (time order per topic holds across them: a split bag continues).
    topics : LogTopics
        Topic names; ``gate`` / ``truth`` None are not read. The truth topic is optional.
    strict : bool
        Raise on a truncated or damaged file and on skipped messages instead of
        returning what was readable with ``warnings`` filled in.
    fast : bool
        Read with the compiled column reader where it applies (False: every message with
        the reference reader; the same result, slower; for testing).
    cmd_frame : {"world", "body"}, optional
        The frame of the commands, over what the messages say (an unstamped ``Twist`` is in
        the body frame unless this says otherwise; mavros' setpoint topics are in the world).
    max_age_s : float
        The staleness limit of TF lookups (:mod:`.tf`; the replay passes its own).

    TF trees (``/tf``, ``/tf_static``, Foxglove FrameTransforms) are read whenever the log has
    them, and applied as :mod:`.tf_flight` says (``topics.pose_frame``, ``gate_frames``,
    ``world_frame``; poses in another frame than the world's).

    Returns
    -------
    FlightLog

    Raises
    ------
    LogError
        Not an MCAP or rosbag2 file; a bag that cannot be read (see :func:`.bag.resolve_log`;
        the message names the file); a needed topic is missing (the message lists the topics present);
        a topic has an unknown schema or encoding; the log has no commands; times go
        backwards on a topic; a chunk declares an absurd decompressed size; a TF cycle, a
        frame with two parents, a frame missing from the tree (the message names the frames).
    """
    max_age_s = float(max_age_s)
    if not (math.isfinite(max_age_s) and max_age_s > 0):
        raise InputError(f"max_age_s must be > 0, got {max_age_s}", parameter="max_age_s")
    path = Path(path)
    return _LogReader(path, topics, strict, fast, cmd_frame, max_age_s).read()
