"""Every kind of file sbc writes, read by readers sbc did not write.

The outputs: ``LogWriter`` logs with every writer method, in both encodings and with each chunk
compression (zstd, lz4, none; small chunks, so that there are several), ``simulate`` in both
encodings, ``replay`` outputs of both, and an experiment trial's log. The readers:

* the MCAP specification itself, record by record (``tests/mcap_spec.py``);
* the official Python ``mcap`` reader: ``make_reader(validate_crcs=True)`` through the summary
  and indexes, and ``StreamReader(validate_crcs=True)`` over every record; ``mcap_ros2``'s decoder
  for every CDR message; ``jsonschema`` for every JSON message against its channel's schema;
* ``rosbags``' AnyReader (rosbag2's reader in Python) on the ROS 2 outputs;
* the TypeScript readers Foxglove uses (``tests/interop/read_mcap.mjs``: ``@mcap/core``'s indexed
  and stream readers, Foxglove's channel parsing, ``@foxglove/rosmsg2-serialization``), when
  node and the packages are installed (``make interop``).

The decoded values are compared with what sbc meant to write: the known inputs of the writer
logs, and across readers for the simulated and replayed flights.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap_spec import profile_problems, spec_problems

INTEROP = Path(__file__).parent / "interop"
T0 = 1_700_000_000 * 10**9
DT = 50_000_000
K = 40  # messages per batch topic in the writer logs: more than one chunk at 4 KiB


def _writer_log(path: Path, encoding: str, compression: str) -> dict:
    """A log with every writer method and known values; returns what was written, by topic."""
    from sbc_cli.logs import LogWriter

    rng = np.random.default_rng(7)
    times = T0 + DT * np.arange(K)
    pos = rng.normal(size=(K, 3))
    vel = rng.normal(size=(K, 3))
    quat = np.array([0.0, 0.0, math.sin(0.2), math.cos(0.2)])
    d = rng.uniform(0.1, 3.0, K)
    d[::5] = np.nan  # no gate in view
    modified = rng.uniform(size=K) < 0.5
    with LogWriter(path, encoding, compression=compression, chunk_size=4096) as w:
        if encoding == "ros2":
            w.write_gate_error_bounds((0.25, 0.25, 0.15), 8.0)
        w.write_gate_truth(int(times[0]), [0, 1], pos[:2], [quat, quat])
        for i in range(K):
            w.write_pose(int(times[i]), pos[i], quat)
            w.write_gate_estimate(
                int(times[i]), 3, pos[i] + 1, quat, "drone", translation_bound_m=(0.25, 0.25, 0.15), yaw_bound_deg=8.0
            )
        w.write_command(int(times[0]), vel[0], "body")
        w.write_commands(times[1:], vel[1:], "body")
        w.write_safe_commands(times, vel * 0.5, "body")
        w.write_diagnostics_batch(
            times,
            d_m=d,
            h=d * d - 0.09,
            margin=d - 1.0,
            modified=modified,
            feasible=True,
            status=np.where(np.isnan(d), "NO_GATE", np.where(modified, "MODIFIED", "UNMODIFIED")),
            gate_id=np.where(np.isnan(d), -1, 3),
        )
        w.write_scene_arrows_batch(times, pos, vel, vel * 0.5)
    return {"times": times, "pos": pos, "vel": vel, "quat": quat, "d": d, "modified": modified}


def _flights(tmp: Path) -> dict:
    """name -> (path, what was written or None)."""
    from sbc_cli.maps.build import build_map
    from sbc_cli.maps.sample import DistanceMap
    from sbc_cli.replay import replay_log
    from sbc_cli.sim.experiment import TrialSpec, run_trial
    from sbc_cli.sim.simulator import simulate

    out = {}
    for encoding in ("json", "ros2"):
        for compression in ("zstd", "lz4", "none"):
            p = tmp / f"writer-{encoding}-{compression}.mcap"
            out[p.stem] = (p, _writer_log(p, encoding, compression))
    gate = build_map(tmp / "gate.h5", resolution_m=0.1).path
    for encoding in ("json", "ros2"):
        sim = tmp / f"simulate-{encoding}.mcap"
        simulate(sim, laps=1, encoding=encoding)
        out[sim.stem] = (sim, None)
        rep = tmp / f"replay-{encoding}.mcap"
        replay_log(sim, gate, out=rep, allow_unchecked=True)
        out[rep.stem] = (rep, None)
    maps = {"raw": DistanceMap.load(gate), "inflated": DistanceMap.load(gate)}
    spec = TrialSpec(
        level_m=1.0,
        level_index=2,
        track_index=0,
        method="sbc",
        seed=0,
        laps=1,
        gamma_per_s=10.0,
        radius_m=0.3,
        alpha_mps=5.0,
        body_radius_m=0.25,
    )
    trial = run_trial(spec, maps)
    p = tmp / trial.log_name
    p.write_bytes(trial.log_bytes)
    out["experiment"] = (p, None)
    return out


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    return _flights(tmp_path_factory.mktemp("interop"))


NAMES = [f"writer-{e}-{c}" for e in ("json", "ros2") for c in ("zstd", "lz4", "none")]
NAMES += ["simulate-json", "simulate-ros2", "replay-json", "replay-ros2", "experiment"]


def _plain(obj):
    """mcap_ros2's decoded message as plain dicts and lists."""
    if hasattr(obj, "__slots__"):
        return {k: _plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj


def python_read(path: Path) -> dict:
    """Everything the official Python readers say about ``path``."""
    from jsonschema import Draft202012Validator
    from mcap.reader import make_reader
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        header = reader.get_header()
        indexed = []
        validators = {}
        for schema, channel, m in reader.iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                decoded = json.loads(m.data)
                if schema.id not in validators:
                    validators[schema.id] = Draft202012Validator(json.loads(schema.data))
                errors = [e.message for e in validators[schema.id].iter_errors(decoded)]
                assert not errors, f"{channel.topic}: {errors[:3]}"
            else:
                decoded = _plain(factory.decoder_for(channel.message_encoding, schema)(m.data))
            indexed.append((channel.topic, m.sequence, m.log_time, m.publish_time, decoded))
        file_order = [(c.topic, m.sequence, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {r.name: r.metadata for r in reader.iter_metadata()}
    with open(path, "rb") as f:
        kinds, streamed, channels = Counter(), [], {}
        for record in StreamReader(f, validate_crcs=True).records:
            kinds[type(record).__name__] += 1
            if isinstance(record, Channel):
                channels.setdefault(record.id, record)
            if isinstance(record, Message):
                streamed.append((channels[record.channel_id].topic, record.sequence, record.log_time))
            assert not isinstance(record, Schema) or record.id != 0
    return {
        "header": header,
        "summary": summary,
        "messages": indexed,
        "file_order": file_order,
        "streamed": streamed,
        "records": kinds,
        "metadata": metadata,
    }


@pytest.fixture(scope="module")
def read(flights):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = python_read(flights[name][0])
        return cache[name]

    return get


@pytest.mark.parametrize("name", NAMES)
def test_the_specification(flights, read, name):
    """Every index record says what the data section holds; the profile's rules are kept."""
    path = flights[name][0]
    assert spec_problems(path) == []
    r = read(name)
    channels = []
    for ch in r["summary"].channels.values():
        s = r["summary"].schemas.get(ch.schema_id)
        assert s is not None, f"{ch.topic} has no schema"  # rosbag2: "Could not find schema for topic"
        channels.append((ch.topic, ch.message_encoding, s.name, s.encoding, s.data))
    assert profile_problems(r["header"].profile, channels) == []
    # publish time: when the message was sent; sbc writes the log time (the spec's "if not available")
    for _topic, _seq, log_time, publish_time, _ in r["messages"]:
        assert publish_time == log_time
    # sequence numbers count each channel's messages from 0, in file order
    by_topic: dict[str, list] = {}
    for topic, seq, _ in r["file_order"]:
        by_topic.setdefault(topic, []).append(seq)
    for topic, seqs in by_topic.items():
        assert seqs == list(range(len(seqs))), topic


def test_the_oracle_catches_a_wrong_index(flights, tmp_path):
    """A statistics record that lies (one message too many) and a chunk whose records were
    changed after its CRC was taken are both reported."""
    import struct

    path = flights["writer-json-none"][0]
    data = bytearray(path.read_bytes())
    footer = len(data) - 8 - 29
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    at = summary_start
    while data[at] != 0x0B:  # the Statistics record
        at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
    struct.pack_into("<Q", data, at + 9, struct.unpack_from("<Q", data, at + 9)[0] + 1)
    bad = tmp_path / "stats.mcap"
    bad.write_bytes(bytes(data))
    assert any("Statistics" in p for p in spec_problems(bad))
    data = bytearray(path.read_bytes())
    i = data.index(b'"frame_id":"world"')  # inside an uncompressed chunk
    data[i + 12] = ord("W")
    bad.write_bytes(bytes(data))
    assert any("uncompressed_crc" in p for p in spec_problems(bad))


@pytest.mark.parametrize("name", NAMES)
def test_the_official_python_reader(read, name):
    """The indexed and the streaming reader see the same messages, as many as the statistics say."""
    r = read(name)
    stats = r["summary"].statistics
    assert len(r["messages"]) == stats.message_count == r["records"]["Message"]
    assert sorted(r["streamed"]) == sorted(r["file_order"])
    assert r["streamed"] == r["file_order"]
    counts = Counter(t for t, *_ in r["messages"])
    assert {r["summary"].channels[c].topic: n for c, n in stats.channel_message_counts.items()} == dict(counts)
    assert stats.message_start_time == min(m[2] for m in r["messages"])
    assert stats.message_end_time == max(m[2] for m in r["messages"])
    assert r["metadata"]["sbc.log"]["format"] == "sbc-flight-log"


def _by_topic(messages) -> dict:
    out: dict[str, list] = {}
    for topic, _seq, _t, _p, decoded in messages:
        out.setdefault(topic, []).append(decoded)
    return out


def _vec(d):
    return [d["x"], d["y"], d["z"]]


def _stamp_ns(stamp) -> int:
    return stamp["sec"] * 10**9 + stamp.get("nanosec", stamp.get("nsec"))


@pytest.mark.parametrize("name", [n for n in NAMES if n.startswith("writer-")])
def test_the_values_are_what_was_written(flights, read, name):
    """Commands, safe commands, poses, gate estimates, diagnostics and arrows decode to the inputs."""
    _, want = flights[name]
    msgs = _by_topic(read(name)["messages"])
    ros = "ros2" in name
    times = want["times"]
    cmds = msgs["/policy/cmd"]
    assert [_stamp_ns(m["header"]["stamp"] if ros else m["timestamp"]) for m in cmds] == times.tolist()
    field = (lambda m: _vec(m["twist"]["linear"])) if ros else (lambda m: _vec(m["linear"]))
    assert np.array([field(m) for m in cmds]).tolist() == want["vel"].tolist()
    assert np.array([field(m) for m in msgs["/sbc/safe_cmd"]]).tolist() == (want["vel"] * 0.5).tolist()
    # sbc's JSON schema names the frame "body"; ROS 2 messages are in the REP 105 body frame, base_link
    assert {m["header"]["frame_id"] if ros else m["frame_id"] for m in cmds} == {"base_link" if ros else "body"}
    poses = msgs["/drone/pose"]
    assert np.array([_vec(m["pose"]["position"]) for m in poses]).tolist() == want["pos"].tolist()
    # ROS 2: one topic per gate (the id is the topic's), frame_id the frame the pose is in
    gates = msgs["/perception/gate/gate_3" if ros else "/perception/gate"]
    assert {m["header"]["frame_id"] if ros else m["frame_id"] for m in gates} == {"base_link" if ros else "drone"}
    assert np.array([_vec(m["pose"]["position"]) for m in gates]).tolist() == (want["pos"] + 1).tolist()
    diag = msgs["/sbc/diagnostics"]
    assert len(diag) == len(times)
    for m, d, mod in zip(diag, want["d"], want["modified"], strict=True):
        assert m["status"] == ("NO_GATE" if math.isnan(d) else "MODIFIED" if mod else "UNMODIFIED")
        if math.isnan(d):  # unknown: NaN in CDR, left out in JSON
            assert math.isnan(m["d_m"]) if ros else "d_m" not in m
            assert m["gate_id"] == -1
        else:
            assert (m["d_m"], m["h"], m["margin"]) == (d, d * d - 0.09, d - 1.0)
            assert m["modified"] == bool(mod) and m["feasible"] is True and m["gate_id"] == 3
    arrows = msgs["/sbc/arrows"]
    for m, p, v in zip(arrows, want["pos"], want["vel"], strict=True):
        if ros:  # visualization_msgs/MarkerArray: ARROW markers from tail to tip
            nominal, safe = m["markers"]
            assert (nominal["ns"], safe["ns"], nominal["type"], nominal["header"]["frame_id"]) == (
                "cmd/nominal",
                "cmd/safe",
                0,
                "world",
            )
            tail, tip = (np.array(_vec(q)) for q in nominal["points"])
            assert tail.tolist() == p.tolist()
            assert tip - tail == pytest.approx(0.25 * v)
            continue
        nominal, safe = m["entities"]
        assert nominal["id"] == "cmd/nominal" and safe["id"] == "cmd/safe"
        assert _vec(nominal["arrows"][0]["pose"]["position"]) == p.tolist()
        length = nominal["arrows"][0]["shaft_length"] + nominal["arrows"][0]["head_length"]
        assert length == pytest.approx(0.25 * float(np.linalg.norm(v)))


@pytest.mark.parametrize("name", ["replay-json", "replay-ros2"])
def test_replay_outputs_agree_with_their_input(read, name):
    """One safe command, diagnostics message and arrows update per input command, at its time;
    a command is modified exactly when the safe command differs from the nominal one."""
    r = read(name)
    by = {}
    for topic, _seq, t, _p, decoded in r["messages"]:
        by.setdefault(topic, []).append((t, decoded))
    cmd_times = [t for t, _ in by["/policy/cmd"]]
    for topic in ("/sbc/safe_cmd", "/sbc/diagnostics", "/sbc/arrows"):
        assert [t for t, _ in by[topic]] == cmd_times, topic
    ros = name.endswith("ros2")
    field = (lambda m: _vec(m["twist"]["linear"])) if ros else (lambda m: _vec(m["linear"]))
    nominal = np.array([field(m) for _, m in by["/policy/cmd"]])
    safe = np.array([field(m) for _, m in by["/sbc/safe_cmd"]])
    modified = np.array([m["modified"] for _, m in by["/sbc/diagnostics"]])
    assert modified.any()
    differs = np.linalg.norm(safe - nominal, axis=1) > 1e-9
    assert (differs == modified).all()


def _rosbags_read(path: Path) -> list:
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.append((conn.topic, t, reader.deserialize(raw, conn.msgtype)))
    return out


def _rosbags_plain(obj):
    import dataclasses

    if dataclasses.is_dataclass(obj):  # its fields, without the message's constants (upper case in ROS 2)
        names = [f.name for f in dataclasses.fields(obj) if f.name != "__msgtype__" and not f.name.isupper()]
        return {k: _rosbags_plain(getattr(obj, k)) for k in names}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [_rosbags_plain(v) for v in obj]
    return obj


@pytest.mark.parametrize("name", [n for n in NAMES if "ros2" in n])
def test_rosbags_reads_the_ros2_outputs(flights, read, name):
    """rosbags' AnyReader (the rosbag2 reader in Python) opens every ROS 2 output and decodes
    every message to what mcap_ros2 decodes."""
    got = _rosbags_read(flights[name][0])
    want = [(t, lt, d) for t, _s, lt, _p, d in read(name)["messages"]]
    assert len(got) == len(want)
    key = lambda m: (m[1], m[0])  # noqa: E731 - both in log-time order; ties by topic
    for (topic, t, msg), (wtopic, wt, wmsg) in zip(sorted(got, key=key), sorted(want, key=key), strict=True):
        assert (topic, t) == (wtopic, wt)
        assert _same(_rosbags_plain(msg), wmsg), (topic, t)


def test_rosbags_refuses_json_logs_by_profile(flights):
    """rosbags reads ROS bags only: a JSON log is refused for its profile, not misread."""
    from rosbags.highlevel import AnyReaderError

    with pytest.raises(AnyReaderError, match="ros2"):
        _rosbags_read(flights["simulate-json"][0])


def test_a_simulated_ros2_log_keeps_the_ros_conventions(flights, read):
    """``sbc simulate --encoding ros2`` read by rosbags' AnyReader and mcap_ros2: each gate estimate is a
    PoseStamped on ``/perception/gate/gate_<id>`` in ``base_link`` (the FLU body frame, REP 105), the drone
    pose is in ``world``, the commands in ``base_link``; the true gates are one TFMessage on ``/tf_static``,
    ``world -> gate_<id>`` at the JSON twin's true poses. No frame_id names a gate: identity is the topic's
    or the TF child's."""
    import re

    path = flights["simulate-ros2"][0]
    got = _rosbags_read(path)
    frames: dict[str, set] = {}
    for topic, _t, msg in got:
        if hasattr(msg, "header"):
            frames.setdefault(topic, set()).add(msg.header.frame_id)
    gate_topics = sorted(t for t in frames if t.startswith("/perception/gate"))
    assert len(gate_topics) >= 2 and all(re.fullmatch(r"/perception/gate/gate_\d+", t) for t in gate_topics)
    assert all(frames[t] == {"base_link"} for t in gate_topics)
    assert frames["/drone/pose"] == {"world"} and frames["/policy/cmd"] == {"base_link"}
    assert not any("gate" in f for names in frames.values() for f in names)
    static = [msg for topic, _t, msg in got if topic == "/tf_static"]
    assert len(static) == 1 and "/truth/gates" not in frames and "/tf" not in frames
    tf = {(x.header.frame_id, x.child_frame_id): x.transform for x in static[0].transforms}
    truth = _by_topic(read("simulate-json")["messages"])["/truth/gates"][0]["gates"]
    assert set(tf) == {("world", f"gate_{g['gate_id']}") for g in truth}
    for g in truth:
        t = tf[("world", f"gate_{g['gate_id']}")]
        assert [t.translation.x, t.translation.y, t.translation.z] == _vec(g["pose"]["position"])
        q = g["pose"]["orientation"]
        assert [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w] == [q["x"], q["y"], q["z"], q["w"]]
    # mcap_ros2 decodes the same TF message
    (ros_tf,) = _by_topic(read("simulate-ros2")["messages"])["/tf_static"]
    assert [(x["header"]["frame_id"], x["child_frame_id"]) for x in ros_tf["transforms"]] == list(tf)


def _replay_cli(*args) -> dict:
    from typer.testing import CliRunner

    from sbc_cli.cli.app import app

    res = CliRunner().invoke(app, ["replay", *map(str, args), "--json", "--allow-unchecked", "--force"])
    assert res.exit_code == 0, res.output
    (report,) = json.loads(res.stdout)
    return report


def _same_report(a, b, where=""):
    """Equal reports: the same keys and values, floats within 1e-12 (a TF quaternion is renormalised)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            _same_report(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_report(x, y, f"{where}/{i}")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-12, nan_ok=True), where
    else:
        assert a == b, where


def test_sbc_replay_of_a_simulated_ros2_log_needs_no_flags(flights, tmp_path):
    """``sbc replay`` of ``sbc simulate --encoding ros2`` (the default topics: the per-gate estimates,
    the /tf_static truth) reports what it reports of the JSON log of the same seed; so does the command
    ``sbc inspect`` suggests for it."""
    from typer.testing import CliRunner

    from sbc_cli.cli.app import app

    ros, js = flights["simulate-ros2"][0], flights["simulate-json"][0]
    gate = ros.parent / "gate.h5"
    want = _replay_cli(js, "--map", gate, "-o", tmp_path / "j.mcap")
    got = _replay_cli(ros, "--map", gate, "-o", tmp_path / "r.mcap")
    assert want["checked_steps"] > 0 and want["truth"] and got["truth"]["per_gate"]
    for report in (want, got):
        report.pop("log"), report.pop("output")
    _same_report(want, got)
    res = CliRunner().invoke(app, ["inspect", str(ros), "--json"])
    assert res.exit_code == 0, res.output
    suggested = json.loads(res.stdout)["suggested_command"]
    assert "--gate-topic '/perception/gate/*'" in suggested and "--gate-frames 'gate_*'" in suggested
    import shlex

    words = shlex.split(suggested)[3:]
    words = words[: words.index("-o")]
    again = _replay_cli(ros, *words, "--map", gate, "-o", tmp_path / "s.mcap")
    again.pop("log"), again.pop("output")
    _same_report(want, again)


def _node_ready() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed"
    for package in ("@mcap/core", "@mcap/nodejs", "@foxglove/rosmsg2-serialization", "@foxglove/schemas"):
        if not (INTEROP / "node_modules" / package / "package.json").exists():
            return f"{package} is not installed in tests/interop (run `make interop`)"
    return None


@pytest.fixture(scope="module")
def foxglove(flights):
    reason = _node_ready()
    if reason:
        pytest.skip(reason)
    cache = {}

    def get(name):
        if name not in cache:
            res = subprocess.run(
                ["node", str(INTEROP / "read_mcap.mjs"), str(flights[name][0])],
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
            assert res.returncode == 0, res.stderr
            cache[name] = json.loads(res.stdout)
        return cache[name]

    return get


def _from_node(value):
    """The node script's JSON back to Python values (NaN / infinities and 64-bit integers as strings)."""
    if isinstance(value, dict):
        return {k: _from_node(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_from_node(v) for v in value]
    if value in ("NaN", "Infinity", "-Infinity"):
        return float(value.replace("Infinity", "inf"))
    return value


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, an integer-valued float equal to its int (JSON has one number type)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, str) and isinstance(b, int) and not isinstance(b, bool):
        return a == str(b)  # a 64-bit integer the node script wrote as digits
    return a == b


@pytest.mark.parametrize("name", NAMES)
def test_the_foxglove_readers(read, foxglove, name):
    """@mcap/core's indexed and stream readers (CRCs checked) and Foxglove's channel parsing
    accept the file and decode every message as the Python readers do."""
    fox = foxglove(name)
    assert fox["problems"] == []
    py = read(name)
    idx = fox["indexed"]
    stats = py["summary"].statistics
    assert int(idx["statistics"]["messageCount"]) == stats.message_count
    assert len(idx["chunk_indexes"]) == len(py["summary"].chunk_indexes)
    assert {c["topic"]: c["message_encoding"] for c in idx["channels"]} == {
        c.topic: c.message_encoding for c in py["summary"].channels.values()
    }
    # log-time order: the indexed readers agree message for message (ties in any order)
    key = lambda m: (m[2], m[0], m[1])  # noqa: E731
    want = sorted(py["messages"], key=key)
    got = sorted(
        (
            (m["topic"], m["sequence"], int(m["log_time"]), int(m["publish_time"]), _from_node(m["decoded"]))
            for m in idx["messages"]
        ),
        key=key,
    )
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g[:4] == w[:4]
        assert _same(g[4], w[4]), (g, w)
    stream = [(m["topic"], m["sequence"], int(m["log_time"])) for m in fox["stream"]["messages"]]
    assert stream == py["file_order"]
