"""TF messages of a log into a :class:`~.tf.TfTree`: ``tf2_msgs/msg/TFMessage`` (CDR) on the
TF topics and ``foxglove.FrameTransform`` / ``foxglove.FrameTransforms`` (JSON) on any topic.

:class:`TfCollector` is fed by :func:`~.reader.read_log`'s single pass: whole batches of a
standard-layout TFMessage channel through the compiled kernel (:mod:`._tf_kernels`), the rest
message by message through the reference decoders (mcap_ros2, ``json``), which also decide every
message the kernel refuses. A topic whose last name is ``tf_static`` is latched (static).

Times (``time_source``): ``"log"`` (the default) gives each transform its message's MCAP log
time, the clock every other topic of the replay is aligned on (:mod:`sbc_cli.replay.align`),
which is always present and increasing per topic; ``"stamp"`` gives it its own
``header.stamp`` (Foxglove: ``timestamp``), the time tf2 itself interpolates on, for logs
whose stamps and log times differ (recorded with latency, or replayed bags).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from ._ros2compat import flat_layout
from .tf import TfTree, tf_tree, tf_tree_coded, usable_transforms

__all__ = [
    "FOXGLOVE_TF_SCHEMAS",
    "TF_TYPE",
    "TfCollector",
    "check_time_source",
    "is_static_topic",
    "pose_frame_id",
    "tf_schema_standard",
]

TF_TYPE = "tf2_msgs/msg/TFMessage"
FOXGLOVE_TF_SCHEMAS = ("foxglove.FrameTransform", "foxglove.FrameTransforms")
_SEP = "=" * 80
#: geometry_msgs/msg/TransformStamped as ros2/common_interfaces defines it (one TFMessage element)
_TRANSFORM_STAMPED = (
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    f"{_SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    f"{_SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    f"{_SEP}\nMSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    f"{_SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    f"{_SEP}\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
)
_NS = 1_000_000_000


def check_time_source(time_source: str) -> str:
    """``time_source`` if it is ``"log"`` or ``"stamp"``; else InputError."""
    from ..errors import InputError

    if time_source not in ("log", "stamp"):
        raise InputError(f"time_source must be 'log' or 'stamp', got {time_source!r}", parameter="time_source")
    return time_source


def pose_frame_id(kind: str, payload) -> str | None:
    """The ``header.frame_id`` of a decoded ROS 2 pose message (None: JSON, whose poses are in the world)."""
    header = getattr(payload, "header", None)
    frame = getattr(header, "frame_id", None)
    return frame if isinstance(frame, str) else None


def is_static_topic(topic: str) -> bool:
    """``/tf_static``, ``/robot1/tf_static``: latched transforms."""
    return topic.rstrip("/").rsplit("/", 1)[-1] == "tf_static"


@cache
def _standard_element() -> tuple | None:
    return flat_layout("geometry_msgs/msg/TransformStamped", _TRANSFORM_STAMPED)


def tf_schema_standard(schema_name: str, schema_text: str) -> bool:
    """A TFMessage definition is ``TransformStamped[] transforms`` with the standard element layout."""
    sections = schema_text.split(_SEP)
    top = [ln.split("#")[0].strip() for ln in sections[0].splitlines()]
    top = [ln for ln in top if ln]
    if top not in (["geometry_msgs/TransformStamped[] transforms"], ["TransformStamped[] transforms"]):
        return False
    deps = [s.strip("\n") for s in sections[1:]]
    element = [d for d in deps if d.startswith("MSG: geometry_msgs/TransformStamped\n")]
    if len(element) != 1:
        return False
    rest = [d for d in deps if d is not element[0]]
    text = element[0].split("\n", 1)[1] + "".join(f"\n{_SEP}\n{d}" for d in rest)
    standard = _standard_element()
    return standard is not None and flat_layout("geometry_msgs/msg/TransformStamped", text) == standard


class _Channel:
    """How one channel feeds the tree."""

    __slots__ = ("topic", "static", "json", "standard", "decode")

    def __init__(self, topic, static, json, standard, decode):
        self.topic, self.static, self.json, self.standard, self.decode = topic, static, json, standard, decode


class TfCollector:
    """Transform rows gathered in file order, then :meth:`tree`.

    Parameters
    ----------
    tf_topics : tuple of str
        Topics whose TFMessage channels are read.
    time_source : {"log", "stamp"}
    fast : bool
        Batches through the compiled kernel (False: every message through the reference).
    """

    def __init__(self, tf_topics=("/tf", "/tf_static"), time_source: str = "log", fast: bool = True):
        self.tf_topics = frozenset(tf_topics)
        self.time_source = check_time_source(time_source)
        self.fast = fast
        self._names: dict[str, int] = {}
        # (parent id (t,), child id (t,), time (t,), values (t, 7), static, topic), in file order
        self._parts: list[tuple] = []
        self._rows: list[tuple] = []  # single rows: (parent id, child id, time, 7 values, static, topic)
        self.topics: set[str] = set()  # topics that fed the tree
        self.skipped: dict[str, int] = {}
        self.reasons: dict[str, str] = {}
        self.ignored: dict[str, str] = {}  # TF topics of another type: topic -> schema

    def channel(self, info, decode=None) -> _Channel | None:
        """How the channel ``info`` (a ChannelInfo) feeds the tree, or None if it does not.

        ``decode`` (payload bytes -> decoded message) may be set on the result afterwards.
        """
        from .schemas import canonical_type

        kind = canonical_type(info.schema_name)
        if info.message_encoding == "json" and kind in FOXGLOVE_TF_SCHEMAS:
            return _Channel(info.topic, is_static_topic(info.topic), True, False, decode)
        if info.topic not in self.tf_topics:
            return None
        if kind != TF_TYPE or info.message_encoding != "cdr" or info.schema_encoding != "ros2msg":
            self.ignored[info.topic] = info.schema_name
            return None
        text = info.schema_data.decode("utf-8", "replace")
        standard = self.fast and tf_schema_standard(kind, text)
        return _Channel(info.topic, is_static_topic(info.topic), False, standard, decode)

    # -- feeding
    def _id(self, name: str) -> int:
        i = self._names.get(name)
        if i is None:
            i = self._names[name] = len(self._names)
        return i

    def _skip(self, topic: str, why: str, n: int = 1) -> None:
        self.skipped[topic] = self.skipped.get(topic, 0) + n
        self.reasons.setdefault(topic, why)

    def add_batch(self, ch: _Channel, buf, starts, ends, log_time) -> None:
        """Messages ``buf[starts[i]:ends[i]]`` (n,) of one channel, logged at ``log_time`` (n,)."""
        self.topics.add(ch.topic)
        if not ch.standard:
            for a, b, t in zip(starts.tolist(), ends.tolist(), log_time.tolist()):
                self.add_message(ch, bytes(buf[a:b]), t)
            return
        from ._cdr_kernels import distinct_strings
        from ._tf_kernels import tf_message

        msg, stamp, frame, child, values, ok = tf_message(buf, starts, ends)
        if not ok.all():  # the reference decides what the kernel refused, in file order
            for a, b, t in zip(starts.tolist(), ends.tolist(), log_time.tolist()):
                self.add_message(ch, bytes(buf[a:b]), t)
            return
        if len(msg):
            parents, pid = distinct_strings(buf, frame)
            children, cid = distinct_strings(buf, child)
            pmap = np.fromiter((self._id(n) for n in parents), np.int64, len(parents))
            cmap = np.fromiter((self._id(n) for n in children), np.int64, len(children))
            if self.time_source == "log":
                times = log_time[msg]
            else:
                times = stamp[:, 0] * _NS + stamp[:, 1]
            self._flush_rows()
            self._parts.append((pmap[pid], cmap[cid], times, values, ch.static, ch.topic))

    def add_message(self, ch: _Channel, data: bytes, log_time: int) -> None:
        """One message (its raw payload), logged at ``log_time``."""
        self.topics.add(ch.topic)
        try:
            payload = ch.decode(data)
            rows = _json_rows(payload) if ch.json else _cdr_rows(payload)
        except Exception as exc:  # noqa: BLE001 - a broken payload, whatever the decoder says
            self._skip(ch.topic, f"malformed message ({exc!r})")
            return
        for parent, child, stamp_ns, values in rows:
            t = log_time if self.time_source == "log" else stamp_ns
            self._rows.append((self._id(parent), self._id(child), t, values, ch.static, ch.topic))

    def _flush_rows(self) -> None:
        # single rows become a part per run of one topic (parts keep file order)
        while self._rows:
            topic = self._rows[0][5]
            n = next((i for i, r in enumerate(self._rows) if r[5] != topic), len(self._rows))
            p, c, t, v, s, _ = zip(*self._rows[:n])
            del self._rows[:n]
            values = np.asarray(v, dtype=float).reshape(-1, 7)
            part = (np.asarray(p, np.int64), np.asarray(c, np.int64), np.asarray(t, np.int64), values, np.asarray(s))
            self._parts.append((*part, topic))

    # -- the result
    def tree(self, path=None) -> TfTree | None:
        """The tree of everything fed (None: no TF channel was seen)."""
        self._flush_rows()
        if not self.topics:
            return None
        names = list(self._names)
        if not self._parts:
            return tf_tree([], [], [], np.zeros((0, 3)), np.zeros((0, 4)), [], path)
        static = np.concatenate([np.broadcast_to(np.asarray(p[4], bool), len(p[0])) for p in self._parts])
        pid = np.concatenate([p[0] for p in self._parts])
        cid = np.concatenate([p[1] for p in self._parts])
        t = np.concatenate([p[2] for p in self._parts])
        v = np.concatenate([p[3] for p in self._parts])
        good = []
        for part in self._parts:  # what the tree skips, counted per topic (part by part: small temporaries)
            ok = usable_transforms(part[3])
            good.append(ok)
            if not ok.all():
                self._skip(part[5], "zero or non-finite quaternion or translation", int(len(ok) - ok.sum()))
        return tf_tree_coded(names, pid, cid, t, v[:, :3], v[:, 3:], static, path, good=np.concatenate(good), own=True)


def _stamp_ns(sec, nanosec) -> int:
    sec, nanosec = int(sec), int(nanosec)
    if not (-(2**31) <= sec < 2**32 and 0 <= nanosec < 2**32):  # what ROS and Foxglove stamps can hold
        raise ValueError(f"timestamp {sec} s {nanosec} ns out of range")
    return sec * _NS + nanosec


def _cdr_rows(payload) -> list[tuple]:
    """(parent, child, stamp ns, 7 values) of each transform of a decoded TFMessage."""
    out = []
    for ts in payload.transforms:
        tr, rot = ts.transform.translation, ts.transform.rotation
        values = (tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w)
        out.append(
            (ts.header.frame_id, ts.child_frame_id, _stamp_ns(ts.header.stamp.sec, ts.header.stamp.nanosec), values)
        )
    return out


def _json_rows(payload) -> list[tuple]:
    """The same of a foxglove.FrameTransform (one) or foxglove.FrameTransforms (several)."""
    items = payload["transforms"] if "transforms" in payload else [payload]
    out = []
    for ft in items:
        tr, rot = ft["translation"], ft["rotation"]
        values = tuple(
            float("nan") if v is None else float(v) for v in (*(tr[k] for k in "xyz"), *(rot[k] for k in "xyzw"))
        )
        stamp = ft.get("timestamp") or {"sec": 0, "nsec": 0}
        parent, child = ft["parent_frame_id"], ft["child_frame_id"]
        if not isinstance(parent, str) or not isinstance(child, str):
            raise TypeError("parent_frame_id and child_frame_id must be strings")
        out.append((parent, child, _stamp_ns(stamp["sec"], stamp["nsec"]), values))
    return out
