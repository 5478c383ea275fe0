"""Payload rendering for the batch writers: JSON payloads from templates, CDR payloads
from a probed layout, and the geometry of the scene arrows.

A JSON payload is a template's constant pieces with per-message texts between them
(:func:`render_args`, for :func:`._record_kernels.render_records`). Floats are written
with orjson's formatting (the shortest digits that round-trip, e.g. ``1e-05`` as
``0.00001``): valid JSON whose values parse back exactly.
"""

from __future__ import annotations

import json
import re
import struct
from functools import cache, lru_cache
from typing import NamedTuple

import numpy as np
import orjson

__all__ = [
    "CMD_JSON",
    "DIAG_JSON",
    "Texts",
    "arrow_geometry",
    "arrows_template",
    "cdr_block",
    "cdr_columns_block",
    "diagnostics_cdr_columns",
    "markers_cdr_block",
    "fixed_command_block",
    "float_texts",
    "int_texts",
    "member_texts",
    "render_args",
    "str_texts",
    "table_texts",
]

# JSON payloads as templates: each %s is a field, filled with rendered texts
CMD_JSON = '{"timestamp":{"sec":%s,"nsec":%s},"frame_id":%s,"linear":{"x":%s,"y":%s,"z":%s}}'
# d_m, h and margin are optional members (absent when unknown): two fields each, ',"d_m":' and the number, or nothing
DIAG_JSON = '{"timestamp":{"sec":%s,"nsec":%s},"gate_id":%s%s%s%s%s%s%s,"modified":%s,"feasible":%s,"status":%s}'
_RED = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
_GREEN = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}


def _arrow_entity_json(frame_id: str, name: str, color: dict) -> str:
    """The template of one SceneUpdate entity; its fields: sec, nsec, speed text, the 7
    pose numbers, shaft and head length."""
    head = json.dumps({"frame_id": frame_id, "id": f"cmd/{name}"}, separators=(",", ":"))
    color_json = json.dumps(color, separators=(",", ":"))
    return (
        '{"timestamp":{"sec":%s,"nsec":%s},' + head[1:-1].replace("%", "%%") + ","
        '"lifetime":{"sec":0,"nsec":0},"frame_locked":false,'
        '"metadata":[{"key":"speed_mps","value":"%s"}],'
        '"arrows":[{"pose":{"position":{"x":%s,"y":%s,"z":%s},'
        '"orientation":{"x":%s,"y":%s,"z":%s,"w":%s}},'
        '"shaft_length":%s,"shaft_diameter":0.04,"head_length":%s,"head_diameter":0.1,'
        '"color":' + color_json.replace("%", "%%") + "}],"
        '"cubes":[],"spheres":[],"cylinders":[],"lines":[],"triangles":[],"texts":[],"models":[]}'
    )


@lru_cache(maxsize=64)
def arrows_template(frame_id: str) -> str:
    """The template of a whole arrows SceneUpdate: the nominal (red) then the safe (green) entity."""
    nominal = _arrow_entity_json(frame_id, "nominal", _RED)
    return '{"deletions":[],"entities":[' + nominal + "," + _arrow_entity_json(frame_id, "safe", _GREEN) + "]}"


class Texts(NamedTuple):
    """A column of per-message texts for :func:`_render`: table entries and which one each message uses."""

    text: np.ndarray  # uint8, the entries one after the other
    offsets: np.ndarray  # (m + 1,) int64
    index: np.ndarray  # (n,) int64 entry of each message


def int_texts(values) -> Texts:
    from ._record_kernels import format_ints

    v = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    text, off = format_ints(v)
    return Texts(text, off, np.arange(len(v)))


def table_texts(entries: list[str], index) -> Texts:
    """``entries[index[i]]`` per message."""
    raw = [e.encode() for e in entries]
    off = np.cumsum([0, *map(len, raw)]).astype(np.int64)
    return Texts(np.frombuffer(b"".join(raw) or b"\0", np.uint8), off, np.asarray(index, np.int64))


def _runs(values) -> tuple[np.ndarray, np.ndarray]:
    """(first value of each run of identical values (same bits), run of each value) of a
    float column (k,): logs repeat values a lot (hover, constants, zeros)."""
    c = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    if not len(c):
        return c, np.zeros(0, np.int64)
    bits = c.view(np.int64)
    new = np.empty(len(c), bool)
    new[0] = True
    np.not_equal(bits[1:], bits[:-1], out=new[1:])
    return c[new], np.cumsum(new) - 1


def float_texts(values) -> Texts:
    """The JSON text of each float (k,) (orjson's; ``null`` for a non-finite one), each run
    of identical values rendered once."""
    firsts, run = _runs(values)
    if not len(run):
        return Texts(np.zeros(1, np.uint8), np.zeros(1, np.int64), run)
    raw = np.frombuffer(orjson.dumps(firsts, option=orjson.OPT_SERIALIZE_NUMPY), np.uint8)[1:-1]
    comma = raw == ord(",")  # numbers have no commas: the separators of the array
    text = raw[~comma]
    first = np.concatenate([[0], np.flatnonzero(comma) + 1]) - np.arange(len(firsts))  # in text
    return Texts(text, np.append(first, len(text)).astype(np.int64), run)


def member_texts(key: str, values) -> tuple[Texts, Texts]:
    """The two fields of an optional JSON member per float (k,): ``,"key":`` and the number,
    or two empty texts where it is not finite (unknown: the member is left out).

    JSON Schema readers that know one type per field (Foxglove's) take an absent member for
    unknown; ``null`` would need ``"type": ["number", "null"]``, which they refuse.
    """
    v = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    known = np.isfinite(v)
    numbers = float_texts(v)
    # one more, empty, entry at the end of the table for the unknown ones
    offsets = np.append(numbers.offsets, numbers.offsets[-1])
    index = np.where(known, numbers.index, len(offsets) - 2)
    return table_texts(["", f",{json.dumps(key)}:"], known.astype(np.int64)), Texts(numbers.text, offsets, index)


def str_texts(values, render) -> Texts:
    """``render(v)`` per value (k,), once per run of identical values."""
    firsts, run = _runs(values)
    return table_texts([render(v) for v in firsts.tolist()], run)


_FIELD = re.compile(r"%([%sdr])")


@cache
def _template_pieces(template: str) -> tuple[np.ndarray, np.ndarray]:
    """The constant pieces of a %-template (its ``%s``/``%d``/``%r`` fields are the gaps)."""
    pieces, current, pos = [], [], 0
    for m in _FIELD.finditer(template):
        current.append(template[pos : m.start()])
        if m.group(1) == "%":
            current.append("%")
        else:
            pieces.append("".join(current).encode())
            current = []
        pos = m.end()
    current.append(template[pos:])
    pieces.append("".join(current).encode())
    off = np.cumsum([0, *map(len, pieces)]).astype(np.int64)
    return np.frombuffer(b"".join(pieces), np.uint8), off


def render_args(template: str, columns: list[Texts]) -> tuple:
    """The payloads ``[(template % row).encode() for row in zip(*texts)]``, the texts of each
    field given as a :class:`Texts` column, as the first five arguments of
    :func:`._record_kernels.render_records` (pieces, their offsets, one text table,
    its offsets, (S, n) entries)."""
    pieces, piece_off = _template_pieces(template)
    if len(piece_off) - 2 != len(columns):
        raise ValueError(f"template has {len(piece_off) - 2} fields, {len(columns)} columns given")
    n = len(columns[0].index)
    index = np.empty((len(columns), n), np.int64)  # (S, n): each column written in one sweep
    texts, offs, text_base, entry_base = [], [], 0, 0
    for k, c in enumerate(columns):  # one table: the columns' entries one after the other
        texts.append(c.text[: c.offsets[-1]])
        offs.append(c.offsets[:-1] + text_base)
        np.add(c.index, entry_base, out=index[k])
        text_base += int(c.offsets[-1])
        entry_base += len(c.offsets) - 1
    table = np.concatenate(texts)
    table_off = np.concatenate([*offs, [text_base]]).astype(np.int64)
    return pieces, piece_off, table, table_off, index


def arrow_geometry(v: np.ndarray, arrow_time_s: float):
    """Length (k,), shaft (k,), head (k,) and quaternion (k, 4) of arrows along ``v`` (k, 3).

    ``arrow_time_s`` × |v| long (the distance flown in that time); the quaternion turns +x
    onto v (the identity for a zero vector).
    """
    with np.errstate(all="ignore"):
        x, y, z = v[:, 0], v[:, 1], v[:, 2]
        n = np.sqrt(x * x + y * y + z * z)
        length = n * arrow_time_s
        # shaft + head = length (Foxglove draws both): a 0.15 m head, a shorter arrow is all head
        shaft = np.maximum(length - 0.15, 0.0)
        head = np.minimum(length, 0.15)
        # half-way quaternion between +x and d = v/|v|: (x × d, 1 + x·d), normalised
        dx, dy, dz = x / n, y / n, z / n
        qw = 1.0 + dx
        qn = np.sqrt(dz * dz + dy * dy + qw * qw)
        q = np.stack([np.zeros(len(v)), -dz / qn, dy / qn, qw / qn], axis=1)
        q[qw < 1e-9] = (0.0, 0.0, 1.0, 0.0)  # d is -x: any half turn about an axis normal to x
        q[n < 1e-12] = (0.0, 0.0, 0.0, 1.0)  # zero vector: identity
    return length, shaft, head, q


def cdr_block(encode, build, secs, nsecs, v) -> tuple[np.ndarray, np.ndarray] | None:
    """``[encode(build(s, ns, x, y, z)) for each row]`` as one buffer and offsets, or None.

    ``encode`` is a CDR encoder of a fixed-size layout apart from constant strings (as
    for the commands, whose frame is the same in a batch). Two probe messages find where
    the five fields (int32 sec, uint32 nanosec, three float64) land in the encoded bytes;
    every message is the first probe's bytes with its fields written in place. The layout
    is checked against ``encode`` on a third message; any doubt (a field pattern found
    twice, big-endian CDR) returns None, and the caller encodes each message instead.
    """
    secs, nsecs = np.asarray(secs, np.int64), np.asarray(nsecs, np.int64)
    if len(secs) and (secs.max() > 2**31 - 1 or secs.min() < -(2**31)):
        return None  # the encoder says what is wrong
    return cdr_columns_block(
        encode, build, ("<i4", "<u4", "<f8", "<f8", "<f8"), [secs, nsecs, v[:, 0], v[:, 1], v[:, 2]]
    )


# per column kind: a probe value (distinctive bytes) and a check value
_PROBES = {
    "<i4": ((0x13572468, 7), (0x24681357, 11)),
    "<u4": ((0x0ACE1357, 999_999_999), (0x0BDF2468, 123_456_789)),
    "<u8": ((0x0123456789ABCDEF, 1_700_000_000_123_456),),
    "<f8": ((1234.5678901234567, 0.1), (-9876.543210987654, -2.5), (3.3333333333333335e-7, 1e300))
    + tuple((4321.123456789012 + 1111.0625 * j, -0.75 * j) for j in range(1, 10)),
    "<f4": ((1234.5677, 0.1), (-9876.543, -2.5), (3.3333e-7, 1e30)),
}


def cdr_columns_block(encode, build, kinds, columns) -> tuple[np.ndarray, np.ndarray] | None:
    """``[encode(build(*row)) for each row of columns]`` as one buffer and offsets, or None.

    The message must be fixed-size apart from constant strings; ``kinds`` are the numpy
    dtypes of the fields the columns fill (``"<f8"``, ``"<f4"``, ``"<u8"``, ...), in ``build``'s
    argument order. As :func:`cdr_block`: probed, checked on a third message, None on any doubt.
    """
    seen: dict[str, int] = {}
    probe, check = [], []
    for kind in kinds:
        pairs = _PROBES[kind]
        i = seen.get(kind, 0)
        if i >= len(pairs):
            return None  # more columns of a kind than distinct probes
        seen[kind] = i + 1
        probe.append(pairs[i][0])
        check.append(pairs[i][1])
    try:
        data = encode(build(*probe))
        if data[:2] != b"\x00\x01":  # CDR, little-endian
            return None
        offsets = []
        for kind, value in zip(kinds, probe, strict=True):
            pattern = np.array([value], dtype=kind).tobytes()
            at = data.find(pattern)
            if at < 0 or data.find(pattern, at + 1) >= 0:
                return None
            offsets.append(at)
        spans = sorted((at, at + np.dtype(kind).itemsize) for at, kind in zip(offsets, kinds))
        if any(a[1] > b[0] for a, b in zip(spans, spans[1:])):
            return None  # overlapping

        def fill(cols) -> np.ndarray:
            out = np.tile(np.frombuffer(data, np.uint8), (len(cols[0]), 1))
            for at, kind, column in zip(offsets, kinds, cols, strict=True):
                size = np.dtype(kind).itemsize
                out[:, at : at + size] = np.asarray(column).astype(kind).view(np.uint8).reshape(-1, size)
            return out

        if fill([[c] for c in check]).tobytes() != encode(build(*check)):
            return None
        out = fill(columns)
        return out.reshape(-1), np.arange(len(out) + 1, dtype=np.int64) * out.shape[1]
    except Exception:  # noqa: BLE001 - whatever the encoder did: encode each message
        return None


_NAN3 = [float("nan")] * 3


def fixed_command_block(kind: str, encoder, times_ns: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(payloads, offsets) of k ``geometry_msgs/msg/Twist`` or px4 ``TrajectorySetpoint`` commands
    (fixed-size messages): velocities v (k, 3) m/s, world (ENU) for px4 (written NED, ``timestamp``
    the time in us, every other field NaN: PX4's "not controlled")."""
    from ..frames import ned_from_enu_vectors
    from .mcap_writer import payload_block

    if kind == "geometry_msgs/msg/Twist":
        kinds, columns = ("<f8",) * 3, [v[:, 0], v[:, 1], v[:, 2]]

        def build(x, y, z):
            return {"linear": {"x": x, "y": y, "z": z}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}

    else:
        ned = ned_from_enu_vectors(v)
        kinds, columns = ("<u8", "<f4", "<f4", "<f4"), [times_ns // 1000, ned[:, 0], ned[:, 1], ned[:, 2]]

        def build(us, x, y, z):
            return {
                "timestamp": int(us),
                "position": _NAN3,
                "velocity": [x, y, z],
                "acceleration": _NAN3,
                "jerk": _NAN3,
                "yaw": float("nan"),
                "yawspeed": float("nan"),
            }

    block = cdr_columns_block(encoder, build, kinds, columns) if len(times_ns) > 8 else None
    if block is None:  # few messages, or an odd layout
        block = payload_block([encoder(build(*row)) for row in zip(*(np.asarray(c).tolist() for c in columns))])
    return block


# sbc_msgs/msg/FilterDiagnostics in CDR (little-endian): the encapsulation header, then a fixed
# part up to ``feasible`` (padded to 4 for the string's length) and ``status`` (uint32 length, text, NUL)
_DIAG_CDR = np.dtype(
    {
        "names": ["sec", "nanosec", "gate_id", "d_m", "h", "margin", "modified", "feasible"],
        "formats": ["<i4", "<u4", "<i4", "<f8", "<f8", "<f8", "u1", "u1"],
        "offsets": [4, 8, 12, 20, 28, 36, 44, 45],
        "itemsize": 48,
    }
)
#: the template of a CDR diagnostics payload: the fixed part, the status
DIAG_CDR_TEMPLATE = "%s%s"


def _diagnostics_message(row, status: str) -> dict:
    sec, nanosec, gate_id, d_m, h, margin, modified, feasible = row
    return {
        "stamp": {"sec": int(sec), "nanosec": int(nanosec)},
        "gate_id": int(gate_id),
        "d_m": float(d_m),
        "h": float(h),
        "margin": float(margin),
        "modified": bool(modified),
        "feasible": bool(feasible),
        "status": status,
    }


def diagnostics_cdr_columns(encode, columns, names: list[str], code) -> tuple[list[Texts] | None, list]:
    """The :data:`DIAG_CDR_TEMPLATE` fields of k ``sbc_msgs/msg/FilterDiagnostics`` (``columns``: sec,
    nanosec, gate_id, d_m, h, margin, modified, feasible, each (k,); status ``names[code[i]]``),
    or None when the layout is in doubt; and the messages as dicts for encoding one by one then.

    The fixed part is filled from the layout, the status is a table; the first and last
    messages are checked against ``encode`` (mcap_ros2's encoder).
    """
    k = len(code)
    out = np.zeros(k, _DIAG_CDR)
    for name, column in zip(_DIAG_CDR.names, columns, strict=True):
        out[name] = column
    raw = out.view(np.uint8).reshape(k, _DIAG_CDR.itemsize)
    raw[:, 1] = 1  # CDR, little-endian
    texts = [n.encode() for n in names]
    strings = [struct.pack("<I", len(t) + 1) + t + b"\0" for t in texts]

    def message(i):  # from the columns themselves: the layout's int32 would wrap a time past 2038
        return _diagnostics_message([c[i] for c in columns], names[int(code[i])])

    fixed = Texts(raw.reshape(-1), np.arange(k + 1, dtype=np.int64) * _DIAG_CDR.itemsize, np.arange(k))
    raw_strings = np.frombuffer(b"".join(strings) or b"\0", np.uint8)
    status = Texts(raw_strings, np.cumsum([0, *map(len, strings)]).astype(np.int64), np.asarray(code, np.int64))
    try:
        secs = columns[0]
        ok = k == 0 or (
            secs.min() >= -(2**31)
            and secs.max() < 2**31
            and all(raw[i].tobytes() + strings[int(code[i])] == encode(message(i)) for i in {0, k - 1})
        )
    except Exception:  # noqa: BLE001 - whatever the encoder did: encode each message, it says what is wrong
        ok = False
    return ([fixed, status] if ok else None), (None if ok else [message(i) for i in range(k)])


def _markers(frame_id: str):
    """build(*columns) of a ``visualization_msgs/msg/MarkerArray`` with two ARROW markers (points
    form: tail, tip), ``cmd/nominal`` red and ``cmd/safe`` green; columns per marker: sec, nanosec,
    tail x y z, tip x y z."""

    def marker(ns: str, color: dict, sec, nanosec, *xyz) -> dict:
        return {
            "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id},
            "ns": ns,
            "id": 0,
            "type": 0,  # ARROW
            "action": 0,  # ADD
            "pose": {
                "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
            "scale": {"x": 0.04, "y": 0.1, "z": 0.15},  # shaft diameter, head diameter, head length
            "color": color,
            "lifetime": {"sec": 0, "nanosec": 0},
            "frame_locked": False,
            "points": [{"x": xyz[0], "y": xyz[1], "z": xyz[2]}, {"x": xyz[3], "y": xyz[4], "z": xyz[5]}],
            "colors": [],
            "texture_resource": "",
            "texture": {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "format": "", "data": b""},
            "uv_coordinates": [],
            "text": "",
            "mesh_resource": "",
            "mesh_file": {"filename": "", "data": b""},
            "mesh_use_embedded_materials": False,
        }

    def build(*c) -> dict:
        return {"markers": [marker("cmd/nominal", _RED, *c[:8]), marker("cmd/safe", _GREEN, *c[8:])]}

    return build


def markers_cdr_block(encode, frame_id: str, secs, nsecs, origin, nominal_tip, safe_tip):
    """(payloads, offsets) of k arrow MarkerArrays (see :func:`_markers`): tails ``origin`` (k, 3),
    tips (k, 3) of the nominal and the safe arrow, in ``frame_id``."""
    from .mcap_writer import payload_block

    build = _markers(frame_id)
    kinds = ("<i4", "<u4") + ("<f8",) * 6
    columns = []
    for tip in (nominal_tip, safe_tip):
        columns += [secs, nsecs, *origin.T, *tip.T]
    # the layout's int32 would wrap a time past 2038: such a batch goes to the encoder, which refuses it
    in_range = len(secs) > 8 and secs.min() >= -(2**31) and secs.max() < 2**31
    block = cdr_columns_block(encode, build, kinds * 2, columns) if in_range else None
    if block is None:  # few messages, or an odd layout
        rows = zip(*(np.asarray(c).tolist() for c in columns))
        block = payload_block([encode(build(*row)) for row in rows])
    return block
