"""Flight logs: MCAP files with JSON (JSON-schema) or ROS 2 (CDR) messages.

The format is documented in ``docs/log-format.md``. Import from here; the modules:

* :mod:`.types`: the public types (topics, channels, messages, :class:`FlightLog`);
* :mod:`.schemas`: the JSON schemas, the ROS 2 definitions, the types each role reads;
* :mod:`.scan`: one bounded pass over a file's records (:class:`.scan.Scan`), which the
  reader, :func:`inspect_log` and the copier share;
* :mod:`.bag`: what a log may be (a .mcap, a .db3, a rosbag2 folder or its metadata.yaml):
  :func:`resolve_log` gives the storage files, read in order as one log;
* :mod:`.compression`: compressed bags (zstd, FILE and MESSAGE mode), decompressed within bounds;
* :mod:`.reader`: :func:`read_log` and :func:`iter_log_messages`; per message with
  :mod:`.rows` (the reference), per batch with :mod:`.columns` (compiled kernels);
* :mod:`.inspect`: :func:`inspect_log`;
* :mod:`.writer`: :class:`LogWriter`, with :mod:`.render` (payloads of the batch
  writers), :mod:`.copy` (copies of other logs) and :mod:`.mcap_writer` (the file);
* ``_*_kernels``: the numba kernels; ``_ros2compat``: mcap_ros2's private internals.
"""

from .bag import LogSource, resolve_log
from .inspect import inspect_log
from .messages import iter_log_messages
from .reader import read_log
from .scan import MAX_CHUNK_BYTES, MAX_CHUNK_RATIO, summary_message_counts
from .schemas import BOUNDS_METADATA, JSON_SCHEMAS, ROS2_MSGDEFS, load_schema
from .types import (
    DEFAULT_GATE_FRAMES,
    DEFAULT_OUTPUTS,
    DEFAULT_TOPICS,
    ChannelInfo,
    FlightLog,
    LogMessage,
    LogTopics,
    LogWarning,
    OutputTopics,
)
from .writer import LogWriter

__all__ = [
    "LogTopics",
    "OutputTopics",
    "DEFAULT_TOPICS",
    "DEFAULT_OUTPUTS",
    "DEFAULT_GATE_FRAMES",
    "ChannelInfo",
    "LogMessage",
    "FlightLog",
    "LogWriter",
    "LogWarning",
    "read_log",
    "iter_log_messages",
    "inspect_log",
    "resolve_log",
    "LogSource",
    "load_schema",
    "summary_message_counts",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "BOUNDS_METADATA",
    "JSON_SCHEMAS",
    "ROS2_MSGDEFS",
]
