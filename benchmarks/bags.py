"""Benchmark of reading ROS 2 bags: ``read_log`` of one recording stored four ways (eight with the
compressed ones).

Run: ``.venv/bin/python benchmarks/bags.py [--steps 100000] [--repeat 3] [--no-compressed]``

One recording (20 Hz: per step a PoseStamped pose, a PoseStamped gate estimate, a
TwistStamped command and a TFMessage; ``/tf_static`` once), written by ``rosbags``' Writer
(not by sbc) as: a rosbag2 folder with mcap storage; the same split into two files (the
second ``.mcap`` continues the first, one metadata.yaml); a folder with sqlite3 storage
(``.db3``); the single ``.mcap`` of the first, given directly. Then ``read_log`` of each,
``--repeat`` times (best kept), in one process, after one warm-up read (numba's cache).

The peer is the single ``.mcap`` (the compiled column reader); the ``.db3`` is read message by
message (rosbags' sqlite3 reader and the reference row reader), so its ratio is what the
per-message path costs.

Then (unless ``--no-compressed``) the mcap and the sqlite3 folders again, compressed as ``ros2 bag
record --compression-format zstd`` does (rosbags' ``set_compression``): ``--compression-mode file``
(the storage file as one ``.zstd``, decompressed into a temporary copy to be read) and
``--compression-mode message`` (every payload a zstd frame, decompressed as it is scanned).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

T0 = 1_700_000_000 * 10**9
DT = 50_000_000


def _write(folder: Path, storage: str, start: int, stop: int, mode: str | None = None) -> Path:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quat, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Pose"]
    PoseStamped, Vector3 = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Vector3"]
    Twist, TwistStamped = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistStamped"]
    Transform, TransformStamped = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    TFMessage = T["tf2_msgs/msg/TFMessage"]

    def header(t, frame):
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)

    def tf(t, parent, child, x):
        return TransformStamped(
            header=header(t, parent),
            child_frame_id=child,
            transform=Transform(translation=Vector3(x=x, y=0.0, z=2.0), rotation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)),
        )

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    w = Writer(folder, version=9, storage_plugin=plugin)
    if mode is not None:
        w.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    with w:
        c = {
            name: w.add_connection(topic, typ, typestore=ts)
            for name, topic, typ in [
                ("static", "/tf_static", "tf2_msgs/msg/TFMessage"),
                ("tf", "/tf", "tf2_msgs/msg/TFMessage"),
                ("pose", "/drone/pose", "geometry_msgs/msg/PoseStamped"),
                ("gate", "/perception/gate", "geometry_msgs/msg/PoseStamped"),
                ("cmd", "/policy/cmd", "geometry_msgs/msg/TwistStamped"),
            ]
        }
        if start == 0:
            msg = TFMessage(transforms=[tf(T0, "world", "odom", 0.0)])
            w.write(c["static"], T0, ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
        for i in range(start, stop):
            t = T0 + i * DT
            x = 0.2 * i
            q = Quat(x=0.0, y=0.0, z=0.0, w=1.0)
            w.write(
                c["tf"],
                t,
                ts.serialize_cdr(TFMessage(transforms=[tf(t, "odom", "base_link", x)]), "tf2_msgs/msg/TFMessage"),
            )
            pose = PoseStamped(header=header(t, "world"), pose=Pose(position=Point(x=x, y=0.5, z=2.0), orientation=q))
            w.write(c["pose"], t, ts.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))
            g = PoseStamped(
                header=header(t, f"world/gate_{(i // 50) % 8}"),
                pose=Pose(position=Point(x=10.0 * (i // 50 + 1), y=0.0, z=2.0), orientation=q),
            )
            w.write(c["gate"], t, ts.serialize_cdr(g, "geometry_msgs/msg/PoseStamped"))
            cmd = TwistStamped(
                header=header(t, "world"),
                twist=Twist(linear=Vector3(x=4.0, y=0.1, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0)),
            )
            w.write(c["cmd"], t, ts.serialize_cdr(cmd, "geometry_msgs/msg/TwistStamped"))
    return folder


def _split(tmp: Path, steps: int) -> Path:
    import yaml

    out = tmp / "split"
    out.mkdir()
    names, first = [], None
    for k, (a, b) in enumerate([(0, steps // 2), (steps // 2, steps)]):
        part = _write(tmp / f"part{k}", "mcap", a, b)
        name = f"split_{k}.mcap"
        (part / f"part{k}.mcap").rename(out / name)
        names.append(name)
        if first is None:
            first = yaml.safe_load((part / "metadata.yaml").read_text())
        shutil.rmtree(part)
    first["rosbag2_bagfile_information"]["relative_file_paths"] = names
    (out / "metadata.yaml").write_text(yaml.safe_dump(first))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-compressed", action="store_true", help="only the four uncompressed logs")
    args = ap.parse_args()
    from sbc_cli.logs import read_log

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t = time.perf_counter()
        logs = {
            "mcap bag folder": _write(tmp / "mcap", "mcap", 0, args.steps),
            "split bag (2 .mcap)": _split(tmp, args.steps),
            ".db3 bag folder": _write(tmp / "db3", "sqlite3", 0, args.steps),
        }
        logs = {"single .mcap (peer)": tmp / "mcap" / "mcap.mcap", **logs}
        if not args.no_compressed:
            for mode in ("FILE", "MESSAGE"):
                for storage, name in (("mcap", "mcap"), ("sqlite3", ".db3")):
                    folder = tmp / f"{storage}-{mode.lower()}"
                    logs[f"{name} {mode.lower()} zstd"] = _write(folder, storage, 0, args.steps, mode)
        print(
            f"wrote {args.steps} steps ({4 * args.steps + 1} messages) {len(logs)} ways "
            f"in {time.perf_counter() - t:.1f} s"
        )
        read_log(logs["single .mcap (peer)"])  # warm-up: numba's cache
        best = {}
        for name, path in logs.items():
            times = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                flight = read_log(path)
                times.append(time.perf_counter() - t)
            assert len(flight.cmd_time_ns) == args.steps, name
            best[name] = min(times)
        peer = best["single .mcap (peer)"]
        for name, s in best.items():
            print(f"{name:22s} {s:7.3f} s  {args.steps / s / 1e3:8.1f} k steps/s  {s / peer:6.2f}x the single .mcap")


if __name__ == "__main__":
    main()
