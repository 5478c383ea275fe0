"""Numba kernels on MCAP message records: whole chunks at a time, no Python per message.

* :func:`scan_records`: the records of a decompressed chunk (framing as MCAP defines it);
  the caller (:mod:`.scan`) falls back to mcap's record parser when it reports damage;
  :func:`count_records` only counts them.
* :func:`pack_records` / :func:`gather_records` / :func:`render_records`: message records
  of payloads, of copied records and of templated JSON payloads, into one buffer.
* :func:`format_ints`: decimal texts of integers, for the templates.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit
from ._bytes_kernels import copy_bytes

__all__ = [
    "SCAN_OK",
    "SCAN_TOO_MANY",
    "count_records",
    "format_ints",
    "gather_records",
    "pack_records",
    "render_records",
    "scan_records",
]

_OP_MESSAGE = 0x05

# scan_records stop codes
SCAN_OK = 0
SCAN_STRAY = 1  # fewer than 9 bytes left
SCAN_LONG = 2  # a record longer than what is left
SCAN_SHORT_MESSAGE = 3  # a message record shorter than its 22 bytes of fields
SCAN_TOO_MANY = 4  # more records than the caller allows: nothing allocated


@njit(cache=True, _nrt=False)
def _u64(buf, p):
    v = np.uint64(0)
    for k in range(7, -1, -1):
        v = (v << np.uint64(8)) | np.uint64(buf[p + k])
    return v


@njit(cache=True, _nrt=False)
def _u32(buf, p):
    return (
        np.uint32(buf[p])
        | (np.uint32(buf[p + 1]) << np.uint32(8))
        | (np.uint32(buf[p + 2]) << np.uint32(16))
        | (np.uint32(buf[p + 3]) << np.uint32(24))
    )


@njit(cache=True, _nrt=False)
def _walk(buf):
    """(records, stop code, stop offset) of the record framing of ``buf``."""
    end = buf.shape[0]
    n = 0
    pos = 0
    while pos < end:
        if end - pos < 9:
            return n, SCAN_STRAY, pos
        ln = _u64(buf, pos + 1)
        if ln > np.uint64(end - pos - 9):
            return n, SCAN_LONG, pos
        if buf[pos] == _OP_MESSAGE and ln < np.uint64(22):
            return n, SCAN_SHORT_MESSAGE, pos
        n += 1
        pos += 9 + np.int64(ln)
    return n, SCAN_OK, pos


@njit(cache=True, nogil=True)
def count_records(buf):
    """(records, stop code, stop offset) of the record framing of ``buf`` (uint8): the records
    that fit whole, why the walk stopped (``SCAN_OK`` at the end) and where; nothing allocated."""
    return _walk(buf)


@njit(cache=True, nogil=True)
def scan_records(buf, max_records):
    """Walk the records of decompressed chunk data ``buf`` (uint8).

    Returns ``(n, opcode, start, length, channel, sequence, log_time, publish_time, code,
    stop)``: for the first ``n`` records their opcode, the offset of the record (its
    opcode byte), the body length, and for message records the four fixed fields (zero
    for other records); ``code`` is ``SCAN_OK`` if the records tile ``buf`` exactly, else
    why the walk stopped at offset ``stop``. Log times are uint64 as in the file. More
    than ``max_records`` records: ``SCAN_TOO_MANY`` with ``n`` the count and empty arrays
    (the arrays take 57 bytes a record, and a record may be 9 bytes).
    """
    # two passes, so that no array is reallocated in the loop (numba then refcounts it
    # on every iteration)
    n, code, stop = _walk(buf)
    if n > max_records:
        code = SCAN_TOO_MANY
        z = np.zeros(0, np.int64)
        u = np.zeros(0, np.uint64)
        return n, np.zeros(0, np.uint8), z, z, z, z, u, u, code, stop
    opcode = np.empty(n, np.uint8)
    start = np.empty(n, np.int64)
    length = np.empty(n, np.int64)
    channel = np.zeros(n, np.int64)
    sequence = np.zeros(n, np.int64)
    log_time = np.zeros(n, np.uint64)
    publish_time = np.zeros(n, np.uint64)
    pos = 0
    for k in range(n):
        op = buf[pos]
        length_k = np.int64(_u64(buf, pos + 1))
        opcode[k] = op
        start[k] = pos
        length[k] = length_k
        if op == _OP_MESSAGE:
            b = pos + 9
            channel[k] = np.int64(buf[b]) | (np.int64(buf[b + 1]) << 8)
            sequence[k] = np.int64(_u32(buf, b + 2))
            log_time[k] = _u64(buf, b + 6)
            publish_time[k] = _u64(buf, b + 14)
        pos += 9 + length_k
    return n, opcode, start, length, channel, sequence, log_time, publish_time, code, stop


@njit(cache=True, _nrt=False)
def _put_u64(out, p, v):
    v = np.uint64(v)
    for k in range(8):
        out[p + k] = np.uint8(v & np.uint64(0xFF))
        v >>= np.uint64(8)


@njit(cache=True, _nrt=False)
def _put_head(out, p, length, channel, sequence, log_time, publish_time):
    out[p] = _OP_MESSAGE
    _put_u64(out, p + 1, length)
    out[p + 9] = np.uint8(channel & 0xFF)
    out[p + 10] = np.uint8((channel >> 8) & 0xFF)
    s = np.uint32(sequence)
    for k in range(4):
        out[p + 11 + k] = np.uint8(s & np.uint32(0xFF))
        s >>= np.uint32(8)
    _put_u64(out, p + 15, log_time)
    _put_u64(out, p + 23, publish_time)


@njit(cache=True, nogil=True)
def pack_records(payload, offsets, channel, sequence, log_time, publish_time):
    """Message records (header + fields + payload) of payloads ``payload[offsets[i]:offsets[i+1]]``.

    ``channel``, ``sequence``, ``log_time``, ``publish_time``: (n,) int64. Returns the
    record bytes (uint8) and the (n + 1,) record offsets into them.
    """
    n = offsets.shape[0] - 1
    rec = np.empty(n + 1, np.int64)
    rec[0] = 0
    for i in range(n):
        rec[i + 1] = rec[i] + 31 + offsets[i + 1] - offsets[i]
    out = np.empty(rec[n], np.uint8)
    for i in range(n):
        p = rec[i]
        m = offsets[i + 1] - offsets[i]
        _put_head(out, p, 22 + m, channel[i], sequence[i], log_time[i], publish_time[i])
        copy_bytes(out, p + 31, payload, offsets[i], offsets[i + 1])
    return out, rec


@njit(cache=True, nogil=True)
def gather_records(src, rec_start, rec_len, channel):
    """Copies of the records ``src[rec_start[i] : rec_start[i] + rec_len[i]]`` with their
    channel id replaced by ``channel[i]``; returns the bytes and the (n + 1,) offsets."""
    n = rec_start.shape[0]
    rec = np.empty(n + 1, np.int64)
    rec[0] = 0
    for i in range(n):
        rec[i + 1] = rec[i] + rec_len[i]
    out = np.empty(rec[n], np.uint8)
    for i in range(n):
        p = rec[i]
        a = rec_start[i]
        m = rec_len[i]
        copy_bytes(out, p, src, a, a + m)
        out[p + 9] = np.uint8(channel[i] & 0xFF)
        out[p + 10] = np.uint8((channel[i] >> 8) & 0xFF)
    return out, rec


@njit(cache=True, nogil=True)
def render_records(pieces, piece_off, table, table_off, index, channel, sequence, log_time, publish_time):
    """Message records of JSON payloads made of constant pieces and per-message texts.

    Message ``i``'s payload is ``piece[0] text[0, i] piece[1] text[1, i] ... piece[S]``,
    where ``piece[s] = pieces[piece_off[s]:piece_off[s + 1]]`` and ``text[s, i]`` is the
    entry ``index[s, i]`` (``index`` (S, n)) of the text table (``table[table_off[j]:table_off[j + 1]]``); its
    record header has ``channel[i]``, ``sequence[i]``, ``log_time[i]``, ``publish_time[i]``.
    Returns the record bytes (uint8) and the (n + 1,) record offsets.
    """
    S, n = index.shape
    rec = np.empty(n + 1, np.int64)
    rec[0] = 0
    const = piece_off[S + 1] - piece_off[0]
    for i in range(n):
        m = const
        for s in range(S):
            j = index[s, i]
            m += table_off[j + 1] - table_off[j]
        rec[i + 1] = rec[i] + 31 + m
    out = np.empty(rec[n], np.uint8)
    for i in range(n):
        p = rec[i]
        _put_head(out, p, rec[i + 1] - p - 9, channel[i], sequence[i], log_time[i], publish_time[i])
        p += 31
        for s in range(S + 1):
            p = copy_bytes(out, p, pieces, piece_off[s], piece_off[s + 1])
            if s < S:
                j = index[s, i]
                p = copy_bytes(out, p, table, table_off[j], table_off[j + 1])
    return out, rec


@njit(cache=True, nogil=True)
def format_ints(values):
    """Decimal text of each int64 (what ``str(int)`` gives): (text uint8, (n + 1,) offsets)."""
    n = values.shape[0]
    off = np.empty(n + 1, np.int64)
    off[0] = 0
    for i in range(n):
        v = values[i]
        m = 1 if v >= 0 else 2  # the sign
        a = abs(v) if v != -(2**63) else np.uint64(2**63)
        a = np.uint64(a)
        while a >= np.uint64(10):
            a //= np.uint64(10)
            m += 1
        off[i + 1] = off[i] + m
    out = np.empty(off[n], np.uint8)
    for i in range(n):
        v = values[i]
        p = off[i + 1] - 1
        a = np.uint64(abs(v)) if v != -(2**63) else np.uint64(2**63)
        while True:
            out[p] = np.uint8(48 + a % np.uint64(10))
            a //= np.uint64(10)
            p -= 1
            if a == np.uint64(0):
                break
        if v < 0:
            out[off[i]] = 45
    return out, off
