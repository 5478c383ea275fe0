"""Fixture builders: ROS 2 bags written by independent writers (rosbags' Writer, mcap_ros2's Writer).

Each piece of issue 13 adds its own functions here; the functions below are the message-type
piece's (s5-msgs): messages as plain tuples, serialized by rosbags' typestore (ROS 2 Humble, plus
the px4_msgs definitions registered from their published text).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

# px4_msgs/msg/*.msg as published (PX4/px4_msgs, release 1.15+), comments dropped; written here, not
# taken from sbc_cli, so that a wrong definition in sbc_cli.logs.schemas shows up
PX4_MSG_TEXT = {
    "px4_msgs/msg/TrajectorySetpoint": (
        "uint32 MESSAGE_VERSION = 0\nuint64 timestamp\nfloat32[3] position\nfloat32[3] velocity\n"
        "float32[3] acceleration\nfloat32[3] jerk\nfloat32 yaw\nfloat32 yawspeed\n"
    ),
    "px4_msgs/msg/VehicleOdometry": (
        "uint32 MESSAGE_VERSION = 0\nuint64 timestamp\nuint64 timestamp_sample\nuint8 pose_frame\n"
        "uint8 POSE_FRAME_UNKNOWN = 0\nuint8 POSE_FRAME_NED = 1\nuint8 POSE_FRAME_FRD = 2\n"
        "float32[3] position\nfloat32[4] q\nuint8 velocity_frame\nuint8 VELOCITY_FRAME_UNKNOWN = 0\n"
        "uint8 VELOCITY_FRAME_NED = 1\nuint8 VELOCITY_FRAME_FRD = 2\nuint8 VELOCITY_FRAME_BODY_FRD = 3\n"
        "float32[3] velocity\nfloat32[3] angular_velocity\nfloat32[3] position_variance\n"
        "float32[3] orientation_variance\nfloat32[3] velocity_variance\nuint8 reset_counter\nint8 quality\n"
    ),
}


def typestore():
    """rosbags' ROS 2 Humble typestore with the px4_msgs types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in PX4_MSG_TEXT.items():
        store.register(get_types_from_msg(text, name))
    return store


def _stamp(store, time_ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=int(time_ns) // 10**9, nanosec=int(time_ns) % 10**9)


def _header(store, time_ns: int, frame_id: str):
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, time_ns), frame_id=frame_id)


def _vec(store, v):
    x, y, z = (float(c) for c in v)
    return store.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _pose(store, position, quat_xyzw):
    T = store.types
    x, y, z = (float(c) for c in position)
    qx, qy, qz, qw = (float(c) for c in quat_xyzw)
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )


def ros_message(store, kind: str, *args):
    """A rosbags message object of ``kind`` from plain values:

    * ``twist``: velocity (3,)
    * ``twist_stamped``: stamp ns, frame_id, velocity (3,)
    * ``pose_stamped``: stamp ns, frame_id, position (3,), quaternion xyzw (4,)
    * ``pose_array``: stamp ns, frame_id, list of (position, quaternion xyzw)
    * ``odometry``: stamp ns, frame_id, child_frame_id, position, quaternion xyzw, velocity
    * ``trajectory_setpoint``: timestamp us, velocity NED (3,) (position etc. NaN)
    * ``vehicle_odometry``: timestamp us, pose_frame, position NED (3,), q FRD->NED wxyz (4,)
    """
    T = store.types
    f32 = lambda v: np.asarray(v, dtype=np.float32)  # noqa: E731
    nan3 = f32([np.nan] * 3)
    if kind == "twist":
        return "geometry_msgs/msg/Twist", T["geometry_msgs/msg/Twist"](
            linear=_vec(store, args[0]), angular=_vec(store, (0, 0, 0))
        )
    if kind == "twist_stamped":
        t, frame, v = args
        twist = T["geometry_msgs/msg/Twist"](linear=_vec(store, v), angular=_vec(store, (0, 0, 0)))
        return "geometry_msgs/msg/TwistStamped", T["geometry_msgs/msg/TwistStamped"](
            header=_header(store, t, frame), twist=twist
        )
    if kind == "pose_stamped":
        t, frame, p, q = args
        return "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](
            header=_header(store, t, frame), pose=_pose(store, p, q)
        )
    if kind == "pose_array":
        t, frame, poses = args
        return "geometry_msgs/msg/PoseArray", T["geometry_msgs/msg/PoseArray"](
            header=_header(store, t, frame), poses=[_pose(store, p, q) for p, q in poses]
        )
    if kind == "odometry":
        t, frame, child, p, q, v = args
        cov = np.zeros(36)
        pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, p, q), covariance=cov)
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(store, v), angular=_vec(store, (0, 0, 0))), covariance=cov
        )
        return "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
            header=_header(store, t, frame), child_frame_id=child, pose=pose, twist=twist
        )
    if kind == "trajectory_setpoint":
        us, v = args
        return "px4_msgs/msg/TrajectorySetpoint", T["px4_msgs/msg/TrajectorySetpoint"](
            timestamp=int(us), position=nan3, velocity=f32(v), acceleration=nan3, jerk=nan3, yaw=np.nan, yawspeed=np.nan
        )
    if kind == "vehicle_odometry":
        us, pose_frame, p, q = args
        zeros = f32([0, 0, 0])
        return "px4_msgs/msg/VehicleOdometry", T["px4_msgs/msg/VehicleOdometry"](
            timestamp=int(us),
            timestamp_sample=int(us),
            pose_frame=int(pose_frame),
            position=f32(p),
            q=f32(q),
            velocity_frame=1,
            velocity=zeros,
            angular_velocity=zeros,
            position_variance=zeros,
            orientation_variance=zeros,
            velocity_variance=zeros,
            reset_counter=0,
            quality=0,
        )
    raise ValueError(f"unknown message kind {kind!r}")


def write_rosbag_messages(folder: Path, messages: Iterable[tuple], *, storage: str = "mcap") -> Path:
    """A rosbag2 folder written by rosbags' Writer; return the storage file (``.mcap`` or ``.db3``).

    ``messages``: (topic, log time ns, kind, *args) with ``kind`` and args as in :func:`ros_message`,
    in any order (written sorted by log time, stable).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    folder = Path(folder)
    connections = {}
    with Writer(folder, version=8, storage_plugin=plugin) as w:
        for topic, time_ns, kind, *args in sorted(messages, key=lambda m: m[1]):
            type_name, msg = ros_message(store, kind, *args)
            conn = connections.get(topic)
            if conn is None:
                conn = connections[topic] = w.add_connection(topic, type_name, typestore=store)
            w.write(conn, int(time_ns), bytes(store.serialize_cdr(msg, type_name)))
    files = sorted(folder.glob("*.mcap" if storage == "mcap" else "*.db3"))
    assert len(files) == 1, files
    return files[0]


def write_mcap_ros2(path: Path, messages: Iterable[tuple], msgdefs: dict[str, str]) -> Path:
    """An MCAP written by mcap_ros2's Writer: messages (topic, log time ns, type name, message dict)
    with the definitions ``msgdefs`` (type name -> text)."""
    from mcap_ros2.writer import Writer

    path = Path(path)
    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {name: w.register_msgdef(name, text) for name, text in msgdefs.items()}
        for topic, time_ns, type_name, message in sorted(messages, key=lambda m: m[1]):
            w.write_message(topic, schemas[type_name], message, log_time=int(time_ns), publish_time=int(time_ns))
        w.finish()
    return path


def read_decoded(path: Path, topic: str) -> list[tuple]:
    """(schema name, channel, decoded message) of every message on ``topic``, by mcap_ros2's decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(s.name, ch, m) for s, ch, _, m in reader.iter_decoded_messages(topics=[topic])]
