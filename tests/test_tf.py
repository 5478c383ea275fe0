"""TF trees (issue 13, item 2): chains, interpolation, latching, staleness and the tree's errors against
hand-computed values; the compiled TFMessage reader against mcap_ros2's decoder; bags written by rosbags
and mcap_ros2 read with --pose-frame / --gate-frames / --world-frame; a replay whose distances are the
closed-form distances to the gate at the drone's true world position."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_bags_tf import (
    TF_MESSAGE_MSGDEF,
    odometry,
    pose_stamped,
    tf_dict,
    tf_message,
    twist_dict,
    twist_stamped,
    typestore,
    write_mcap_ros2_tf,
    write_rosbags_bag,
)
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import LogError
from sbc_cli.frames import slerp_quaternions
from sbc_cli.gate import gate_distance_m
from sbc_cli.logs import DEFAULT_TOPICS, LogTopics, LogWarning, read_log
from sbc_cli.logs.tf import TfTree, gate_frames_matching, tf_tree
from sbc_cli.logs.tf_messages import TfCollector, tf_schema_standard

T0 = 1_700_000_000 * 10**9
DT = 50_000_000
MS = 1_000_000
IDENT = (0.0, 0.0, 0.0, 1.0)
S2 = math.sqrt(0.5)
YAW90 = (0.0, 0.0, S2, S2)  # xyzw, +90 deg about z
ODOM_IN_WORLD = np.array([1.0, 2.0, 0.0])  # world -> odom: this offset, yawed 90 deg
GATE = np.array([5.0, 0.0, 2.0])


def yaw_xyzw(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def odom_from_world(w):
    """p_odom with world = ODOM_IN_WORLD + Rz(90) p_odom: Rz(-90) (w - offset)."""
    d = np.asarray(w, float) - ODOM_IN_WORLD
    return np.array([d[1], -d[0], d[2]])


def tree_of(rows) -> TfTree:
    """A tree from ``(parent, child, time_ns, translation, quat_xyzw, static)`` rows."""
    p, c, t, tr, q, s = zip(*rows)
    return tf_tree(list(p), list(c), np.array(t, np.int64), np.array(tr, float), np.array(q, float), list(s))


# --------------------------------------------------------------------------- the tree, hand-computed


def test_chain_static_offset_and_dynamic_child():
    rows = [("world", "odom", 0, ODOM_IN_WORLD, YAW90, True)]
    rows += [("odom", "base_link", i * DT, (0.5 * i, 0.1, 2.0), yaw_xyzw(0.1 * i), False) for i in range(5)]
    tree = tree_of(rows)
    t = np.arange(5) * DT
    pos, quat, fresh = tree.lookup("base_link", t, "world", max_age_ns=DT)
    assert fresh.all()
    # world = (1, 2, 0) + Rz(90) (0.5 i, 0.1, 2) = (1 - 0.1, 2 + 0.5 i, 2); yaw 90 deg + 0.1 i
    np.testing.assert_allclose(pos, np.column_stack([np.full(5, 0.9), 2 + 0.5 * np.arange(5), np.full(5, 2.0)]))
    np.testing.assert_allclose(quat, [yaw_xyzw(math.pi / 2 + 0.1 * i) for i in range(5)], atol=1e-15)
    # the inverse direction, and a frame to itself
    p_inv, q_inv, _ = tree.lookup("world", t[:1], "base_link")
    np.testing.assert_allclose(p_inv[0], [-2.0, 0.9, -2.0], atol=1e-12)  # -Rz(-90) (0.9, 2, 2)
    np.testing.assert_allclose(q_inv[0], yaw_xyzw(-math.pi / 2), atol=1e-15)
    p_self, q_self, f_self = tree.lookup("odom", t, "odom")
    np.testing.assert_array_equal(p_self, 0.0)
    np.testing.assert_array_equal(q_self, np.tile(IDENT, (5, 1)))
    assert f_self.all()


def test_chain_through_the_common_ancestor_any_depth():
    # world -> a -> b -> c (translations 1, 2, 3 along x, each yawed 90 deg) and world -> m (static)
    rows = [("world", "a", 0, (1, 0, 0), YAW90, True), ("a", "b", 0, (2, 0, 0), YAW90, True)]
    rows += [("b", "c", 0, (3, 0, 0), YAW90, True), ("world", "m", 0, (0, 0, 5), IDENT, True)]
    tree = tree_of(rows)
    pos, quat, _ = tree.lookup("c", [0], "world")
    # a at (1,0,0) yaw 90; b = a + Rz90 (2,0,0) = (1,2,0) yaw 180; c = b + Rz180 (3,0,0) = (-2,2,0) yaw 270
    np.testing.assert_allclose(pos[0], [-2.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(quat[0]), np.abs(yaw_xyzw(1.5 * math.pi)), atol=1e-12)
    pos_m, _, _ = tree.lookup("c", [0], "m")  # world -> m is a pure lift of 5 m
    np.testing.assert_allclose(pos_m[0], [-2.0, 2.0, -5.0], atol=1e-12)


def test_interpolation_linear_and_slerp_at_closed_forms():
    yaw1 = 1.2
    rows = [
        ("world", "base_link", 0, (0, 0, 0), IDENT, False),
        ("world", "base_link", 10 * MS, (1, -2, 4), yaw_xyzw(yaw1), False),
    ]
    tree = tree_of(rows)
    s = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    pos, quat, fresh = tree.lookup("base_link", (s * 10 * MS).astype(np.int64), "world", max_age_ns=10 * MS)
    assert fresh.all()
    np.testing.assert_allclose(pos, s[:, None] * np.array([1.0, -2.0, 4.0]), atol=1e-15)
    np.testing.assert_allclose(quat, [yaw_xyzw(v * yaw1) for v in s], atol=1e-15)  # slerp about one axis


def test_slerp_takes_the_short_arc_and_matches_the_closed_form():
    a = np.array([1.0, 0.0, 0.0, 0.0])  # wxyz identity
    b = -np.array([math.cos(0.5), 0.0, math.sin(0.5), 0.0])  # rotation by 1 rad about y, negated
    mid = slerp_quaternions(a, b, 0.5)
    np.testing.assert_allclose(mid, [math.cos(0.25), 0.0, math.sin(0.25), 0.0], atol=1e-15)
    near = np.array([math.cos(1e-9), math.sin(1e-9), 0.0, 0.0])
    np.testing.assert_allclose(slerp_quaternions(a, near, 0.5), [1.0, 5e-10, 0.0, 0.0], atol=1e-15)


def test_static_is_latched_and_a_later_static_message_replaces_it():
    rows = [("world", "odom", T0 + 10 * DT, (1, 0, 0), IDENT, True)]  # logged late
    tree = tree_of(rows)
    pos, _, fresh = tree.lookup("odom", [T0 - 10**12, T0 + 5 * DT], "world", max_age_ns=1)
    assert fresh.all()
    np.testing.assert_allclose(pos, [[1, 0, 0], [1, 0, 0]])
    tree = tree_of(rows + [("world", "odom", T0 + 20 * DT, (2, 0, 0), IDENT, True)])
    pos, _, _ = tree.lookup("odom", [T0], "world")
    np.testing.assert_allclose(pos, [[2, 0, 0]])


def test_staleness_is_aligns_rule():
    rows = [("world", "b", t, (t / 1e9, 0, 0), IDENT, False) for t in (0, 10**9)]
    tree = tree_of(rows)
    age = 250 * MS
    q = np.array([-1, 0, 200 * MS, 250 * MS, 251 * MS, 999 * MS, 10**9, 10**9 + 250 * MS, 10**9 + 251 * MS])
    pos, _, fresh = tree.lookup("b", q, "world", max_age_ns=age)
    # before the first sample: stale; between: stale once the earlier sample is older than the limit, however
    # close the later one; after the newest: held for the limit, then stale
    assert fresh.tolist() == [False, True, True, True, False, False, True, True, False]
    np.testing.assert_allclose(pos[1:4, 0], [0.0, 0.2, 0.25])
    assert pos[7, 0] == 1.0  # held, not extrapolated
    _, _, unlimited = tree.lookup("b", q, "world")
    assert unlimited.tolist() == [False] + [True] * 8


def test_a_chain_is_stale_where_any_dynamic_edge_is():
    rows = [("world", "odom", t, (0, 0, 0), IDENT, False) for t in (0, 100 * MS)]
    rows += [("odom", "base_link", t, (0, 0, 0), IDENT, False) for t in range(0, 1000 * MS, 10 * MS)]
    tree = tree_of(rows)
    _, _, fresh = tree.lookup("base_link", [50 * MS, 300 * MS, 400 * MS], "world", max_age_ns=250 * MS)
    assert fresh.tolist() == [True, True, False]  # world -> odom's last sample is at 0.1 s


def test_cycle_is_an_error_naming_the_frames():
    rows = [("a", "b", 0, (0, 0, 0), IDENT, True), ("b", "c", 0, (0, 0, 0), IDENT, True)]
    rows += [("c", "a", 0, (0, 0, 0), IDENT, True), ("world", "x", 0, (0, 0, 0), IDENT, True)]
    with pytest.raises(LogError, match="cycle") as e:
        tree_of(rows)
    assert all(f"{f}" in str(e.value) for f in ("a", "b", "c"))
    with pytest.raises(LogError, match="'a' to itself"):
        tree_of([("a", "a", 0, (0, 0, 0), IDENT, True)])


def test_two_parents_is_an_error_naming_them():
    rows = [("world", "base_link", 0, (0, 0, 0), IDENT, False), ("odom", "base_link", DT, (0, 0, 0), IDENT, False)]
    with pytest.raises(LogError, match=r"'base_link' has two parents: 'odom' and 'world'"):
        tree_of(rows)
    with pytest.raises(LogError, match="both static and dynamic"):
        tree_of([("world", "odom", 0, (0, 0, 0), IDENT, True), ("world", "odom", DT, (0, 0, 0), IDENT, False)])


def test_missing_frame_lists_the_frames():
    tree = tree_of([("world", "odom", 0, (0, 0, 0), IDENT, True)])
    with pytest.raises(LogError, match=r"frame 'base_link' is not in the TF tree \(frames: odom, world\)") as e:
        tree.lookup("base_link", [0], "world", parameter="pose_frame")
    assert e.value.parameter == "pose_frame"
    tree = tree_of([("world", "odom", 0, (0, 0, 0), IDENT, True), ("map", "x", 0, (0, 0, 0), IDENT, True)])
    with pytest.raises(LogError, match="not connected"):
        tree.lookup("x", [0], "world")


def test_zero_and_nan_quaternions_are_skipped_and_counted():
    rows = [("world", "b", i * DT, (i, 0, 0), IDENT, False) for i in range(4)]
    rows[1] = ("world", "b", DT, (1, 0, 0), (0, 0, 0, 0), False)
    rows[2] = ("world", "b", 2 * DT, (2, 0, 0), (0, 0, math.nan, 1), False)
    rows.append(("world", "c", 0, (math.inf, 0, 0), IDENT, True))
    tree = tree_of(rows)
    assert tree.skipped == 3
    np.testing.assert_array_equal(tree.edges["b"].time_ns, [0, 3 * DT])
    assert "c" not in tree.frames
    # a quaternion that is not unit is normalised
    tree = tree_of([("world", "b", 0, (0, 0, 0), (0, 0, 2, 2), True)])
    np.testing.assert_allclose(tree.edges["b"].quat_xyzw[0], YAW90)


def test_world_frame_choice():
    def tree(*pairs):
        return tree_of([(p, c, 0, (0, 0, 0), IDENT, True) for p, c in pairs])

    assert tree(("world", "odom"), ("map", "x")).world_frame() == ("world", None)
    name, notice = tree(("earth", "map"), ("map", "odom")).world_frame()
    assert name == "map" and "'map'" in notice
    name, notice = tree(("odom", "base_link")).world_frame()
    assert name == "odom" and "root" in notice
    assert tree(("odom", "base_link")).world_frame("base_link") == ("base_link", None)
    with pytest.raises(LogError, match="2 roots") as e:
        tree(("a", "b"), ("c", "d")).world_frame()
    assert e.value.parameter == "world_frame"
    with pytest.raises(LogError, match="'earth' is not in the TF tree"):
        tree(("world", "odom")).world_frame("earth")


def test_gate_frames_glob_and_ids():
    tree = tree_of([("world", f, 0, (0, 0, 0), IDENT, True) for f in ("gate_0", "gate_12", "gate_x", "odom")])
    with pytest.raises(LogError, match="'gate_x' matches 'gate_\\*' but has no trailing gate id"):
        gate_frames_matching(tree, "gate_*")
    assert gate_frames_matching(tree, "gate_[0-9]*") == {0: "gate_0", 12: "gate_12"}
    with pytest.raises(LogError, match="no TF frame matches 'pole_\\*'"):
        gate_frames_matching(tree, "pole_*")
    tree = tree_of([("world", f, 0, (0, 0, 0), IDENT, True) for f in ("a/gate_1", "b/gate_1")])
    with pytest.raises(LogError, match="both give gate id 1"):
        gate_frames_matching(tree, "*gate_*")


# --------------------------------------------------------------------------- the compiled reader vs mcap_ros2


def _tf_schema():
    from mcap.records import Schema

    return Schema(id=1, name="tf2_msgs/msg/TFMessage", encoding="ros2msg", data=TF_MESSAGE_MSGDEF.encode())


def _reference_rows(payload: bytes):
    from mcap_ros2.decoder import DecoderFactory

    msg = DecoderFactory().decoder_for("cdr", _tf_schema())(payload)
    out = []
    for ts in msg.transforms:
        tr, r = ts.transform.translation, ts.transform.rotation
        out.append(
            (
                ts.header.stamp.sec,
                ts.header.stamp.nanosec,
                ts.header.frame_id,
                ts.child_frame_id,
                (tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w),
            )
        )
    return out


FRAME_NAMES = st.sampled_from(["", "a", "world", "odom", "base_link", "gate_3", "gäte_4", "x" * 40])
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
TRANSFORM = st.tuples(
    st.integers(-(2**31), 2**31 - 1),
    st.integers(0, 2**32 - 1),
    FRAME_NAMES,
    FRAME_NAMES,
    st.lists(FLOATS, min_size=7, max_size=7),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    messages=st.lists(st.lists(TRANSFORM, max_size=4), min_size=1, max_size=6),
    cuts=st.lists(st.integers(0, 400), max_size=6),
)
def test_kernel_equals_mcap_ros2_decoder(messages, cuts):
    from sbc_cli.logs._cdr_kernels import distinct_strings
    from sbc_cli.logs._ros2compat import cdr_encoder
    from sbc_cli.logs._tf_kernels import tf_message

    encode = cdr_encoder("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF)
    payloads = []
    for k, transforms in enumerate(messages):
        d = {
            "transforms": [
                {
                    "header": {"stamp": {"sec": sec, "nanosec": ns}, "frame_id": f},
                    "child_frame_id": c,
                    "transform": {"translation": dict(zip("xyz", v[:3])), "rotation": dict(zip("xyzw", v[3:]))},
                }
                for sec, ns, f, c, v in transforms
            ]
        }
        data = encode(d)
        if k < len(cuts):  # a truncated payload: the reference raises or reads less
            data = data[: cuts[k]]
        payloads.append(data)
    buf = np.frombuffer(b"".join(payloads), np.uint8)
    ends = np.cumsum([len(p) for p in payloads]).astype(np.int64)
    starts = ends - np.array([len(p) for p in payloads], np.int64)
    msg, stamp, frame, child, values, ok = tf_message(buf, starts, ends)
    parents, pid = distinct_strings(buf, frame)
    children, cid = distinct_strings(buf, child)
    for i, data in enumerate(payloads):
        try:
            want = _reference_rows(data)
        except Exception:  # noqa: BLE001 - the reference refuses: the kernel must too
            assert not ok[i]
            continue
        if not ok[i]:
            continue  # left to the reference: always safe
        rows = np.flatnonzero(msg == i)
        assert len(rows) == len(want)
        for r, (sec, ns, f, c, v) in zip(rows, want):
            assert (stamp[r, 0], stamp[r, 1]) == (sec, ns)
            assert parents[pid[r]] == f and children[cid[r]] == c
            np.testing.assert_array_equal(values[r].view(np.uint64), np.array(v, np.float64).view(np.uint64))


def test_kernel_accepts_ascii_and_leaves_utf8_to_the_reference():
    from sbc_cli.logs._ros2compat import cdr_encoder
    from sbc_cli.logs._tf_kernels import tf_message

    encode = cdr_encoder("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF)
    good = encode(tf_dict([(T0, "world", "odom", (1, 2, 3), IDENT)]))
    utf8 = encode(tf_dict([(T0, "wörld", "odom", (1, 2, 3), IDENT)]))
    buf = np.frombuffer(good + utf8, np.uint8)
    *_, values, ok = tf_message(buf, np.array([0, len(good)]), np.array([len(good), len(good) + len(utf8)]))
    assert ok.tolist() == [True, False]
    np.testing.assert_array_equal(values[0], [1, 2, 3, *IDENT])


def test_schema_layout_check():
    assert tf_schema_standard("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF)
    ts = typestore()
    assert tf_schema_standard("tf2_msgs/msg/TFMessage", ts.generate_msgdef("tf2_msgs/msg/TFMessage", ros_version=2)[0])
    assert not tf_schema_standard("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF.replace("float64 z\n", "float32 z\n", 1))
    assert not tf_schema_standard("tf2_msgs/msg/TFMessage", "geometry_msgs/TransformStamped transforms\n")


def _random_tf_bag(path, rng, n):
    frames = ["world", "odom", "base_link", "gate_0", "gate_1"]
    parent = {"odom": "world", "base_link": "odom", "gate_0": "world", "gate_1": "odom"}
    messages = [
        ("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf_dict([(T0, "world", "odom", rng.normal(size=3), IDENT)]))
    ]
    for i in range(n):
        t = T0 + i * DT
        items = []
        for child in rng.choice(frames[2:], size=rng.integers(0, 3), replace=False):
            q = rng.normal(size=4) if rng.random() > 0.05 else np.zeros(4)
            items.append((t - int(rng.integers(0, DT)), parent[child], str(child), rng.normal(size=3), q))
        messages.append(("/tf", "tf2_msgs/msg/TFMessage", t, tf_dict(items)))
        messages.append(("/cmd", "geometry_msgs/msg/TwistStamped", t, twist_dict(t, "world", (1, 0, 0))))
    return write_mcap_ros2_tf(path, messages)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), time_source=st.sampled_from(["log", "stamp"]))
def test_compiled_and_reference_trees_are_equal(tmp_path, seed, time_source):
    path = _random_tf_bag(tmp_path / f"r{seed}.mcap", np.random.default_rng(seed), 300)

    def tree(fast):
        # the collector fed as read_log feeds it: whole batches per channel, or message by message
        from mcap_ros2.decoder import DecoderFactory

        from sbc_cli.logs.scan import MessageBatch, Scan

        scan, collector, channels = Scan(path), TfCollector(time_source=time_source, fast=fast), {}
        for batch in scan.batches():
            if type(batch) is MessageBatch:
                for cid in np.unique(batch.channel).tolist():
                    ch = channels.get(cid)
                    if ch is None:
                        ch = channels[cid] = collector.channel(scan.channel_info(cid))
                        if ch is not None:
                            schema = scan.schemas[scan.channels[cid].schema_id]
                            ch.decode = DecoderFactory().decoder_for("cdr", schema)
                    if ch is not None:
                        sel = np.flatnonzero(batch.channel == cid)
                        collector.add_batch(ch, batch.buf, batch.start[sel], batch.end[sel], batch.log_time[sel])
            else:
                raise AssertionError("mcap_ros2 writes chunks")
        return collector.tree(path), collector.skipped

    (fast, skipped_fast), (slow, skipped_slow) = tree(True), tree(False)
    assert skipped_fast == skipped_slow
    assert set(fast.edges) == set(slow.edges)
    for child, a in fast.edges.items():
        b = slow.edges[child]
        assert (a.parent, a.static) == (b.parent, b.static)
        np.testing.assert_array_equal(a.time_ns, b.time_ns)
        np.testing.assert_array_equal(a.translation_m, b.translation_m)
        np.testing.assert_array_equal(a.quat_xyzw, b.quat_xyzw)


# --------------------------------------------------------------------------- bags through read_log


def issue_bag(tmp_path, n=60, *, static_log_time=T0 + 10 * DT, extra=()):
    """The issue's bag, by rosbags: /tf_static world->odom and world->gate_0, /tf odom->base_link, /odom
    (Odometry in odom), /cmd_vel (TwistStamped in base_link). The drone flies along world x at y = 0.45."""
    ts = typestore()
    world = [(GATE[0] - 1.0 + 0.025 * i, 0.45, 2.0) for i in range(n)]
    static = tf_message(ts, [(T0, "world", "odom", ODOM_IN_WORLD, YAW90), (T0, "world", "gate_0", GATE, IDENT)])
    msgs = [("/tf_static", static_log_time, static)]
    for i, w in enumerate(world):
        t = T0 + i * DT
        p = odom_from_world(w)
        q = yaw_xyzw(-math.pi / 2)  # base_link facing world +x
        msgs.append(("/tf", t, tf_message(ts, [(t, "odom", "base_link", p, q)])))
        msgs.append(("/odom", t, odometry(ts, t, "odom", "base_link", p, q, (1.0, 0.0, 0.0))))
        msgs.append(("/cmd_vel", t + DT // 2, twist_stamped(ts, t + DT // 2, "base_link", (1.0, 0.0, 0.0))))
    msgs += list(extra)
    msgs.sort(key=lambda m: m[1])
    return write_rosbags_bag(tmp_path / "rosbag2_flight", msgs), np.array(world)


def read(path, **kw):
    base = dict(pose="/odom", command="/cmd_vel", gate=None, truth=None)
    base.update(kw)
    return read_log(path, LogTopics(**base))


def test_pose_in_odom_resolved_to_world(tmp_path):
    path, world = issue_bag(tmp_path)
    flight = read(path)
    np.testing.assert_allclose(flight.pose_position_m, world, atol=1e-12)  # before the static's log time too
    np.testing.assert_allclose(flight.pose_quat_xyzw, np.tile(IDENT, (len(world), 1)), atol=1e-15)
    assert flight.warnings == ()
    # without the tree the odom pose is read as it is today (odom has always meant a world frame)
    flight = read(path, tf_topics=())
    np.testing.assert_allclose(flight.pose_position_m[0], odom_from_world(world[0]))


def test_pose_frame_sampled_at_the_command_times(tmp_path):
    path, world = issue_bag(tmp_path)
    flight = read(path, pose_frame="base_link")
    np.testing.assert_array_equal(flight.pose_time_ns, flight.cmd_time_ns)
    # commands sit halfway between TF samples: the pose is interpolated there, exactly (the motion is linear);
    # the last command, 25 ms after the last sample, holds it
    mid = (world[:-1] + world[1:]) / 2
    np.testing.assert_allclose(flight.pose_position_m, [*mid, world[-1]], atol=1e-12)


def test_pose_frame_staleness_drops_late_commands(tmp_path):
    path, _ = issue_bag(tmp_path, n=10)
    # every command is 25 ms after its latest TF sample: all stale at 20 ms, all fresh at 30 ms
    with pytest.raises(LogError, match="no command has a fresh TF pose world -> base_link"):
        read_log(path, LogTopics(command="/cmd_vel", gate=None, truth=None, pose_frame="base_link"), max_age_s=0.02)
    flight = read_log(
        path, LogTopics(command="/cmd_vel", gate=None, truth=None, pose_frame="base_link"), max_age_s=0.03
    )
    assert len(flight.pose_time_ns) == 10  # the last one holds the last sample for 30 ms


def test_gate_frames_static_become_fixed_gates(tmp_path):
    path, _ = issue_bag(tmp_path)
    flight = read(path, pose_frame="base_link", gate_frames="gate_*")
    assert flight.fixed_gate_id.tolist() == [0]
    np.testing.assert_allclose(flight.fixed_gate_position_m, [GATE])
    np.testing.assert_allclose(flight.fixed_gate_quat_xyzw, [IDENT])
    assert np.isnan(flight.fixed_gate_translation_bound_m).all() and np.isnan(flight.fixed_gate_yaw_bound_deg).all()
    assert len(flight.gate_id) == 0 and not flight.has_truth and flight.gate_map == {}


def test_gate_frames_are_truth_when_the_log_has_estimates(tmp_path):
    ts = typestore()
    est = [
        ("/perception/gate", T0 + i * DT, pose_stamped(ts, T0 + i * DT, "world/gate_0", GATE + 0.1, IDENT))
        for i in range(5)
    ]
    path, _ = issue_bag(tmp_path, extra=est)
    flight = read(path, gate="/perception/gate", gate_frames="gate_*")
    assert flight.truth_gate_id.tolist() == [0] and len(flight.fixed_gate_id) == 0
    np.testing.assert_allclose(flight.truth_position_m, [GATE])
    np.testing.assert_allclose(flight.gate_position_m, np.tile(GATE + 0.1, (5, 1)))


def test_default_gate_frames_are_the_truth_of_a_log_with_estimates(tmp_path):
    """Without gate_frames, static TF frames gate_<id> are the true gates of a log that has estimates (on the
    default topics: here the per-gate /perception/gate/gate_0) and no truth topic (sbc's ROS 2 logs); they
    make no estimates or fixed gates, a truth topic wins, and moving gate frames are left alone."""
    ts = typestore()
    est = [
        ("/perception/gate/gate_0", T0 + i * DT, pose_stamped(ts, T0 + i * DT, "base_link", (1.0, 0, 0), IDENT))
        for i in range(5)
    ]
    defaults = dict(gate=DEFAULT_TOPICS.gate, truth=DEFAULT_TOPICS.truth)
    path, _ = issue_bag(tmp_path / "a", extra=est)
    flight = read(path, **defaults)
    assert flight.gate_id.tolist() == [0] * 5 and flight.gate_frame == "drone"
    assert flight.truth_gate_id.tolist() == [0] and len(flight.fixed_gate_id) == 0
    np.testing.assert_allclose(flight.truth_position_m, [GATE])
    np.testing.assert_allclose(flight.truth_quat_xyzw, [IDENT])
    assert not read(path, **defaults, tf_topics=()).has_truth  # the tree not read: no truth
    # no estimates: the frames stay TF frames (gate_frames makes them gates)
    path, _ = issue_bag(tmp_path / "b")
    flight = read(path, **defaults | {"gate": None})
    assert not flight.has_truth and len(flight.fixed_gate_id) == 0 and len(flight.gate_id) == 0
    # a truth topic of the log's own wins
    truth = [("/truth/gates", T0, pose_stamped(ts, T0, "world/gate_0", (9.0, 9.0, 9.0), IDENT))]
    path, _ = issue_bag(tmp_path / "c", extra=est + truth)
    np.testing.assert_allclose(read(path, **defaults).truth_position_m, [(9.0, 9.0, 9.0)])
    # a moving gate frame: not sbc's static gates, so none is taken
    moving = [("/tf", T0 + i * DT + 1, tf_message(ts, [(T0, "odom", "gate_7", (i, 0, 0), IDENT)])) for i in range(4)]
    path, _ = issue_bag(tmp_path / "d", extra=est + moving)
    assert not read(path, **defaults).has_truth


def test_dynamic_gate_frames_are_world_estimates_at_their_tf_times(tmp_path):
    ts = typestore()
    moving = [("/tf", T0 + i * DT + 1, tf_message(ts, [(T0, "odom", "gate_7", (i, 0, 0), IDENT)])) for i in range(4)]
    path, _ = issue_bag(tmp_path, extra=moving)
    flight = read(path, gate_frames="gate_7")
    assert flight.gate_frame == "world" and flight.gate_id.tolist() == [7] * 4
    np.testing.assert_array_equal(flight.gate_time_ns, T0 + np.arange(4) * DT + 1)
    np.testing.assert_allclose(flight.gate_position_m, [ODOM_IN_WORLD + (0, i, 0) for i in range(4)], atol=1e-12)
    np.testing.assert_allclose(flight.gate_quat_xyzw, np.tile(YAW90, (4, 1)), atol=1e-15)


def test_world_frame_named_and_announced(tmp_path):
    path, world = issue_bag(tmp_path)
    flight = read(path, pose_frame="base_link", world_frame="odom")  # poses in odom now
    np.testing.assert_allclose(flight.pose_position_m[0], odom_from_world((world[0] + world[1]) / 2), atol=1e-12)
    ts = typestore()
    msgs = [("/tf_static", T0, tf_message(ts, [(T0, "map", "base_link", (1, 2, 3), IDENT)]))]
    msgs += [("/cmd_vel", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "base_link", (1, 0, 0))) for i in range(3)]
    path = write_rosbags_bag(tmp_path / "map_bag", msgs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        flight = read(path, pose_frame="base_link")
    assert any(issubclass(w.category, LogWarning) and "TF world frame: 'map'" in str(w.message) for w in caught)
    np.testing.assert_allclose(flight.pose_position_m, [[1, 2, 3]] * 3)


def test_missing_pose_frame_and_no_tree_are_errors_naming_the_frames(tmp_path):
    path, _ = issue_bag(tmp_path, n=5)
    with pytest.raises(
        LogError, match=r"'base_footprint' is not in the TF tree \(frames: base_link, gate_0, odom, world\)"
    ):
        read(path, pose_frame="base_footprint")
    with pytest.raises(LogError, match="no TF channel"):
        read(path, pose_frame="base_link", tf_topics=())
    ts = typestore()
    msgs = [("/pose", T0 + i * DT, pose_stamped(ts, T0 + i * DT, "camera", (0, 0, 0), IDENT)) for i in range(3)]
    msgs += [("/cmd_vel", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "world", (1, 0, 0))) for i in range(3)]
    path = write_rosbags_bag(tmp_path / "nocam", msgs)
    with pytest.raises(LogError, match="pose topic /pose is in frame 'camera'"):
        read(path, pose="/pose")


def test_time_source_stamp(tmp_path):
    # TF stamped 0.2 s before its log time: with stamps the pose at a command is 0.2 s further along
    ts = typestore()
    msgs = []
    for i in range(20):
        t = T0 + i * DT
        msgs.append(("/tf", t, tf_message(ts, [(t - 4 * DT, "world", "base_link", (0.1 * i, 0, 0), IDENT)])))
        msgs.append(("/cmd_vel", t, twist_stamped(ts, t, "world", (1, 0, 0))))
    path = write_rosbags_bag(tmp_path / "stamped", msgs)
    log = read(path, pose_frame="base_link")
    stamp = read(path, pose_frame="base_link", time_source="stamp")
    np.testing.assert_allclose(log.pose_position_m[:, 0], 0.1 * np.arange(20), atol=1e-12)
    # the last stamp (t19 - 0.2 s) is held for 0.25 s: every command has a pose
    assert len(stamp.pose_time_ns) == 20
    np.testing.assert_allclose(stamp.pose_position_m[:, 0], 0.1 * np.minimum(np.arange(20) + 4, 19), atol=1e-12)


def test_foxglove_frame_transforms_feed_the_tree(tmp_path):
    import json

    from mcap.writer import Writer

    from sbc_cli.logs import load_schema

    path = tmp_path / "fox.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        chans = {}
        for topic, schema in (("/tf_fox", "foxglove.FrameTransform"), ("/tf_static", "foxglove.FrameTransforms")):
            sid = w.register_schema(schema, "jsonschema", json.dumps({"type": "object"}).encode())
            chans[topic] = w.register_channel(topic, "json", sid)
        cmd_schema = json.dumps(load_schema("sbc.VelocityCommand")).encode()
        chans["/policy/cmd"] = w.register_channel(
            "/policy/cmd", "json", w.register_schema("sbc.VelocityCommand", "jsonschema", cmd_schema)
        )
        for i in range(5):
            t = T0 + i * DT
            sec, nsec = divmod(t, 10**9)
            single = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "parent_frame_id": "odom",
                "child_frame_id": "base_link",
                "translation": {"x": float(i), "y": 0.0, "z": 2.0},
                "rotation": dict(zip("xyzw", IDENT)),
            }
            w.add_message(chans["/tf_fox"], t, json.dumps(single).encode(), t)
            if i == 0:
                static = dict(single, parent_frame_id="world", child_frame_id="odom")
                static.update(translation={"x": 1.0, "y": 2.0, "z": 0.0}, rotation=dict(zip("xyzw", YAW90)))
                w.add_message(chans["/tf_static"], t, json.dumps({"transforms": [static]}).encode(), t)
            cmd = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "frame_id": "world",
                "linear": {"x": 1.0, "y": 0.0, "z": 0.0},
            }
            w.add_message(chans["/policy/cmd"], t, json.dumps(cmd).encode(), t)
        w.finish()
    flight = read_log(path, LogTopics(gate=None, truth=None, pose_frame="base_link"))
    np.testing.assert_allclose(flight.pose_position_m, [[1.0, 2.0 + i, 2.0] for i in range(5)], atol=1e-12)


def test_collector_counts_bad_quaternions_per_topic(tmp_path):
    ts = typestore()
    msgs = [
        (
            "/tf",
            T0 + i * DT,
            tf_message(ts, [(T0 + i * DT, "world", "base_link", (i, 0, 0), (0, 0, 0, 0) if i % 2 else IDENT)]),
        )
        for i in range(6)
    ]
    msgs += [("/cmd_vel", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "world", (1, 0, 0))) for i in range(6)]
    path = write_rosbags_bag(tmp_path / "badq", msgs)
    flight = read(path, pose_frame="base_link")
    assert flight.skipped == {"/tf": 3}
    assert any("zero or non-finite quaternion" in w for w in flight.warnings)
    with pytest.raises(LogError, match="skipped 3 messages on /tf"):
        read_log(path, LogTopics(command="/cmd_vel", gate=None, truth=None, pose_frame="base_link"), strict=True)


def test_tf_topic_of_another_type_is_named(tmp_path):
    ts = typestore()
    msgs = [("/tf", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "world", (1, 0, 0))) for i in range(3)]
    msgs += [("/cmd_vel", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "world", (1, 0, 0))) for i in range(3)]
    msgs += [("/pose", T0 + i * DT, pose_stamped(ts, T0 + i * DT, "world", (0, 0, 0), IDENT)) for i in range(3)]
    path = write_rosbags_bag(tmp_path / "oddtf", msgs)
    flight = read(path, pose="/pose")
    assert any("TF topic /tf has type 'geometry_msgs/msg/TwistStamped'" in w for w in flight.warnings)


def test_collector_time_source_is_checked():
    from sbc_cli.errors import InputError

    with pytest.raises(InputError, match="time_source must be 'log' or 'stamp'"):
        TfCollector(time_source="bag")


# --------------------------------------------------------------------------- replay end to end


@pytest.fixture(scope="module")
def gate_map(tmp_path_factory):
    from sbc_cli.maps.build import build_map

    return build_map(tmp_path_factory.mktemp("tf-map") / "gate.h5", resolution_m=0.1).path


def moving_gate_bag(tmp_path, n=40):
    """mcap_ros2's writer: world -> odom static (offset, yaw 90), odom -> base_link and world -> gate_0 on
    /tf at 20 Hz, commands (world frame) halfway between TF samples. True world path along x at y = 0.45."""
    world = np.array([(GATE[0] - 1.0 + 0.025 * i, 0.45, 2.0) for i in range(n)])
    msgs = [("/tf_static", "tf2_msgs/msg/TFMessage", T0 + DT, tf_dict([(T0, "world", "odom", ODOM_IN_WORLD, YAW90)]))]
    for i, w in enumerate(world):
        t = T0 + i * DT
        items = [(t, "odom", "base_link", odom_from_world(w), yaw_xyzw(0.3 * i)), (t, "world", "gate_0", GATE, IDENT)]
        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, tf_dict(items)))
        msgs.append(
            (
                "/cmd_vel",
                "geometry_msgs/msg/TwistStamped",
                t + DT // 2,
                twist_dict(t + DT // 2, "world", (2.0, 0.0, 0.0)),
            )
        )
    msgs.sort(key=lambda m: m[2])
    return write_mcap_ros2_tf(tmp_path / "tf_flight.mcap", msgs), world


def test_replay_distances_equal_the_closed_form_at_the_true_position(tmp_path, gate_map):
    from sbc_cli.filter.barrier import FilterConfig, SafetyFilter
    from sbc_cli.maps.sample import DistanceMap
    from sbc_cli.replay import align, filter_aligned, replay_log

    path, world = moving_gate_bag(tmp_path)
    topics = LogTopics(command="/cmd_vel", gate=None, truth=None, pose_frame="base_link", gate_frames="gate_*")
    flight = read_log(path, topics)
    al = align(flight)
    filtered = filter_aligned(SafetyFilter(DistanceMap.load(gate_map), FilterConfig()), al)
    true_x = np.vstack([(world[:-1] + world[1:]) / 2, world[-1:]])  # halfway between TF samples; the last held
    assert len(al.time_ns) == len(true_x)
    exact = gate_distance_m(true_x - GATE)
    slack = 0.1 * math.sqrt(3)  # the map's certified distance is a lower bound within a cell diagonal
    assert np.all(filtered.d_min <= exact + 1e-9) and np.all(filtered.d_min >= exact - slack)
    # a frame error shows: without the static yaw the drone is metres away from where the filter puts it
    assert (
        np.abs(gate_distance_m(ODOM_IN_WORLD + np.array([odom_from_world(x) for x in true_x]) - GATE) - exact).max()
        > 1.0
    )
    rep = replay_log(path, gate_map, topics=topics, out=tmp_path / "out.mcap")
    assert rep.steps == len(true_x) and rep.skipped_stale_steps == 0
    assert exact.min() - slack <= rep.min_distance_m <= exact.min() + 1e-9


def test_cli_replay_with_tf(tmp_path, gate_map):
    path, _ = moving_gate_bag(tmp_path)
    runner = CliRunner()
    args = ["replay", str(path), "--map", str(gate_map), "--cmd-topic", "/cmd_vel", "--pose-frame", "base_link"]
    res = runner.invoke(app, [*args, "--gate-frames", "gate_*", "--json"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, [*args, "--gate-frames", "gate_*", "--pose-frame", "odom"])
    assert res.exit_code != 0 and "--pose-frame was given 2 times" in res.output
    res = runner.invoke(app, [*args, "--gate-frames", "ring_*"])
    assert res.exit_code != 0 and "no TF frame matches 'ring_*'" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, [*args, "--gate-frames", "gate_*", "--time", "bag"])
    assert res.exit_code != 0 and "--time must be 'log' or 'stamp'" in res.output


# --------------------------------------------------------------------------- the lookup kernel vs numpy


def reference_lookup(tree: TfTree, frame: str, t, max_age_ns):
    """T_root_frame by numpy (searchsorted, frames.slerp_quaternions, rotation matrices): the kernel's oracle."""
    from sbc_cli.frames import WXYZ_COLUMNS_OF_XYZW, concatenate_quaternions, rotation_from_quaternion

    t = np.asarray(t, np.int64)
    p, q, fresh = np.zeros((len(t), 3)), np.tile([1.0, 0, 0, 0], (len(t), 1)), np.ones(len(t), bool)
    for child in tree.ancestors(frame)[:-1]:
        e = tree.edges[child]
        wxyz = e.quat_xyzw[:, WXYZ_COLUMNS_OF_XYZW]
        if e.static:
            pe, qe = np.broadcast_to(e.translation_m[-1], p.shape), np.broadcast_to(wxyz[-1], q.shape)
        else:
            idx = np.searchsorted(e.time_ns, t, side="right") - 1
            fresh &= idx >= 0
            i0 = np.clip(idx, 0, len(e.time_ns) - 1)
            i1 = np.minimum(i0 + 1, len(e.time_ns) - 1)
            age = t - e.time_ns[i0]
            if max_age_ns is not None:
                fresh &= age <= max_age_ns
            gap = (e.time_ns[i1] - e.time_ns[i0]).astype(float)
            s = np.clip(np.where(gap > 0, age / np.where(gap > 0, gap, 1.0), 0.0), 0.0, 1.0)
            pe = e.translation_m[i0] + s[:, None] * (e.translation_m[i1] - e.translation_m[i0])
            qe = slerp_quaternions(wxyz[i0], wxyz[i1], s)
        p = pe + np.einsum("kij,kj->ki", rotation_from_quaternion(qe), p)
        q = concatenate_quaternions(qe, q)
    return p, q[:, [1, 2, 3, 0]], fresh


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), depth=st.integers(1, 4), max_age=st.sampled_from([None, 30 * MS, 250 * MS]))
def test_lookup_kernel_equals_the_numpy_reference(seed, depth, max_age):
    rng = np.random.default_rng(seed)
    rows = []
    for level in range(depth):
        parent, child = ("world" if level == 0 else f"f{level - 1}"), f"f{level}"
        if rng.random() < 0.3:
            rows.append((parent, child, 0, rng.normal(size=3), rng.normal(size=4), True))
        else:
            times = np.unique(rng.integers(0, 2 * 10**9, size=rng.integers(1, 30)))
            rows += [(parent, child, int(t), rng.normal(size=3), rng.normal(size=4), False) for t in times]
    tree = tree_of(rows)
    t = np.sort(rng.integers(-(10**8), 2 * 10**9 + 10**8, size=200))
    pos, quat, fresh = tree.lookup(f"f{depth - 1}", t, "world", max_age_ns=max_age)
    p_ref, q_ref, f_ref = reference_lookup(tree, f"f{depth - 1}", t, max_age)
    np.testing.assert_array_equal(fresh, f_ref)
    np.testing.assert_allclose(pos, p_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(quat, q_ref, rtol=0, atol=1e-12)


def test_a_world_name_missing_from_the_tree_is_the_world(tmp_path):
    # an sbc-style log (poses in "world") beside an unrelated TF tree: read as before
    ts = typestore()
    msgs = [("/tf_static", T0, tf_message(ts, [(T0, "arm_base", "tool", (1, 0, 0), IDENT)]))]
    msgs += [("/pose", T0 + i * DT, pose_stamped(ts, T0 + i * DT, "world", (i, 0, 0), IDENT)) for i in range(3)]
    msgs += [("/cmd_vel", T0 + i * DT, twist_stamped(ts, T0 + i * DT, "world", (1, 0, 0))) for i in range(3)]
    path = write_rosbags_bag(tmp_path / "arm", msgs)
    flight = read(path, pose="/pose")
    np.testing.assert_allclose(flight.pose_position_m[:, 0], [0, 1, 2])


def test_hostile_tf_inputs_are_bounded(monkeypatch):
    import sbc_cli.logs.tf as tf

    monkeypatch.setattr(tf, "MAX_TF_FRAMES", 3)
    with pytest.raises(LogError, match="names 4 frames"):
        tree_of([("world", "a", 0, (0, 0, 0), IDENT, True), ("b", "c", 0, (0, 0, 0), IDENT, True)])
    from sbc_cli.logs.tf_messages import _json_rows

    big = {"timestamp": {"sec": 10**30, "nsec": 0}, "parent_frame_id": "a", "child_frame_id": "b"}
    big.update(translation={"x": 0, "y": 0, "z": 0}, rotation={"x": 0, "y": 0, "z": 0, "w": 1})
    with pytest.raises(ValueError, match="out of range"):
        _json_rows(big)
