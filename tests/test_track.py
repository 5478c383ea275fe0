"""Track files: sbc's own format (TOML, YAML), lsy_drone_racing's level files as published, errors, and
a replay with a track and two maps (gate + pole) checked against closed-form distances.

The lsy fixture copies the structure of lsy_drone_racing's ``config/level2.toml`` (every section a
real level file has, gates, obstacles, randomizations); its expected poses come from scipy's
``Rotation.from_euler("xyz", rpy)``, what lsy itself calls (``envs/utils.py``, ``load_track``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import InputError
from sbc_cli.filter.barrier import FilterConfig, SafetyFilter
from sbc_cli.frames import GatePose, gate_from_world_points
from sbc_cli.gate import gate_distance_m
from sbc_cli.logs import LogTopics, LogWarning, LogWriter
from sbc_cli.logs import read_log as _read_log
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap
from sbc_cli.replay import active_poses, align, flight_with_track, read_track, replay_log
from sbc_cli.replay.track import MAX_TRACK_BYTES, MAX_TRACK_OBJECTS

ROOT = Path(__file__).resolve().parents[1]

# -------------------------------------------------------------------- an lsy level, as published

LSY_GATES = [  # pos, rpy of level2.toml
    ([0.5, 0.25, 0.7], [0.0, 0.0, -0.78]),
    ([1.05, 0.75, 1.2], [0.0, 0.0, 2.35]),
    ([-1.0, -0.25, 0.7], [0.0, 0.0, 3.14]),
    ([0.0, -0.75, 1.2], [0.0, 0.0, 0.0]),
]
LSY_OBSTACLES = [[0.0, 0.75, 1.55], [1.0, 0.25, 1.55], [-1.5, -0.25, 1.55], [-0.5, -0.75, 1.55]]


def lsy_level(
    path: Path, *, randomize=False, gate_pos=("uniform", [-0.15, -0.15, -0.1], [0.15, 0.15, 0.1]), extra=""
) -> Path:
    """A level file in lsy_drone_racing's published layout (config/level2.toml's sections)."""
    gates = "\n".join(f"[[env.track.gates]]\npos = {p}\nrpy = {r}" for p, r in LSY_GATES)
    obstacles = "\n".join(f"[[env.track.obstacles]]\npos = {p}" for p in LSY_OBSTACLES)
    fn, lo, hi = gate_pos
    path.write_text(
        f"""# Level 2
[controller]
file = "trajectory_controller.py"

[deploy]
check_race_track = true
check_drone_start_pos = true
real_track_objects = true

[[deploy.drones]]
id = 10
channel = 100
drone = "cf21B_500"

[sim]
dynamics = "first_principles"
drone = "cf21B_500"
freq = 500
attitude_freq = 500
render = false
camera = -1
[[sim.cam_config]]
distance = 5.0
azimuth = 180.0
elevation = -25.0
lookat = [0.0, 0.0, 0.0]

[env]
id = "DroneRacing-v0"
seed = -1
freq = 50
sensor_range = 0.7
control_mode = "attitude"

[env.track]
randomize = {str(randomize).lower()}
gate_order = [1, 2, 3, 4, 2]

{gates}

{obstacles}

[[env.track.drones]]
pos = [-1.5, 0.75, 0.01]
rpy = [0.0, 0.0, 0.0]
vel = [0, 0, 0]
ang_vel = [0, 0, 0]

[env.track.safety_limits]
pos_limit_low = [-2.5, -1.5, -1e-3]
pos_limit_high = [2.5, 1.5, 2.0]

[env.disturbances.action]
fn = "normal"
scale = 0.001

[env.randomizations.drone_pos]
fn = "uniform"
[env.randomizations.drone_pos.kwargs]
minval = [-0.1, -0.1, 0.0]
maxval = [0.1, 0.1, 0.02]

[env.randomizations.gate_pos]
fn = "{fn}"
[env.randomizations.gate_pos.kwargs]
minval = {lo}
maxval = {hi}

[env.randomizations.gate_rpy]
fn = "uniform"
[env.randomizations.gate_rpy.kwargs]
minval = [-0.05, -0.1, -0.2]
maxval = [0.05, 0.1, 0.2]

[env.randomizations.obstacle_pos]
fn = "uniform"
[env.randomizations.obstacle_pos.kwargs]
minval = [-0.15, -0.15, -0.05]
maxval = [0.15, 0.15, 0.05]
{extra}"""
    )
    return path


def test_lsy_level_as_published(tmp_path):
    track = read_track(lsy_level(tmp_path / "level2.toml"))
    assert track.source == "lsy_drone_racing"
    gates = [o for o in track.objects if o.kind == "gate"]
    poles = [o for o in track.objects if o.kind == "object"]
    assert [g.id for g in gates] == [0, 1, 2, 3] and [p.id for p in poles] == [100, 101, 102, 103]
    for g, (pos, rpy) in zip(gates, LSY_GATES, strict=True):
        np.testing.assert_array_equal(g.position_m, pos)
        q = Rotation.from_euler("xyz", rpy).as_quat()  # xyzw, lsy's own call
        assert abs(abs(np.dot(g.quat_xyzw, q)) - 1.0) < 1e-12
        assert g.map == ""
        # the world-axis half-widths (0.15, 0.15, 0.1) along the gate's axes: |R|^T h
        R = Rotation.from_euler("xyz", rpy).as_matrix()
        np.testing.assert_allclose(g.translation_bound_m, np.abs(R).T @ [0.15, 0.15, 0.1], atol=1e-12)
        np.testing.assert_allclose(g.rpy_bound_deg, np.degrees([0.05, 0.1, 0.2]), atol=1e-12)
    yaw0 = -0.78  # gate 0 by hand: |cos| + |sin| of the yaw along x and y
    np.testing.assert_allclose(
        gates[0].translation_bound_m[:2], [0.15 * (abs(math.cos(yaw0)) + abs(math.sin(yaw0)))] * 2
    )
    for p, pos in zip(poles, LSY_OBSTACLES, strict=True):  # poles from the ground to pos: centred at half height
        np.testing.assert_array_equal(p.position_m, [pos[0], pos[1], pos[2] / 2])
        np.testing.assert_array_equal(p.quat_xyzw, [0, 0, 0, 1])
        assert p.map == "pole"
        np.testing.assert_allclose(p.translation_bound_m, [0.15, 0.15, 0.05])
    assert track.map_names == ("", "pole")
    assert any("roll/pitch" in w for w in track.warnings)


def test_lsy_gate_frame_is_sbc_gate_frame(tmp_path):
    """lsy's gate_passed crosses a gate along its frame's +x: a point 1 m along the yawed gate's
    normal is at +x in sbc's gate frame, on the opening's axis."""
    track = read_track(lsy_level(tmp_path / "level2.toml"))
    g = track.objects[0]
    yaw = LSY_GATES[0][1][2]
    ahead = g.position_m + np.array([math.cos(yaw), math.sin(yaw), 0.0])
    pose = GatePose(g.position_m, g.quat_xyzw[[3, 0, 1, 2]])
    np.testing.assert_allclose(gate_from_world_points(ahead, pose), [1.0, 0.0, 0.0], atol=1e-12)


def test_lsy_randomization_semantics(tmp_path):
    # an asymmetric box: half-width max(|lo|, |hi|)
    track = read_track(lsy_level(tmp_path / "a.toml", gate_pos=("uniform", [-0.1, -0.3, 0.0], [0.2, 0.1, 0.05])))
    g = track.objects[3]  # yaw 0: gate axes are world axes
    np.testing.assert_allclose(g.translation_bound_m, [0.2, 0.3, 0.05])
    # an unbounded distribution: unknown bounds, said so
    track = read_track(lsy_level(tmp_path / "n.toml", gate_pos=("normal", [0, 0, 0], [0, 0, 0])))
    assert np.isnan(track.objects[0].translation_bound_m).all()
    assert any("gate_pos" in w and "unknown" in w for w in track.warnings)
    # no randomization section: lsy does not move the gates
    text = (tmp_path / "a.toml").read_text().split("[env.randomizations.gate_pos]")[0]
    (tmp_path / "none.toml").write_text(text)
    assert (read_track(tmp_path / "none.toml").objects[0].translation_bound_m == 0).all()
    # scale and offset (lsy's rng_spec2fn: f * scale + offset)
    level = lsy_level(tmp_path / "s.toml").read_text()
    level = level.replace(
        '[env.randomizations.gate_pos]\nfn = "uniform"',
        '[env.randomizations.gate_pos]\nfn = "uniform"\nscale = 2.0\noffset = [0.1, 0.0, 0.0]',
    )
    g = read_track(write(tmp_path, level, "s2.toml")).objects[3]
    np.testing.assert_allclose(g.translation_bound_m, [0.4, 0.3, 0.2])


def test_lsy_random_layout_is_refused(tmp_path):
    with pytest.raises(InputError, match=r"level3.toml: 'env.track.randomize' is true"):
        read_track(lsy_level(tmp_path / "level3.toml", randomize=True))


# ------------------------------------------------------------------------------- sbc's format

SBC_TOML = """
version = 1
name = "two gates and a pole"

[[gates]]
id = 0
position_m = [4.0, 0.0, 1.5]
yaw_deg = 90.0
bounds = { translation_m = [0.2, 0.2, 0.1], yaw_deg = 5.0 }

[[gates]]
id = 1
position_m = [8.0, 2.0, 1.5]
rpy_rad = [0.0, 0.1, 1.0]
map = "gate"

[[gates]]
id = 2
position_m = [0.0, 5.0, 2.0]
quat_xyzw = [0.0, 0.0, 2.0, 0.0]

[[objects]]
id = 100
position_m = [6.0, 1.0, 1.0]
map = "pole"
bounds = { translation_m = 0.05 }
"""

SBC_YAML = """
version: 1
name: two gates and a pole
gates:
  - {id: 0, position_m: [4.0, 0.0, 1.5], yaw_deg: 90.0, bounds: {translation_m: [0.2, 0.2, 0.1], yaw_deg: 5.0}}
  - {id: 1, position_m: [8.0, 2.0, 1.5], rpy_rad: [0.0, 0.1, 1.0], map: gate}
  - {id: 2, position_m: [0.0, 5.0, 2.0], quat_xyzw: [0.0, 0.0, 2.0, 0.0]}
objects:
  - {id: 100, position_m: [6.0, 1.0, 1.0], map: pole, bounds: {translation_m: 0.05}}
"""


def test_sbc_toml_and_yaml_read_the_same(tmp_path):
    (tmp_path / "t.toml").write_text(SBC_TOML)
    (tmp_path / "t.yaml").write_text(SBC_YAML)
    a, b = read_track(tmp_path / "t.toml"), read_track(tmp_path / "t.yaml")
    assert a.source == b.source == "sbc"
    for x, y in zip(a.objects, b.objects, strict=True):
        assert x.id == y.id and x.kind == y.kind and x.map == y.map
        for f in ("position_m", "quat_xyzw", "translation_bound_m", "rpy_bound_deg"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    g0, g1, g2, pole = a.objects
    np.testing.assert_allclose(g0.quat_xyzw, [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-15)
    np.testing.assert_allclose(g0.translation_bound_m, [0.2, 0.2, 0.1])
    assert g0.rpy_bound_deg[2] == 5.0 and np.isnan(g0.rpy_bound_deg[:2]).all()
    q1 = Rotation.from_euler("xyz", [0.0, 0.1, 1.0]).as_quat()  # fixed-axis roll, pitch, yaw
    assert abs(abs(np.dot(g1.quat_xyzw, q1)) - 1) < 1e-12
    np.testing.assert_array_equal(g2.quat_xyzw, [0, 0, 1, 0])  # normalised
    assert np.isnan(g1.translation_bound_m).all()  # no bounds: unknown
    assert (pole.kind, pole.map) == ("object", "pole")
    np.testing.assert_array_equal(pole.translation_bound_m, [0.05] * 3)
    assert a.map_names == ("", "gate", "pole")


def test_sample_track_file_reads():
    track = read_track(ROOT / "samples" / "track.toml")
    assert track.source == "sbc" and len(track.objects) >= 2
    assert "pole" in track.map_names


def write(tmp_path, text, name="t.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, message",
    [
        ("[[gates]]\nid = 0\nposition_m = [0, 0, 0]\n", "'gates[0]': give exactly one of yaw_deg, rpy_rad, quat_xyzw"),
        (
            "[[gates]]\nid = 0\nposition_m = [0, 0, 0]\nyaw_deg = 0\nrpy_rad = [0, 0, 0]\n",
            "got yaw_deg, rpy_rad",
        ),
        ("[[gates]]\nid = 0\nposition_m = [0, 0]\nyaw_deg = 0\n", "'gates[0].position_m': expected 3 numbers"),
        ("[[gates]]\nid = 0\nposition_m = [0, 0, nan]\nyaw_deg = 0\n", "'gates[0].position_m': expected a finite"),
        ("[[gates]]\nid = -1\nposition_m = [0, 0, 0]\nyaw_deg = 0\n", "'gates[0].id': expected an integer"),
        ("[[gates]]\nposition_m = [0, 0, 0]\nyaw_deg = 0\n", "'gates[0]': no 'id'"),
        ("[[gates]]\nid = 0\nposition_m = [0, 0, 0]\nyaw = 0\n", "'gates[0].yaw': unknown key"),
        ("[[gates]]\nid = 0\nposition_m = [0, 0, 0]\nquat_xyzw = [0, 0, 0, 0]\n", "'gates[0].quat_xyzw': zero"),
        ("[[objects]]\nid = 0\nposition_m = [0, 0, 0]\n", "'objects[0].map': an object names its map"),
        ("[[objects]]\nid = 0\nposition_m = [0, 0, 0]\nmap = 'a=b'\n", "'objects[0].map': a map name"),
        (
            "[[gates]]\nid = 0\nposition_m = [0, 0, 0]\nyaw_deg = 0\nbounds = { yaw_deg = -1 }\n",
            "'gates[0].bounds.yaw_deg': expected a finite number >= 0",
        ),
        (
            "[[gates]]\nid = 3\nposition_m = [0, 0, 0]\nyaw_deg = 0\n"
            "[[objects]]\nid = 3\nposition_m = [0, 0, 0]\nmap = 'p'\n",
            "id 3 is given twice",
        ),
        ("version = 2\n[[gates]]\n", "'version': this sbc reads track format version 1"),
        ("gate = 1\n", "no '[[gates]]'"),
        ("[[gates]\n", "not valid TOML"),
        ("[[gates]]\nid = 0\nposition_m = [0, 0, 0]\nyaw_deg = 0\ncolour = 'red'\n", "'gates[0].colour'"),
    ],
)
def test_errors_name_the_file_and_the_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(InputError, match=re.escape(message)) as e:
        read_track(path)
    assert str(e.value).startswith(f"{path}: ") and "\n" not in str(e.value)


def test_lsy_errors(tmp_path):
    bad = lsy_level(tmp_path / "l.toml").read_text().replace("pos = [0.5 , 0.25, 0.7]", "pos = [0.5, 0.25]")
    bad = bad.replace("pos = [0.5, 0.25, 0.7]", "pos = [0.5, 0.25]")
    with pytest.raises(InputError, match=r"'env.track.gates\[0\].pos': expected 3 numbers"):
        read_track(write(tmp_path, bad, "bad.toml"))
    low = lsy_level(tmp_path / "l.toml").read_text().replace("pos = [0.0, 0.75, 1.55]", "pos = [0.0, 0.75, 0.0]")
    with pytest.raises(InputError, match=r"'env.track.obstacles\[0\].pos': the pole's top must be above"):
        read_track(write(tmp_path, low, "low.toml"))


def test_sizes_are_bounded(tmp_path):
    big = write(tmp_path, "#" * (MAX_TRACK_BYTES + 1))
    with pytest.raises(InputError, match="larger than the"):
        read_track(big)
    many = "".join(f"[[gates]]\nid = {i}\nposition_m = [0, 0, 0]\nyaw_deg = 0\n" for i in range(MAX_TRACK_OBJECTS + 1))
    with pytest.raises(InputError, match=f"{MAX_TRACK_OBJECTS + 1} gates and objects"):
        read_track(write(tmp_path, many))
    with pytest.raises(InputError, match="unknown file type '.json'"):
        read_track(write(tmp_path, "{}", "t.json"))
    with pytest.raises(InputError, match="cannot read"):
        read_track(tmp_path / "missing.toml")
    with pytest.raises(InputError, match="not valid YAML"):
        read_track(write(tmp_path, "gates: [1, 2", "t.yaml"))
    for name, text in [("deep.toml", "a = " + "[" * 100_000 + "]" * 100_000), ("deep.yaml", "[" * 100_000)]:
        with pytest.raises(InputError, match="nested too deeply"):
            read_track(write(tmp_path, text, name))
    with pytest.raises(InputError, match="not valid TOML"):
        read_track(write(tmp_path, b"\xff\xfe".decode("latin-1"), "bin.toml"))


# ---------------------------------------------------------------------- a log with a track

T0 = 1_700_000_000 * 10**9
DT = 50_000_000


def read_log(path):
    """The log's poses, commands and gate estimates if it has any (a track gives the gates)."""
    try:
        return _read_log(path)
    except Exception:  # noqa: BLE001 - no gate topic
        return _read_log(path, LogTopics(gate=None))


def plain_log(path, positions, u=(1.0, 0.0, 0.0), gates=()):
    """Poses and world-frame commands only (gates: (time, id, pos, quat_xyzw) estimates in the world)."""
    with LogWriter(path, "json", force=True) as w:
        events = [(T0 + i * DT, 0, p) for i, p in enumerate(positions)]
        events += [(t, 1, (gid, p, q)) for t, gid, p, q in gates]
        events += [(T0 + i * DT, 2, None) for i in range(len(positions))]
        for t, kind, e in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 0:
                w.write_pose(t, e, [0.0, 0.0, 0.0, 1.0])
            elif kind == 1:
                w.write_gate_estimate(t, e[0], e[1], e[2], "world", translation_bound_m=(0.1,) * 3, yaw_bound_deg=2.0)
            else:
                w.write_command(t, u, "world")
    return Path(path)


def test_fixed_gates_in_view_at_every_step_without_copies(tmp_path):
    (tmp_path / "t.toml").write_text(SBC_TOML)
    log = plain_log(tmp_path / "log.mcap", [[0.0, 0.0, 1.0]] * 30)
    flight = flight_with_track(read_log(log), read_track(tmp_path / "t.toml"))
    np.testing.assert_array_equal(flight.fixed_gate_id, [0, 1, 2, 100])
    assert flight.gate_map == {0: "", 1: "gate", 2: "", 100: "pole"}
    np.testing.assert_array_equal(flight.truth_gate_id, [0, 1, 2])  # the gates, not the pole
    al = align(flight)
    assert al.gate_active.all() and al.gate_map == ("", "gate", "", "pole")
    for pos, quat in al.gate_world:  # one pose per fixed gate, not one per step
        assert pos.shape == (3,) and quat.shape == (4,) and not pos.flags.writeable
    assert all(p.batch_shape == () for p in active_poses(al))


def test_estimate_wins_where_fresh_the_track_elsewhere(tmp_path):
    (tmp_path / "t.toml").write_text(SBC_TOML)
    est = np.array([4.1, 0.05, 1.5])
    q = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    gates = [(T0 + i * DT, 0, est, q) for i in range(10)]  # gate 0 estimated for the first 10 steps only
    log = plain_log(tmp_path / "log.mcap", [[0.0, 0.0, 1.0]] * 30, gates=gates)
    al = align(flight_with_track(read_log(log), read_track(tmp_path / "t.toml")), max_age_s=0.12)
    j = list(al.gate_ids).index(0)
    assert al.gate_active[:, j].all()
    pos = al.gate_position_m[:, j]
    np.testing.assert_array_equal(pos[:12], np.tile(est, (12, 1)))  # fresh up to 0.12 s after the last
    np.testing.assert_array_equal(pos[12:], np.tile([4.0, 0.0, 1.5], (18, 1)))


# ------------------------------------------------- the replay: closed-form distances, two maps

POLE_RADIUS_M, POLE_HEIGHT_M = 0.015, 1.55  # lsy's obstacles: 0.03 m across, ground to 1.55 m


def pole_distance_m(points, centre):
    """Distance from points (n, 3) to the vertical cylinder of POLE_RADIUS_M, POLE_HEIGHT_M at centre (0 inside)."""
    p = np.asarray(points) - centre
    radial = np.hypot(p[:, 0], p[:, 1]) - POLE_RADIUS_M
    axial = np.abs(p[:, 2]) - POLE_HEIGHT_M / 2
    return np.hypot(np.maximum(radial, 0), np.maximum(axial, 0))


@pytest.fixture(scope="module")
def two_maps(tmp_path_factory):
    d = tmp_path_factory.mktemp("track-maps")
    gate = build_map(d / "gate.h5", resolution_m=0.1).path
    pole = build_map(
        d / "pole.h5", pole=(POLE_RADIUS_M, POLE_HEIGHT_M), resolution_m=0.04, bounds_m=(-1, 1, -1, 1, -1.2, 1.2)
    ).path
    return gate, pole


def test_replay_with_lsy_track_and_two_maps_gives_closed_form_distances(tmp_path, two_maps):
    gate_path, pole_path = two_maps
    level = lsy_level(tmp_path / "level2.toml")
    g0_pos, g0_rpy = np.array(LSY_GATES[0][0]), LSY_GATES[0][1]
    pole0 = np.array([LSY_OBSTACLES[0][0], LSY_OBSTACLES[0][1], LSY_OBSTACLES[0][2] / 2])
    # a path from in front of gate 0 towards pole 0, inside both maps' boxes
    s = np.linspace(0, 1, 60)[:, None]
    positions = (1 - s) * (g0_pos + [-0.6, 0.4, 0.3]) + s * (pole0 + [0.3, -0.2, 0.4])
    log = plain_log(tmp_path / "log.mcap", positions, u=(0.5, 0.0, 0.0))
    track = read_track(level)
    flight = flight_with_track(read_log(log), track)
    al = align(flight)
    gate, pole = DistanceMap.load(gate_path), DistanceMap.load(pole_path)
    filt = SafetyFilter({"": gate, "pole": pole}, FilterConfig())
    r = filt.filter(al.position_m, al.u_nominal_world, active_poses(al), active=al.gate_active, maps=al.gate_map)
    ids = list(al.gate_ids)
    R0 = Rotation.from_euler("xyz", g0_rpy)
    d_gate = gate_distance_m(R0.apply(positions - g0_pos, inverse=True))  # the standard gate, closed form
    d_pole = pole_distance_m(positions, pole0)
    for j, closed, res in [(ids.index(0), d_gate, 0.1), (ids.index(100), d_pole, 0.04)]:
        slack = math.sqrt(3) * res + 1e-5  # the certified bound: below the truth by at most a cell diagonal
        got = r.d[:, j]
        assert (got <= closed + 1e-6).all(), "a certified distance above the true one"
        assert (got >= closed - slack).all()
    # a frame error shows: gate 0 turned by 90 degrees would be far off the closed form
    wrong = gate_distance_m(
        Rotation.from_euler("xyz", [0, 0, g0_rpy[2] + math.pi / 2]).apply(positions - g0_pos, inverse=True)
    )
    assert np.abs(wrong - d_gate).max() > 0.5
    # the replay command reports the same: per object the smallest distance in view
    report = tmp_path / "report.json"
    with pytest.warns(LogWarning, match="level2.toml: gate roll/pitch bounds"):
        rep = replay_log(log, {"": gate_path, "pole": pole_path}, report_path=report, track=level, closed_loop=True)
    per = json.loads(report.read_text())["per_gate"]
    assert set(per) == {str(i) for i in [0, 1, 2, 3, 100, 101, 102, 103]}
    for gid, closed, res in [("0", d_gate, 0.1), ("100", d_pole, 0.04)]:
        got = per[gid]["min_distance_m"]
        assert closed.min() - math.sqrt(3) * res - 1e-5 <= got <= closed.min() + 1e-6
        assert per[gid]["steps_in_view"] == len(positions)
    assert rep.map == f"{gate_path}, pole={pole_path}"
    assert np.isfinite(rep.closed_loop["final_position_m"]).all()  # the closed loop filters with both maps too


def test_replay_refuses_a_map_the_track_names_but_is_not_given(tmp_path, two_maps):
    gate_path, _ = two_maps
    level = lsy_level(tmp_path / "level2.toml")
    log = plain_log(tmp_path / "log.mcap", [[0.0, 0.0, 1.0]] * 5)
    with pytest.raises(
        InputError, match=r"the map 'pole' is used \(object 103\) but not given: map_path has no 'pole'"
    ) as e:
        replay_log(log, gate_path, track=level)
    assert e.value.parameter == "map_path"
    # the CLI: one line, non-zero, naming the map; --track and --map NAME once each
    runner = CliRunner()
    out = runner.invoke(app, ["replay", str(log), "--map", str(gate_path), "--track", str(level)])
    assert out.exit_code != 0 and "--map has no 'pole'" in out.output and "Traceback" not in out.output
    out = runner.invoke(app, ["replay", str(log), "--track", str(level), "--track", str(level)])
    assert out.exit_code != 0 and "--track was given 2 times" in out.output
    out = runner.invoke(app, ["replay", str(log), "--map", "pole=a.h5", "--map", "pole=b.h5"])
    assert out.exit_code != 0 and "--map pole=... is given twice" in out.output


def test_cli_replay_with_track_and_named_maps(tmp_path, two_maps):
    gate_path, pole_path = two_maps
    level = lsy_level(tmp_path / "level2.toml")
    log = plain_log(tmp_path / "log.mcap", [[0.0, 0.75, 0.5 + 0.01 * i] for i in range(20)], u=(0.0, 0.0, 0.0))
    runner = CliRunner()
    args = ["replay", str(log), "--map", str(gate_path), "--map", f"pole={pole_path}", "--track", str(level)]
    out = runner.invoke(app, args + ["--json"])
    assert out.exit_code == 0, out.output
    rep = json.loads(out.stdout)
    rep = rep[0] if isinstance(rep, list) else rep
    assert rep["per_gate"]["100"]["steps_in_view"] == 20
    # the drone stands 0 m beside pole 0's axis: inside it, every step in collision
    assert rep["collision_status_steps"] == 20


# ------------------------------------------------------------------- never an internal error

_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(allow_nan=True), st.text(max_size=5)
)
_value = st.recursive(_leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4))
_keys = st.sampled_from(
    ["id", "position_m", "yaw_deg", "rpy_rad", "quat_xyzw", "map", "bounds", "translation_m", "pos", "rpy", "x"]
)
_entry = st.dictionaries(_keys, _value, max_size=6)
_sbc = st.fixed_dictionaries(
    {}, optional={"gates": st.lists(_entry, max_size=3), "objects": st.lists(_entry, max_size=3)}
)
_lsy = st.fixed_dictionaries(
    {
        "env": st.fixed_dictionaries(
            {
                "track": st.dictionaries(
                    st.sampled_from(["gates", "obstacles", "randomize"]),
                    _value | st.lists(_entry, max_size=3),
                    max_size=3,
                )
            },
            optional={
                "randomizations": st.dictionaries(
                    st.sampled_from(["gate_pos", "gate_rpy", "obstacle_pos"]),
                    st.dictionaries(
                        st.sampled_from(["fn", "kwargs", "scale", "offset"]), _value | st.just("uniform"), max_size=4
                    ),
                    max_size=3,
                )
            },
        )
    }
)


@settings(max_examples=100, deadline=None)
@given(st.one_of(_sbc, _lsy))
def test_any_structure_reads_or_is_a_one_line_input_error(tmp_path_factory, data):
    import yaml

    path = tmp_path_factory.mktemp("fuzz") / "t.yaml"
    path.write_text(yaml.safe_dump(data))
    try:
        track = read_track(path)
    except InputError as e:
        assert "\n" not in str(e)
        return
    for o in track.objects:
        assert np.isfinite(o.position_m).all() and abs(np.linalg.norm(o.quat_xyzw) - 1) < 1e-9
