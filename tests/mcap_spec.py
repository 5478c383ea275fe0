"""An MCAP file checked against the specification (foxglove/mcap docs/specification), record by
record, independently of sbc's writer and of mcap's reader: the oracle of ``test_interop.py``.

:func:`spec_problems` walks the file's records from the magic to the footer with ``struct`` and
compares what the index records say (Statistics, Chunk Index, Message Index, Summary Offset,
Metadata Index, the CRCs) with what the data section holds; :func:`profile_problems` checks the
well-known profile the header names (``ros2``: every channel ``cdr``, every schema ``ros2msg``
or ``ros2idl``) and the ``ros2msg`` text form (dependencies after a line of 80 ``=`` and
``MSG: pkg/Name``), as rosbag2 and mcap_ros2 write it.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter, defaultdict
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
OP = {
    "header": 0x01,
    "footer": 0x02,
    "schema": 0x03,
    "channel": 0x04,
    "message": 0x05,
    "chunk": 0x06,
    "message_index": 0x07,
    "chunk_index": 0x08,
    "attachment": 0x09,
    "attachment_index": 0x0A,
    "statistics": 0x0B,
    "metadata": 0x0C,
    "metadata_index": 0x0D,
    "summary_offset": 0x0E,
    "data_end": 0x0F,
}


class _Cursor:
    def __init__(self, data: bytes, at: int = 0):
        self.data, self.at = data, at

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        values = struct.unpack_from("<" + fmt, self.data, self.at)
        self.at += size
        return values if len(values) > 1 else values[0]

    def string(self) -> str:
        n = self.take("I")
        self.at += n
        return self.data[self.at - n : self.at].decode()

    def raw(self, n: int) -> bytes:
        self.at += n
        return self.data[self.at - n : self.at]

    def str_map(self) -> dict:
        end = self.take("I") + self.at
        out = {}
        while self.at < end:
            key = self.string()
            out[key] = self.string()
        return out

    def int_map(self, value: str) -> dict:
        end = self.take("I") + self.at
        out = {}
        while self.at < end:
            key, val = self.take("H" + value)
            out[key] = val
        return out


def _records(data: bytes, start: int, end: int):
    """(offset, opcode, body) of each record in data[start:end]."""
    at = start
    while at < end:
        op, length = struct.unpack_from("<BQ", data, at)
        yield at, op, data[at + 9 : at + 9 + length]
        at += 9 + length


def _decompress(compression: str, packed: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(packed, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(packed)
    assert compression == "", compression
    return packed


def spec_problems(path: str | Path) -> list[str]:
    """What in the file disagrees with the MCAP specification (empty: nothing)."""
    data = Path(path).read_bytes()
    problems: list[str] = []
    if not (data.startswith(MAGIC) and data.endswith(MAGIC)):
        return ["no leading or trailing magic"]
    footer_at = len(data) - 8 - (1 + 8 + 8 + 8 + 4)
    op, length = struct.unpack_from("<BQ", data, footer_at)
    if op != OP["footer"] or length != 20:
        return ["the footer is not the last record"]
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", data, footer_at + 9)

    # the data section, record by record
    schemas, channels = {}, {}
    messages = []  # (channel, sequence, log time, publish time, chunk offset or None)
    chunk_messages: dict[int, list] = {}  # chunk offset -> [(channel, log time, offset in the records)]
    chunks: dict[int, tuple] = {}  # chunk offset -> (record length, start, end, compression, packed, size)
    index_after: dict[int, dict] = {}  # chunk offset -> {channel: (index offset, entries)}
    index_length: dict[int, int] = {}
    metadata_at: dict[int, tuple] = {}  # offset -> (record length, name)
    data_end = None
    last_chunk = None
    at = len(MAGIC)
    for off, op, body in _records(data, len(MAGIC), footer_at):
        if op == OP["data_end"]:
            data_end = off
            (crc,) = struct.unpack_from("<I", body)
            if crc and crc != zlib.crc32(data[:off]):
                problems.append("DataEnd: wrong data section CRC")
            at = off + 9 + len(body)
            break
        if op == OP["chunk"]:
            c = _Cursor(body)
            start, end, size, crc = c.take("QQQI")
            compression = c.string()
            packed = c.raw(c.take("Q"))
            chunks[off] = (9 + len(body), start, end, compression, len(packed), size)
            records = _decompress(compression, packed, size)
            if len(records) != size:
                problems.append(f"chunk at {off}: uncompressed_size {size}, records {len(records)} bytes")
            if crc and crc != zlib.crc32(records):
                problems.append(f"chunk at {off}: wrong uncompressed_crc")
            inner = chunk_messages[off] = []
            times = []
            for roff, rop, rbody in _records(records, 0, len(records)):
                if rop == OP["message"]:
                    cid, seq, log_time, pub_time = struct.unpack_from("<HIQQ", rbody)
                    if cid not in channels:
                        problems.append(f"chunk at {off}: message on channel {cid} before its Channel record")
                    messages.append((cid, seq, log_time, pub_time))
                    inner.append((cid, log_time, roff))
                    times.append(log_time)
                elif rop in (OP["schema"], OP["channel"]):
                    _definition(rop, rbody, schemas, channels, problems)
                else:
                    problems.append(f"chunk at {off}: record of opcode {rop:#x} in a chunk")
            if (start, end) != ((min(times), max(times)) if times else (0, 0)):
                problems.append(
                    f"chunk at {off}: message_start/end_time {start}..{end}, "
                    f"messages {times and (min(times), max(times))}"
                )
            index_after[off] = {}
            index_length[off] = 0
            last_chunk = off
            continue
        if op == OP["message_index"]:
            c = _Cursor(body)
            cid = c.take("H")
            n = c.take("I") // 16
            entries = [c.take("QQ") for _ in range(n)]
            if last_chunk is None:
                problems.append(f"message index at {off} before any chunk")
            else:
                index_after[last_chunk][cid] = (off, entries)
                index_length[last_chunk] += 9 + len(body)
            continue
        last_chunk = None if op != OP["message_index"] else last_chunk
        if op in (OP["schema"], OP["channel"]):
            _definition(op, body, schemas, channels, problems)
        elif op == OP["message"]:
            cid, seq, log_time, pub_time = struct.unpack_from("<HIQQ", body)
            messages.append((cid, seq, log_time, pub_time))
        elif op == OP["metadata"]:
            c = _Cursor(body)
            metadata_at[off] = (9 + len(body), c.string())
        elif op == OP["header"]:
            if off != len(MAGIC):
                problems.append("Header: not the first record")
    if data_end is None:
        return problems + ["no DataEnd record"]

    # the summary section
    if summary_start and summary_start != at:
        problems.append(f"Footer: summary_start {summary_start}, the summary starts at {at}")
    if summary_crc and summary_crc != zlib.crc32(data[summary_start : footer_at + 9 + 16]):
        problems.append("Footer: wrong summary CRC")
    groups = defaultdict(list)  # opcode -> [(offset, length)]
    stats, chunk_indexes, metadata_indexes, summary_offsets = [], [], [], []
    summary_schemas, summary_channels = {}, {}
    end = summary_offset_start or footer_at
    order = []
    for off, op, body in _records(data, summary_start, end) if summary_start else ():
        groups[op].append((off, 9 + len(body)))
        order.append(op)
        c = _Cursor(body)
        if op == OP["statistics"]:
            stats.append(c.take("QHIIII") + c.take("QQ") + (c.int_map("Q"),))
        elif op == OP["chunk_index"]:
            start, stop, chunk_at, chunk_len = c.take("QQQQ")
            offsets = c.int_map("Q")
            mi_len = c.take("Q")
            compression = c.string()
            csize, usize = c.take("QQ")
            chunk_indexes.append((start, stop, chunk_at, chunk_len, offsets, mi_len, compression, csize, usize))
        elif op == OP["metadata_index"]:
            metadata_indexes.append(c.take("QQ") + (c.string(),))
        elif op in (OP["schema"], OP["channel"]):
            _definition(op, body, summary_schemas, summary_channels, problems)
    for _off, op, body in _records(data, summary_offset_start, footer_at) if summary_offset_start else ():
        if op != OP["summary_offset"]:
            problems.append(f"record of opcode {op:#x} in the summary offset section")
            continue
        summary_offsets.append(struct.unpack_from("<BQQ", body))

    # what the summary says against what the data section holds
    for name, copies, originals in (("Schema", summary_schemas, schemas), ("Channel", summary_channels, channels)):
        for key, value in copies.items():
            if originals.get(key) != value:
                problems.append(f"summary {name} {key} differs from the data section's")
    counts = Counter(m[0] for m in messages)
    if len(stats) != 1:
        problems.append(f"{len(stats)} Statistics records")
    for s in stats:
        n, n_schemas, n_channels, n_attachments, n_metadata, n_chunks, t0, t1, per_channel = s
        times = [m[2] for m in messages]
        want = (len(messages), len(schemas), len(channels), 0, len(metadata_at), len(chunks))
        if (n, n_schemas, n_channels, n_attachments, n_metadata, n_chunks) != want:
            problems.append(
                f"Statistics: counts {(n, n_schemas, n_channels, n_attachments, n_metadata, n_chunks)}, file {want}"
            )
        if (t0, t1) != ((min(times), max(times)) if times else (0, 0)):
            problems.append(f"Statistics: message_start/end_time {t0}..{t1}")
        if per_channel and per_channel != dict(counts):
            problems.append(f"Statistics: channel_message_counts {per_channel}, file {dict(counts)}")
        if per_channel and set(summary_channels) != set(channels):
            problems.append("Statistics with channel counts, but the summary lacks Channel records")
        if per_channel and OP["channel"] in order and OP["statistics"] in order:
            if order.index(OP["statistics"]) < len(order) - order[::-1].index(OP["channel"]) - 1:
                problems.append("Statistics before the summary's Channel records")
    if sorted(ci[2] for ci in chunk_indexes) != sorted(chunks):
        problems.append("Chunk Index records do not match the chunks one to one")
    for start, stop, chunk_at, chunk_len, offsets, mi_len, compression, csize, usize in chunk_indexes:
        if chunk_at not in chunks:
            continue
        length, c_start, c_end, c_comp, c_csize, c_usize = chunks[chunk_at]
        if (start, stop, chunk_len, compression, csize, usize) != (c_start, c_end, length, c_comp, c_csize, c_usize):
            problems.append(f"Chunk Index of the chunk at {chunk_at} differs from the chunk")
        if mi_len != index_length[chunk_at]:
            problems.append(
                f"Chunk Index of {chunk_at}: message_index_length {mi_len}, {index_length[chunk_at]} written"
            )
        written = {cid: at for cid, (at, _) in index_after[chunk_at].items()}
        if offsets != written:
            problems.append(f"Chunk Index of {chunk_at}: message_index_offsets {offsets}, written at {written}")
        inner = chunk_messages[chunk_at]
        if set(index_after[chunk_at]) != {m[0] for m in inner}:
            problems.append(
                f"chunk at {chunk_at}: Message Index records for {sorted(index_after[chunk_at])}, "
                f"messages on {sorted({m[0] for m in inner})}"
            )
        for cid, (_, entries) in index_after[chunk_at].items():
            mine = sorted((t, o) for c, t, o in inner if c == cid)
            if sorted(entries) != mine:
                problems.append(f"chunk at {chunk_at}: Message Index of channel {cid} does not list its messages")
    if sorted((o, ln, name) for o, ln, name in metadata_indexes) != sorted(
        (o, ln, name) for o, (ln, name) in metadata_at.items()
    ):
        problems.append("Metadata Index records do not match the Metadata records")
    for opcode, start, length in summary_offsets:
        records = groups.get(opcode, [])
        if not records and length == 0:
            continue  # an empty group: mcap's Python writer writes one for absent attachment indexes
        if not records or (start, length) != (records[0][0], sum(r[1] for r in records)):
            problems.append(f"Summary Offset of opcode {opcode:#x}: {start}+{length}")
        elif records[-1][0] + records[-1][1] - records[0][0] != length:
            problems.append(f"Summary Offset of opcode {opcode:#x}: the group is not contiguous")
    for opcode in groups:
        if opcode not in {o for o, _, _ in summary_offsets}:
            problems.append(f"no Summary Offset for the summary's opcode {opcode:#x} records")
    for cid, *_ in messages:
        if cid not in channels:
            problems.append(f"message on unknown channel {cid}")
    return problems


def _definition(op: int, body: bytes, schemas: dict, channels: dict, problems: list[str]) -> None:
    c = _Cursor(body)
    if op == OP["schema"]:
        sid = c.take("H")
        value = (c.string(), c.string(), c.raw(c.take("I")))
        if sid == 0:
            problems.append("Schema with id 0")
        if schemas.setdefault(sid, value) != value:
            problems.append(f"two different Schema records with id {sid}")
    else:
        cid, sid = c.take("HH")
        value = (sid, c.string(), c.string(), c.str_map())
        if sid and sid not in schemas:
            problems.append(f"Channel {cid} before its Schema {sid}")
        if channels.setdefault(cid, value) != value:
            problems.append(f"two different Channel records with id {cid}")


def profile_problems(profile: str, channels: list[tuple[str, str, str, str, bytes]]) -> list[str]:
    """What disagrees with the well-known profile ``profile`` (and the ros2msg text form):
    ``channels`` are (topic, message encoding, schema name, schema encoding, schema data)."""
    problems = []
    for topic, encoding, name, schema_encoding, data in channels:
        if profile == "ros2":
            if encoding != "cdr":
                problems.append(f"{topic}: message_encoding {encoding!r} in a ros2-profile file (MUST be cdr)")
            if schema_encoding not in ("ros2msg", "ros2idl"):
                problems.append(f"{topic}: schema encoding {schema_encoding!r} in a ros2-profile file")
        if schema_encoding == "ros2msg":
            if name.count("/") != 2 or "/msg/" not in name:
                problems.append(f"{topic}: ros2msg schema name {name!r} is not pkg/msg/Type")
            lines = data.decode().split("\n")
            for i, line in enumerate(lines):
                if line.startswith("==="):
                    nxt = lines[i + 1] if i + 1 < len(lines) else ""
                    if line != "=" * 80 or not nxt.startswith("MSG: ") or nxt.count("/") not in (1, 2):
                        problems.append(f"{topic}: separator {line!r} / {nxt!r} is not rosbag2's")
        if encoding == "json" and schema_encoding not in ("jsonschema", ""):
            problems.append(f"{topic}: json with schema encoding {schema_encoding!r}")
    return problems
