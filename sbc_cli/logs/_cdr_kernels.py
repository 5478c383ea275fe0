"""Compiled (numba) decoders of fixed-layout ROS 2 CDR messages, many messages per call.

Each kernel takes ``buf`` (1-D ``np.uint8``, e.g. a decompressed MCAP chunk) and int64
arrays ``starts``, ``ends``: message ``i``'s payload (4-byte encapsulation header included)
is ``buf[starts[i]:ends[i]]``. Strings are returned as ``[start, end)`` spans into ``buf``
(the characters only, terminator excluded); :func:`distinct_strings` turns spans into ``str``.

Contract
--------
``ok[i]`` is True only when every returned value of message ``i`` is bit for bit what
``mcap_ros2.decoder.DecoderFactory().decoder_for("cdr", schema)`` returns for that payload
(floats as raw IEEE bits, NaN payloads and -0.0 included) and the spans decode to exactly
its strings. The caller must have checked that the schema is the standard layout of the
type (``ROS2_MSGDEFS`` in :mod:`sbc_cli.logs.schemas`, or the ros2/common_interfaces definitions);
the kernels never see the schema. When ``ok[i]`` is False the row holds zeros and the
caller decodes that message with the reference decoder, so refusing is always safe.

Accepted, because the reference decodes these the same way:

* encapsulation ``00 01`` (CDR_LE) and ``00 00`` (CDR_BE, decoded exactly, byte-swapped);
  the two option bytes are ignored, as the reference ignores them;
* alignment relative to the byte after the 4-byte header, padding bytes of any value;
* a string length of 0 or 1 (the empty string; the reference skips that many bytes);
* a string length ``n >= 2`` whose ``n - 1`` characters are all bytes ``< 0x80`` (UTF-8
  and ASCII agree there); the terminator byte is skipped unchecked, as the reference does;
* trailing bytes after the last field (the reference never looks at them).

Refused (``ok`` False): a span outside ``buf`` or shorter than the header; any other
encapsulation (PL_CDR_*, whose parameter lists the reference misreads as plain CDR, or a
nonzero first byte); a payload too short for any field (the reference raises); a string
length running past the payload; a string byte ``>= 0x80`` (valid UTF-8 is left to the
reference, invalid UTF-8 makes it raise).

``builtin_interfaces/Time.sec`` is int32 in the standard definitions (and in the schemas
:class:`sbc_cli.logs.LogWriter` writes); mcap_ros2 substitutes uint32 when the schema omits the Time
definition, hence the ``sec_signed`` argument.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit
from ._bytes_kernels import intern_spans

__all__ = [
    "distinct_strings",
    "odometry",
    "pose_stamped",
    "trajectory_setpoint",
    "twist",
    "twist_stamped",
    "vehicle_odometry",
]


# --------------------------------------------------------------------------- primitives
@njit(cache=True, inline="always")
def _u32(buf, p, le):
    """uint32 at absolute position ``p`` (bounds already checked), as int64."""
    b0 = np.int64(buf[p])
    b1 = np.int64(buf[p + 1])
    b2 = np.int64(buf[p + 2])
    b3 = np.int64(buf[p + 3])
    if le:
        return b0 | (b1 << 8) | (b2 << 16) | (b3 << 24)
    return b3 | (b2 << 8) | (b1 << 16) | (b0 << 24)


@njit(cache=True, inline="always")
def _u64(buf, p, le):
    """The 8 bytes at absolute position ``p`` as a uint64 (the raw bits of a float64)."""
    v = np.uint64(0)
    if le:
        for k in range(7, -1, -1):
            v = (v << np.uint64(8)) | np.uint64(buf[p + k])
    else:
        for k in range(8):
            v = (v << np.uint64(8)) | np.uint64(buf[p + k])
    return v


@njit(cache=True, inline="always")
def _endian(buf, s, e):
    """1 little-endian, 0 big-endian, -1 refused (span outside ``buf``, short, unknown kind)."""
    if s < 0 or e > buf.shape[0] or e - s < 4:
        return -1
    if buf[s] != 0:  # the kind is a big-endian uint16; only 0x0000 / 0x0001 are plain CDR
        return -1
    k = buf[s + 1]
    if k == 1:
        return 1
    if k == 0:
        return 0
    return -1


@njit(cache=True, inline="always")
def _string(buf, base, o, size, le):
    """CDR string at local offset ``o`` (relative to ``base``, the byte after the header).

    Returns ``(next offset, span start, span end, ok)``.
    """
    o = (o + 3) & ~3
    if o + 4 > size:
        return o, 0, 0, False
    n = _u32(buf, base + o, le)
    o += 4
    if n <= 1:  # "" either way; the reference skips n bytes without looking at them
        return o + n, base + o, base + o, True
    if o + n > size:  # a fixed-size field always follows, so the reference would raise
        return o, 0, 0, False
    for p in range(base + o, base + o + n - 1):
        if buf[p] >= 0x80:  # leave real UTF-8 (and invalid bytes) to the reference
            return o, 0, 0, False
    return o + n, base + o, base + o + n - 1, True


@njit(cache=True, inline="always")
def _header(buf, s, e, sec_signed):
    """std_msgs/Header: ``(le, base, size, next offset, sec, nanosec, frame start, frame end, ok)``."""
    le = _endian(buf, s, e)
    base = s + 4
    size = e - base
    if le < 0 or size < 12:  # sec, nanosec, frame_id length
        return False, base, size, 0, 0, 0, 0, 0, False
    sec = _u32(buf, base, le)
    if sec_signed and sec >= 2147483648:
        sec -= 4294967296
    nsec = _u32(buf, base + 4, le)
    o, fs, fe, good = _string(buf, base, 8, size, le)
    return le == 1, base, size, o, sec, nsec, fs, fe, good


@njit(cache=True, inline="always")
def _floats(buf, p, le, bits, i, col, count):
    """Copy ``count`` float64 bit patterns starting at absolute position ``p`` into ``bits[i, col:]``."""
    for k in range(count):
        bits[i, col + k] = _u64(buf, p + 8 * k, le)


# --------------------------------------------------------------------------- kernels
@njit(cache=True, nogil=True)
def _stamped(buf, starts, ends, sec_signed, count):
    """A std_msgs/Header, then ``count`` float64 (PoseStamped: 7, TwistStamped: 6)."""
    n = starts.shape[0]
    bits = np.zeros((n, count), np.uint64)
    frame = np.zeros((n, 2), np.int64)
    stamp = np.zeros((n, 2), np.int64)
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        le, base, size, o, sec, nsec, fs, fe, good = _header(buf, starts[i], ends[i], sec_signed)
        if not good:
            continue
        o = (o + 7) & ~7
        if o + 8 * count > size:
            continue
        _floats(buf, base + o, le, bits, i, 0, count)
        frame[i, 0] = fs
        frame[i, 1] = fe
        stamp[i, 0] = sec
        stamp[i, 1] = nsec
        ok[i] = True
    return bits.view(np.float64), frame, stamp, ok


@njit(cache=True, nogil=True)
def pose_stamped(buf, starts, ends, sec_signed=True):
    """Decode geometry_msgs/msg/PoseStamped payloads.

    Parameters
    ----------
    buf : (B,) uint8
        Bytes holding the payloads.
    starts, ends : (n,) int64
        Payload ``i`` is ``buf[starts[i]:ends[i]]``.
    sec_signed : bool
        ``stamp.sec`` as int32 (the standard schema) rather than uint32.

    Returns
    -------
    values : (n, 7) float64
        ``px, py, pz, qx, qy, qz, qw``.
    frame : (n, 2) int64
        ``[start, end)`` of ``header.frame_id`` in ``buf``.
    stamp : (n, 2) int64
        ``sec, nanosec``.
    ok : (n,) bool
        Row ``i`` equals the reference decoder's result (see the module docstring).
    """
    return _stamped(buf, starts, ends, sec_signed, 7)


@njit(cache=True, nogil=True)
def twist_stamped(buf, starts, ends, sec_signed=True):
    """Decode geometry_msgs/msg/TwistStamped payloads.

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64
    sec_signed : bool
        As in :func:`pose_stamped`.

    Returns
    -------
    values : (n, 6) float64
        ``linear x, y, z, angular x, y, z``.
    frame : (n, 2) int64
        ``[start, end)`` of ``header.frame_id`` in ``buf``.
    stamp : (n, 2) int64
        ``sec, nanosec``.
    ok : (n,) bool
    """
    return _stamped(buf, starts, ends, sec_signed, 6)


@njit(cache=True, nogil=True)
def twist(buf, starts, ends):
    """Decode geometry_msgs/msg/Twist payloads (no header: six float64 right after the encapsulation).

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64

    Returns
    -------
    values : (n, 6) float64
        ``linear x, y, z, angular x, y, z``.
    ok : (n,) bool
    """
    n = starts.shape[0]
    bits = np.zeros((n, 6), np.uint64)
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        s = starts[i]
        le = _endian(buf, s, ends[i])
        if le < 0 or ends[i] - (s + 4) < 48:
            continue
        _floats(buf, s + 4, le == 1, bits, i, 0, 6)
        ok[i] = True
    return bits.view(np.float64), ok


@njit(cache=True, nogil=True)
def odometry(buf, starts, ends, sec_signed=True):
    """Decode nav_msgs/msg/Odometry payloads (the covariances are bounds-checked, not returned).

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64
    sec_signed : bool
        As in :func:`pose_stamped`.

    Returns
    -------
    pose : (n, 7) float64
        ``pose.pose``: ``px, py, pz, qx, qy, qz, qw``.
    twist : (n, 6) float64
        ``twist.twist``: ``linear x, y, z, angular x, y, z``.
    frame : (n, 2) int64
        ``[start, end)`` of ``header.frame_id`` in ``buf``.
    child_frame : (n, 2) int64
        ``[start, end)`` of ``child_frame_id`` in ``buf``.
    stamp : (n, 2) int64
        ``sec, nanosec``.
    ok : (n,) bool
    """
    n = starts.shape[0]
    pbits = np.zeros((n, 7), np.uint64)
    tbits = np.zeros((n, 6), np.uint64)
    frame = np.zeros((n, 2), np.int64)
    child = np.zeros((n, 2), np.int64)
    stamp = np.zeros((n, 2), np.int64)
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        le, base, size, o, sec, nsec, fs, fe, good = _header(buf, starts[i], ends[i], sec_signed)
        if not good:
            continue
        o, cs, ce, good = _string(buf, base, o, size, le)
        if not good:
            continue
        o = (o + 7) & ~7
        # pose (7) + covariance (36) + twist (6) + covariance (36) float64: the reference
        # reads the covariances too, so a payload cut inside them makes it raise
        if o + 680 > size:
            continue
        _floats(buf, base + o, le, pbits, i, 0, 7)
        _floats(buf, base + o + 344, le, tbits, i, 0, 6)
        frame[i, 0] = fs
        frame[i, 1] = fe
        child[i, 0] = cs
        child[i, 1] = ce
        stamp[i, 0] = sec
        stamp[i, 1] = nsec
        ok[i] = True
    return pbits.view(np.float64), tbits.view(np.float64), frame, child, stamp, ok


@njit(cache=True, inline="always")
def _us_int(buf, p, le):
    """A uint64 time in microseconds at ``p`` as int64, or -1 if in nanoseconds it would not fit in int64."""
    v = _u64(buf, p, le)
    if v > np.uint64(9223372036854775):  # (2**63 - 1) // 1000
        return np.int64(-1)
    return np.int64(v)


@njit(cache=True, inline="always")
def _floats32(buf, p, le, bits, i, col, count):
    """Copy ``count`` float32 bit patterns starting at absolute position ``p`` into ``bits[i, col:]`` (uint32)."""
    for k in range(count):
        bits[i, col + k] = np.uint32(_u32(buf, p + 4 * k, le))


@njit(cache=True, nogil=True)
def trajectory_setpoint(buf, starts, ends):
    """Decode px4_msgs/msg/TrajectorySetpoint payloads (fixed size: 64 bytes after the encapsulation).

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64

    Returns
    -------
    velocity : (n, 3) float64
        ``velocity`` (NED), the float32 values exactly.
    timestamp : (n,) int64
        ``timestamp`` (us).
    ok : (n,) bool
        Also False for a timestamp past int64 in nanoseconds (left to the reference).
    """
    n = starts.shape[0]
    bits = np.zeros((n, 3), np.uint32)
    stamp = np.zeros(n, np.int64)
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        s = starts[i]
        le = _endian(buf, s, ends[i])
        if le < 0 or ends[i] - (s + 4) < 64:
            continue
        t = _us_int(buf, s + 4, le == 1)
        if t < 0:
            continue
        _floats32(buf, s + 4 + 20, le == 1, bits, i, 0, 3)
        stamp[i] = t
        ok[i] = True
    return bits.view(np.float32).astype(np.float64), stamp, ok


@njit(cache=True, nogil=True)
def vehicle_odometry(buf, starts, ends):
    """Decode px4_msgs/msg/VehicleOdometry payloads (fixed size: 114 bytes after the encapsulation).

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64

    Returns
    -------
    position : (n, 3) float64
        ``position`` (in ``pose_frame``), the float32 values exactly.
    q : (n, 4) float64
        ``q`` (w, x, y, z), FRD body -> ``pose_frame``.
    pose_frame : (n,) int64
    timestamp : (n,) int64
        ``timestamp`` (us).
    ok : (n,) bool
    """
    n = starts.shape[0]
    bits = np.zeros((n, 7), np.uint32)
    frame = np.zeros(n, np.int64)
    stamp = np.zeros(n, np.int64)
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        s = starts[i]
        le = _endian(buf, s, ends[i])
        if le < 0 or ends[i] - (s + 4) < 114:
            continue
        t = _us_int(buf, s + 4, le == 1)
        if t < 0:
            continue
        _floats32(buf, s + 4 + 20, le == 1, bits, i, 0, 7)  # position (3) then q (4)
        frame[i] = np.int64(buf[s + 4 + 16])
        stamp[i] = t
        ok[i] = True
    values = bits.view(np.float32).astype(np.float64)
    return values[:, :3].copy(), values[:, 3:].copy(), frame, stamp, ok


# --------------------------------------------------------------------------- strings
def distinct_strings(buf: np.ndarray, spans: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The distinct strings among ``[start, end)`` spans of ``buf`` (as UTF-8, like the
    reference decoder), each decoded once: ``(names, ids)``, span ``i`` being ``names[ids[i]]``.

    Parameters
    ----------
    buf : (B,) uint8
    spans : (n, 2) int64
        E.g. the ``frame`` output of a kernel (rows of refused messages are ``(0, 0)``: ``""``).

    Returns
    -------
    names : list of str, in order of first appearance
    ids : (n,) int64
    """
    buf = np.ascontiguousarray(buf, dtype=np.uint8).reshape(-1)
    spans = np.ascontiguousarray(spans, dtype=np.int64).reshape(-1, 2)
    if spans.shape[0] == 0:
        return [], np.zeros(0, np.int64)
    if (spans[:, 0] < 0).any() or (spans[:, 1] < spans[:, 0]).any() or (spans[:, 1] > buf.size).any():
        raise ValueError("span outside buf")
    ids, reps = intern_spans(buf, spans)
    names = [bytes(buf[spans[r, 0] : spans[r, 1]]).decode("utf-8") for r in reps.tolist()]
    return names, ids
