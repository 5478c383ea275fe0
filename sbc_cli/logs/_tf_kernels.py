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

__all__ = ["MIN_TRANSFORM_BYTES", "compose_edge", "tf_message"]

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
    # the counts first (bounded by the payload sizes), then one parsing pass into rows sized by them
    offset = np.zeros(n + 1, np.int64)
    for i in range(n):
        s, e = starts[i], ends[i]
        c = 0
        le = _endian(buf, s, e)
        if le >= 0 and e - s >= 8:
            c = _u32(buf, s + 4, le)
            if c > (e - s - 8) // MIN_TRANSFORM_BYTES:
                c = 0
        offset[i + 1] = offset[i] + c
    total = offset[n]
    msg = np.empty(total, np.int64)
    stamp = np.empty((total, 2), np.int64)
    frame = np.empty((total, 2), np.int64)
    child = np.empty((total, 2), np.int64)
    bits = np.empty((total, 7), np.uint64)
    ok = np.zeros(n, np.bool_)
    bad = 0
    for i in range(n):
        _, good = _walk(buf, starts[i], ends[i], sec_signed, True, offset[i], msg, stamp, frame, child, bits, i)
        ok[i] = good
        if not good:
            bad += offset[i + 1] - offset[i]
    if bad:  # drop the rows of refused messages (rare: the reference reads those)
        keep = np.ones(total, np.bool_)
        for i in range(n):
            if not ok[i]:
                keep[offset[i] : offset[i + 1]] = False
        msg, stamp, frame, child, bits = msg[keep], stamp[keep], frame[keep], child[keep], bits[keep]
    return msg, stamp, frame, child, bits.view(np.float64), ok


# --------------------------------------------------------------------------- lookups
@njit(cache=True, nogil=True)
def compose_edge(times, trans, xyzw, static, query, max_age_ns, p, q, fresh):
    """One TF edge applied to poses, in place: ``(p, q) <- T_edge(t) (p, q)`` at each query ``t``.

    The edge's transform at ``t`` (rules of :mod:`sbc_cli.logs.tf`): static, its last sample;
    else interpolated between the samples bracketing ``t`` (linear position, slerp on the
    shorter arc, linear and renormalised below 1e-6 rad), held after the newest, and
    ``fresh[k]`` cleared when the latest sample at or before ``t`` is missing or older than
    ``max_age_ns`` (< 0: no limit). Then ``p = t_e + R(q_e) p``, ``q = q_e q``.

    Parameters
    ----------
    times : (n,) int64, increasing
    trans : (n, 3) float64
    xyzw : (n, 4) float64, unit quaternions (x, y, z, w), as logs and TransformSamples hold them
    static : bool
    query : (m,) int64
    max_age_ns : int
    p : (m, 3) float64, q : (m, 4) float64 (wxyz), fresh : (m,) bool
        Updated in place.
    """
    n = times.shape[0]
    for k in range(query.shape[0]):
        i0 = n - 1
        i1 = n - 1
        s = 0.0
        if not static:
            t = query[k]
            lo, hi = 0, n  # the first sample after t
            while lo < hi:
                mid = (lo + hi) >> 1
                if times[mid] <= t:
                    lo = mid + 1
                else:
                    hi = mid
            if lo == 0:
                fresh[k] = False
                i0 = 0
                i1 = 0
            else:
                i0 = lo - 1
                i1 = min(lo, n - 1)
                age = t - times[i0]
                if max_age_ns >= 0 and age > max_age_ns:
                    fresh[k] = False
                gap = times[i1] - times[i0]
                if gap > 0:
                    s = min(max(age / gap, 0.0), 1.0)
        ex = trans[i0, 0] + s * (trans[i1, 0] - trans[i0, 0])
        ey = trans[i0, 1] + s * (trans[i1, 1] - trans[i0, 1])
        ez = trans[i0, 2] + s * (trans[i1, 2] - trans[i0, 2])
        ax, ay, az, aw = xyzw[i0, 0], xyzw[i0, 1], xyzw[i0, 2], xyzw[i0, 3]
        bx, by, bz, bw = xyzw[i1, 0], xyzw[i1, 1], xyzw[i1, 2], xyzw[i1, 3]
        if s == 0.0:  # at a sample (or held): that sample as it is (unit already)
            qw, qx, qy, qz = aw, ax, ay, az
        else:
            dot = aw * bw + ax * bx + ay * by + az * bz
            if dot < 0.0:
                bw, bx, by, bz, dot = -bw, -bx, -by, -bz, -dot
            dot = min(dot, 1.0)
            theta = np.arccos(dot)
            sin_t = np.sin(theta)
            if sin_t < 1e-6:
                w0, w1 = 1.0 - s, s
            else:
                w0, w1 = np.sin((1.0 - s) * theta) / sin_t, np.sin(s * theta) / sin_t
            qw, qx, qy, qz = w0 * aw + w1 * bw, w0 * ax + w1 * bx, w0 * ay + w1 * by, w0 * az + w1 * bz
            norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
        # p <- e + R(q_e) p: v + 2 w (u x v) + 2 u x (u x v), u = (qx, qy, qz)
        vx, vy, vz = p[k, 0], p[k, 1], p[k, 2]
        cx, cy, cz = qy * vz - qz * vy, qz * vx - qx * vz, qx * vy - qy * vx
        dx, dy, dz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
        p[k, 0] = ex + vx + 2.0 * (qw * cx + dx)
        p[k, 1] = ey + vy + 2.0 * (qw * cy + dy)
        p[k, 2] = ez + vz + 2.0 * (qw * cz + dz)
        # q <- q_e q (Hamilton)
        rw, rx, ry, rz = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        q[k, 0] = qw * rw - qx * rx - qy * ry - qz * rz
        q[k, 1] = qw * rx + qx * rw + qy * rz - qz * ry
        q[k, 2] = qw * ry - qx * rz + qy * rw + qz * rx
        q[k, 3] = qw * rz + qx * ry - qy * rx + qz * rw
