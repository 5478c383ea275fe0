"""Benchmark of ``sbc replay``: steps per second end to end, and where the time goes.

Run: ``.venv/bin/python benchmarks/replay.py [--steps 1000000] [--repeat 3] [--encoding json|ros2|tf ...]``
(several encodings: each in turn, in one process, side by side)

The log is written directly with ``sbc_cli.logs.LogWriter`` (20 Hz): a drone flying a
straight line along +x at 4 m/s, 0.55 m off the centre line, through a row of gates 10 m
apart (ids cycling 0..7, so the replay sees 8 gates), each step with a pose, the next
gate's estimate relative to the drone, and a body-frame command drifting towards the bar
(so that the filter has work to do near every gate).

``--encoding tf`` is the same flight as a ROS 2 bag as a drone stack records it, written by
``rosbags.rosbag2.Writer`` (a rosbag2 folder, zstd chunks): ``/tf_static`` world -> odom (offset
(1, 2, 0) m, yawed 90 deg), and per step a ``/tf`` TFMessage odom -> base_link, the gate
estimate (PoseStamped ``drone/gate_<id>``) and the command (TwistStamped in ``base_link``);
it is replayed with ``pose_frame="base_link"`` (the drone pose looked up in the TF tree at every
command time). Then, in this process:

* **end to end**: ``replay_log(log, map, out=...)`` (read, align, filter, write the output
  MCAP with every input message copied and three new topics), ``--repeat`` times. The
  first run is what one ``sbc replay`` gets: its memory is fresh, which on this class of VM
  is slow to touch the first time (the 1 GiB figure printed first); the later runs reuse
  memory the process freed. Both are reported, with how much each run grew the process.
* **stages**, timed separately by calling the same library pieces ``replay_log`` calls:
  decode (``read_log``), align (``replay.align``), filter (``replay.filter_aligned``: the
  filter block by block and the per-step and per-gate reductions the report needs), encode
  (``replay.output``: the copy and ``/sbc/safe_cmd``, ``/sbc/diagnostics``, ``/sbc/arrows``,
  one message each per step). The stages do not overlap as they do in ``replay_log``,
  where the copy of the input runs in a thread during align and filter.

The figure is steps (commands) per second; the target is >= 100 k steps/s on a 2-core machine.
Whether glibc's malloc keeps freed memory (``GLIBC_TUNABLES``, see docs/benchmarks.md) is up
to the environment the benchmark runs in.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sbc_cli.filter.barrier import FilterConfig, SafetyFilter  # noqa: E402
from sbc_cli.logs import DEFAULT_TOPICS, LogTopics, LogWriter, read_log  # noqa: E402
from sbc_cli.maps.sample import DistanceMap  # noqa: E402
from sbc_cli.replay import align, filter_aligned, replay_log  # noqa: E402
from sbc_cli.replay.output import open_output, write_results  # noqa: E402

T0 = 1_700_000_000 * 10**9
DT_NS = 50_000_000
SPEED = 4.0
GATE_SPACING_M = 10.0
LATERAL_M = 0.55  # inside the 1.5 m opening, 0.2 m from the side bar's inner face


def write_tf_bag(folder: Path, steps: int) -> Path:
    """The flight of :func:`write_flight` as a TF-based rosbag2 folder (module docstring); returns its .mcap.

    Each message is serialised once by rosbags, then its numbers are written into a copy of
    those bytes (found by sentinel values): serialising 3 M messages one by one would take minutes.
    """
    import struct

    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types

    def header(frame, sec=0, nsec=0):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame)

    def vec(v):
        return T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])

    def quat(q):
        return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def tf(parent, child, t, q, sec=0, nsec=0):
        transform = T["geometry_msgs/msg/Transform"](translation=vec(t), rotation=quat(q))
        item = T["geometry_msgs/msg/TransformStamped"](
            header=header(parent, sec, nsec), child_frame_id=child, transform=transform
        )
        return T["tf2_msgs/msg/TFMessage"](transforms=[item])

    def template(msg, sentinels):
        """(bytes, offsets of each sentinel float64 / int32)."""
        data = bytes(ts.serialize_cdr(msg, msg.__msgtype__))
        offsets = []
        for v in sentinels:
            packed = struct.pack("<d", v) if isinstance(v, float) else struct.pack("<I", v)
            offsets.append(data.index(packed))
        return bytearray(data), offsets

    s = (1.0e-301, 2.0e-301, 3.0e-301)  # sentinel floats
    sec_s, nsec_s = 1_111_111_111, 222_222_222
    half = np.sqrt(0.5)
    tf_bytes, tf_at = template(tf("odom", "base_link", s, (0.0, 0.0, -half, half), sec_s, nsec_s), [sec_s, nsec_s, *s])
    gate = T["geometry_msgs/msg/PoseStamped"](
        header=header("drone/gate_0", sec_s, nsec_s),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=s[0], y=s[1], z=s[2]), orientation=quat((0.0, 0.0, 0.0, 1.0))
        ),
    )
    gate_bytes, gate_at = template(gate, [sec_s, nsec_s, *s])
    gate_id_at = gate_bytes.index(b"drone/gate_0") + len("drone/gate_")
    cmd = T["geometry_msgs/msg/TwistStamped"](
        header=header("base_link", sec_s, nsec_s),
        twist=T["geometry_msgs/msg/Twist"](linear=vec((SPEED, 0.3, 0.0)), angular=vec((0.0, 0.0, 0.0))),
    )
    cmd_bytes, cmd_at = template(cmd, [sec_s, nsec_s])

    dt = DT_NS / 1e9
    x = np.arange(steps) * SPEED * dt - 5.0
    nxt = np.floor(x / GATE_SPACING_M).astype(np.int64) + 1
    gate_x = nxt * GATE_SPACING_M
    odom_in_world = (1.0, 2.0, 0.0)
    folder = Path(folder)
    writer = Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    pack_i, pack_d = struct.Struct("<I").pack_into, struct.Struct("<d").pack_into
    with writer:
        static = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        con_tf = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        con_gate = writer.add_connection("/perception/gate", "geometry_msgs/msg/PoseStamped", typestore=ts)
        con_cmd = writer.add_connection("/policy/cmd", "geometry_msgs/msg/TwistStamped", typestore=ts)
        yaw90 = (0.0, 0.0, half, half)
        sec0, nsec0 = divmod(T0, 10**9)
        static_msg = tf("world", "odom", odom_in_world, yaw90, sec0, nsec0)
        writer.write(static, T0, ts.serialize_cdr(static_msg, static_msg.__msgtype__))
        for i in range(steps):
            t = T0 + i * DT_NS
            sec, nsec = divmod(t, 10**9)
            # odom coordinates of the world point (x, LATERAL_M, 2): Rz(-90) (w - offset)
            p = (LATERAL_M - odom_in_world[1], -(float(x[i]) - odom_in_world[0]), 2.0)
            for buf, at, values in (
                (tf_bytes, tf_at, (sec, nsec, *p)),
                (gate_bytes, gate_at, (sec, nsec, float(gate_x[i] - x[i]), -LATERAL_M, 0.0)),
                (cmd_bytes, cmd_at, (sec, nsec)),
            ):
                pack_i(buf, at[0], values[0])
                pack_i(buf, at[1], values[1])
                for k, v in zip(at[2:], values[2:]):
                    pack_d(buf, k, v)
            gate_bytes[gate_id_at] = ord("0") + int(nxt[i] % 8)
            writer.write(con_tf, t, bytes(tf_bytes))
            writer.write(con_gate, t, bytes(gate_bytes))
            writer.write(con_cmd, t, bytes(cmd_bytes))
    return next(folder.glob("*.mcap"))


def write_flight(path: Path, steps: int, encoding: str = "json") -> None:
    """The straight-line flight of the module docstring, ``steps`` commands."""
    dt = DT_NS / 1e9
    x = np.arange(steps) * SPEED * dt - 5.0
    nxt = np.floor(x / GATE_SPACING_M).astype(np.int64) + 1  # the next gate ahead
    gate_x = nxt * GATE_SPACING_M
    ident = (0.0, 0.0, 0.0, 1.0)
    bounds = dict(translation_bound_m=(0.25, 0.25, 0.15), yaw_bound_deg=8.0)
    with LogWriter(path, encoding, force=True) as w:
        if encoding == "ros2":
            w.write_gate_error_bounds(bounds["translation_bound_m"], bounds["yaw_bound_deg"])
            bounds = {}
        for i in range(steps):
            t = T0 + i * DT_NS
            pos = (float(x[i]), LATERAL_M, 2.0)
            w.write_pose(t, pos, ident)
            rel = (float(gate_x[i] - x[i]), -LATERAL_M, 0.0)  # drone frame = world frame (yaw 0)
            w.write_gate_estimate(t, int(nxt[i] % 8), rel, ident, "drone", **bounds)
            w.write_command(t, (SPEED, 0.3, 0.0), "body")


_FIRST_TOUCH = """
import time, numpy as np
t = time.perf_counter(); a = np.ones(1 << 27); first = time.perf_counter() - t
t = time.perf_counter(); a += 1.0; print(first, time.perf_counter() - t)
"""


def first_touch_s() -> tuple[float, float]:
    """(s to allocate and first touch 1 GiB, s for a second pass), in a fresh process (in
    this one, the freed gigabyte would be reused by the runs and flatter them)."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", _FIRST_TOUCH], capture_output=True, text=True, check=True)
    first, second = map(float, out.stdout.split())
    return first, second


def rss_mib() -> float:
    """This process's resident memory (MiB; Linux, else NaN)."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024
    except (OSError, StopIteration):
        return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="commands in the log (default 1000000)")
    ap.add_argument("--repeat", type=int, default=3, help="end-to-end runs (default 3)")
    ap.add_argument(
        "--encoding",
        choices=("json", "ros2", "tf"),
        nargs="+",
        default=["json"],
        help="log encoding(s), run in turn (default json; tf: a TF-based rosbag2 bag)",
    )
    ap.add_argument("--map", type=Path, default=ROOT / "maps" / "gate-inflated.h5", help="map (.h5)")
    ap.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="where to write the logs (default: a temp dir; a log there is reused)",
    )
    args = ap.parse_args(argv)
    if args.steps < 10 or args.repeat < 1:
        ap.error("--steps must be >= 10 and --repeat >= 1")
    first, second = first_touch_s()
    print(f"this machine: first touch of 1 GiB {first:.2f} s, a second pass {second:.2f} s")
    tmp = tempfile.TemporaryDirectory() if args.workdir is None else None
    work = Path(tmp.name) if tmp else args.workdir
    work.mkdir(parents=True, exist_ok=True)
    map_path = args.map
    if not map_path.exists():
        from sbc_cli.maps.build import build_map

        map_path = work / "gate.h5"
        print(f"{args.map} not found: building a 0.1 m map of the sample gate at {map_path}")
        build_map(map_path, resolution_m=0.1, force=True)
    print(f"cpus: {os.cpu_count()}, map: {map_path} ({DistanceMap.load(map_path).grid.shape} nodes)")
    for encoding in args.encoding:
        run_case(encoding, args.steps, args.repeat, work, map_path)
    if tmp:
        tmp.cleanup()
    return 0


def _log_for(encoding: str, work: Path, steps: int, name: str = "bench") -> tuple[Path, LogTopics]:
    """The log of a case (written unless there) and the topics it is replayed with."""
    if encoding == "tf":
        folder = work / f"{name}-tf-{steps}"
        found = sorted(folder.glob("*.mcap")) if folder.exists() else []
        if not found:
            if folder.exists():  # a half-written bag of an interrupted run
                import shutil

                shutil.rmtree(folder)
            return write_tf_bag(folder, steps), LogTopics(pose_frame="base_link")
        return found[0], LogTopics(pose_frame="base_link")
    log = work / f"{name}-{encoding}-{steps}.mcap"
    if not log.exists():
        write_flight(log, steps, encoding)
    return log, DEFAULT_TOPICS


def run_case(encoding: str, n: int, repeat: int, work: Path, map_path: Path) -> None:
    """One encoding: end-to-end runs and the stages (module docstring)."""
    out = work / "bench-safe.mcap"
    t = time.perf_counter()
    log, topics = _log_for(encoding, work, n)
    print(f"\n{log}: {n:,} steps ({log.stat().st_size / 2**20:.1f} MiB; ready in {time.perf_counter() - t:.2f} s)")

    # warm-up on a short log: imports and compiled kernels
    warm, _ = _log_for(encoding, work, 2000, "warm")
    replay_log(warm, map_path, out=work / "warm-safe.mcap", topics=topics, force=True)

    runs, cpu, grown = [], [], []
    for _ in range(repeat):
        before = rss_mib()
        t, c = time.perf_counter(), time.process_time()
        rep = replay_log(log, map_path, out=out, topics=topics, force=True)
        runs.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)  # all threads of the process: less sensitive to a loaded machine
        grown.append(rss_mib() - before)
        assert rep.steps == n, rep.steps

    # the stages, separately
    t = time.perf_counter()
    flight = read_log(log, topics)
    t_decode = time.perf_counter() - t
    t = time.perf_counter()
    al = align(flight)
    t_align = time.perf_counter() - t
    dmap = DistanceMap.load(map_path)
    filt = SafetyFilter(dmap, FilterConfig())
    t = time.perf_counter()
    filtered = filter_aligned(filt, al)  # block by block, each block's results reduced and dropped
    t_filter = time.perf_counter() - t
    t = time.perf_counter()
    with open_output(work / "bench-enc.mcap", log, flight.encoding, flight.metadata, force=True) as copied:
        r, d_min, h_min = filtered.result, filtered.d_min, filtered.h_min
        write_results(
            copied(), flight.cmd_frame, flight.command_channel, al, r, d_min, h_min, gate_id=filtered.binding_gate_id
        )
    t_encode = time.perf_counter() - t

    parts = {
        "decode (read_log)": t_decode,
        "align": t_align,
        "filter (filter_aligned)": t_filter,
        "encode (copy + 3 new topics)": t_encode,
    }
    s = sum(parts.values())
    print(
        f"\n{encoding} log, {n:,} steps ({rep.modified_steps:,} modified, {len(al.gate_ids)} gates), "
        f"output {out.stat().st_size / 2**20:.0f} MiB"
    )
    for i, v in enumerate(runs):
        print(
            f"replay_log end to end, run {i + 1}: {v:6.2f} s = {n / v:9,.0f} steps/s, CPU {cpu[i]:6.2f} s"
            f" (process grew by {grown[i]:4.0f} MiB)"
        )
    later = runs[1:] or runs
    median = float(np.median(later))
    print(f"{'stage':32s} {'s':>8s} {'share':>7s} {'steps/s':>12s}")
    for name, v in parts.items():
        print(f"{name:32s} {v:8.2f} {100 * v / s:6.1f}% {n / v:12,.0f}")
    print(f"{'sum of stages':32s} {s:8.2f} {'':7s} {n / s:12,.0f}")
    target = 100_000
    for what, v in (("first run", runs[0]), ("median of the later runs" if len(runs) > 1 else "the run", median)):
        verdict = "meets" if n / v >= target else "MISSES"
        print(f"end to end, {what}: {n / v:,.0f} steps/s {verdict} the {target:,} steps/s target")


if __name__ == "__main__":
    sys.exit(main())
