"""Crafted MCAP files for the hostile-input tests, written with mcap's own records and writer
(independent of sbc's writer) or byte by byte where no writer would write them.

* :func:`rewrite`: a log's messages through a function (change a payload, a time, drop one),
  written again by ``mcap.writer.Writer``;
* :func:`with_record_after_header`: raw bytes of one record inserted after the header record;
* :func:`lz4_bomb`: one lz4 chunk of ``size`` bytes of empty records;
* :func:`sparse_attachment`: a log with an attachment of ``size`` bytes that takes no disk space.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
OP_ATTACHMENT = 0x09


def rewrite(src: Path, dst: Path, edit: Callable[[str, int, int, bytes], tuple[int, bytes] | None]) -> Path:
    """``dst``: the messages of ``src`` in file order, each through ``edit(topic, index on its
    topic, log_time, data)`` -> (log_time, data), or None to drop it; metadata kept."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="mcap_craft")
        schemas, channels, seen = {}, {}, {}
        for schema, channel, message in messages:
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            k = seen[channel.topic] = seen.get(channel.topic, -1) + 1
            new = edit(channel.topic, k, message.log_time, message.data)
            if new is None:
                continue
            log_time, data = new
            w.add_message(channels[channel.id], log_time, data, message.publish_time, message.sequence)
        for m in metadata:
            w.add_metadata(m.name, m.metadata)
        w.finish()
    return dst


def _header_end(data: bytes) -> int:
    """Offset just past the header record (the first record after the magic)."""
    opcode, length = struct.unpack_from("<BQ", data, len(MAGIC))
    assert opcode == 0x01, opcode
    return len(MAGIC) + 9 + length


def with_record_after_header(src: Path, dst: Path, record: bytes) -> Path:
    """``dst``: ``src`` with the raw ``record`` inserted after its header record (the summary
    offsets are then wrong: readers that need no summary read it all the same)."""
    data = Path(src).read_bytes()
    at = _header_end(data)
    Path(dst).write_bytes(data[:at] + record + data[at:])
    return dst


def lz4_bomb(dst: Path, size: int = 9 * 119_304_647) -> Path:
    """A file with one channel and one lz4 chunk of ``size`` bytes of empty records (opcode
    0x00, length 0: 9 zero bytes each; the default is just under 1 GiB, about 119 M records)."""
    import lz4.frame
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Schema

    assert size % 9 == 0
    # compressed piece by piece: the whole 1 GiB never exists in this process
    c = lz4.frame.LZ4FrameCompressor()
    parts, piece = [c.begin()], bytes(9 << 20)
    left = size
    while left:
        n = min(left, len(piece))
        parts.append(c.compress(piece[:n]))
        left -= n
    parts.append(c.flush())
    rb = RecordBuilder()
    Header(profile="", library="mcap_craft").write(rb)
    Schema(id=1, name="foxglove.PoseInFrame", encoding="jsonschema", data=b"{}").write(rb)
    Channel(id=1, schema_id=1, topic="/drone/pose", message_encoding="json", metadata={}).write(rb)
    Chunk(
        compression="lz4",
        data=b"".join(parts),
        message_start_time=0,
        message_end_time=0,
        uncompressed_crc=0,
        uncompressed_size=size,
    ).write(rb)
    DataEnd(0).write(rb)
    Footer(0, 0, 0).write(rb)
    Path(dst).write_bytes(MAGIC + rb.end() + MAGIC)
    return dst


def attachment_head(size: int, name: str = "big.bin") -> tuple[bytes, bytes]:
    """(the bytes before an attachment's data, the bytes after it) of an Attachment record of
    ``size`` data bytes (its CRC is 0: not computed)."""

    def s(text: str) -> bytes:
        return struct.pack("<I", len(text.encode())) + text.encode()

    fields = struct.pack("<QQ", 0, 0) + s(name) + s("application/octet-stream") + struct.pack("<Q", size)
    length = len(fields) + size + 4
    return struct.pack("<BQ", OP_ATTACHMENT, length) + fields, struct.pack("<I", 0)


def sparse_attachment(src: Path, dst: Path, size: int = 9 << 30) -> Path:
    """``dst``: ``src`` with an attachment of ``size`` zero bytes after its header record, the
    data a hole in a sparse file (no disk space)."""
    data = Path(src).read_bytes()
    at = _header_end(data)
    head, tail = attachment_head(size)
    with open(dst, "wb") as f:
        f.write(data[:at] + head)
        f.seek(size, 1)  # the hole
        f.write(tail + data[at:])
    return dst


def ros2_log(
    dst: Path,
    n: int = 200,
    *,
    gate_frame: Callable[[int], str] = lambda k: "drone/gate_0",
    pose_quat_xyzw: Callable[[int], tuple] = lambda k: (0.0, 0.0, 0.0, 1.0),
    log_time: Callable[[int], int] = lambda k: 1_700_000_000 * 10**9 + k * 50_000_000,
) -> Path:
    """A ROS 2 flight of ``n`` steps written by mcap_ros2's Writer: PoseStamped poses on
    /drone/pose, TwistStamped body-frame commands on /policy/cmd, PoseStamped gate estimates
    on /perception/gate (frame ``gate_frame(k)``), one of each per step."""
    from mcap_ros2.writer import Writer

    from sbc_cli.logs.schemas import ROS2_MSGDEFS  # the published message definitions

    with open(dst, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        tw = w.register_msgdef("geometry_msgs/msg/TwistStamped", ROS2_MSGDEFS["geometry_msgs/msg/TwistStamped"])
        for k in range(n):
            t = log_time(k)
            stamp = {"sec": t // 10**9 % 2**31, "nanosec": t % 10**9}
            q = dict(zip("xyzw", pose_quat_xyzw(k)))
            pose = {"position": {"x": -3.0 + 0.05 * k, "y": 0.0, "z": 2.0}, "orientation": q}
            w.write_message(
                "/drone/pose", ps, {"header": {"stamp": stamp, "frame_id": "world"}, "pose": pose}, log_time=t
            )
            twist = {"linear": {"x": 1.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}
            cmd = {"header": {"stamp": stamp, "frame_id": "base_link"}, "twist": twist}
            w.write_message("/policy/cmd", tw, cmd, log_time=t)
            gate = {
                "position": {"x": 3.0 - 0.05 * k, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
            }
            msg = {"header": {"stamp": stamp, "frame_id": gate_frame(k)}, "pose": gate}
            w.write_message("/perception/gate", ps, msg, log_time=t)
        w.finish()
    return dst
