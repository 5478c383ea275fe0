"""ROS 2 bags written by independent writers (``rosbags``' rosbag2 Writer, mcap storage and
sqlite3 storage, and ``mcap_ros2``'s writer), never by sbc's own writer: the fixtures of the
bag readers. Each piece of issue 13 adds its own builders here.

Messages are given as :class:`Msg` ``(topic, type, fields, time_ns)``, ``fields`` a plain dict
of the message (nested dicts, lists for sequences), turned into the type store's classes here.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "BAR_GATE_M",
    "BAR_DRONE_M",
    "Msg",
    "bar_flight",
    "msgdef",
    "pose_stamped",
    "split_bag",
    "tf_message",
    "transform",
    "twist_stamped",
    "write_mcap_ros2",
    "write_rosbag",
    # s5-msgs
    "PX4_MSG_TEXT",
    "read_decoded",
    "ros_message",
    "typestore",
    "write_mcap_ros2_msgdefs",
    "write_rosbag_messages",
]

T0_NS = 1_700_000_000 * 10**9
DT_NS = 50_000_000  # 20 Hz
#: the scene of tests/test_replay.py's bar_log: gate 0 at BAR_GATE_M (normal +x), the drone
#: 0.6 m in front of its +y side bar; commands cycle into the bar (modified), along z, along -y, away
BAR_GATE_M = (5.0, 0.0, 2.0)
BAR_DRONE_M = (4.4, 0.9, 2.0)
BAR_PATTERN = ((2.0, 0.0, 0.0), (0.0, 0.0, 2.0), (0.0, -1.5, 0.0), (-2.0, 0.0, 0.0))


class Msg(NamedTuple):
    topic: str
    type: str
    fields: dict
    time_ns: int


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def msgdef(type_name: str) -> str:
    """The ros2msg definition of ``type_name`` as rosbags generates it."""
    return _store().generate_msgdef(type_name, ros_version=2)[0]


def _stamp(time_ns: int) -> dict:
    return {"sec": time_ns // 10**9, "nanosec": time_ns % 10**9}


def _header(time_ns: int, frame: str) -> dict:
    return {"stamp": _stamp(time_ns), "frame_id": frame}


def _vec(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def pose_stamped(time_ns: int, frame: str, position, quat_xyzw=(0, 0, 0, 1)) -> dict:
    return {"header": _header(time_ns, frame), "pose": {"position": _vec(position), "orientation": _quat(quat_xyzw)}}


def twist_stamped(time_ns: int, frame: str, linear, angular=(0, 0, 0)) -> dict:
    return {"header": _header(time_ns, frame), "twist": {"linear": _vec(linear), "angular": _vec(angular)}}


def transform(time_ns: int, parent: str, child: str, translation, quat_xyzw=(0, 0, 0, 1)) -> dict:
    """A geometry_msgs/TransformStamped."""
    return {
        "header": _header(time_ns, parent),
        "child_frame_id": child,
        "transform": {"translation": _vec(translation), "rotation": _quat(quat_xyzw)},
    }


def tf_message(*transforms: dict) -> dict:
    return {"transforms": list(transforms)}


def _build(store, type_name: str, value: dict):
    """A type store object of ``type_name`` from a plain dict (fields from the store's field definitions)."""
    _, fields = store.fielddefs[type_name]
    kwargs = {}
    for name, (kind, spec) in fields:
        v = value[name]
        if kind.name == "NAME":
            v = _build(store, spec, v)
        elif kind.name in ("SEQUENCE", "ARRAY"):
            inner_kind, inner = spec[0]
            if inner_kind.name == "NAME":
                v = [_build(store, inner, x) for x in v]
            elif inner[0] != "string":
                v = np.asarray(v, dtype=np.float64 if inner[0].startswith("float") else inner[0])
        kwargs[name] = v
    return store.types[type_name](**kwargs)


def serialize(message: Msg, store=None) -> bytes:
    """The CDR bytes of a message, by rosbags."""
    store = store or _store()
    obj = _build(store, message.type, message.fields)
    return bytes(store.serialize_cdr(obj, message.type))


def write_rosbag(folder: Path, messages: list[Msg], *, storage: str = "mcap", pre_iron: bool = False) -> Path:
    """A rosbag2 folder as ``ros2 bag record`` writes it (rosbags' Writer): metadata.yaml and one file.

    ``pre_iron`` (sqlite3 only): the file keeps no message definitions (schema 3, as Humble's).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _store()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        conns: dict[tuple[str, str], Any] = {}
        for m in messages:
            key = (m.topic, m.type)
            if key not in conns:
                conns[key] = writer.add_connection(m.topic, m.type, typestore=store)
            writer.write(conns[key], m.time_ns, serialize(m, store))
    if pre_iron:
        import sqlite3

        db = folder / f"{folder.name}.db3"
        con = sqlite3.connect(db)
        con.execute("DELETE FROM message_definitions")
        con.execute("UPDATE schema SET schema_version = 3")
        con.commit()
        con.close()
    return folder


def split_bag(folder: Path, parts: list[list[Msg]], *, storage: str = "mcap") -> Path:
    """A split bag: ``<folder>/<name>_<i>.<ext>`` per part (each written by rosbags' Writer) and one
    metadata.yaml listing them in order, as rosbag2 writes a bag split by size or duration."""
    import yaml

    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    ext = "mcap" if storage == "mcap" else "db3"
    names, infos = [], []
    for i, part in enumerate(parts):
        tmp = folder.parent / f".{folder.name}-part{i}"
        write_rosbag(tmp, part, storage=storage)
        name = f"{folder.name}_{i}.{ext}"
        (tmp / f"{tmp.name}.{ext}").rename(folder / name)
        infos.append(yaml.safe_load((tmp / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
        shutil.rmtree(tmp)
        names.append(name)
    info = dict(infos[0])
    info["relative_file_paths"] = names
    info["files"] = [dict(f["files"][0], path=n) for f, n in zip(infos, names)]
    info["message_count"] = sum(f["message_count"] for f in infos)
    (folder / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    return folder


def write_mcap_ros2(path: Path, messages: list[Msg]) -> Path:
    """A single .mcap written by mcap_ros2's Writer (definitions generated by rosbags)."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {}
        for m in messages:
            if m.type not in schemas:
                schemas[m.type] = w.register_msgdef(m.type, msgdef(m.type))
            w.write_message(m.topic, schemas[m.type], m.fields, log_time=m.time_ns, publish_time=m.time_ns)
        w.finish()
    return Path(path)


def bar_flight(n: int = 40, *, t0_ns: int = T0_NS, tf: bool = True, start: int = 0) -> list[Msg]:
    """The bar scene as a ROS 2 recording, in sbc's conventions: /drone/pose (PoseStamped, world),
    /policy/cmd (TwistStamped, world), /perception/gate (PoseStamped, ``world/gate_0``), and a TF tree
    (/tf_static: world -> odom, world -> gate_0 latched at the first step; /tf: odom -> base_link).

    Steps ``start .. start + n - 1`` (a split bag's second part starts where the first ended)."""
    out: list[Msg] = []
    if tf and start == 0:
        out.append(
            Msg(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                tf_message(
                    transform(t0_ns, "world", "odom", (0.0, 0.0, 0.0)),
                    transform(t0_ns, "world", "gate_0", BAR_GATE_M),
                ),
                t0_ns,
            )
        )
    for i in range(start, start + n):
        t = t0_ns + i * DT_NS
        out.append(Msg("/drone/pose", "geometry_msgs/msg/PoseStamped", pose_stamped(t, "world", BAR_DRONE_M), t))
        if tf:
            tfm = tf_message(transform(t, "odom", "base_link", BAR_DRONE_M))
            out.append(Msg("/tf", "tf2_msgs/msg/TFMessage", tfm, t))
        gate = pose_stamped(t, "world/gate_0", BAR_GATE_M)
        out.append(Msg("/perception/gate", "geometry_msgs/msg/PoseStamped", gate, t))
        u = BAR_PATTERN[i % 4]
        out.append(Msg("/policy/cmd", "geometry_msgs/msg/TwistStamped", twist_stamped(t, "world", u), t))
    return out


# --------------------------------------------------------------------------- s5-msgs: message types
# Messages as plain tuples (:func:`ros_message`), serialized by rosbags' typestore with the px4_msgs
# definitions registered from their published text.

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


def _msg_stamp(store, time_ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=int(time_ns) // 10**9, nanosec=int(time_ns) % 10**9)


def _msg_header(store, time_ns: int, frame_id: str):
    return store.types["std_msgs/msg/Header"](stamp=_msg_stamp(store, time_ns), frame_id=frame_id)


def _msg_vec(store, v):
    x, y, z = (float(c) for c in v)
    return store.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _msg_pose(store, position, quat_xyzw):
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
            linear=_msg_vec(store, args[0]), angular=_msg_vec(store, (0, 0, 0))
        )
    if kind == "twist_stamped":
        t, frame, v = args
        twist = T["geometry_msgs/msg/Twist"](linear=_msg_vec(store, v), angular=_msg_vec(store, (0, 0, 0)))
        return "geometry_msgs/msg/TwistStamped", T["geometry_msgs/msg/TwistStamped"](
            header=_msg_header(store, t, frame), twist=twist
        )
    if kind == "pose_stamped":
        t, frame, p, q = args
        return "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](
            header=_msg_header(store, t, frame), pose=_msg_pose(store, p, q)
        )
    if kind == "pose_array":
        t, frame, poses = args
        return "geometry_msgs/msg/PoseArray", T["geometry_msgs/msg/PoseArray"](
            header=_msg_header(store, t, frame), poses=[_msg_pose(store, p, q) for p, q in poses]
        )
    if kind == "odometry":
        t, frame, child, p, q, v = args
        cov = np.zeros(36)
        pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=_msg_pose(store, p, q), covariance=cov)
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_msg_vec(store, v), angular=_msg_vec(store, (0, 0, 0))),
            covariance=cov,
        )
        return "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
            header=_msg_header(store, t, frame), child_frame_id=child, pose=pose, twist=twist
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


def write_rosbag_messages(folder: Path, messages: list[tuple], *, storage: str = "mcap") -> Path:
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


def write_mcap_ros2_msgdefs(path: Path, messages: list[tuple], msgdefs: dict[str, str]) -> Path:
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
