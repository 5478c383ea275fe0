"""ROS 2 bags as ``ros2 bag record`` writes them (written here by rosbags and mcap_ros2, not by sbc):
a rosbag2 folder, its metadata.yaml, a split bag, a single .mcap, a .db3 (Iron and pre-Iron),
untrusted metadata (paths outside the folder, missing and damaged files), the replay's output
of a bag, and ``sbc inspect`` (TF frames, the suggested command)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hostile import one_line_error
from ros_bags import (
    BAR_DRONE_M,
    BAR_GATE_M,
    BAR_PATTERN,
    DT_NS,
    T0_NS,
    Msg,
    bar_flight,
    msgdef,
    pose_stamped,
    split_bag,
    tf_message,
    transform,
    write_mcap_ros2,
    write_rosbag,
)
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import LogError
from sbc_cli.logs import inspect_log, iter_log_messages, read_log
from sbc_cli.logs.bag import resolve_log
from sbc_cli.maps.build import build_map
from sbc_cli.replay import replay_log

ARRAYS = (
    "pose_time_ns",
    "pose_position_m",
    "pose_quat_xyzw",
    "cmd_time_ns",
    "cmd_velocity_mps",
    "gate_time_ns",
    "gate_id",
    "gate_position_m",
    "gate_quat_xyzw",
)


@pytest.fixture(scope="module")
def bag_map(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("bag-map") / "gate.h5", resolution_m=0.1).path


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], terminal_width=250)


def same_arrays(a, b):
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.cmd_frame == b.cmd_frame and a.gate_frame == b.gate_frame


def check_bar(flight, n):
    """The bar scene's values, by hand."""
    np.testing.assert_array_equal(flight.cmd_time_ns, T0_NS + DT_NS * np.arange(n))
    np.testing.assert_array_equal(flight.cmd_velocity_mps, np.array(BAR_PATTERN * (n // 4)))
    np.testing.assert_array_equal(flight.pose_position_m, np.tile(BAR_DRONE_M, (n, 1)))
    np.testing.assert_array_equal(flight.gate_position_m, np.tile(BAR_GATE_M, (n, 1)))
    assert set(flight.gate_id.tolist()) == {0} and flight.cmd_frame == "world" and flight.gate_frame == "world"


# --------------------------------------------------------------------------- what LOG may be


def test_folder_metadata_file_and_storage_file_are_one_log(tmp_path):
    bag = write_rosbag(tmp_path / "flight", bar_flight(12))
    whole = read_log(bag)
    check_bar(whole, 12)
    assert whole.encoding == "ros2" and whole.path == bag and not whole.warnings
    for other in (bag / "metadata.yaml", bag / "flight.mcap"):
        same_arrays(read_log(other), whole)
    assert resolve_log(bag).files == (bag / "flight.mcap",) and resolve_log(bag).storage == "mcap"


def test_single_mcap_written_by_mcap_ros2(tmp_path):
    path = write_mcap_ros2(tmp_path / "one.mcap", bar_flight(8))
    check_bar(read_log(path), 8)
    same_arrays(read_log(path), read_log(write_rosbag(tmp_path / "bag", bar_flight(8))))


@pytest.mark.parametrize("pre_iron", [False, True], ids=["iron", "pre-iron"])
def test_db3_reads_as_the_mcap_bag(tmp_path, pre_iron):
    mcap = read_log(write_rosbag(tmp_path / "m", bar_flight(12)))
    bag = write_rosbag(tmp_path / "d", bar_flight(12), storage="sqlite3", pre_iron=pre_iron)
    for given in (bag, bag / "metadata.yaml", bag / "d.db3"):
        flight = read_log(given)
        same_arrays(flight, mcap)
        assert flight.encoding == "ros2" and not flight.warnings
    # the ros2msg definition of each type: the file's, or (pre-Iron) the type store's
    cmd = read_log(bag).command_channel
    assert cmd.schema_name == "geometry_msgs/msg/TwistStamped" and cmd.schema_encoding == "ros2msg"
    assert cmd.schema_data.decode() == msgdef("geometry_msgs/msg/TwistStamped")
    same_arrays(read_log(bag, fast=False), mcap)  # the reference path (message tuples) reads the same
    assert inspect_log(bag, fast=False)["channels"] == inspect_log(bag)["channels"]
    messages = list(iter_log_messages(bag))
    assert [m[:4] + m[5:8] for m in iter_log_messages(bag, fast=False)] == [m[:4] + m[5:8] for m in messages]
    assert len(messages) == 1 + 4 * 12 and [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)
    tf = [m for m in messages if m.topic == "/tf_static"][0].payload
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [("world", "odom"), ("world", "gate_0")]


def test_split_bag_is_one_log(tmp_path):
    split = split_bag(tmp_path / "s", [bar_flight(8), bar_flight(12, start=8)])
    assert [p.name for p in resolve_log(split).files] == ["s_0.mcap", "s_1.mcap"]
    flight = read_log(split)
    check_bar(flight, 20)
    same_arrays(flight, read_log(write_rosbag(tmp_path / "whole", bar_flight(20))))
    assert flight.message_counts["/policy/cmd"] == 20
    # one channel per topic, whatever the files
    assert sorted(c.topic for c in flight.channels) == [
        "/drone/pose",
        "/perception/gate",
        "/policy/cmd",
        "/tf",
        "/tf_static",
    ]
    times = [m.log_time_ns for m in iter_log_messages(split, topics=["/policy/cmd"])]
    assert times == (T0_NS + DT_NS * np.arange(20)).tolist()


def test_split_db3_bag(tmp_path):
    split = split_bag(tmp_path / "s", [bar_flight(8), bar_flight(8, start=8)], storage="sqlite3")
    check_bar(read_log(split), 16)


def test_split_bag_must_continue_in_time(tmp_path):
    split = split_bag(tmp_path / "s", [bar_flight(8, start=8), bar_flight(8)])
    with pytest.raises(LogError, match="time does not increase") as e:
        read_log(split)
    assert e.value.path == split / "s_1.mcap"


def test_folder_without_metadata(tmp_path):
    one = write_rosbag(tmp_path / "one", bar_flight(8))
    (one / "metadata.yaml").unlink()
    check_bar(read_log(one), 8)
    # the parts of one split bag, read in the order of their index (2 before 10)
    split = split_bag(tmp_path / "s", [bar_flight(8), bar_flight(8, start=8)])
    (split / "metadata.yaml").unlink()
    (split / "s_0.mcap").rename(split / "s_2.mcap")
    (split / "s_1.mcap").rename(split / "s_10.mcap")
    assert [p.name for p in resolve_log(split).files] == ["s_2.mcap", "s_10.mcap"]
    check_bar(read_log(split), 16)
    # files that are not one bag's parts: refused, with what to do
    shutil.copy(split / "s_2.mcap", split / "other.mcap")
    with pytest.raises(LogError, match="not the parts of one split bag.*ros2 bag reindex"):
        read_log(split)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LogError, match="not a rosbag2 folder"):
        read_log(empty)


# --------------------------------------------------------------------------- untrusted bags


def _edit_metadata(bag: Path, **changes) -> Path:
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"].update(changes)
    meta.write_text(yaml.safe_dump(doc))
    return meta


@pytest.mark.parametrize("name", ["../x.mcap", "/tmp/x.mcap", "a/../../x.mcap", "C:/x.mcap", "..\\x.mcap"])
def test_metadata_pointing_outside_is_refused(tmp_path, name, bag_map):
    bag = write_rosbag(tmp_path / "b", bar_flight(4))
    shutil.copy(bag / "b.mcap", tmp_path / "x.mcap")
    meta = _edit_metadata(bag, relative_file_paths=[name])
    with pytest.raises(LogError, match="outside the bag folder") as e:
        read_log(bag)
    assert e.value.path == meta
    one_line_error(run("replay", bag, "--map", bag_map, "-o", tmp_path / "o.mcap"), "metadata.yaml", "outside")


def test_metadata_link_out_of_the_folder_is_refused(tmp_path):
    bag = write_rosbag(tmp_path / "b", bar_flight(4))
    shutil.copy(bag / "b.mcap", tmp_path / "x.mcap")
    os.symlink(tmp_path / "x.mcap", bag / "link.mcap")
    _edit_metadata(bag, relative_file_paths=["link.mcap"])
    with pytest.raises(LogError, match="leads outside the bag folder"):
        read_log(bag)


def test_missing_file_is_refused(tmp_path):
    split = split_bag(tmp_path / "s", [bar_flight(4), bar_flight(4, start=4)])
    (split / "s_1.mcap").unlink()
    with pytest.raises(LogError, match="'s_1.mcap', which is missing"):
        read_log(split)
    one_line_error(run("inspect", split), "metadata.yaml", "s_1.mcap")


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"storage_identifier": "rosbag_v2"}, "storage_identifier 'rosbag_v2' is not read"),
        ({"compression_format": "lz4", "compression_mode": "FILE"}, "compression_format 'lz4' is not read"),
        ({"relative_file_paths": []}, "non-empty list"),
        ({"relative_file_paths": "b.mcap"}, "non-empty list"),
        ({"relative_file_paths": ["b.mcap", "b.mcap"]}, "twice"),
        ({"relative_file_paths": ["metadata.yaml"]}, "not a .mcap file"),
    ],
)
def test_bad_metadata_is_refused(tmp_path, changes, match):
    bag = write_rosbag(tmp_path / "b", bar_flight(4))
    _edit_metadata(bag, **changes)
    with pytest.raises(LogError, match=match):
        read_log(bag)


@pytest.mark.parametrize(
    "text, match",
    [
        ("a: [1, 2\n", "not valid YAML at line"),
        ("- just a list\n", "no rosbag2_bagfile_information"),
        ("rosbag2_bagfile_information: 3\n", "no rosbag2_bagfile_information"),
        ("x: !!python/object/apply:os.system ['true']\n", "not valid YAML"),
        ("\xff\xfe\x00garbage", "not valid YAML|not a rosbag2 metadata file"),
    ],
)
def test_metadata_that_is_not_rosbag2_yaml(tmp_path, text, match):
    bag = write_rosbag(tmp_path / "b", bar_flight(4))
    (bag / "metadata.yaml").write_bytes(text.encode("latin-1"))
    with pytest.raises(LogError, match=match) as e:
        read_log(bag)
    assert e.value.path == bag / "metadata.yaml"


def test_metadata_size_limit(tmp_path, monkeypatch):
    from sbc_cli.logs import bag as bag_module

    bag = write_rosbag(tmp_path / "b", bar_flight(4))
    monkeypatch.setattr(bag_module, "MAX_METADATA_BYTES", 100)
    with pytest.raises(LogError, match="larger than 100 bytes"):
        read_log(bag)


def test_damaged_second_file(tmp_path, bag_map):
    split = split_bag(tmp_path / "s", [bar_flight(8), bar_flight(8, start=8)])
    second = split / "s_1.mcap"
    data = second.read_bytes()
    # cut off: the first file and what is readable of the second, with a warning naming it
    second.write_bytes(data[: len(data) // 2])
    flight = read_log(split)
    assert 8 <= len(flight.cmd_time_ns) < 16
    assert flight.warnings and all(w.startswith("s_1.mcap: ") for w in flight.warnings)
    # not an MCAP at all: one line naming the file
    second.write_bytes(b"garbage" * 100)
    with pytest.raises(LogError, match="not an MCAP file") as e:
        read_log(split)
    assert e.value.path == second
    one_line_error(run("replay", split, "--map", bag_map, "-o", tmp_path / "o.mcap"), "s_1.mcap", "not an MCAP")
    assert not (tmp_path / "o.mcap").exists()


def test_damaged_db3(tmp_path):
    bag = write_rosbag(tmp_path / "d", bar_flight(8), storage="sqlite3")
    db = bag / "d.db3"
    db.write_bytes(b"SQLite format 3\x00" + b"\x00" * 50 + b"garbage" * 300)
    with pytest.raises(LogError, match="not a readable rosbag2 sqlite3 file") as e:
        read_log(bag)
    assert e.value.path == db
    db.write_bytes(b"not a database at all" * 100)
    one_line_error(run("inspect", db), "d.db3", "sqlite3")


@pytest.mark.parametrize("topics", [5, "x", [1, {"topic_metadata": 3}, {"topic_metadata": {"name": 1}}], None])
def test_db3_metadata_with_odd_topic_entries(tmp_path, topics):
    """The QoS profiles a .db3's channels take from metadata.yaml: whatever the entries are, no internal error."""
    bag = write_rosbag(tmp_path / "d", bar_flight(4), storage="sqlite3")
    _edit_metadata(bag, topics_with_message_count=topics, ros_distro=["not", "a", "name"])
    check_bar(read_log(bag), 4)


def test_db3_channels_keep_the_qos_profiles_of_the_metadata(tmp_path):
    bag = write_rosbag(tmp_path / "d", bar_flight(4), storage="sqlite3")
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in info["topics_with_message_count"]
    }
    for channel in read_log(bag).channels:  # version 9: a YAML list, kept as its text
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == qos[channel.topic]


def test_unknown_type_in_a_pre_iron_db3_is_copied_not_decoded(tmp_path):
    import sqlite3

    bag = write_rosbag(tmp_path / "d", bar_flight(8), storage="sqlite3", pre_iron=True)
    con = sqlite3.connect(bag / "d.db3")
    con.execute("UPDATE topics SET type = 'my_msgs/msg/Thing' WHERE name = '/tf'")
    con.commit()
    con.close()
    flight = read_log(bag)
    check_bar(flight, 8)
    assert any("my_msgs/msg/Thing" in w and "/tf" in w for w in flight.warnings)


# --------------------------------------------------------------------------- the replay of a bag


def _official(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(ch.topic, m.log_time) for _, ch, m in reader.iter_messages()]
    return summary, messages


def test_replay_of_a_split_bag_writes_both_halves_one_channel_per_topic(tmp_path, bag_map):
    split = split_bag(tmp_path / "s", [bar_flight(20), bar_flight(20, start=20)])
    out = tmp_path / "out.mcap"
    rep = replay_log(split, bag_map, out=out)
    assert rep.steps == 40 and rep.modified_steps == 10  # every command into the bar, and only those
    summary, messages = _official(out)
    topics = [ch.topic for ch in summary.channels.values()]
    assert len(topics) == len(set(topics))  # one channel per topic
    inputs = {"/drone/pose": 40, "/perception/gate": 40, "/policy/cmd": 40, "/tf": 40, "/tf_static": 1}
    for topic, n in inputs.items():
        times = [t for tp, t in messages if tp == topic]
        assert len(times) == n, topic
    cmd_times = [t for tp, t in messages if tp == "/policy/cmd"]
    assert cmd_times == (T0_NS + DT_NS * np.arange(40)).tolist()  # the first half and the second
    assert len([t for tp, t in messages if tp == "/sbc/safe_cmd"]) == 40
    # the input's topics keep their names and types
    schema_of = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert schema_of["/tf"] == "tf2_msgs/msg/TFMessage" and schema_of["/policy/cmd"] == "geometry_msgs/msg/TwistStamped"
    # and the output is a log again
    check_bar(read_log(out), 40)


def test_replay_of_a_db3_bag(tmp_path, bag_map):
    bag = write_rosbag(tmp_path / "d", bar_flight(20), storage="sqlite3", pre_iron=True)
    out = tmp_path / "out.mcap"
    rep = replay_log(bag, bag_map, out=out)
    assert rep.modified_steps == 5
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/tf"]))
    assert len(decoded) == 20 and decoded[0][3].transforms[0].child_frame_id == "base_link"


def test_cli_replay_of_a_bag_folder(tmp_path, bag_map):
    bag = write_rosbag(tmp_path / "flight", bar_flight(20))
    out = tmp_path / "out.mcap"
    r = run("replay", bag, "--map", bag_map, "-o", out, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)[0]["modified_steps"] == 5 and out.exists()


def test_replay_refuses_to_write_over_a_file_of_the_bag(tmp_path, bag_map):
    split = split_bag(tmp_path / "s", [bar_flight(4), bar_flight(4, start=4)])
    before = (split / "s_1.mcap").read_bytes()
    one_line_error(run("replay", split, "--map", bag_map, "-o", split / "s_1.mcap", "--force"), "s_1.mcap")
    assert (split / "s_1.mcap").read_bytes() == before


# --------------------------------------------------------------------------- sbc inspect


def _drone_stack_bag(folder: Path, *, gates: bool = True, pose_topic: bool = True) -> Path:
    """/tf_static world -> odom and world -> gate_<i>; /tf odom -> base_link at 20 Hz; /odom (Odometry);
    /cmd_vel (Twist); per-gate PoseStamped topics /gates/gate_<i>/pose."""
    t0 = T0_NS
    statics = [transform(t0, "world", "odom", (1.0, 0.0, 0.0))]
    if gates:
        statics += [transform(t0, "world", f"gate_{i}", (5.0 * i, 0.0, 2.0)) for i in range(2)]
    msgs = [Msg("/tf_static", "tf2_msgs/msg/TFMessage", tf_message(*statics), t0)]
    for k in range(21):
        t = t0 + k * DT_NS
        msgs.append(Msg("/tf", "tf2_msgs/msg/TFMessage", tf_message(transform(t, "odom", "base_link", (k, 0, 1))), t))
        if pose_topic:
            odom = {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "odom"},
                "child_frame_id": "base_link",
                "pose": {"pose": pose_stamped(t, "", (k, 0, 1))["pose"], "covariance": [0.0] * 36},
                "twist": {
                    "twist": {"linear": {"x": 1.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                    "covariance": [0.0] * 36,
                },
            }
            msgs.append(Msg("/odom", "nav_msgs/msg/Odometry", odom, t))
        twist = {"linear": {"x": 1.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}
        msgs.append(Msg("/cmd_vel", "geometry_msgs/msg/Twist", twist, t))
        if gates and k % 2 == 0:
            for i in range(2):
                pose = pose_stamped(t, "world", (5.0 * i, 0.0, 2.0))
                msgs.append(Msg(f"/gates/gate_{i}/pose", "geometry_msgs/msg/PoseStamped", pose, t))
    return write_rosbag(folder, msgs)


def test_inspect_lists_tf_frames_and_suggests_the_replay(tmp_path):
    bag = _drone_stack_bag(tmp_path / "stack")
    info = inspect_log(bag)
    frames = {(f["parent"], f["child"]): f for f in info["tf_frames"]}
    assert set(frames) == {("world", "odom"), ("world", "gate_0"), ("world", "gate_1"), ("odom", "base_link")}
    assert frames["world", "gate_1"]["static"] and frames["world", "gate_1"]["count"] == 1
    moving = frames["odom", "base_link"]
    assert not moving["static"] and moving["count"] == 21 and moving["rate_hz"] == pytest.approx(20.0)
    assert info["replay"] == {
        "pose_topic": "/odom",
        "cmd_topic": "/cmd_vel",
        "gate_topic": ["/gates/*/pose"],
        "gate_frames": "gate_*",
        "missing": [],
        "alternatives": {"pose": ["frame base_link"]},
    }
    r = run("inspect", bag)
    assert r.exit_code == 0, r.output
    assert (
        "sbc replay " + str(bag) + " --pose-topic /odom --cmd-topic /cmd_vel --gate-topic '/gates/*/pose' "
        "--gate-frames 'gate_*' -o stack-safe.mcap" in r.output
    )
    assert "tf frames" in r.output and "base_link" in r.output
    # the rosbag2 metadata only with --verbose (table and JSON)
    assert "rosbag2_bagfile_information" not in r.output and "relative_file_paths" not in r.output
    assert "relative_file_paths" in run("inspect", bag, "--verbose").output
    plain = json.loads(run("inspect", bag, "--json").output)
    assert "bag" not in plain and plain["suggested_command"].startswith("sbc replay ")
    assert plain["files"] == ["stack.mcap"] and plain["storage"] == "mcap" and plain["missing"] == []
    assert json.loads(run("inspect", bag, "--json", "--verbose").output)["bag"]["storage_identifier"] == "mcap"


def test_inspect_says_what_is_missing(tmp_path):
    bag = _drone_stack_bag(tmp_path / "bare", gates=False, pose_topic=False)
    replay = inspect_log(bag)["replay"]
    assert replay["pose_frame"] == "base_link" and replay["cmd_topic"] == "/cmd_vel" and replay["missing"] == ["gate"]
    r = run("inspect", bag)
    assert "--pose-frame base_link --cmd-topic /cmd_vel" in r.output
    assert "no gate poses: give --track FILE" in r.output
    # a TF tree without 'world': its root is named
    rooted = write_rosbag(
        tmp_path / "rooted",
        [Msg("/tf", "tf2_msgs/msg/TFMessage", tf_message(transform(T0_NS, "earth", "base_link", (0, 0, 0))), T0_NS)],
    )
    replay = inspect_log(rooted)["replay"]
    assert replay["world_frame"] == "earth" and replay["missing"] == ["command", "gate"]


def test_inspect_split_and_db3_bags_list_one_channel_per_topic(tmp_path):
    split = split_bag(tmp_path / "s", [bar_flight(8), bar_flight(8, start=8)])
    info = inspect_log(split)
    counts = {c["topic"]: c["message_count"] for c in info["channels"]}
    assert counts == {"/drone/pose": 16, "/perception/gate": 16, "/policy/cmd": 16, "/tf": 16, "/tf_static": 1}
    assert info["files"] == ["s_0.mcap", "s_1.mcap"] and info["message_count"] == 65
    db3 = inspect_log(write_rosbag(tmp_path / "d", bar_flight(8), storage="sqlite3"))
    assert {c["topic"]: c["message_count"] for c in db3["channels"]}["/policy/cmd"] == 8
    assert {(f["parent"], f["child"]) for f in db3["tf_frames"]} == {
        ("world", "odom"),
        ("world", "gate_0"),
        ("odom", "base_link"),
    }


def test_inspect_foxglove_frame_transforms(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "fox.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        one = w.register_schema("foxglove.FrameTransform", "jsonschema", b"{}")
        many = w.register_schema("foxglove.FrameTransforms", "jsonschema", b"{}")
        c1 = w.register_channel("/pose_tf", "json", one)
        c2 = w.register_channel("/gates_tf", "json", many)
        for k in range(11):
            t = T0_NS + k * 100_000_000
            tf = {"parent_frame_id": "map", "child_frame_id": "base_link", "translation": {}, "rotation": {}}
            w.add_message(c1, log_time=t, data=json.dumps(tf).encode(), publish_time=t)
        gates = {"transforms": [{"parent_frame_id": "map", "child_frame_id": f"gate{i}"} for i in range(3)]}
        w.add_message(c2, log_time=T0_NS, data=json.dumps(gates).encode(), publish_time=T0_NS)
        w.finish()
    info = inspect_log(path)
    frames = {(f["parent"], f["child"]): f for f in info["tf_frames"]}
    assert frames["map", "base_link"]["rate_hz"] == pytest.approx(10.0) and not frames["map", "base_link"]["static"]
    assert {("map", f"gate{i}") for i in range(3)} <= set(frames)
    replay = info["replay"]
    assert replay["pose_frame"] == "base_link" and replay["gate_frames"] == "gate*" and replay["world_frame"] == "map"


# --------------------------------------------------------------------------- any listed path


@pytest.fixture(scope="module")
def nested_bag(tmp_path_factory):
    """A bag folder inside a folder that also holds a .mcap (the file a crafted path would reach)."""
    root = tmp_path_factory.mktemp("nested")
    bag = write_rosbag(root / "b", bar_flight(2))
    (bag / "sub").mkdir()
    shutil.copy(bag / "b.mcap", bag / "sub" / "in.mcap")
    shutil.copy(bag / "b.mcap", root / "out.mcap")
    return bag


def test_any_listed_path_stays_in_the_folder(nested_bag):
    """Whatever relative_file_paths says, the files read are inside the bag folder, or it is a LogError."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    root = nested_bag.resolve()
    parts = st.sampled_from(["..", ".", "sub", "b", "b.mcap", "in.mcap", "out.mcap", "", "/", "\\", "C:", "~"])

    @settings(max_examples=200, deadline=None)
    @given(st.lists(parts, min_size=1, max_size=5), st.sampled_from(["/", "\\", ""]))
    def check(pieces, sep):
        name = sep.join(pieces)
        if not name:
            return
        _edit_metadata(nested_bag, relative_file_paths=[name])
        try:
            files = resolve_log(nested_bag).files
        except LogError:
            return
        assert all(root in f.resolve().parents and f.is_file() for f in files), (name, files)

    check()


def test_inspect_recognises_px4_and_mavros_topics(tmp_path):
    """Recognised by type and name only (inspect decodes TF messages alone): the px4 and mavros conventions."""
    from mcap.writer import Writer

    path = tmp_path / "px4.mcap"
    topics = [
        ("/fmu/out/vehicle_odometry", "px4_msgs/msg/VehicleOdometry"),
        ("/fmu/in/trajectory_setpoint", "px4_msgs/msg/TrajectorySetpoint"),
        ("/mavros/setpoint_velocity/cmd_vel", "geometry_msgs/msg/TwistStamped"),
        ("/debug/twist", "geometry_msgs/msg/Twist"),
        ("/gates/poses", "geometry_msgs/msg/PoseArray"),
    ]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        for k, (topic, type_name) in enumerate(topics):
            cid = w.register_channel(topic, "cdr", w.register_schema(type_name, "ros2msg", b""))
            for i in range(3 + k):  # the debug twist has the most messages: the name wins
                w.add_message(cid, log_time=T0_NS + i, data=b"\x00\x01\x00\x00", publish_time=T0_NS + i)
        w.finish()
    replay = inspect_log(path)["replay"]
    assert replay["pose_topic"] == "/fmu/out/vehicle_odometry"
    assert replay["cmd_topic"] == "/mavros/setpoint_velocity/cmd_vel"
    assert replay["alternatives"]["command"] == ["/fmu/in/trajectory_setpoint", "/debug/twist"]
    assert replay["gate_topic"] == ["/gates/poses"] and replay["missing"] == []
