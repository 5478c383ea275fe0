"""Compressed rosbag2 bags, as ``ros2 bag record --compression-mode file|message --compression-format zstd``
writes them.

rosbag2 (``rosbag2_compression``'s SequentialCompressionWriter with the zstd plugin, the only
compression plugin it ships) records the compression in metadata.yaml: ``compression_format``
(``zstd``) and ``compression_mode`` (``FILE``, ``MESSAGE``, or ``NONE`` / empty; read
case-insensitively, as rosbag2 does), fields of every metadata version since 3 (Humble's 5,
Iron's and Jazzy's 8 and 9 alike):

- FILE: each storage file is compressed whole once it is closed (at each split and at the
  end) into ``<file>.zstd`` (``bag_0.mcap.zstd``, ``bag_0.db3.zstd``: a zstd stream, whose
  frame header need not give the decompressed size), and relative_file_paths names the
  compressed files. :func:`decompressed_copy` decompresses one, streaming, into a private
  temporary folder (:mod:`tempfile`: ``$TMPDIR``, else the system's), where it is read as a
  plain file and removed after it, whatever happens (an error, Ctrl-C; at the latest when
  the process exits).
- MESSAGE: the storage file is plain; the serialized bytes of each message are one zstd frame
  (which declares its decompressed size). :class:`MessageDecompressing` wraps the scan of such
  a file and decompresses each payload before anything reads it.

The limits are those of an MCAP chunk (:mod:`.chunks`), applied to a file: a storage file may
not decompress to more than :data:`MAX_DECOMPRESSION_RATIO` times its compressed size (with a
floor of ``MAX_RATIO_FLOOR_BYTES``, 1 MiB), nor to more than :data:`MAX_DECOMPRESSED_FILE_BYTES`;
decompression stops when the temporary folder has less than :data:`MIN_FREE_DISK_BYTES` free (a
tenth of its filesystem when that is less, :func:`free_space_reserve`).
In MESSAGE mode a message may not declare more than ``MAX_CHUNK_BYTES`` (the bound of one record)
nor more than the ratio times its compressed size, and the messages of a file together are
bounded as the file would be. Breaking a limit, a frame that is not zstd, damaged or cut off, a
truncated file: a one-line :class:`LogError` naming the file.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import LogError
from .chunks import MAX_CHUNK_BYTES, MAX_CHUNK_RATIO, MAX_RATIO_FLOOR_BYTES
from .scan import MERGE_BYTES, MessageBatch, message_batch

__all__ = [
    "COMPRESSION_FORMATS",
    "MAX_DECOMPRESSED_FILE_BYTES",
    "MAX_DECOMPRESSION_RATIO",
    "MIN_FREE_DISK_BYTES",
    "ZSTD_MAGIC",
    "MessageDecompressing",
    "compression_mode",
    "decompressed_copy",
    "decompressed_head",
    "decompressed_limit",
    "free_space_reserve",
    "is_zstd",
    "plain_name",
]

#: The first bytes of a zstd frame (RFC 8878).
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
#: What compression_format may be: rosbag2's only compression plugin is zstd (``--compression-format zstd``).
COMPRESSION_FORMATS = ("zstd",)
#: A file (or the messages of one) may not decompress to more than this many times its size (a chunk's bound).
MAX_DECOMPRESSION_RATIO = MAX_CHUNK_RATIO
#: ... nor to more than this: 64 chunks of the largest size read, far beyond a split file
#: (``ros2 bag record --max-bag-size``) of any recording a replay reads.
MAX_DECOMPRESSED_FILE_BYTES = 64 * MAX_CHUNK_BYTES
#: Decompression of a file stops when its temporary folder has less than this free (or a tenth of
#: its filesystem, if that is less: a container's small /tmp still reads a small bag).
MIN_FREE_DISK_BYTES = 1 << 30
_PIECE_BYTES = 1 << 20  # decompressed per read: bounded, whatever the frame header claims
_DISK_CHECK_BYTES = 64 << 20  # the free space is checked every this many bytes written
_SUFFIXES = (".zstd", ".zst")  # rosbag2's (".<compression_format>"), the zstd tool's


def free_space_reserve(total_bytes: int) -> int:
    """What decompression leaves free on a filesystem of ``total_bytes``: min(MIN_FREE_DISK_BYTES, total / 10)."""
    return min(MIN_FREE_DISK_BYTES, total_bytes // 10)


def _zstd():
    """The standard library's zstd (Python 3.14), else its backport: bounded reads, truncation as EOFError."""
    if sys.version_info >= (3, 14):
        from compression import zstd
    else:
        from backports import zstd
    return zstd


def compression_mode(info: dict, meta: Path) -> str:
    """The compression of a bag from its metadata (``rosbag2_bagfile_information``): ``""`` (none),
    ``"file"`` or ``"message"``; LogError naming ``meta`` for a mode or a format that is not read."""
    fmt, mode = info.get("compression_format") or "", info.get("compression_mode") or ""
    if not isinstance(fmt, str) or not isinstance(mode, str):
        raise LogError("compression_format and compression_mode must be strings", meta)
    mode = mode.strip().lower()
    if mode in ("", "none"):
        return ""
    if mode not in ("file", "message"):
        raise LogError(f"compression_mode {mode.upper()!r} is not read (expected FILE, MESSAGE or NONE)", meta)
    if fmt.strip().lower() not in COMPRESSION_FORMATS:
        raise LogError(
            f"compression_format {fmt!r} is not read: rosbag2 compresses with 'zstd' (its only compression plugin); "
            "decompress the bag first (ros2 bag convert)",
            meta,
        )
    return mode


def decompressed_limit(compressed_bytes: int) -> int:
    """min(MAX_DECOMPRESSED_FILE_BYTES, max(MAX_RATIO_FLOOR_BYTES, MAX_DECOMPRESSION_RATIO * compressed_bytes))."""
    return min(MAX_DECOMPRESSED_FILE_BYTES, max(MAX_RATIO_FLOOR_BYTES, MAX_DECOMPRESSION_RATIO * compressed_bytes))


def is_zstd(path: Path) -> bool:
    """The file starts with a zstd frame (False: it cannot be opened, or it is a plain file)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(ZSTD_MAGIC)) == ZSTD_MAGIC
    except OSError:
        return False


def plain_name(path: Path) -> str:
    """The name of ``path`` without its compression suffix (``bag_0.mcap.zstd`` -> ``bag_0.mcap``)."""
    name = path.name
    for suffix in _SUFFIXES:
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def decompressed_head(path: Path, size: int) -> bytes:
    """The first ``size`` bytes ``path`` decompresses to (b"": not a zstd file, or damaged)."""
    zstd = _zstd()
    try:
        with open(path, "rb") as f, zstd.ZstdFile(f) as reader:
            return reader.read(size)
    except (OSError, EOFError, zstd.ZstdError):
        return b""


@contextmanager
def decompressed_copy(path: Path) -> Iterator[Path]:
    """A decompressed copy of the zstd file ``path``, in a private temporary folder removed on leaving.

    Raises
    ------
    LogError
        ``path`` cannot be read, is not zstd, is damaged or cut off, decompresses to more than
        :func:`decompressed_limit` of its size, or the temporary folder runs out of space.
    """
    try:
        folder = tempfile.TemporaryDirectory(prefix="sbc-bag-")
    except OSError as exc:
        raise LogError(
            f"cannot make a temporary folder to decompress it in: {exc.strerror or exc} (TMPDIR chooses another)", path
        ) from None
    try:
        out = Path(folder.name) / plain_name(path)
        _decompress(path, out)
        yield out
    finally:
        folder.cleanup()


def _decompress(path: Path, out: Path) -> None:
    from ..interrupts import check

    zstd = _zstd()
    try:
        size = path.stat().st_size
        src = open(path, "rb")
    except OSError as exc:
        raise LogError(f"cannot open: {exc.strerror or exc}", path) from exc
    limit = decompressed_limit(size)
    written, checked_at = 0, 0
    try:
        dst = open(out, "wb")
    except OSError as exc:
        src.close()
        raise LogError(f"cannot decompress it into {out.parent}: {exc.strerror or exc}", path) from None
    with src, dst, zstd.ZstdFile(src) as reader:
        while True:
            try:
                piece = reader.read(_PIECE_BYTES)
            except EOFError:
                raise LogError(
                    f"the zstd stream ends early, after {written} bytes decompressed (a truncated file)", path
                ) from None
            except zstd.ZstdError as exc:
                raise LogError(f"not a valid zstd file, after {written} bytes decompressed: {exc}", path) from None
            except OSError as exc:
                raise LogError(f"cannot read: {exc.strerror or exc}", path) from exc
            if not piece:
                return
            written += len(piece)
            if written > limit:
                raise LogError(
                    f"decompresses to more than {limit} bytes ({MAX_DECOMPRESSION_RATIO}x its {size} bytes, at most "
                    f"{MAX_DECOMPRESSED_FILE_BYTES}); refusing to decompress it further (a decompression bomb, "
                    "or not a rosbag2 file)",
                    path,
                )
            try:
                if written - checked_at >= _DISK_CHECK_BYTES or not checked_at:
                    checked_at = written
                    usage = shutil.disk_usage(out.parent)
                    reserve = free_space_reserve(usage.total)
                    if usage.free - len(piece) < reserve:
                        raise OSError(28, f"less than {reserve >> 20} MiB free")
                dst.write(piece)
            except OSError as exc:
                raise LogError(
                    f"cannot decompress it into {out.parent} after {written - len(piece)} bytes: "
                    f"{exc.strerror or exc} (TMPDIR chooses another folder)",
                    path,
                ) from None
            check()


class MessageDecompressing:
    """The scan of a MESSAGE-mode storage file (:class:`.scan.Scan` or :class:`.bag.Sqlite3Scan`), each
    message's payload decompressed (zstd), with the interface of the scan it wraps.

    Batches of messages are rebuilt from the decompressed payloads (and cut at ``MERGE_BYTES`` of
    them); every other attribute is the scan's. A payload that is not one whole zstd frame, or
    breaks a limit (see the module), is a LogError naming the file, the message and its topic.
    """

    def __init__(self, scan):
        self._scan = scan
        try:
            size = Path(scan.path).stat().st_size
        except OSError:
            size = 0
        self._file_limit = decompressed_limit(size)
        self._budget = self._file_limit  # what the file's messages may still decompress to
        self._index = 0  # messages decompressed so far

    def __getattr__(self, name: str):
        return getattr(self._scan, name)

    def batches(self) -> Iterator[MessageBatch | list[tuple]]:
        import zstandard

        dctx = zstandard.ZstdDecompressor()  # one context for the file (zstandard's decompress is ~1 us)
        for batch in self._scan.batches():
            if type(batch) is MessageBatch:
                yield from self._columns(batch, dctx)
            else:  # the reference path: message by message
                yield [(c, t, self._payload(dctx, data, c, t), p, s) for c, t, data, p, s in batch]

    def _columns(self, batch: MessageBatch, dctx) -> Iterator[MessageBatch]:
        """The batch rebuilt from its decompressed payloads, in runs of MERGE_BYTES of them.

        The sizes the frames declare and span are checked for the whole batch at once (each one
        whole frame, within its limits and the file's); a batch that fails any check is
        decompressed message by message by :meth:`_payload`, which words the error.
        """
        import zstandard

        payloads = batch.payloads()
        lengths = batch.end - batch.start
        zstd = _zstd()
        try:
            declared = np.array([zstandard.frame_content_size(x) for x in payloads], np.int64)
            spans = np.array([zstd.get_frame_size(x) for x in payloads], np.int64)
        except (zstandard.ZstdError, zstd.ZstdError):
            declared = spans = None
        limits = np.minimum(MAX_CHUNK_BYTES, np.maximum(MAX_RATIO_FLOOR_BYTES, MAX_DECOMPRESSION_RATIO * lengths))
        checked = (
            declared is not None
            and bool((spans == lengths).all() and (declared >= 0).all() and (declared <= limits).all())
            and int(declared.sum()) <= self._budget
        )
        channels, times = batch.channel.tolist(), batch.log_time.tolist()
        if checked:
            sizes, parts = declared, None
        else:
            parts = [self._payload(dctx, x, c, t) for x, c, t in zip(payloads, channels, times)]
            sizes = np.fromiter(map(len, parts), np.int64, len(parts))
        ends = np.cumsum(sizes)
        lo = 0
        while lo < len(batch):  # runs: each ends at the first message that brings it to MERGE_BYTES
            base = int(ends[lo - 1]) if lo else 0
            hi = min(int(np.searchsorted(ends, base + MERGE_BYTES)) + 1, len(batch))
            run_sizes = sizes[lo:hi]
            if parts is None:
                try:  # a frame decompresses to exactly the size it declares, or zstd raises
                    run = [dctx.decompress(x) for x in payloads[lo:hi]]
                except zstandard.ZstdError:  # a damaged frame of the right sizes: _payload words the error
                    run, run_sizes = (
                        [self._payload(dctx, *m) for m in zip(payloads[lo:hi], channels[lo:hi], times[lo:hi])],
                        None,
                    )
                else:
                    self._budget -= int(ends[hi - 1]) - base
                    self._index += hi - lo
            else:
                run = parts[lo:hi]
            sl = slice(lo, hi)
            yield message_batch(
                batch.channel[sl], batch.log_time[sl], batch.publish_time[sl], batch.sequence[sl], run, run_sizes
            )
            lo = hi

    def _payload(self, dctx, data: bytes, channel_id: int, log_time: int) -> bytes:
        """The decompressed bytes of one message (a zstd frame)."""
        import zstandard

        limit = min(MAX_CHUNK_BYTES, max(MAX_RATIO_FLOOR_BYTES, MAX_DECOMPRESSION_RATIO * len(data)), self._budget)
        try:
            declared = zstandard.frame_content_size(data)
            if declared > limit:
                raise _Refused(f"declares {declared} bytes decompressed from {len(data)}")
            if declared < 0:  # a frame without its size (rosbag2 writes it): bounded by the limit
                out = dctx.decompress(data, max_output_size=limit)
            else:
                frame = dctx.decompressobj()
                out = frame.decompress(data)
                if not frame.eof:
                    raise zstandard.ZstdError("the frame is cut off")
                if frame.unused_data:
                    raise zstandard.ZstdError(f"{len(frame.unused_data)} bytes after the frame")
        except zstandard.ZstdError as exc:
            raise LogError(
                f"{self._which(channel_id, log_time)} is not a valid zstd frame ({exc})", self.path
            ) from None
        except _Refused as exc:
            raise LogError(
                f"{self._which(channel_id, log_time)} {exc} (limit {limit} bytes: {MAX_DECOMPRESSION_RATIO}x its size, "
                f"at most {MAX_CHUNK_BYTES} a message and {self._file_limit} the messages of the file together); "
                "refusing to decompress it (a decompression bomb, or not a message-compressed bag)",
                self.path,
            ) from None
        self._budget -= len(out)
        self._index += 1
        return out

    def _which(self, channel_id: int, log_time: int) -> str:
        channel = self._scan.channels.get(channel_id)
        topic = f" on {channel.topic}" if channel is not None else ""
        return f"message {self._index}{topic} (log time {log_time} ns)"


class _Refused(Exception):
    """A message breaks a limit (the wrapper words the error)."""
