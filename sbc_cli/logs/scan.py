"""One linear pass over the records of an MCAP file: bounded decompression, record
scanning, and the batches of messages that the reader, ``inspect_log`` and the copier use.

The public scan API is :class:`Scan`::

    scan = Scan(path)
    for batch in scan.batches():    # a MessageBatch (arrays) or a list of message tuples
        ...                         # scan.channels / scan.schemas: defined so far

Every size a file declares is checked *before* it is allocated: a chunk's decompressed size
(:data:`MAX_CHUNK_BYTES`, and decompression is bounded by it: :mod:`.chunks`), the records in a
chunk (:data:`MAX_CHUNK_RECORDS`, counted before their arrays exist) and the length of every record
that is read (:data:`MAX_RECORD_BYTES`); records the readers do not need (attachments, indexes,
unknown opcodes) are skipped by seeking, whatever their size. Breaking a limit is a
:class:`LogError`. A damaged chunk is skipped; damaged framing or a truncated file ends the
scan. Either way the reason is kept (:meth:`Scan.warnings`) rather than raised, so callers keep
whatever was readable. Messages logged after the int64 nanoseconds end (``log_time >= 2**63``,
the year 2262) are skipped and counted.

Only errors of the file's content (:data:`CONTENT_ERRORS`) are called damage: an exception of
sbc's own code, or a MemoryError, is never reported as a damaged file.
"""

from __future__ import annotations

import io
import struct
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..errors import LogError
from . import chunks as _chunks
from .chunks import (
    MAX_CHUNK_BYTES,
    MAX_CHUNK_RATIO,
    MAX_CHUNK_RECORDS,
    MAX_RATIO_FLOOR_BYTES,
    ChunkDamaged,
    TooManyRecords,
    inflate,
)
from .types import ChannelInfo, LogWarning

__all__ = [
    "CONTENT_ERRORS",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "MAX_CHUNK_RECORDS",
    "MAX_RATIO_FLOOR_BYTES",
    "MAX_RECORD_BYTES",
    "ChunkDamaged",
    "MessageBatch",
    "RawChunk",
    "Scan",
    "chunk_records",
    "first_seen",
    "inflate",
    "message_batch",
    "memory_errors_named",
    "report_problems",
    "summary_message_counts",
]

# A record that is read (a chunk, a message outside chunks, a schema, channel, metadata or
# header record) may not be longer than this; the rest are skipped by seeking, at any size.
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + (1 << 20)

# MCAP framing (also what mcap_writer writes)
MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x06, 0x07, 0x09, 0x0C, 0x0F
# the records a scan reads; the others are skipped by seeking
_READ_OPCODES = frozenset((OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END))
RECORD_HEAD = struct.Struct("<BQ")
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
MESSAGE_HEADER_BYTES = MESSAGE_RECORD.size  # 31: a message record before its payload
# MESSAGE_RECORD as a numpy record (packed), to write the headers of many records at once
_MESSAGE_HEAD = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)

#: Batches of consecutive messages are merged up to this many bytes (the per-batch work is Python).
MERGE_BYTES = 4 << 20


def _content_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    return (McapError, struct.error, UnicodeDecodeError, ChunkDamaged)


#: What mcap's record parsers raise on bytes that are not a valid record (a short body, a
#: string that is not UTF-8, ...), and ChunkDamaged: the only exceptions called file damage.
CONTENT_ERRORS = _content_errors()


def _too_many_records(n: int, offset: int, path: Path) -> LogError:
    return LogError(
        f"chunk at byte offset {offset} holds more than {_chunks.MAX_CHUNK_RECORDS} records ({n} counted); "
        "refusing to read it (a decompression bomb, or not a flight log)",
        path,
    )


def _message_tuple(body, length: int) -> tuple:
    """(channel_id, log_time, data, publish_time, sequence) of a Message record body."""
    if length >= 22:
        channel_id, sequence, log_time, publish_time = MESSAGE_HEAD.unpack_from(body, 0)
        return (channel_id, log_time, bytes(body[22:length]), publish_time, sequence)
    # too short: let mcap's parser raise what it raises for it
    from mcap.data_stream import ReadDataStream
    from mcap.records import Message

    m = Message.read(ReadDataStream(io.BytesIO(bytes(body[:length]))), length)
    return (m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)


def chunk_records(data: bytes, partial: bool = False) -> list:
    """Schema, Channel and Message records inside decompressed chunk ``data``.

    Messages are tuples ``(channel_id, log_time, data, publish_time, sequence)``; schemas
    and channels are ``mcap.records`` objects. A record that does not fit is damage,
    except with ``partial`` (a cut-off chunk), where the records before it are returned.
    More than :data:`.chunks.MAX_CHUNK_RECORDS` records raise ``TooManyRecords``.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Message, Schema

    records, pos, end = [], 0, len(data)
    append = records.append
    unpack_head = RECORD_HEAD.unpack_from
    unpack_message = MESSAGE_RECORD.unpack_from
    if end > 9 * _chunks.MAX_CHUNK_RECORDS:  # then count first: the loop below is Python
        n = _count_records(data)
        if n > _chunks.MAX_CHUNK_RECORDS:
            raise TooManyRecords(n)
    while pos < end:
        if end - pos >= 31:  # the hot path: a whole message record, parsed in place
            opcode, length, channel_id, sequence, log_time, publish_time = unpack_message(data, pos)
            if opcode == OP_MESSAGE and 22 <= length <= end - pos - 9:
                body = pos + 31
                pos += 9 + length
                append((channel_id, log_time, data[body:pos], publish_time, sequence))
                continue
        if end - pos < 9:
            if partial:
                break
            raise ChunkDamaged(f"{end - pos} stray bytes at the end")
        opcode, length = unpack_head(data, pos)
        if length > end - pos - 9:
            if partial:
                break
            raise ChunkDamaged(f"inner record (opcode 0x{opcode:02x}) longer than the chunk")
        body = pos + 9
        pos = body + length
        if opcode not in (OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
            continue
        stream = ReadDataStream(io.BytesIO(data[body:pos]))
        try:
            if opcode == OP_MESSAGE:  # shorter than its fixed fields: mcap's parser raises
                # (a message that fits is parsed above)
                m = Message.read(stream, length)
                append((m.channel_id, m.log_time, m.data, m.publish_time, m.sequence))
            elif opcode == OP_SCHEMA:
                append(Schema.read(stream))
            else:
                append(Channel.read(stream))
        except CONTENT_ERRORS as exc:  # struct.error, EndOfFile, UnicodeDecodeError
            raise ChunkDamaged(f"bad inner record (opcode 0x{opcode:02x}): {exc!r}") from exc
    return records


def _count_records(data: bytes) -> int:
    """The records of chunk ``data`` up to where its framing stops (no array allocated)."""
    from ._record_kernels import count_records

    return int(count_records(np.frombuffer(data, dtype=np.uint8))[0])


class RawChunk(NamedTuple):
    """A chunk of the file as it is there, and where its records are in a batch's ``buf``."""

    packed: bytes  # compressed records
    compression: str
    crc: int  # of the decompressed records (0: none)
    offset: int  # of the records in the batch's buf
    size: int  # decompressed


class MessageBatch:
    """A run of Message records of decompressed chunks, as arrays (no object per message).

    Attributes
    ----------
    data : bytes
        The records (one or more chunks' worth); ``buf`` is the same bytes as (B,) uint8.
    channel, log_time, publish_time, sequence : (n,) int64
        The record fields of each message (log times fit int64, else the chunk is read as
        tuples).
    start, end : (n,) int64
        Message ``i``'s payload is ``data[start[i]:end[i]]``.
    rec_start, rec_len : (n,) int64
        Its whole record (header included) is ``rec_len[i]`` bytes at ``rec_start[i]``.
    chunks : list of RawChunk or None
        When the messages are all the records of whole chunks: those chunks as they are in
        the file (for copying them without recompressing); else None.
    """

    __slots__ = (
        "data",
        "buf",
        "channel",
        "log_time",
        "publish_time",
        "sequence",
        "start",
        "end",
        "rec_start",
        "rec_len",
        "chunks",
    )

    def __init__(
        self, data, buf, channel, log_time, publish_time, sequence, start, end, rec_start, rec_len, chunks=None
    ):
        self.data, self.buf = data, buf
        self.channel, self.log_time, self.publish_time, self.sequence = channel, log_time, publish_time, sequence
        self.start, self.end, self.rec_start, self.rec_len = start, end, rec_start, rec_len
        self.chunks: list[RawChunk] | None = chunks

    def __len__(self) -> int:
        return len(self.channel)

    def take(self, index) -> MessageBatch:
        """The messages ``index`` (a boolean mask, integer indexes or a slice), in that order."""
        return MessageBatch(self.data, self.buf, *(getattr(self, k)[index] for k in self.__slots__[2:-1]))

    def payloads(self) -> list[bytes]:
        data = self.data
        return [data[a:b] for a, b in zip(self.start.tolist(), self.end.tolist())]

    def tuples(self) -> list[tuple]:
        """The messages as list batches hold them: (channel, log time, data, publish time, sequence)."""
        return list(
            zip(
                self.channel.tolist(),
                self.log_time.tolist(),
                self.payloads(),
                self.publish_time.tolist(),
                self.sequence.tolist(),
            )
        )

    def contiguous(self) -> bool:
        """The records follow one another with nothing between them."""
        return bool((self.rec_start[1:] == self.rec_start[:-1] + self.rec_len[:-1]).all())

    def covers(self, size: int) -> bool:
        """The records are all of ``size`` bytes of records, from the first byte."""
        if not len(self) or int(self.rec_start[0]) != 0:
            return False
        return int(self.rec_start[-1] + self.rec_len[-1]) == size and self.contiguous()


def message_batch(channel, log_time, publish_time, sequence, payloads: list, lengths=None) -> MessageBatch:
    """A :class:`MessageBatch` of new MCAP message records in one buffer: message ``i`` on channel
    ``channel[i]`` with ``payloads[i]`` (the fields and ``lengths``, the payloads' sizes, (n,) int64;
    log times within int64)."""
    n = len(payloads)
    if lengths is None:
        lengths = np.fromiter(map(len, payloads), np.int64, n)
    rec_len = lengths + MESSAGE_HEADER_BYTES
    rec_start = np.zeros(n, np.int64)
    np.cumsum(rec_len[:-1], out=rec_start[1:])
    head = np.zeros(n, _MESSAGE_HEAD)
    head["opcode"], head["length"], head["channel"] = OP_MESSAGE, rec_len - 9, channel
    head["sequence"], head["log_time"], head["publish_time"] = sequence, log_time, publish_time
    heads = head.tobytes()
    parts: list = [None] * (2 * n)
    parts[0::2] = [
        heads[i : i + MESSAGE_HEADER_BYTES] for i in range(0, n * MESSAGE_HEADER_BYTES, MESSAGE_HEADER_BYTES)
    ]
    parts[1::2] = payloads
    data = b"".join(parts)
    return MessageBatch(
        data,
        np.frombuffer(data, dtype=np.uint8),
        channel,
        log_time,
        publish_time,
        sequence,
        rec_start + MESSAGE_HEADER_BYTES,
        rec_start + rec_len,
        rec_start,
        rec_len,
    )


def first_seen(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of ``ids`` (n,) (channel ids, < 65536) in the order they first
    appear, and where: what ``np.unique(ids, return_index=True)`` sorted by index gives,
    without sorting the n ids."""
    present = np.flatnonzero(np.bincount(ids)) if len(ids) else np.zeros(0, np.int64)
    first = np.array([int(np.argmax(ids == v)) for v in present.tolist()], dtype=np.int64)
    order = np.argsort(first, kind="stable")
    return present[order], first[order]


def _chunk_columns(data: bytes) -> list:
    """:func:`chunk_records` with the runs of messages as :class:`MessageBatch`.

    Falls back to :func:`chunk_records` (which words the damage) unless the records tile
    the chunk exactly. Log times past int64 are negative in the batches (the scan skips them).
    """
    from ._record_kernels import SCAN_OK, SCAN_TOO_MANY, scan_records

    buf = np.frombuffer(data, dtype=np.uint8)
    n, opcode, start, length, channel, sequence, log_time, publish_time, code, _ = scan_records(
        buf, _chunks.MAX_CHUNK_RECORDS
    )
    if code == SCAN_TOO_MANY:
        raise TooManyRecords(n)
    if code != SCAN_OK:
        return chunk_records(data)
    fields = (start, length, channel, sequence, log_time, publish_time)
    opcode = opcode[:n]
    other = np.flatnonzero(opcode != OP_MESSAGE).tolist()
    if not other:
        return [_batch(data, buf, np.arange(n), *fields)]
    records, lo = [], 0
    for k in [*other, n]:
        if k > lo:
            records.append(_batch(data, buf, np.arange(lo, k), *fields))
        if k == n:
            break
        if opcode[k] in (OP_SCHEMA, OP_CHANNEL):
            a = int(start[k])
            records.extend(chunk_records(data[a : a + 9 + int(length[k])]))
        lo = k + 1
    return records


def _batch(data, buf, index, start, length, channel, sequence, log_time, publish_time) -> MessageBatch:
    rec_start = start[index]
    rec_len = length[index] + 9
    return MessageBatch(
        data,
        buf,
        channel[index],
        log_time[index].astype(np.int64),
        publish_time[index],
        sequence[index],
        rec_start + MESSAGE_HEADER_BYTES,
        rec_start + rec_len,
        rec_start,
        rec_len,
    )


def _merge(parts: list[MessageBatch]) -> MessageBatch:
    """One batch of the messages of ``parts`` (consecutive chunks), over one buffer."""
    if len(parts) == 1:
        return parts[0]
    data = b"".join(p.data for p in parts)
    base = np.cumsum([0, *(len(p.data) for p in parts[:-1])])

    def cat(name, shift=False):
        return np.concatenate([getattr(p, name) + b if shift else getattr(p, name) for p, b in zip(parts, base)])

    chunks = None
    if all(p.chunks is not None for p in parts):
        chunks = [c._replace(offset=c.offset + int(b)) for p, b in zip(parts, base) for c in p.chunks]
    return MessageBatch(
        data,
        np.frombuffer(data, dtype=np.uint8),
        cat("channel"),
        cat("log_time"),
        cat("publish_time"),
        cat("sequence"),
        cat("start", True),
        cat("end", True),
        cat("rec_start", True),
        cat("rec_len"),
        chunks,
    )


class Scan:
    """One linear pass over the data section of an MCAP file (see :meth:`batches`).

    Parameters
    ----------
    path : Path
        The file (what errors and warnings name).
    fast : bool
        Scan chunks into :class:`MessageBatch` arrays with the compiled record kernel;
        False: every message as a tuple (the reference the tests compare with).
    data_path : Path, optional
        The bytes read, when not ``path``'s: a decompressed copy of it (:mod:`.compression`).

    Attributes
    ----------
    schemas, channels : dict
        id -> ``mcap.records`` Schema / Channel, as defined so far in the pass.
    generation : int
        Bumped whenever a schema or channel is (re)defined: cached lookups by channel id
        are stale once it changes.
    metadata : dict
        Metadata records, name -> {key: value}.
    size, profile, library : the file's size in bytes and its header's fields.
    messages : int
        Messages yielded so far.
    complete : bool
        The data section ended properly (a data-end record).
    attachments, attachment_bytes : int
        Attachment records passed so far (skipped, never read), and their length in bytes.
    late : int
        Messages skipped for a log time past int64 nanoseconds (``>= 2**63``).
    """

    def __init__(self, path: Path, *, fast: bool = True, data_path: Path | None = None):
        self.path = Path(path)
        self.data_path = self.path if data_path is None else Path(data_path)
        self.fast = fast
        self.size = 0
        self.profile = self.library = ""
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.messages = 0
        self.complete = False
        self.attachments = self.attachment_bytes = 0
        self.late = 0
        self.generation = 0
        self._stopped: str | None = None
        self._problems: list[str] = []
        self._unknown_channel = 0
        self._known = None  # (65536,) bool: the channel ids defined, as of _known_generation
        self._known_generation = -1

    def warnings(self) -> list[str]:
        """What was not read and why (damaged chunks, messages on undefined channels, where
        the pass stopped early)."""
        out = list(self._problems)
        if self._unknown_channel:
            out.append(f"skipped {self._unknown_channel} messages on channels never defined")
        if self.late:
            out.append(
                f"skipped {self.late} messages with log times past the int64 nanoseconds range "
                "(2**63 ns, the year 2262)"
            )
        if self._stopped:
            out.append(self._stopped)
        return out

    def channel_info(self, channel_id: int) -> ChannelInfo:
        """The channel ``channel_id`` (defined) with its schema."""
        channel = self.channels[channel_id]
        schema = self.schemas.get(channel.schema_id)
        return ChannelInfo(
            channel_id=channel.id,
            topic=channel.topic,
            message_encoding=channel.message_encoding,
            schema_name=schema.name if schema else "",
            schema_encoding=schema.encoding if schema else "",
            schema_data=bytes(schema.data) if schema else b"",
            metadata=dict(channel.metadata),
        )

    def batches(self) -> Iterator[MessageBatch | list[tuple]]:
        """Yield the Message records of the data section in file order, in batches.

        A batch is a :class:`MessageBatch` (the messages of consecutive chunks with no other
        record between them, merged up to :data:`MERGE_BYTES`) or a list of tuples
        ``(channel_id, log_time, data, publish_time, sequence)`` (the rest). Only messages on
        a channel defined before them are yielded, and each after the schemas and channels
        defined before it are filed in :attr:`channels` / :attr:`schemas`.
        """
        pending: list[MessageBatch] = []
        size = 0
        for records in self._records():
            pure = len(records) == 1 and type(records[0]) is MessageBatch
            if pending and not pure:  # before anything else is filed
                yield _merge(pending)
                pending, size = [], 0
            for batch in self._file(records):
                if not pure:
                    yield batch
                    continue
                pending.append(batch)
                size += len(batch.data)
                if size >= MERGE_BYTES:
                    yield _merge(pending)
                    pending, size = [], 0
        if pending:
            yield _merge(pending)

    def _stop(self, offset: int, reason: str) -> None:
        self._stopped = f"read {self.messages} messages, stopped at byte offset {offset}: {reason}"

    def _records(self) -> Iterator[list]:
        """Yield the records of the data section in file order, a list per chunk or record:
        messages as MessageBatch runs or tuples, schemas and channels as ``mcap.records``
        objects, for :meth:`_file`. Metadata and the header are kept here."""
        path = self.path
        try:
            f = open(self.data_path, "rb")
        except OSError as exc:
            raise LogError(f"cannot open: {exc.strerror or exc}", path) from exc
        with f:
            self.size = f.seek(0, io.SEEK_END)
            f.seek(0)
            if f.read(8) != MAGIC:
                raise LogError("not an MCAP file (bad magic bytes at the start)", path)
            offset = 8
            while True:
                head = f.read(9)
                if len(head) == 0:
                    self._stop(offset, "file ends without a data-end record (truncated)")
                    return
                if len(head) < 9:
                    self._stop(offset, "file ends inside a record header (truncated)")
                    return
                opcode, length = RECORD_HEAD.unpack(head)
                remaining = self.size - offset - 9
                if length > remaining:
                    yield from self._cut_off(f, offset, opcode, length, remaining)
                    return
                if opcode not in _READ_OPCODES:  # attachments, indexes, unknown: not needed
                    if opcode == OP_ATTACHMENT:
                        self.attachments += 1
                        self.attachment_bytes += length
                    f.seek(length, io.SEEK_CUR)
                    offset += 9 + length
                    continue
                if opcode in (OP_DATA_END, OP_FOOTER):
                    # the data section is over; the summary repeats what we have already
                    self.complete = True
                    return
                if length > MAX_RECORD_BYTES:
                    raise LogError(
                        f"record (opcode 0x{opcode:02x}) at byte offset {offset} is {length} bytes long "
                        f"(limit {MAX_RECORD_BYTES}); refusing to read it (corrupted file, or not a flight log)",
                        path,
                    )
                try:
                    body = f.read(length)
                except MemoryError:
                    raise LogError(
                        f"record (opcode 0x{opcode:02x}) at byte offset {offset} is {length} bytes long; "
                        "not enough memory to read it",
                        path,
                    ) from None
                try:
                    records = self._parse(opcode, body, length, offset)
                except ChunkDamaged as exc:
                    self._problems.append(f"skipped the chunk at byte offset {offset}: {exc}")
                    records = []
                except TooManyRecords as exc:
                    raise _too_many_records(exc.args[0], offset, path) from None
                except CONTENT_ERRORS as exc:  # a corrupt record body (struct.error, EndOfFile, UnicodeError)
                    self._stop(offset, f"corrupted record (opcode 0x{opcode:02x}): {exc!r}")
                    return
                if records:
                    yield records
                offset += 9 + length

    def _parse(self, opcode: int, body: bytes, length: int, offset: int) -> list:
        """The records of one record of the data section (see :meth:`_records`); metadata and
        the header are kept. Raises CONTENT_ERRORS for bytes that are not a valid record."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Chunk, Header, Metadata, Schema

        stream = ReadDataStream(io.BytesIO(body))
        if opcode == OP_MESSAGE:
            return [_message_tuple(body, length)]
        if opcode == OP_CHUNK:
            chunk = Chunk.read(stream)
            (declared_data,) = struct.unpack_from("<Q", body, 32 + len(chunk.compression.encode()))
            if declared_data != len(chunk.data):
                raise ChunkDamaged(f"chunk data length {declared_data} exceeds the record")
            inflated = inflate(chunk, offset, self.path)
            records = _chunk_columns(inflated) if self.fast else chunk_records(inflated)
            only = records[0] if len(records) == 1 and type(records[0]) is MessageBatch else None
            if only is not None and only.covers(len(inflated)):  # messages only
                only.chunks = [RawChunk(chunk.data, chunk.compression, chunk.uncompressed_crc, 0, len(inflated))]
            return records
        if opcode == OP_SCHEMA:
            return [Schema.read(stream)]
        if opcode == OP_CHANNEL:
            return [Channel.read(stream)]
        if opcode == OP_METADATA:
            meta = Metadata.read(stream)
            self.metadata[meta.name] = dict(meta.metadata)
        elif opcode == OP_HEADER:
            header = Header.read(stream)
            self.profile, self.library = header.profile, header.library
        return []

    def _cut_off(self, f, offset: int, opcode: int, length: int, remaining: int) -> Iterator[list]:
        """The end of a file cut inside a record: the messages of a cut-off last chunk, and why the scan stops."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        why = (
            f"record (opcode 0x{opcode:02x}) claims {length} bytes but only {remaining} remain (truncated or corrupted)"
        )
        if opcode == OP_CHUNK and remaining <= MAX_RECORD_BYTES:
            # the usual truncation: recover the messages of the cut-off last chunk
            recovered = 0
            try:
                chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(remaining))))
                records = chunk_records(inflate(chunk, offset, self.path, partial_of=length), partial=True)
            except TooManyRecords as exc:
                raise _too_many_records(exc.args[0], offset, self.path) from None
            except CONTENT_ERRORS:  # nothing more is readable
                records = []
            recovered = sum(type(r) is tuple for r in records)
            if records:
                yield records
            why += f"; recovered {recovered} messages from the cut-off chunk"
        self._stop(offset, why)

    def _file(self, records: list) -> Iterator:
        """File Schemas and Channels; yield the messages on known channels, in batches."""
        from mcap.records import Channel, Schema

        channels = self.channels
        batch: list = []
        for record in records:
            if type(record) is MessageBatch:  # a run of messages (nothing else comes between them)
                if batch:
                    self.messages += len(batch)
                    yield batch
                    batch = []
                if self._known_generation != self.generation:  # channel ids are uint16
                    self._known = np.zeros(65536, bool)
                    self._known[np.fromiter(channels, np.int64, len(channels))] = True
                    self._known_generation = self.generation
                known = self._known[record.channel]
                if not known.all():
                    self._unknown_channel += int(len(known) - known.sum())
                late = record.log_time < 0  # past int64 in the file (see _chunk_columns)
                if late.any():
                    self.late += int((late & known).sum())
                    known &= ~late
                if not known.all():
                    record = record.take(known)
                if len(record):
                    self.messages += len(record)
                    yield record
                continue
            if type(record) is tuple:
                if record[0] not in channels:
                    self._unknown_channel += 1
                elif record[1] >= 1 << 63:
                    self.late += 1
                else:
                    batch.append(record)
                continue
            if batch:  # the messages before this definition are read without it
                self.messages += len(batch)
                yield batch
                batch = []
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            self.generation += 1
        if batch:
            self.messages += len(batch)
            yield batch


@contextmanager
def memory_errors_named(scan: Scan):
    """Turn a MemoryError while ``scan``'s file is read into a LogError that says so (never
    file damage; what was read so far is named)."""
    try:
        yield
    except MemoryError:
        raise LogError(
            f"not enough memory to read it: {scan.messages} messages read, stopped in the records after them",
            scan.path,
        ) from None


def report_problems(problems: list[str], strict: bool, path: Path, report: list[str] | None) -> None:
    """Raise (``strict``), append to ``report``, or warn (:class:`LogWarning`) about ``problems``."""
    if not problems:
        return
    if strict:
        raise LogError(problems[-1] if len(problems) == 1 else "; ".join(problems), path)
    if report is not None:
        report.extend(problems)
    else:
        for problem in problems:
            warnings.warn(f"{path}: {problem}", LogWarning, stacklevel=3)


_SUMMARY_READ_LIMIT = 64 << 20  # bytes of summary read for the message-count hint


def summary_message_counts(path: Path) -> dict[str, int]:
    """Messages per topic as the file's summary section states them, or {} (no summary, or
    one that cannot be read). Only a hint, never checked against the data: read_log sizes
    its arrays with it and copes with any other count.
    """
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Footer, Statistics, SummaryOffset
    from mcap.stream_reader import StreamReader

    def records(data: bytes) -> list:
        out, reader = [], StreamReader(io.BytesIO(data), skip_magic=True, record_size_limit=len(data)).records
        try:
            for record in reader:
                out.append(record)
        except EndOfFile:  # the group's end: the stream reader expects a footer after it
            pass
        return out

    try:
        with open(path, "rb") as f:
            end = f.seek(0, io.SEEK_END)
            tail = 1 + 8 + 8 + 8 + 4 + len(MAGIC)  # footer record + magic
            if end < 2 * len(MAGIC) + tail:
                return {}
            f.seek(end - tail)
            raw = f.read(tail)
            if raw[-len(MAGIC) :] != MAGIC:
                return {}
            footer = (records(raw[: -len(MAGIC)]) or [None])[0]
            footer_at = end - tail
            if not isinstance(footer, Footer) or not 0 < footer.summary_start < footer_at:
                return {}

            def read(start: int, stop: int) -> bytes:
                if not (footer.summary_start <= start <= stop <= footer_at) or stop - start > _SUMMARY_READ_LIMIT:
                    raise ValueError("summary group out of bounds")
                f.seek(start)
                return f.read(stop - start)

            groups = [(footer.summary_start, footer.summary_offset_start or footer_at)]
            if footer.summary_offset_start:
                offsets = [
                    r for r in records(read(footer.summary_offset_start, footer_at)) if isinstance(r, SummaryOffset)
                ]
                wanted = [o for o in offsets if o.group_opcode in (0x04, 0x0B)]  # channels, statistics
                if len(wanted) == 2:
                    groups = [(o.group_start, o.group_start + o.group_length) for o in wanted]
            topics, stats = {}, None
            for start, stop in groups:
                for r in records(read(start, stop)):
                    if isinstance(r, Channel):
                        topics[r.id] = r.topic
                    elif isinstance(r, Statistics):
                        stats = r
    except Exception:  # noqa: BLE001 - a damaged summary is no hint, not an error
        return {}
    counts: dict[str, int] = {}
    for channel_id, n in stats.channel_message_counts.items() if stats else ():
        if channel_id in topics:
            counts[topics[channel_id]] = counts.get(topics[channel_id], 0) + int(n)
    return counts
