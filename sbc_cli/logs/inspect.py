"""``inspect_log``: what a log holds (channels, TF frames), and which of its topics and frames
a replay would read (:func:`suggest_replay`), without decoding more than the TF messages."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from .bag import resolve_log, scans
from .scan import MessageBatch, memory_errors_named

__all__ = ["MAX_TF_MESSAGES", "inspect_log", "suggest_replay"]

#: TF messages decoded per log for the frame table (beyond: counted as messages, frames not read)
MAX_TF_MESSAGES = 200_000
_TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")
_FOXGLOVE_TF = ("foxglove.FrameTransform", "foxglove.FrameTransforms")

# what a replay reads, by type (canonical ROS 2 names, or JSON schema names)
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "nav_msgs/msg/Odometry",
    "px4_msgs/msg/VehicleOdometry",
    "foxglove.PoseInFrame",
)
COMMAND_TYPES = (
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "px4_msgs/msg/TrajectorySetpoint",
    "sbc.VelocityCommand",
)
GATE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseArray", "sbc.GateEstimate")
#: TF frames taken for the drone's body, in this order of preference (REP 105 names first)
BODY_FRAMES = ("base_link", "base_footprint", "body", "base", "drone")
#: command topics of the usual stacks, in this order of preference
COMMAND_TOPICS = (
    "/cmd_vel",
    "/mavros/setpoint_velocity/cmd_vel",
    "/mavros/setpoint_velocity/cmd_vel_unstamped",
    "/fmu/in/trajectory_setpoint",
    "/policy/cmd",
)
_GATE_FRAME = re.compile(r"^(?P<prefix>.*gate\D*?)(?P<id>[0-9]+)$", re.IGNORECASE)


def _canonical(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 and "." not in name else name


class _Frames:
    """TF edges seen: (parent, child, static) -> [count, first log time, last log time, topic]."""

    def __init__(self):
        self.edges: dict[tuple[str, str, bool], list] = {}
        self.decoded = 0
        self.undecodable = 0
        self.truncated = False
        self._decoders: dict[int, object] = {}
        self._ros = None

    def decoder(self, scan, cid: int):
        channel = scan.channels[cid]
        schema = scan.schemas.get(channel.schema_id)
        if channel.message_encoding == "json":
            return json.loads
        if self._ros is None:
            from mcap_ros2.decoder import DecoderFactory

            self._ros = DecoderFactory()
        return self._ros.decoder_for("cdr", schema)

    def add(self, decode, kind: str, topic: str, log_time: int, data: bytes) -> None:
        if self.decoded >= MAX_TF_MESSAGES:
            self.truncated = True
            return
        self.decoded += 1
        try:
            msg = decode(data)
            if kind == "ros":
                pairs = [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]
            else:
                items = msg.get("transforms", [msg]) if isinstance(msg, dict) else []
                pairs = [(t["parent_frame_id"], t["child_frame_id"]) for t in items]
        except Exception:  # noqa: BLE001 - a broken TF message is counted, not fatal
            self.undecodable += 1
            return
        static = topic == "/tf_static"
        for parent, child in pairs:
            if not isinstance(parent, str) or not isinstance(child, str):
                self.undecodable += 1
                continue
            edge = self.edges.get((parent, child, static))
            if edge is None:
                self.edges[(parent, child, static)] = [1, log_time, log_time, topic]
            else:
                edge[0] += 1
                edge[1] = min(edge[1], log_time)
                edge[2] = max(edge[2], log_time)

    def table(self) -> list[dict]:
        rows = []
        for (parent, child, static), (count, first, last, topic) in sorted(self.edges.items()):
            span = (last - first) / 1e9
            rows.append(
                {
                    "parent": parent,
                    "child": child,
                    "static": static,
                    "topic": topic,
                    "count": count,
                    "rate_hz": round((count - 1) / span, 3) if count > 1 and span > 0 else None,
                }
            )
        return rows


def inspect_log(path: str | Path, *, fast: bool = True) -> dict:
    """Summarise a log: topics, schemas, encodings, counts, time range, TF frames, the replay's mapping.

    Parameters
    ----------
    path : str or Path
        A .mcap, a .db3, a rosbag2 folder or its metadata.yaml (its files are one log).
    fast : bool
        Scan chunks with the compiled record kernel (False: record by record; the same
        summary, for testing).

    Returns
    -------
    dict
        ``path``, ``size_bytes``, ``profile``, ``library``, ``complete`` (the data section
        ended properly), ``message_count``, ``start_time_ns``, ``end_time_ns``,
        ``duration_s``, ``topics`` (sorted), ``schemas`` (sorted names), ``encodings``
        (sorted message encodings), ``channels`` (one dict per channel: ``topic``,
        ``schema``, ``schema_encoding``, ``message_encoding``, ``message_count``,
        ``start_time_ns``, ``end_time_ns``; the same channel in several files of a bag is
        one), ``metadata`` and ``warnings``; for a bag (or a compressed file) also ``storage``, ``files``,
        ``bag`` (the rosbag2 metadata, None without a metadata.yaml), ``compression_mode`` (``none``,
        ``file`` or ``message``), ``compression_format`` (``zstd`` or '') and, in FILE mode,
        ``compressed_bytes`` (the files' size; ``size_bytes`` is what they decompress to); ``tf_frames`` (one
        dict per TF edge: ``parent``, ``child``, ``static``, ``topic``, ``count``,
        ``rate_hz`` by log time) and ``replay`` (:func:`suggest_replay`); ``attachments`` (how
        many attachment records, never read) and ``attachment_bytes`` (their length).
    """
    path = Path(path)
    source = resolve_log(path)
    single = len(source.files) == 1
    per: dict[tuple, list] = {}  # channel key -> [info, count, first, last]
    frames = _Frames()
    size = messages = attachments = attachment_bytes = 0
    profile = library = ""
    complete = True
    metadata: dict = {}
    problems: list[str] = []
    for file, scan in scans(source, fast=fast):
        keys: dict[int, tuple] = {}
        tf_of: dict[int, tuple | None] = {}  # channel id -> (decoder, kind) of a TF channel, or None

        def key_of(cid: int, scan=scan, keys=keys) -> tuple:
            key = keys.get(cid)
            if key is None:
                info = scan.channel_info(cid)
                key = (cid,) if single else (info.topic, info.schema_name, info.schema_encoding, info.message_encoding)
                keys[cid] = key
                per.setdefault(key, [info, 0, None, None])
            return key

        def tf_channel(cid: int, scan=scan, tf_of=tf_of):
            if cid not in tf_of:
                info = scan.channel_info(cid)
                kind = None
                if _canonical(info.schema_name) in _TF_TYPES and info.message_encoding == "cdr":
                    kind = "ros"
                elif info.schema_name in _FOXGLOVE_TF and info.message_encoding == "json":
                    kind = "json"
                tf_of[cid] = None
                if kind is not None:
                    try:
                        tf_of[cid] = (frames.decoder(scan, cid), kind, info.topic)
                    except Exception:  # noqa: BLE001 - an unparsable schema: its frames are not read
                        problems.append(f"topic {info.topic}: cannot parse its schema; its TF frames are not listed")
            return tf_of[cid]

        with memory_errors_named(scan):
            for batch in scan.batches():
                if type(batch) is MessageBatch:  # per channel: count, first and last time
                    for cid in np.unique(batch.channel).tolist():
                        sel = batch.channel == cid
                        t = batch.log_time[sel]
                        entry = per[key_of(cid)]
                        entry[1] += len(t)
                        entry[2] = int(t.min()) if entry[2] is None else min(entry[2], int(t.min()))
                        entry[3] = int(t.max()) if entry[3] is None else max(entry[3], int(t.max()))
                        tf = tf_channel(cid)
                        if tf is not None:
                            starts, ends = batch.start[sel].tolist(), batch.end[sel].tolist()
                            for time, a, b in zip(t.tolist(), starts, ends):
                                frames.add(tf[0], tf[1], tf[2], time, batch.data[a:b])
                    continue
                for channel_id, log_time, data, *_ in batch:
                    entry = per[key_of(channel_id)]
                    entry[1] += 1
                    entry[2] = log_time if entry[2] is None else min(entry[2], log_time)
                    entry[3] = log_time if entry[3] is None else max(entry[3], log_time)
                    tf = tf_channel(channel_id)
                    if tf is not None:
                        frames.add(tf[0], tf[1], tf[2], log_time, data)
        for cid in scan.channels:  # channels without messages are listed too
            key_of(cid)
        label = source.label(file)
        problems.extend(f"{label}: {w}" if label else w for w in scan.warnings())
        size += scan.size
        attachments += getattr(scan, "attachments", 0)  # a .db3 has none
        attachment_bytes += getattr(scan, "attachment_bytes", 0)
        messages += scan.messages
        complete = complete and scan.complete
        profile, library = profile or scan.profile, library or scan.library
        for name, data in scan.metadata.items():
            metadata.setdefault(name, data)
    if frames.undecodable:
        problems.append(f"{frames.undecodable} TF messages or transforms could not be read")
    if frames.truncated:
        problems.append(f"TF frames listed from the first {MAX_TF_MESSAGES} TF messages only")
    channels = [
        {
            "topic": info.topic,
            "schema": info.schema_name,
            "schema_encoding": info.schema_encoding,
            "message_encoding": info.message_encoding,
            "message_count": count,
            "start_time_ns": first,
            "end_time_ns": last,
        }
        # by key (a single file's channel id), so that channels of one topic and schema keep one order
        # whichever message the scan met first
        for _, (info, count, first, last) in sorted(
            per.items(), key=lambda kv: [(v is None, "" if v is None else v) for v in kv[0]]
        )
    ]
    channels.sort(key=lambda c: (c["topic"], c["schema"]))
    starts = [c["start_time_ns"] for c in channels if c["start_time_ns"] is not None]
    ends = [c["end_time_ns"] for c in channels if c["end_time_ns"] is not None]
    start, end = (min(starts), max(ends)) if starts else (None, None)
    out = {
        "path": str(path),
        "size_bytes": size,
        "profile": profile,
        "library": library,
        "complete": complete,
        "message_count": messages,
        "start_time_ns": start,
        "end_time_ns": end,
        "duration_s": 0.0 if start is None else (end - start) / 1_000_000_000,
        "topics": sorted({c["topic"] for c in channels}),
        "schemas": sorted({c["schema"] for c in channels if c["schema"]}),
        "encodings": sorted({c["message_encoding"] for c in channels}),
        "channels": channels,
        "attachments": attachments,
        "attachment_bytes": attachment_bytes,
        "metadata": metadata,
        "warnings": problems,
    }
    if source.bag is not None or source.path.is_dir() or source.compression:
        out["storage"] = source.storage
        base = source.path if source.path.is_dir() else source.path.parent
        out["files"] = [os.path.relpath(f, base) for f in source.files]
        out["bag"] = source.bag
        # as rosbag2's metadata.yaml names them; size_bytes is then what the files decompress to
        out["compression_mode"] = source.compression or "none"
        out["compression_format"] = "zstd" if source.compression else ""
        if source.compression == "file":
            out["compressed_bytes"] = sum(os.path.getsize(f) for f in source.files if os.path.isfile(f))
    tf_frames = frames.table()
    out["tf_frames"] = tf_frames
    out["replay"] = suggest_replay(channels, tf_frames)
    return out


def _gate_topic(topic: str) -> bool:
    return any("gate" in part.lower() for part in topic.split("/"))


def _topic_glob(topics: list[str]) -> list[str]:
    """One glob for per-gate topics that differ in one path segment (``/gates/*/pose``), else the topics."""
    if len(topics) < 2:
        return topics
    parts = [t.split("/") for t in topics]
    if len({len(p) for p in parts}) == 1:
        differ = [i for i in range(len(parts[0])) if len({p[i] for p in parts}) > 1]
        if len(differ) == 1:
            glob = list(parts[0])
            glob[differ[0]] = "*"
            return ["/".join(glob)]
    return sorted(topics)


def suggest_replay(channels: list[dict], tf_frames: list[dict]) -> dict:
    """The topics and frames of a log that a replay would read, in :func:`~sbc_cli.replay.replay_log` terms.

    Returns
    -------
    dict
        ``pose_topic`` or ``pose_frame`` (the drone pose: a pose topic, else the TF frame of the
        body), ``cmd_topic``, ``gate_topic`` (a list: one topic, a glob of per-gate topics,
        or several), ``gate_frames`` (a glob of TF frames named gate<sep><id>), ``world_frame``
        (given when the TF tree has no ``world`` frame), ``missing`` (roles found nowhere:
        ``"pose"``, ``"command"``, ``"gate"``) and ``alternatives`` (role -> other candidates).
    """

    def of_types(types) -> list[dict]:
        return [c for c in channels if _canonical(c["schema"]) in types and c["message_count"]]

    def best(found: list[dict], preferred=()) -> list[str]:
        rank = {t: i for i, t in enumerate(preferred)}
        found = sorted(found, key=lambda c: (rank.get(c["topic"], len(rank)), -c["message_count"], c["topic"]))
        return list(dict.fromkeys(c["topic"] for c in found))

    out: dict = {"missing": [], "alternatives": {}}
    children = {f["child"] for f in tf_frames}
    parents = {f["parent"] for f in tf_frames}

    poses = best([c for c in of_types(POSE_TYPES) if not _gate_topic(c["topic"])], ("/drone/pose",))
    body = next((f for f in BODY_FRAMES if f in children), None)
    if poses:
        out["pose_topic"] = poses[0]
        alternatives = poses[1:] + ([f"frame {body}"] if body else [])
    elif body:
        out["pose_frame"] = body
        alternatives = [f"frame {f}" for f in BODY_FRAMES if f in children and f != body]
    else:
        out["missing"].append("pose")
        alternatives = []
    if alternatives:
        out["alternatives"]["pose"] = alternatives

    commands = best([c for c in of_types(COMMAND_TYPES) if not _gate_topic(c["topic"])], COMMAND_TOPICS)
    if commands:
        out["cmd_topic"] = commands[0]
        if commands[1:]:
            out["alternatives"]["command"] = commands[1:]
    else:
        out["missing"].append("command")

    gate_topics = sorted({c["topic"] for c in of_types(GATE_TYPES) if _gate_topic(c["topic"])})
    if gate_topics:
        out["gate_topic"] = _topic_glob(gate_topics)
    prefixes: dict[str, int] = {}
    for child in sorted(children):
        m = _GATE_FRAME.match(child)
        if m is not None:
            prefixes[m["prefix"]] = prefixes.get(m["prefix"], 0) + 1
    if prefixes:
        prefix = max(prefixes, key=lambda p: (prefixes[p], p))
        out["gate_frames"] = f"{prefix}*"
    if not gate_topics and not prefixes:
        out["missing"].append("gate")

    if tf_frames and "world" not in parents | children:
        roots = sorted(parents - children)
        world = "map" if "map" in parents | children else (roots[0] if len(roots) == 1 else None)
        if world is not None:
            out["world_frame"] = world
        if len(roots) > 1:
            out["alternatives"]["world_frame"] = roots
    return out
