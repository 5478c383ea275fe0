"""Benchmark of ``sbc replay``: steps per second end to end, and where the time goes.

Run: ``.venv/bin/python benchmarks/replay.py [--steps 1000000] [--repeat 3] [--encoding json|ros2]``

The log is written directly with ``sbc_cli.logs.LogWriter`` (20 Hz): a drone flying a
straight line along +x at 4 m/s, 0.55 m off the centre line, through a row of gates 10 m
apart (ids cycling 0..7, so the replay sees 8 gates), each step with a pose, the next
gate's estimate relative to the drone, and a body-frame command drifting towards the bar
(so that the filter has work to do near every gate). Then, in this process:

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
from sbc_cli.logs import LogWriter, read_log  # noqa: E402
from sbc_cli.maps.sample import DistanceMap  # noqa: E402
from sbc_cli.replay import align, filter_aligned, replay_log  # noqa: E402
from sbc_cli.replay.output import open_output, write_results  # noqa: E402

T0 = 1_700_000_000 * 10**9
DT_NS = 50_000_000
SPEED = 4.0
GATE_SPACING_M = 10.0
LATERAL_M = 0.55  # inside the 1.5 m opening, 0.2 m from the side bar's inner face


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
    ap.add_argument("--encoding", choices=("json", "ros2"), default="json", help="log encoding (default json)")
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
    log, out = work / f"bench-{args.encoding}-{args.steps}.mcap", work / "bench-safe.mcap"
    n = args.steps
    print(f"cpus: {os.cpu_count()}, map: {map_path} ({DistanceMap.load(map_path).grid.shape} nodes)")

    t = time.perf_counter()
    if not log.exists():
        write_flight(log, n, args.encoding)
        print(f"wrote {log.name} in {time.perf_counter() - t:.2f} s")
    print(f"{log}: {n:,} steps ({3 * n:,} messages, {log.stat().st_size / 2**20:.1f} MiB)")

    # warm-up on a short log: imports and compiled kernels
    warm = work / "warm.mcap"
    write_flight(warm, 2000, args.encoding)
    replay_log(warm, map_path, out=work / "warm-safe.mcap", force=True)

    runs, grown = [], []
    for _ in range(args.repeat):
        before = rss_mib()
        t = time.perf_counter()
        rep = replay_log(log, map_path, out=out, force=True)
        runs.append(time.perf_counter() - t)
        grown.append(rss_mib() - before)
        assert rep.steps == n, rep.steps

    # the stages, separately
    t = time.perf_counter()
    flight = read_log(log)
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
        f"\n{args.encoding} log, {n:,} steps ({rep.modified_steps:,} modified, {len(al.gate_ids)} gates), "
        f"output {out.stat().st_size / 2**20:.0f} MiB"
    )
    for i, v in enumerate(runs):
        print(
            f"replay_log end to end, run {i + 1}: {v:6.2f} s = {n / v:9,.0f} steps/s"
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
    if tmp:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
