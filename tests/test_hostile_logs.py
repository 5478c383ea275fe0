"""The hostile-input suite for flight logs: crafted MCAP files through ``sbc inspect`` and ``sbc replay``
in a subprocess, under the memory and time limits of ``tests/hostile.py``.

Each case of issue 14's MCAP list: a result, or one ``error:`` line naming the file and what is wrong;
never "damaged" for what is not damage, never an internal error, and bounded memory and time. The
files are written by mcap's own writer and records (``tests/mcap_craft.py``), or byte by byte.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from pathlib import Path

import mcap_craft as craft
import pytest
from hostile import REPO, assert_one_line_error, run_sbc

from sbc_cli.gate import GateSpec
from sbc_cli.maps.build import build_map

SAMPLE = REPO / "samples" / "log.mcap"
#: a crafted log is refused or read within this (the machine's load aside: inputs are small)
READ_WITHIN_S = 60.0


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """m.h5 (the square gate at 0.3 m), log.mcap (the sample flight) and the crafted logs."""
    d = tmp_path_factory.mktemp("hostile-logs")
    build_map(d / "m.h5", gate=GateSpec(), resolution_m=0.3)
    shutil.copy(SAMPLE, d / "log.mcap")
    return d


def _replay(folder: Path, *logs_and_options):
    t0 = time.monotonic()
    r = run_sbc("replay", *logs_and_options, "--map", folder / "m.h5", cwd=folder, timeout_s=READ_WITHIN_S)
    return r, time.monotonic() - t0


def _warnings(r) -> list[str]:
    return [line for line in r.stderr.splitlines() if line.startswith("warning:")]


def _assert_read_with_one_warning(r, *words) -> str:
    """Exit 0, no traceback, exactly one warning, naming each of ``words``; return it."""
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "error" not in r.stderr, r.stderr
    (warning,) = _warnings(r)
    for word in words:
        assert word in warning, (word, warning)
    return warning


def _edit(topic: str, index: int, change):
    """An edit for craft.rewrite: ``change(payload dict, log_time) -> (log_time, payload)`` on one message."""

    def edit(t, k, log_time, data):
        if t == topic and k == index:
            log_time, payload = change(json.loads(data), log_time)
            return log_time, json.dumps(payload).encode()
        return log_time, data

    return edit


# ----------------------------------------------------------------------------- decompression bombs


@pytest.mark.parametrize("command", ["inspect", "replay"])
def test_a_chunk_of_a_gigabyte_of_empty_records_is_refused_in_bounded_memory(folder, command):
    """One lz4 chunk that decompresses to just under 1 GiB of 9-byte empty records (119 M of them):
    before, 7.5 GiB RSS, then MemoryError reported as a damaged file. Now refused after 4 M records
    (about 40 MiB decompressed), as a bomb, under a 3 GiB address-space limit."""
    bomb = folder / "bomb.mcap"
    if not bomb.exists():
        craft.lz4_bomb(bomb)
    args = [command, bomb] if command == "inspect" else ["replay", bomb, "--map", folder / "m.h5"]
    r = run_sbc(*args, cwd=folder, timeout_s=READ_WITHIN_S)
    line = assert_one_line_error(r, "bomb.mcap", "holds more than 4194304 records", "decompression bomb", code=1)
    assert "damaged" not in line and "MemoryError" not in line, line


# ----------------------------------------------------------------------------- attachments


@pytest.fixture(scope="module")
def sparse_log(folder) -> Path:
    """The sample log with a 9 GiB attachment after its header: a hole in a sparse file."""
    path = craft.sparse_attachment(SAMPLE, folder / "attached.mcap", size=9 << 30)
    if os.stat(path).st_blocks * 512 > 1 << 30:  # a file system without holes: 9 GiB written
        path.unlink()
        pytest.skip("this file system does not keep sparse files sparse")
    return path


def test_inspect_skips_a_huge_attachment_and_counts_it(sparse_log):
    r = run_sbc("inspect", sparse_log, "--json", timeout_s=READ_WITHIN_S)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["attachments"] == 1 and info["attachment_bytes"] > 9 << 30
    assert info["message_count"] == 2240 and info["warnings"] == []


def test_replay_skips_a_huge_attachment(folder, sparse_log):
    """Before: internal error: MemoryError (the attachment was read into memory)."""
    r, _ = _replay(folder, sparse_log, "--json")
    assert r.returncode == 0, r.stderr
    assert not _warnings(r), r.stderr
    assert json.loads(r.stdout)


def test_a_huge_record_that_must_be_read_is_refused(folder, tmp_path):
    """A metadata record (read, unlike an attachment) of 1.5 GiB, sparse: refused by its length."""
    head, tail = craft.attachment_head(3 << 29)
    head = bytes([0x0C]) + head[1:]  # the same framing with the metadata opcode: its length is what counts
    path = tmp_path / "meta.mcap"
    data = SAMPLE.read_bytes()
    at = craft._header_end(data)
    with open(path, "wb") as f:
        f.write(data[:at] + head)
        f.seek(3 << 29, 1)
        f.write(tail + data[at:])
    r = run_sbc("inspect", path, timeout_s=READ_WITHIN_S)
    assert_one_line_error(r, "meta.mcap", "opcode 0x0c", "refusing to read it", code=1)


# ----------------------------------------------------------------------------- times


def test_a_log_time_past_int64_is_skipped_and_counted(folder):
    """log_time = 2**64 - 1 on the last pose: before, internal error: OverflowError."""
    path = craft.rewrite(SAMPLE, folder / "late.mcap", _edit("/drone/pose", 746, lambda p, t: (2**64 - 1, p)))
    r, _ = _replay(folder, path)
    _assert_read_with_one_warning(r, "late.mcap", "skipped 1 messages with log times past the int64")
    r = run_sbc("inspect", path, "--json", timeout_s=READ_WITHIN_S)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["end_time_ns"] < 2**63 and info["message_count"] == 2239
    assert any("int64" in w for w in info["warnings"])


# ----------------------------------------------------------------------------- quaternions


def _pose_quaternion(q):
    def change(p, t):
        p["pose"]["orientation"] = dict(zip("xyzw", q))
        return t, p

    return change


def test_bad_quaternions_are_skipped_and_counted_with_the_file_and_message_named(folder):
    """One zero quaternion among the 747 poses of the sample log (before: the whole replay aborted
    with a message naming neither file nor message), one NaN quaternion (skipped and counted
    before too), a gate estimate's zero quaternion and a ROS 2 pose's: each log is replayed, with
    one warning naming its file, topic, reason and first message. One replay of the four logs."""
    zero, nan = (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, math.nan)
    logs = {
        craft.rewrite(SAMPLE, folder / "q-zero.mcap", _edit("/drone/pose", 100, _pose_quaternion(zero))): (
            "/drone/pose: zero-length quaternion",
            "message 100 at 1700000005.000000000 s",
        ),
        craft.rewrite(SAMPLE, folder / "q-nan.mcap", _edit("/drone/pose", 100, _pose_quaternion(nan))): (
            "/drone/pose: non-finite values",
            "message 100 at 1700000005.000000000 s",
        ),
        craft.rewrite(SAMPLE, folder / "q-gate.mcap", _edit("/perception/gate", 7, _pose_quaternion(zero))): (
            "/perception/gate: zero-length quaternion",
            "message 7 at",
        ),
        craft.ros2_log(folder / "q-ros2.mcap", pose_quat_xyzw=lambda k: zero if k == 3 else (0, 0, 0, 1)): (
            "/drone/pose: zero-length quaternion",
            "message 3 at",
        ),
    }
    r, _ = _replay(folder, *logs, "--json")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "error" not in r.stderr, r.stderr
    warnings = _warnings(r)
    assert len(warnings) == len(logs), r.stderr
    for path, words in logs.items():
        (warning,) = [w for w in warnings if f"{path.name}:" in w]
        assert "skipped 1 messages on " + words[0] in warning and words[1] in warning, warning
    assert len(json.loads(r.stdout)) == len(logs)


# ----------------------------------------------------------------------------- gate ids


GATE_IDS = [1e30, -3, 1.5, 10**25, 1000]


def test_gate_ids_that_are_not_small_whole_numbers_are_skipped_and_counted(folder):
    """Before: gate_id = 1e30 was cast to -2**63 and used as a gate. One replay of a log per id."""

    def with_id(gate_id):
        def change(p, t):
            p["gate_id"] = gate_id
            return t, p

        return change

    logs = [
        craft.rewrite(SAMPLE, folder / f"gate-{k}.mcap", _edit("/perception/gate", 100, with_id(g)))
        for k, g in enumerate(GATE_IDS)
    ]
    r, _ = _replay(folder, *logs, "--json")
    assert r.returncode == 0, r.stderr
    warnings = _warnings(r)
    for path, gate_id in zip(logs, GATE_IDS):
        (warning,) = [w for w in warnings if f"{path.name}:" in w]
        assert f"gate id {float(gate_id):g} is not a whole number in 0..999" in warning, warning
        assert "skipped 1 messages on /perception/gate" in warning and "message 100 at" in warning, warning
    for report in json.loads(r.stdout):
        assert sorted(report["per_gate"]) == [str(g) for g in range(8)], report["per_gate"]


def test_a_ros2_gate_frame_with_a_huge_id(folder):
    """``drone/gate_<30 digits>`` (before: an OverflowError in the column reader) and ``drone/gate_12345678901``."""
    frames = {5: "drone/gate_" + "9" * 30, 6: "drone/gate_12345678901"}
    path = craft.ros2_log(folder / "ros-gate.mcap", gate_frame=lambda k: frames.get(k, "drone/gate_0"))
    r, _ = _replay(folder, path)
    assert r.returncode == 0, r.stderr
    (warning,) = _warnings(r)
    assert "skipped 2 messages on /perception/gate" in warning and "message 5" in warning, warning
