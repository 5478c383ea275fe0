"""``sbc replay``: synthetic logs with known answers (modified vs tangent commands, frames,
encodings, staleness, ground truth), the output MCAP as the official reader sees it, the
report/plot/closed-loop outputs, several logs, and bad logs through the CLI."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import InputError, LogError, OutputExistsError, UncheckedError
from sbc_cli.filter.barrier import FilterConfig, sbc_rows
from sbc_cli.logs import LogTopics, LogWriter, read_log
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap
from sbc_cli.replay import BodyShape, active_poses, align, parse_body, replay_log, replay_many
from sbc_cli.replay.report import UNCHECKED_REASONS
from sbc_cli.sim.simulator import simulate

T0 = 1_700_000_000 * 10**9
DT = 50_000_000  # 20 Hz
GATE = np.array([5.0, 0.0, 2.0])  # gate 0, world frame, normal +x
FAR_GATE = np.array([30.0, 0.0, 2.0])  # gate 1, far outside the map: never acts
#: gate frame: 0.6 m in front of the +y side bar (y in [0.75, 1.05], x in [-0.075, 0.075])
NEAR_BAR = np.array([-0.6, 0.9, 0.0])
#: world-frame commands, cycled: into the bar, along z, along -y (both tangent to its face), away
PATTERN = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, -1.5, 0.0], [-2.0, 0.0, 0.0]])
PATTERN_MODIFIED = np.array([True, False, False, False])
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def yaw_quat(yaw):
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def rot_z(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def write_log(path, *, poses, cmds, gates=(), truth=None, encoding="json", bounds=True):
    """poses: (t, pos, quat_xyzw); cmds: (t, u, frame); gates: (t, id, pos, quat, frame);
    truth: (t, ids, pos, quats)."""
    with LogWriter(path, encoding, force=True) as w:
        if encoding == "ros2" and bounds:
            w.write_gate_error_bounds((0.25, 0.25, 0.15), 8.0)
        if truth is not None:
            w.write_gate_truth(*truth)
        events = [(t, 0, ("pose", p, q)) for t, p, q in poses]
        events += [(t, 1, ("gate", gid, p, q, f)) for t, gid, p, q, f in gates]
        events += [(t, 2, ("cmd", u, f)) for t, u, f in cmds]
        for t, _, e in sorted(events, key=lambda e: (e[0], e[1])):
            if e[0] == "pose":
                w.write_pose(t, e[1], e[2])
            elif e[0] == "gate":
                kw = dict(translation_bound_m=(0.25, 0.25, 0.15), yaw_bound_deg=8.0) if encoding == "json" else {}
                w.write_gate_estimate(t, e[1], e[2], e[3], e[4], **kw)
            else:
                w.write_command(t, e[1], e[2])
    return Path(path)


def bar_log(path, n=40, *, yaw=0.0, cmd_frame="world", gate_frame="world", encoding="json", far_gate=True):
    """A drone held 0.6 m in front of gate 0's side bar, commands cycling through PATTERN."""
    R = rot_z(yaw)
    q = yaw_quat(yaw)
    x = GATE + NEAR_BAR
    times = [T0 + i * DT for i in range(n)]
    cmds = []
    for i, t in enumerate(times):
        u = PATTERN[i % 4]
        cmds.append((t, R.T @ u if cmd_frame == "body" else u, cmd_frame))
    gates = []
    for t in times:
        for gid, g in [(0, GATE)] + ([(1, FAR_GATE)] if far_gate else []):
            if gate_frame == "world":
                gates.append((t, gid, g, IDENTITY, "world"))
            else:  # relative to the drone: R^T (g - x), yaw -psi (gates have identity orientation)
                gates.append((t, gid, R.T @ (g - x), yaw_quat(-yaw), "drone"))
    return write_log(path, poses=[(t, x, q) for t in times], cmds=cmds, gates=gates, encoding=encoding)


def expected_safe(dmap, cfg, x_gate, u0):
    """The one-row QP by hand: the projection of u0 onto 2 d g.u >= b (the ball is not active here)."""
    s = dmap.sample(np.asarray(x_gate, float), certified=True)
    A, b = sbc_rows(np.array([float(s.distance)]), np.asarray(s.gradient)[None], cfg)
    a, b = A[0], float(b[0])
    slack = a @ u0 - b
    return u0 if slack >= 0 else u0 + (-slack) / (a @ a) * a


def read_mcap(path):
    """Every message via the official mcap reader: topic -> list of (schema, channel, message)."""
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((schema, channel, message))
    return out


def safe_json(path):
    msgs = read_mcap(path)["/sbc/safe_cmd"]
    return np.array([[json.loads(m.data)["linear"][k] for k in "xyz"] for _, _, m in msgs])


def safe_ros2(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        rows = [
            (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.header.frame_id)
            for _, ch, _, m in reader.iter_decoded_messages(topics=["/sbc/safe_cmd"])
        ]
    return np.array([r[:3] for r in rows]), {r[3] for r in rows}


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def replay_map(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay-map")
    return build_map(d / "gate.h5", resolution_m=0.1).path


@pytest.fixture(scope="session")
def dmap(replay_map):
    return DistanceMap.load(replay_map)


CFG = FilterConfig()  # gamma 10/s, R 0.3 m, alpha 5 m/s, the CLI's defaults


# --------------------------------------------------------------------------- known answers


def test_into_the_bar_is_modified_tangent_is_not(tmp_path, replay_map, dmap):
    log = bar_log(tmp_path / "bar.mcap")
    out = tmp_path / "bar-safe.mcap"
    rep = replay_log(log, replay_map, out=out)
    n = 40
    assert rep.steps == n and rep.skipped_stale_steps == 0 and rep.skipped_nonfinite == {}
    assert rep.commands == n and rep.checked_steps == n and rep.skipped_messages == {}
    assert rep.unchecked_steps == dict.fromkeys(UNCHECKED_REASONS, 0) and rep.unchecked_error is None
    assert rep.modified_steps == n // 4 and rep.modified_percent == pytest.approx(25.0)
    assert rep.infeasible_steps == 0 and rep.collision_status_steps == 0
    assert set(rep.per_gate) == {"0", "1"}
    assert rep.per_gate["0"] == {
        "steps_in_view": n,
        "modified_steps": n // 4,
        "min_distance_m": pytest.approx(rep.min_distance_m),
        "steps_in_map": n,
    }
    assert rep.per_gate["1"]["steps_in_view"] == n
    assert rep.per_gate["1"]["steps_in_map"] == 0  # 25 m away: outside its map's grid
    # the map's certified distance is a lower bound of the exact 0.525 m, within a cell diagonal
    assert 0.525 - 0.1 * math.sqrt(3) <= rep.min_distance_m <= 0.525
    assert rep.per_gate["1"]["min_distance_m"] > 20.0
    assert rep.output == str(out) and rep.warnings == []

    # the output log, through the official reader
    got = read_mcap(out)
    src = read_mcap(log)
    for topic, msgs in src.items():
        assert len(got[topic]) == len(msgs)
        assert [m.data for *_, m in got[topic]] == [m.data for *_, m in msgs]
        assert [m.log_time for *_, m in got[topic]] == [m.log_time for *_, m in msgs]
        assert (
            got[topic][0][0].name == msgs[0][0].name
            and got[topic][0][1].message_encoding == msgs[0][1].message_encoding
        )
    assert set(got) == set(src) | {"/sbc/safe_cmd", "/sbc/diagnostics", "/sbc/arrows"}
    for topic in ("/sbc/safe_cmd", "/sbc/diagnostics", "/sbc/arrows"):
        assert len(got[topic]) == n
        assert [m.log_time for *_, m in got[topic]] == [T0 + i * DT for i in range(n)]
    assert got["/sbc/safe_cmd"][0][0].name == src["/policy/cmd"][0][0].name == "sbc.VelocityCommand"
    assert got["/sbc/diagnostics"][0][0].name == "sbc.FilterDiagnostics"
    assert got["/sbc/arrows"][0][0].name == "foxglove.SceneUpdate"

    # the safe commands: the tangent and away commands unchanged, into the bar projected on the row
    u = safe_json(out)
    nominal = PATTERN[np.arange(n) % 4]
    changed = np.linalg.norm(u - nominal, axis=1) > 1e-9
    np.testing.assert_array_equal(changed, PATTERN_MODIFIED[np.arange(n) % 4])
    np.testing.assert_allclose(u[~changed], nominal[~changed], atol=0)
    want = expected_safe(dmap, CFG, NEAR_BAR, PATTERN[0])
    np.testing.assert_allclose(u[changed], np.tile(want, (n // 4, 1)), atol=1e-9)
    assert 0 < want[0] < 2.0 and abs(want[1]) < 0.05 and abs(want[2]) < 0.05  # slowed, still heading in
    diags = [json.loads(m.data) for *_, m in got["/sbc/diagnostics"]]
    assert [d["modified"] for d in diags] == changed.tolist()
    assert all(d["feasible"] for d in diags)
    assert all(d["gate_id"] == 0 for d in diags)  # two gates in view: gate 0's row binds (gate 1 is 25 m away)
    assert all(d["d_m"] == pytest.approx(rep.min_distance_m) for d in diags)
    assert all(d["margin"] >= -1e-9 for d in diags)
    assert all(abs(d["margin"]) < 1e-6 for d, c in zip(diags, changed) if c)  # the row is active
    arrows = [json.loads(m.data) for *_, m in got["/sbc/arrows"]]
    assert [e["id"] for e in arrows[0]["entities"]] == ["cmd/nominal", "cmd/safe"]
    for a, uk in zip(arrows, u):
        speeds = [float(e["metadata"][0]["value"]) for e in a["entities"]]
        assert speeds[1] == pytest.approx(np.linalg.norm(uk), abs=1e-3)
        assert a["entities"][0]["arrows"][0]["pose"]["position"] == pytest.approx(dict(zip("xyz", GATE + NEAR_BAR)))


def test_per_gate_modified_counts_that_gates_corrections(tmp_path, replay_map):
    """Gate 1 is 25 m away and never constrains the command: it should not be credited with
    the corrections gate 0 caused (per_gate["1"]["modified_steps"] counts every modified step
    while gate 1 is in view)."""
    rep = replay_log(bar_log(tmp_path / "bar.mcap"), replay_map)
    assert rep.per_gate["0"]["modified_steps"] == 10
    assert rep.per_gate["1"]["modified_steps"] == 0


def test_output_is_a_readable_log_again(tmp_path, replay_map):
    log = bar_log(tmp_path / "bar.mcap", n=8)
    out = tmp_path / "safe.mcap"
    replay_log(log, replay_map, out=out)
    fl = read_log(out)
    assert len(fl.cmd_time_ns) == 8
    safe = read_log(out, LogTopics(command="/sbc/safe_cmd"))
    np.testing.assert_allclose(safe.cmd_velocity_mps, safe_json(out))
    # the replay of the safe commands modifies nothing (up to the QP's tolerance)
    rep = replay_log(out, replay_map, topics=LogTopics(command="/sbc/safe_cmd"))
    assert rep.max_correction_mps < 1e-6


def test_output_keeps_the_input_metadata(tmp_path, replay_map):
    """A ROS 2 log's gate error bounds live in its metadata: the replayed copy must keep them."""
    log = bar_log(tmp_path / "bar.mcap", n=8, encoding="ros2")
    out = tmp_path / "safe.mcap"
    replay_log(log, replay_map, out=out)
    assert read_log(log).metadata.get("sbc.gate_error_bounds")
    assert read_log(out).metadata.get("sbc.gate_error_bounds") == read_log(log).metadata["sbc.gate_error_bounds"]
    np.testing.assert_allclose(read_log(out).gate_translation_bound_m, read_log(log).gate_translation_bound_m)


def test_ros2_synthetic_log_matches_json(tmp_path, replay_map):
    js = bar_log(tmp_path / "j.mcap")
    ros = bar_log(tmp_path / "r.mcap", encoding="ros2")
    rj = replay_log(js, replay_map, out=tmp_path / "j-safe.mcap")
    rr = replay_log(ros, replay_map, out=tmp_path / "r-safe.mcap")
    for f in ("steps", "modified_steps", "infeasible_steps", "per_gate", "min_distance_m", "max_correction_mps"):
        assert getattr(rr, f) == getattr(rj, f), f
    u_ros, frames = safe_ros2(tmp_path / "r-safe.mcap")
    assert frames == {"world"}
    np.testing.assert_allclose(u_ros, safe_json(tmp_path / "j-safe.mcap"), atol=1e-12)
    got = read_mcap(tmp_path / "r-safe.mcap")
    src = read_mcap(ros)
    s_in, c_in = src["/policy/cmd"][0][:2]
    s_out, c_out = got["/sbc/safe_cmd"][0][:2]
    assert s_out.name == s_in.name == "geometry_msgs/msg/TwistStamped"
    assert s_out.encoding == s_in.encoding == "ros2msg" and s_out.data == s_in.data
    assert c_out.message_encoding == c_in.message_encoding == "cdr"
    # every topic CDR: rosbag2 plays no file of mixed encodings
    assert {c.message_encoding for _, c, _ in (m[0] for m in got.values())} == {"cdr"}
    assert got["/sbc/diagnostics"][0][0].name == "sbc_msgs/msg/FilterDiagnostics"
    assert got["/sbc/arrows"][0][0].name == "visualization_msgs/msg/MarkerArray"
    for topic, msgs in src.items():
        assert len(got[topic]) == len(msgs)


def test_ros2_simulated_log(tmp_path, replay_map):
    log = tmp_path / "sim.mcap"
    s = simulate(log, laps=1, encoding="ros2", seed=3)
    out = tmp_path / "sim-safe.mcap"
    rep = replay_log(log, replay_map, out=out, body=BodyShape())
    assert rep.steps == s.steps and rep.skipped_stale_steps == 0
    assert rep.modified_steps > 0 and rep.truth["collisions"] >= 0
    got = read_mcap(out)
    src = read_mcap(log)
    assert {t: len(m) for t, m in got.items() if t in src} == {t: len(m) for t, m in src.items()}
    (s_in, c_in, _), (s_out, c_out, _) = src["/policy/cmd"][0], got["/sbc/safe_cmd"][0]
    assert (s_out.name, s_out.data, c_out.message_encoding) == (s_in.name, s_in.data, c_in.message_encoding)
    assert len(got["/sbc/safe_cmd"]) == len(got["/sbc/diagnostics"]) == len(got["/sbc/arrows"]) == s.steps
    u, frames = safe_ros2(out)
    assert frames == {"base_link"}  # the simulator commands in the body frame (REP 105); the output stays in it
    assert np.linalg.norm(u, axis=1).max() <= CFG.alpha_mps + 1e-9


@pytest.mark.parametrize("yaw_deg", [30.0, -120.0])
def test_body_frame_commands(tmp_path, replay_map, yaw_deg):
    yaw = math.radians(yaw_deg)
    R = rot_z(yaw)
    world = bar_log(tmp_path / "w.mcap", yaw=yaw)
    body = bar_log(tmp_path / "b.mcap", yaw=yaw, cmd_frame="body")
    rw = replay_log(world, replay_map, out=tmp_path / "w-safe.mcap")
    rb = replay_log(body, replay_map, out=tmp_path / "b-safe.mcap")
    assert rb.modified_steps == rw.modified_steps == 10
    assert rb.per_gate == rw.per_gate
    assert rb.max_correction_mps == pytest.approx(rw.max_correction_mps)
    uw = safe_json(tmp_path / "w-safe.mcap")
    ub = safe_json(tmp_path / "b-safe.mcap")
    np.testing.assert_allclose(ub @ R.T, uw, atol=1e-9)  # R u_body = u_world
    frames = {json.loads(m.data)["frame_id"] for *_, m in read_mcap(tmp_path / "b-safe.mcap")["/sbc/safe_cmd"]}
    assert frames == {"body"}
    # the arrows are drawn in the world frame: nominal arrows of the body log point like the world log's
    aw = [json.loads(m.data) for *_, m in read_mcap(tmp_path / "w-safe.mcap")["/sbc/arrows"]]
    ab = [json.loads(m.data) for *_, m in read_mcap(tmp_path / "b-safe.mcap")["/sbc/arrows"]]
    for x, y in zip(aw, ab):
        for ex, ey in zip(x["entities"], y["entities"]):
            assert ex["arrows"][0]["pose"]["orientation"] == pytest.approx(
                ey["arrows"][0]["pose"]["orientation"], abs=1e-9
            )


def test_cmd_frame_override(tmp_path, replay_map):
    """--cmd-frame body on a log whose commands say world: the commands are rotated by the drone yaw.

    Fails: replay_log assigns ``flight.cmd_frame = cmd_frame`` on the frozen FlightLog."""
    yaw = math.radians(90.0)
    world = bar_log(tmp_path / "w.mcap", yaw=yaw)
    body = bar_log(tmp_path / "b.mcap", yaw=yaw, cmd_frame="body")
    # the body log's numbers, claimed to be world: the same answer as the world log read as body
    ro = replay_log(body, replay_map, cmd_frame="world", out=tmp_path / "o.mcap")
    rw = replay_log(world, replay_map)
    assert ro.modified_steps != rw.modified_steps or ro.max_correction_mps != pytest.approx(rw.max_correction_mps)
    assert replay_log(world, replay_map, cmd_frame="world").modified_steps == rw.modified_steps
    res = CliRunner().invoke(app, ["replay", str(world), "--map", str(replay_map), "--cmd-frame", "body", "--json"])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 135.0])
def test_gate_estimate_relative_to_drone(tmp_path, replay_map, yaw_deg):
    yaw = math.radians(yaw_deg)
    world = bar_log(tmp_path / "w.mcap", yaw=yaw)
    rel = bar_log(tmp_path / "d.mcap", yaw=yaw, gate_frame="drone")
    assert read_log(rel).gate_frame == "drone"
    rw = replay_log(world, replay_map, out=tmp_path / "w-safe.mcap")
    rd = replay_log(rel, replay_map, out=tmp_path / "d-safe.mcap")
    assert rd.modified_steps == rw.modified_steps == 10
    assert rd.min_distance_m == pytest.approx(rw.min_distance_m, abs=1e-9)
    np.testing.assert_allclose(safe_json(tmp_path / "d-safe.mcap"), safe_json(tmp_path / "w-safe.mcap"), atol=1e-9)
    al = align(read_log(rel))
    np.testing.assert_allclose(al.gate_position_m[:, 0], np.tile(GATE, (40, 1)), atol=1e-12)
    np.testing.assert_allclose(np.abs(al.gate_quat_wxyz[:, 0, 0]), 1.0, atol=1e-12)


def test_yawed_gate_in_the_world(tmp_path, replay_map):
    """A gate turned 90 degrees: its side bar is then along world -x of the centre."""
    yaw = math.pi / 2
    x = GATE + rot_z(yaw) @ NEAR_BAR  # the same gate-frame point
    times = [T0 + i * DT for i in range(8)]
    cmds = [(t, rot_z(yaw) @ PATTERN[i % 4], "world") for i, t in enumerate(times)]
    log = write_log(
        tmp_path / "yawed.mcap",
        poses=[(t, x, IDENTITY) for t in times],
        cmds=cmds,
        gates=[(t, 0, GATE, yaw_quat(yaw), "world") for t in times],
    )
    out = tmp_path / "yawed-safe.mcap"
    rep = replay_log(log, replay_map, out=out)
    assert rep.modified_steps == 2
    u = safe_json(out)
    changed = np.linalg.norm(u - np.array([c[1] for c in cmds]), axis=1) > 1e-9
    np.testing.assert_array_equal(changed, PATTERN_MODIFIED[np.arange(8) % 4])


# --------------------------------------------------------------------------- staleness


def test_stale_gate_estimate_gives_no_row(tmp_path, replay_map):
    n = 40
    x = GATE + NEAR_BAR
    times = [T0 + i * DT for i in range(n)]
    log = write_log(
        tmp_path / "stale.mcap",
        poses=[(t, x, IDENTITY) for t in times],
        cmds=[(t, PATTERN[0], "world") for t in times],  # always into the bar
        gates=[(t, 0, GATE, IDENTITY, "world") for t in times[:10]],  # seen only for the first 10 steps
    )
    out = tmp_path / "stale-safe.mcap"
    rep = replay_log(log, replay_map, out=out)  # max age 0.25 s = 5 steps
    assert rep.steps == n
    assert rep.per_gate["0"]["steps_in_view"] == 15  # steps 0..14: last estimate at step 9, age <= 0.25 s
    assert rep.per_gate["0"]["modified_steps"] == 15 == rep.modified_steps
    u = safe_json(out)
    assert (np.linalg.norm(u[:15] - PATTERN[0], axis=1) > 1e-3).all()
    np.testing.assert_array_equal(u[15:], np.tile(PATTERN[0], (n - 15, 1)))
    diags = [json.loads(m.data) for *_, m in read_mcap(out)["/sbc/diagnostics"]]
    assert all("d_m" not in d and "h" not in d for d in diags[15:])  # no gate in view: unknown, absent
    assert all(d.get("d_m") is not None for d in diags[:15])
    assert [d["gate_id"] for d in diags] == [0] * 15 + [-1] * (n - 15)  # -1: no gate in view
    assert rep.checked_steps == 15 and rep.unchecked_steps["stale_gate_estimate"] == n - 15
    rep = replay_log(log, replay_map, max_age_s=0.1)
    assert rep.per_gate["0"]["steps_in_view"] == 12  # steps 0..11
    assert rep.modified_steps == 12


def test_command_without_fresh_pose_is_skipped(tmp_path, replay_map):
    x = GATE + NEAR_BAR
    times = [T0 + i * DT for i in range(40)]
    log = write_log(
        tmp_path / "nopose.mcap",
        poses=[(t, x, IDENTITY) for t in times[:30]],  # poses stop after step 29
        cmds=[(T0 - DT, PATTERN[1], "world")] + [(t, PATTERN[i % 4], "world") for i, t in enumerate(times)],
        gates=[(t, 0, GATE, IDENTITY, "world") for t in times],
    )
    out = tmp_path / "nopose-safe.mcap"
    rep = replay_log(log, replay_map, out=out)
    # the command before the first pose, and steps 35..39 (pose age > 0.25 s) are skipped
    assert rep.skipped_stale_steps == 6
    assert rep.steps == 35
    got = read_mcap(out)
    assert len(got["/policy/cmd"]) == 41
    assert len(got["/sbc/safe_cmd"]) == len(got["/sbc/diagnostics"]) == len(got["/sbc/arrows"]) == 35
    assert [m.log_time for *_, m in got["/sbc/safe_cmd"]] == times[:35]
    # no command has a fresh pose at all
    late = write_log(
        tmp_path / "late.mcap",
        poses=[(T0 + 10 * DT, x, IDENTITY)],
        cmds=[(T0, PATTERN[0], "world")],
        gates=[(T0, 0, GATE, IDENTITY, "world")],
    )
    with pytest.raises(LogError, match="no command has a drone pose"):
        align(read_log(late))


def test_max_age_must_be_positive(tmp_path, replay_map):
    log = bar_log(tmp_path / "bar.mcap", n=4)
    for age in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="max_age_s") as err:
            replay_log(log, replay_map, max_age_s=age)
        assert err.value.parameter == "max_age_s"


def test_output_absent_when_the_replay_fails_during_the_copy(tmp_path, replay_map, monkeypatch):
    """The input is copied into the output in a thread while the filter runs: an error in the
    filter cancels the copy, waits for it and leaves no output (nor a temporary file)."""
    import threading

    import sbc_cli.replay.run as rp

    log = bar_log(tmp_path / "bar.mcap", n=8)
    out = tmp_path / "safe.mcap"

    def boom(*a, **k):
        raise RuntimeError("filter failed")

    monkeypatch.setattr(rp, "filter_aligned", boom)
    with pytest.raises(RuntimeError, match="filter failed"):
        replay_log(log, replay_map, out=out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bar.mcap"]
    assert not [t for t in threading.enumerate() if t.name.startswith("sbc-copy")]


def test_output_absent_when_the_copy_fails(tmp_path, replay_map, monkeypatch):
    """An error of the copy thread is the replay's error, and the output is not written."""
    log = bar_log(tmp_path / "bar.mcap", n=8)
    out = tmp_path / "safe.mcap"

    def broken(self, path, **kw):
        raise LogError("the copy broke", path)

    monkeypatch.setattr(LogWriter, "copy_log", broken)
    with pytest.raises(LogError, match="the copy broke"):
        replay_log(log, replay_map, out=out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bar.mcap"]


def test_copy_log_cancel(tmp_path):
    """copy_log stops between batches once its cancel event is set."""
    import threading

    log = bar_log(tmp_path / "bar.mcap", n=8)
    cancel = threading.Event()
    with LogWriter(tmp_path / "a.mcap") as w:
        assert w.copy_log(log) > 0
    cancel.set()
    with LogWriter(tmp_path / "b.mcap") as w:
        assert w.copy_log(log, cancel=cancel) == 0


# --------------------------------------------------------------------------- ground truth


def truth_log(path, positions_world, *, gates=((0, GATE, 0.0),), cmd=(1.0, 0.0, 0.0)):
    times = [T0 + i * DT for i in range(len(positions_world))]
    ids = [g[0] for g in gates]
    return write_log(
        path,
        poses=[(t, p, IDENTITY) for t, p in zip(times, positions_world)],
        cmds=[(t, cmd, "world") for t in times],
        gates=[(t, 0, GATE, IDENTITY, "world") for t in times],
        truth=(T0, ids, [g[1] for g in gates], [yaw_quat(g[2]) for g in gates]),
    )


@pytest.mark.parametrize("body", ["sphere:0.25", "box:0.5,0.5,0.2"])
def test_truth_collision_with_a_bar(tmp_path, replay_map, body):
    pts = [GATE + [-1.0, 0.9, 0.0], GATE + [0.0, 0.9, 0.0], GATE + [1.0, 0.9, 0.0]]  # through the side bar
    log = truth_log(tmp_path / "hit.mcap", pts)
    rep = replay_log(log, replay_map, body=parse_body(body))
    t = rep.truth
    assert t["collisions"] == 1 and t["collision_times_s"] == [pytest.approx(0.05)]
    assert t["min_clearance_m"] == 0.0 and t["min_clearance_time_s"] == pytest.approx(0.05)
    assert t["per_gate"]["0"] == {"min_clearance_m": 0.0, "collisions": 1}
    assert t["body"]["kind"] == body.split(":")[0]
    assert rep.collision_status_steps == 1  # the map agrees


@pytest.mark.parametrize("body, clearance", [("sphere:0.25", 0.5), ("box:0.5,0.5,0.2", 0.5), ("sphere:0.1", 0.65)])
def test_truth_clear_flight(tmp_path, replay_map, body, clearance):
    xs = np.round(np.arange(-2.0, 2.01, 0.1), 10)
    pts = [GATE + [x, 0.0, 0.0] for x in xs]  # straight through the centre of the opening
    log = truth_log(tmp_path / "clear.mcap", pts)
    rep = replay_log(log, replay_map, body=parse_body(body))
    assert rep.truth["collisions"] == 0 and rep.truth["collision_times_s"] == []
    assert rep.truth["min_clearance_m"] == pytest.approx(clearance, abs=2e-3)
    # at the gate plane (a box flat against the bars ties over |x| <= 0.325)
    assert rep.truth["min_clearance_time_s"] == pytest.approx(
        20 * 0.05, abs=0.051 if body.startswith("sphere") else 0.33
    )
    assert rep.collision_status_steps == 0


def test_truth_uses_the_gate_orientation(tmp_path, replay_map):
    """Gate 1 is turned 90 degrees: its side bar is at world (-0.9, 0, 0) from its centre, not (0, 0.9, 0)."""
    g1 = np.array([20.0, 0.0, 2.0])
    gates = ((0, GATE, 0.0), (1, g1, math.pi / 2))
    hit = truth_log(tmp_path / "hit.mcap", [g1 + [-10, 0, 0], g1 + [-0.9, 0.0, 0.0]], gates=gates)
    clear = truth_log(tmp_path / "clear.mcap", [g1 + [-10, 0, 0], g1 + [0.0, 0.9, 0.0]], gates=gates)
    body = BodyShape("box", (0.2, 0.2, 0.2))  # (a box: see test_truth_sphere_collision for spheres)
    # the estimates name gate 0 only, 20 m away: no command is checked against a gate's map
    with pytest.raises(UncheckedError, match="2 with the drone outside every gate's map grid"):
        replay_log(hit, replay_map, body=body)
    th = replay_log(hit, replay_map, body=body, allow_unchecked=True).truth
    tc = replay_log(clear, replay_map, body=body, allow_unchecked=True).truth
    assert th["per_gate"]["1"]["collisions"] == 1 and th["per_gate"]["0"]["collisions"] == 0
    assert tc["collisions"] == 0
    # gate frame: the box spans x in [0.8, 1.0], |y|, |z| <= 0.1 in front of the opening;
    # nearest are the inner edges of the side bars (x = 0.075, |y| = 0.75)
    assert tc["per_gate"]["1"]["min_clearance_m"] == pytest.approx(math.hypot(0.8 - 0.075, 0.75 - 0.1), abs=2e-3)


@pytest.mark.parametrize("x_gate", [(0.0, 0.9, 0.0), (0.2, 0.9, 0.0), (-0.25, 0.9, 0.0)])
def test_truth_sphere_collision(tmp_path, replay_map, x_gate):
    """fcl's sphere-to-mesh distance returns ~0 (a positive denormal such as 7e-321) instead of
    a negative value when they intersect, so ``clearance <= 0`` misses every sphere collision."""
    # many penetrating poses: fcl's answer is indeterminate (it depends on memory), so give it chances
    pts = [GATE + [-1.5, 0.9, 0.0]] + [GATE + x_gate + [0.0, 0.0, 0.002 * k] for k in range(40)]
    log = truth_log(tmp_path / "hit.mcap", pts)
    t = replay_log(log, replay_map, body=parse_body("sphere:0.25")).truth
    assert t["collisions"] == 40 and t["min_clearance_m"] == 0.0


@pytest.mark.parametrize("body", ["sphere:0.05", "box:0.1,0.1,0.1"])
def test_truth_body_wholly_inside_a_bar(tmp_path, replay_map, body):
    """A small body entirely inside the side bar (0.15 m deep) touches no triangle of the mesh:
    fcl then reports a positive clearance, but the drone is inside the gate."""
    log = truth_log(tmp_path / "inside.mcap", [GATE + [-1.5, 0.9, 0.0], GATE + [0.0, 0.9, 0.0]])
    t = replay_log(log, replay_map, body=parse_body(body)).truth
    assert t["collisions"] == 1 and t["min_clearance_m"] == 0.0


def test_no_truth_no_record(tmp_path, replay_map):
    rep = replay_log(bar_log(tmp_path / "bar.mcap", n=4), replay_map, body=BodyShape())
    assert rep.truth == {}


@pytest.mark.parametrize("text", ["box:1,2", "sphere:-1", "cube:1", "sphere:abc", "box:0,1,1", "sphere:inf", "sphere"])
def test_parse_body_refuses(text):
    with pytest.raises(InputError, match="body") as err:
        parse_body(text)
    assert err.value.parameter == "body"


def test_parse_body():
    assert parse_body("box:0.5,0.5,0.2") == BodyShape("box", (0.5, 0.5, 0.2))
    assert parse_body("sphere:0.25") == BodyShape("sphere", (0.25,))


# --------------------------------------------------------------------------- outputs


def straight_log(path, *, y=0.0, n=60, speed=2.0):
    """Poses that integrate the commands exactly: x[k+1] = x[k] + dt u, along the gate normal from x = -3."""
    u = np.array([speed, 0.0, 0.0])
    times = [T0 + i * DT for i in range(n)]
    pos = [GATE + [-3.0, y, 0.0] + i * DT / 1e9 * u for i in range(n)]
    return write_log(
        path,
        poses=[(t, p, IDENTITY) for t, p in zip(times, pos)],
        cmds=[(t, u, "world") for t in times],
        gates=[(t, 0, GATE, IDENTITY, "world") for t in times],
    )


def test_closed_loop(tmp_path, replay_map, dmap):
    clear = replay_log(straight_log(tmp_path / "c.mcap"), replay_map, closed_loop=True)
    assert clear.modified_steps == 0
    assert set(clear.closed_loop) == {"final_position_m", "max_deviation_m"}
    assert clear.closed_loop["max_deviation_m"] < 1e-9  # nothing modified: the logged flight again
    np.testing.assert_allclose(clear.closed_loop["final_position_m"], GATE + [-3.0 + 59 * 0.1, 0, 0], atol=1e-9)
    # into the side bar: the logged flight crashes, the filtered one stops in front of it
    crash = replay_log(straight_log(tmp_path / "x.mcap", y=0.9), replay_map, closed_loop=True)
    assert crash.collision_status_steps > 0 and crash.modified_steps > 0
    final = np.array(crash.closed_loop["final_position_m"]) - GATE
    assert final[0] < -0.075 - 0.15, final  # kept out of the bar, by about R
    assert crash.closed_loop["max_deviation_m"] > 2.0
    assert replay_log(straight_log(tmp_path / "c2.mcap"), replay_map).closed_loop == {}


def test_report_and_plot(tmp_path, replay_map):
    log = bar_log(tmp_path / "bar.mcap")
    report, plot = tmp_path / "r.json", tmp_path / "p.png"
    rep = replay_log(log, replay_map, report_path=report, plot_path=plot, closed_loop=True, body=BodyShape())
    assert json.loads(report.read_text()) == json.loads(json.dumps(asdict(rep), default=float))
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 5000
    # existing outputs are refused without force, and left alone
    report.write_text("old")
    with pytest.raises(OutputExistsError):
        replay_log(log, replay_map, report_path=report)
    assert report.read_text() == "old"
    replay_log(log, replay_map, report_path=report, force=True)
    assert json.loads(report.read_text())["steps"] == 40


def test_cli_report_json_matches(tmp_path, replay_map):
    log = bar_log(tmp_path / "bar.mcap")
    report, out, plot = tmp_path / "r.json", tmp_path / "o.mcap", tmp_path / "p.svg"
    args = ["replay", str(log), "--map", str(replay_map), "-o", str(out), "--report", str(report)]
    res = CliRunner().invoke(app, [*args, "--plot", str(plot), "--json", "--closed-loop"])
    assert res.exit_code == 0, res.output
    printed = json.loads(res.stdout)
    assert len(printed) == 1 and printed[0] == json.loads(report.read_text())
    assert printed[0]["modified_steps"] == 10 and printed[0]["closed_loop"]
    assert printed[0]["truth"] == {}  # no true gates in this log
    assert plot.read_bytes().lstrip().startswith(b"<?xml") and out.exists()


def test_several_logs_out_dir_jobs(tmp_path, replay_map):
    a = bar_log(tmp_path / "a.mcap")
    b = straight_log(tmp_path / "b.mcap")
    c = bar_log(tmp_path / "c.mcap", n=12, yaw=1.0, cmd_frame="body")
    outd = tmp_path / "out"
    outd.mkdir()
    res = CliRunner().invoke(
        app,
        ["replay", str(a), str(b), str(c), "--map", str(replay_map), "--out-dir", str(outd), "--jobs", "2", "--json"],
    )
    assert res.exit_code == 0, res.output
    printed = json.loads(res.stdout)
    assert [Path(r["log"]).name for r in printed] == ["a.mcap", "b.mcap", "c.mcap"]
    assert sorted(p.name for p in outd.iterdir()) == sorted(
        f"{s}-{k}" for s in "abc" for k in ("safe.mcap", "report.json")
    )
    for r in printed:
        stem = Path(r["log"]).stem
        assert json.loads((outd / f"{stem}-report.json").read_text()) == r
        assert r["output"] == str(outd / f"{stem}-safe.mcap")
        assert len(read_mcap(outd / f"{stem}-safe.mcap")["/sbc/safe_cmd"]) == r["steps"]
    assert [r["modified_steps"] for r in printed] == [10, 0, 3]
    # the same as one at a time
    seq = [replay_log(p, replay_map) for p in (a, b, c)]
    assert [r.modified_steps for r in seq] == [10, 0, 3]


def test_several_logs_refuse_single_outputs(tmp_path, replay_map):
    a, b = bar_log(tmp_path / "a.mcap", n=4), bar_log(tmp_path / "b.mcap", n=4)
    for opt in ("-o", "--report", "--plot"):
        target = tmp_path / ("x.png" if opt == "--plot" else "x.mcap")
        res = CliRunner().invoke(app, ["replay", str(a), str(b), "--map", str(replay_map), opt, str(target)])
        assert res.exit_code != 0
        err = res.stderr.strip()
        assert err.startswith("error:") and "--out-dir" in err and len(err.splitlines()) == 1
        assert not target.exists()
    # two logs with the same name would write the same outputs
    (tmp_path / "d").mkdir()
    a2 = bar_log(tmp_path / "d" / "a.mcap", n=4)
    with pytest.raises(InputError, match="share a file name"):
        replay_many([a, a2], replay_map, out_dir=tmp_path)
    with pytest.raises(InputError, match="jobs") as err:
        replay_many([a, b], replay_map, out_dir=tmp_path, jobs=0)
    assert err.value.parameter == "jobs"
    with pytest.raises(InputError, match="not a folder"):
        replay_many([a, b], replay_map, out_dir=tmp_path / "missing")


# --------------------------------------------------------------------------- bad logs via the CLI


def _run_bad(tmp_path, replay_map, log, needle):
    out, report = tmp_path / "o.mcap", tmp_path / "r.json"
    before = set(tmp_path.iterdir())
    res = CliRunner().invoke(
        app, ["replay", str(log), "--map", str(replay_map), "-o", str(out), "--report", str(report)]
    )
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    err = res.stderr.strip()
    assert err.startswith("error:") and "internal error" not in err, err
    assert len(err.splitlines()) == 1, err
    assert needle in err, err
    assert not out.exists() and not report.exists()
    assert set(tmp_path.iterdir()) == before  # no temporary left either
    return err


def test_cli_missing_log(tmp_path, replay_map):
    _run_bad(tmp_path, replay_map, tmp_path / "nope.mcap", "nope.mcap")


def test_cli_not_an_mcap(tmp_path, replay_map):
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"hello, not a log\n" * 10)
    _run_bad(tmp_path, replay_map, p, "not an MCAP")


def test_cli_truncated_log(tmp_path, replay_map):
    full = bar_log(tmp_path / "full.mcap")
    p = tmp_path / "cut.mcap"
    p.write_bytes(full.read_bytes()[:200])  # cut before any message
    _run_bad(tmp_path, replay_map, p, "damaged")


def test_cli_truncated_log_partly_readable(tmp_path, replay_map):
    """A log cut in the middle: what was read is replayed, with a warning."""
    log = tmp_path / "sim.mcap"
    simulate(log, laps=1)
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    from sbc_cli.logs import LogWarning

    with pytest.warns(LogWarning, match="stopped at byte offset"):
        rep = replay_log(cut, replay_map, out=tmp_path / "cut-safe.mcap")
    assert 0 < rep.steps < 240
    assert any("stopped at byte offset" in w for w in rep.warnings)
    assert len(read_mcap(tmp_path / "cut-safe.mcap")["/sbc/safe_cmd"]) == rep.steps


def test_cli_truncation_warned_once(tmp_path, replay_map):
    """The CLI says the log is damaged once (read_log's warning in the report and the copy's
    LogWarning are the same problem; today both are printed)."""
    log = tmp_path / "sim.mcap"
    simulate(log, laps=1)
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    res = CliRunner().invoke(app, ["replay", str(cut), "--map", str(replay_map), "-o", str(tmp_path / "o.mcap")])
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output
    assert " ".join(res.output.split()).count("stopped at byte offset") == 1, res.output


def test_cli_missing_topic(tmp_path, replay_map):
    x = GATE + NEAR_BAR
    log = write_log(tmp_path / "nogate.mcap", poses=[(T0, x, IDENTITY)], cmds=[(T0, PATTERN[0], "world")])
    err = _run_bad(tmp_path, replay_map, log, "/perception/gate")
    assert "topics present" in err and "/drone/pose" in err and "/policy/cmd" in err
    # renamed topics find nothing either, and say so
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(replay_map), "--pose-topic", "/odom"])
    assert res.exit_code != 0 and "/odom" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    # without a gate topic nothing is checked: an error, one line with the counts
    args = ["replay", str(log), "--map", str(replay_map), "--gate-topic", ""]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 3 and res.stderr.strip().splitlines() == [
        f"error: {log}: no command was checked against a gate: 0 of 1 commands (1 with no gate estimate); "
        "--allow-unchecked accepts a replay that checked nothing"
    ]
    # unless accepted: the log replays (no rows), and the report says it
    res = CliRunner().invoke(app, [*args, "--json", "--allow-unchecked"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)[0]
    assert rep["modified_steps"] == 0 and rep["checked_steps"] == 0
    assert rep["unchecked_steps"]["no_gate_estimate"] == 1 and "1 with no gate estimate" in rep["unchecked_error"]


def test_cli_no_commands(tmp_path, replay_map):
    x = GATE + NEAR_BAR
    times = [T0 + i * DT for i in range(5)]
    log = write_log(
        tmp_path / "nocmd.mcap",
        poses=[(t, x, IDENTITY) for t in times],
        cmds=[],
        gates=[(t, 0, GATE, IDENTITY, "world") for t in times],
    )
    _run_bad(tmp_path, replay_map, log, "velocity commands")


def test_cli_no_fresh_pose(tmp_path, replay_map):
    x = GATE + NEAR_BAR
    log = write_log(
        tmp_path / "late.mcap",
        poses=[(T0 + 100 * DT, x, IDENTITY)],
        cmds=[(T0, PATTERN[0], "world")],
        gates=[(T0, 0, GATE, IDENTITY, "world")],
    )
    _run_bad(tmp_path, replay_map, log, "no command has a drone pose")


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--max-age-s", "0"], "--max-age-s"),
        (["--body", "box:1"], "--body"),
        (["--cmd-frame", "camera_link"], "--cmd-frame"),
        (["--jobs", "0"], "--jobs"),
    ],
)
def test_cli_bad_options(tmp_path, replay_map, args, needle):
    log = bar_log(tmp_path / "bar.mcap", n=4)
    out = tmp_path / "o.mcap"
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(replay_map), "-o", str(out), *args])
    assert res.exit_code != 0
    err = res.stderr.strip()
    assert err.startswith("error:") and needle in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_gate_poses_kept_at_active_steps_only(tmp_path, replay_map):
    """Aligned keeps each gate's poses at its active steps; the dense views put them back in
    place (zero elsewhere), and a gate estimate that goes stale stops being active."""
    n = 30
    times = [T0 + i * DT for i in range(n)]
    gates = [(t, 0, GATE, (0.0, 0.0, 0.0, 1.0), "world") for t in times[:10]]  # then silent
    gates += [(t, 5, GATE + np.array([20.0, 0, 0]), (0.0, 0.0, 0.0, 1.0), "world") for t in times[5:]]
    log = write_log(
        tmp_path / "stale.mcap",
        poses=[(t, GATE + NEAR_BAR, (0.0, 0.0, 0.0, 1.0)) for t in times],
        cmds=[(t, (1.0, 0.0, 0.0), "world") for t in times],
        gates=gates,
    )
    al = align(read_log(log), max_age_s=0.25)
    act = al.gate_active
    assert act.shape == (n, 2)
    age_steps = int(0.25e9 // DT)
    assert act[: 10 + age_steps, 0].all() and not act[10 + age_steps + 1 :, 0].any()
    assert not act[:5, 1].any() and act[5:, 1].all()
    for j, (pos, quat) in enumerate(al.gate_world):
        assert len(pos) == len(quat) == act[:, j].sum()
        np.testing.assert_array_equal(al.gate_position_m[act[:, j], j], pos)
        np.testing.assert_array_equal(al.gate_quat_wxyz[act[:, j], j], quat)
        assert not al.gate_position_m[~act[:, j], j].any() and not al.gate_quat_wxyz[~act[:, j], j].any()
    poses = active_poses(al)
    assert [p.batch_shape for p in poses] == [(int(act[:, j].sum()),) for j in range(2)]
    rep = replay_log(log, replay_map)
    assert rep.per_gate["0"]["steps_in_view"] == int(act[:, 0].sum())
    assert rep.per_gate["5"]["steps_in_view"] == n - 5


def test_replay_is_deterministic(tmp_path, replay_map):
    """The same log replayed twice reports the same and writes the same output messages."""
    from mcap.reader import make_reader

    log = tmp_path / "log.mcap"
    simulate(log, laps=1, seed=3)
    reports = []
    for name in ("a.mcap", "b.mcap"):
        rep = asdict(replay_log(log, replay_map, out=tmp_path / name))
        rep.pop("output")
        reports.append(json.dumps(rep, sort_keys=True, default=float))
    assert reports[0] == reports[1]

    def messages(path):
        with open(path, "rb") as f:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]

    assert messages(tmp_path / "a.mcap") == messages(tmp_path / "b.mcap")
