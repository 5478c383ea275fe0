"""The message types people publish (issue 13, items 3 and 6): Twist, TwistStamped, mavros, px4_msgs
(NED / FRD converted to ENU / FLU), per-gate PoseStamped topics, PoseArray, ``cmd_field``, header
stamps; and the safe command written back with the input's type and frame_id.

Bags come from rosbags' Writer and mcap_ros2's Writer (``tests/ros_bags.py``); outputs are read
back with mcap_ros2's decoder. The scene is test_replay's: the drone 0.6 m in front of gate 0's
side bar, commands cycling through "into the bar" (modified), two tangent ones and "away".
"""

from __future__ import annotations

import contextlib
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_bags import read_decoded, write_mcap_ros2_msgdefs, write_rosbag_messages
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import InputError, LogError
from sbc_cli.filter.barrier import FilterConfig, sbc_rows
from sbc_cli.frames import (
    ENU_FROM_NED,
    FRD_FROM_FLU,
    enu_from_ned_vectors,
    ned_from_enu_vectors,
    quaternion_wxyz_enu_flu_from_ned_frd,
    rotation_from_quaternion,
)
from sbc_cli.logs import ROS2_MSGDEFS, LogTopics, read_log
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap
from sbc_cli.replay import align, replay_log

T0 = 1_700_000_000 * 10**9
DT = 50_000_000
GATE = np.array([5.0, 0.0, 2.0])
FAR_GATE = np.array([30.0, 0.0, 2.0])
X = GATE + np.array([-0.6, 0.9, 0.0])  # the drone: 0.6 m in front of the +y side bar
PATTERN = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, -1.5, 0.0], [-2.0, 0.0, 0.0]])
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
YAW90 = np.array([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])  # ENU yaw +90 deg, xyzw
R90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
N = 8
TIMES = [T0 + i * DT for i in range(N)]
CFG = FilterConfig()


@pytest.fixture(scope="module")
def gate_map(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("msgs-map") / "gate.h5", resolution_m=0.1).path


@pytest.fixture(scope="module")
def dmap(gate_map):
    return DistanceMap.load(gate_map)


def expected_safe(dmap, x_world, u0):
    """The one-row QP by hand (gate 0 at GATE, identity orientation)."""
    s = dmap.sample(np.asarray(x_world, float) - GATE, certified=True)
    A, b = sbc_rows(np.array([float(s.distance)]), np.asarray(s.gradient)[None], CFG)
    a, b = A[0], float(b[0])
    slack = a @ u0 - b
    return u0 if slack >= 0 else u0 + (-slack) / (a @ a) * a


def world_commands():
    return [PATTERN[i % 4] for i in range(N)]


def gate_messages(topics=("/gates/gate_0/pose", "/gates/gate_3/pose"), frame="world"):
    out = []
    for t in TIMES:
        for topic, g in zip(topics, (GATE, FAR_GATE)):
            out.append((topic, t, "pose_stamped", t, frame, g, IDENTITY))
    return out


# --------------------------------------------------------------------------- frames (hand-computed)


def test_ned_enu_vectors_by_hand():
    np.testing.assert_array_equal(enu_from_ned_vectors([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])  # N, E, D -> E, N, U
    np.testing.assert_array_equal(ned_from_enu_vectors([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ENU_FROM_NED @ [1.0, 2.0, 3.0], [2.0, 1.0, -3.0])
    assert np.linalg.det(ENU_FROM_NED) == pytest.approx(1.0) and np.linalg.det(FRD_FROM_FLU) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "px4_yaw_deg, enu_yaw_deg",
    [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (-90.0, 180.0), (45.0, 45.0), (30.0, 60.0)],
)
def test_px4_yaw_is_enu_90_minus_yaw(px4_yaw_deg, enu_yaw_deg):
    """PX4 yaw psi (from north, clockwise seen from above) is ENU yaw 90 deg - psi (from east, counter-clockwise)."""
    h = math.radians(px4_yaw_deg) / 2
    q = quaternion_wxyz_enu_flu_from_ned_frd([math.cos(h), 0.0, 0.0, math.sin(h)])
    R = rotation_from_quaternion(q)
    e = math.radians(enu_yaw_deg)
    np.testing.assert_allclose(
        R, [[math.cos(e), -math.sin(e), 0], [math.sin(e), math.cos(e), 0], [0, 0, 1]], atol=1e-12
    )


def test_px4_pitch_up_facing_east_by_hand():
    """Nose east, pitched 30 deg up (PX4: yaw 90, pitch +30): forward is (cos 30, 0, sin 30) ENU, left is north."""
    y, p = math.radians(90) / 2, math.radians(30) / 2
    qz = np.array([math.cos(y), 0, 0, math.sin(y)])
    qy = np.array([math.cos(p), 0, math.sin(p), 0])
    from sbc_cli.frames import concatenate_quaternions

    q = quaternion_wxyz_enu_flu_from_ned_frd(concatenate_quaternions(qz, qy))  # ZYX: yaw, then pitch
    R = rotation_from_quaternion(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [math.cos(math.radians(30)), 0, math.sin(math.radians(30))], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    assert q[0] >= 0


# --------------------------------------------------------------------------- commands


def _bag(tmp_path, cmd_messages, *, pose_quat=IDENTITY, gates=None):
    messages = [("/pose", t, "pose_stamped", t, "world", X, pose_quat) for t in TIMES]
    messages += gates if gates is not None else gate_messages()
    return write_rosbag_messages(tmp_path / "bag", messages + list(cmd_messages))


TOPICS = LogTopics(pose="/pose", command="/cmd_vel", gate="/gates/*/pose", truth=None)


def test_twist_is_body_frame_and_stays_a_twist(tmp_path, gate_map, dmap):
    """An unstamped Twist is in the body frame (REP 103 cmd_vel): rotated by the pose (ENU yaw 90) into
    the world, filtered there, written back as a Twist in the body frame with the same rotation."""
    body = [R90.T @ u for u in world_commands()]
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", v) for t, v in zip(TIMES, body)], pose_quat=YAW90)
    flight = read_log(log, TOPICS)
    assert flight.cmd_frame == "body" and flight.cmd_type == "geometry_msgs/msg/Twist" and flight.cmd_frame_id == ""
    np.testing.assert_allclose(align(flight).u_nominal_world, world_commands(), atol=1e-12)
    out = tmp_path / "out.mcap"
    rep = replay_log(log, gate_map, out=out, topics=TOPICS)
    assert rep.steps == N and rep.modified_steps == N // 4
    safe = read_decoded(out, "/sbc/safe_cmd")
    assert {s for s, _, _ in safe} == {"geometry_msgs/msg/Twist"}
    got = np.array([[m.linear.x, m.linear.y, m.linear.z] for _, _, m in safe])
    want = [R90.T @ expected_safe(dmap, X, u) for u in world_commands()]
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert not np.allclose(got[0], body[0])  # the first one was modified


def test_twist_with_cmd_frame_world(tmp_path):
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", v) for t, v in zip(TIMES, world_commands())], pose_quat=YAW90)
    flight = read_log(log, TOPICS, cmd_frame="world")
    assert flight.cmd_frame == "world"
    np.testing.assert_allclose(align(flight).u_nominal_world, world_commands(), atol=0)


def test_twist_stamped_keeps_its_frame_id(tmp_path, gate_map, dmap):
    body = [R90.T @ u for u in world_commands()]
    cmds = [("/cmd_vel", t, "twist_stamped", t, "base_link", v) for t, v in zip(TIMES, body)]
    log = _bag(tmp_path, cmds, pose_quat=YAW90)
    out = tmp_path / "out.mcap"
    replay_log(log, gate_map, out=out, topics=TOPICS)
    safe = read_decoded(out, "/sbc/safe_cmd")
    assert {m.header.frame_id for _, _, m in safe} == {"base_link"}  # never a made-up "body"
    assert {s for s, _, _ in safe} == {"geometry_msgs/msg/TwistStamped"}
    got = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z] for _, _, m in safe])
    np.testing.assert_allclose(got, [R90.T @ expected_safe(dmap, X, u) for u in world_commands()], atol=1e-9)
    # the stamp is the command's
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, _, m in safe] == TIMES


@pytest.mark.parametrize("suffix, kind", [("cmd_vel", "twist_stamped"), ("cmd_vel_unstamped", "twist")])
def test_mavros_setpoint_velocity_is_enu_world(tmp_path, gate_map, dmap, suffix, kind):
    """mavros' setpoint_velocity plugin reads the velocity in the ENU local frame whatever frame_id says."""
    topic = f"/mavros/setpoint_velocity/{suffix}"
    w = world_commands()
    args = [((t, "base_link", v) if kind == "twist_stamped" else (v,)) for t, v in zip(TIMES, w)]
    log = _bag(tmp_path, [(topic, t, kind, *a) for t, a in zip(TIMES, args)], pose_quat=YAW90)
    topics = TOPICS._replace(command=topic)
    flight = read_log(log, topics)
    assert flight.cmd_frame == "world"
    np.testing.assert_allclose(align(flight).u_nominal_world, w, atol=0)
    out = tmp_path / "out.mcap"
    replay_log(log, gate_map, out=out, topics=topics)
    safe = read_decoded(out, "/sbc/safe_cmd")
    lin = [m.twist.linear if kind == "twist_stamped" else m.linear for _, _, m in safe]
    np.testing.assert_allclose([[v.x, v.y, v.z] for v in lin], [expected_safe(dmap, X, u) for u in w], atol=1e-9)
    if kind == "twist_stamped":
        assert {m.header.frame_id for _, _, m in safe} == {"base_link"}


def test_odometry_twist_is_in_child_frame_whatever_its_name(tmp_path):
    """nav_msgs/Odometry: the twist is in child_frame_id, the moving body (``uav1/base_link`` too)."""
    body = [R90.T @ u for u in world_commands()]
    cmds = [("/odom", t, "odometry", t, "odom", "uav1/base_link", X, YAW90, v) for t, v in zip(TIMES, body)]
    log = _bag(tmp_path, cmds, pose_quat=YAW90)
    for fast in (True, False):
        flight = read_log(log, TOPICS._replace(command="/odom"), fast=fast)
        assert flight.cmd_frame == "body" and flight.cmd_frame_id == "uav1/base_link"
        np.testing.assert_allclose(align(flight).u_nominal_world, world_commands(), atol=1e-12)


def _px4_bag(tmp_path, q_wxyz=(1.0, 0.0, 0.0, 0.0), pose_frame=1):
    ned_x = ned_from_enu_vectors(X)
    msgs = [
        ("/fmu/out/vehicle_odometry", t, "vehicle_odometry", 1000 + i, pose_frame, ned_x, q_wxyz)
        for i, t in enumerate(TIMES)
    ]
    msgs += [
        ("/fmu/in/trajectory_setpoint", t, "trajectory_setpoint", 1000 + i, ned_from_enu_vectors(u))
        for i, (t, u) in enumerate(zip(TIMES, world_commands()))
    ]
    return write_rosbag_messages(tmp_path / "px4", msgs + gate_messages())


PX4_TOPICS = LogTopics(
    pose="/fmu/out/vehicle_odometry", command="/fmu/in/trajectory_setpoint", gate="/gates/*/pose", truth=None
)


@pytest.mark.parametrize("fast", [True, False])
def test_px4_pose_and_setpoint_in_enu(tmp_path, fast):
    """VehicleOdometry NED position (0.9, 4.4, -2) is ENU (4.4, 0.9, 2); q = identity (nose north) is
    ENU yaw +90 deg; a TrajectorySetpoint velocity NED (0, 2, 0) (east) is ENU (2, 0, 0)."""
    log = _px4_bag(tmp_path)
    flight = read_log(log, PX4_TOPICS, fast=fast)
    assert flight.cmd_frame == "world" and flight.cmd_type == "px4_msgs/msg/TrajectorySetpoint"
    np.testing.assert_allclose(flight.pose_position_m, np.tile(X, (N, 1)), atol=1e-6)  # float32
    np.testing.assert_allclose(flight.pose_quat_xyzw, np.tile(YAW90, (N, 1)), atol=1e-12)
    np.testing.assert_array_equal(flight.cmd_velocity_mps, world_commands())
    np.testing.assert_array_equal(flight.cmd_velocity_mps[0], [2.0, 0.0, 0.0])


def test_px4_replay_writes_a_trajectory_setpoint_in_ned(tmp_path, gate_map, dmap):
    log = _px4_bag(tmp_path)
    out = tmp_path / "out.mcap"
    rep = replay_log(log, gate_map, out=out, topics=PX4_TOPICS)
    assert rep.modified_steps == N // 4
    safe = read_decoded(out, "/sbc/safe_cmd")
    assert {s for s, _, _ in safe} == {"px4_msgs/msg/TrajectorySetpoint"}
    x32 = enu_from_ned_vectors(ned_from_enu_vectors(X).astype(np.float32).astype(float))
    want = ned_from_enu_vectors(np.array([expected_safe(dmap, x32, u) for u in world_commands()]))
    got = np.array([list(m.velocity) for _, _, m in safe])
    np.testing.assert_allclose(got, want.astype(np.float32), rtol=1e-6, atol=1e-6)
    for _, _, m in safe:  # not controlled: NaN (PX4's convention)
        assert np.isnan(list(m.position)).all() and math.isnan(m.yaw)
    assert [m.timestamp for _, _, m in safe] == [t // 1000 for t in TIMES]
    # the distance the filter reports is the map's at the drone's true ENU position: a frame error shows
    diag = read_decoded(out, "/sbc/diagnostics")  # CDR (sbc_msgs/msg/FilterDiagnostics), as every topic here
    assert {s for s, _, _ in diag} == {"sbc_msgs/msg/FilterDiagnostics"}
    d_true = float(dmap.sample(x32 - GATE, certified=True).distance)
    assert d_true < 1.0  # the drone is in front of the bar, well inside the map
    np.testing.assert_allclose([m.d_m for _, _, m in diag], d_true, rtol=0, atol=1e-12)


def test_px4_unknown_pose_frame_is_skipped_and_counted(tmp_path):
    log = _px4_bag(tmp_path, pose_frame=0)
    flight = read_log(log, PX4_TOPICS)
    assert len(flight.pose_time_ns) == 0 and flight.skipped["/fmu/out/vehicle_odometry"] == N
    assert any("pose_frame 0" in w for w in flight.warnings)


# --------------------------------------------------------------------------- gates


def test_per_gate_pose_stamped_topics_with_world_frame_are_read(tmp_path, gate_map):
    """The issue's false all-clear: gate poses on /gates/gate_<i>/pose with frame_id "world" must be read."""
    log = _bag(tmp_path, [("/cmd_vel", t, "twist_stamped", t, "world", u) for t, u in zip(TIMES, world_commands())])
    flight = read_log(log, TOPICS)
    assert flight.skipped == {} and flight.gate_frame == "world"
    np.testing.assert_array_equal(flight.gate_id, [0, 3] * N)
    np.testing.assert_array_equal(flight.gate_position_m, [GATE, FAR_GATE] * N)
    rep = replay_log(log, gate_map, topics=TOPICS)
    assert rep.modified_steps == N // 4 and set(rep.per_gate) == {"0", "3"}


def test_gate_topics_repeatable_and_literal(tmp_path):
    log = _bag(tmp_path, [("/cmd_vel", t, "twist_stamped", t, "world", u) for t, u in zip(TIMES, world_commands())])
    flight = read_log(log, TOPICS._replace(gate=("/gates/gate_0/pose", "/gates/gate_3/pose")))
    np.testing.assert_array_equal(flight.gate_id, [0, 3] * N)
    flight = read_log(log, TOPICS._replace(gate="/gates/gate_3/pose"))
    np.testing.assert_array_equal(flight.gate_id, [3] * N)


def test_gate_glob_without_an_integer_names_the_topic(tmp_path):
    gates = gate_messages(topics=("/gates/gate_0/pose", "/gates/start/pose"))
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())], gates=gates)
    with pytest.raises(LogError, match="/gates/start/pose"):
        read_log(log, TOPICS)


def test_gate_frame_id_outside_world_and_body_needs_tf(tmp_path):
    gates = gate_messages(frame="camera_optical")
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())], gates=gates)
    with pytest.raises(LogError, match=r"/gates/gate_\d/pose.*'camera_optical'.*TF"):
        read_log(log, TOPICS)


def test_pose_array_ids_are_indexes(tmp_path):
    gates = [("/gates", t, "pose_array", t, "map", [(GATE, IDENTITY), (FAR_GATE, IDENTITY)]) for t in TIMES]
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())], gates=gates)
    flight = read_log(log, TOPICS._replace(gate="/gates"))
    assert flight.gate_frame == "world"
    np.testing.assert_array_equal(flight.gate_id, [0, 1] * N)
    np.testing.assert_array_equal(flight.gate_time_ns, np.repeat(TIMES, 2))


# --------------------------------------------------------------------------- cmd_field, stamps

_SETPOINT = (
    "std_msgs/Header header\ngeometry_msgs/Vector3 velocity\n"
    + "=" * 80
    + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + "=" * 80
    + "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    + "=" * 80
    + "\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
)


def _ros_cmd_field_log(tmp_path, frame="base_link"):
    def stamp(t):
        return {"sec": t // 10**9, "nanosec": t % 10**9}

    def pose(t):
        return {
            "header": {"stamp": stamp(t), "frame_id": "world"},
            "pose": {"position": dict(zip("xyz", X)), "orientation": dict(zip("xyzw", YAW90))},
        }

    msgs = [("/pose", t, "geometry_msgs/msg/PoseStamped", pose(t)) for t in TIMES]
    gate = {"position": dict(zip("xyz", GATE)), "orientation": dict(zip("xyzw", IDENTITY))}
    msgs += [
        (
            "/gates/gate_0/pose",
            t,
            "geometry_msgs/msg/PoseStamped",
            {"header": {"stamp": stamp(t), "frame_id": "world"}, "pose": gate},
        )
        for t in TIMES
    ]
    for t, u in zip(TIMES, world_commands()):
        v = dict(zip("xyz", (R90.T @ u).tolist()))
        msgs.append(
            ("/setpoint", t, "my_msgs/msg/Setpoint", {"header": {"stamp": stamp(t), "frame_id": frame}, "velocity": v})
        )
    defs = {
        "geometry_msgs/msg/PoseStamped": ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"],
        "my_msgs/msg/Setpoint": _SETPOINT,
    }
    return write_mcap_ros2_msgdefs(tmp_path / "field.mcap", msgs, defs)


def test_cmd_field_on_cdr(tmp_path):
    log = _ros_cmd_field_log(tmp_path)
    topics = LogTopics(pose="/pose", command="/setpoint", gate=None, truth=None, cmd_field="velocity")
    flight = read_log(log, topics)
    assert (
        flight.cmd_frame == "body" and flight.cmd_frame_id == "base_link" and flight.cmd_type == "my_msgs/msg/Setpoint"
    )
    np.testing.assert_allclose(align(flight).u_nominal_world, world_commands(), atol=1e-12)
    with pytest.raises(LogError, match=r"/setpoint.*'twist\.linear'"):
        read_log(log, topics._replace(cmd_field="twist.linear"))
    with pytest.raises(LogError, match=r"/setpoint.*header"):  # not a 3-vector
        read_log(log, topics._replace(cmd_field="header"))
    with pytest.raises(InputError, match="cmd_field"):
        read_log(log, topics._replace(cmd_field="velocity..x"))


def _json_cmd_field_log(tmp_path, command):
    from mcap.writer import Writer

    from sbc_cli.logs.schemas import schema_bytes

    path = tmp_path / "field.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        pose_schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", schema_bytes("foxglove.PoseInFrame"))
        cmd_schema = w.register_schema("my.Command", "jsonschema", b'{"type": "object"}')
        gate_schema = w.register_schema("sbc.GateEstimate", "jsonschema", schema_bytes("sbc.GateEstimate"))
        pose_ch = w.register_channel("/pose", "json", pose_schema)
        cmd_ch = w.register_channel("/cmd", "json", cmd_schema)
        gate_ch = w.register_channel("/gate", "json", gate_schema)
        for i, (t, u) in enumerate(zip(TIMES, world_commands())):
            stamp = {"sec": t // 10**9, "nsec": t % 10**9}
            pose = {"position": dict(zip("xyz", X)), "orientation": dict(zip("xyzw", IDENTITY))}
            w.add_message(
                pose_ch, t, json.dumps({"timestamp": stamp, "frame_id": "world", "pose": pose}).encode(), t, i
            )
            w.add_message(cmd_ch, t, json.dumps(command(stamp, u)).encode(), t, i)
            gate = {"position": dict(zip("xyz", GATE)), "orientation": dict(zip("xyzw", IDENTITY))}
            bounds = {"translation_m": [0.0, 0.0, 0.0], "yaw_deg": 0.0}
            payload = {"timestamp": stamp, "gate_id": 0, "frame_id": "world", "pose": gate, "error_bounds": bounds}
            w.add_message(gate_ch, t, json.dumps(payload).encode(), t, i)
        w.finish()
    return path


def test_cmd_field_on_json(tmp_path):
    log = _json_cmd_field_log(tmp_path, lambda s, u: {"frame_id": "map", "setpoint": {"velocity": list(u)}})
    topics = LogTopics(pose="/pose", command="/cmd", gate=None, truth=None, cmd_field="setpoint.velocity")
    flight = read_log(log, topics)
    assert flight.cmd_frame == "world" and flight.cmd_frame_id == "map"
    np.testing.assert_array_equal(flight.cmd_velocity_mps, world_commands())
    # an object with x, y, z works as well; without a frame_id the frame must be given
    log = _json_cmd_field_log(tmp_path, lambda s, u: {"v": dict(zip("xyz", u))})
    with pytest.raises(LogError, match="cmd_frame"):
        read_log(log, topics._replace(cmd_field="v"))
    flight = read_log(log, topics._replace(cmd_field="v"), cmd_frame="world")
    np.testing.assert_array_equal(flight.cmd_velocity_mps, world_commands())


def test_time_source_stamp(tmp_path):
    """header.stamp instead of the log time: the bag's stamps are 7 ms before the log times."""
    lag = 7_000_000
    msgs = [("/pose", t, "pose_stamped", t - lag, "world", X, IDENTITY) for t in TIMES]
    msgs += [("/cmd_vel", t, "twist_stamped", t - lag, "world", u) for t, u in zip(TIMES, world_commands())]
    log = write_rosbag_messages(tmp_path / "bag", msgs)
    topics = LogTopics(pose="/pose", command="/cmd_vel", gate=None, truth=None, time_source="stamp")
    for fast in (True, False):
        flight = read_log(log, topics, fast=fast)
        np.testing.assert_array_equal(flight.cmd_time_ns, np.array(TIMES) - lag)
        np.testing.assert_array_equal(flight.pose_time_ns, np.array(TIMES) - lag)
    flight = read_log(log, topics._replace(time_source="log"))
    np.testing.assert_array_equal(flight.cmd_time_ns, TIMES)
    with pytest.raises(InputError, match="time_source"):
        read_log(log, topics._replace(time_source="header"))


def test_time_source_stamp_px4_and_unstamped(tmp_path):
    log = _px4_bag(tmp_path)
    flight = read_log(log, PX4_TOPICS._replace(time_source="stamp"))
    np.testing.assert_array_equal(flight.cmd_time_ns, (1000 + np.arange(N)) * 1000)
    log = _bag(tmp_path / "b", [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())])
    with pytest.raises(LogError, match="no header stamp"):
        read_log(log, TOPICS._replace(time_source="stamp"))


# --------------------------------------------------------------------------- the CLI


def test_cli_gate_glob_and_refused_repeats(tmp_path, gate_map):
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())])
    base = ["replay", str(log), "--map", str(gate_map), "--pose-topic", "/pose", "--cmd-topic", "/cmd_vel"]
    rep = tmp_path / "rep.json"
    res = CliRunner().invoke(
        app, [*base, "--gate-topic", "/gates/*/pose", "--cmd-frame", "world", "--report", str(rep)]
    )
    assert res.exit_code == 0, res.output
    assert json.loads(rep.read_text())["modified_steps"] == N // 4
    for flag, value in [("--pose-topic", "/pose"), ("--cmd-topic", "/cmd_vel"), ("--cmd-frame", "world")]:
        res = CliRunner().invoke(app, [*base, "--gate-topic", "/gates/*/pose", flag, value, flag, value])
        err = res.stderr.strip()
        assert res.exit_code != 0 and err.startswith("error:") and flag in err and len(err.splitlines()) == 1, err
    res = CliRunner().invoke(app, [*base, "--gate-topic", "/gates/*/pose", "--time", "header"])
    assert res.exit_code != 0 and "--time" in res.stderr and len(res.stderr.strip().splitlines()) == 1


# --------------------------------------------------------------------------- compiled = reference

_special = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1.0, 1e-310, -1e300, math.nan, math.inf]),
)
_frames = st.sampled_from(
    ["world", "map", "odom", "base_link", "body", "drone", "", "x/y", "gate_3", "world/gate_2", "drone/gate_7"]
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(st.tuples(_special, _special, _special), min_size=1, max_size=12),
    frame=_frames,
)
def test_compiled_equals_reference(tmp_path_factory, rows, frame):
    """Twist, TwistStamped, Odometry commands and per-topic PoseStamped gates, both readers."""
    d = tmp_path_factory.mktemp("cmp")
    msgs = []
    for i, (x, y, z) in enumerate(rows):
        t = TIMES[0] + i * DT
        stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
        v = {"x": x, "y": y, "z": z}
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}
        pose = {"position": v, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        msgs.append(
            (
                "/pose",
                t,
                "geometry_msgs/msg/PoseStamped",
                {"header": {"stamp": stamp, "frame_id": "world"}, "pose": pose},
            )
        )
        msgs.append(("/twist", t, "geometry_msgs/msg/Twist", {"linear": v, "angular": zero}))
        msgs.append(
            (
                "/ts",
                t,
                "geometry_msgs/msg/TwistStamped",
                {"header": {"stamp": stamp, "frame_id": frame}, "twist": {"linear": v, "angular": zero}},
            )
        )
        odom = {
            "header": {"stamp": stamp, "frame_id": "odom"},
            "child_frame_id": frame,
            "pose": {"pose": pose, "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": v, "angular": zero}, "covariance": [0.0] * 36},
        }
        msgs.append(("/odom", t, "nav_msgs/msg/Odometry", odom))
        msgs.append(
            (
                "/gates/g_4/pose",
                t,
                "geometry_msgs/msg/PoseStamped",
                {"header": {"stamp": stamp, "frame_id": frame}, "pose": pose},
            )
        )
    names = [
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/Twist",
        "geometry_msgs/msg/TwistStamped",
        "nav_msgs/msg/Odometry",
    ]
    log = write_mcap_ros2_msgdefs(d / "cmp.mcap", msgs, {n: ROS2_MSGDEFS[n] for n in names})
    for command in ("/twist", "/ts", "/odom"):
        for cmd_frame in (None, "world"):
            topics = LogTopics(pose="/pose", command=command, gate="/gates/*/pose", truth=None)
            results = []
            for fast in (True, False):
                try:
                    results.append(read_log(log, topics, fast=fast, cmd_frame=cmd_frame))
                except LogError as exc:
                    results.append(str(exc))
            a, b = results
            if isinstance(a, str) or isinstance(b, str):
                # both refuse (which topic's problem is named first may differ: the column reader
                # goes channel by channel through a chunk, the reference message by message)
                assert isinstance(a, str) and isinstance(b, str), (a, b)
                continue
            for name in (
                "cmd_time_ns",
                "cmd_velocity_mps",
                "gate_id",
                "gate_position_m",
                "gate_time_ns",
                "pose_position_m",
            ):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            assert (a.cmd_frame, a.gate_frame, a.skipped, a.cmd_frame_id) == (
                b.cmd_frame,
                b.gate_frame,
                b.skipped,
                b.cmd_frame_id,
            )


_f32 = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, math.nan, 3.4e38]),
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(
        st.tuples(
            st.tuples(_f32, _f32, _f32),
            st.tuples(_f32, _f32, _f32, _f32),
            st.sampled_from([0, 1, 2, 3, 255]),
            st.sampled_from([0, 1, 10**12, 9223372036854775, 9223372036854776, 2**64 - 1]),
        ),
        min_size=1,
        max_size=10,
    ),
    stamped=st.booleans(),
)
def test_px4_compiled_equals_reference(tmp_path_factory, rows, stamped):
    """VehicleOdometry poses and TrajectorySetpoint commands (NED -> ENU), both readers, log time or stamps."""
    d = tmp_path_factory.mktemp("px4cmp")
    msgs = []
    for i, (v, q, pose_frame, us) in enumerate(rows):
        t = TIMES[0] + i * DT
        us = min(us + i, 2**64 - 1)
        msgs.append(("/odo", t, "vehicle_odometry", us, pose_frame, v, q))
        msgs.append(("/sp", t, "trajectory_setpoint", us, v))
    log = write_rosbag_messages(d / "bag", msgs)
    topics = LogTopics(pose="/odo", command="/sp", gate=None, truth=None, time_source="stamp" if stamped else "log")
    results = []
    for fast in (True, False):
        try:
            results.append(read_log(log, topics, fast=fast))
        except LogError as exc:
            results.append(str(exc))
    a, b = results
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    for name in ("cmd_time_ns", "cmd_velocity_mps", "pose_time_ns", "pose_position_m", "pose_quat_xyzw"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.skipped == b.skipped and a.warnings == b.warnings


def test_cmd_field_output_types(tmp_path, gate_map, dmap):
    """A command read with cmd_field is written as the log's own command type: TwistStamped with the
    input's frame_id (ROS 2), sbc.VelocityCommand in world / body (JSON)."""
    log = _ros_cmd_field_log(tmp_path)
    out = tmp_path / "out.mcap"
    topics = LogTopics(pose="/pose", command="/setpoint", gate="/gates/*/pose", truth=None, cmd_field="velocity")
    rep = replay_log(log, gate_map, out=out, topics=topics)
    assert rep.modified_steps == N // 4
    safe = read_decoded(out, "/sbc/safe_cmd")
    assert {s for s, _, _ in safe} == {"geometry_msgs/msg/TwistStamped"}
    assert {m.header.frame_id for _, _, m in safe} == {"base_link"}
    got = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z] for _, _, m in safe])
    np.testing.assert_allclose(got, [R90.T @ expected_safe(dmap, X, u) for u in world_commands()], atol=1e-9)

    log = _json_cmd_field_log(tmp_path, lambda s, u: {"frame_id": "map", "setpoint": {"velocity": list(u)}})
    out = tmp_path / "out-json.mcap"
    res = CliRunner().invoke(
        app,
        ["replay", str(log), "--map", str(gate_map), "--pose-topic", "/pose", "--cmd-topic", "/cmd",
         "--cmd-field", "setpoint.velocity", "--gate-topic", "/gate", "--truth-topic", "", "-o", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    from mcap.reader import make_reader

    with open(out, "rb") as f:
        safe = [(s.name, json.loads(m.data)) for s, ch, m in make_reader(f).iter_messages(topics=["/sbc/safe_cmd"])]
    assert {name for name, _ in safe} == {"sbc.VelocityCommand"} and {p["frame_id"] for _, p in safe} == {"world"}
    got = [[p["linear"][k] for k in "xyz"] for _, p in safe]
    np.testing.assert_allclose(got, [expected_safe(dmap, X, u) for u in world_commands()], atol=1e-9)


@pytest.mark.parametrize("type_name", ["geometry_msgs/msg/Twist", "px4_msgs/msg/TrajectorySetpoint"])
@pytest.mark.parametrize("k", [3, 40])  # per message, and the probed block (k > 8)
def test_fixed_size_command_writer(tmp_path, type_name, k):
    """write_commands like a Twist / TrajectorySetpoint channel, read back by mcap_ros2's decoder."""
    from sbc_cli.logs import ChannelInfo, LogWriter

    like = ChannelInfo(0, "/cmd", "cdr", type_name, "ros2msg", ROS2_MSGDEFS[type_name].encode(), {})
    rng = np.random.default_rng(k)
    v = rng.normal(size=(k, 3)) * 3
    times = T0 + np.arange(k) * DT + 123_456
    out = tmp_path / "cmd.mcap"
    with LogWriter(out, "ros2", force=True) as w:
        w.write_safe_commands(times, v, "world", like=like)
        with pytest.raises(InputError, match="NED world") if type_name.startswith("px4") else contextlib.nullcontext():
            w.write_safe_commands(times, v, "body", like=like, topic="/other")
    msgs = read_decoded(out, "/sbc/safe_cmd")
    assert {s for s, _, _ in msgs} == {type_name} and len(msgs) == k
    if type_name == "geometry_msgs/msg/Twist":
        np.testing.assert_array_equal([[m.linear.x, m.linear.y, m.linear.z] for _, _, m in msgs], v)
    else:
        want = ned_from_enu_vectors(v).astype(np.float32)
        np.testing.assert_array_equal(np.array([list(m.velocity) for _, _, m in msgs], np.float32), want)
        assert [m.timestamp for _, _, m in msgs] == (times // 1000).tolist()
        assert all(np.isnan(list(m.acceleration)).all() and math.isnan(m.yawspeed) for _, _, m in msgs)


def test_pose_array_too_large_is_skipped_not_decoded(tmp_path):
    big = [(GATE, IDENTITY)] * 20_000  # 1.1 MB: more gates than any track
    gates = [("/gates", TIMES[0], "pose_array", TIMES[0], "world", big)]
    gates += [("/gates", t, "pose_array", t, "world", [(GATE, IDENTITY)]) for t in TIMES[1:]]
    log = _bag(tmp_path, [("/cmd_vel", t, "twist", u) for t, u in zip(TIMES, world_commands())], gates=gates)
    flight = read_log(log, TOPICS._replace(gate="/gates"))
    assert flight.skipped == {"/gates": 1} and any("too large" in w for w in flight.warnings)
    np.testing.assert_array_equal(flight.gate_id, [0] * (N - 1))
