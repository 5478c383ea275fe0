"""Reading flight logs: :func:`read_log` (whole arrays) and :func:`iter_log_messages`.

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
``/perception/gate`` ``sbc.GateEstimate``        ``geometry_msgs/msg/PoseStamped``, frame_id
                                                 ``"drone/gate_<id>"`` or ``"world/gate_<id>"``
``/truth/gates``    ``sbc.GateTruth``            ``geometry_msgs/msg/PoseStamped``, one per gate
=================== ============================ ==========================================

Reading is one linear pass over the records (:class:`.scan.Scan`; no summary section
needed), so a truncated or partly corrupted file yields what is readable and a warning
saying where it stopped. Batches of messages are read by the compiled column reader
(:mod:`.columns`) where it applies, and message by message by the reference reader
(:mod:`.rows`) for the rest. Times are integer nanoseconds (MCAP ``log_time``);
quaternions are ``(x, y, z, w)``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..errors import LogError
from .columns import cdr_rows, cdr_standard, json_fields, json_rows
from .rows import ROW_WIDTH, command_row, gate_row, pose_row, truth_rows
from .scan import MessageBatch, Scan, first_seen, report_problems, summary_message_counts
from .schemas import BOUNDS_METADATA, ROLE_TYPES, canonical_type
from .types import DEFAULT_TOPICS, ChannelInfo, FlightLog, LogMessage, LogTopics

__all__ = ["iter_log_messages", "read_log"]

_NS = 1_000_000_000
_ROW_OF = {"pose": pose_row, "command": command_row, "gate": gate_row}
# roles whose messages may share a time (several gates at once); the others strictly increase
_SAME_TIME_ROLES = ("gate", "truth")
_MALFORMED = (ValueError, KeyError, TypeError, AttributeError, OverflowError)

#: why a message is skipped, as ``FlightLog.skipped_reasons`` counts it
SKIP_REASONS = ("malformed", "non-finite", "zero quaternion", "unknown frame")
ZERO_QUATERNION = "zero quaternion (|q| < 1e-12: no rotation)"
# the quaternion's columns in a row of each role (rows.ROW_WIDTH's layouts)
_QUATERNION = {"pose": slice(3, 7), "gate": slice(4, 8), "truth": slice(4, 8)}
_FRAME_PROBLEM = re.compile(r"frame(_id)? '[^']*' is (not|neither)\b|unknown frame")


def skip_reason(why: str) -> str:
    """The :data:`SKIP_REASONS` entry of a skipped message's explanation ``why``.

    A frame the role does not read (``frame_id 'x' is not ...``, ``command frame 'x' is
    neither ...``, ``unknown frame``) is ``"unknown frame"``; any other decode or field problem
    (a missing ``frame_id`` field included) is ``"malformed"``.
    """
    if why.startswith("non-finite"):
        return "non-finite"
    if why.startswith("zero quaternion"):
        return "zero quaternion"
    if _FRAME_PROBLEM.search(why):
        return "unknown frame"
    return "malformed"


_json_scan = json.JSONDecoder().scan_once  # what json.loads runs, minus its wrapping


def _json_loads(data: bytes):
    """``json.loads(data)``, faster for the usual UTF-8 payload (same result, same errors)."""
    try:
        s = data.decode()
        obj, end = _json_scan(s, 0)
        if end == len(s):
            return obj
    except Exception:  # noqa: BLE001 - BOM, UTF-16/32, surrogates, whitespace, bad JSON
        pass
    return json.loads(data)  # json.loads decides (and words the error)


class _Decoders:
    """Payload decoders per channel: JSON, and CDR through mcap_ros2's DecoderFactory."""

    def __init__(self, scan: Scan):
        self._scan = scan
        self._by_channel: dict[int, Any] = {}
        self._ros = None

    def decode(self, channel_id: int, data: bytes) -> Any:
        """Decode one message; raise ValueError if it cannot be."""
        try:
            return self.decoder(channel_id)(data)
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            raise ValueError(f"cannot decode: {exc!r}") from exc

    def decoder(self, channel_id: int):
        """The raw decoder of a channel (it raises whatever it raises on a broken payload)."""
        decoder = self._by_channel.get(channel_id)
        if decoder is None:
            decoder = self._by_channel[channel_id] = self._make(channel_id)
        return decoder

    def _make(self, channel_id: int):
        channel = self._scan.channels[channel_id]
        schema = self._scan.schemas.get(channel.schema_id)
        if channel.message_encoding == "json":
            return _json_loads
        if channel.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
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


def iter_log_messages(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    decode: bool = True,
    strict: bool = False,
    report: list[str] | None = None,
    fast: bool = True,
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
    fast : bool
        Scan chunks with the compiled record kernel (False: record by record; the same
        messages, for testing).

    Yields
    ------
    LogMessage
    """
    path = Path(path)
    wanted = None if topics is None else set(topics)
    scan = Scan(path, fast=fast)
    decoders = _Decoders(scan)
    infos: dict[int, ChannelInfo] = {}
    undecodable = 0
    new = tuple.__new__  # LogMessage(...) without the keyword-argument overhead
    for batch in scan.batches():
        if type(batch) is MessageBatch:
            batch = batch.tuples()
        for channel_id, log_time, data, publish_time, sequence in batch:
            info = infos.get(channel_id)
            if info is None:
                info = infos[channel_id] = scan.channel_info(channel_id)
            if wanted is not None and info.topic not in wanted:
                continue
            payload = None
            if decode:
                try:
                    payload = decoders.decode(channel_id, data)
                except ValueError:
                    undecodable += 1
            message = (
                info.topic,
                log_time,
                info.schema_name,
                info.message_encoding,
                payload,
                publish_time,
                sequence,
                data,
                info,
            )
            yield new(LogMessage, message)
    problems = scan.warnings()
    if undecodable:
        problems.insert(0, f"{undecodable} messages could not be decoded (payload None)")
    report_problems(problems, strict, path, report)


class _Topic:
    """What read_log keeps of one topic: counts, the last time, and the rows read."""

    __slots__ = ("topic", "role", "count", "last_time", "rows", "times", "frames", "blocks", "buffer", "filled")

    def __init__(self, topic: str, role: str | None, capacity: int = 0):
        self.topic, self.role = topic, role
        self.count = 0
        self.last_time: int | None = None
        self.rows: list = []  # rows and times of single messages, before ``blocks``
        self.times: list[int] = []
        self.frames: set[str] = set()
        self.blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (times (n,), rows (n, W))
        # (times, rows) sized from the summary's message count, filled in order: the rows
        # are copied once, and the whole log's rows never exist twice (blocks + concatenation)
        self.buffer: tuple[np.ndarray, np.ndarray] | None = None
        self.filled = 0
        if capacity > 0 and role in ROW_WIDTH and role != "truth":  # truth: several rows a message
            try:
                self.buffer = (np.empty(capacity, np.int64), np.empty((capacity, ROW_WIDTH[role])))
            except MemoryError:  # an implausible count: grow block by block instead
                self.buffer = None

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Append a block of messages (times (n,), rows (n, W)), after the single rows."""
        self.flush()
        self._put(times, rows)

    def flush(self) -> None:
        """Move the single rows into the block store (before a block is appended)."""
        if self.rows:
            width = ROW_WIDTH[self.role]
            rows = np.asarray(self.rows, dtype=float).reshape(-1, width)
            times = np.asarray(self.times, dtype=np.int64)
            self.rows, self.times = [], []
            self._put(times, rows)

    def _put(self, times: np.ndarray, rows: np.ndarray) -> None:
        n, buffer = len(times), self.buffer
        if buffer is not None:
            if self.filled + n <= len(buffer[0]):
                buffer[0][self.filled : self.filled + n] = times
                buffer[1][self.filled : self.filled + n] = rows
                self.filled += n
                return
            # more messages than the summary said: go on block by block
            self.blocks.append((buffer[0][: self.filled], buffer[1][: self.filled]))
            self.buffer = None
        self.blocks.append((times, np.ascontiguousarray(rows)))  # not a view holding a wider array

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """All times (n,) int64 and rows (n, W) read, in order."""
        self.flush()
        width = ROW_WIDTH[self.role]
        if self.buffer is not None:
            times, rows = self.buffer[0][: self.filled], self.buffer[1][: self.filled]
            if 2 * self.filled < len(self.buffer[0]):  # far fewer than announced: do not keep the rest
                times, rows = times.copy(), rows.copy()
            return times, rows
        if not self.blocks:
            return np.zeros(0, np.int64), np.empty((0, width))
        times = np.concatenate([t for t, _ in self.blocks])
        return times, np.concatenate([r for _, r in self.blocks]).reshape(-1, width)


class _Route(NamedTuple):
    """How the messages of one channel are read: None role: counted, not read."""

    topic: _Topic
    role: str | None
    kind: str | None = None  # the canonical type name
    decode: Any = None  # the channel's decoder


def _fmt_ns(ns: int) -> str:
    return f"{ns / _NS:.9f} s"


class _LogReader:
    """One :func:`read_log`: a :class:`Scan` of the file, routed topic by topic."""

    def __init__(self, path: Path, topics: LogTopics, strict: bool, fast: bool):
        self.path, self.topics, self.strict = path, topics, strict
        self.scan = Scan(path, fast=fast)
        self.decoders = _Decoders(self.scan)
        self.hints = summary_message_counts(path)
        try:
            self.file_size = path.stat().st_size
        except OSError:
            self.file_size = 0
        self.roles = {"pose": topics.pose, "command": topics.command}
        if topics.gate:
            self.roles["gate"] = topics.gate
        if topics.truth:
            self.roles["truth"] = topics.truth
        self.role_of = {topic: role for role, topic in self.roles.items()}
        self.skipped: dict[str, int] = {}
        self.skipped_reasons: dict[str, dict[str, int]] = {}  # topic -> reason -> count
        self.reasons: dict[str, str] = {}  # topic -> why its first message was skipped
        self.per_topic: dict[str, _Topic] = {}  # in the order topics are first seen
        self.schema_of: dict[str, str] = {}  # role -> canonical type
        self.command_info: ChannelInfo | None = None
        # per channel id; forgotten when channels are (re)defined (an id may then name
        # another topic, with another schema)
        self.routes: dict[int, _Route] = {}
        self.checked: dict[int, str] = {}  # channel id -> canonical type, once validated
        self.cdr_ok: dict[int, bool] = {}  # channel id -> its ROS 2 schema has the standard layout
        self.generation = self.scan.generation

    def read(self) -> FlightLog:
        for batch in self.scan.batches():
            if self.scan.generation != self.generation:
                self.routes.clear()
                self.checked.clear()
                self.cdr_ok.clear()
                self.generation = self.scan.generation
            if type(batch) is MessageBatch:
                if self._read_columns(batch):
                    continue
                batch = batch.tuples()
            self._read_messages(batch)
        return self._flight_log()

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
            # an announced count beyond one message per 16 bytes of file is not believed
            capacity = min(self.hints.get(topic, 0), self.file_size // 16) if role is not None else 0
            acc = self.per_topic[topic] = _Topic(topic, role, capacity)
        role = acc.role
        if role is None:
            route = _Route(acc, None)
        else:
            route = _Route(acc, role, self._check(channel_id, topic, role), self.decoders.decoder(channel_id))
        self.routes[channel_id] = route
        return route

    def _check(self, channel_id: int, topic: str, role: str) -> str:
        """The canonical type of a channel read for ``role``; LogError if it is not one the role reads."""
        kind = self.checked.get(channel_id)
        if kind is not None:
            return kind
        info = self.scan.channel_info(channel_id)
        kind = canonical_type(info.schema_name)
        allowed = ROLE_TYPES[role]
        if kind not in allowed.get(info.message_encoding, ()) or (
            info.message_encoding == "cdr" and info.schema_encoding != "ros2msg"
        ):
            expected = ", ".join(f"{n} ({e})" for e, names in allowed.items() for n in names)
            raise LogError(
                f"topic {topic} has unknown schema {info.schema_name!r} (schema encoding {info.schema_encoding!r}, "
                f"message encoding {info.message_encoding!r}); expected one of: {expected}",
                self.path,
            )
        if self.schema_of.setdefault(role, kind) != kind:
            raise LogError(f"topic {topic} mixes schemas {self.schema_of[role]!r} and {kind!r}", self.path)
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

    # -- per message (the reference)
    def _skip(self, topic: str, why: str) -> None:
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        self.reasons.setdefault(topic, why)
        counts = self.skipped_reasons.setdefault(topic, {})
        reason = skip_reason(why)
        counts[reason] = counts.get(reason, 0) + 1

    @staticmethod
    def _take(route: _Route, data: bytes) -> tuple:
        """(rows, frame, None) of one message, or (None, None, why it is skipped)."""
        from ..frames import usable_quaternions

        try:
            payload = route.decode(data)
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            return None, None, f"malformed message (cannot decode: {exc!r})"
        if route.role == "truth":  # several rows per message
            try:
                new = truth_rows(route.kind, payload)
            except _MALFORMED as exc:
                return None, None, f"malformed message ({exc})"
            if not np.all(np.isfinite(np.asarray(new, dtype=float))):
                return None, None, "non-finite values"
            if len(new) and not usable_quaternions(np.asarray(new, dtype=float)[:, 4:8]).all():
                return None, None, ZERO_QUATERNION
            return new, None, None
        try:
            row, frame = _ROW_OF[route.role](route.kind, payload)
            checked = row[:8] if route.role == "gate" else row  # bounds may be NaN: unknown
            finite = math.isfinite(sum(checked)) or all(map(math.isfinite, checked))
        except _MALFORMED as exc:
            return None, None, f"malformed message ({exc})"
        if not finite:
            return None, None, "non-finite values"
        quat = _QUATERNION.get(route.role)
        if quat is not None and not usable_quaternions(row[quat]):
            return None, None, ZERO_QUATERNION
        return [row], frame, None

    def _read_messages(self, batch: list[tuple]) -> None:
        for channel_id, log_time, data, _, _ in batch:
            route = self._route(channel_id)
            acc = route.topic
            acc.count += 1
            if route.role is None:
                continue
            # time order is checked on every message, readable or not
            previous = acc.last_time
            if previous is not None and (
                log_time < previous or (log_time == previous and route.role not in _SAME_TIME_ROLES)
            ):
                raise self._order_error(acc, acc.count - 1, log_time, previous)
            acc.last_time = log_time
            new, frame, why = self._take(route, data)
            if why is not None:
                self._skip(acc.topic, why)
                continue
            if frame is not None:
                acc.frames.add(frame)
            acc.rows.extend(new)
            acc.times.extend([log_time] * len(new))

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
        return True

    def _read_channel(self, batch: MessageBatch, route: _Route, sel: np.ndarray) -> None:
        """Read the messages ``sel`` of ``batch``, all on one channel with a role."""
        acc, role, kind = route.topic, route.role, route.kind
        times = batch.log_time[sel]
        acc.last_time = int(times[-1])
        starts, ends = batch.start[sel], batch.end[sel]
        data = batch.data
        if role == "truth":  # several rows per message: one by one
            for t, a, b in zip(times.tolist(), starts.tolist(), ends.tolist()):
                new, _, why = self._take(route, data[a:b])
                if why is not None:
                    self._skip(acc.topic, why)
                else:
                    acc.rows.extend(new)
                    acc.times.extend([t] * len(new))
            return
        frames = None
        if json_fields(kind) is not None:
            rows, frames, ok = json_rows(kind, batch.buf, starts, ends)
        elif self._cdr_standard(int(batch.channel[sel[0]]), kind):
            rows, frames, ok = cdr_rows(kind, role, batch.buf, starts, ends)
        else:
            rows, ok = np.zeros((len(sel), ROW_WIDTH[role])), np.zeros(len(sel), bool)
        keep = ok.copy()
        why_of: dict[int, str] = {}
        frame_of: dict[int, str] = {}
        for i in np.flatnonzero(~ok).tolist():  # what the kernels left to the reference
            new, frame, why = self._take(route, data[int(starts[i]) : int(ends[i])])
            if why is not None:
                why_of[i] = why
            else:
                rows[i] = new[0]
                keep[i] = True
                if frame is not None:
                    frame_of[i] = frame
        from ..frames import usable_quaternions

        fin = np.isfinite(rows[:, :8] if role == "gate" else rows).all(axis=1)
        for i in np.flatnonzero(ok & ~fin).tolist():
            why_of[i] = "non-finite values"
        quat = _QUATERNION.get(role)
        if quat is not None:
            for i in np.flatnonzero(ok & fin & ~usable_quaternions(rows[:, quat])).tolist():
                why_of[i] = ZERO_QUATERNION
        if why_of:
            for i in sorted(why_of):
                self._skip(acc.topic, why_of[i])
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
    def _time_error(acc: _Topic, times: np.ndarray, role: str) -> int:
        """Index of the first message of ``times`` (after the topic's last) out of order, or -1."""
        before = acc.last_time is not None
        if before and acc.last_time > int(times[0]):
            return 0  # also when the last time is past int64 (read message by message)
        d = np.diff(np.concatenate([[acc.last_time], times]) if before else times)
        bad = (d < 0) if role in _SAME_TIME_ROLES else (d <= 0)
        if not bad.any():
            return -1
        return int(np.argmax(bad)) + (0 if before else 1)  # d[j] compares message j (+1)

    def _order_error(self, acc: _Topic, index: int, time_ns: int, previous: int) -> LogError:
        return LogError(
            f"time does not increase on {acc.topic}: message {index} at "
            f"{_fmt_ns(time_ns)} follows message {index - 1} at {_fmt_ns(previous)}",
            self.path,
        )

    # -- the result
    def _flight_log(self) -> FlightLog:
        roles, topics, path = self.roles, self.topics, self.path
        counts = {topic: acc.count for topic, acc in self.per_topic.items()}
        rows = {role: np.empty((0, ROW_WIDTH[role])) for role in roles}
        times = {role: np.zeros(0, np.int64) for role in roles}
        frames: dict[str, set[str]] = {role: set() for role in roles}
        for acc in self.per_topic.values():
            if acc.role is not None:
                times[acc.role], rows[acc.role] = acc.arrays()
                frames[acc.role] = acc.frames

        # a missing topic in a damaged file is most likely the damage: say so
        damage = "; ".join(self.scan.warnings())
        damage = f"; the file is damaged: {damage}" if damage else ""
        for role in ("pose", "command", "gate"):
            if role in roles and roles[role] not in counts:
                listed = ", ".join(sorted(counts)) or "none"
                what = "velocity commands" if role == "command" else f"{role} messages"
                raise LogError(f"no {what}: topic {roles[role]} is missing (topics present: {listed}){damage}", path)
        if not len(rows["command"]):
            raise LogError(
                f"no usable velocity commands on {topics.command} ({self.skipped.get(topics.command, 0)} skipped: "
                f"{self.reasons.get(topics.command, 'none read')}){damage}",
                path,
            )
        for role in ("command", "gate"):
            if len(frames.get(role, ())) > 1:
                raise LogError(f"topic {roles[role]} mixes frames {sorted(frames[role])}", path)

        problems = [
            f"skipped {n} messages on {topic}: {self.reasons[topic]}" for topic, n in sorted(self.skipped.items())
        ]
        problems += self.scan.warnings()
        if self.strict and problems:
            raise LogError("; ".join(problems), path)

        pose, cmd = rows["pose"], rows["command"]
        gate = rows.get("gate", np.empty((0, 12)))
        truth = rows.get("truth", np.empty((0, 8)))
        metadata = self.scan.metadata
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
            channels=tuple(self.scan.channel_info(cid) for cid in sorted(self.scan.channels)),
            command_channel=command_info,
            message_counts=counts,
            skipped=dict(sorted(self.skipped.items())),
            skipped_reasons={t: dict(sorted(c.items())) for t, c in sorted(self.skipped_reasons.items())},
            metadata=metadata,
            warnings=tuple(problems),
        )


def read_log(
    path: str | Path, topics: LogTopics = DEFAULT_TOPICS, *, strict: bool = False, fast: bool = True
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
    fast : bool
        Read with the compiled column reader where it applies (False: every message with
        the reference reader; the same result, slower; for testing).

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
    return _LogReader(path, topics, strict, fast).read()
