"""No false all-clear (issue 13, item 0): every command of a replay is counted as checked or not, and why;
a replay that checked nothing is an error unless allowed; diagnostics name the binding gate.

Oracles: the classes of each command recomputed here from the log's arrays (latest pose and estimate
at or before the command, the drone's position in each gate's frame against the map's grid box), and
the binding gate from each gate's own row (the map sampled here at the drone's gate-frame position).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import LogError, UncheckedError
from sbc_cli.filter.barrier import FilterConfig
from sbc_cli.logs import ROS2_MSGDEFS, LogTopics, LogWarning, LogWriter, read_log
from sbc_cli.logs.reader import SKIP_REASONS, skip_reason
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap
from sbc_cli.replay import align, replay_log, replay_many
from sbc_cli.replay.report import UNCHECKED_REASONS

T0 = 1_700_000_000 * 10**9
DT = 50_000_000  # 20 Hz
GATE = np.array([5.0, 0.0, 2.0])
NEAR_BAR = np.array([-0.6, 0.9, 0.0])  # gate frame: 0.6 m in front of the +y side bar
SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "log.mcap"
CFG = FilterConfig()


@pytest.fixture(scope="module")
def map_path(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("unchecked-map") / "gate.h5", resolution_m=0.1).path


@pytest.fixture(scope="module")
def dmap(map_path):
    return DistanceMap.load(map_path)


def json_log(path, *, poses, cmds, gates=()):
    """poses: (t, pos); cmds: (t, u) world frame; gates: (t, id, pos) world frame, identity orientation."""
    events = [(t, 0, ("pose", p)) for t, p in poses]
    events += [(t, 1, ("gate", gid, p)) for t, gid, p in gates]
    events += [(t, 2, ("cmd", u)) for t, u in cmds]
    with LogWriter(path, "json", force=True) as w:
        for t, _, e in sorted(events, key=lambda e: (e[0], e[1])):
            if e[0] == "pose":
                w.write_pose(t, e[1], (0.0, 0.0, 0.0, 1.0))
            elif e[0] == "gate":
                w.write_gate_estimate(
                    t, e[1], e[2], (0.0, 0.0, 0.0, 1.0), "world", translation_bound_m=(0.1, 0.1, 0.1), yaw_bound_deg=5.0
                )
            else:
                w.write_command(t, e[1], "world")
    return Path(path)


def ros2_log_with_broken_gates(path, n=20):
    """With mcap_ros2's own writer: poses and commands near gate 0's bar, and n gate estimates
    (PoseStamped, ``world/gate_0``) every one of which must be skipped: half with a NaN position,
    half with a zero quaternion."""
    from mcap_ros2.writer import Writer

    x = GATE + NEAR_BAR
    with open(path, "wb") as f:
        w = Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_MSGDEFS["geometry_msgs/msg/PoseStamped"])
        tw = w.register_msgdef("geometry_msgs/msg/TwistStamped", ROS2_MSGDEFS["geometry_msgs/msg/TwistStamped"])
        for k in range(n):
            t = T0 + k * DT
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            pose = {"position": dict(zip("xyz", x.tolist())), "orientation": {"w": 1.0}}
            w.write_message("/drone/pose", ps, {"header": {"stamp": stamp, "frame_id": "world"}, "pose": pose}, t)
            gate = {"position": dict(zip("xyz", GATE.tolist())), "orientation": {"w": 1.0}}
            if k % 2:
                gate["position"]["x"] = math.nan
            else:
                gate["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
            w.write_message(
                "/perception/gate", ps, {"header": {"stamp": stamp, "frame_id": "world/gate_0"}, "pose": gate}, t
            )
            cmd = {"header": {"stamp": stamp, "frame_id": "world"}, "twist": {"linear": {"x": 2.0}}}
            w.write_message("/policy/cmd", tw, cmd, t)
        w.finish()
    return Path(path)


def near_bar_log(path, n=20, *, gate_times=None, gate_at=GATE):
    x = GATE + NEAR_BAR
    times = [T0 + i * DT for i in range(n)]
    gate_times = times if gate_times is None else gate_times
    return json_log(
        path,
        poses=[(t, x) for t in times],
        cmds=[(t, (2.0, 0.0, 0.0)) for t in times],
        gates=[(t, 0, gate_at) for t in gate_times],
    )


def assert_adds_up(rep):
    assert set(rep.unchecked_steps) == set(UNCHECKED_REASONS)
    assert rep.checked_steps + sum(rep.unchecked_steps.values()) == rep.commands


# --------------------------------------------------------------------------- skipped messages by reason


def test_skipped_messages_by_topic_and_reason(tmp_path):
    """Written with the official mcap writer: each reason on its topic, the same counts on the column
    reader and on the message-by-message reference."""
    from mcap.writer import Writer

    from sbc_cli.logs.schemas import schema_bytes

    pose_ok = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "world"}
    pose_ok["pose"] = {"position": {"x": 0.0, "y": 0.0, "z": 1.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
    cmd_ok = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "world", "linear": {"x": 1.0, "y": 0.0, "z": 0.0}}
    bad_poses = [
        dict(
            pose_ok, pose={"position": {"x": 0.0, "y": 0.0, "z": 1.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 0}}
        ),
        dict(
            pose_ok, pose={"position": {"x": None, "y": 0.0, "z": 1.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
        ),
        dict(pose_ok, pose={"position": {"x": 0.0}}),
    ]
    bad_cmds = [dict(cmd_ok, frame_id="map"), dict(cmd_ok, frame_id="base_link"), {"frame_id": "world"}]
    path = tmp_path / "reasons.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channels = {}
        for topic, schema in (("/drone/pose", "foxglove.PoseInFrame"), ("/policy/cmd", "sbc.VelocityCommand")):
            sid = w.register_schema(schema, "jsonschema", schema_bytes(schema))
            channels[topic] = w.register_channel(topic, "json", sid)
        t = T0
        for k in range(12):
            for topic, ok, bad in (("/drone/pose", pose_ok, bad_poses), ("/policy/cmd", cmd_ok, bad_cmds)):
                msg = bad[k % 3] if k >= 6 else ok
                w.add_message(channels[topic], t, json.dumps(msg).encode(), t)
            t += DT
        w.finish()
    for fast in (True, False):
        log = read_log(path, LogTopics(gate=None), fast=fast)
        assert log.skipped_reasons == {
            "/drone/pose": {"malformed": 2, "non-finite": 2, "zero quaternion": 2},
            "/policy/cmd": {"malformed": 2, "unknown frame": 4},
        }, fast
        assert log.skipped == {t: sum(c.values()) for t, c in log.skipped_reasons.items()}
        assert all(set(c) <= set(SKIP_REASONS) for c in log.skipped_reasons.values())


@pytest.mark.parametrize(
    "why, reason",
    [
        ("non-finite values", "non-finite"),
        ("zero quaternion (|q| < 1e-12: no rotation)", "zero quaternion"),
        ("zero-length quaternion (no rotation)", "zero quaternion"),
        ("gate id 1e+30 is not a whole number in 0..999", "bad gate id"),
        ("malformed message (frame_id 'map' is not 'world' or 'body')", "unknown frame"),
        (
            "malformed message (TwistStamped: command frame 'odom' is neither a world frame (map) nor ...)",
            "unknown frame",
        ),
        ("malformed message ('frame_id')", "malformed"),  # a missing field
        ("malformed message (cannot decode: ValueError('short buffer'))", "malformed"),
    ],
)
def test_skip_reason(why, reason):
    assert skip_reason(why) == reason


# --------------------------------------------------------------------------- nothing checked: an error


def test_all_gate_messages_skipped_is_an_error_with_the_counts(tmp_path, map_path):
    log = ros2_log_with_broken_gates(tmp_path / "broken.mcap")
    with (
        pytest.raises(UncheckedError) as err,
        pytest.warns(LogWarning, match="skipped 20 messages on /perception/gate"),
    ):
        replay_log(log, map_path, out=tmp_path / "out.mcap")
    assert err.value.parameter == "allow_unchecked" and err.value.exit_code == 3
    assert err.value.detail == (
        "no command was checked against a gate: 0 of 20 commands (20 with no gate estimate; "
        "20 gate messages skipped on /perception/gate: 10 non-finite, 10 zero quaternion); "
        "allow_unchecked accepts a replay that checked nothing"
    )
    assert not (tmp_path / "out.mcap").exists()  # no output that looks like an all-clear
    # through the CLI: one line with the flag, exit code 3
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(map_path)])
    assert res.exit_code == 3
    assert res.stderr.strip().splitlines()[-1] == (
        f"error: {log}: no command was checked against a gate: 0 of 20 commands (20 with no gate estimate; "
        "20 gate messages skipped on /perception/gate: 10 non-finite, 10 zero quaternion); "
        "--allow-unchecked accepts a replay that checked nothing"
    )
    assert "Traceback" not in res.output


def test_allow_unchecked_exits_0_with_the_counts_in_the_report(tmp_path, map_path):
    log = ros2_log_with_broken_gates(tmp_path / "broken.mcap")
    report = tmp_path / "report.json"
    res = CliRunner().invoke(
        app, ["replay", str(log), "--map", str(map_path), "--report", str(report), "--allow-unchecked"]
    )
    assert res.exit_code == 0, res.output
    assert "NOT CHECKED" in res.stdout and res.stdout.index("NOT CHECKED") < res.stdout.index("sbc replay")
    rep = json.loads(report.read_text())
    assert rep["commands"] == 20 and rep["checked_steps"] == 0 and rep["steps"] == 20
    assert rep["unchecked_steps"] == {
        "stale_pose": 0,
        "no_gate_estimate": 20,
        "stale_gate_estimate": 0,
        "outside_map": 0,
    }
    assert rep["skipped_messages"] == {"/perception/gate": {"non-finite": 10, "zero quaternion": 10}}
    assert rep["skipped_nonfinite"] == {"/perception/gate": 10}  # deprecated: the non-finite ones only
    assert rep["unchecked_error"].startswith("no command was checked against a gate: 0 of 20 commands")
    assert rep["modified_steps"] == 0


def test_gate_never_in_view_is_an_error(tmp_path, map_path):
    # one estimate, 10 s before the flight: never fresh
    log = near_bar_log(tmp_path / "old.mcap", gate_times=[T0 - 10 * 10**9])
    with pytest.raises(UncheckedError, match=r"0 of 20 commands \(20 with no fresh gate estimate\)"):
        replay_log(log, map_path)
    rep = replay_log(log, map_path, allow_unchecked=True)
    assert rep.unchecked_steps["stale_gate_estimate"] == 20 and rep.per_gate["0"]["steps_in_view"] == 0
    assert_adds_up(rep)


def test_gates_in_view_but_outside_every_map_is_an_error(tmp_path, map_path):
    # the estimate is 40 m from the drone (a frame error would look like this): rows from the
    # outside-the-box bound only
    log = near_bar_log(tmp_path / "far.mcap", gate_at=GATE + [40.0, 0.0, 0.0])
    with pytest.raises(UncheckedError, match="20 with the drone outside every gate's map grid"):
        replay_log(log, map_path)
    rep = replay_log(log, map_path, allow_unchecked=True)
    assert rep.per_gate["0"] == {"steps_in_view": 20, "modified_steps": 0, "min_distance_m": rep.min_distance_m,
                                 "steps_in_map": 0}  # fmt: skip
    assert rep.unchecked_steps["outside_map"] == 20
    assert_adds_up(rep)


def test_all_poses_stale_is_an_error(tmp_path, map_path):
    times = [T0 + i * DT for i in range(10)]
    log = json_log(
        tmp_path / "stale.mcap",
        poses=[(T0 + 100 * DT, GATE + NEAR_BAR)],  # after every command
        cmds=[(t, (1.0, 0.0, 0.0)) for t in times],
        gates=[(t, 0, GATE) for t in times],
    )
    for allow in (False, True):  # nothing can be replayed: an error even when accepted
        with pytest.raises(UncheckedError, match="0 of 10 commands were checked against a gate"):
            replay_log(log, map_path, allow_unchecked=allow)
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(map_path)])
    assert res.exit_code == 3 and len(res.stderr.strip().splitlines()) == 1
    assert issubclass(UncheckedError, LogError)


# --------------------------------------------------------------------------- partly checked


def test_partly_checked_is_shown_before_the_table(tmp_path, map_path):
    n = 20
    times = [T0 + i * DT for i in range(n)]
    log = near_bar_log(tmp_path / "part.mcap", gate_times=times[:5])  # fresh for steps 0..9
    rep = replay_log(log, map_path)
    assert rep.checked_steps == 10 and rep.unchecked_steps["stale_gate_estimate"] == 10
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(map_path)])
    assert res.exit_code == 0, res.output
    out = " ".join(res.stdout.split())
    line = (
        "PARTLY CHECKED part.mcap: 10 of 20 commands were not checked against a gate (10 with no fresh gate estimate)"
    )
    assert line in out and out.index(line) < out.index("sbc replay")
    assert "10 of 20 (50.0%)" in out


def test_several_logs_each_report_says_it_and_the_command_fails(tmp_path, map_path):
    good = near_bar_log(tmp_path / "good.mcap")
    bad = near_bar_log(tmp_path / "bad.mcap", gate_times=[T0 - 10 * 10**9])
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(UncheckedError, match="0 of 20 commands") as err:
        replay_many([good, bad], map_path, out_dir=out)
    reps = {Path(r.log).stem: r for r in err.value.reports}
    assert reps["good"].unchecked_error is None and reps["good"].checked_steps == 20
    assert reps["bad"].unchecked_error.startswith("no command was checked against a gate")
    written = json.loads((out / "bad-report.json").read_text())
    assert written["checked_steps"] == 0 and written["unchecked_steps"]["stale_gate_estimate"] == 20
    assert json.loads((out / "good-report.json").read_text())["unchecked_error"] is None
    args = ["replay", str(good), str(bad), "--map", str(map_path), "--out-dir", str(out), "--force"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 3 and "NOT CHECKED bad.mcap" in " ".join(res.stdout.split())  # the table, then the error
    assert res.stderr.strip().splitlines()[-1].startswith(f"error: {bad}: no command was checked")
    res = CliRunner().invoke(app, [*args, "--allow-unchecked"])
    assert res.exit_code == 0, res.output
    # two unchecked logs: one line naming both
    both = r"2 of 2 logs had no command checked against a gate \(bad.mcap, bad2.mcap; each report says why\)"
    with pytest.raises(UncheckedError, match=both):
        replay_many(
            [bad, near_bar_log(tmp_path / "bad2.mcap", gate_at=GATE + [40.0, 0.0, 0.0])],
            map_path,
            out_dir=out,
            jobs=2,
            force=True,
        )


# --------------------------------------------------------------------------- every command in one class


def expected_classes(poses_t, gate_t: dict, pos, gate_pos: dict, cmds_t, grid, max_age_ns):
    """Per command, its class, recomputed from the arrays (the rules of replay.report)."""
    out = []
    for t in cmds_t:
        before = [p for p in range(len(poses_t)) if poses_t[p] <= t]
        if not before or t - poses_t[before[-1]] > max_age_ns:
            out.append("stale_pose")
            continue
        if not gate_t:
            out.append("no_gate_estimate")
            continue
        x = pos[before[-1]]
        fresh, inside = False, False
        for gid, times in gate_t.items():
            seen = [i for i in range(len(times)) if times[i] <= t]
            if seen and t - times[seen[-1]] <= max_age_ns:
                fresh = True
                xg = x - gate_pos[gid][seen[-1]]  # identity orientation
                inside |= bool(np.all(xg >= grid.origin_m) and np.all(xg <= grid.upper_m))
        out.append("checked" if inside else "outside_map" if fresh else "stale_gate_estimate")
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    n_cmd=st.integers(1, 30),
    pose_every=st.integers(1, 8),
    pose_gap=st.integers(0, 20),
    gates=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 25), st.integers(1, 9)), max_size=3),
    offsets=st.lists(st.floats(-4.0, 4.0).map(lambda v: round(v, 1) + 0.03), min_size=3, max_size=3),
)
def test_every_command_in_exactly_one_class(tmp_path, map_path, dmap, n_cmd, pose_every, pose_gap, gates, offsets):
    """Random logs (poses with gaps, gates with random first times and rates, the drone inside or outside
    the grids): checked + each reason == commands, and each count is the oracle's."""
    cmds_t = [T0 + i * DT for i in range(n_cmd)]
    poses_t = [T0 + i * DT for i in range(0, n_cmd, pose_every) if not (pose_gap <= i < pose_gap + 6)]
    if not poses_t:
        poses_t = [T0 + (n_cmd + 5) * DT]  # after every command
    x0 = GATE + np.asarray(offsets)
    pos = [x0 + [0.05 * i, 0.0, 0.0] for i in range(len(poses_t))]
    gate_t, gate_pos, gate_rows = {}, {}, []
    for gid, first, every in gates:
        if gid in gate_t:
            continue
        gate_t[gid] = [T0 + i * DT for i in range(first, n_cmd, every)]
        gate_pos[gid] = [GATE + [0.0, 1.3 * gid, 0.0] for _ in gate_t[gid]]
        gate_rows += [(t, gid, p) for t, p in zip(gate_t[gid], gate_pos[gid])]
    gate_t = {g: t for g, t in gate_t.items() if t}
    log = json_log(
        tmp_path / "random.mcap",
        poses=list(zip(poses_t, pos)),
        cmds=[(t, (1.0, 0.0, 0.0)) for t in cmds_t],
        gates=gate_rows,
    )
    want = expected_classes(poses_t, gate_t, pos, gate_pos, cmds_t, dmap.grid, int(0.25e9))
    counts = {c: want.count(c) for c in ("checked", *UNCHECKED_REASONS)}
    topics = LogTopics() if gate_rows else LogTopics(gate=None)
    if counts["stale_pose"] == n_cmd:
        with pytest.raises(UncheckedError):
            replay_log(log, map_path, topics=topics, allow_unchecked=True)
        return
    rep = replay_log(log, map_path, topics=topics, allow_unchecked=True)
    assert rep.commands == n_cmd
    assert_adds_up(rep)
    assert rep.checked_steps == counts.pop("checked")
    assert rep.unchecked_steps == counts
    assert (rep.unchecked_error is None) == (rep.checked_steps > 0)


# --------------------------------------------------------------------------- the binding gate


def rotate(q_wxyz, v, inverse=False):
    """R(q) v (R(q)^T v if ``inverse``) of one unit quaternion, by the quaternion product q v q*."""
    w, x, y, z = q_wxyz
    if inverse:
        x, y, z = -x, -y, -z
    t = 2.0 * np.cross([x, y, z], v)
    return v + w * t + np.cross([x, y, z], t)


def test_diagnostics_name_the_binding_gate_on_the_sample_log(tmp_path, map_path, dmap):
    """Each step's gate_id is the gate whose own row, 2 d g.u* >= -gamma (d^2 - R^2), has the least slack at
    the safe command u*; -1 with no gate in view."""
    out = tmp_path / "sample-safe.mcap"
    rep = replay_log(SAMPLE, map_path, out=out, allow_unchecked=True)
    al = align(read_log(SAMPLE))
    from mcap.reader import make_reader

    with open(out, "rb") as f:
        msgs = {}
        for _, channel, message in make_reader(f).iter_messages(topics=["/sbc/diagnostics", "/sbc/safe_cmd"]):
            msgs.setdefault(channel.topic, []).append(json.loads(message.data))
    diag = [m["gate_id"] for m in msgs["/sbc/diagnostics"]]
    safe = [m for m in msgs["/sbc/safe_cmd"]]
    assert len(diag) == len(safe) == rep.steps == len(al.time_ns)
    k, G = al.gate_active.shape
    seen = np.zeros(G, np.int64)  # per gate, its entries of gate_world used so far
    several = differs = 0
    for i in range(k):
        u_frame = np.array([safe[i]["linear"][a] for a in "xyz"])
        u = rotate(al.quat_wxyz[i], u_frame) if safe[i]["frame_id"] == "body" else u_frame
        slack = {}
        for j in np.flatnonzero(al.gate_active[i]):
            p, q = al.gate_world[j][0][seen[j]], al.gate_world[j][1][seen[j]]
            seen[j] += 1
            xg = rotate(q / np.linalg.norm(q), al.position_m[i] - p, inverse=True)
            s = dmap.sample(xg, certified=True)
            d = float(s.distance)
            if bool(s.collision) or (bool(s.in_map) and d <= 0):
                slack[int(al.gate_ids[j])] = -math.inf
                continue
            g = rotate(q / np.linalg.norm(q), np.asarray(s.gradient))
            slack[int(al.gate_ids[j])] = 2 * d * g @ u + CFG.gamma_per_s * (d * d - CFG.radius_m**2)
        if not slack:
            assert diag[i] == -1, i
            continue
        order = sorted(slack, key=lambda gid: (slack[gid], gid))
        best = order[0]
        if len(order) > 1:
            several += 1
            a, b = slack[order[0]], slack[order[1]]
            if math.isfinite(a) and abs(a - b) <= 1e-6 * (1 + abs(a)):
                continue  # a tie to rounding: either gate binds
            differs += best != min(slack)
        assert diag[i] == best, (i, slack, diag[i])
    assert several >= 50 and differs > 0  # the sample has steps with two gates, and not always the lower id binds
