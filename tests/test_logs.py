"""Flight-log I/O: round trips in both encodings, bad logs, schema validity, inspect."""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
from log_oracles import arrows_payload, command_payload, diagnostics_payload

from sbc_cli.errors import InputError, LogError, OutputExistsError
from sbc_cli.logs import (
    JSON_SCHEMAS,
    ROS2_MSGDEFS,
    LogTopics,
    LogWarning,
    LogWriter,
    inspect_log,
    iter_log_messages,
    load_schema,
    read_log,
)

T0 = 1_700_000_000 * 10**9
DT = 50_000_000
N = 40


# --------------------------------------------------------------------------- helpers


def _validate(value, schema, where="$"):
    """Errors of ``value`` against ``schema``, for the JSON-schema keywords our schemas use."""
    errors = []
    types = schema.get("type")
    if types is not None:
        names = types if isinstance(types, list) else [types]
        checks = {
            "object": lambda v: isinstance(v, dict),
            "array": lambda v: isinstance(v, list),
            "string": lambda v: isinstance(v, str),
            "boolean": lambda v: isinstance(v, bool),
            "null": lambda v: v is None,
            "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        }
        if not any(checks[n](value) for n in names):
            return [f"{where}: {value!r} is not of type {types}"]
    if "const" in schema and value != schema["const"]:
        errors.append(f"{where}: {value!r} != const {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} not in {schema['enum']}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{where}: {value} > maximum {schema['maximum']}")
    if "oneOf" in schema:
        matches = sum(not _validate(value, option, where) for option in schema["oneOf"])
        if matches != 1:
            errors.append(f"{where}: {value!r} matches {matches} of oneOf")
    if isinstance(value, dict):
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{where}: missing required {key!r}")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                errors.extend(_validate(value[key], sub, f"{where}.{key}"))
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            errors.append(f"{where}: fewer than {schema['minItems']} items")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{where}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, item in enumerate(value):
                errors.extend(_validate(item, schema["items"], f"{where}[{i}]"))
    return errors


def _pose_q(i):
    yaw = 0.1 * i
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def _arrays(n=N):
    i = np.arange(n)
    pos = np.stack([0.1 * i, np.sin(i), 2.0 + 0.01 * i], axis=1)
    quat = np.stack([_pose_q(k) for k in i])
    vel = np.stack([np.cos(i), 0.5 * np.ones(n), -0.1 * i], axis=1)
    gate_pos = np.stack([3.0 - 0.05 * i, 0.2 * np.cos(i), 0.1 * np.ones(n)], axis=1)
    gate_q = np.stack([_pose_q(-k) for k in i])
    gate_id = (i // 10) % 8
    return pos, quat, vel, gate_pos, gate_q, gate_id


TRUTH = (
    np.arange(8),
    np.stack([np.arange(8.0), np.ones(8), 2.5 * np.ones(8)], axis=1),
    np.stack([_pose_q(k) for k in range(8)]),
)
BOUNDS = (0.25, 0.2, 0.15)


def _write_log(path, encoding="json", n=N, diagnostics=False, **kw):
    pos, quat, vel, gate_pos, gate_q, gate_id = _arrays(n)
    with LogWriter(path, encoding, **kw) as log:
        if encoding == "ros2":
            log.write_gate_error_bounds(BOUNDS, 8.0)
        log.write_gate_truth(T0, *TRUTH)
        for k in range(n):
            t = T0 + k * DT
            log.write_pose(t, pos[k], quat[k])
            log.write_gate_estimate(
                t,
                gate_id[k],
                gate_pos[k],
                gate_q[k],
                "drone",
                translation_bound_m=BOUNDS,
                yaw_bound_deg=8.0,
            )
            log.write_command(t, vel[k], "body")
            if diagnostics:
                log.write_safe_command(t, 0.5 * vel[k], "body")
                log.write_diagnostics_batch(
                    [t],
                    d_m=1.0 + k,
                    h=float("nan") if k == 0 else 2.0,
                    margin=0.1,
                    modified=bool(k % 2),
                    feasible=True,
                    status="ok",
                    gate_id=int(gate_id[k]),
                )
                log.write_scene_arrows_batch([t], pos[k], vel[k], 0.5 * vel[k])
    return path


def _raw_json_log(path, messages, schemas=None):
    """Write JSON messages [(topic, schema, payload or bytes, t_ns)] with the official writer."""
    from mcap.writer import Writer

    schemas = schemas or {}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channels = {}
        for topic, schema, payload, t in messages:
            if (topic, schema) not in channels:
                enc, text = schemas.get(schema, ("jsonschema", None))
                data = (
                    text
                    if text is not None
                    else (json.dumps(load_schema(schema)).encode() if schema in JSON_SCHEMAS else b"{}")
                )
                sid = w.register_schema(schema, enc, data)
                channels[(topic, schema)] = w.register_channel(topic, "json", sid)
            data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
            w.add_message(channels[(topic, schema)], log_time=t, data=data, publish_time=t)
        w.finish()
    return path


def _cmd(t, x=1.0, frame="body"):
    return (
        "/policy/cmd",
        "sbc.VelocityCommand",
        {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "frame_id": frame,
            "linear": {"x": x, "y": 0.0, "z": 0.0},
        },
        t,
    )


def _pose(t, x=0.0):
    return (
        "/drone/pose",
        "foxglove.PoseInFrame",
        {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "frame_id": "world",
            "pose": {
                "position": {"x": x, "y": 0.0, "z": 1.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        },
        t,
    )


def _gate(t, gid=0):
    return (
        "/perception/gate",
        "sbc.GateEstimate",
        {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "gate_id": gid,
            "frame_id": "drone",
            "pose": {
                "position": {"x": 3.0, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
            "error_bounds": {"translation_m": [0.2, 0.2, 0.1], "yaw_deg": 5.0},
        },
        t,
    )


def _steps(n=5, **over):
    out = []
    for k in range(n):
        t = T0 + k * DT
        out += [_pose(t, 0.1 * k), _gate(t), _cmd(t)]
    return out


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("encoding", ["json", "ros2"])
def test_round_trip_arrays_equal(tmp_path, encoding):
    path = _write_log(tmp_path / f"log_{encoding}.mcap", encoding)
    log = read_log(path)
    pos, quat, vel, gate_pos, gate_q, gate_id = _arrays()
    times = T0 + DT * np.arange(N)
    assert log.encoding == encoding
    assert log.warnings == ()
    np.testing.assert_array_equal(log.pose_time_ns, times)
    np.testing.assert_array_equal(log.pose_position_m, pos)
    np.testing.assert_array_equal(log.pose_quat_xyzw, quat)
    np.testing.assert_array_equal(log.cmd_time_ns, times)
    np.testing.assert_array_equal(log.cmd_velocity_mps, vel)
    assert log.cmd_frame == "body"
    np.testing.assert_array_equal(log.gate_time_ns, times)
    np.testing.assert_array_equal(log.gate_id, gate_id)
    np.testing.assert_array_equal(log.gate_position_m, gate_pos)
    np.testing.assert_array_equal(log.gate_quat_xyzw, gate_q)
    assert log.gate_frame == "drone"
    np.testing.assert_array_equal(log.gate_translation_bound_m, np.tile(BOUNDS, (N, 1)))
    np.testing.assert_array_equal(log.gate_yaw_bound_deg, np.full(N, 8.0))
    assert log.has_truth
    np.testing.assert_array_equal(log.truth_gate_id, TRUTH[0])
    np.testing.assert_array_equal(log.truth_position_m, TRUTH[1])
    if encoding == "json":
        np.testing.assert_array_equal(log.truth_quat_xyzw, TRUTH[2])
    else:  # ROS 2: TF static frames, whose quaternions the TF reader normalises (within an ulp)
        np.testing.assert_allclose(log.truth_quat_xyzw, TRUTH[2], rtol=0, atol=4e-16)
    assert log.pose_time_ns.dtype == np.int64 and log.pose_position_m.shape == (N, 3)
    assert log.command_channel.topic == "/policy/cmd"
    if encoding == "json":
        assert {c.topic for c in log.channels} == {"/drone/pose", "/policy/cmd", "/perception/gate", "/truth/gates"}
    else:  # a PoseStamped topic per gate, the true gates as TF static frames world -> gate_<id>
        gates = {f"/perception/gate/gate_{i}" for i in np.unique(gate_id)}
        assert {c.topic for c in log.channels} == {"/drone/pose", "/policy/cmd", "/tf_static", *gates}
        assert log.cmd_frame_id == "base_link"


@pytest.mark.parametrize("encoding", ["json", "ros2"])
def test_official_reader_reads_our_logs(tmp_path, encoding):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = _write_log(tmp_path / "log.mcap", encoding, diagnostics=True)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == inspect_log(path)["message_count"]
        n = 0
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "cdr":
                decoded = DecoderFactory().decoder_for("cdr", schema)(message.data)
                # a header, TF (transforms with headers), or the filter's outputs: diagnostics (a stamp) and
                # arrows (markers with headers)
                assert any(hasattr(decoded, k) for k in ("header", "transforms", "stamp", "markers"))
            else:
                json.loads(message.data)
            n += 1
    assert n == summary.statistics.message_count


def test_reads_logs_from_the_official_ros2_writer_with_odometry(tmp_path):
    """PoseStamped/TwistStamped/Odometry written directly with mcap_ros2's Writer."""
    from mcap_ros2.writer import Writer

    path = tmp_path / "odom.mcap"
    pos, quat, vel, gate_pos, gate_q, gate_id = _arrays(10)
    with open(path, "wb") as f:
        w = Writer(f)
        odom = w.register_msgdef("nav_msgs/msg/Odometry", ROS2_MSGDEFS["nav_msgs/msg/Odometry"])
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        for k in range(10):
            t = T0 + k * DT
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            xyz = dict(zip("xyz", pos[k].tolist(), strict=True))
            q = dict(zip("xyzw", quat[k].tolist(), strict=True))
            v = dict(zip("xyz", vel[k].tolist(), strict=True))
            msg = {
                "header": {"stamp": stamp, "frame_id": "odom"},
                "child_frame_id": "base_link",
                "pose": {"pose": {"position": xyz, "orientation": q}, "covariance": [0.0] * 36},
                "twist": {
                    "twist": {"linear": v, "angular": {"x": 0, "y": 0, "z": 0}},
                    "covariance": [0.0] * 36,
                },
            }
            w.write_message("/odom", odom, msg, log_time=t)
            w.write_message("/cmd", odom, msg, log_time=t)
            w.write_message(
                "/gate",
                ps,
                {
                    "header": {"stamp": stamp, "frame_id": f"drone/gate_{gate_id[k]}"},
                    "pose": {
                        "position": dict(zip("xyz", gate_pos[k].tolist(), strict=True)),
                        "orientation": dict(zip("xyzw", gate_q[k].tolist(), strict=True)),
                    },
                },
                log_time=t,
            )
        w.finish()
    log = read_log(path, LogTopics(pose="/odom", command="/cmd", gate="/gate", truth=None))
    np.testing.assert_array_equal(log.pose_position_m, pos)
    np.testing.assert_array_equal(log.pose_quat_xyzw, quat)
    np.testing.assert_array_equal(log.cmd_velocity_mps, vel)
    assert log.cmd_frame == "body" and log.gate_frame == "drone"
    np.testing.assert_array_equal(log.gate_id, gate_id)
    assert np.isnan(log.gate_yaw_bound_deg).all()  # no bounds metadata in this file
    assert not log.has_truth


def test_old_sbc_ros2_layout_still_reads_with_the_default_topics(tmp_path):
    """sbc's old ROS 2 layout, written by mcap_ros2's Writer: every estimate on /perception/gate with the id in
    ``header.frame_id`` (``drone/gate_<id>``), a PoseStamped per true gate on /truth/gates (``world/gate_<id>``),
    commands in ``body``. The default topics read it as they read the new layout of sbc's writer (per-gate topics
    in ``base_link``, /tf_static ``world -> gate_<id>``): the same arrays."""
    from mcap_ros2.writer import Writer

    path = tmp_path / "old.mcap"
    pos, quat, vel, gate_pos, gate_q, gate_id = _arrays(N)

    def xyz(v):
        return dict(zip("xyz", np.asarray(v, float).tolist(), strict=True))

    def xyzw(q):
        return dict(zip("xyzw", np.asarray(q, float).tolist(), strict=True))

    def stamped(t, frame, p, q):
        return {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame},
                "pose": {"position": xyz(p), "orientation": xyzw(q)}}  # fmt: skip

    with open(path, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        tw = w.register_msgdef("geometry_msgs/msg/TwistStamped", ROS2_MSGDEFS["geometry_msgs/msg/TwistStamped"])
        for i, p, q in zip(*TRUTH, strict=True):
            w.write_message("/truth/gates", ps, stamped(T0, f"world/gate_{i}", p, q), log_time=T0)
        for k in range(N):
            t = T0 + k * DT
            w.write_message("/drone/pose", ps, stamped(t, "world", pos[k], quat[k]), log_time=t)
            gate = stamped(t, f"drone/gate_{gate_id[k]}", gate_pos[k], gate_q[k])
            w.write_message("/perception/gate", ps, gate, log_time=t)
            twist = {"linear": xyz(vel[k]), "angular": xyz((0, 0, 0))}
            cmd = {"header": stamped(t, "body", (0, 0, 0), (0, 0, 0, 1))["header"], "twist": twist}
            w.write_message("/policy/cmd", tw, cmd, log_time=t)
        w.finish()
    old = read_log(path)
    new = read_log(_write_log(tmp_path / "new.mcap", "ros2"))
    assert old.warnings == new.warnings == () and old.gate_frame == new.gate_frame == "drone"
    assert old.cmd_frame == new.cmd_frame == "body" and (old.cmd_frame_id, new.cmd_frame_id) == ("body", "base_link")
    for name in ("pose_time_ns", "pose_position_m", "cmd_time_ns", "cmd_velocity_mps", "gate_time_ns", "gate_id"):
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name), err_msg=name)
    for name in ("gate_position_m", "gate_quat_xyzw", "truth_gate_id", "truth_position_m"):
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name), err_msg=name)
    np.testing.assert_array_equal(old.gate_id, gate_id)
    np.testing.assert_array_equal(old.truth_quat_xyzw, TRUTH[2])
    np.testing.assert_allclose(new.truth_quat_xyzw, TRUTH[2], rtol=0, atol=4e-16)  # TF normalises


@pytest.mark.parametrize("gate_id", [-1, 1.5, float("nan")])
def test_a_ros2_gate_id_must_be_a_name(tmp_path, gate_id):
    """A ROS 2 gate's id is in its topic and TF frame name (gate_<id>): one that is no whole number >= 0 is
    refused (``gate_-1`` would read back as gate 1)."""
    with LogWriter(tmp_path / "g.mcap", "ros2") as w, pytest.raises(InputError, match="gate id"):
        w.write_gate_estimate(T0, gate_id, (1, 0, 0), (0, 0, 0, 1), "drone")
    with LogWriter(tmp_path / "t.mcap", "ros2") as w, pytest.raises(InputError, match="gate id"):
        w.write_gate_truth(T0, [0, -2], [(0, 0, 0)] * 2, [(0, 0, 0, 1)] * 2)


def test_the_default_per_gate_glob_leaves_other_topics_alone(tmp_path):
    """Topics only the default glob /perception/gate/gate_* matches but that are no gate estimates (another
    type, no id), written by mcap_ros2's Writer, are not read with the default topics; named, they are errors."""
    from mcap_ros2.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        tw = w.register_msgdef("geometry_msgs/msg/TwistStamped", ROS2_MSGDEFS["geometry_msgs/msg/TwistStamped"])
        for k in range(5):
            t = T0 + k * DT
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base_link"}
            pose = {"position": {"x": 1.0, "y": 0.0, "z": 0.0}, "orientation": {"w": 1.0}}
            twist = {"linear": {"x": 1.0}, "angular": {}}
            w.write_message("/drone/pose", ps, {"header": {**header, "frame_id": "world"}, "pose": pose}, log_time=t)
            w.write_message("/policy/cmd", tw, {"header": header, "twist": twist}, log_time=t)
            w.write_message("/perception/gate/gate_2", ps, {"header": header, "pose": pose}, log_time=t)
            w.write_message("/perception/gate/gate_rates", tw, {"header": header, "twist": twist}, log_time=t)
            w.write_message("/perception/gate/gate_raw", ps, {"header": header, "pose": pose}, log_time=t)
        w.finish()
    log = read_log(path)
    assert log.gate_id.tolist() == [2] * 5 and log.gate_frame == "drone" and log.warnings == ()
    with pytest.raises(LogError, match="gate_rates has unknown schema"):
        read_log(path, LogTopics(gate="/perception/gate/gate_*"))
    with pytest.raises(LogError, match="gate_raw.*no gate id"):
        read_log(path, LogTopics(gate=("/perception/gate/gate_2", "/perception/gate/gate_r?w")))


@pytest.mark.parametrize("encoding", ["json", "ros2"])
def test_copy_channels_and_add_filter_outputs(tmp_path, encoding):
    src = _write_log(tmp_path / "in.mcap", encoding)
    flight = read_log(src)
    out = tmp_path / "out.mcap"
    with LogWriter(out, flight.encoding) as w:
        w.copy_messages(iter_log_messages(src, decode=False))
        for k, t in enumerate(flight.cmd_time_ns):
            w.write_safe_command(t, 0.5 * flight.cmd_velocity_mps[k], flight.cmd_frame, like=flight.command_channel)
            w.write_diagnostics_batch([t], d_m=1.0, h=0.5, margin=0.0, modified=True, feasible=True, status="ok")
            w.write_scene_arrows_batch([t], flight.pose_position_m[k], flight.cmd_velocity_mps[k], [0, 0, 0])
    before = [(m.topic, m.log_time_ns, m.data, m.schema_name, m.encoding) for m in iter_log_messages(src, decode=False)]
    after = [(m.topic, m.log_time_ns, m.data, m.schema_name, m.encoding) for m in iter_log_messages(out, decode=False)]
    copied = [m for m in after if not m[0].startswith("/sbc/")]
    assert copied == before
    safe = read_log(out, LogTopics(command="/sbc/safe_cmd"))
    assert safe.command_channel.schema_name == flight.command_channel.schema_name
    assert safe.command_channel.message_encoding == flight.command_channel.message_encoding
    np.testing.assert_array_equal(safe.cmd_velocity_mps, 0.5 * flight.cmd_velocity_mps)
    info = inspect_log(out)
    topics = {c["topic"]: c for c in info["channels"]}
    ros = encoding == "ros2"  # every topic of a ROS 2 log is CDR
    assert topics["/sbc/diagnostics"]["schema"] == (
        "sbc_msgs/msg/FilterDiagnostics" if ros else "sbc.FilterDiagnostics"
    )
    assert topics["/sbc/arrows"]["schema"] == ("visualization_msgs/msg/MarkerArray" if ros else "foxglove.SceneUpdate")
    assert topics["/sbc/safe_cmd"]["message_count"] == N


def test_safe_command_like_odometry(tmp_path):
    from sbc_cli.logs import ChannelInfo

    like = ChannelInfo(
        1,
        "/cmd",
        "cdr",
        "nav_msgs/msg/Odometry",
        "ros2msg",
        ROS2_MSGDEFS["nav_msgs/msg/Odometry"].encode(),
        {},
    )
    path = tmp_path / "o.mcap"
    with LogWriter(path, "ros2") as w:
        for k in range(3):
            w.write_pose(T0 + k, [k, 0, 0], [0, 0, 0, 1])
            w.write_safe_command(T0 + k, [1.0, 2.0, k], "world", like=like, topic="/policy/cmd")
    log = read_log(path, LogTopics(gate=None))
    assert log.command_channel.schema_name == "nav_msgs/msg/Odometry"
    np.testing.assert_array_equal(log.cmd_velocity_mps[:, 2], [0, 1, 2])
    assert log.cmd_frame == "world"


def test_ros2_type_in_json_log_is_refused(tmp_path):
    from sbc_cli.logs import ChannelInfo

    like = ChannelInfo(1, "/cmd", "cdr", "geometry_msgs/msg/TwistStamped", "ros2msg", b"", {})
    with pytest.raises(LogError, match="encoding='ros2'"):
        with LogWriter(tmp_path / "x.mcap", "json") as w:
            w.write_safe_command(T0, [1, 0, 0], "body", like=like)
    assert not (tmp_path / "x.mcap").exists()


def test_writer_is_atomic_and_respects_force(tmp_path):
    path = tmp_path / "log.mcap"
    with pytest.raises(RuntimeError):
        with LogWriter(path) as w:
            w.write_pose(T0, [0, 0, 0], [0, 0, 0, 1])
            raise RuntimeError("boom")
    assert not path.exists() and list(tmp_path.iterdir()) == []
    _write_log(path)
    with pytest.raises(OutputExistsError):
        _write_log(path)
    _write_log(path, n=3, force=True)
    assert len(read_log(path).pose_time_ns) == 3


def test_writer_refuses_non_finite(tmp_path):
    with pytest.raises(LogError, match="non-finite"):
        with LogWriter(tmp_path / "a.mcap") as w:
            w.write_pose(T0, [np.nan, 0, 0], [0, 0, 0, 1])
    with pytest.raises(LogError, match="non-finite"):
        with LogWriter(tmp_path / "b.mcap", "ros2") as w:
            w.write_command(T0, [np.inf, 0, 0], "body")


# --------------------------------------------------------------------------- schemas


def test_messages_valid_against_their_schemas(tmp_path):
    path = _write_log(tmp_path / "log.mcap", diagnostics=True)
    seen = set()
    for msg in iter_log_messages(path):
        schema = json.loads(msg.channel.schema_data)
        assert schema == load_schema(msg.schema_name)  # the file carries the packaged schema
        errors = _validate(msg.payload, schema)
        assert not errors, (msg.topic, errors[:3])
        seen.add(msg.schema_name)
    assert seen == {
        "foxglove.PoseInFrame",
        "sbc.VelocityCommand",
        "sbc.GateEstimate",
        "sbc.GateTruth",
        "sbc.FilterDiagnostics",
        "foxglove.SceneUpdate",
    }


def test_messages_valid_with_jsonschema_if_installed(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    path = _write_log(tmp_path / "log.mcap", diagnostics=True)
    for msg in iter_log_messages(path):
        jsonschema.validate(msg.payload, json.loads(msg.channel.schema_data))


def test_validator_catches_bad_messages():
    pose = load_schema("foxglove.PoseInFrame")
    good = _pose(T0)[2]
    assert _validate(good, pose) == []
    bad = json.loads(json.dumps(good))
    del bad["pose"]["orientation"]["w"]
    bad["timestamp"]["nsec"] = 10**9
    assert len(_validate(bad, pose)) == 2
    scene = load_schema("foxglove.SceneUpdate")
    assert _validate({"deletions": [{"timestamp": {"sec": 0, "nsec": 0}, "type": 2, "id": ""}]}, scene)


def test_schema_files_are_the_foxglove_ones():
    for name in ("foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.SceneUpdate"):
        schema = load_schema(name)
        assert schema["title"] == name
        assert "foxglove-sdk" in schema["$comment"]
    arrow = load_schema("foxglove.SceneUpdate")["properties"]["entities"]["items"]["properties"]["arrows"]
    assert arrow["items"]["title"] == "foxglove.ArrowPrimitive"
    for name in JSON_SCHEMAS:
        assert load_schema(name)["title"] == name


# --------------------------------------------------------------------------- inspect


def test_inspect_counts(tmp_path):
    path = _write_log(tmp_path / "log.mcap", diagnostics=True)
    info = inspect_log(path)
    counts = {c["topic"]: c["message_count"] for c in info["channels"]}
    assert counts == {
        "/drone/pose": N,
        "/policy/cmd": N,
        "/perception/gate": N,
        "/truth/gates": 1,
        "/sbc/safe_cmd": N,
        "/sbc/diagnostics": N,
        "/sbc/arrows": N,
    }
    assert info["message_count"] == 6 * N + 1
    assert info["start_time_ns"] == T0 and info["end_time_ns"] == T0 + (N - 1) * DT
    assert info["duration_s"] == pytest.approx((N - 1) * DT / 1e9)
    assert info["encodings"] == ["json"] and info["complete"] and info["warnings"] == []
    assert "sbc.GateEstimate" in info["schemas"]
    ros = inspect_log(_write_log(tmp_path / "r.mcap", "ros2"))
    assert ros["profile"] == "ros2" and ros["encodings"] == ["cdr"]
    assert {c["topic"]: c["message_count"] for c in ros["channels"]}["/tf_static"] == 1
    assert {(f["parent"], f["child"], f["static"]) for f in ros["tf_frames"]} == {
        ("world", f"gate_{i}", True) for i in range(8)
    }
    assert "sbc.gate_error_bounds" in ros["metadata"]


# --------------------------------------------------------------------------- bad logs


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not a log")
    with pytest.raises(LogError, match="not an MCAP file") as err:
        read_log(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(LogError, match="cannot open"):
        read_log(tmp_path / "missing.mcap")


def test_truncated_file_reads_what_is_readable(tmp_path):
    # small chunks so that a cut keeps some complete chunks
    path = tmp_path / "log.mcap"
    from mcap.writer import Writer

    messages = _steps(60)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2000)
        w.start()
        ids = {}
        for topic, schema, payload, t in messages:
            if topic not in ids:
                sid = w.register_schema(schema, "jsonschema", json.dumps(load_schema(schema)).encode())
                ids[topic] = w.register_channel(topic, "json", sid)
            w.add_message(ids[topic], log_time=t, data=json.dumps(payload).encode(), publish_time=t)
        w.finish()
    full = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) // 2])
    log = read_log(cut)
    assert 0 < len(log.cmd_time_ns) < 60
    (warning,) = log.warnings
    assert "stopped at byte offset" in warning and "truncated" in warning
    assert warning.startswith("read ") and "messages" in warning
    with pytest.raises(LogError, match="stopped at byte offset"):
        read_log(cut, strict=True)
    info = inspect_log(cut)
    assert not info["complete"] and info["warnings"] and 0 < info["message_count"] < 180
    with pytest.warns(LogWarning, match="stopped at byte offset"):
        got = list(iter_log_messages(cut))
    assert len(got) == info["message_count"]
    with pytest.raises(LogError):
        list(iter_log_messages(cut, strict=True))
    # cut inside the first chunk: nothing readable, so the topics are missing
    short = tmp_path / "short.mcap"
    short.write_bytes(full[:100])
    with pytest.raises(LogError, match="missing"):
        read_log(short)


def test_messages_of_a_cut_off_chunk_are_recovered(tmp_path):
    path = _write_log(tmp_path / "log.mcap", n=200, compression="none", chunk_size=10 << 20)
    full = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: int(len(full) * 0.6)])
    log = read_log(cut)
    (warning,) = log.warnings
    assert "stopped at byte offset" in warning and "recovered" in warning
    assert 50 < len(log.pose_time_ns) < 200
    np.testing.assert_array_equal(log.pose_position_m, _arrays(200)[0][: len(log.pose_time_ns)])


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions_round_trip(tmp_path, compression):
    path = _write_log(tmp_path / "log.mcap", compression=compression, chunk_size=2000)
    log = read_log(path)
    assert log.warnings == () and len(log.pose_time_ns) == N
    np.testing.assert_array_equal(log.cmd_velocity_mps, _arrays()[2])


def test_every_truncation_is_handled(tmp_path):
    path = _write_log(tmp_path / "log.mcap", n=5)
    full = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    for size in list(range(0, 64)) + list(range(64, len(full), 97)):
        cut.write_bytes(full[:size])
        try:
            read_log(cut)
        except LogError as exc:
            assert "\n" not in str(exc)


def test_flipped_bytes(tmp_path):
    path = _write_log(tmp_path / "log.mcap", n=200)
    full = bytearray(path.read_bytes())
    rng = np.random.default_rng(1)
    outcomes = set()
    bad = tmp_path / "bad.mcap"
    for _ in range(40):
        data = bytearray(full)
        for pos in rng.integers(8, len(full) - 8, size=3):
            data[pos] ^= 0xFF
        bad.write_bytes(bytes(data))
        try:
            log = read_log(bad)
            outcomes.add("warned" if log.warnings else "clean")
        except LogError as exc:
            assert "\n" not in str(exc)
            outcomes.add("error")
    assert "clean" not in outcomes or len(outcomes) > 1  # corruption is noticed
    # a flip inside the compressed chunk data: the chunk is skipped with a warning
    offset = len(full) // 4
    data = bytearray(full)
    for k in range(16):
        data[offset + k] ^= 0x55
    bad.write_bytes(bytes(data))
    with pytest.raises(LogError) as err:
        read_log(bad)
    assert "chunk" in str(err.value) or "stopped" in str(err.value) or "missing" in str(err.value)
    info = inspect_log(bad)
    assert any("chunk" in w or "stopped" in w for w in info["warnings"])


def test_corrupt_chunk_is_skipped_and_later_chunks_read(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "log.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1500)
        w.start()
        ids = {}
        for topic, schema, payload, t in _steps(40):
            if topic not in ids:
                sid = w.register_schema(schema, "jsonschema", b"{}")
                ids[topic] = w.register_channel(topic, "json", sid)
            w.add_message(ids[topic], log_time=t, data=json.dumps(payload).encode(), publish_time=t)
        w.finish()
    data = bytearray(path.read_bytes())
    # find the second chunk record and damage its compressed bytes (framing intact)
    offset, chunks = 8, []
    while offset < len(data):
        op, length = struct.unpack_from("<BQ", data, offset)
        if op == 0x06:
            chunks.append((offset, length))
        if op == 0x0F:
            break
        offset += 9 + length
    start, length = chunks[1]
    for k in range(60, 80):
        data[start + 9 + k] ^= 0xA5
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert any(w.startswith(f"skipped the chunk at byte offset {start}") for w in log.warnings)
    assert 0 < len(log.cmd_time_ns) < 40
    assert log.cmd_time_ns[-1] == T0 + 39 * DT  # chunks after the damaged one were read


def test_unknown_schema_and_encoding(tmp_path):
    msgs = _steps(3)
    msgs[0] = ("/drone/pose", "acme.Pose", {"p": 1}, msgs[0][3])
    path = _raw_json_log(tmp_path / "a.mcap", [m for m in msgs if m[0] != "/drone/pose"] + [msgs[0]])
    with pytest.raises(LogError, match="unknown schema 'acme.Pose'") as err:
        read_log(path)
    assert "/drone/pose" in str(err.value) and "foxglove.PoseInFrame" in str(err.value)

    from mcap.writer import Writer

    path = tmp_path / "b.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("sbc.VelocityCommand", "protobuf", b"\x00")
        cid = w.register_channel("/policy/cmd", "protobuf", sid)
        w.add_message(cid, log_time=T0, data=b"\x01\x02", publish_time=T0)
        w.finish()
    with pytest.raises(LogError, match="message encoding 'protobuf'"):
        read_log(path, LogTopics(gate=None))


def test_missing_topic_lists_present_ones(tmp_path):
    path = _raw_json_log(tmp_path / "a.mcap", [m for m in _steps(3) if m[0] != "/perception/gate"])
    with pytest.raises(
        LogError,
        match=r"no topic matches /perception/gate, /perception/gate/gate_\* "
        r"\(topics present: /drone/pose, /policy/cmd\)",
    ):
        read_log(path)
    log = read_log(path, LogTopics(gate=None))
    assert len(log.gate_time_ns) == 0 and log.gate_frame == ""


def test_no_commands(tmp_path):
    path = _raw_json_log(tmp_path / "a.mcap", [m for m in _steps(3) if m[0] != "/policy/cmd"])
    with pytest.raises(LogError, match="no velocity commands: topic /policy/cmd is missing"):
        read_log(path)
    # a command channel whose every message is unusable
    msgs = _steps(3)
    msgs = [m if m[0] != "/policy/cmd" else _cmd(m[3], x=float("nan")) for m in msgs]
    path = _raw_json_log(tmp_path / "b.mcap", msgs)
    with pytest.raises(LogError, match="no usable velocity commands on /policy/cmd .*non-finite"):
        read_log(path)


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", "null"])
def test_non_finite_steps_are_skipped_and_counted(tmp_path, bad):
    msgs = _steps(6)
    out = []
    for topic, schema, payload, t in msgs:
        data = json.dumps(payload).encode()
        if topic == "/drone/pose" and t in (T0 + DT, T0 + 3 * DT):
            data = data.replace(b'"x": 0.1', b'"x": ' + bad.encode()).replace(
                b'"x": 0.30000000000000004', b'"x": ' + bad.encode()
            )
            assert bad.encode() in data
        out.append((topic, schema, data, t))
    path = _raw_json_log(tmp_path / "a.mcap", out)
    log = read_log(path)
    assert len(log.pose_time_ns) == 4 and log.skipped == {"/drone/pose": 2}
    first = f"message 1 at {(T0 + DT) / 1e9:.9f} s"
    assert log.warnings == (f"skipped 2 messages on /drone/pose: non-finite values (the first: {first})",)
    assert np.isfinite(log.pose_position_m).all()
    np.testing.assert_array_equal(log.pose_time_ns, T0 + DT * np.array([0, 2, 4, 5]))
    with pytest.raises(LogError, match="skipped 2 messages"):
        read_log(path, strict=True)


def test_non_finite_in_ros2_log(tmp_path):
    from mcap_ros2.writer import Writer

    path = tmp_path / "r.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        tw = w.register_msgdef("geometry_msgs/msg/TwistStamped", ROS2_MSGDEFS["geometry_msgs/msg/TwistStamped"])
        for k in range(4):
            t = T0 + k * DT
            h = {"stamp": {"sec": 0, "nanosec": k}, "frame_id": "world"}
            w.write_message(
                "/drone/pose",
                ps,
                {
                    "header": h,
                    "pose": {
                        "position": {"x": float(k), "y": 0.0, "z": 0.0},
                        "orientation": {"w": 1.0},
                    },
                },
                log_time=t,
            )
            w.write_message(
                "/policy/cmd",
                tw,
                {"header": h, "twist": {"linear": {"x": float("inf") if k == 2 else 1.0}}},
                log_time=t,
            )
        w.finish()
    log = read_log(path, LogTopics(gate=None))
    assert log.skipped == {"/policy/cmd": 1} and len(log.cmd_time_ns) == 3 and log.cmd_frame == "world"


@pytest.mark.parametrize("topic", ["/drone/pose", "/policy/cmd"])
def test_time_going_backwards(tmp_path, topic):
    msgs = _steps(5)
    target = [i for i, m in enumerate(msgs) if m[0] == topic][3]
    m = msgs[target]
    msgs[target] = (m[0], m[1], m[2], T0 + DT // 2)  # earlier than message 2
    path = _raw_json_log(tmp_path / "a.mcap", msgs)
    with pytest.raises(LogError, match=f"time does not increase on {topic}: message 3 at .* follows message 2") as err:
        read_log(path)
    assert "\n" not in str(err.value)


def test_malformed_json_is_skipped(tmp_path):
    msgs = _steps(4)
    msgs[0] = (msgs[0][0], msgs[0][1], b"{not json", msgs[0][3])
    path = _raw_json_log(tmp_path / "a.mcap", msgs)
    log = read_log(path)
    assert log.skipped == {"/drone/pose": 1}
    assert "malformed" in log.warnings[0]


# --------------------------------------------------------------------------- decompression bombs


def _handmade(path, chunk_kwargs, extra_records=()):
    """A minimal MCAP: magic, header, one chunk (fields given), data end, footer, magic."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, DataEnd, Footer, Header

    rb = RecordBuilder()
    Header(profile="", library="test").write(rb)
    Chunk(**chunk_kwargs).write(rb)
    for record in extra_records:
        record.write(rb)
    DataEnd(0).write(rb)
    Footer(0, 0, 0).write(rb)
    path.write_bytes(b"\x89MCAP0\r\n" + rb.end() + b"\x89MCAP0\r\n")
    return path


def _no_decompression(monkeypatch):
    import lz4.frame
    import zstandard

    def boom(*a, **k):
        raise AssertionError("decompression attempted")

    monkeypatch.setattr(zstandard, "ZstdDecompressor", boom)
    monkeypatch.setattr(zstandard, "decompress", boom)
    monkeypatch.setattr(lz4.frame, "LZ4FrameDecompressor", boom)
    monkeypatch.setattr(lz4.frame, "decompress", boom)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_huge_declared_chunk_size_is_refused_before_decompressing(tmp_path, monkeypatch, compression):
    import lz4.frame
    import zstandard

    packed = zstandard.compress(b"x" * 100) if compression == "zstd" else lz4.frame.compress(b"x" * 100)
    path = _handmade(
        tmp_path / "bomb.mcap",
        dict(
            compression=compression,
            data=packed,
            message_start_time=0,
            message_end_time=0,
            uncompressed_crc=0,
            uncompressed_size=1 << 40,
        ),
    )
    _no_decompression(monkeypatch)
    with pytest.raises(LogError, match=r"chunk at byte offset \d+ declares 1099511627776 bytes .*refusing") as err:
        read_log(path)
    assert "\n" not in str(err.value)
    with pytest.raises(LogError, match="refusing"):
        inspect_log(path)
    with pytest.raises(LogError, match="refusing"):
        list(iter_log_messages(path))


def test_absurd_ratio_is_refused(tmp_path, monkeypatch):
    import zstandard

    packed = zstandard.compress(b"\x00" * 1000)
    path = _handmade(
        tmp_path / "bomb.mcap",
        dict(
            compression="zstd",
            data=packed,
            message_start_time=0,
            message_end_time=0,
            uncompressed_crc=0,
            uncompressed_size=64 << 20,
        ),
    )  # 64 MiB from a few bytes
    _no_decompression(monkeypatch)
    with pytest.raises(LogError, match="refusing to decompress"):
        read_log(path)


def test_real_bomb_with_small_declared_size_is_bounded(tmp_path):
    """A chunk declaring 4 kB whose zstd data inflates to 256 MiB: only 4 kB + 1 is read."""
    import tracemalloc

    import zstandard

    packed = zstandard.ZstdCompressor(level=19, write_content_size=False).compress(b"\x00" * (256 << 20))
    path = _handmade(
        tmp_path / "bomb.mcap",
        dict(
            compression="zstd",
            data=packed,
            message_start_time=0,
            message_end_time=0,
            uncompressed_crc=0,
            uncompressed_size=4096,
        ),
    )
    tracemalloc.start()
    info = inspect_log(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 64 << 20
    assert any("skipped the chunk" in w and "declared 4096" in w for w in info["warnings"])


def test_lying_zstd_frame_header_is_bounded(tmp_path):
    """A zstd frame claiming a huge content size must not make the reader allocate it."""
    import tracemalloc

    import zstandard

    frame = bytearray(zstandard.ZstdCompressor(write_content_size=True).compress(b"hello" * 10))
    # rewrite the frame-content-size field: descriptor byte after the 4-byte magic
    desc = frame[4]
    assert desc >> 6 == 0 and desc & 0x20  # 1-byte FCS, single segment
    lying = bytes(frame[:4]) + bytes([(desc & 0x3F) | 0xC0]) + struct.pack("<Q", 1 << 40) + bytes(frame[6:])
    path = _handmade(
        tmp_path / "lie.mcap",
        dict(
            compression="zstd",
            data=lying,
            message_start_time=0,
            message_end_time=0,
            uncompressed_crc=0,
            uncompressed_size=50,
        ),
    )
    tracemalloc.start()
    info = inspect_log(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 64 << 20
    assert info["message_count"] == 0


def test_record_longer_than_the_file(tmp_path):
    path = _write_log(tmp_path / "log.mcap", n=5)
    data = bytearray(path.read_bytes())
    # the header record follows the magic: give it an absurd length
    struct.pack_into("<Q", data, 9, 1 << 50)
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match=r"missing") as err:
        read_log(path)
    info = inspect_log(path)
    assert info["warnings"] == [
        f"read 0 messages, stopped at byte offset 8: record (opcode 0x01) claims {1 << 50} bytes "
        f"but only {len(data) - 17} remain (truncated or corrupted)"
    ]
    assert "\n" not in str(err.value)


def test_warnings_module_not_used_by_read_log(tmp_path):
    path = _write_log(tmp_path / "log.mcap", n=5)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-40])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        log = read_log(cut)
    # only the summary was cut: every message is there and nothing to warn about
    assert len(log.pose_time_ns) == 5


# --------------------------------------------------------------------------- batched writing


def _filter_outputs(k=300, seed=3):
    rng = np.random.default_rng(seed)
    t = T0 + DT * np.arange(k)
    origin = rng.normal(size=(k, 3)) * 10
    nominal = rng.normal(size=(k, 3)) * 4
    safe = nominal.copy()
    safe[::7] = 0.0  # zero arrows
    safe[1::11] = [-2.5, 0.0, 0.0]  # along -x
    safe[2::13] = [1e-13, 0.0, 0.0]  # shorter than the zero threshold
    safe[3::5] *= 0.01  # shorter than the head
    d = rng.random(k)
    d[::9] = np.nan
    h = rng.normal(size=k)
    h[1::9] = -np.inf
    margin = rng.random(k) * 0.1
    status = np.array(["UNMODIFIED", "MODIFIED", "INFEASIBLE", "COLLISION"])[rng.integers(0, 4, k)]
    return t, origin, nominal, safe, d, h, margin, rng.random(k) < 0.3, rng.random(k) < 0.9, status


def _payloads(path, topic):
    return [(m.log_time_ns, m.sequence, m.data) for m in iter_log_messages(path, decode=False) if m.topic == topic]


@pytest.mark.parametrize("encoding", ["json", "ros2"])
def test_batched_writers_write_the_per_message_values(tmp_path, encoding):
    """Written a step at a time or all at once, the same bytes; parsed, the values of the
    messages built one by one (tests/log_oracles.py), valid against their schemas."""
    t, origin, nominal, safe, d, h, margin, modified, feasible, status = _filter_outputs()
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    with LogWriter(one, encoding) as w:
        for i in range(len(t)):
            w.write_safe_command(t[i], safe[i], "body")
            w.write_diagnostics_batch(
                t[i : i + 1],
                d_m=d[i],
                h=h[i],
                margin=margin[i],
                modified=modified[i],
                feasible=feasible[i],
                status=str(status[i]),
                gate_id=i % 8,
            )
            w.write_scene_arrows_batch(t[i : i + 1], origin[i], nominal[i], safe[i], frame_id="odom")
    with LogWriter(many, encoding) as w:
        w.write_safe_commands(t, safe, "body")
        w.write_diagnostics_batch(
            t,
            d_m=d,
            h=h,
            margin=margin,
            modified=modified,
            feasible=feasible,
            status=status,
            gate_id=np.arange(len(t)) % 8,
        )
        w.write_scene_arrows_batch(t, origin, nominal, safe, frame_id="odom")
        assert w.message_count == 3 * len(t)
    for topic in ("/sbc/safe_cmd", "/sbc/diagnostics", "/sbc/arrows"):
        a, b = _payloads(one, topic), _payloads(many, topic)
        assert len(a) == len(t) and a == b, topic
    if encoding == "ros2":
        _check_ros2_filter_outputs(many, t, origin, nominal, safe, d, h, margin, modified, feasible, status)
        return
    for topic, schema in (("/sbc/diagnostics", "sbc.FilterDiagnostics"), ("/sbc/arrows", "foxglove.SceneUpdate")):
        for _, _, data in _payloads(many, topic):
            assert not _validate(json.loads(data), load_schema(schema))
    diag = [json.loads(x[2]) for x in _payloads(many, "/sbc/diagnostics")]
    want = [
        diagnostics_payload(
            t[i],
            d_m=d[i],
            h=h[i],
            margin=margin[i],
            modified=modified[i],
            feasible=feasible[i],
            status=status[i],
            gate_id=i % 8,
        )
        for i in range(len(t))
    ]
    assert diag == want
    assert "d_m" not in diag[0] and "h" not in diag[1] and diag[2]["d_m"] == d[2]
    arrows = [json.loads(x[2]) for x in _payloads(many, "/sbc/arrows")]
    assert arrows == [arrows_payload(t[i], origin[i], nominal[i], safe[i], frame_id="odom") for i in range(len(t))]
    if encoding == "json":
        commands = [json.loads(x[2]) for x in _payloads(many, "/sbc/safe_cmd")]
        assert commands == [command_payload(t[i], safe[i], "body") for i in range(len(t))]


def _check_ros2_filter_outputs(path, t, origin, nominal, safe, d, h, margin, modified, feasible, status):
    """The CDR diagnostics and arrow markers of a ROS 2 log, decoded by mcap_ros2, hold the values."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        msgs = {}
        for _, channel, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append(m)
    for i, m in enumerate(msgs["/sbc/diagnostics"]):
        assert (m.stamp.sec * 10**9 + m.stamp.nanosec, m.gate_id, m.status) == (t[i], i % 8, status[i])
        assert (m.modified, m.feasible) == (modified[i], feasible[i])
        for got, want in ((m.d_m, d[i]), (m.h, h[i]), (m.margin, margin[i])):
            assert got == want or (np.isnan(got) and np.isnan(want))  # NaN: unknown (and -inf as it is)
    for i, m in enumerate(msgs["/sbc/arrows"]):
        for marker, v, ns in zip(m.markers, (nominal[i], safe[i]), ("cmd/nominal", "cmd/safe"), strict=True):
            assert (marker.ns, marker.type, marker.header.frame_id) == (ns, 0, "odom")
            tail, tip = (np.array([p.x, p.y, p.z]) for p in marker.points)
            assert tail.tolist() == origin[i].tolist()
            np.testing.assert_allclose(tip - tail, 0.25 * v, atol=1e-12)


def test_batched_arrows_match_the_geometry(tmp_path):
    t, origin, nominal, safe, *_ = _filter_outputs(60)
    path = tmp_path / "a.mcap"
    with LogWriter(path) as w:
        w.write_scene_arrows_batch(t, origin, nominal, safe, arrow_time_s=0.5)
    for i, (_, _, data) in enumerate(_payloads(path, "/sbc/arrows")):
        entities = json.loads(data)["entities"]
        for entity, v in zip(entities, (nominal[i], safe[i]), strict=True):
            arrow = entity["arrows"][0]
            length = 0.5 * np.linalg.norm(v)
            # Foxglove draws shaft + head: the arrow is as long as the distance flown in arrow_time_s
            # (one shorter than the 0.15 m head is all head)
            assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(length)
            assert arrow["head_length"] == pytest.approx(min(length, 0.15))
            assert entity["metadata"][0]["value"] == f"{np.linalg.norm(v):.3f}"
            q = arrow["pose"]["orientation"]
            q = np.array([q["x"], q["y"], q["z"], q["w"]])
            assert np.linalg.norm(q) == pytest.approx(1.0)
            if length > 1e-12:  # the arrow's +x axis, rotated by q, is along v
                x, y, z, w_ = q
                axis = [1 - 2 * (y * y + z * z), 2 * (x * y + w_ * z), 2 * (x * z - w_ * y)]
                np.testing.assert_allclose(axis, v / np.linalg.norm(v), atol=1e-9)
            assert arrow["pose"]["position"] == dict(zip("xyz", origin[i].tolist(), strict=True))


def test_batched_safe_commands_like_the_input_channel(tmp_path):
    from sbc_cli.logs import ChannelInfo

    v = np.stack([np.arange(5.0), np.ones(5), -np.arange(5.0)], axis=1)
    t = T0 + DT * np.arange(5)
    for schema in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/TwistStamped"):
        like = ChannelInfo(1, "/cmd", "cdr", schema, "ros2msg", ROS2_MSGDEFS[schema].encode(), {})
        one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
        with LogWriter(one, "ros2", force=True) as w:
            for i in range(5):
                w.write_safe_command(t[i], v[i], "world", like=like)
        with LogWriter(many, "ros2", force=True) as w:
            w.write_safe_commands(t, v, "world", like=like)
        assert _payloads(one, "/sbc/safe_cmd") == _payloads(many, "/sbc/safe_cmd")
        with LogWriter(many, "ros2", force=True) as w:  # readable as the command topic
            w.write_pose(t[0], [0, 0, 0], [0, 0, 0, 1])
            w.write_safe_commands(t, v, "world", like=like, topic="/policy/cmd")
        log = read_log(many, LogTopics(gate=None, truth=None))
        np.testing.assert_array_equal(log.cmd_velocity_mps, v)
        assert log.command_channel.schema_name == schema and log.cmd_frame == "world"
    with pytest.raises(LogError, match="encoding='ros2'"):
        with LogWriter(tmp_path / "x.mcap", "json") as w:
            w.write_safe_commands(t, v, "body", like=like)


def test_batched_writers_refuse_what_the_per_message_ones_refuse(tmp_path):
    t = T0 + DT * np.arange(3)
    good = np.ones((3, 3))
    bad = good.copy()
    bad[1, 2] = np.nan
    for call in (
        lambda w: w.write_safe_commands(t, bad, "body"),
        lambda w: w.write_scene_arrows_batch(t, bad, good, good),
        lambda w: w.write_scene_arrows_batch(t, good, good, bad),
        lambda w: w.write_scene_arrows_batch(t[:1], good[:1], [[np.inf, 0, 0]], good[:1]),
    ):
        with pytest.raises(LogError, match="non-finite value on /sbc/"):
            with LogWriter(tmp_path / "a.mcap") as w:
                call(w)
        assert not (tmp_path / "a.mcap").exists()
    with pytest.raises(LogError, match="non-finite"):
        with LogWriter(tmp_path / "b.mcap", "ros2") as w:
            w.write_safe_commands(t, bad, "body")
    with pytest.raises(LogError, match="negative timestamp -5 ns"):
        with LogWriter(tmp_path / "c.mcap") as w:
            w.write_diagnostics_batch([0, -5], d_m=1.0, h=1.0, margin=0.0, modified=False, feasible=True, status="ok")
    with pytest.raises(InputError, match="shape"):
        with LogWriter(tmp_path / "d.mcap") as w:
            w.write_safe_commands(t, np.ones((2, 3)), "body")
    with pytest.raises(InputError, match="command frame"):
        with LogWriter(tmp_path / "e.mcap") as w:
            w.write_safe_commands(t, good, "map")


@pytest.mark.parametrize("chunk_size", [256 * 1024, 1500])
def test_copy_messages_copies_every_message(tmp_path, chunk_size):
    """Every message of the input, with its topic, times, sequence and bytes, as mcap's own
    reader sees them, on channels with the input's encodings and schemas."""
    from mcap.reader import make_reader

    src = _write_log(tmp_path / "in.mcap", "ros2", n=300, diagnostics=True)
    out = tmp_path / "out.mcap"
    with LogWriter(out, "ros2", chunk_size=chunk_size) as w:
        assert w.copy_messages(iter_log_messages(src, decode=False)) == w.message_count == 6 * 300 + 1
        w.write_safe_command(T0, [1, 2, 3], "body")
    got = _all_messages(out)
    assert got[:-1] == _all_messages(src)
    assert got[-1][:4] == ("/sbc/safe_cmd", T0, T0, 0)  # on the writer's own channel
    with open(src, "rb") as f, open(out, "rb") as g:
        a, b = make_reader(f).get_summary(), make_reader(g).get_summary()
    channels = lambda s: {c.topic: (c.message_encoding, s.schemas[c.schema_id].data) for c in s.channels.values()}  # noqa: E731
    assert channels(a) == channels(b)


def test_writer_writes_what_the_mcap_writer_writes(tmp_path):
    """Our MCAP writer is byte-compatible with mcap.writer.Writer (defaults)."""
    import io
    import random

    from mcap.writer import CompressionType, Writer

    from sbc_cli.logs.mcap_writer import McapWriter

    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
    for compression, kind in kinds.items():
        for seed in range(8):
            rng = random.Random(seed)
            chunk_size = rng.choice([100, 2000, 1 << 20])
            a, b = io.BytesIO(), io.BytesIO()
            ref = Writer(a, chunk_size=chunk_size, compression=kind)
            ref.start(profile="p", library="lib")
            ours = McapWriter(b, chunk_size=chunk_size, compression=compression, profile="p", library="lib")
            channels = []
            for step in range(300):
                op = rng.random()
                if op < 0.05 or not channels:
                    data = b"{}" * rng.randint(0, 5)
                    for w in (ref, ours):
                        sid = w.register_schema(f"s{step}", "jsonschema", data)
                        meta = {"k": "v"} if step % 2 else {}
                        cid = w.register_channel(f"/t{step}", "json", sid, meta)
                    channels.append(cid)
                elif op < 0.08:
                    for w in (ref, ours):
                        w.add_metadata(f"m{step}", {"a": "b"})
                elif op < 0.2:
                    cid, n, first = rng.choice(channels), rng.randint(0, 30), rng.randint(0, 99)
                    times = [rng.randint(0, 10**12) for _ in range(n)]
                    payloads = [bytes(rng.randint(0, 60)) for _ in range(n)]
                    for i, (t, d) in enumerate(zip(times, payloads, strict=True)):
                        ref.add_message(cid, t, d, t, first + i)
                    ours.add_records(cid, times, times, range(first, first + n), payloads)
                elif op < 0.3:  # several channels at once, as copy_messages writes them
                    n = rng.randint(0, 50)
                    rows = [
                        (
                            rng.choice(channels),
                            rng.randint(0, 10**12),
                            rng.randint(0, 10**12),
                            rng.randint(0, 99),
                            bytes(rng.randint(0, 90)),
                        )
                        for _ in range(n)
                    ]  # noqa: E501
                    for cid, t, p, s, d in rows:
                        ref.add_message(cid, t, d, p, s)
                    columns = [list(c) for c in zip(*rows, strict=True)] if rows else [[]] * 5
                    ours.add_records(*columns)
                else:
                    cid, t, s = rng.choice(channels), rng.randint(0, 10**12), rng.randint(0, 999)
                    d = bytes(rng.randint(0, 300))
                    ref.add_message(cid, t, d, t + 1, s)
                    ours.add_message(cid, t, d, t + 1, s)
            ref.finish()
            ours.finish()
            assert a.getvalue() == b.getvalue(), (compression, seed)


def test_non_finite_and_malformed_skips_keep_the_first_reason(tmp_path):
    msgs = _steps(6)
    out = []
    for topic, schema, payload, t in msgs:
        data = json.dumps(payload).encode()
        if topic == "/policy/cmd" and t == T0 + DT:
            data = data.replace(b'"x": 1.0', b'"x": NaN')
        if topic == "/policy/cmd" and t == T0 + 3 * DT:
            data = b"[1, 2]"
        if topic == "/perception/gate" and t == T0 + 2 * DT:
            data = data.replace(b'"gate_id": 0', b'"gate_id": "x"')
        out.append((topic, schema, data, t))
    log = read_log(_raw_json_log(tmp_path / "a.mcap", out))
    assert log.skipped == {"/policy/cmd": 2, "/perception/gate": 1}
    assert log.warnings[0].startswith("skipped 1 messages on /perception/gate: malformed message (")
    first = f"message 1 at {(T0 + DT) / 1e9:.9f} s"
    assert log.warnings[1] == f"skipped 2 messages on /policy/cmd: non-finite values (the first: {first})"
    np.testing.assert_array_equal(log.cmd_time_ns, T0 + DT * np.array([0, 2, 4, 5]))


@pytest.mark.parametrize("topics", [None, ["/drone/pose", "/sbc/arrows"]])
def test_copy_log_equals_copy_messages(tmp_path, topics):
    src = _write_log(tmp_path / "in.mcap", "json", n=300, diagnostics=True, chunk_size=3000)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size * 2 // 3])
    for log in (src, cut):
        one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
        a, b = [], []
        with LogWriter(one, chunk_size=2000, force=True) as w:
            w.copy_messages(iter_log_messages(log, topics=topics, decode=False, report=a))
        with LogWriter(many, chunk_size=2000, force=True) as w:
            assert w.copy_log(log, topics=topics, report=b) == w.message_count > 0
        assert one.read_bytes() == many.read_bytes() and a == b
        assert (log == cut) == bool(b)
    with pytest.raises(LogError, match="stopped at byte offset"):
        with LogWriter(tmp_path / "x.mcap") as w:
            w.copy_log(cut, strict=True)


# --------------------------------------------------------------------------- the summary's counts as a size hint


def test_summary_message_counts(tmp_path):
    from sbc_cli.logs import summary_message_counts

    path = _write_log(tmp_path / "log.mcap", n=40)
    counts = summary_message_counts(path)
    assert counts == {c["topic"]: c["message_count"] for c in inspect_log(path)["channels"]}
    assert counts["/drone/pose"] == 40
    full = path.read_bytes()
    for size in (0, 8, 40, len(full) // 2, len(full) - 1):  # no footer: no hint
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(full[:size])
        assert summary_message_counts(cut) == {}
    bad = bytearray(full)
    bad[-37 + 9 : -37 + 17] = struct.pack("<Q", len(full) * 4)  # summary_start past the end
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    assert summary_message_counts(tmp_path / "bad.mcap") == {}


@pytest.mark.parametrize("hint", ["none", "exact", "short", "long", "huge"])
def test_read_log_whatever_the_summary_says(tmp_path, monkeypatch, hint):
    """read_log sizes its arrays with the summary's counts; a missing, short, long or absurd
    count gives the same arrays as the exact one."""
    from sbc_cli.logs import reader, summary_message_counts

    path = _write_log(tmp_path / "log.mcap", n=300, chunk_size=2000)
    want = read_log(path)
    real = summary_message_counts(path)
    scale = {"none": 0, "exact": 1, "short": 0.3, "long": 3, "huge": 10**12}[hint]
    monkeypatch.setattr(reader, "summary_message_counts", lambda p: {t: int(n * scale) for t, n in real.items()})
    got = read_log(path)
    for name in (
        "pose_time_ns",
        "pose_position_m",
        "pose_quat_xyzw",
        "cmd_time_ns",
        "cmd_velocity_mps",
        "gate_time_ns",
        "gate_id",
        "gate_position_m",
        "gate_quat_xyzw",
        "gate_translation_bound_m",
    ):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True), name
    assert got.message_counts == want.message_counts and got.warnings == want.warnings


# --------------------------------------------------------------------------- copy_log(keep_chunks=True)


def _chunks(path):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        return [r.data for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def _all_messages(path):
    """Every message in file order, as mcap's stream reader sees it (CRCs checked)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics, out = {}, []
    with open(path, "rb") as f:
        for r in StreamReader(f, validate_crcs=True).records:
            if isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                out.append((topics[r.channel_id], r.log_time, r.publish_time, r.sequence, r.data))
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_copy_log_keep_chunks_copies_the_same_messages(tmp_path, compression):
    """Chunks of messages only are written as they are; the messages, their order, the
    indexes and the statistics are those of the ordinary copy."""
    from mcap.reader import make_reader

    src = _write_log(tmp_path / "in.mcap", n=400, diagnostics=True, chunk_size=3000, compression=compression)
    plain, kept = tmp_path / "plain.mcap", tmp_path / "kept.mcap"
    for out, keep in ((plain, False), (kept, True)):
        with LogWriter(out, chunk_size=1 << 20) as w:
            assert w.copy_log(src, keep_chunks=keep) == 400 * 6 + 1
            w.write_diagnostics_batch(
                [T0 + 10**9], d_m=1.0, h=1.0, margin=0.0, modified=False, feasible=True, status="ok"
            )
    assert _all_messages(kept) == _all_messages(plain)
    # the input's chunks are in the output byte for byte, but for the first few (they
    # define the channels)
    shared = set(_chunks(src)) & set(_chunks(kept))
    assert len(shared) >= len(_chunks(src)) - 5 and not set(_chunks(src)) & set(_chunks(plain))
    with open(kept, "rb") as f, open(plain, "rb") as g:
        a, b = make_reader(f), make_reader(g)
        sa, sb = a.get_summary().statistics, b.get_summary().statistics
        assert (sa.message_count, sa.channel_message_counts, sa.message_start_time, sa.message_end_time) == (
            sb.message_count,
            sb.channel_message_counts,
            sb.message_start_time,
            sb.message_end_time,
        )

        def by_time(r):
            return [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in r.iter_messages(log_time_order=True)]

        assert sorted(by_time(a)) == sorted(by_time(b))
        assert [m.log_time for _, _, m in a.iter_messages(log_time_order=True)] == sorted(
            m.log_time for _, _, m in b.iter_messages()
        )
    np.testing.assert_array_equal(read_log(kept).gate_position_m, read_log(src).gate_position_m)


def test_copy_log_keep_chunks_falls_back(tmp_path):
    """Damaged or cut-off input, a topic selection, or output channel ids that differ from
    the input's: the messages are copied one by one as without keep_chunks."""
    src = _write_log(tmp_path / "in.mcap", n=300, diagnostics=True, chunk_size=3000)
    full = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) * 2 // 3])
    bad = bytearray(full)
    bad[len(full) // 2] ^= 0xFF  # inside some chunk's compressed data
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(bad))
    cases = [(src, None), (cut, None), (damaged, None), (src, ["/drone/pose", "/sbc/arrows"])]
    for log, topics in cases:
        outs = []
        for keep in (False, True):
            out, report = tmp_path / f"out-{keep}.mcap", []
            with LogWriter(out, force=True) as w:
                w.copy_log(log, topics=topics, report=report, keep_chunks=keep)
            outs.append((_all_messages(out), report))
        assert outs[0] == outs[1], (log.name, topics)
    # a writer whose channel ids are taken already: the second log's ids shift
    out = tmp_path / "two.mcap"
    with LogWriter(out, force=True) as w:
        w.write_diagnostics_batch([T0], d_m=1.0, h=1.0, margin=0.0, modified=False, feasible=True, status="ok")
        w.copy_log(src, keep_chunks=True)
    got = _all_messages(out)
    assert got[1:] == _all_messages(src) and not set(_chunks(src)) & set(_chunks(out))


def test_reading_in_a_forked_child_after_the_parent_read(tmp_path, monkeypatch):
    """The two-thread reading keeps a worker thread; a child forked after the parent read a
    log (what a process pool does on Linux) has no such thread and must start its own."""
    import multiprocessing

    from sbc_cli.logs import columns

    path = _write_log(tmp_path / "log.mcap", n=300)
    monkeypatch.setattr(columns, "SPLIT_MIN", 2)  # every batch split: the parent's worker thread exists
    want = len(read_log(path).pose_time_ns)
    assert columns._pool is not None
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        got = pool.apply_async(_poses_read, (str(path),)).get(timeout=10)
    assert got == want == 300


def _poses_read(path):
    return len(read_log(path).pose_time_ns)


def test_cdr_diagnostics_are_the_encoders_bytes_or_fall_back_to_it():
    """The in-place CDR diagnostics are taken only when they are mcap_ros2's bytes; otherwise every
    message goes to the encoder (a layout in doubt, a time past int32 seconds)."""
    from sbc_cli.logs._ros2compat import cdr_encoder
    from sbc_cli.logs.render import DIAG_CDR_TEMPLATE, diagnostics_cdr_columns, render_args
    from sbc_cli.logs.schemas import OUTPUT_MSGDEFS

    kind = "sbc_msgs/msg/FilterDiagnostics"
    encode = cdr_encoder(kind, OUTPUT_MSGDEFS[kind])
    nan = float("nan")
    cols = [
        np.array(c) for c in ([1, 2], [0, 5], [3, -1], [1.0, nan], [2.0, nan], [0.5, nan], [True, False], [True, True])
    ]
    names, code = ["MODIFIED", "NO_GATE"], np.array([0, 1])
    fields, messages = diagnostics_cdr_columns(encode, cols, names, code)
    assert fields is not None and messages is None
    pieces, piece_off, table, table_off, index = render_args(DIAG_CDR_TEMPLATE, fields)
    for i, (status, gate) in enumerate(((names[0], 3), (names[1], -1))):
        got = b"".join(table[table_off[e] : table_off[e + 1]].tobytes() for e in index[:, i])
        m = {"stamp": {"sec": i + 1, "nanosec": [0, 5][i]}, "gate_id": gate, "status": status}
        m |= {"d_m": [1.0, nan][i], "h": [2.0, nan][i], "margin": [0.5, nan][i], "modified": i == 0, "feasible": True}
        assert got == encode(m)
    fields, messages = diagnostics_cdr_columns(lambda m: b"not the layout", cols, names, code)
    assert fields is None and [m["status"] for m in messages] == names and messages[1]["gate_id"] == -1
    late = [np.array([2**31, 0]), *cols[1:]]
    fields, messages = diagnostics_cdr_columns(encode, late, names, code)
    assert fields is None and messages[0]["stamp"]["sec"] == 2**31  # the encoder says what is wrong


def test_cdr_arrows_past_int32_seconds_are_refused_not_wrapped(tmp_path):
    """A batch of arrow markers whose stamps do not fit int32 seconds goes to the encoder, which
    refuses it, instead of being filled in place with wrapped seconds."""
    import struct

    t = (np.arange(20) + 2**31) * 10**9
    with pytest.raises(struct.error), LogWriter(tmp_path / "late.mcap", "ros2") as w:
        w.write_scene_arrows_batch(t, np.zeros((20, 3)), np.ones((20, 3)), np.ones((20, 3)))
