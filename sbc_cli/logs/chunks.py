"""Bounded decompression of an MCAP chunk: every size it declares checked before it is allocated.

A chunk's declared decompressed size is checked against :data:`MAX_CHUNK_BYTES` and
:data:`MAX_CHUNK_RATIO` before anything is decompressed; decompression is streamed in pieces
and bounded by the declared size (a zstd frame header may claim any content size); a chunk
declared above ``_WALK_ABOVE_BYTES`` has its records counted while it decompresses, so that
one of millions of empty records is refused after :data:`MAX_CHUNK_RECORDS` of them rather
than after a gigabyte. :mod:`.scan` uses it for every chunk.
"""

from __future__ import annotations

import io
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import LogError

__all__ = [
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "MAX_CHUNK_RECORDS",
    "MAX_RATIO_FLOOR_BYTES",
    "ChunkDamaged",
    "TooManyRecords",
    "inflate",
]

# A chunk may not declare more than this decompressed size: the default mcap writer makes
# 1 MiB chunks, so anything near this is either a crafted file or not a flight log.
MAX_CHUNK_BYTES = 1 << 30
# ... nor expand more than this many times its compressed size (zstd on JSON gives ~10-50x);
# below MAX_RATIO_FLOOR_BYTES the ratio is not checked, since tiny chunks can compress oddly.
MAX_CHUNK_RATIO = 1000
MAX_RATIO_FLOOR_BYTES = 1 << 20
# ... nor hold more records than this: their arrays take about 120 bytes a record, a record can
# be 9 bytes, and a 1 MiB chunk of the smallest messages (31 bytes) holds 33,825
MAX_CHUNK_RECORDS = 1 << 22


class ChunkDamaged(Exception):
    """A chunk cannot be decompressed or parsed; the records after it may still be."""


class TooManyRecords(Exception):
    """A chunk holds more than MAX_CHUNK_RECORDS records (the scan words the error)."""


_PIECE_BYTES = 1 << 20  # decompressed per call: asking for the whole chunk at once allocates it up front
# chunks declared larger than this are walked record by record while they decompress, so that a
# chunk of millions of tiny records is refused after MAX_CHUNK_RECORDS of them (38 MiB), not 1 GiB
_WALK_ABOVE_BYTES = 64 << 20


def _zstd_pieces(packed: bytes, budget: int) -> Iterator[bytes]:
    import zstandard

    # stream_reader, not decompress(): decompress() allocates whatever content size
    # the zstd frame header claims, which a crafted file can set to anything
    with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(packed), read_across_frames=True) as reader:
        while budget > 0:
            piece = reader.read(min(_PIECE_BYTES, budget))
            if not piece:
                return
            budget -= len(piece)
            yield piece


def _lz4_pieces(packed: bytes, budget: int) -> Iterator[bytes]:
    import lz4.frame

    d = lz4.frame.LZ4FrameDecompressor()
    piece = d.decompress(packed, max_length=min(_PIECE_BYTES, budget))
    while True:
        budget -= len(piece)
        if piece:
            yield piece
        if d.eof or d.needs_input or budget <= 0:  # the frame's end, the input's end (cut off), enough
            return
        piece = d.decompress(b"", max_length=min(_PIECE_BYTES, budget))


def _collect(pieces: Iterator[bytes], walk: bool) -> bytes:
    """The pieces joined; with ``walk``, their records counted as they come (TooManyRecords
    past MAX_CHUNK_RECORDS, ChunkDamaged at a message record shorter than its fields)."""
    if not walk:
        return b"".join(pieces)
    from ._record_kernels import SCAN_SHORT_MESSAGE, count_records

    buf, pos, count = bytearray(), 0, 0
    for piece in pieces:
        buf += piece
        view = np.frombuffer(buf, np.uint8)[pos:]
        n, code, stop = count_records(view)
        del view  # buf cannot grow while a view of it exists
        count, pos = count + int(n), pos + int(stop)
        if count > MAX_CHUNK_RECORDS:
            raise TooManyRecords(count)
        if code == SCAN_SHORT_MESSAGE:
            raise ChunkDamaged(f"message record at byte {pos} of the chunk is shorter than its fields")
    return bytes(buf)


def inflate(chunk, offset: int, path: Path, partial_of: int | None = None) -> bytes:
    """Decompress a chunk's records, refusing absurd declared sizes before allocating.

    ``partial_of`` is the record length of a chunk cut off by truncation: then whatever
    prefix of the records decompresses is returned, without the size and CRC checks.
    """
    partial = partial_of is not None
    declared = chunk.uncompressed_size
    packed = partial_of if partial else len(chunk.data)
    if declared > MAX_CHUNK_BYTES or (declared > MAX_RATIO_FLOOR_BYTES and declared > MAX_CHUNK_RATIO * max(packed, 1)):
        raise LogError(
            f"chunk at byte offset {offset} declares {declared} bytes decompressed from "
            f"{packed} (limit {MAX_CHUNK_BYTES} bytes, {MAX_CHUNK_RATIO}x); refusing to "
            "decompress (corrupted file or decompression bomb)",
            path,
        )
    try:
        data = _decompress(chunk, declared, partial)
    except MemoryError:
        raise LogError(
            f"chunk at byte offset {offset} declares {declared} bytes decompressed; not enough memory to decompress it",
            path,
        ) from None
    if partial:
        return data[:declared]
    if len(data) != declared:
        raise ChunkDamaged(
            f"decompressed to {len(data)}{'+' if len(data) > declared else ''} bytes, declared {declared}"
        )
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ChunkDamaged("CRC mismatch")
    return data


def _decompress(chunk, declared: int, partial: bool) -> bytes:
    """The chunk's records, at most ``declared + 1`` bytes of them (ChunkDamaged: not
    decompressible; with ``partial``, what came out before the damage)."""
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "zstd":
        import zstandard

        pieces, damage = _zstd_pieces(chunk.data, declared + 1), zstandard.ZstdError
    elif chunk.compression == "lz4":
        pieces, damage = _lz4_pieces(chunk.data, declared + 1), RuntimeError  # what lz4.frame raises
    else:
        raise ChunkDamaged(f"unsupported compression {chunk.compression!r}")
    got: list[bytes] = []

    def keep() -> Iterator[bytes]:  # the pieces, and what came before damage
        for piece in pieces:
            got.append(piece)
            yield piece

    walk = declared > _WALK_ABOVE_BYTES
    try:
        return _collect(keep() if partial else pieces, walk)
    except damage as exc:
        if partial:  # a cut-off stream: keep what came out before the cut
            return b"".join(got)
        raise ChunkDamaged(f"{chunk.compression}: {exc}") from exc
