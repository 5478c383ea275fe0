"""Every message of a log, one by one, with its channel: :func:`iter_log_messages` (for copying and inspecting)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from .bag import resolve_log, scans
from .decoders import Decoders as _Decoders
from .scan import MessageBatch, report_problems
from .types import ChannelInfo, LogMessage

__all__ = ["iter_log_messages"]


def iter_log_messages(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    decode: bool = True,
    strict: bool = False,
    report: list[str] | None = None,
    fast: bool = True,
) -> Iterator[LogMessage]:
    """Yield every message of a log in file order, with its channel, for copying.

    Parameters
    ----------
    path : str or Path
        A .mcap, a .db3, a rosbag2 folder or its metadata.yaml (see :func:`.bag.resolve_log`):
        the files of a bag are read in order, as one log; each message's ``channel`` is its
        file's channel (ids are per file).
    topics : iterable of str, optional
        Only these topics (default: all).
    decode : bool
        Decode payloads (JSON to dict, CDR to a ROS 2 message object). A message that
        cannot be decoded is still yielded, with ``payload`` None.
    strict : bool
        Raise :class:`LogError` (after yielding what was readable) if the file is
        truncated or damaged, instead of warning.
    report : list of str, optional
        If given, problems are appended to it instead of being warned about.
    fast : bool
        Scan chunks with the compiled record kernel (False: record by record; the same
        messages, for testing).

    Yields
    ------
    LogMessage
    """
    wanted = None if topics is None else set(topics)
    for file, scan in scans(resolve_log(path), fast=fast):
        yield from _file_messages(file, scan, wanted, decode, strict, report)


def _file_messages(path: Path, scan, wanted, decode: bool, strict: bool, report) -> Iterator[LogMessage]:
    """The messages of one storage file (see :func:`iter_log_messages`)."""
    decoders = _Decoders(scan)
    infos: dict[int, ChannelInfo] = {}
    undecodable = 0
    new = tuple.__new__  # LogMessage(...) without the keyword-argument overhead
    for batch in scan.batches():
        if type(batch) is MessageBatch:
            batch = batch.tuples()
        for channel_id, log_time, data, publish_time, sequence in batch:
            info = infos.get(channel_id)
            if info is None:
                info = infos[channel_id] = scan.channel_info(channel_id)
            if wanted is not None and info.topic not in wanted:
                continue
            payload = None
            if decode:
                try:
                    payload = decoders.decode(channel_id, data)
                except ValueError:
                    undecodable += 1
            message = (
                info.topic,
                log_time,
                info.schema_name,
                info.message_encoding,
                payload,
                publish_time,
                sequence,
                data,
                info,
            )
            yield new(LogMessage, message)
    problems = scan.warnings()
    if undecodable:
        problems.insert(0, f"{undecodable} messages could not be decoded (payload None)")
    report_problems(problems, strict, path, report)
