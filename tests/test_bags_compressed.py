"""Compressed ROS 2 bags as ``ros2 bag record --compression-mode file|message --compression-format zstd``
writes them, here written by rosbags' Writer (``set_compression``), never by sbc: FILE mode
(``<bag>.mcap.zstd`` / ``<bag>.db3.zstd``) and MESSAGE mode (each payload a zstd frame), mcap and
sqlite3 storage, each replayed to the same report and the same output messages as its
uncompressed twin; a lone ``.mcap.zstd``, a folder without metadata.yaml, a split bag; bombs,
damaged and truncated files and frames, unknown formats; the temporary copies removed in
every case (an error, Ctrl-C, an abandoned read).
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
import zstandard
from hostile import one_line_error
from hypothesis import given, settings
from hypothesis import strategies as st
from ros_bags_tf import odometry, pose_stamped, tf_message, twist_stamped, typestore
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import LogError
from sbc_cli.logs import LogTopics, compression, inspect_log, iter_log_messages, read_log
from sbc_cli.logs.scan import Scan
from sbc_cli.maps.build import build_map

T0_NS = 1_700_000_000_000_000_000
DT_NS = 50_000_000  # 20 Hz
N = 40
GATE_W = (5.0, 0.0, 1.5)
ODOM_W = (1.0, -0.5, 0.0)
ODOM_YAW = math.radians(20.0)
MODES = ("FILE", "MESSAGE")
STORAGES = ("mcap", "sqlite3")
EXT = {"mcap": ".mcap", "sqlite3": ".db3"}
ARRAYS = ("pose_time_ns", "pose_position_m", "pose_quat_xyzw", "cmd_time_ns", "cmd_velocity_mps")


TOPICS = LogTopics(pose="/odom", command="/cmd", gate=None, truth=None, gate_frames="gate_*")


def read(path, **kw):
    return read_log(path, TOPICS, **kw)


def _qz(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def scene(ts, n: int = N, start: int = 0) -> list[tuple]:
    """(topic, log time, message): /tf_static (world -> odom yawed, world -> gate_0), /tf (odom ->
    base_link), /odom (nav_msgs/Odometry in odom), /cmd (TwistStamped in base_link), /gate_seen
    (a PoseStamped no role reads: copied through)."""
    out = []
    if start == 0:
        static = tf_message(
            ts, [(T0_NS, "world", "odom", ODOM_W, _qz(ODOM_YAW)), (T0_NS, "world", "gate_0", GATE_W, _qz(0.0))]
        )
        out.append(("/tf_static", T0_NS, static))
    for i in range(start, start + n):
        t = T0_NS + i * DT_NS
        p = (1.5 + 0.07 * i, 0.9, 1.5)
        q = _qz(math.radians(10.0))
        out.append(("/tf", t, tf_message(ts, [(t, "odom", "base_link", p, q)])))
        out.append(("/odom", t, odometry(ts, t, "odom", "base_link", p, q, (1.0, 0.0, 0.0))))
        out.append(("/gate_seen", t + 1, pose_stamped(ts, t, "world", GATE_W, _qz(0.0))))
        out.append(("/cmd", t + 2, twist_stamped(ts, t, "base_link", (1.0 + 0.5 * (i % 3), 0.2, 0.0))))
    return out


def write_bag(folder: Path, storage: str = "mcap", mode: str | None = None, messages=None) -> Path:
    """A rosbag2 folder written by rosbags' Writer, compressed with ``mode`` (FILE, MESSAGE; None: not)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(folder, version=9, storage_plugin=plugin)
    if mode is not None:
        writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    with writer:
        conns = {}
        for topic, time_ns, msg in scene(ts) if messages is None else messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conns[topic], int(time_ns), ts.serialize_cdr(msg, msg.__msgtype__))
    return Path(folder)


def write_raw_bag(folder: Path, payloads: list[bytes], storage: str = "mcap", mode: str = "message") -> Path:
    """A bag of /cmd messages whose stored bytes are ``payloads`` as given (rosbags' Writer, uncompressed),
    its metadata.yaml then saying ``compression_mode: message`` (crafted message-compressed bags)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection("/cmd", "geometry_msgs/msg/TwistStamped", typestore=ts)
        for i, data in enumerate(payloads):
            writer.write(conn, T0_NS + i * DT_NS, data)
    edit_metadata(folder, compression_format="zstd", compression_mode=mode)
    return Path(folder)


def edit_metadata(folder: Path, **changes) -> None:
    meta = Path(folder) / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"].update(changes)
    meta.write_text(yaml.safe_dump(doc))


def cmd_payloads(n: int = 3) -> list[bytes]:
    ts = typestore()
    return [
        bytes(ts.serialize_cdr(twist_stamped(ts, T0_NS, "world", (1.0, 0.0, 0.0)), "geometry_msgs/msg/TwistStamped"))
        for _ in range(n)
    ]


def storage_file(folder: Path) -> Path:
    (path,) = [p for p in folder.iterdir() if p.name != "metadata.yaml"]
    return path


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], terminal_width=250)


def same_log(a, b):
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.cmd_frame == b.cmd_frame


def messages_of(path: Path) -> list[tuple]:
    """(topic, log time, publish time, data) of every message, read by mcap's own reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()]


@pytest.fixture(scope="module")
def gate_map(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("zstd-map") / "gate.h5", resolution_m=0.2).path


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """tempfile's folder, private to the test: what the decompressed copies leave behind shows."""
    folder = tmp_path / "system-tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def replay(tmp_path, bag, gate_map, name):
    out, rep = tmp_path / f"{name}-out.mcap", tmp_path / f"{name}-report.json"
    args = ["--pose-topic", "/odom", "--cmd-topic", "/cmd", "--gate-frames", "gate_*"]
    r = run("replay", bag, "--map", gate_map, "-o", out, "--report", rep, *args)
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    report.pop("log"), report.pop("output")
    return report, messages_of(out)


# --------------------------------------------------------------------------- the same log as the uncompressed twin


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("mode", MODES)
def test_compressed_bag_replays_as_its_uncompressed_twin(tmp_path, gate_map, private_tmp, storage, mode):
    plain = write_bag(tmp_path / "plain", storage)
    packed = write_bag(tmp_path / "packed", storage, mode)
    name = storage_file(packed).name
    assert name.endswith(EXT[storage] + (".zstd" if mode == "FILE" else ""))
    meta = yaml.safe_load((packed / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["compression_format"], meta["compression_mode"].upper()) == ("zstd", mode)
    if mode == "MESSAGE":  # the payloads really are zstd frames
        stored = storage_file(packed)
        head = stored.read_bytes()
        assert compression.ZSTD_MAGIC in head
    want_report, want_messages = replay(tmp_path, plain, gate_map, "plain")
    got_report, got_messages = replay(tmp_path, packed, gate_map, "packed")
    assert got_report == want_report
    assert want_report["commands"] == N and 0 < want_report["checked_steps"]
    assert got_messages == want_messages
    assert {t for t, *_ in got_messages} >= {"/tf", "/tf_static", "/odom", "/cmd", "/gate_seen", "/sbc/safe_cmd"}
    same_log(read(packed), read(plain))
    same_log(read(packed, fast=False), read(plain))
    assert leftovers(private_tmp) == []


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("mode", MODES)
def test_inspect_shows_the_compression(tmp_path, private_tmp, storage, mode):
    packed = write_bag(tmp_path / "packed", storage, mode)
    plain = inspect_log(write_bag(tmp_path / "plain", storage))
    info = inspect_log(packed)
    assert (info["compression_mode"], info["compression_format"]) == (mode.lower(), "zstd")
    assert (plain["compression_mode"], plain["compression_format"]) == ("none", "")
    for key in ("message_count", "channels", "tf_frames", "replay", "topics"):
        assert info[key] == plain[key], key
    if mode == "FILE":
        assert info["compressed_bytes"] == storage_file(packed).stat().st_size < info["size_bytes"]
    r = run("inspect", packed, "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["compression_mode"] == mode.lower() and "--pose-topic /odom" in doc["suggested_command"]
    r = run("inspect", packed)
    assert r.exit_code == 0 and "compression_mode" in r.output and mode.lower() in r.output
    assert leftovers(private_tmp) == []


def test_messages_are_the_uncompressed_bytes(tmp_path):
    plain = write_bag(tmp_path / "plain")
    for mode in MODES:
        packed = write_bag(tmp_path / mode, "mcap", mode)
        for fast in (True, False):
            got = [(m.channel.topic, m.log_time_ns, m.data) for m in iter_log_messages(packed, fast=fast)]
            want = [(m.channel.topic, m.log_time_ns, m.data) for m in iter_log_messages(plain, fast=fast)]
            assert got == want, (mode, fast)


@pytest.mark.parametrize("storage", STORAGES)
def test_a_lone_zstd_file_is_read(tmp_path, private_tmp, storage):
    plain = read(write_bag(tmp_path / "plain", storage))
    packed = storage_file(write_bag(tmp_path / "packed", storage, "FILE"))
    alone = tmp_path / f"flight{EXT[storage]}.zstd"
    shutil.move(packed, alone)
    same_log(read(alone), plain)
    # the zstd tool's name for it (.zst), and a name that says nothing: the bytes decide
    for name in (f"flight{EXT[storage]}.zst", "flight.bin"):
        shutil.copy(alone, tmp_path / name)
        same_log(read(tmp_path / name), plain)
    info = inspect_log(alone)
    assert (info["storage"], info["compression_mode"], info["files"]) == (storage, "file", [alone.name])
    r = run("inspect", alone)
    assert r.exit_code == 0, r.output
    assert leftovers(private_tmp) == []


def test_a_lone_file_of_a_message_compressed_bag_is_read_through_its_metadata(tmp_path):
    plain = read(write_bag(tmp_path / "plain"))
    packed = write_bag(tmp_path / "packed", "mcap", "MESSAGE")
    same_log(read(storage_file(packed)), plain)
    # without the metadata.yaml beside it nothing says its payloads are zstd: not decoded, and the error says why
    lone = tmp_path / "lone.mcap"
    shutil.copy(storage_file(packed), lone)
    with pytest.raises(LogError, match="a zstd frame .a message-compressed bag: give its folder or metadata.yaml"):
        read(lone)
    # a FILE-mode bag's file decompressed by hand beside its metadata.yaml is a plain file
    folder = write_bag(tmp_path / "by-hand", "mcap", "FILE")
    zipped = storage_file(folder)
    (folder / "by-hand.mcap").write_bytes(zstandard.ZstdDecompressor().stream_reader(zipped.read_bytes()).read())
    same_log(read(folder / "by-hand.mcap"), plain)


def test_folder_without_metadata_and_split_bag(tmp_path, private_tmp):
    ts = typestore()
    parts = [scene(ts, 20), scene(ts, 20, start=20)]
    plain = read(write_bag(tmp_path / "plain", messages=parts[0] + parts[1]))
    # a split FILE-mode bag: two .mcap.zstd and one metadata.yaml listing them in order
    split = tmp_path / "split"
    split.mkdir()
    names, infos = [], []
    for i, part in enumerate(parts):
        one = write_bag(tmp_path / f"part{i}", "mcap", "FILE", messages=part)
        names.append(f"split_{i}.mcap.zstd")
        shutil.move(storage_file(one), split / names[-1])
        infos.append(yaml.safe_load((one / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
    info = dict(infos[0], relative_file_paths=names, message_count=sum(i["message_count"] for i in infos))
    (split / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    same_log(read(split), plain)
    # the same files without the metadata.yaml: one split bag by their names
    (split / "metadata.yaml").unlink()
    same_log(read(split), plain)
    assert inspect_log(split)["files"] == names
    assert leftovers(private_tmp) == []
    # plain and compressed files together, without a metadata.yaml: not one log
    shutil.copy(storage_file(tmp_path / "plain"), split / "other.mcap")
    with pytest.raises(LogError, match=r"both \.mcap and \.mcap\.zstd files"):
        read(split)


def test_a_file_rosbag2_left_uncompressed_is_read(tmp_path):
    """rosbag2 lists a file it did not compress (empty or missing when it closed) under its own name."""
    plain = write_bag(tmp_path / "plain")
    edit_metadata(plain, compression_format="zstd", compression_mode="FILE")
    same_log(read(plain), read(tmp_path / "plain" / "plain.mcap"))


# --------------------------------------------------------------------------- limits, damage, formats


def test_a_zstd_bomb_is_refused_before_it_fills_the_disk(tmp_path, private_tmp):
    bag = write_bag(tmp_path / "bomb", "mcap", "FILE")
    zeros = zstandard.ZstdCompressor(level=19).compressobj()
    packed = b"".join([zeros.compress(bytes(1 << 20)) for _ in range(256)]) + zeros.flush()  # 256 MiB of zeros
    target = storage_file(bag)
    target.write_bytes(packed)
    limit = compression.decompressed_limit(len(packed))
    assert limit < 64 << 20
    with pytest.raises(LogError, match=f"decompresses to more than {limit} bytes") as err:
        read(bag)
    assert err.value.path == target
    one_line_error(run("inspect", bag), target.name, "decompression bomb")
    assert leftovers(private_tmp) == []


def test_the_file_limit_and_the_free_space_are_enforced(tmp_path, private_tmp, monkeypatch):
    bag = write_bag(tmp_path / "b", "mcap", "FILE")
    with monkeypatch.context() as m:  # a large disk with 1 MiB free: below the 1 GiB reserve
        m.setattr(
            compression.shutil,
            "disk_usage",
            lambda _: shutil._ntuple_diskusage(1 << 40, (1 << 40) - (1 << 20), 1 << 20),
        )
        with pytest.raises(LogError, match="cannot decompress it into .* less than 1024 MiB free .*TMPDIR"):
            read(bag)
    assert leftovers(private_tmp) == []
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "no such folder"))
    with pytest.raises(LogError, match="cannot make a temporary folder to decompress it in: .*TMPDIR"):
        read(bag)
    monkeypatch.setattr(tempfile, "tempdir", str(private_tmp))
    monkeypatch.setattr(compression, "MIN_FREE_DISK_BYTES", 0)
    monkeypatch.setattr(compression, "MAX_DECOMPRESSED_FILE_BYTES", 1000)
    with pytest.raises(LogError, match="decompresses to more than 1000 bytes"):
        read(bag)
    message = write_bag(tmp_path / "m", "mcap", "MESSAGE")
    with pytest.raises(LogError, match="at most 1073741824 a message and 1000 the messages of the file together"):
        read(message)
    assert leftovers(private_tmp) == []


def test_a_small_filesystem_keeps_a_tenth_free_not_a_gibibyte(tmp_path, private_tmp, monkeypatch):
    """A container's small /tmp (512 MiB) reads a small bag: the reserve is a tenth of it there, 1 GiB on a disk."""
    assert compression.free_space_reserve(1 << 40) == compression.MIN_FREE_DISK_BYTES == 1 << 30
    assert compression.free_space_reserve(512 << 20) == (512 << 20) // 10
    bag = write_bag(tmp_path / "b", "mcap", "FILE")
    plain = read(write_bag(tmp_path / "p", "mcap"))

    def small(free_bytes):
        return lambda _: shutil._ntuple_diskusage(512 << 20, (512 << 20) - free_bytes, free_bytes)

    with monkeypatch.context() as m:
        m.setattr(compression.shutil, "disk_usage", small(200 << 20))
        assert np.array_equal(read(bag).cmd_velocity_mps, plain.cmd_velocity_mps)
    with monkeypatch.context() as m:
        m.setattr(compression.shutil, "disk_usage", small(40 << 20))
        with pytest.raises(LogError, match="less than 51 MiB free"):
            read(bag)
    assert leftovers(private_tmp) == []


def test_a_message_bomb_is_refused(tmp_path):
    bomb = zstandard.ZstdCompressor().compress(bytes(64 << 20))  # 64 MiB of zeros in a few kB
    bag = write_raw_bag(tmp_path / "b", [*map(zstandard.ZstdCompressor().compress, cmd_payloads()), bomb])
    with pytest.raises(LogError, match=r"message 3 on /cmd .* declares 67108864 bytes .* bomb") as err:
        read(bag)
    assert err.value.path == storage_file(bag)
    # a frame that does not say its size is bounded all the same
    quiet = zstandard.ZstdCompressor(write_content_size=False).compress(bytes(64 << 20))
    bag = write_raw_bag(tmp_path / "q", [quiet])
    with pytest.raises(LogError, match="message 0 on /cmd .* not a valid zstd frame"):
        read(bag)
    # ... and one that does is read
    frames = [zstandard.ZstdCompressor(write_content_size=False).compress(p) for p in cmd_payloads()]
    got = [m.data for m in iter_log_messages(write_raw_bag(tmp_path / "ok", frames))]
    assert got == cmd_payloads()


@pytest.mark.parametrize("storage", STORAGES)
def test_damaged_and_cut_frames_of_a_message_compressed_bag_are_errors(tmp_path, storage):
    good = [zstandard.ZstdCompressor().compress(p) for p in cmd_payloads()]
    frame = bytearray(good[1])
    frame[zstandard.frame_header_size(bytes(frame))] |= 0b110  # the first block's type: reserved
    # damage inside a compressed block: the frame's sizes are right, its content is not
    inner = bytearray(zstandard.ZstdCompressor().compress(cmd_payloads(1)[0] * 4))
    inner[10] ^= 0xFF
    with pytest.raises(zstandard.ZstdError):
        zstandard.ZstdDecompressor().decompress(bytes(inner))
    cases = {
        "corrupt": (bytes(frame), "not a valid zstd frame"),
        "corrupt inside": (bytes(inner), "not a valid zstd frame"),
        "cut": (good[1][:-4], "not a valid zstd frame .*cut off|did not decompress"),
        "trailing": (good[1] + b"junk", "4 bytes after the frame"),
        "plain": (cmd_payloads(1)[0], "not a valid zstd frame"),
    }
    for name, (bad, match) in cases.items():
        bag = write_raw_bag(tmp_path / name, [good[0], bad, good[2]], storage)
        with pytest.raises(LogError, match=f"message 1 on /cmd \\(log time {T0_NS + DT_NS} ns\\) .*{match}"):
            read(bag)
        one_line_error(run("inspect", bag), storage_file(bag).name, "/cmd")


@pytest.mark.parametrize("storage", STORAGES)
def test_damaged_and_truncated_files_are_errors(tmp_path, private_tmp, storage):
    bag = write_bag(tmp_path / "b", storage, "FILE")
    target = storage_file(bag)
    packed = target.read_bytes()
    corrupt = bytearray(packed)
    corrupt[zstandard.frame_header_size(packed)] |= 0b110  # the first block's type: reserved
    cases = {
        "truncated": (packed[: len(packed) // 2], "ends early.*truncated"),
        "empty": (b"", "ends early"),
        "corrupt": (bytes(corrupt), "not a valid zstd file"),
        "not zstd": (b"hello, world" * 100, "not a valid zstd file"),
        "trailing junk": (packed + b"junk" * 10, "not a valid zstd file"),
        # it decompresses, to something that is not a storage file
        "not a bag inside": (zstandard.ZstdCompressor().compress(b"SQLite format 3\x00" + bytes(500)), "not"),
    }
    for name, (data, match) in cases.items():
        target.write_bytes(data)
        with pytest.raises(LogError, match=match) as err:
            read(bag)
        assert err.value.path == target and "sbc-bag-" not in str(err.value), name
        one_line_error(run("inspect", bag), target.name)
        assert leftovers(private_tmp) == [], name


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"compression_format": "lz4", "compression_mode": "FILE"}, "compression_format 'lz4' is not read"),
        ({"compression_format": "", "compression_mode": "MESSAGE"}, "compression_format '' is not read"),
        ({"compression_format": "zstd", "compression_mode": "CHUNK"}, "compression_mode 'CHUNK' is not read"),
        ({"compression_format": 3, "compression_mode": "FILE"}, "must be strings"),
    ],
)
def test_unknown_compression_is_refused(tmp_path, changes, match):
    bag = write_bag(tmp_path / "b", "mcap", "FILE")
    edit_metadata(bag, **changes)
    with pytest.raises(LogError, match=match) as err:
        read(bag)
    assert err.value.path.name == "metadata.yaml"
    one_line_error(run("inspect", bag), "metadata.yaml")


def test_modes_are_read_case_insensitively_and_none_is_none(tmp_path):
    plain = read(write_bag(tmp_path / "plain"))
    for mode, value in (("FILE", "file"), ("MESSAGE", "Message")):
        bag = write_bag(tmp_path / mode, "mcap", mode)
        edit_metadata(bag, compression_mode=value)
        same_log(read(bag), plain)
    bag = write_bag(tmp_path / "none")
    edit_metadata(bag, compression_format="zstd", compression_mode="NONE")
    same_log(read(bag), plain)


def test_an_lz4_file_is_refused(tmp_path):
    import lz4.frame

    path = tmp_path / "flight.mcap.lz4"
    path.write_bytes(lz4.frame.compress(storage_file(write_bag(tmp_path / "b")).read_bytes()))
    one_line_error(run("inspect", path), "flight.mcap.lz4", "lz4 -d")
    shutil.move(path, tmp_path / "flight.mcap")  # the bytes decide, not the name
    with pytest.raises(LogError, match="lz4"):
        read(tmp_path / "flight.mcap")


# --------------------------------------------------------------------------- temporaries removed in every case


def test_temporaries_are_removed_on_interrupt_and_abandoned_reads(tmp_path, private_tmp, monkeypatch):
    bag = write_bag(tmp_path / "b", "mcap", "FILE")
    # an abandoned read: the copy goes when the iteration is dropped
    it = iter_log_messages(bag)
    next(it)
    assert len(leftovers(private_tmp)) == 1
    it.close()
    assert leftovers(private_tmp) == []
    # Ctrl-C while the file is read
    batches = Scan.batches

    def interrupted(self):
        for batch in batches(self):
            yield batch
            raise KeyboardInterrupt

    monkeypatch.setattr(Scan, "batches", interrupted)
    with pytest.raises(KeyboardInterrupt):
        read(bag)
    assert leftovers(private_tmp) == []
    monkeypatch.setattr(Scan, "batches", batches)

    # Ctrl-C while it decompresses (interrupts.check between pieces)
    def stop():
        raise KeyboardInterrupt

    monkeypatch.setattr("sbc_cli.interrupts.check", stop)
    with pytest.raises(KeyboardInterrupt):
        read(bag)
    assert leftovers(private_tmp) == []


def test_batches_are_cut_and_rebuilt_exactly(tmp_path, monkeypatch):
    """MESSAGE mode rebuilds each batch from the decompressed payloads, cut at MERGE_BYTES of them."""
    plain = write_bag(tmp_path / "plain")
    packed = write_bag(tmp_path / "packed", "mcap", "MESSAGE")
    want = [(m.channel.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in iter_log_messages(plain)]
    for merge in (1, 500, 10_000):
        monkeypatch.setattr(compression, "MERGE_BYTES", merge)
        got = [
            (m.channel.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in iter_log_messages(packed)
        ]
        assert got == want, merge
        same_log(read(packed), read(plain))


class _Channel:
    topic = "/t"


class _FakeScan:
    """The scan API :class:`compression.MessageDecompressing` wraps: given batches, a path, channels."""

    def __init__(self, path: Path, batches: list):
        self.path, self._batches, self.channels = path, batches, {1: _Channel(), 2: _Channel()}

    def batches(self):
        yield from self._batches


@settings(max_examples=60, deadline=None)
@given(
    payloads=st.lists(st.binary(max_size=300), min_size=1, max_size=40),
    merge=st.integers(1, 2000),
    cut=st.integers(0, 40),
    fast=st.booleans(),
)
def test_rebuilt_batches_hold_the_decompressed_messages_and_their_fields(tmp_path_factory, payloads, merge, cut, fast):
    """Any payloads, any batch cut: the messages out are the messages in, decompressed, fields unchanged."""
    from sbc_cli.logs.scan import MessageBatch, message_batch

    path = tmp_path_factory.mktemp("fake") / "f.mcap"
    path.write_bytes(bytes(1 << 16))
    frames = [zstandard.ZstdCompressor().compress(p) for p in payloads]
    n = len(frames)
    channel = np.arange(n, dtype=np.int64) % 2 + 1
    log_time = T0_NS + np.arange(n, dtype=np.int64) * 7
    publish, sequence = log_time + 3, np.arange(n, dtype=np.int64) * 5
    whole = message_batch(channel, log_time, publish, sequence, frames)
    cut = min(cut, n)
    parts = [whole.take(slice(0, cut)), whole.take(slice(cut, n))]
    batches = [p if fast else p.tuples() for p in parts if len(p)]
    old = compression.MERGE_BYTES
    compression.MERGE_BYTES = merge
    try:
        out = list(compression.MessageDecompressing(_FakeScan(path, batches)).batches())
    finally:
        compression.MERGE_BYTES = old
    rows = [r for b in out for r in (b.tuples() if type(b) is MessageBatch else b)]
    want = list(zip(channel.tolist(), log_time.tolist(), payloads, publish.tolist(), sequence.tolist()))
    assert rows == want
    for b in out:
        if type(b) is MessageBatch:  # records that tile their buffer, headers that say their lengths
            assert b.covers(len(b.data)) and b.chunks is None
            assert int(b.data[1]) + 9 == int(b.rec_len[0])


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_real_signal_during_a_replay_of_a_compressed_log_leaves_no_temporary(tmp_path, sig, code):
    """``sbc replay`` of a lone ``.mcap.zstd`` in a subprocess (its input decompressed twice: read, then
    copied into the output), stopped by a signal mid-run: exit 128 + signal, and nothing left in TMPDIR
    nor in the output folder (the signal at a given point: the test above)."""
    from hostile import assert_no_leftovers, interrupt, start_sbc, temporaries, wait_for

    from sbc_cli.gate import GateSpec
    from sbc_cli.sim.simulator import simulate

    simulate(tmp_path / "big.mcap", laps=20)  # sbc's own flight, compressed here by zstandard: only its length matters
    log = tmp_path / "big.mcap.zstd"
    log.write_bytes(zstandard.ZstdCompressor().compress((tmp_path / "big.mcap").read_bytes()))
    build_map(tmp_path / "m.h5", gate=GateSpec(), resolution_m=0.3)
    scratch, out = tmp_path / "tmpdir", tmp_path / "out"
    scratch.mkdir()
    out.mkdir()
    proc = start_sbc("replay", log, "--map", tmp_path / "m.h5", "-o", out / "safe.mcap", env={"TMPDIR": str(scratch)})
    wait_for(lambda: temporaries(out), proc)  # the output is open: the log was read, its copy begins
    rc, err, _ = interrupt(proc, sig, after_s=1.0)
    assert rc == code, (rc, err)
    assert "interrupted" in err and "Traceback" not in err, err
    assert leftovers(scratch) == []
    assert_no_leftovers(out)
