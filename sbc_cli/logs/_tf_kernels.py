"""Compiled (numba) decoder of ``tf2_msgs/msg/TFMessage`` CDR payloads, many messages per call.

The contract of :mod:`._cdr_kernels` (whose primitives this reuses): ``ok[i]`` is True only
when every transform of message ``i`` is bit for bit what mcap_ros2's decoder returns for it
(the caller has checked that the schema is the standard layout); otherwise the message is
left to the reference decoder and contributes no rows.

Layout, offsets relative to the byte after the 4-byte encapsulation header: ``uint32`` count,
then per ``geometry_msgs/TransformStamped``: ``int32 sec``, ``uint32 nanosec`` (4-aligned),
``frame_id`` and ``child_frame_id`` (strings: 4-aligned ``uint32`` length with the terminator,
the characters, the terminator), then 8-aligned ``translation`` x, y, z and ``rotation``
x, y, z, w (float64).
"""

from __future__ import annotations

import numpy as np

from ..jit import njit
from ._cdr_kernels import _endian, _string, _u32, _u64

__all__ = ["MIN_TRANSFORM_BYTES", "tf_message"]

#: the fewest bytes a TransformStamped takes (stamp, two empty strings, 7 float64): bounds the count
MIN_TRANSFORM_BYTES = 8 + 4 + 4 + 56


@njit(cache=True, inline="always")
def _walk(buf, s, e, sec_signed, fill, row, msg, stamp, frame, child, bits, i):
    """Parse message ``[s, e)``; with ``fill`` write its rows from ``row``. Returns (count, ok)."""
    le = _endian(buf, s, e)
    base = s + 4
    size = e - base
    if le < 0 or size < 4:
        return 0, False
    count = _u32(buf, base, le)
    if count > (size - 4) // MIN_TRANSFORM_BYTES:  # the reference would run out of bytes
        return 0, False
    o = 4
    for k in range(count):
        o = (o + 3) & ~3
        if o + 8 > size:
            return 0, False
        sec = _u32(buf, base + o, le)
        if sec_signed and sec >= 2147483648:
            sec -= 4294967296
        nsec = _u32(buf, base + o + 4, le)
        o += 8
        o, fs, fe, good = _string(buf, base, o, size, le)
        if not good:
            return 0, False
        o, cs, ce, good = _string(buf, base, o, size, le)
        if not good:
            return 0, False
        o = (o + 7) & ~7
        if o + 56 > size:
            return 0, False
        if fill:
            r = row + k
            msg[r] = i
            stamp[r, 0] = sec
            stamp[r, 1] = nsec
            frame[r, 0] = fs
            frame[r, 1] = fe
            child[r, 0] = cs
            child[r, 1] = ce
            p = base + o
            for c in range(7):
                bits[r, c] = _u64(buf, p + 8 * c, le)
        o += 56
    return count, True


@njit(cache=True, nogil=True)
def tf_message(buf, starts, ends, sec_signed=True):
    """Decode tf2_msgs/msg/TFMessage payloads into one row per transform.

    Parameters
    ----------
    buf : (B,) uint8
    starts, ends : (n,) int64
        Payload ``i`` is ``buf[starts[i]:ends[i]]``.
    sec_signed : bool
        ``stamp.sec`` as int32 (the standard schema) rather than uint32.

    Returns
    -------
    msg : (t,) int64
        The message of each transform (rows in message order, then in the message's order).
    stamp : (t, 2) int64
        ``sec, nanosec`` of its header.
    frame, child : (t, 2) int64
        ``[start, end)`` of ``header.frame_id`` (the parent) and ``child_frame_id`` in ``buf``.
    values : (t, 7) float64
        ``translation x, y, z, rotation x, y, z, w``.
    ok : (n,) bool
        Message ``i``'s rows equal the reference decoder's result; False: it has no rows.
    """
    n = starts.shape[0]
    counts = np.zeros(n, np.int64)
    ok = np.zeros(n, np.bool_)
    dummy_i = np.zeros(0, np.int64)
    dummy_2 = np.zeros((0, 2), np.int64)
    dummy_b = np.zeros((0, 7), np.uint64)
    for i in range(n):
        c, good = _walk(buf, starts[i], ends[i], sec_signed, False, 0, dummy_i, dummy_2, dummy_2, dummy_2, dummy_b, i)
        counts[i] = c
        ok[i] = good
    total = 0
    for i in range(n):
        if ok[i]:
            total += counts[i]
    msg = np.zeros(total, np.int64)
    stamp = np.zeros((total, 2), np.int64)
    frame = np.zeros((total, 2), np.int64)
    child = np.zeros((total, 2), np.int64)
    bits = np.zeros((total, 7), np.uint64)
    row = 0
    for i in range(n):
        if ok[i]:
            _walk(buf, starts[i], ends[i], sec_signed, True, row, msg, stamp, frame, child, bits, i)
            row += counts[i]
    return msg, stamp, frame, child, bits.view(np.float64), ok
