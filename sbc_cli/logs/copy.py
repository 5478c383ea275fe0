"""Copying messages into a log being written: :class:`LogCopier` (behind ``LogWriter.copy_*``).

Copies keep each message's topic, schema, encoding, bytes, times and sequence number; only
the channel ids may differ (the output's own). ``copy_log`` reads its input with the
public scan API (:class:`.scan.Scan`, :class:`.bag.Sqlite3Scan`), so whole record runs are
copied as bytes, and whole chunks, with ``keep_chunks``, without being compressed again.

A bag (a rosbag2 folder or its metadata.yaml) is copied file after file into the one output:
the writer gives one output channel to the same topic, encoding, schema and metadata, so the
channels of a split bag's files become one channel each.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from .bag import resolve_log, scans
from .mcap_writer import McapWriter
from .scan import MessageBatch, first_seen, report_problems
from .types import ChannelInfo, LogMessage

__all__ = ["LogCopier"]

_BATCH = 4096  # messages of copy_messages written at once


class LogCopier:
    """Copies messages into ``mcap``.

    Parameters
    ----------
    mcap : McapWriter
    channel_for : callable
        ``channel_for(info)``: the output channel id for messages of input channel ``info``
        (a :class:`ChannelInfo`), registered in ``mcap`` at its first call.
    count : callable
        ``count(channel_ids)``: told the output channels (n,) of every n messages copied.
    """

    def __init__(self, mcap: McapWriter, channel_for: Callable[[ChannelInfo], int], count: Callable[[np.ndarray], int]):
        self._mcap = mcap
        self._channel_for = channel_for
        self._count = count
        self._seen: dict[int, tuple[ChannelInfo, int]] = {}  # id(ChannelInfo) -> (it, output id)

    def copy_messages(self, messages: Iterable[LogMessage]) -> int:
        """Copy ``messages`` in order; return how many were copied."""
        n = 0
        batch: tuple[list, ...] = ([], [], [], [], [])
        cids, times, pubs, seqs, data = batch
        seen = self._seen
        for message in messages:
            ch = message.channel
            known = seen.get(id(ch))
            if known is not None and known[0] is ch:
                cids.append(known[1])
            else:  # a new channel: its records go after the messages before it
                n += self._write(*batch)
                for column in batch:
                    column.clear()
                cid = self._channel_for(ch)
                seen[id(ch)] = (ch, cid)  # ch kept alive, so that its id is not reused
                cids.append(cid)
            times.append(message.log_time_ns)
            pubs.append(message.publish_time_ns)
            seqs.append(message.sequence)
            data.append(message.data)
            if len(cids) == _BATCH:
                n += self._write(*batch)
                for column in batch:
                    column.clear()
        return n + self._write(*batch)

    def copy_log(
        self,
        path: Path,
        *,
        topics: Iterable[str] | None = None,
        strict: bool = False,
        report: list[str] | None = None,
        cancel=None,
        keep_chunks: bool = False,
        fast: bool = True,
    ) -> int:
        """Copy the messages of the log ``path`` (a file or a bag, see ``LogWriter.copy_log``); return how many."""
        wanted = None if topics is None else set(topics)
        n = 0
        for file, scan in scans(resolve_log(path), fast=fast):
            if cancel is not None and cancel.is_set():
                return n
            n += self._copy_scan(file, scan, wanted, strict, report, cancel, keep_chunks)
        return n

    # -- internals
    def _copy_scan(self, path: Path, scan, wanted, strict, report, cancel, keep_chunks: bool) -> int:
        """Copy the messages of one storage file; return how many."""
        out_of: dict[int, int | None] = {}  # input channel id -> output one (None: not copied)

        def output_channel(cid: int) -> int | None:
            info = scan.channel_info(cid)
            out_of[cid] = None if wanted is not None and info.topic not in wanted else self._channel_for(info)
            return out_of[cid]

        n = 0
        for batch in scan.batches():
            if cancel is not None and cancel.is_set():
                return n
            if type(batch) is MessageBatch:
                n += self._copy_batch(batch, out_of, output_channel, keep_chunks)
                continue
            cids = [out_of.get(m[0], -1) for m in batch]
            if -1 in cids or None in cids:
                # new channels are registered at their first message; others are left out
                start, skip = 0, []
                for i, (message, cid) in enumerate(zip(batch, cids)):
                    if cid == -1:
                        n += self._copy_tuples(batch[start:i], cids[start:i], skip)
                        start, skip = i, []
                        cid = cids[i] = output_channel(message[0])
                    if cid is None:
                        skip.append(i - start)
                n += self._copy_tuples(batch[start:], cids[start:], skip)
            else:
                n += self._copy_tuples(batch, cids, None)
        report_problems(scan.warnings(), strict, path, report)
        return n

    def _write(self, cids, times, pubs, seqs, data) -> int:
        if not cids:
            return 0
        self._mcap.add_records(cids, times, pubs, seqs, data)
        return self._count(np.asarray(cids, np.int64))

    def _copy_tuples(self, rows: list, cids: list, skip: list[int] | None) -> int:
        """Copy list-batch messages ``rows`` to channels ``cids`` (``skip``: indexes left out)."""
        if skip:
            gone = set(skip)
            rows = [r for i, r in enumerate(rows) if i not in gone]
            cids = [c for i, c in enumerate(cids) if i not in gone]
        if not rows:
            return 0
        _, times, data, pubs, seqs = zip(*rows)
        return self._write(list(cids), times, pubs, seqs, data)

    def _copy_batch(self, batch: MessageBatch, out_of: dict, output_channel, keep_chunks: bool) -> int:
        """Copy a MessageBatch: record bytes copied as they are, with the output's channel
        ids; new channels registered at their first message."""
        from ._record_kernels import gather_records

        ids, first = first_seen(batch.channel)
        cuts = [0] + [int(first[k]) for k in range(len(ids)) if int(ids[k]) not in out_of] + [len(batch)]
        if keep_chunks and len(cuts) == 2 and batch.chunks and all(out_of[c] == c for c in ids.tolist()):
            return self._copy_chunks(batch)
        n = 0
        for a, b in zip(cuts[:-1], cuts[1:]):
            cid = int(batch.channel[a])
            if cid not in out_of:  # the first message of a channel: register it before it
                output_channel(cid)
            part = batch.take(slice(a, b))
            keys = np.unique(part.channel)  # sorted: look the output ids up by bisection
            vals = np.array([-1 if out_of[c] is None else out_of[c] for c in keys.tolist()], np.int64)
            out = vals[np.searchsorted(keys, part.channel)]
            keep = out >= 0
            if not keep.all():
                part, out = part.take(keep), out[keep]
            if not len(part):
                continue
            if (out == part.channel).all() and part.contiguous():
                # the same ids, records back to back: the input bytes are the output's
                rec = np.append(part.rec_start, part.rec_start[-1] + part.rec_len[-1])
                self._mcap.add_block(part.buf, rec, out, part.log_time)
            else:
                records, rec = gather_records(part.buf, part.rec_start, part.rec_len, out)
                self._mcap.add_block(records, rec, out, part.log_time)
            n += self._count(out)
        return n

    def _copy_chunks(self, batch: MessageBatch) -> int:
        """The input chunks of ``batch``, written as they are: every message is copied, to
        the output channel of its own id."""
        for c in batch.chunks:
            a, b = np.searchsorted(batch.rec_start, [c.offset, c.offset + c.size])
            self._mcap.add_chunk(
                c.packed,
                c.compression,
                c.crc,
                c.size,
                batch.rec_start[a:b] - c.offset,
                batch.channel[a:b],
                batch.log_time[a:b],
            )
        return self._count(batch.channel)
