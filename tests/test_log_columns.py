"""The column fast path of the log reader (numba kernels) against the per-message reference.

``fast=True`` (the default of ``read_log``, ``iter_log_messages``, ``inspect_log`` and
``LogWriter.copy_log``) reads chunks into arrays and the JSON messages of the pose, command
and gate schemas with ``sbc_cli.logs.columns``; ``fast=False`` reads every message with the
reference reader. The contract checked here: identical results either way (arrays bit for
bit, skipped counts, warnings, frames, counts, and the same exception when they raise), on
logs whose JSON payloads are written byte by byte, most of them mutated valid payloads.

The tests under "discrepancies found" are the cases where the two paths once differed,
each with the cause in its docstring; they pass now, and stay as regression tests.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from sbc_cli.logs import (
    DEFAULT_TOPICS,
    ROS2_MSGDEFS,
    ChannelInfo,
    FlightLog,
    LogTopics,
    LogWriter,
    inspect_log,
    iter_log_messages,
    read_log,
    reader,
    rows,
)
from sbc_cli.logs import columns as column_reader

NS = 10**9
T0 = 1_700_000_000 * NS
DT = 20_000_000
POSE, CMD, TRUTH = DEFAULT_TOPICS.pose, DEFAULT_TOPICS.command, DEFAULT_TOPICS.truth
GATE = DEFAULT_TOPICS.gate[0]  # the JSON estimates' topic (the default also globs ROS 2 per-gate topics)
EXTRA = "/sbc/diagnostics"  # a JSON topic read_log does not read
FOREIGN = "/extra/foreign"  # a topic with a schema this module does not know
SCHEMA = {
    POSE: "foxglove.PoseInFrame",
    CMD: "sbc.VelocityCommand",
    GATE: "sbc.GateEstimate",
    TRUTH: "sbc.GateTruth",
    EXTRA: "sbc.FilterDiagnostics",
}
DUP_POSE = ("dup", POSE)  # a second channel on the pose topic (same schema)
FOREIGN_CH = ("foreign", FOREIGN)
UNDEFINED = ("undefined", None)  # a message on a channel id never defined

# gate ids past int64 (e.g. 1e20) are cast to int64 by read_log on both paths
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")

HYPOTHESIS = settings(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


# --------------------------------------------------------------------------- JSON as trees


class O(list):  # noqa: E742 - O, A, N, S: short names for the trees below
    """A JSON object: a list of [key token, value], so keys may repeat or be escaped."""


class A(list):
    """A JSON array."""


class N(bytes):
    """A number token."""


class S(bytes):
    """A string token, quotes included."""


# any other bytes: a raw token (true, NaN, garbage, ...)


def key(name: str) -> S:
    return S(json.dumps(name).encode())


def obj(**fields) -> O:
    return O([[key(n), v] for n, v in fields.items()])


def render(v, ws=lambda: b"") -> bytes:
    """The bytes of tree ``v``; ``ws()`` gives the whitespace put between tokens."""
    if isinstance(v, O):
        out = [b"{", ws()]
        for i, (k, x) in enumerate(v):
            if i:
                out += [b",", ws()]
            out += [k, ws(), b":", ws(), render(x, ws), ws()]
        out.append(b"}")
        return b"".join(out)
    if isinstance(v, A):
        out = [b"[", ws()]
        for i, x in enumerate(v):
            if i:
                out += [b",", ws()]
            out += [render(x, ws), ws()]
        out.append(b"]")
        return b"".join(out)
    return bytes(v)


def _random_double(rng: random.Random) -> float:
    while True:
        (x,) = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))
        if x == x and abs(x) != float("inf"):
            return x


VALID_SPECIAL = [
    "0", "-0", "0.0", "-0.0", "1E5", "1e-7", "1e+300", "-2.5e-300", "0e999", "-0e-5",
    "1.5E+3", "123456789012345", "-999999999999999", "1234567890123456", "1234567890123456789",
    "9007199254740993", "9007199254740993.0", "0.30000000000000004", "1.7976931348623157e308",
    "2.2250738585072014e-308", "2.2250738585072011e-308", "5e-324", "4.9e-324", "1e-320",
    "12345678901234567890", "100000000000000000000000", "0.1000000000000000055511151231257827",
    "1" + "0" * 300, "1.0000000000000000000000000000000001", "0.000001e6", "10E-1", "7e22",
    "9.999999999999999e22", "4.35", "2.675",
]  # fmt: skip


def valid_num(rng: random.Random) -> bytes:
    """A finite JSON number in one of many spellings (some left to Python by the kernels)."""
    c = rng.randrange(10)
    if c == 0:
        return repr(rng.uniform(-50.0, 50.0)).encode()
    if c == 1:
        return str(rng.randint(-1000, 1000)).encode()
    if c == 2:
        return repr(_random_double(rng)).encode()
    x = rng.uniform(-1e3, 1e3) * 10.0 ** rng.randint(-30, 30)
    if c == 3:
        return f"{x:.17e}".encode()
    if c == 4:
        return f"{x:E}".encode()
    if c == 5:
        return f"{x:.3g}".encode()
    if c == 6:
        return f"{x:.25g}".encode()  # more than 19 digits: the Python fallback
    if c == 7:
        return repr(float(rng.randint(-(10**6), 10**6))).encode()
    return rng.choice(VALID_SPECIAL).encode()


def nums(rng, n):
    return [N(valid_num(rng)) for _ in range(n)]


def xyz(values, names="xyz") -> O:
    return O([[key(n), v] for n, v in zip(names, values, strict=True)])


def stamp(t: int) -> O:
    return obj(sec=N(b"%d" % (t // NS)), nsec=N(b"%d" % (t % NS)))


def pose_of(rng) -> O:
    return obj(position=xyz(nums(rng, 3)), orientation=xyz(nums(rng, 4), "xyzw"))


def tree_of(topic: str, t: int, rng: random.Random, cmd_frame: str, gate_frame: str):
    """A valid payload tree of ``topic`` at ``t``, as the LogWriter writes them."""
    if topic == POSE:
        return obj(timestamp=stamp(t), frame_id=key("world"), pose=pose_of(rng))
    if topic == CMD:
        return obj(timestamp=stamp(t), frame_id=key(cmd_frame), linear=xyz(nums(rng, 3)))
    if topic == GATE:
        bounds = nums(rng, 3)
        yaw = N(valid_num(rng))
        if rng.random() < 0.2:  # unknown bounds are null (NaN)
            bounds, yaw = [N(b"null")] * 3, N(b"null")
        return obj(
            timestamp=stamp(t),
            gate_id=N(b"%d" % rng.randrange(8)),
            frame_id=key(gate_frame),
            pose=pose_of(rng),
            error_bounds=obj(translation_m=A(bounds), yaw_deg=yaw),
        )
    if topic == TRUTH:
        gates = A(obj(gate_id=N(b"%d" % i), pose=pose_of(rng)) for i in range(rng.randint(0, 3)))
        return obj(timestamp=stamp(t), frame_id=key("world"), gates=gates)
    return obj(
        timestamp=stamp(t),
        gate_id=N(b"-1"),
        d_m=N(valid_num(rng)),
        h=N(b"null"),
        margin=N(b"0.1"),
        modified=b"true",
        feasible=b"false",
        status=key("ok"),
    )


# --------------------------------------------------------------------------- mutations

WS = [b"", b"", b" ", b"\t", b"\n", b"\r", b" \r\n\t "]
NUMBER_TOKENS = [
    b"-0", b"-0.0", b"0", b"1E5", b"1e-7", b"1e+300", b"1e400", b"-1e400", b"5e-324",
    b"2.2250738585072011e-308", b"1e-400", b"-1e-400", b"0e999", b"1e99999999999999999999",
    b"12345678901234567890", b"-123456789012345678901234567890", b"9007199254740993",
    b"1" + b"0" * 400, b"9" * 500, b"0.1000000000000000055511151231257827021181583404541015625",
    b"1.7976931348623158e308", b"1.7976931348623159e308", b"01", b"-01", b"00", b"1.", b".5",
    b"+1", b"-", b"1e", b"1e+", b"1.e5", b"0x10", b"1_0", b"--1", b"1.5.5", b"NaN", b"-NaN",
    b"Infinity", b"-Infinity", b"nan", b"inf", b"null", b"true", b"false", b'"1.5"', b'"NaN"',
    b'"-nan"', b'" 12 "', b'"1_000"', b'"1e5"', b'"inf"', b"{}", b"[]", b"[1.0]", b'{"x":1}',
    b"nul", b"truex", b"nullnull",
]  # fmt: skip
WRONG_TOKENS = [
    b'"1.5"', b'"NaN"', b'"3"', b"true", b"false", b"null", b"{}", b"[]", b"[1.0]", b"[1,2,3]",
    b'{"x":1.0,"y":2.0,"z":3.0}', b'"world"', b"1", b"1.5", b"-0", b"NaN", b'""', b"[[]]",
]  # fmt: skip
STRING_TOKENS = [
    b'"world"', b'"body"', b'"drone"', b'"base_link"', b'"map"', b'"x"', b'""',
    b'"wor\\u006cd"', b'"bo\\u0064y"', b'"dr\\u006fne"', b'"wor\\"ld"', b'"world\\n"',
    b'"w\\u00f6rld"', b'"w\xc3\xb6rld"', b'"caf\xc3\xa9"', b'"wor\xffld"', b'"wor\x00ld"',
    b'"wor\tld"', b'"wor\x7fld"', b'"\\ud800"', b'"\\uZZZZ"', b'"world', b"'world'", b"world",
]  # fmt: skip
GATE_IDS = [
    b"3", b"3.0", b'"3"', b"-1", b"-0", b"0", b"1e2", b"1E0", b"3.7", b'"3.5"', b"true", b"null",
    b"123456789012345", b"1234567890123456", b"9007199254740993", b"99999999999999999999",
    b"1" + b"0" * 300, b"1" + b"0" * 400, b"-9223372036854775809", b"NaN", b"[3]", b'"x"',
]  # fmt: skip
FRAMES = ["world", "body", "drone", "base_link", "x", "map", "odom", "", "World"]
EXTRA_KEYS = [
    key("extra"), key("meta"), key("x"), key("w"), key("pose"), key("position"),
    key("frame_id"), key("gate_id"), key("translation_m"), key(""), S(b'"caf\xc3\xa9"'),
    key("pos"), key("poses"), key("xx"), key("X"), key("translation_m2"), key("yaw_de"),
    S(b'"k\\u0065y"'), S(b'"a\\"b"'),
]  # fmt: skip
JUNK_LEAVES = [
    b"true", b"false", b"null", b"0", b"-0.0", b"1e5", b"1e400", b"NaN", b"-Infinity",
    b'"str"', b'""', b'"bo\\u0064y"', b'"wor\\\\\\"ld"', b'"caf\xc3\xa9"', b'"\xff"', b'"a\x01"',
    b"12345678901234567890123", b"5e-324", b"[]", b"{}",
]  # fmt: skip
GARBAGE = [b"x", b"}", b",", b" 1", b"{}", b"\x00", b"]", b'"', b"\xff", b" null"]

MUTATIONS = [
    "ws", "order", "extra", "number", "wrongtype", "string", "escape_key", "dup", "missing",
    "array_len", "gate_id", "frame", "bytes", "nonascii", "deep", "bigint",
]  # fmt: skip


def junk(rng: random.Random, depth: int):
    """A random JSON value (nested objects and arrays of all kinds of leaves)."""
    c = rng.randrange(6 if depth > 0 else 3)
    if c < 3:
        return rng.choice(JUNK_LEAVES) if c else N(valid_num(rng))
    if c == 3:
        return A(junk(rng, depth - 1) for _ in range(rng.randint(0, 3)))
    return O([rng.choice(EXTRA_KEYS), junk(rng, depth - 1)] for _ in range(rng.randint(0, 3)))


def entries(tree) -> list:
    """Every (container, index) of the tree below the root."""
    out = []

    def walk(v):
        if isinstance(v, O):
            for i, (_, x) in enumerate(v):
                out.append((v, i))
                walk(x)
        elif isinstance(v, A):
            for i, x in enumerate(v):
                out.append((v, i))
                walk(x)

    walk(tree)
    return out


def get(c, i):
    return c[i][1] if isinstance(c, O) else c[i]


def put(c, i, v) -> None:
    if isinstance(c, O):
        c[i][1] = v
    else:
        c[i] = v


def escape_key(k: bytes, rng: random.Random) -> S:
    body = k[1:-1]
    plain = [j for j, b in enumerate(body) if 32 <= b < 127 and b not in b'"\\']
    if not plain:
        return S(k)
    j = rng.choice(plain)
    return S(b'"' + body[:j] + b"\\u%04x" % body[j] + body[j + 1 :] + b'"')


def mutate(tree, kinds, rng: random.Random) -> bytes:
    """Apply the mutations ``kinds`` to ``tree`` and render it."""
    spaced = False
    byte_level = 0
    for kind in kinds:
        ents = entries(tree)
        keyed = [(c, i) for c, i in ents if isinstance(c, O)]
        objects = [tree] + [get(c, i) for c, i in ents if isinstance(get(c, i), O)]
        if kind == "ws":
            spaced = True
        elif kind == "order":
            for o in objects:
                rng.shuffle(o)
        elif kind == "extra":
            for _ in range(rng.randint(1, 3)):
                o = rng.choice(objects)
                o.insert(rng.randint(0, len(o)), [rng.choice(EXTRA_KEYS), junk(rng, 3)])
        elif kind == "number":
            numbers = [(c, i) for c, i in ents if isinstance(get(c, i), N)]
            for _ in range(rng.randint(1, 2) if numbers else 0):
                put(*rng.choice(numbers), rng.choice(NUMBER_TOKENS))
        elif kind == "wrongtype" and ents:
            put(*rng.choice(ents), rng.choice(WRONG_TOKENS))
        elif kind == "string":
            strings = [(c, i) for c, i in ents if isinstance(get(c, i), S)]
            if strings:
                put(*rng.choice(strings), rng.choice(STRING_TOKENS))
        elif kind == "escape_key" and keyed:
            c, i = rng.choice(keyed)
            c[i][0] = escape_key(c[i][0], rng)
        elif kind == "dup" and keyed:
            c, i = rng.choice(keyed)
            k, v = c[i]
            other = [k, rng.choice([copy.deepcopy(v), rng.choice(WRONG_TOKENS), junk(rng, 2)])]
            c.insert(i + rng.randint(0, 1), other)  # the valid one first or last
        elif kind == "missing" and ents:
            c, i = rng.choice(ents)
            del c[i]
        elif kind == "array_len":
            arrays = [get(c, i) for c, i in ents if isinstance(get(c, i), A)]
            if arrays:
                a = rng.choice(arrays)
                if a and rng.random() < 0.5:
                    del a[rng.randrange(len(a))]
                else:
                    a.insert(rng.randint(0, len(a)), N(valid_num(rng)))
        elif kind == "gate_id":
            where = [(c, i) for c, i in keyed if c[i][0] == key("gate_id")]
            if where:
                put(*rng.choice(where), rng.choice(GATE_IDS))
            else:
                tree.insert(rng.randint(0, len(tree)), [key("gate_id"), rng.choice(GATE_IDS)])
        elif kind == "frame":
            where = [(c, i) for c, i in keyed if c[i][0] == key("frame_id")]
            if where:
                put(*rng.choice(where), key(rng.choice(FRAMES)))
        elif kind == "nonascii":
            o = rng.choice(objects)
            o.insert(rng.randint(0, len(o)), [key("note"), S('"é ü ∑ 🚀"'.encode())])
        elif kind == "deep":
            depth = rng.randint(55, 70)  # around the kernel's nesting limit (64)
            o = rng.choice(objects)
            o.insert(rng.randint(0, len(o)), [key("deep"), b"[" * depth + b"1" + b"]" * depth])
        elif kind == "bigint":
            # long integers outside the fields read, below Python's 4300-digit int limit
            # (above it, see test_huge_integer_outside_the_fields_read)
            digits = str(rng.randint(1, 9)) + "".join(rng.choice("0123456789") for _ in range(rng.randint(19, 4200)))
            o = rng.choice(objects)
            o.insert(rng.randint(0, len(o)), [key("big"), N(digits.encode())])
        elif kind == "bytes":
            byte_level += 1
    data = render(tree, (lambda: rng.choice(WS)) if spaced else (lambda: b""))
    for _ in range(byte_level):
        data = mutate_bytes(data, rng)
    return data


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    c = rng.randrange(9)
    if c == 0 and data:
        return data[: rng.randrange(len(data))]  # truncated
    if c == 1:
        return data + rng.choice(GARBAGE)  # trailing garbage
    if c == 2:
        return rng.choice(WS[2:]) + data  # leading whitespace
    if c == 3:
        return data + rng.choice(WS[2:])  # trailing whitespace
    if c == 4:
        return b"\xef\xbb\xbf" + data  # UTF-8 byte order mark
    if c == 5 and data:
        j = rng.randrange(len(data))
        return data[:j] + rng.choice([b"\xff", b"\xc3", b"\x80", b"\xed\xa0\x80"]) + data[j:]
    if c == 6 and data:
        j = rng.randrange(len(data))
        return data[:j] + bytes([rng.randrange(256)]) + data[j + 1 :]
    if c == 7:
        return data + data  # two documents
    if rng.random() < 0.3:
        try:
            return data.decode().encode(rng.choice(["utf-16", "utf-16-le", "utf-32"]))
        except UnicodeDecodeError:
            return data
    return data.replace(b":", b" : ", 1)


# --------------------------------------------------------------------------- writing logs


def write_log(path, messages, *, chunk_size=300, compression="zstd"):
    """Write ``messages`` [(topic or channel key, log time, payload bytes)] as they are.

    A topic of :data:`SCHEMA` gets a channel with that schema; ``("dup", topic)`` is a
    second channel on ``topic``; ``("foreign", topic)`` a channel with schema ``foo.Bar``;
    ``("undefined", None)`` channel id 999, never defined.
    """
    with LogWriter(path, "json", force=True, chunk_size=chunk_size, compression=compression) as w:
        extra: dict = {}
        for seq, (topic, t, data) in enumerate(messages):
            if isinstance(topic, str):
                cid = w._json_channel(topic, SCHEMA[topic])
            elif topic[0] == "undefined":
                cid = 999
            else:
                cid = extra.get(topic)
                if cid is None:
                    kind, name = topic
                    if kind == "dup":
                        w._json_channel(name, SCHEMA[name])
                        sid = w._json_schema_ids[SCHEMA[name]]
                        meta = {"copy": "2"}
                    else:
                        sid = w._mcap.register_schema("foo.Bar", "jsonschema", b"{}")
                        meta = {}
                    cid = extra[topic] = w._mcap.register_channel(name, "json", sid, meta)
            w._mcap.add_message(cid, t, bytes(data), t, seq)
    return path


def topic_name(topic) -> str | None:
    return topic if isinstance(topic, str) else topic[1]


def clean(topic, t, cmd_frame="body", gate_frame="drone", seed=0) -> bytes:
    """A valid payload (as the LogWriter writes it) of ``topic`` at ``t``."""
    tree = tree_of(topic_name(topic) or EXTRA, t, random.Random(seed), cmd_frame, gate_frame)
    return render(tree)


# --------------------------------------------------------------------------- comparing


@contextlib.contextmanager
def split_everything():
    """Every batch of two or more messages split between two threads
    (``columns.in_two_threads``), so that the split is checked too."""
    old = column_reader.SPLIT_MIN
    column_reader.SPLIT_MIN = 2
    try:
        yield
    finally:
        column_reader.SPLIT_MIN = old


def _outcome(fn, *args, **kw):
    try:
        return fn(*args, **kw), None
    except Exception as exc:  # noqa: BLE001 - compared below
        return None, exc


def same_array(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), what
    assert a.dtype == b.dtype and a.shape == b.shape, (what, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype.kind == "f":
        assert np.array_equal(a, b, equal_nan=True), (what, a, b)
        assert np.array_equal(np.signbit(a), np.signbit(b)), (what, "signed zeros", a, b)
        bits_a = np.ascontiguousarray(a).view(np.uint64)
        bits_b = np.ascontiguousarray(b).view(np.uint64)
        assert np.array_equal(bits_a, bits_b), (what, "bits (NaN payloads)", a, b)
    else:
        assert np.array_equal(a, b), (what, a, b)


def same_log(fast: FlightLog, ref: FlightLog) -> None:
    assert summary(fast) == summary(ref)
    for f in dataclasses.fields(FlightLog):
        a, b = getattr(fast, f.name), getattr(ref, f.name)
        if isinstance(b, np.ndarray):
            same_array(a, b, f.name)
        else:
            assert a == b, (f.name, a, b)
    assert list(fast.message_counts) == list(ref.message_counts), "message_counts order"


def summary(log: FlightLog) -> dict:
    """What a FlightLog read (for messages: its arrays are compared in full elsewhere)."""
    return {
        "message_counts": log.message_counts,
        "skipped": log.skipped,
        "warnings": log.warnings,
        "poses": len(log.pose_time_ns),
        "commands": len(log.cmd_time_ns),
        "gates": len(log.gate_time_ns),
        "cmd_frame": log.cmd_frame,
        "gate_frame": log.gate_frame,
    }


def both(path, **kw):
    """``read_log(path, **kw)`` with and without the fast path: identical results or errors.

    Returns the reference result (None if it raised) and the exception (or None).
    """
    with split_everything():
        fast, fast_exc = _outcome(read_log, path, fast=True, **kw)
    ref, ref_exc = _outcome(read_log, path, fast=False, **kw)
    if fast_exc is not None or ref_exc is not None:
        got = (type(fast_exc).__name__, str(fast_exc)) if fast_exc else ("returned", summary(fast))
        want = (type(ref_exc).__name__, str(ref_exc)) if ref_exc else ("returned", summary(ref))
        assert type(fast_exc) is type(ref_exc) and str(fast_exc) == str(ref_exc), f"fast path: {got}\nreference: {want}"
        return None, ref_exc
    same_log(fast, ref)
    return ref, None


def _messages(path, **kw):
    report: list[str] = []
    out = [
        (
            m.topic,
            m.log_time_ns,
            m.schema_name,
            m.encoding,
            repr(m.payload),
            m.publish_time_ns,
            m.sequence,
            m.data,
            m.channel,
        )
        for m in iter_log_messages(path, report=report, **kw)
    ]
    return out, report


def _copy(path, out, **kw):
    report: list[str] = []
    with LogWriter(out, "json", force=True) as w:
        n = w.copy_log(path, report=report, **kw)
    return n, report, out.read_bytes()


def same_scans(path, out_dir) -> None:
    """iter_log_messages, inspect_log and copy_log: identical with and without the fast path."""
    results = {}
    for on in (True, False):
        with split_everything():
            results[on] = (
                _outcome(_messages, path, fast=on),
                _outcome(_messages, path, decode=False, topics=[POSE, GATE, EXTRA], fast=on),
                _outcome(inspect_log, path, fast=on),
                _outcome(_copy, path, out_dir / f"copy_{on}.mcap", fast=on),
                _outcome(_copy, path, out_dir / f"copy_sub_{on}.mcap", topics=[CMD, FOREIGN], fast=on),
            )
    for what, (fast, fast_exc), (ref, ref_exc) in zip(
        ["iter_log_messages", "iter_log_messages(decode=False, topics)", "inspect_log", "copy_log", "copy_log(topics)"],
        results[True],
        results[False],
        strict=True,
    ):
        assert (type(fast_exc), str(fast_exc)) == (type(ref_exc), str(ref_exc)), what
        assert fast == ref, what


# --------------------------------------------------------------------------- generated logs

TOPIC_CHOICES = [POSE, CMD, GATE] * 3 + [TRUTH, EXTRA, DUP_POSE, FOREIGN_CH, UNDEFINED]


@st.composite
def flight_logs(draw):
    """(messages, write options, read options) of a log of mutated payloads."""
    disorder = draw(st.sampled_from([False, False, False, True]))
    cmd_frame = draw(st.sampled_from(["body", "world"]))
    gate_frame = draw(st.sampled_from(["drone", "world"]))
    base = draw(st.sampled_from([True, True, False]))
    specs = draw(
        st.lists(
            st.tuples(
                st.sampled_from(TOPIC_CHOICES),
                st.lists(st.sampled_from(MUTATIONS), max_size=3),
                st.integers(0, 2**32 - 1),
                st.sampled_from([1, 1, 1, 1, 0, -1]),  # time step, when out of order
            ),
            max_size=30,
        )
    )
    messages = []
    last: dict = {}
    t = T0

    def add(topic, data, step=1):
        nonlocal t
        t += DT
        name = topic_name(topic)
        when = t if step == 1 or name not in last else last[name] + (step * DT // 2)
        last[name] = when
        messages.append((topic, when, data))

    if base:
        for k in range(2):
            for topic in (POSE, GATE, CMD):
                add(topic, clean(topic, t, cmd_frame, gate_frame, seed=k))
    for topic, kinds, seed, step in specs:
        rng = random.Random(seed)
        tree = tree_of(topic_name(topic) or EXTRA, t + DT, rng, cmd_frame, gate_frame)
        add(topic, mutate(tree, kinds, rng), step if disorder else 1)
    if base:
        for topic in (CMD, POSE, GATE):
            add(topic, clean(topic, t, cmd_frame, gate_frame, seed=7))
    write = {
        "chunk_size": draw(st.sampled_from([300, 300, 1000, 1 << 20])),
        "compression": draw(st.sampled_from(["zstd", "none", "lz4"])),
    }
    read = {
        "topics": draw(st.sampled_from([DEFAULT_TOPICS, DEFAULT_TOPICS, LogTopics(gate=None), LogTopics(truth=None)])),
        "strict": draw(st.sampled_from([False, False, True])),
    }
    return messages, write, read


def _note(messages, write, read) -> None:
    note(f"write options {write}, read options {read}")
    for topic, t, data in messages:
        note(f"  {topic!r} t={t} {data!r}")


def _event(log, exc) -> None:
    if exc is not None:
        event(f"raises {type(exc).__name__}: {str(exc).split(': ', 1)[-1][:25]}")
    else:
        event(f"reads, {'some' if sum(log.skipped.values()) else 'no'} messages skipped")


@settings(HYPOTHESIS, max_examples=150)
@given(flight_logs())
def test_read_log_same_with_and_without_columns(tmp_path_factory, case):
    messages, write, read = case
    _note(messages, write, read)
    path = write_log(tmp_path_factory.mktemp("gen") / "log.mcap", messages, **write)
    _event(*both(path, **read))


@settings(HYPOTHESIS, max_examples=60)
@given(flight_logs())
def test_scans_same_with_and_without_columns(tmp_path_factory, case):
    messages, write, _ = case
    _note(messages, write, {})
    d = tmp_path_factory.mktemp("scan")
    same_scans(write_log(d / "log.mcap", messages, **write), d)


@settings(HYPOTHESIS, max_examples=100)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([POSE, CMD, GATE]),
            st.lists(st.sampled_from(MUTATIONS), max_size=4),
            st.integers(0, 2**32 - 1),
        ),
        min_size=1,
        max_size=60,
    ),
    st.sampled_from([300, 1 << 20]),
)
def test_many_mutated_messages_in_order(tmp_path_factory, specs, chunk_size):
    """Mostly well-formed logs (times in order, a valid message of each topic at both
    ends), so that the comparison is about the values and skips, not about errors."""
    messages = []
    t = T0
    for k, topic in enumerate((POSE, CMD, GATE)):
        messages.append((topic, t + k, clean(topic, t, seed=k)))
    for topic, kinds, seed in specs:
        t += DT
        rng = random.Random(seed)
        messages.append((topic, t, mutate(tree_of(topic, t, rng, "body", "drone"), kinds, rng)))
    t += DT
    for k, topic in enumerate((POSE, CMD, GATE)):
        messages.append((topic, t + k, clean(topic, t, seed=k)))
    _note(messages, {"chunk_size": chunk_size}, {})
    path = write_log(tmp_path_factory.mktemp("order") / "log.mcap", messages, chunk_size=chunk_size)
    _event(*both(path))


# --------------------------------------------------------------------------- fixed nasty payloads


def _pose_with(x=b"1.5", y=b"-2.0", z=b"3.25", qx=b"0.0", qy=b"0.0", qz=b"0.0", qw=b"1.0") -> bytes:
    return (
        b'{"timestamp":{"sec":1,"nsec":2},"frame_id":"world","pose":{"position":{"x":%s,"y":%s,'
        b'"z":%s},"orientation":{"x":%s,"y":%s,"z":%s,"w":%s}}}' % (x, y, z, qx, qy, qz, qw)
    )


def _cmd_with(x=b"1.0", frame=b'"body"', extra=b"") -> bytes:
    return b'{"timestamp":{"sec":1,"nsec":2},"frame_id":%s,"linear":{"x":%s,"y":0.5,"z":-0.25}%s}' % (
        frame,
        x,
        extra,
    )


def _gate_with(gid=b"2", frame=b'"drone"', tb=b"[0.2,0.2,0.1]", yaw=b"5.0", x=b"3.0") -> bytes:
    return (
        b'{"timestamp":{"sec":1,"nsec":2},"gate_id":%s,"frame_id":%s,"pose":{"position":'
        b'{"x":%s,"y":0.0,"z":0.0},"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}},'
        b'"error_bounds":{"translation_m":%s,"yaw_deg":%s}}' % (gid, frame, x, tb, yaw)
    )


_POSE_OK = _pose_with()
NASTY = [
    # numbers in every form, in a field read
    *((f"pose x={t.decode()[:40]}", POSE, _pose_with(x=t)) for t in NUMBER_TOKENS),
    *((f"pose qw={t[:40]}", POSE, _pose_with(qw=t.encode())) for t in VALID_SPECIAL),
    *((f"cmd x={t.decode()[:40]}", CMD, _cmd_with(x=t)) for t in NUMBER_TOKENS[:30]),
    *((f"gate yaw={t.decode()[:40]}", GATE, _gate_with(yaw=t)) for t in NUMBER_TOKENS[:30]),
    ("pose x=-0 y=-0.0", POSE, _pose_with(x=b"-0", y=b"-0.0", z=b"-0e5")),
    ("pose 20-digit", POSE, _pose_with(x=b"12345678901234567890", y=b"0.12345678901234567890")),
    ("pose 19-digit", POSE, _pose_with(x=b"1234567890123456789", y=b"0.1234567890123456789")),
    ("pose subnormals", POSE, _pose_with(x=b"5e-324", y=b"2.2250738585072009e-308")),
    ("pose halfway", POSE, _pose_with(x=b"9007199254740993", y=b"9007199254740995", z=b"4503599627370497.5")),
    # escapes, non-ASCII, bad UTF-8, control characters
    ("escaped key", POSE, _POSE_OK.replace(b'"pose"', b'"p\\u006fse"')),
    ("escaped x key", POSE, _POSE_OK.replace(b'"x"', b'"\\u0078"', 1)),
    ("escaped pose frame", POSE, _POSE_OK.replace(b'"world"', b'"wor\\"ld"')),
    ("cmd frame bo\\u0064y", CMD, _cmd_with(frame=b'"bo\\u0064y"')),
    ("cmd frame wor\\u006cd", CMD, _cmd_with(frame=b'"wor\\u006cd"')),
    ("cmd frame escaped quote", CMD, _cmd_with(frame=b'"wor\\"ld"')),
    ("cmd frame non-ascii", CMD, _cmd_with(frame='"wörld"'.encode())),
    ("cmd frame bad utf-8", CMD, _cmd_with(frame=b'"wor\xffld"')),
    ("cmd frame NUL", CMD, _cmd_with(frame=b'"body\x00"')),
    ("cmd frame DEL", CMD, _cmd_with(frame=b'"body\x7f"')),
    ("cmd frame raw tab", CMD, _cmd_with(frame=b'"bo\tdy"')),
    ("cmd non-ascii extra", CMD, _cmd_with(extra=',"note":"café"'.encode())),
    ("cmd escaped extra", CMD, _cmd_with(extra=b',"note":"a\\nb\\u00e9\\\\"')),
    ("cmd lone surrogate", CMD, _cmd_with(extra=b',"note":"\\ud800"')),
    ("cmd bad escape", CMD, _cmd_with(extra=b',"note":"\\x41"')),
    ("cmd bad utf-8 extra", CMD, _cmd_with(extra=b',"note":"\xc3"')),
    ("cmd overlong utf-8", CMD, _cmd_with(extra=b',"note":"\xc0\xaf"')),
    ("cmd surrogate utf-8", CMD, _cmd_with(extra=b',"note":"\xed\xa0\x80"')),
    ("cmd BOM", CMD, b"\xef\xbb\xbf" + _cmd_with()),
    ("cmd utf-16", CMD, _cmd_with().decode().encode("utf-16")),
    ("cmd utf-16-le", CMD, _cmd_with().decode().encode("utf-16-le")),
    # frames
    *((f"cmd frame {f}", CMD, _cmd_with(frame=key(f))) for f in FRAMES),
    *((f"gate frame {f}", GATE, _gate_with(frame=key(f))) for f in FRAMES),
    ("cmd frame null", CMD, _cmd_with(frame=b"null")),
    ("cmd frame number", CMD, _cmd_with(frame=b"1")),
    ("cmd frame list", CMD, _cmd_with(frame=b'["body"]')),
    ("cmd frame object", CMD, _cmd_with(frame=b'{"a":1}')),
    # duplicates
    ("dup x last valid", POSE, _POSE_OK.replace(b'"x":1.5', b'"x":"bad","x":1.5')),
    ("dup x first valid", POSE, _POSE_OK.replace(b'"x":1.5', b'"x":1.5,"x":"bad"')),
    ("dup x both valid", POSE, _POSE_OK.replace(b'"x":1.5', b'"x":7.0,"x":1.5')),
    ("dup pose", POSE,
     _POSE_OK[:-1] + b',"pose":{"position":{"x":1,"y":2,"z":3},"orientation":{"x":0,"y":0,"z":0,"w":1}}}'),
    ("dup cmd frame", CMD, _cmd_with(frame=b'"world","frame_id":"body"')),
    ("dup cmd frame bad last", CMD, _cmd_with(frame=b'"body","frame_id":"x"')),
    ("dup gate_id", GATE, _gate_with(gid=b'2,"gate_id":5')),
    ("dup error_bounds", GATE, _gate_with()[:-1] + b',"error_bounds":{"translation_m":[1,2,3],"yaw_deg":1}}'),
    ("dup non-read key", POSE, _POSE_OK.replace(b'"frame_id":"world"', b'"frame_id":"world","frame_id":1')),
    # missing fields, wrong types
    ("pose no w", POSE, _POSE_OK.replace(b',"w":1.0', b"")),
    ("pose no pose", POSE, b'{"timestamp":{"sec":1,"nsec":2},"frame_id":"world"}'),
    ("pose empty object", POSE, b"{}"),
    ("pose array", POSE, b"[]"),
    ("pose null", POSE, b"null"),
    ("pose number", POSE, b"1"),
    ("pose string", POSE, b'"pose"'),
    ("pose empty", POSE, b""),
    ("pose position list", POSE, _POSE_OK.replace(b'{"x":1.5,"y":-2.0,"z":3.25}', b"[1.5,-2.0,3.25]")),
    ("pose position null", POSE, _POSE_OK.replace(b'{"x":1.5,"y":-2.0,"z":3.25}', b"null")),
    ("pose orientation string", POSE, _POSE_OK.replace(b'{"x":0.0,"y":0.0,"z":0.0,"w":1.0}', b'"q"')),
    ("pose x bool", POSE, _pose_with(x=b"true")),
    ("pose all null", POSE, _pose_with(*[b"null"] * 7)),
    ("cmd linear number", CMD, b'{"timestamp":{"sec":1,"nsec":2},"frame_id":"body","linear":5}'),
    ("cmd no frame", CMD, b'{"linear":{"x":1,"y":2,"z":3}}'),
    # gate: translation_m and gate_id
    *((f"gate tb {tb.decode()}", GATE, _gate_with(tb=tb)) for tb in (
        b"[0.2,0.2]", b"[0.2,0.2,0.1,0.4]", b"[]", b"null", b"[null,null,null]", b"[[0.2],0.2,0.1]",
        b'{"0":1}', b'[0.2,"0.2",0.1]', b"[0.2,NaN,0.1]", b"[1e400,0,0]", b"[ 0.2 , 0.2 , 0.1 ]",
        b"[0.2,0.2,0.1,]", b'"abc"',
    )),
    *((f"gate id {g.decode()[:30]}", GATE, _gate_with(gid=g)) for g in GATE_IDS),
    ("gate yaw null", GATE, _gate_with(yaw=b"null")),
    ("gate x NaN", GATE, _gate_with(x=b"NaN")),
    ("gate x null", GATE, _gate_with(x=b"null")),
    # structure
    ("truncated", POSE, _POSE_OK[:-1]),
    ("truncated mid number", POSE, _POSE_OK[:70]),
    ("trailing garbage", POSE, _POSE_OK + b"x"),
    ("trailing brace", POSE, _POSE_OK + b"}"),
    ("two documents", POSE, _POSE_OK + _POSE_OK),
    ("two documents spaced", POSE, _POSE_OK + b" " + _POSE_OK),
    ("leading ws", POSE, b" \t\r\n" + _POSE_OK),
    ("trailing ws", POSE, _POSE_OK + b" \t\r\n"),
    ("ws everywhere", POSE, render(tree_of(POSE, T0, random.Random(3), "body", "drone"), lambda: b" \t\r\n")),
    ("trailing comma", POSE, _POSE_OK[:-1] + b",}"),
    ("missing comma", POSE, _POSE_OK.replace(b',"frame_id"', b' "frame_id"')),
    ("missing colon", POSE, _POSE_OK.replace(b'"frame_id":', b'"frame_id" ')),
    ("single quotes", POSE, _POSE_OK.replace(b'"world"', b"'world'")),
    ("mismatched brackets", POSE, _POSE_OK.replace(b'"world"', b'[1}')),
    ("nul byte", POSE, _POSE_OK.replace(b",", b",\x00", 1)),
    ("deep 63", POSE, _POSE_OK[:-1] + b',"d":' + b"[" * 62 + b"]" * 62 + b"}"),
    ("deep 64", POSE, _POSE_OK[:-1] + b',"d":' + b"[" * 63 + b"]" * 63 + b"}"),
    ("deep 65", POSE, _POSE_OK[:-1] + b',"d":' + b"[" * 64 + b"]" * 64 + b"}"),
    ("deep 3000", POSE, _POSE_OK[:-1] + b',"d":' + b"[" * 3000 + b"]" * 3000 + b"}"),
    ("deep objects", POSE, _POSE_OK[:-1] + b',"d":' + b'{"a":' * 70 + b"1" + b"}" * 70 + b"}"),
    ("nested extras", GATE, _gate_with()[:-1] + b',"pose2":{"pose":{"position":{"x":"no"}}},'
     b'"l":[{"x":[true,false,null]},"s",-0.0,1e400,NaN]}'),
    ("4000-digit int extra", POSE, _POSE_OK[:-1] + b',"big":' + b"7" * 4000 + b"}"),
    ("long float extra", POSE, _POSE_OK[:-1] + b',"big":1.' + b"7" * 5000 + b"}"),
    ("4000-digit int field", POSE, _pose_with(x=b"7" * 4000)),
    ("5000-digit int field", POSE, _pose_with(x=b"7" * 5000)),
    ("5000-digit float field", POSE, _pose_with(x=b"0." + b"7" * 5000)),
    ("huge exponent field", POSE, _pose_with(x=b"1e" + b"9" * 30)),
    ("NaN extra", CMD, _cmd_with(extra=b',"n":NaN,"i":-Infinity')),
]  # fmt: skip


def _around(topic, payload, t=T0, cmd_frame="body", gate_frame="drone") -> list:
    """``payload`` on ``topic`` between valid messages of every topic."""
    msgs = []
    for k in range(2):
        for tp in (POSE, CMD, GATE):
            t += DT
            msgs.append((tp, t, clean(tp, t, cmd_frame, gate_frame, seed=k)))
    t += DT
    msgs.append((topic, t, payload))
    for tp in (GATE, POSE, CMD):
        t += DT
        msgs.append((tp, t, clean(tp, t, cmd_frame, gate_frame, seed=5)))
    return msgs


@pytest.mark.parametrize("chunk_size", [1 << 20, 300])
@pytest.mark.parametrize(("topic", "payload"), [p[1:] for p in NASTY], ids=[p[0] for p in NASTY])
def test_nasty_payload(tmp_path, topic, payload, chunk_size):
    path = write_log(tmp_path / "log.mcap", _around(topic, payload), chunk_size=chunk_size)
    both(path)
    both(path, strict=True)


def test_all_nasty_payloads_in_one_log(tmp_path):
    for compression in ("zstd", "none"):
        for chunk_size in (300, 1 << 20):
            msgs, t = [], T0
            for k, (_, topic, payload) in enumerate(NASTY):
                t += DT
                # only the frames matter for errors: keep the command frames consistent
                if topic == CMD and b"body" not in payload:
                    continue
                if topic == GATE and b'"world"' in payload:
                    continue
                for tp in (POSE, CMD, GATE):
                    msgs.append((tp, t, clean(tp, t, seed=k)))
                    t += 1
                msgs.append((topic, t, payload))
            path = tmp_path / f"all_{compression}_{chunk_size}.mcap"
            write_log(path, msgs, chunk_size=chunk_size, compression=compression)
            log, exc = both(path)
            assert exc is None, exc
            assert sum(log.skipped.values()) > 50  # most are skipped, the rest read
            same_scans(path, tmp_path)


# --------------------------------------------------------------------------- errors and order


def _valid(topics_times, cmd_frame="body", gate_frame="drone"):
    return [(tp, t, clean(tp, t, cmd_frame, gate_frame, seed=i)) for i, (tp, t) in enumerate(topics_times)]


@pytest.mark.parametrize("chunk_size", [1 << 20, 300, 100])
@pytest.mark.parametrize(
    "case",
    [
        "pose equal", "pose back", "cmd equal", "cmd back", "gate equal", "gate back",
        "truth equal", "truth back", "extra back", "dup pose back", "bad payload back",
        "two errors", "no commands", "all commands bad", "mixed cmd frames", "mixed gate frames",
        "unknown schema", "unknown schema after time error", "missing gate",
    ],
)  # fmt: skip
def test_errors_and_time_order(tmp_path, case, chunk_size):
    t = [T0 + k * DT for k in range(12)]
    base = [(POSE, t[0]), (CMD, t[0]), (GATE, t[0]), (TRUTH, t[0]), (EXTRA, t[0])]
    base += [(POSE, t[1]), (CMD, t[1]), (GATE, t[1]), (TRUTH, t[1]), (EXTRA, t[1])]
    msgs = _valid(base)
    tail = _valid([(POSE, t[5]), (CMD, t[5]), (GATE, t[5])])
    if case.endswith(" equal") or case.endswith(" back"):
        name, how = case.rsplit(" ", 1)
        topic = {
            "pose": POSE,
            "cmd": CMD,
            "gate": GATE,
            "truth": TRUTH,
            "extra": EXTRA,
            "dup pose": DUP_POSE,
            "bad payload": POSE,
        }[name]
        when = t[1] if how == "equal" else t[0] + 1
        payload = b"{garbage" if name == "bad payload" else clean(topic, when)
        msgs += _valid([(POSE, t[2]), (CMD, t[2])]) + [(topic, when, payload)] + tail
    elif case == "two errors":  # the first in file order is reported
        msgs += [(GATE, t[0], clean(GATE, t[0])), (CMD, t[0], clean(CMD, t[0])), *tail]
    elif case == "no commands":
        msgs = [m for m in msgs if m[0] != CMD]
    elif case == "all commands bad":
        msgs = [(tp, tt, _cmd_with(x=b"NaN") if tp == CMD else d) for tp, tt, d in msgs]
        msgs += [(CMD, t[6], _cmd_with(frame=b'"x"')), (CMD, t[7], b"{")]
    elif case.startswith("mixed"):
        topic = CMD if "cmd" in case else GATE
        msgs += [(topic, t[3], clean(topic, t[3], "world", "world"))] + tail
    elif case.startswith("unknown schema"):
        if case.endswith("time error"):
            msgs += [(CMD, t[0], clean(CMD, t[0]))]
        msgs += [(FOREIGN_CH, t[3], b"{}")]
        # the foreign schema on a topic read_log reads
        messages = [(("foreign", POSE) if m[0] == FOREIGN_CH else m[0], m[1], m[2]) for m in msgs]
        msgs = messages + tail
    elif case == "missing gate":
        msgs = [m for m in msgs if m[0] != GATE]
    path = write_log(tmp_path / "log.mcap", msgs, chunk_size=chunk_size)
    _, exc = both(path)
    both(path, strict=True)
    both(path, topics=LogTopics(gate=None, truth=None))
    if case not in ("gate equal", "truth equal", "extra back"):
        assert exc is not None, case
    same_scans(path, tmp_path)


def test_channels_defined_between_messages_and_undefined_ones(tmp_path):
    t = [T0 + k * DT for k in range(20)]
    msgs = _valid([(POSE, t[0]), (CMD, t[0])])
    msgs += [(UNDEFINED, t[1], b"{}"), (GATE, t[1], clean(GATE, t[1])), (UNDEFINED, t[2], b"x")]
    msgs += _valid([(POSE, t[3]), (DUP_POSE, t[4]), (CMD, t[4]), (EXTRA, t[4]), (TRUTH, t[4])])
    msgs += [(FOREIGN_CH, t[5], b"not json"), (POSE, t[6], clean(POSE, t[6])), (DUP_POSE, t[7], b"[")]
    msgs += _valid([(POSE, t[8]), (CMD, t[8]), (GATE, t[8])])
    for chunk_size in (100, 300, 1 << 20):
        for compression in ("zstd", "lz4", "none"):
            path = write_log(tmp_path / "log.mcap", msgs, chunk_size=chunk_size, compression=compression)
            log, exc = both(path)
            assert exc is None
            assert log.skipped == {POSE: 1} and any("never defined" in w for w in log.warnings)
            same_scans(path, tmp_path)


# --------------------------------------------------------------------------- damaged chunk records


def chunk_data_spans(raw: bytes) -> list[tuple[int, int]]:
    """(start, end) of the records of every uncompressed chunk of an MCAP file."""
    spans, pos = [], 8
    while pos + 9 <= len(raw):
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        if opcode == 0x06:
            (clen,) = struct.unpack_from("<I", raw, pos + 9 + 28)
            start = pos + 9 + 32 + clen + 8
            spans.append((start, pos + 9 + length))
        if opcode == 0x0F:
            break
        pos += 9 + length
    return spans


def without_crcs(raw: bytes) -> bytearray:
    """``raw`` with the chunk CRCs zeroed (not checked), so that damaged records are read."""
    out = bytearray(raw)
    pos = 8
    while pos + 9 <= len(out):
        opcode, length = struct.unpack_from("<BQ", out, pos)
        if opcode == 0x06:
            struct.pack_into("<I", out, pos + 9 + 24, 0)
        if opcode == 0x0F:
            break
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def plain_log(tmp_path_factory):
    """A valid uncompressed log with several chunks, its bytes and its chunk data spans."""
    d = tmp_path_factory.mktemp("plain")
    msgs, t = [], T0
    for k in range(12):
        for topic in (POSE, GATE, CMD, EXTRA, TRUTH) if k % 3 else (POSE, CMD, GATE):
            t += DT
            msgs.append((topic, t, clean(topic, t, seed=k)))
    raw = without_crcs(write_log(d / "plain.mcap", msgs, chunk_size=1500, compression="none").read_bytes())
    return _Plain(d, bytes(raw), chunk_data_spans(raw))


@dataclasses.dataclass(repr=False)
class _Plain:
    dir: object
    raw: bytes
    spans: list

    def __repr__(self) -> str:
        return f"<plain log, {len(self.raw)} bytes, chunks at {self.spans}>"


@settings(HYPOTHESIS, max_examples=120)
@given(st.data())
def test_damaged_chunk_records(plain_log, data):
    """Random bytes overwritten inside chunk records (framing, opcodes, lengths, channel ids,
    times, payloads), CRCs off: the scan of records into columns must agree with the
    record-by-record scan."""
    d, raw, spans = plain_log.dir, plain_log.raw, plain_log.spans
    out = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 4))):
        a, b = data.draw(st.sampled_from(spans))
        at = data.draw(st.integers(a, b - 1))
        patch = data.draw(st.binary(min_size=1, max_size=9))[: b - at]
        out[at : at + len(patch)] = patch
    note(f"damage: {[(i, raw[i], out[i]) for i in range(len(raw)) if raw[i] != out[i]]}")
    path = d / "damaged.mcap"
    path.write_bytes(bytes(out))
    _event(*both(path))
    same_scans(path, d)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_truncated_logs(plain_log, compression):
    """Cut-off files: the cut chunk is read record by record on both paths, the chunks
    before it as columns or not."""
    d = plain_log.dir
    if compression == "none":
        raw = plain_log.raw
    else:
        msgs, t = [], T0
        for k in range(30):
            for topic in (POSE, GATE, CMD):
                t += DT
                msgs.append((topic, t, clean(topic, t, seed=k)))
        raw = write_log(d / "z.mcap", msgs, chunk_size=900, compression=compression).read_bytes()
    path = d / f"cut_{compression}.mcap"
    for end in range(8, len(raw), 197):
        path.write_bytes(raw[:end])
        both(path)
        if end % 5 == 0:
            same_scans(path, d)


# --------------------------------------------------------------------------- the fast path is used


def test_kernels_accept_the_usual_payloads(tmp_path, monkeypatch):
    """Not a vacuous comparison: valid payloads, however spaced, ordered or padded with
    keys nobody reads, are decided by the kernels and never reach the Python reader."""
    seen = []
    real = reader.json_rows

    def spy(schema, buf, starts, ends):
        values, frames, ok = real(schema, buf, starts, ends)
        seen.append((schema, ok.copy()))
        return values, frames, ok

    monkeypatch.setattr(reader, "json_rows", spy)
    msgs, t = [], T0
    rng = random.Random(1)
    benign = O([[key("a"), A([N(b"1"), b"true", b"false", b"null", key("s"), O()])], [key("b"), A()]])
    for k in range(200):
        t += DT
        topic = (POSE, CMD, GATE)[k % 3]
        tree = tree_of(topic, t, rng, "body", "drone")
        for c, i in entries(tree):
            if isinstance(get(c, i), N) and c[i][0] != key("gate_id"):
                put(c, i, N(repr(rng.uniform(-50, 50)).encode()))
        for o in [tree] + [get(c, i) for c, i in entries(tree) if isinstance(get(c, i), O)]:
            if rng.random() < 0.3:
                o.insert(rng.randint(0, len(o)), [key("extra"), copy.deepcopy(benign)])
        msgs.append((topic, t, mutate(tree, [m for m in ("ws", "order") if rng.random() < 0.5], rng)))
    path = write_log(tmp_path / "log.mcap", msgs, chunk_size=1000)
    both(path)
    assert {s for s, _ in seen} == {"foxglove.PoseInFrame", "sbc.VelocityCommand", "sbc.GateEstimate"}
    ok = np.concatenate([o for _, o in seen])
    assert ok.all()
    seen.clear()
    read_log(path, fast=False)
    assert not seen


@pytest.mark.parametrize("topic", [POSE, CMD, GATE])
def test_kernel_rows_are_the_python_rows(topic):
    """Message level, many payloads: every message the kernels accept gives, bit for bit,
    the row and frame the reference row functions give for ``json.loads`` of it."""
    kind = SCHEMA[topic]
    row_of = {POSE: rows.pose_row, CMD: rows.command_row, GATE: rows.gate_row}[topic]
    master = random.Random(11)
    accepted = 0
    for _ in range(6):
        payloads = []
        for _ in range(500):
            rng = random.Random(master.getrandbits(32))
            pool = MUTATIONS if rng.random() < 0.3 else ["ws", "order", "dup", "gate_id", "frame", "extra"]
            kinds = [rng.choice(pool) for _ in range(rng.randint(0, 3))]
            frames = (rng.choice(["body", "world"]), rng.choice(["drone", "world"]))
            payloads.append(mutate(tree_of(topic, T0, rng, *frames), kinds, rng))
        lengths = np.array([len(p) for p in payloads], np.int64)
        ends = np.cumsum(lengths)
        buf = np.frombuffer(b"".join(payloads), np.uint8)
        values, frames, ok = column_reader.json_rows(kind, buf, ends - lengths, ends)
        for i in np.flatnonzero(ok).tolist():
            row, frame = row_of(kind, json.loads(payloads[i]))
            want = np.asarray(row, dtype=float)
            assert np.array_equal(want.view(np.uint64), values[i].view(np.uint64)), payloads[i]
            assert frame == (None if frames is None else frames[0][frames[1][i]]), payloads[i]
        accepted += int(ok.sum())
    assert accepted > 200  # the rest are left to Python (see the other tests)


# --------------------------------------------------------------------------- times, channels, ROS 2


def test_log_times_up_to_int64_max(tmp_path):
    """Times just below 2**63 (int64 columns) read the same; a message at or past it is
    skipped and counted by both readers (and by every scan)."""
    top = (1 << 63) - 1
    msgs = [
        (tp, top - 10 * DT + k * DT + j, clean(tp, T0, seed=k))
        for k in range(10)
        for j, tp in enumerate((POSE, CMD, GATE))
    ]
    msgs.append((GATE, top, clean(GATE, T0)))
    for chunk_size in (100, 1 << 20):
        path = write_log(tmp_path / "log.mcap", msgs, chunk_size=chunk_size)
        log, exc = both(path)
        assert exc is None and log.gate_time_ns[-1] == top
        same_scans(path, tmp_path)
        path = write_log(tmp_path / "log.mcap", msgs + [(POSE, top + 5, clean(POSE, T0))], chunk_size=chunk_size)
        late, exc = both(path)
        assert exc is None and np.array_equal(late.pose_time_ns, log.pose_time_ns)
        past = "skipped 1 messages with log times past the int64 nanoseconds range (2**63 ns, the year 2262)"
        assert late.warnings == (*log.warnings, past)
        same_scans(path, tmp_path)


def _redefined_log(path, case):
    """A log whose pose channel id is defined again between messages (``case``: onto
    another topic, with another schema, or onto the command topic with its schema)."""
    from mcap.records import Channel

    with LogWriter(path, "json", force=True, chunk_size=400) as w:
        t = T0
        for k in range(3):
            for topic in (POSE, CMD, GATE):
                t += DT
                w._mcap.add_message(w._json_channel(topic, SCHEMA[topic]), t, clean(topic, t, seed=k), t, 0)
        pose_id = w._channels[("json", POSE, SCHEMA[POSE])]
        topic, schema = {
            "other topic": (EXTRA, POSE),
            "other schema": (POSE, GATE),
            "pose to command": (CMD, CMD),
            "pose to gate": (GATE, GATE),
        }[case]
        sid = w._json_schema_ids[SCHEMA[schema]]
        w._mcap._to_chunk(Channel(id=pose_id, topic=topic, message_encoding="json", schema_id=sid, metadata={}))
        for k in range(3):
            for tp in (POSE, CMD, GATE):
                t += DT
                data = clean(topic if tp == POSE else tp, t, seed=k)
                w._mcap.add_message(w._json_channel(tp, SCHEMA[tp]), t, data, t, 0)
    return path


@pytest.mark.parametrize("case", ["other topic", "other schema"])
def test_channel_redefined_mid_log(tmp_path, case):
    path = _redefined_log(tmp_path / "log.mcap", case)
    both(path)
    same_scans(path, tmp_path)


def test_ros2_logs(tmp_path):
    """ROS 2 (CDR) logs take the record-by-record row functions on both paths: same results,
    also with undecodable payloads and a second chunk layout."""
    for chunk_size in (300, 1 << 20):
        path = tmp_path / "ros.mcap"
        rng = random.Random(4)
        with LogWriter(path, "ros2", force=True, chunk_size=chunk_size) as w:
            w.write_gate_error_bounds((0.2, 0.2, 0.1), 5.0)
            for k in range(20):
                t = T0 + k * DT
                w.write_pose(t, [rng.uniform(-5, 5) for _ in range(3)], (0, 0, 0, 1))
                w.write_gate_estimate(t, k % 3, (3, 0, 1), (0, 0, 0, 1), "drone")
                w.write_command(t + 1, [rng.uniform(-1, 1) for _ in range(3)], "body")
                if k % 4 == 1:
                    cid = w._ros_channels[POSE]
                    w._mcap.add_message(cid, t + 2, b"\x00\x01\x00\x00\x05", t + 2, 0)
                if k % 5 == 2:
                    cid = w._ros_channels[f"{GATE}/gate_{k % 3}"]  # the gate's own topic
                    w._mcap.add_message(cid, t + 3, b"", t + 3, 0)
        log, exc = both(path)
        assert exc is None and log.skipped
        both(path, strict=True)
        same_scans(path, tmp_path)


# --------------------------------------------------------------------------- discrepancies found
# Each test below is a minimal case where the two paths once differed (see its docstring).


def test_huge_integer_outside_the_fields_read(tmp_path):
    """Once a discrepancy: an integer of more than 4300 digits under a key read_log does
    not read. Python's json refuses it (``ValueError: Exceeds the limit (4300 digits) for
    integer string conversion``, sys.int_max_str_digits), so the reference skips the
    message as malformed; ``json_extract`` checked only the number's syntax there. Fixed:
    it leaves any integer over 640 digits (the lowest limit Python allows) to the reference."""
    payload = _POSE_OK[:-1] + b',"big":' + b"1" * 4301 + b"}"
    path = write_log(tmp_path / "log.mcap", _around(POSE, payload))
    both(path)


def test_gate_time_past_int64_then_just_below(tmp_path):
    """Once a discrepancy: gate log times on both sides of 2**63 ns, the second earlier.

    The reference raises "time does not increase on /perception/gate". The fast path did
    not: the chunk with the time >= 2**63 is read record by record (it does not fit the
    int64 columns), so the topic's last time is a Python int >= 2**63; the next chunk was
    compared in NumPy, which promoted both to float64, where 2**63 + 100 and 2**63 - 100 are
    the same double (and equal times are allowed on the gate topic). Fixed: the last time
    is compared with the batch's first as Python ints before any array arithmetic."""
    big = 1 << 63
    msgs = _valid([(POSE, T0), (CMD, T0)])
    msgs += [(GATE, big + 100, b"{"), (GATE, big - 100, clean(GATE, T0))]
    path = write_log(tmp_path / "log.mcap", msgs, chunk_size=100)  # one message per chunk
    both(path)


def test_skipped_dict_order(tmp_path):
    """Once a discrepancy, in order only: ``FlightLog.skipped`` compared equal, but its keys
    came in another order. The reference fills it in message order (here the command is
    skipped first); the column reader handles a run of messages channel by channel, in the
    order of each channel's first message in the run (the pose channel, whose valid message
    comes before the bad command). Fixed: ``skipped`` is sorted by topic, as ``warnings``."""
    msgs = _valid([(POSE, T0), (CMD, T0), (GATE, T0), (POSE, T0 + 1)])  # channels defined
    msgs += [(CMD, T0 + 2, b"{"), (POSE, T0 + 3, b"{")]  # in one run of messages
    path = write_log(tmp_path / "log.mcap", msgs, chunk_size=1 << 20)
    log, _ = both(path)  # equal as dicts
    fast = read_log(path)
    assert list(fast.skipped) == list(log.skipped)


@pytest.mark.parametrize("case", ["pose to command", "pose to gate"])
def test_channel_redefined_onto_another_role(tmp_path, case):
    """Once a discrepancy: the pose channel's id is defined again, now on the command (or
    gate) topic with that topic's schema (a file MCAP forbids, but readable).

    read_log cached the validated schema per channel id and kept it while the channel's
    role was looked up again: the channel got the new role with the old type. The
    reference then skipped the messages as malformed, while the fast path appended 7-wide
    pose rows to the 3-wide command rows and raised ValueError. Fixed: everything cached
    per channel id is forgotten when channels are (re)defined."""
    path = _redefined_log(tmp_path / "log.mcap", case)
    both(path)


# --------------------------------------------------------------------------- ROS 2 kernels


def _odometry_like() -> ChannelInfo:
    kind = "nav_msgs/msg/Odometry"
    return ChannelInfo(0, CMD, "cdr", kind, "ros2msg", ROS2_MSGDEFS[kind].encode(), {})


@pytest.mark.parametrize("pose_type", ["geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"])
@pytest.mark.parametrize("odometry_cmd", [False, True])
def test_ros2_kernels_match_the_decoder(tmp_path, monkeypatch, pose_type, odometry_cmd):
    """Standard ROS 2 layouts are read by the CDR kernels; the rows, frames, skips and errors
    are those of mcap_ros2's decoder read message by message."""
    calls = []
    real = reader.cdr_rows
    monkeypatch.setattr(reader, "cdr_rows", lambda *a: calls.append(a[:2]) or real(*a))
    rng = random.Random(7)
    path = tmp_path / "ros.mcap"
    like = _odometry_like() if odometry_cmd else None
    with LogWriter(path, "ros2", force=True, chunk_size=700) as w:
        w.write_gate_error_bounds((0.2, 0.2, 0.1), 5.0)
        for k in range(60):
            t = T0 + k * DT
            w.write_pose(t, [rng.uniform(-5, 5) for _ in range(3)], (0.1, 0.2, 0.3, 0.9), ros2_type=pose_type)
            w.write_gate_estimate(t, k % 3 + 10 * (k % 7 == 3), (3, 0, 1), (0, 0, 0.1, 1), "drone")
            w.write_command(t + 1, [rng.uniform(-1, 1) for _ in range(3)], "body", like=like)
        # odd frames, for the fallback to word: not a gate frame, not a command frame (on gate 1's own topic)
        t = T0 + 60 * DT
        pose = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        w.write_ros2(
            f"{GATE}/gate_1",
            "geometry_msgs/msg/PoseStamped",
            {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "camera/gate_x"}, "pose": pose},
            t,
        )
    log, exc = both(path)
    assert exc is None, exc
    assert len(log.cmd_time_ns) == 60 and log.skipped == {f"{GATE}/gate_1": 1}
    assert set(log.gate_id.tolist()) == {0, 1, 2, 10, 11, 12} and log.gate_frame == "drone"
    assert np.isfinite(log.gate_translation_bound_m).all()  # from the metadata record
    roles = {role for _, role in calls}
    assert {"pose", "command", "gate"} <= roles


def test_ros2_kernels_skip_other_layouts(tmp_path, monkeypatch):
    """A PoseStamped whose definition differs from the standard one (an extra field) is
    decoded by mcap_ros2, message by message."""
    calls = []
    real = reader.cdr_rows
    monkeypatch.setattr(reader, "cdr_rows", lambda *a: calls.append(a[1]) or real(*a))
    custom = ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"].replace(
        "std_msgs/Header header\nPose pose\n", "std_msgs/Header header\nfloat64 quality\nPose pose\n", 1
    )
    path = tmp_path / "custom.mcap"
    with LogWriter(path, "ros2", force=True) as w:
        for k in range(20):
            t = T0 + k * DT
            pose = {
                "position": {"x": float(k), "y": 0.5, "z": 2.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            }
            w.write_ros2(
                POSE,
                "geometry_msgs/msg/PoseStamped",
                {"header": {"stamp": {"sec": 1, "nanosec": k}, "frame_id": "map"}, "quality": 0.25, "pose": pose},
                t,
                custom,
            )
            w.write_command(t + 1, (1.0, 0.0, 0.0), "body")
            w.write_gate_estimate(t, 0, (3, 0, 1), (0, 0, 0, 1), "drone")
    log, exc = both(path)
    assert exc is None, exc
    np.testing.assert_array_equal(log.pose_position_m[:, 0], np.arange(20.0))
    assert "pose" not in calls and "command" in calls


def test_two_channels_of_one_topic_are_listed_in_one_order(tmp_path):
    """A hypothesis find: two channels of one topic and schema, the second's message first; inspect_log
    listed them in the order the scan met their messages, so the fast path and the reference differed."""
    pose = (
        b'{"timestamp":{"sec":1700000000,"nsec":%d},"frame_id":"world","pose":{"position":{"x":0.0,"y":1.0,"z":2.0},'
        b'"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}}'
    )
    messages = [(("dup", POSE), T0 + 20_000_000, pose % 20_000_000), (POSE, T0 + 40_000_000, pose % 40_000_000)]
    same_scans(write_log(tmp_path / "log.mcap", messages, chunk_size=1 << 20, compression="zstd"), tmp_path)
