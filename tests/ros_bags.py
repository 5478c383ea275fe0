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
