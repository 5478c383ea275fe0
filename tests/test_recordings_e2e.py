"""The issue-13 recordings end to end: a ROS 2 bag as ``ros2 bag record`` writes one, replayed as it is.

The bag is written by rosbags (not by sbc): a rosbag2 folder (metadata.yaml + .mcap),
``/tf_static`` with world -> odom (a yawed offset) and world -> gate_0, ``/tf`` with
odom -> base_link, ``/odom`` (nav_msgs/Odometry in odom), ``/cmd_vel`` (unstamped Twist, body
frame) and, for the topic cases, ``/gates/gate_0/pose`` (PoseStamped, frame_id "world").
Every distance the filter reports must equal the closed-form distance to the gate at the
drone's true world position, up to the map's lower-bound slack: a frame error shows.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.gate import gate_distance_m
from sbc_cli.maps.build import build_map

RES_M = 0.1
SLACK_M = RES_M * math.sqrt(3)  # the map's certified lookup is a lower bound within this
T0_NS = 1_700_000_000_000_000_000
DT_NS = 50_000_000  # 20 Hz
N = 60
GATE_W = np.array([5.0, 0.0, 1.5])  # gate_0 in the world, yaw 0 (opening normal +x)
ODOM_W = np.array([1.0, -0.5, 0.0])  # odom in the world ...
ODOM_YAW = math.radians(20.0)  # ... yawed by 20 deg
BODY_YAW = math.radians(30.0)  # the drone's heading in the world
V_WORLD = np.array([1.0, 0.0, 0.0])


def _rz(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _qz(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))  # xyzw


def true_positions():
    """(N, 3) world positions: a straight line at y = 0.9 (inside the bar's span) towards the gate's face."""
    x = np.linspace(2.0, 4.85, N)
    return np.stack([x, np.full(N, 0.9), np.full(N, 1.5)], axis=1)


def write_bag(folder, *, gate_topic_frame=None, storage="mcap", world="world"):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    Point, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Pose"]

    def header(t_ns, frame):
        return Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)

    def tfs(t_ns, parent, child, p, q):
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t_ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=Vec(x=p[0], y=p[1], z=p[2]), rotation=Quat(*q)),
        )

    R_o = _rz(ODOM_YAW)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(folder, version=8, storage_plugin=plugin) as w:
        c_static = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        c_tf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        c_odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        c_cmd = w.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=ts)
        c_gate = None
        if gate_topic_frame is not None:
            c_gate = w.add_connection("/gates/gate_0/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        static = T["tf2_msgs/msg/TFMessage"](
            transforms=[
                tfs(T0_NS, world, "odom", ODOM_W, _qz(ODOM_YAW)),
                tfs(T0_NS, world, "gate_0", GATE_W, _qz(0.0)),
            ]
        )
        w.write(c_static, T0_NS + 1, ts.serialize_cdr(static, "tf2_msgs/msg/TFMessage"))  # after the first pose
        v_body = _rz(BODY_YAW).T @ V_WORLD
        q_ob = _qz(BODY_YAW - ODOM_YAW)
        for i, p_w in enumerate(true_positions()):
            t = T0_NS + i * DT_NS
            p_o = R_o.T @ (p_w - ODOM_W)
            tf = T["tf2_msgs/msg/TFMessage"](transforms=[tfs(t, "odom", "base_link", p_o, q_ob)])
            w.write(c_tf, t, ts.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
            odom = T["nav_msgs/msg/Odometry"](
                header=header(t, "odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=Pose(position=Point(x=p_o[0], y=p_o[1], z=p_o[2]), orientation=Quat(*q_ob)),
                    covariance=np.zeros(36),
                ),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=Vec(*v_body), angular=Vec(0.0, 0.0, 0.0)),
                    covariance=np.zeros(36),
                ),
            )
            w.write(c_odom, t, ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
            if c_gate is not None:
                g = T["geometry_msgs/msg/PoseStamped"](
                    header=header(t, gate_topic_frame),
                    pose=Pose(position=Point(x=GATE_W[0], y=GATE_W[1], z=GATE_W[2]), orientation=Quat(*_qz(0.0))),
                )
                w.write(c_gate, t + 1000, ts.serialize_cdr(g, "geometry_msgs/msg/PoseStamped"))
            cmd = T["geometry_msgs/msg/Twist"](linear=Vec(*v_body), angular=Vec(0.0, 0.0, 0.0))
            w.write(c_cmd, t + 2000, ts.serialize_cdr(cmd, "geometry_msgs/msg/Twist"))
    return folder


@pytest.fixture(scope="module")
def gate_map(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("e2e-map") / "gate.h5", resolution_m=RES_M).path


def _diagnostics(path):
    """(gate_id, d_m) of every /sbc/diagnostics message, read by mcap's own reader and mcap_ros2's decoder
    (a replay of a ROS 2 bag writes them in CDR, as every other topic: sbc_msgs/msg/FilterDiagnostics)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/sbc/diagnostics"]):
            assert channel.message_encoding == "cdr" and schema.name == "sbc_msgs/msg/FilterDiagnostics"
            d = DecoderFactory().decoder_for("cdr", schema)(message.data)
            out.append((d.gate_id, d.d_m))
    return out


def _replay(tmp_path, bag, gate_map, *args):
    out, rep = tmp_path / "out.mcap", tmp_path / "report.json"
    r = CliRunner().invoke(
        app,
        [
            "replay",
            str(bag),
            "--map",
            str(gate_map),
            "-o",
            str(out),
            "--report",
            str(rep),
            "--cmd-topic",
            "/cmd_vel",
            *args,
        ],
    )
    return r, out, rep


def _check_distances(out, report):
    closed = gate_distance_m(true_positions() - GATE_W)  # gate yaw 0: the gate frame is the world, shifted
    diag = _diagnostics(out)
    assert len(diag) == N
    ids = {g for g, _ in diag}
    assert ids == {0}, ids
    d = np.array([x for _, x in diag])
    assert np.all(d <= closed + 1e-9), np.max(d - closed)
    assert np.all(d >= closed - SLACK_M), np.min(d - closed)
    assert report["min_distance_m"] == pytest.approx(float(d.min()), abs=1e-12)
    assert report["modified_steps"] > 0  # the line runs into the bar


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_folder_with_tf_pose_and_gate_frames(tmp_path, gate_map, storage):
    bag = write_bag(tmp_path / "rosbag2_flight", storage=storage)
    r, out, rep = _replay(tmp_path, bag, gate_map, "--pose-frame", "base_link", "--gate-frames", "gate_*")
    assert r.exit_code == 0, r.output
    _check_distances(out, json.loads(rep.read_text()))


def test_odometry_in_odom_is_resolved_to_the_world_through_tf(tmp_path, gate_map):
    bag = write_bag(tmp_path / "rosbag2_flight")
    r, out, rep = _replay(tmp_path, bag, gate_map, "--pose-topic", "/odom", "--gate-frames", "gate_*")
    assert r.exit_code == 0, r.output
    _check_distances(out, json.loads(rep.read_text()))


def test_per_gate_pose_topics_with_a_standard_frame_id_are_read(tmp_path, gate_map):
    bag = write_bag(tmp_path / "rosbag2_flight", gate_topic_frame="world")
    r, out, rep = _replay(tmp_path, bag, gate_map, "--pose-frame", "base_link", "--gate-topic", "/gates/*/pose")
    assert r.exit_code == 0, r.output
    _check_distances(out, json.loads(rep.read_text()))


def test_gate_poses_in_an_unknown_frame_are_no_all_clear(tmp_path, gate_map):
    # every gate message is in a frame the tree does not have: nothing is checked, which is an error
    bag = write_bag(tmp_path / "rosbag2_flight", gate_topic_frame="camera_optical")
    r, out, rep = _replay(tmp_path, bag, gate_map, "--pose-frame", "base_link", "--gate-topic", "/gates/*/pose")
    assert r.exit_code != 0, r.output
    assert not out.exists()


def test_a_tree_rooted_in_map_gives_the_arrows_in_map(tmp_path, gate_map):
    # no "world" frame: the tree's root "map" is the world (announced), and the outputs say so
    from mcap.reader import make_reader

    bag = write_bag(tmp_path / "rosbag2_flight", world="map")
    r, out, rep = _replay(tmp_path, bag, gate_map, "--pose-frame", "base_link", "--gate-frames", "gate_*")
    assert r.exit_code == 0, r.output
    _check_distances(out, json.loads(rep.read_text()))
    from mcap_ros2.decoder import DecoderFactory

    with open(out, "rb") as f:  # visualization_msgs/msg/MarkerArray, as a ROS 2 bag's replay writes them
        frames = {
            marker.header.frame_id
            for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/sbc/arrows"]
            )
            for marker in m.markers
        }
    assert frames == {"map"}
