"""Fixture builders of the TF tests: ROS 2 bags written by independent writers (rosbags, mcap_ros2), never by sbc."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------- TF (s5-tf)

_SEP = "=" * 80
#: tf2_msgs/msg/TFMessage as ros2/common_interfaces defines it, for mcap_ros2's writer
TF_MESSAGE_MSGDEF = (
    "geometry_msgs/TransformStamped[] transforms\n"
    f"{_SEP}\nMSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "Transform transform\n"
    f"{_SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    f"{_SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    f"{_SEP}\nMSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    f"{_SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    f"{_SEP}\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
)


def typestore():
    """rosbags' ROS 2 Humble type store."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _stamp(ts, time_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(time_ns // 10**9), nanosec=int(time_ns % 10**9))


def _header(ts, time_ns: int, frame: str):
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, time_ns), frame_id=frame)


def _vec3(ts, v):
    return ts.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(ts, q):
    return ts.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def tf_message(ts, transforms):
    """A tf2_msgs/msg/TFMessage of ``(stamp_ns, parent, child, translation (3,), quat_xyzw (4,))`` tuples."""
    T = ts.types
    items = [
        T["geometry_msgs/msg/TransformStamped"](
            header=_header(ts, stamp, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=_vec3(ts, tr), rotation=_quat(ts, q)),
        )
        for stamp, parent, child, tr, q in transforms
    ]
    return T["tf2_msgs/msg/TFMessage"](transforms=items)


def odometry(ts, time_ns: int, frame: str, child: str, position, quat_xyzw, velocity=(0.0, 0.0, 0.0)):
    """A nav_msgs/msg/Odometry: the pose in ``frame``, the twist in ``child``."""
    T = ts.types
    point = T["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=float(position[2]))
    pose = T["geometry_msgs/msg/Pose"](position=point, orientation=_quat(ts, quat_xyzw))
    twist = T["geometry_msgs/msg/Twist"](linear=_vec3(ts, velocity), angular=_vec3(ts, (0, 0, 0)))
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, time_ns, frame),
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def twist_stamped(ts, time_ns: int, frame: str, velocity):
    """A geometry_msgs/msg/TwistStamped (linear ``velocity`` in ``frame``)."""
    T = ts.types
    twist = T["geometry_msgs/msg/Twist"](linear=_vec3(ts, velocity), angular=_vec3(ts, (0, 0, 0)))
    return T["geometry_msgs/msg/TwistStamped"](header=_header(ts, time_ns, frame), twist=twist)


def pose_stamped(ts, time_ns: int, frame: str, position, quat_xyzw):
    """A geometry_msgs/msg/PoseStamped."""
    T = ts.types
    point = T["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=float(position[2]))
    pose = T["geometry_msgs/msg/Pose"](position=point, orientation=_quat(ts, quat_xyzw))
    return T["geometry_msgs/msg/PoseStamped"](header=_header(ts, time_ns, frame), pose=pose)


def write_rosbags_bag(folder: Path, messages, storage: str = "mcap") -> Path:
    """A rosbag2 folder written by ``rosbags.rosbag2.Writer``, from ``(topic, log_time_ns, message)``
    in order (messages from the functions above). Returns the storage file (``.mcap`` or ``.db3``)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    folder = Path(folder)
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        connections = {}
        for topic, time_ns, msg in messages:
            conn = connections.get(topic)
            if conn is None:
                conn = connections[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conn, int(time_ns), ts.serialize_cdr(msg, msg.__msgtype__))
    return next(folder.glob("*.mcap" if storage == "mcap" else "*.db3"))


def write_mcap_ros2_tf(path: Path, messages, msgdefs: dict[str, str] | None = None) -> Path:
    """An MCAP written by ``mcap_ros2.writer.Writer`` from ``(topic, type name, log_time_ns, dict)``.

    ``msgdefs`` adds or overrides message definitions (type -> text); TFMessage's is built in.
    """
    from mcap_ros2.writer import Writer

    from sbc_cli.logs import ROS2_MSGDEFS

    defs = {**ROS2_MSGDEFS, "tf2_msgs/msg/TFMessage": TF_MESSAGE_MSGDEF, **(msgdefs or {})}
    path = Path(path)
    with open(path, "wb") as f:
        writer = Writer(f)
        schemas = {}
        for topic, kind, time_ns, msg in messages:
            if kind not in schemas:
                schemas[kind] = writer.register_msgdef(kind, defs[kind])
            writer.write_message(topic, schemas[kind], msg, log_time=int(time_ns), publish_time=int(time_ns))
        writer.finish()
    return path


def tf_dict(transforms) -> dict:
    """The dict (for mcap_ros2's writer) of a TFMessage of ``(stamp_ns, parent, child, t, q_xyzw)``."""
    items = []
    for stamp, parent, child, tr, q in transforms:
        items.append(
            {
                "header": {"stamp": {"sec": int(stamp // 10**9), "nanosec": int(stamp % 10**9)}, "frame_id": parent},
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", map(float, tr))),
                    "rotation": dict(zip("xyzw", map(float, q))),
                },
            }
        )
    return {"transforms": items}


def twist_dict(time_ns: int, frame: str, velocity) -> dict:
    """The dict of a geometry_msgs/msg/TwistStamped."""
    return {
        "header": {"stamp": {"sec": int(time_ns // 10**9), "nanosec": int(time_ns % 10**9)}, "frame_id": frame},
        "twist": {"linear": dict(zip("xyz", map(float, velocity))), "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
    }
