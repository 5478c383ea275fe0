"""What a user may give as a log: a rosbag2 folder, its ``metadata.yaml``, one ``.mcap`` or one ``.db3``
(or one ``.mcap.zstd`` / ``.db3.zstd``).

:func:`resolve_log` turns the path into a :class:`LogSource`: the storage files to read, in
order, as ONE log (a split bag ``x_0.mcap``, ``x_1.mcap``, ... continues from file to file).
:func:`open_scan` opens one of them with the scan API of :mod:`.scan`: an MCAP file as a
:class:`.scan.Scan`, a sqlite3 file (the ROS 2 default storage before Iron) as a
:class:`Sqlite3Scan`, which reads it with ``rosbags`` and yields the same message tuples, with
MCAP-like schema and channel records (the CDR payloads and the ros2msg definition of each type),
so that the reader, the copier and ``inspect_log`` read both storages the same way.

A folder without ``metadata.yaml`` is read when its files are one log without it: a single
``.mcap`` / ``.db3``, or the files of one split bag (``<name>_<n>.<ext>``, all with one name),
in the order of ``n``; anything else is refused (``ros2 bag reindex`` writes a metadata.yaml).

A compressed bag (``ros2 bag record --compression-mode file|message``, see :mod:`.compression`)
is read as its uncompressed twin: in FILE mode each ``.zstd`` storage file is decompressed into a
private temporary file while it is read (:func:`scans`), in MESSAGE mode each payload as it is
scanned. A ``.mcap.zstd`` / ``.db3.zstd`` given alone is a FILE-mode file; a ``.mcap`` / ``.db3``
given alone is message-compressed when the metadata.yaml beside it lists it and says so.

Everything here is untrusted: ``metadata.yaml`` is size-limited and parsed with
``yaml.safe_load``; the files it lists must be inside the folder (no ``..``, no absolute path)
and exist; a file that cannot be read is a one-line :class:`LogError` naming it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Any, NamedTuple

import numpy as np

from ..errors import LogError
from .compression import (
    ZSTD_MAGIC,
    MessageDecompressing,
    compression_mode,
    decompressed_copy,
    decompressed_head,
    is_zstd,
    plain_name,
)
from .scan import MAX_CHUNK_BYTES, MERGE_BYTES, MessageBatch, message_batch
from .types import ChannelInfo

__all__ = [
    "MAX_BAG_FILES",
    "MAX_MESSAGE_BYTES",
    "MAX_METADATA_BYTES",
    "LogSource",
    "log_files",
    "log_name",
    "Sqlite3Scan",
    "open_scan",
    "resolve_log",
]

#: A metadata.yaml larger than this is not a rosbag2 metadata file (a real one is a few kB per topic).
MAX_METADATA_BYTES = 8 << 20
#: Storage files of one bag (rosbag2 splits at a size or a duration: thousands is already absurd).
MAX_BAG_FILES = 10_000
_SQLITE_MAGIC = b"SQLite format 3\x00"
_LZ4_MAGIC = b"\x04\x22\x4d\x18"  # an lz4 frame
_MESSAGE_MODE = re.compile(rb"compression_mode[\"']?\s*:\s*[\"']?message\b", re.IGNORECASE)
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_SPLIT_NAME = re.compile(r"^(?P<stem>.*)_(?P<index>[0-9]{1,9})$")
# messages per batch of a sqlite3 file (and at most MERGE_BYTES of them, as a Scan's batches)
_SQLITE_BATCH = 65536
#: A message of a sqlite3 file larger than this is skipped (the bound of an MCAP chunk).
MAX_MESSAGE_BYTES = MAX_CHUNK_BYTES
# typestores of the distributions a rosbag2 metadata.yaml names (``ros_distro``, Iron and later)
_DISTROS = ("foxy", "galactic", "humble", "iron", "jazzy", "kilted")


class LogSource(NamedTuple):
    """The storage files of one log, in reading order.

    Attributes
    ----------
    path : Path
        What was given (a folder, a metadata.yaml or a file).
    files : tuple of Path
        The storage files, read in this order as one log.
    storage : str
        ``"mcap"`` or ``"sqlite3"``.
    bag : dict or None
        ``rosbag2_bagfile_information`` of the metadata.yaml (None: none was read).
    compression : str
        ``""`` (none), ``"file"`` (files that are zstd are decompressed to be read) or ``"message"``
        (each payload is a zstd frame).
    """

    path: Path
    files: tuple[Path, ...]
    storage: str
    bag: dict | None = None
    compression: str = ""

    def label(self, file: Path) -> str:
        """How a message names ``file`` of this log: its name when the log has several files, else ''."""
        return file.name if len(self.files) > 1 else ""


def _single_file(path: Path) -> LogSource:
    """One storage file: ``"sqlite3"`` for a SQLite file (.db3, or its magic bytes), else ``"mcap"`` (the
    scan checks the magic); a zstd file (FILE mode) by what it decompresses to, else by its name."""
    name = path.name.lower()
    try:
        with open(path, "rb") as f:
            head = f.read(len(_SQLITE_MAGIC))
    except OSError as exc:
        raise LogError(f"cannot open: {exc.strerror or exc}", path) from exc
    if head.startswith(_LZ4_MAGIC) or name.endswith(".lz4"):
        raise LogError(
            "an lz4-compressed file is not read (rosbag2 compresses with zstd): decompress it (lz4 -d)", path
        )
    if head.startswith(ZSTD_MAGIC) or plain_name(path) != path.name:
        inner = decompressed_head(path, len(_SQLITE_MAGIC))
        sqlite = inner == _SQLITE_MAGIC or (not inner and plain_name(path).lower().endswith(".db3"))
        return LogSource(path, (path,), "sqlite3" if sqlite else "mcap", compression="file")
    storage = "sqlite3" if name.endswith(".db3") or head == _SQLITE_MAGIC else "mcap"
    return LogSource(path, (path,), storage, compression=_compression_beside(path))


def _compression_beside(path: Path) -> str:
    """``"message"`` when the metadata.yaml beside a storage file lists it and says MESSAGE (its
    payloads are zstd frames), else ``""``; a metadata.yaml that cannot be read says nothing."""
    meta = path.parent / "metadata.yaml"
    try:
        with open(meta, "rb") as f:
            raw = f.read(MAX_METADATA_BYTES + 1)
    except OSError:
        return ""
    if not _MESSAGE_MODE.search(raw):  # the usual case, decided without parsing the YAML (4 ms)
        return ""
    try:
        info = _load_metadata(meta)
    except LogError:
        return ""
    rel = info.get("relative_file_paths")
    names = (
        {PurePosixPath(p.replace("\\", "/")).name for p in rel if isinstance(p, str)} if isinstance(rel, list) else ()
    )
    mode = info.get("compression_mode")
    if path.name not in names or not isinstance(mode, str) or mode.strip().lower() != "message":
        return ""  # a FILE-mode bag's file given alone is one decompressed by hand
    return compression_mode(info, meta)  # its format checked


def resolve_log(path: str | Path) -> LogSource:
    """The storage files of the log at ``path`` (a rosbag2 folder, a metadata.yaml, a .mcap or a .db3).

    Raises
    ------
    LogError
        The path does not exist; a metadata.yaml that is too large, not YAML, not rosbag2's,
        of another storage or compressed, or that lists a file outside the folder, twice, or
        missing; a folder with neither metadata.yaml nor one log's files.
    """
    path = Path(path)
    if path.is_dir():
        meta = path / "metadata.yaml"
        if meta.is_file():
            return _from_metadata(path, meta)
        return _from_folder(path)
    name = path.name.lower()
    if name.endswith((".yaml", ".yml")) and path.is_file():
        return _from_metadata(path, path)
    if not path.exists():
        raise LogError("cannot open: No such file or directory", path)
    return _single_file(path)


def _from_folder(folder: Path) -> LogSource:
    try:
        entries = sorted(p for p in folder.iterdir() if p.is_file())
    except OSError as exc:
        raise LogError(f"cannot list the folder: {exc.strerror or exc}", folder) from exc
    found = {
        (s, zstd): [p for p in entries if p.name.lower().endswith(suffix + zstd) and len(p.name) > len(suffix + zstd)]
        for s, suffix in _SUFFIX.items()
        for zstd in ("", ".zstd")
    }
    kinds = [k for k, files in found.items() if files]
    if not kinds:
        raise LogError("not a rosbag2 folder: no metadata.yaml and no .mcap or .db3 file in it", folder)
    if len(kinds) > 1:
        names = " and ".join(f"{_SUFFIX[s]}{z}" for s, z in kinds)
        raise LogError(f"no metadata.yaml, and both {names} files: give one file or a metadata.yaml", folder)
    storage, zstd = kinds[0]
    files = found[storage, zstd]
    compression = "file" if zstd else ""
    if len(files) == 1:
        return LogSource(folder, (files[0],), storage, compression=compression)
    # the files of one split bag: <stem>_<n>.<ext>, one stem, read in the order of n
    matches = [_SPLIT_NAME.match(p.name[: -len(_SUFFIX[storage] + zstd)]) for p in files]
    stems = {m["stem"] for m in matches if m is not None}
    indexes = [int(m["index"]) for m in matches if m is not None]
    if None in matches or len(stems) != 1 or len(set(indexes)) != len(files):
        names = ", ".join(p.name for p in files[:4]) + (", ..." if len(files) > 4 else "")
        ext = _SUFFIX[storage] + zstd
        raise LogError(
            f"no metadata.yaml, and {len(files)} {ext} files ({names}) that are not the parts of one "
            f"split bag (<name>_0{ext}, <name>_1{ext}, ...): give one file, or write a "
            "metadata.yaml (ros2 bag reindex)",
            folder,
        )
    if len(files) > MAX_BAG_FILES:
        raise LogError(f"{len(files)} storage files (limit {MAX_BAG_FILES})", folder)
    ordered = tuple(p for _, p in sorted(zip(indexes, files)))
    return LogSource(folder, ordered, storage, compression=compression)


def _load_metadata(meta: Path) -> dict:
    import yaml

    try:
        with open(meta, "rb") as f:
            raw = f.read(MAX_METADATA_BYTES + 1)
    except OSError as exc:
        raise LogError(f"cannot open: {exc.strerror or exc}", meta) from exc
    if len(raw) > MAX_METADATA_BYTES:
        raise LogError(f"larger than {MAX_METADATA_BYTES} bytes: not a rosbag2 metadata file", meta)
    try:
        doc = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise LogError(f"not valid YAML{at}: {problem}", meta) from exc
    except (ValueError, RecursionError) as exc:  # undecodable bytes, absurd nesting
        raise LogError(f"not valid YAML: {type(exc).__name__}", meta) from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise LogError("not a rosbag2 metadata file (no rosbag2_bagfile_information mapping)", meta)
    return info


def _from_metadata(given: Path, meta: Path) -> LogSource:
    info = _load_metadata(meta)
    folder = meta.parent
    storage = info.get("storage_identifier")
    if storage not in _SUFFIX:
        raise LogError(
            f"storage_identifier {storage!r} is not read (expected 'mcap' or 'sqlite3'; ros2 bag convert changes it)",
            meta,
        )
    compression = compression_mode(info, meta)
    rel = info.get("relative_file_paths")
    if not isinstance(rel, list) or not rel or not all(isinstance(p, str) and p for p in rel):
        raise LogError("relative_file_paths must be a non-empty list of file names", meta)
    if len(rel) > MAX_BAG_FILES:
        raise LogError(f"relative_file_paths lists {len(rel)} files (limit {MAX_BAG_FILES})", meta)
    root = folder.resolve()
    files: list[Path] = []
    for name in rel:
        files.append(_bag_file(root, folder, name, storage, meta, compression))
    if len(set(files)) != len(files):
        raise LogError("relative_file_paths lists a file twice", meta)
    return LogSource(given, tuple(files), storage, info, compression)


def _bag_file(root: Path, folder: Path, name: str, storage: str, meta: Path, compression: str = "") -> Path:
    """The file ``name`` of relative_file_paths, checked to be a file of the bag folder."""
    pure = PurePosixPath(name.replace("\\", "/"))
    if pure.is_absolute() or re.match(r"^[A-Za-z]:", name) or ".." in pure.parts or "\x00" in name:
        raise LogError(f"relative_file_paths lists {name!r}, outside the bag folder: refused", meta)
    candidates = [folder.joinpath(*pure.parts)]
    if len(pure.parts) == 2 and pure.parts[0] == folder.name:
        # older rosbag2 wrote the paths relative to the folder's parent (<bag>/<bag>_0.db3)
        candidates.append(folder / pure.parts[1])
    for path in candidates:
        if path.is_file():
            resolved = path.resolve()
            if resolved != root and root not in resolved.parents:  # a link out of the folder
                raise LogError(f"relative_file_paths lists {name!r}, which leads outside the bag folder: refused", meta)
            # FILE mode: <file>.zstd (or a file rosbag2 left uncompressed)
            plain = plain_name(path) if compression == "file" else path.name
            if not plain.lower().endswith(_SUFFIX[storage]) or len(plain) == len(_SUFFIX[storage]):
                what = f"{_SUFFIX[storage]} or {_SUFFIX[storage]}.zstd" if compression == "file" else _SUFFIX[storage]
                raise LogError(f"relative_file_paths lists {name!r}, not a {what} file ({storage})", meta)
            return path
    raise LogError(f"relative_file_paths lists {name!r}, which is missing from the bag folder", meta)


def log_files(path: str | Path) -> tuple[Path, ...]:
    """The storage files of the log at ``path`` when it is a bag (a folder or a metadata.yaml), else ()
    (for checks made before any work: an output must not be one of them); a bag that cannot be
    resolved gives () here and its error when it is read."""
    path = Path(path)
    if not (path.is_dir() or path.name.lower().endswith((".yaml", ".yml"))):
        return ()
    try:
        return resolve_log(path).files
    except LogError:
        return ()


def log_name(path: str | Path) -> str:
    """What outputs named after a log start with: a bag's folder name, else the file's stem (without
    a compression suffix: ``x.mcap.zstd`` -> ``x``)."""
    path = Path(path)
    if path.is_dir():
        return path.resolve().name
    if path.name.lower() in ("metadata.yaml", "metadata.yml"):
        return path.resolve().parent.name
    return Path(plain_name(path)).stem


def open_scan(file: Path, storage: str, *, fast: bool = True, bag: dict | None = None, data_path: Path | None = None):
    """A scan of one storage file: :class:`.scan.Scan` (MCAP) or :class:`Sqlite3Scan` (``data_path``:
    the bytes read, a decompressed copy of ``file``, which the errors name)."""
    if storage == "sqlite3":
        return Sqlite3Scan(file, bag=bag, fast=fast, data_path=data_path)
    from .scan import Scan

    return Scan(file, fast=fast, data_path=data_path)


def scans(source: LogSource, *, fast: bool = True) -> Iterator[tuple[Path, Any]]:
    """(file, scan) of each storage file of ``source``, in order (each opened when reached).

    A compressed file (FILE mode) is read from a decompressed temporary copy, removed when the
    next file is reached or the iteration ends (or is abandoned); MESSAGE mode: the scan's
    payloads are decompressed (:class:`.compression.MessageDecompressing`).
    """
    for file in source.files:
        if source.compression == "file" and (is_zstd(file) or plain_name(file) != file.name):
            with decompressed_copy(file) as copy:
                yield file, open_scan(file, source.storage, fast=fast, bag=source.bag, data_path=copy)
        elif source.compression == "message":
            yield file, MessageDecompressing(open_scan(file, source.storage, fast=fast, bag=source.bag))
        else:
            yield file, open_scan(file, source.storage, fast=fast, bag=source.bag)


class _Record(NamedTuple):
    """The fields of ``mcap.records.Schema`` / ``Channel`` the scan users read."""

    id: int
    name: str = ""
    encoding: str = ""
    data: bytes = b""
    topic: str = ""
    message_encoding: str = ""
    schema_id: int = 0
    metadata: dict = {}


class Sqlite3Scan:
    """One pass over a rosbag2 sqlite3 file (read with ``rosbags``), with the interface of :class:`.scan.Scan`.

    Each topic of the file is a channel (its id the topic's row id) whose schema is the
    topic's type with its ros2msg definition: from the file (its ``message_definitions``
    table, Iron and later), else from ``rosbags``' type store of the distribution (Humble for
    older files); channel ids are 1, 2, ... in the order of the topics' rows. Messages come in
    ``timestamp`` order (what ``ros2 bag play`` plays), as :class:`.scan.MessageBatch` runs of
    MCAP message records; the publish time is the log time (the file keeps one time) and the
    sequence counts per channel. ``fast`` False: list batches of message tuples instead (the
    reference path, as :class:`.scan.Scan`'s).
    """

    def __init__(self, path: Path, *, bag: dict | None = None, fast: bool = True, data_path: Path | None = None):
        self.path = Path(path)
        self.data_path = self.path if data_path is None else Path(data_path)
        self.fast = fast
        self.size = 0
        self.profile = "ros2"
        self.library = "rosbag2 sqlite3"
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.messages = 0
        self.complete = False
        self.generation = 0
        self._bag = bag
        self._problems: list[str] = []
        self._stopped: str | None = None

    def warnings(self) -> list[str]:
        """What was not read and why."""
        return [*self._problems, *([self._stopped] if self._stopped else [])]

    def channel_info(self, channel_id: int) -> ChannelInfo:
        ch = self.channels[channel_id]
        schema = self.schemas.get(ch.schema_id)
        return ChannelInfo(
            channel_id=ch.id,
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_name=schema.name if schema else "",
            schema_encoding=schema.encoding if schema else "",
            schema_data=bytes(schema.data) if schema else b"",
            metadata=dict(ch.metadata),
        )

    def _open(self):
        from rosbags.rosbag2 import ReaderError
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

        try:
            self.size = self.data_path.stat().st_size
        except OSError as exc:
            raise LogError(f"cannot open: {exc.strerror or exc}", self.path) from exc
        reader = Sqlite3Reader(self.data_path)
        try:
            reader.open()
        except ReaderError as exc:
            why = str(exc).replace(str(self.data_path), "").replace("  ", " ").strip(" :")
            raise LogError(f"not a readable rosbag2 sqlite3 file ({why})", self.path) from exc
        except Exception as exc:  # noqa: BLE001 - a damaged file, whatever the driver raises
            why = str(exc).replace(str(self.data_path), str(self.path))  # never the temporary copy's name
            raise LogError(f"not a readable rosbag2 sqlite3 file ({type(exc).__name__}: {why})", self.path) from exc
        self.library = f"rosbag2 sqlite3 (schema {reader.schema})"
        qos = self._qos_of_topics()
        store = None
        schema_ids: dict[tuple, int] = {}
        if len(reader.connections) > 65535:
            reader.close()
            raise LogError(f"{len(reader.connections)} topics (MCAP channel ids are 16-bit)", self.path)
        ids = {}  # the file's topic row id -> the channel id (1, 2, ... in row order: 16-bit, as MCAP's)
        for conn in reader.connections:
            cid = ids[conn.id] = len(ids) + 1
            msgdef, encoding = conn.msgdef.data or "", ""
            if msgdef:
                encoding = "ros2idl" if conn.msgdef.format.name == "IDL" else "ros2msg"
            else:  # files before Iron keep no definitions: the type store's, if it knows the type
                store = store or _typestore(self._bag)
                try:
                    msgdef, _ = store.generate_msgdef(conn.msgtype, ros_version=2)
                    encoding = "ros2msg"
                except Exception:  # noqa: BLE001 - an unknown (custom) type
                    self._problems.append(
                        f"topic {conn.topic}: type {conn.msgtype} has no definition in the file and rosbags does not "
                        "know it: its messages are copied, not decoded"
                    )
            key = (conn.msgtype, encoding, msgdef)
            sid = schema_ids.get(key)
            if sid is None:
                sid = schema_ids[key] = len(schema_ids) + 1
                self.schemas[sid] = _Record(sid, conn.msgtype, encoding, msgdef.encode())
            meta = {"offered_qos_profiles": qos[conn.topic]} if conn.topic in qos else {}
            fmt = conn.ext.serialization_format if hasattr(conn.ext, "serialization_format") else "cdr"
            self.channels[cid] = _Record(cid, topic=conn.topic, message_encoding=fmt, schema_id=sid, metadata=meta)
        self.generation += 1
        return reader, ids

    def _qos_of_topics(self) -> dict[str, str]:
        """topic -> offered_qos_profiles (YAML text, as rosbag2's mcap channels keep it) from the
        metadata.yaml, where it gives them."""
        out: dict[str, str] = {}
        entries = (self._bag or {}).get("topics_with_message_count")
        for entry in entries if isinstance(entries, list) else ():
            meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
            if isinstance(meta, dict) and isinstance(meta.get("name"), str):
                qos = meta.get("offered_qos_profiles")
                if isinstance(qos, list):  # metadata version 9 keeps them as YAML, the channel as text
                    import yaml

                    qos = yaml.safe_dump(qos, sort_keys=False)
                if isinstance(qos, str):
                    out[meta["name"]] = qos
        return out

    def batches(self) -> Iterator[MessageBatch | list[tuple]]:
        """Yield the messages in timestamp order, as :class:`.scan.MessageBatch` runs of MCAP message records
        (built here from the rows, so that the column reader and the block copier read them as an MCAP
        file's); see :class:`.scan.Scan`."""
        reader, ids = self._open()
        keys = np.array(sorted(ids), dtype=np.int64)
        values = np.array([ids[k] for k in keys.tolist()], dtype=np.int64)
        self._sequence = np.zeros(len(ids) + 1, np.int64)
        self._skipped = 0
        topic_ids: list[int] = []
        times: list[int] = []
        payloads: list[bytes] = []
        size = 0
        try:
            try:
                for conn, timestamp, data in reader.messages(reader.connections):
                    topic_ids.append(conn.id)
                    times.append(timestamp)
                    payloads.append(data)
                    size += len(data)
                    if size >= MERGE_BYTES or len(times) >= _SQLITE_BATCH:
                        batch = self._batch(keys, values, topic_ids, times, payloads)
                        topic_ids, times, payloads, size = [], [], [], 0
                        if batch is not None:
                            yield batch if self.fast else batch.tuples()
                self.complete = True
            except GeneratorExit:
                raise
            except Exception as exc:  # noqa: BLE001 - a damaged page: keep what was read
                self._stopped = f"read {self.messages + len(times)} messages, stopped: {type(exc).__name__}: {exc}"
        finally:
            try:
                reader.close()
            except Exception:  # noqa: BLE001 - closing a damaged file
                pass
        if times:
            batch = self._batch(keys, values, topic_ids, times, payloads)
            if batch is not None:
                yield batch if self.fast else batch.tuples()
        if self._skipped:
            self._problems.append(
                f"skipped {self._skipped} messages with a timestamp outside 0 .. 2^63 ns or over "
                f"{MAX_MESSAGE_BYTES} bytes"
            )

    def _batch(self, keys, values, topic_ids: list, times: list, payloads: list) -> MessageBatch | None:
        """Rows of the file as MCAP message records in one buffer (channel ids from the topic row ids)."""
        n = len(times)
        log_time = np.array(times, dtype=object if max(times) >= 1 << 63 or min(times) < 0 else np.int64)
        lengths = np.fromiter(map(len, payloads), np.int64, n)
        keep = (log_time >= 0) & (log_time < 1 << 63) & (lengths <= MAX_MESSAGE_BYTES)
        keep = np.asarray(keep, dtype=bool)
        if not keep.all():  # rare: drop the rows out of range
            self._skipped += int(n - keep.sum())
            idx = np.flatnonzero(keep).tolist()
            topic_ids, payloads = [topic_ids[i] for i in idx], [payloads[i] for i in idx]
            log_time, lengths, n = log_time[keep], lengths[keep], len(idx)
            if not n:
                return None
        log_time = log_time.astype(np.int64)
        channel = values[np.searchsorted(keys, np.array(topic_ids, dtype=np.int64))]
        # sequence numbers: per channel, counting on from the previous batches
        order = np.argsort(channel, kind="stable")
        sorted_channel = channel[order]
        first = np.flatnonzero(np.r_[True, sorted_channel[1:] != sorted_channel[:-1]])
        rank = np.arange(n) - np.repeat(first, np.diff(np.r_[first, n]))
        sequence = np.empty(n, np.int64)
        sequence[order] = rank + self._sequence[sorted_channel]
        np.add.at(self._sequence, channel, 1)
        self.messages += n
        return message_batch(channel, log_time, log_time.copy(), sequence, payloads, lengths)


def _typestore(bag: dict | None):
    from rosbags.typesys import Stores, get_typestore

    distro = str((bag or {}).get("ros_distro") or "").lower()
    name = f"ROS2_{distro.upper()}" if distro in _DISTROS else "ROS2_HUMBLE"
    return get_typestore(getattr(Stores, name, Stores.ROS2_HUMBLE))
