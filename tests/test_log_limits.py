"""The reader's limits, in process: records per chunk, records read, our own exceptions never
reported as damage in the user's file, MemoryError named as such, quaternions that are no rotation.

The subprocess cases at full size (a 1 GiB bomb, a 9 GiB attachment) are in test_hostile_logs.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sbc_cli.errors import LogError
from sbc_cli.frames import rotation_from_quaternion, usable_quaternions
from sbc_cli.logs import chunks as chunk_module
from sbc_cli.logs import inspect_log, iter_log_messages, read_log
from sbc_cli.logs import scan as scan_module

T0 = 1_700_000_000 * 10**9
DT = 50_000_000


def _log(path: Path, n: int, compression: str = "zstd", chunk_size: int = 1 << 20) -> Path:
    """n steps (pose, command, gate), written by mcap's Writer, in chunks of ``chunk_size``."""
    from mcap.writer import CompressionType, Writer

    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with open(path, "wb") as f:
        w = Writer(f, compression=kinds[compression], chunk_size=chunk_size)
        w.start(profile="", library="test")
        ids = {}
        for topic, schema in (
            ("/drone/pose", "foxglove.PoseInFrame"),
            ("/policy/cmd", "sbc.VelocityCommand"),
            ("/perception/gate", "sbc.GateEstimate"),
        ):
            ids[topic] = w.register_channel(topic, "json", w.register_schema(schema, "jsonschema", b"{}"))
        q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        for k in range(n):
            t = T0 + k * DT
            stamp = {"sec": t // 10**9, "nsec": t % 10**9}
            pose = {"position": {"x": -3.0 + 0.01 * k, "y": 0.0, "z": 0.0}, "orientation": q}
            messages = {
                "/drone/pose": {"timestamp": stamp, "frame_id": "world", "pose": pose},
                "/policy/cmd": {"timestamp": stamp, "frame_id": "world", "linear": {"x": 1.0, "y": 0.0, "z": 0.0}},
                "/perception/gate": {
                    "timestamp": stamp,
                    "gate_id": 0,
                    "frame_id": "world",
                    "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": q},
                    "error_bounds": {"translation_m": [0.1, 0.1, 0.1], "yaw_deg": 5.0},
                },
            }
            for topic, payload in messages.items():
                w.add_message(ids[topic], t, json.dumps(payload).encode(), t)
        w.finish()
    return path


# ----------------------------------------------------------------------------- records per chunk


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("walk", [True, False], ids=["walked while decompressing", "counted after"])
def test_a_chunk_with_more_records_than_the_limit_is_refused(tmp_path, monkeypatch, compression, fast, walk):
    path = _log(tmp_path / "a.mcap", 40, compression)  # one chunk: 3 schemas, 3 channels, 120 messages
    assert len(read_log(path, fast=fast).pose_time_ns) == 40
    monkeypatch.setattr(chunk_module, "MAX_CHUNK_RECORDS", 126)
    if walk:
        monkeypatch.setattr(chunk_module, "_WALK_ABOVE_BYTES", 0)
    assert len(read_log(path, fast=fast).pose_time_ns) == 40  # 126 records: at the limit
    monkeypatch.setattr(chunk_module, "MAX_CHUNK_RECORDS", 125)
    for read in (read_log, inspect_log, lambda p, fast: list(iter_log_messages(p, fast=fast))):
        with pytest.raises(LogError, match=r"chunk at byte offset \d+ holds more than 125 records .*bomb") as err:
            read(path, fast=fast)
        assert "\n" not in str(err.value) and "damaged" not in str(err.value)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_walking_while_decompressing_reads_the_same_messages(tmp_path, monkeypatch, compression):
    """Chunks decompressed in 1 KiB pieces and walked record by record: the same log, cut-off chunks included."""
    path = _log(tmp_path / "a.mcap", 300, compression, chunk_size=20_000)
    want = read_log(path)
    monkeypatch.setattr(chunk_module, "_WALK_ABOVE_BYTES", 0)
    monkeypatch.setattr(chunk_module, "_PIECE_BYTES", 1024)
    got = read_log(path)
    np.testing.assert_array_equal(got.pose_time_ns, want.pose_time_ns)
    np.testing.assert_array_equal(got.gate_position_m, want.gate_position_m)
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    monkeypatch.setattr(chunk_module, "_WALK_ABOVE_BYTES", 1 << 62)
    whole = read_log(cut)
    monkeypatch.setattr(chunk_module, "_WALK_ABOVE_BYTES", 0)
    walked = read_log(cut)
    np.testing.assert_array_equal(walked.pose_time_ns, whole.pose_time_ns)
    assert walked.warnings == whole.warnings and "recovered" in whole.warnings[-1]


# ----------------------------------------------------------------------------- our errors are not damage


def _fail_with(monkeypatch, exc: BaseException):
    from sbc_cli.logs import _record_kernels

    def broken(*args, **kwargs):
        raise exc

    monkeypatch.setattr(_record_kernels, "scan_records", broken)


def test_an_exception_of_our_own_code_is_not_called_damage(tmp_path, monkeypatch):
    """What issue 14 saw: a compile-cache RuntimeError inside the record kernel reported as
    'the file is damaged: ... corrupted record (opcode 0x06): RuntimeError(...)'."""
    path = _log(tmp_path / "a.mcap", 10)
    _fail_with(monkeypatch, RuntimeError("cannot cache function '_mul64': no locator available"))
    for read in (read_log, inspect_log, lambda p: list(iter_log_messages(p))):
        with pytest.raises(RuntimeError, match="cannot cache function"):
            read(path)


def test_an_exception_of_our_own_code_is_an_internal_error_in_the_cli(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from sbc_cli.cli.app import app

    path = _log(tmp_path / "a.mcap", 10)
    _fail_with(monkeypatch, TypeError("a bug"))
    r = CliRunner().invoke(app, ["inspect", str(path)])
    assert r.exit_code == 1
    assert "internal error: TypeError: a bug" in r.output and "damaged" not in r.output, r.output


def test_a_memory_error_is_named_not_called_damage(tmp_path, monkeypatch):
    path = _log(tmp_path / "a.mcap", 10)
    _fail_with(monkeypatch, MemoryError())
    for read in (read_log, inspect_log):
        with pytest.raises(LogError, match="not enough memory to read it: 0 messages read") as err:
            read(path)
        assert "damaged" not in str(err.value)


def test_a_memory_error_while_decompressing_names_the_chunk(tmp_path, monkeypatch):
    path = _log(tmp_path / "a.mcap", 10)

    def no_memory(chunk, declared, partial):
        raise MemoryError()

    monkeypatch.setattr(chunk_module, "_decompress", no_memory)
    with pytest.raises(LogError, match=r"chunk at byte offset \d+ declares \d+ bytes decompressed; not enough memory"):
        read_log(path)


def test_content_errors_are_what_mcap_raises_on_bad_bytes():
    """The exceptions called damage: mcap's own, struct's and UTF-8's; not RuntimeError, TypeError, MemoryError."""
    from mcap.exceptions import EndOfFile

    errors = scan_module.CONTENT_ERRORS
    assert issubclass(EndOfFile, errors) and not issubclass(MemoryError, errors)
    assert not any(issubclass(e, errors) for e in (RuntimeError, TypeError, AttributeError, IndexError))


# ----------------------------------------------------------------------------- records that are read


def test_unneeded_records_are_skipped_and_attachments_counted(tmp_path):
    """An attachment and an unknown opcode (0x80) after the header: skipped, the attachment counted
    (test_hostile_logs.py: a 9 GiB one, under a 3 GiB memory limit)."""
    import mcap_craft as craft

    path = _log(tmp_path / "a.mcap", 10)
    head, tail = craft.attachment_head(5000)
    unknown = bytes([0x80]) + (3000).to_bytes(8, "little") + bytes(3000)
    out = craft.with_record_after_header(path, tmp_path / "b.mcap", head + bytes(5000) + tail + unknown)
    info = inspect_log(out)
    assert info["attachments"] == 1 and info["attachment_bytes"] == len(head) - 9 + 5000 + len(tail)
    assert info["message_count"] == 30 and info["warnings"] == []
    np.testing.assert_array_equal(read_log(out).pose_time_ns, read_log(path).pose_time_ns)


def test_a_record_longer_than_the_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    path = _log(tmp_path / "a.mcap", 10)
    monkeypatch.setattr(scan_module, "MAX_RECORD_BYTES", 100)  # the chunk is longer
    with pytest.raises(LogError, match=r"record \(opcode 0x06\) at byte offset \d+ is \d+ bytes long \(limit 100\)"):
        read_log(path)


# ----------------------------------------------------------------------------- quaternions


def test_usable_quaternions():
    q = np.array(
        [
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, 0.0, 0.0],
            [1e-13, 0.0, 0.0, 0.0],  # shorter than 1e-12
            [1e-12, 0.0, 0.0, 0.0],
            [1e200, 0.0, 0.0, 0.0],  # its square overflows
            [1e150, 1e150, 0.0, 0.0],
            [np.nan, 0.0, 0.0, 1.0],
            [np.inf, 0.0, 0.0, 1.0],
        ]
    )
    np.testing.assert_array_equal(usable_quaternions(q), [True, False, False, True, False, True, False, False])
    assert usable_quaternions(q.reshape(2, 4, 4)).shape == (2, 4)


def test_a_quaternion_too_long_to_normalise_is_refused():
    """Before: (1e200, 0, 0, 0) normalised to zero and gave the zero matrix as its rotation."""
    from sbc_cli.errors import InputError

    with pytest.raises(InputError, match="too long to normalise"):
        rotation_from_quaternion([1e200, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(rotation_from_quaternion([1e150, 0.0, 0.0, 0.0]), np.eye(3))
