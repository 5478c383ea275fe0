"""The compiled column reader: the rows of many messages per call, from a batch's buffer.

For the JSON messages of the pose, command and gate schemas (:func:`json_rows`) and for
ROS 2 messages of the standard layouts (:func:`cdr_rows`), the rows :mod:`.rows` gives,
without a Python object per message. Each returns ``ok`` (n,): False for a message the
kernels leave to the reference reader (:mod:`.rows` on the decoded payload), which then
says what is wrong with it; so the fast path never decides anything the reference would
decide otherwise (``tests/test_log_columns.py`` reads logs both ways).

JSON numbers are located by :func:`._json_kernels.json_extract`, and the distinct tokens
of a batch are converted by one ``orjson.loads`` (exactly what Python's ``float()`` gives).
Large batches are split between two threads (:data:`SPLIT_MIN`).
"""

from __future__ import annotations

import math
import os
from functools import cache

import numpy as np
import orjson

from ._ros2compat import flat_layout
from .schemas import ROS2_MSGDEFS, command_frame, gate_frame

__all__ = ["SPLIT_MIN", "JsonFields", "cdr_rows", "cdr_standard", "in_two_threads", "json_fields", "json_rows"]

#: messages; below, handing half of a batch to a thread costs about what it saves
SPLIT_MIN = 4096
_pool = None


def _forget_pool() -> None:
    # a forked child (process pools fork on Linux) has the pool object but not its thread
    global _pool
    _pool = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def in_two_threads(kernel, buf, starts, ends) -> tuple:
    """``kernel(buf, starts, ends)``, a tuple of arrays with one row per message, computed for
    the two halves of the messages at once, the second in a worker thread.

    The kernels are numba ``nogil`` functions of their arguments only, so the halves do not
    interact; the rows are the same as one call's. Batches under :data:`SPLIT_MIN` messages
    are not split.
    """
    global _pool
    n = len(starts)
    if n < SPLIT_MIN:
        return kernel(buf, starts, ends)
    if _pool is None:
        from concurrent.futures import ThreadPoolExecutor

        _pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sbc-read")
    h = n // 2
    second = _pool.submit(kernel, buf, starts[h:], ends[h:])
    first = kernel(buf, starts[:h], ends[:h])
    return tuple(np.concatenate([a, b]) for a, b in zip(first, second.result()))


def parse_numbers(buf: np.ndarray, spans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The JSON number tokens ``buf[a:b]`` of ``spans`` (t, 2), as :meth:`JsonFields.extract`
    converts them: (values (t,) float64, ok (t,))."""
    from ._json_kernels import TOKEN_NUMBER

    t = len(spans)
    spans = np.asarray(spans, np.int64).reshape(t, 1, 2)
    values, ok = _numbers(buf, spans, np.full((t, 1), TOKEN_NUMBER, np.int8), np.ones(t, bool), np.zeros(1, np.int64))
    return values[:, 0], ok


def _numbers(buf, span, flags, ok, slots) -> tuple[np.ndarray, np.ndarray]:
    """Values (n, k) of the number slots ``slots`` (k,) (null: NaN) and (n,) ok.

    A value is ``float(json.loads(token))`` bit for bit (an integer token is ``float(int)``,
    so ``-0`` is +0.0). All tokens are parsed by one ``orjson.loads``, a run of equal tokens
    in a slot once (a log's columns repeat values a lot: constants, hover, zeros); a token
    orjson refuses (one overflowing a double) makes its message not ok.
    """
    from ._json_kernels import number_runs

    text, run = number_runs(buf, span, flags, ok, slots)
    raw = text.tobytes()
    try:
        distinct = np.array(orjson.loads(raw), dtype=np.float64)
    except (orjson.JSONDecodeError, OverflowError):  # rare: find the tokens refused
        tokens = raw[1:-1].split(b",")  # numbers have no commas
        distinct, good = np.zeros(len(tokens)), np.ones(len(tokens), bool)
        for k, token in enumerate(tokens):
            try:
                distinct[k] = float(orjson.loads(token))
            except (orjson.JSONDecodeError, OverflowError):
                good[k] = False
        if not good.all():
            refused = np.append(~good, [False, False])[run]  # (n, k)
            ok = ok & ~refused.any(axis=1)
    # null: NaN (-2), not ok: 0 (-1)
    values = np.append(distinct, [math.nan, 0.0])[run]
    return values, ok


class JsonFields:
    """The fields a role reads from a JSON schema, as a key-path trie for ``json_extract``.

    ``fields`` are ``(path, kind)``, a path a tuple of keys (str) and array indexes (int),
    the kind one of ``number``, ``int``, ``string``; arrays are sized by their indexes.
    :meth:`extract` returns what the fast row function of the schema returns, per message.
    """

    def __init__(self, fields, strings: dict[str, tuple[str, ...]] | None = None):
        from . import _json_kernels as K

        kinds = {"number": K.KIND_NUMBER, "int": K.KIND_INT, "string": K.KIND_STRING}
        nodes: list[dict] = [{"kind": K.KIND_OBJECT, "slot": -1, "children": {}}]
        slots: list[int] = []
        self.slot_of: dict[tuple, int] = {}
        for path, kind in fields:
            node = 0
            for depth, key in enumerate(path):
                child = nodes[node]["children"].get(key)
                if child is None:
                    last = depth == len(path) - 1
                    nxt = path[depth + 1] if not last else None
                    child_kind = kinds[kind] if last else (K.KIND_ARRAY if isinstance(nxt, int) else K.KIND_OBJECT)
                    nodes.append({"kind": child_kind, "slot": -1, "children": {}})
                    child = nodes[node]["children"][key] = len(nodes) - 1
                    if last:
                        nodes[child]["slot"] = len(slots)
                        self.slot_of[path] = len(slots)
                        slots.append(kinds[kind])
                node = child
        keys = bytearray()
        e_first, e_count, e_kstart, e_kend, e_index, e_child = [], [], [], [], [], []
        for node in nodes:
            e_first.append(len(e_child))
            e_count.append(len(node["children"]))
            for key, child in node["children"].items():
                if isinstance(key, int):
                    e_kstart.append(0), e_kend.append(0), e_index.append(key)
                else:
                    e_kstart.append(len(keys)), keys.extend(key.encode()), e_kend.append(len(keys))
                    e_index.append(-1)
                e_child.append(child)
        i64 = lambda v: np.asarray(v, dtype=np.int64)  # noqa: E731
        size = [
            max(c, default=-1) + 1 if n["kind"] == K.KIND_ARRAY else 0 for n in nodes for c in [list(n["children"])]
        ]
        self._trie = (
            np.asarray([n["kind"] for n in nodes], np.int64),
            i64([n["slot"] for n in nodes]),
            i64(size),
            i64(e_first),
            i64(e_count),
            i64(e_kstart),
            i64(e_kend),
            i64(e_index),
            i64(e_child),
            np.frombuffer(bytes(keys) or b"\0", np.uint8),
            len(slots),
        )
        self._slot_kind = np.asarray(slots, np.int64)
        self._number_slots = np.flatnonzero((self._slot_kind == K.KIND_NUMBER) | (self._slot_kind == K.KIND_INT))
        self._strings = {}
        for path, names in (strings or {}).items():
            table = b"".join(n.encode() for n in names)
            off = np.cumsum([0, *(len(n.encode()) for n in names)])
            self._strings[self.slot_of[path]] = (names, np.frombuffer(table, np.uint8), off.astype(np.int64))

    def extract(self, buf, starts, ends):
        """The fields of the messages ``buf[starts[i]:ends[i]]`` (n of them).

        Returns
        -------
        values : (n, S) float64
            Number and integer slots (null: NaN); other slots 0.
        strings : dict
            String slot -> (n,) index into its names (-1: not one of them).
        ok : (n,) bool
        """
        values, ok, *codes = in_two_threads(self._extract, buf, starts, ends)
        return values, dict(zip(self._strings, codes)), ok

    def _extract(self, buf, starts, ends) -> tuple:
        # (values, ok, code of each string slot): arrays of n rows, for in_two_threads
        from . import _json_kernels as K

        span, flags, ok = K.json_extract(buf, starts, ends, *self._trie)
        codes = []
        for slot, (_, table, off) in self._strings.items():
            code = K.match_strings(buf, np.ascontiguousarray(span[:, slot]), table, off)
            ok &= code >= 0
            codes.append(code)
        values = np.zeros(flags.shape)
        if len(self._number_slots):
            values[:, self._number_slots], ok = _numbers(buf, span, flags, ok, self._number_slots)
        return (values, ok, *codes)

    def names(self, path) -> tuple[str, ...]:
        """The names a string slot is matched against."""
        return self._strings[self.slot_of[path]][0]


_XYZ = ("x", "y", "z")
_XYZW = ("x", "y", "z", "w")


@cache
def json_fields(schema: str) -> JsonFields | None:
    """The trie of a role's JSON schema (None: no column reader, e.g. sbc.GateTruth)."""
    pose = [(("pose", "position", k), "number") for k in _XYZ]
    pose += [(("pose", "orientation", k), "number") for k in _XYZW]
    if schema == "foxglove.PoseInFrame":
        return JsonFields(pose)
    if schema == "sbc.VelocityCommand":
        frame = {("frame_id",): ("world", "body")}
        return JsonFields([(("frame_id",), "string"), *((("linear", k), "number") for k in _XYZ)], frame)
    if schema == "sbc.GateEstimate":
        fields = [(("gate_id",), "int"), (("frame_id",), "string"), *pose]
        fields += [(("error_bounds", "translation_m", i), "number") for i in range(3)]
        fields += [(("error_bounds", "yaw_deg"), "number")]
        return JsonFields(fields, {("frame_id",): ("world", "drone")})
    return None


def json_rows(schema: str, buf, starts, ends):
    """The rows of JSON messages of ``schema`` (one with :func:`json_fields`).

    Returns
    -------
    rows : (n, W) float64
        The :mod:`.rows` layout of the role.
    frames : (names, (n,) index into names) or None
        The frame of each message, for roles that have one.
    ok : (n,) bool
    """
    fields = json_fields(schema)
    values, strings, ok = fields.extract(buf, starts, ends)
    if schema == "foxglove.PoseInFrame":
        return values, None, ok
    frame_slot = fields.slot_of[("frame_id",)]
    frames = (fields.names(("frame_id",)), strings[frame_slot])
    if schema == "sbc.VelocityCommand":
        return values[:, 1:4], frames, ok
    return np.delete(values, frame_slot, axis=1), frames, ok  # gate id, pose, bounds, yaw


@cache
def _standard_layout(kind: str) -> tuple | None:
    return flat_layout(kind, ROS2_MSGDEFS[kind])


def cdr_standard(kind: str, schema) -> bool:
    """A ROS 2 ``schema`` (an ``mcap.records.Schema``) of type ``kind`` has the standard
    field layout, which the CDR kernels decode."""
    return (
        schema is not None
        and kind in ROS2_MSGDEFS
        and _standard_layout(kind) is not None
        and flat_layout(schema.name, schema.data.decode("utf-8", "replace")) == _standard_layout(kind)
    )


def cdr_rows(kind: str, role: str, buf, starts, ends):
    """:func:`json_rows` for ROS 2 messages of type ``kind`` with the standard layout."""
    from . import _cdr_kernels as C

    n = len(starts)
    if kind == "nav_msgs/msg/Odometry":
        pose, twist, frame, child, _, ok = in_two_threads(C.odometry, buf, starts, ends)
        if role == "pose":
            return pose, None, ok
        # the twist of an Odometry message is expressed in child_frame_id (or the header's)
        children, child_id = C.distinct_strings(buf, child)
        parents, parent_id = C.distinct_strings(buf, frame)
        # one name per distinct (child, parent) pair
        width = max(len(parents), 1)
        pair, name_id = np.unique(child_id * width + parent_id, return_inverse=True)
        names = [children[c] or parents[f] for c, f in zip(*np.divmod(pair, width))]
        rows, where = twist[:, :3], "Odometry twist"
    elif kind == "geometry_msgs/msg/TwistStamped":
        values, frame, _, ok = in_two_threads(C.twist_stamped, buf, starts, ends)
        (names, name_id), rows, where = C.distinct_strings(buf, frame), values[:, :3], "TwistStamped"
    else:  # PoseStamped
        values, frame, _, ok = in_two_threads(C.pose_stamped, buf, starts, ends)
        if role == "pose":
            return values, None, ok
        names, name_id = C.distinct_strings(buf, frame)
        named = [gate_frame(name) for name in names]
        frames = sorted({g[0] for g in named if g})
        code = {f: i for i, f in enumerate(frames)}
        # per distinct name: gate id, index of its frame (-1: not a gate frame name)
        gate_of = np.array([g[1] if g else -1 for g in named], dtype=np.float64)
        frame_of = np.array([code[g[0]] if g else -1 for g in named], dtype=np.int64)
        index = frame_of[name_id]
        rows = np.column_stack([gate_of[name_id], values, np.full((n, 4), math.nan)]) if n else np.empty((0, 12))
        return rows, (tuple(frames), index), ok & (index >= 0)
    kinds = []
    for name in names:
        try:
            kinds.append(command_frame(name, where))
        except ValueError:
            kinds.append(None)  # the reference words the error
    frames = ("world", "body")
    index = np.array([frames.index(k) if k else -1 for k in kinds], dtype=np.int64)[name_id]
    return np.ascontiguousarray(rows), (frames, index), ok & (index >= 0)
