"""Benchmark of reading ROS 2 command types: the compiled column reader against the reference.

Run: ``.venv/bin/python benchmarks/ros_messages.py [--messages 200000]``

For each command type (``geometry_msgs/msg/Twist``, ``TwistStamped``, px4
``TrajectorySetpoint``) a log of ``--messages`` commands (and a few poses) is written with
``LogWriter.write_commands`` (``like`` a channel of that type), then read by ``read_log`` with
the compiled reader (``fast=True``) and with the reference reader (``fast=False``, mcap_ros2's
decoder and :mod:`sbc_cli.logs.rows`), in the same run. Printed: messages per second of each
and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sbc_cli.logs import ROS2_MSGDEFS, ChannelInfo, LogTopics, LogWriter, read_log  # noqa: E402

T0 = 1_700_000_000 * 10**9
TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped", "px4_msgs/msg/TrajectorySetpoint")


def write(path: Path, type_name: str, n: int) -> None:
    like = ChannelInfo(0, "/cmd", "cdr", type_name, "ros2msg", ROS2_MSGDEFS[type_name].encode(), {})
    times = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    rng = np.random.default_rng(0)
    with LogWriter(path, "ros2", force=True) as w:
        for t in times[:: max(n // 100, 1)]:
            w.write_pose(int(t), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), topic="/pose")
        for a in range(0, n, 65536):
            w.write_commands(
                times[a : a + 65536], rng.normal(size=(len(times[a : a + 65536]), 3)), "world", topic="/cmd", like=like
            )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=200_000)
    args = ap.parse_args()
    topics = LogTopics(pose="/pose", command="/cmd", gate=None, truth=None)
    with tempfile.TemporaryDirectory() as d:
        for type_name in TYPES:
            path = Path(d) / "cmd.mcap"
            write(path, type_name, args.messages)
            read_log(path, topics)  # compile / load the kernels
            rates = {}
            for fast in (True, False):
                start = time.perf_counter()
                flight = read_log(path, topics, fast=fast)
                rates[fast] = len(flight.cmd_time_ns) / (time.perf_counter() - start)
            print(
                f"{type_name:34s} compiled {rates[True] / 1e6:6.2f} M msg/s   "
                f"reference {rates[False] / 1e3:7.1f} k msg/s   ratio {rates[True] / rates[False]:6.1f}"
            )


if __name__ == "__main__":
    main()
