"""``inspect_log``: what a log holds, without decoding a message."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .scan import MessageBatch, Scan, memory_errors_named

__all__ = ["inspect_log"]


def inspect_log(path: str | Path, *, fast: bool = True) -> dict:
    """Summarise a log without decoding it: topics, schemas, encodings, counts, time range.

    Parameters
    ----------
    path : str or Path
    fast : bool
        Scan chunks with the compiled record kernel (False: record by record; the same
        summary, for testing).

    Returns
    -------
    dict
        ``path``, ``size_bytes``, ``profile``, ``library``, ``complete`` (the data section
        ended properly), ``message_count``, ``start_time_ns``, ``end_time_ns``,
        ``duration_s``, ``topics`` (sorted), ``schemas`` (sorted names), ``encodings``
        (sorted message encodings), ``channels`` (one dict per channel: ``topic``,
        ``schema``, ``schema_encoding``, ``message_encoding``, ``message_count``,
        ``start_time_ns``, ``end_time_ns``), ``attachments`` (how many attachment records,
        never read) and ``attachment_bytes`` (their length), ``metadata`` and ``warnings``.
    """
    path = Path(path)
    scan = Scan(path, fast=fast)
    per: dict[int, list[int]] = {}  # channel id -> [count, first, last]
    with memory_errors_named(scan):
        _count(scan, per)
    channels = []
    for cid in sorted(scan.channels):
        info = scan.channel_info(cid)
        count, first, last = per.get(cid, [0, None, None])
        channels.append(
            {
                "topic": info.topic,
                "schema": info.schema_name,
                "schema_encoding": info.schema_encoding,
                "message_encoding": info.message_encoding,
                "message_count": count,
                "start_time_ns": first,
                "end_time_ns": last,
            }
        )
    channels.sort(key=lambda c: (c["topic"], c["schema"]))
    starts = [c["start_time_ns"] for c in channels if c["start_time_ns"] is not None]
    ends = [c["end_time_ns"] for c in channels if c["end_time_ns"] is not None]
    start, end = (min(starts), max(ends)) if starts else (None, None)
    return {
        "path": str(path),
        "size_bytes": scan.size,
        "profile": scan.profile,
        "library": scan.library,
        "complete": scan.complete,
        "message_count": scan.messages,
        "start_time_ns": start,
        "end_time_ns": end,
        "duration_s": 0.0 if start is None else (end - start) / 1_000_000_000,
        "topics": sorted({c["topic"] for c in channels}),
        "schemas": sorted({c["schema"] for c in channels if c["schema"]}),
        "encodings": sorted({c["message_encoding"] for c in channels}),
        "channels": channels,
        "attachments": scan.attachments,
        "attachment_bytes": scan.attachment_bytes,
        "metadata": scan.metadata,
        "warnings": scan.warnings(),
    }


def _count(scan: Scan, per: dict[int, list[int]]) -> None:
    """Fill ``per`` (channel id -> [count, first time, last time]) from the whole scan."""
    for batch in scan.batches():
        if type(batch) is MessageBatch:  # per channel: count, first and last time
            for cid in np.unique(batch.channel).tolist():
                t = batch.log_time[batch.channel == cid]
                entry = per.setdefault(cid, [0, int(t[0]), int(t[0])])
                entry[0] += len(t)
                entry[1] = min(entry[1], int(t.min()))
                entry[2] = max(entry[2], int(t.max()))
            continue
        for channel_id, log_time, *_ in batch:
            entry = per.get(channel_id)
            if entry is None:
                per[channel_id] = [1, log_time, log_time]
            else:
                entry[0] += 1
                if log_time < entry[1]:
                    entry[1] = log_time
                if log_time > entry[2]:
                    entry[2] = log_time
