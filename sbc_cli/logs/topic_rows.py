"""What :func:`.reader.read_log` keeps of one topic while it reads: counts, the last time, the rows."""

from __future__ import annotations

import numpy as np

from .rows import ROW_WIDTH

__all__ = ["TopicRows"]


class TopicRows:
    """What read_log keeps of one topic: counts, the last time, and the rows read."""

    __slots__ = ("topic", "role", "count", "last_time", "rows", "times", "frames", "blocks", "buffer", "filled")

    def __init__(self, topic: str, role: str | None, capacity: int = 0):
        self.topic, self.role = topic, role
        self.count = 0
        self.last_time: int | None = None
        self.rows: list = []  # rows and times of single messages, before ``blocks``
        self.times: list[int] = []
        self.frames: set[str] = set()
        self.blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (times (n,), rows (n, W))
        # (times, rows) sized from the summary's message count, filled in order: the rows
        # are copied once, and the whole log's rows never exist twice (blocks + concatenation)
        self.buffer: tuple[np.ndarray, np.ndarray] | None = None
        self.filled = 0
        if capacity > 0 and role in ROW_WIDTH and role != "truth":  # truth: several rows a message
            try:
                self.buffer = (np.empty(capacity, np.int64), np.empty((capacity, ROW_WIDTH[role])))
            except MemoryError:  # an implausible count: grow block by block instead
                self.buffer = None

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Append a block of messages (times (n,), rows (n, W)), after the single rows."""
        self.flush()
        self._put(times, rows)

    def flush(self) -> None:
        """Move the single rows into the block store (before a block is appended)."""
        if self.rows:
            width = ROW_WIDTH[self.role]
            rows = np.asarray(self.rows, dtype=float).reshape(-1, width)
            times = np.asarray(self.times, dtype=np.int64)
            self.rows, self.times = [], []
            self._put(times, rows)

    def _put(self, times: np.ndarray, rows: np.ndarray) -> None:
        n, buffer = len(times), self.buffer
        if buffer is not None:
            if self.filled + n <= len(buffer[0]):
                buffer[0][self.filled : self.filled + n] = times
                buffer[1][self.filled : self.filled + n] = rows
                self.filled += n
                return
            # more messages than the summary said: go on block by block
            self.blocks.append((buffer[0][: self.filled], buffer[1][: self.filled]))
            self.buffer = None
        self.blocks.append((times, np.ascontiguousarray(rows)))  # not a view holding a wider array

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """All times (n,) int64 and rows (n, W) read, in order."""
        self.flush()
        width = ROW_WIDTH[self.role]
        if self.buffer is not None:
            times, rows = self.buffer[0][: self.filled], self.buffer[1][: self.filled]
            if 2 * self.filled < len(self.buffer[0]):  # far fewer than announced: do not keep the rest
                times, rows = times.copy(), rows.copy()
            return times, rows
        if not self.blocks:
            return np.zeros(0, np.int64), np.empty((0, width))
        times = np.concatenate([t for t, _ in self.blocks])
        return times, np.concatenate([r for _, r in self.blocks]).reshape(-1, width)
