"""The sample-log simulator: track geometry, pure model parts, the step API, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from sbc_cli.errors import InputError, OutputExistsError
from sbc_cli.frames import quaternion_xyzw_from_yaw
from sbc_cli.gate import GATE_DEPTH_M, GATE_OPENING_M, GATE_OUTER_M, gate_distance_m
from sbc_cli.logs import LogWriter, inspect_log, read_log
from sbc_cli.sim.simulator import (
    BASE_HEIGHT_M,
    N_GATES,
    NOMINAL_RADIUS_M,
    SimConfig,
    Simulator,
    Track,
    dynamics_step,
    fly,
    make_track,
    nominal_policy,
    perceive_gate,
    sample_perception_noise,
    simulate,
    to_gate_frame,
)

# --------------------------------------------------------------------------- track


@pytest.mark.parametrize("difficulty", [0.0, 0.5, 1.0, 1.5, 2.0])
@pytest.mark.parametrize("seed", range(5))
def test_track_geometry(difficulty, seed):
    track = make_track(difficulty, np.random.default_rng(seed))
    assert track.positions_m.shape == (8, 3) and track.yaws_rad.shape == (8,)
    assert 45.0 < track.length_m < 56.0
    # offsets from the nominal octagon: radial (lateral) and vertical
    lateral = np.hypot(track.positions_m[:, 0], track.positions_m[:, 1]) - NOMINAL_RADIUS_M
    vertical = track.positions_m[:, 2] - BASE_HEIGHT_M
    for offset in (lateral, vertical):
        step = np.abs(offset - np.roll(offset, 1))  # consecutive, wrap-around included
        assert step.max() <= difficulty + 1e-12
    # gates face along the track: the normal points from the previous gate to the next
    normal = np.stack([np.cos(track.yaws_rad), np.sin(track.yaws_rad)], axis=1)
    ahead = (np.roll(track.positions_m, -1, axis=0) - np.roll(track.positions_m, 1, axis=0))[:, :2]
    cos = np.sum(normal * ahead, axis=1) / np.linalg.norm(ahead, axis=1)
    np.testing.assert_allclose(cos, 1.0)
    # gates stay clear of the ground
    assert (track.positions_m[:, 2] - GATE_OUTER_M / 2).min() > 0.3


def test_difficulty_zero_is_a_regular_octagon():
    track = make_track(0.0, 0)
    np.testing.assert_allclose(track.length_m, 50.0)
    np.testing.assert_allclose(track.positions_m[:, 2], BASE_HEIGHT_M)
    chords = np.linalg.norm(np.roll(track.positions_m, -1, axis=0) - track.positions_m, axis=1)
    np.testing.assert_allclose(chords, 50.0 / 8)


def test_track_is_deterministic_and_validated():
    a, b, c = make_track(1.0, 7), make_track(1.0, 7), make_track(1.0, 8)
    np.testing.assert_array_equal(a.positions_m, b.positions_m)
    assert not np.array_equal(a.positions_m, c.positions_m)
    assert a.quats_xyzw.shape == (8, 4) and list(a.ids) == list(range(8))
    for bad in (-0.1, 2.5, float("nan")):
        with pytest.raises(InputError, match="difficulty"):
            make_track(bad, 0)


# --------------------------------------------------------------------------- pure parts


def test_gate_distance():
    o, i, t = GATE_OUTER_M / 2, GATE_OPENING_M / 2, GATE_DEPTH_M / 2
    points = np.array(
        [
            [0, 0, 0],  # centre of the opening
            [0, (o + i) / 2, 0],  # inside the left post
            [0, 0, -(o + i) / 2],  # inside the bottom bar
            [1.0, 0, 0],  # in front of the opening
            [1.0, o, o],  # in front of a corner
            [0, o + 0.5, 0],  # beside the gate
        ]
    )
    d = gate_distance_m(points)
    np.testing.assert_allclose(d, [i, 0, 0, np.hypot(1 - t, i), 1 - t, 0.5])
    assert gate_distance_m(points.reshape(2, 3, 3)).shape == (2, 3)


def test_to_gate_frame_and_perception_without_noise():
    track = make_track(1.0, 3)
    drone, yaw = np.array([1.0, -2.0, 2.0]), 0.7
    rel, rel_yaw = perceive_gate(track.positions_m, track.yaws_rad, drone, yaw)
    assert rel.shape == (8, 3) and rel_yaw.shape == (8,)
    # back to the world: rotate by the drone yaw and add its position
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1) + drone
    np.testing.assert_allclose(world, track.positions_m, atol=1e-12)
    np.testing.assert_allclose(np.cos(rel_yaw + yaw), np.cos(track.yaws_rad))
    local = to_gate_frame(track.positions_m[2] + [0.0, 0.0, 0.3], track.positions_m[2], track.yaws_rad[2])
    np.testing.assert_allclose(local, [0, 0, 0.3], atol=1e-12)


def test_perception_noise_is_bounded_in_the_gate_frame():
    rng = np.random.default_rng(0)
    bound, yaw_bound = np.array([0.25, 0.2, 0.15]), 8.0
    delta, dyaw = sample_perception_noise(rng, bound, yaw_bound, size=20000)
    assert delta.shape == (20000, 3) and dyaw.shape == (20000,)
    assert np.all(np.abs(delta) <= bound) and np.all(np.abs(dyaw) <= np.deg2rad(yaw_bound))
    assert np.all(np.abs(delta).max(axis=0) > 0.98 * bound)  # uniform: reaches the bounds
    gate, gate_yaw = np.array([5.0, 1.0, 2.0]), 0.4
    noisy, _ = perceive_gate(gate, gate_yaw, np.zeros(3), 0.0, delta, dyaw)
    err = to_gate_frame(noisy, gate, gate_yaw)  # the drone frame is the world here
    assert np.all(np.abs(err) <= bound + 1e-12)


def test_nominal_policy_and_dynamics():
    u = nominal_policy(np.array([[4.0, 0.0, 0.0], [0.0, 3.0, 0.0]]), np.array([0.0, np.pi / 2]), 4.0, 1.0)
    np.testing.assert_allclose(u, [[4, 0, 0], [0, 4, 0]], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 4.0)
    p, v = np.zeros(3), np.zeros(3)
    for _ in range(100):
        p, v = dynamics_step(p, v, [1.0, 0, 0], 0.05, 0.2)
    np.testing.assert_allclose(v, [1, 0, 0], atol=1e-9)
    assert 4.5 < p[0] < 5.0  # 5 s at ~1 m/s, minus the lag
    # zero time constant: the velocity is the command
    _, v = dynamics_step(p, np.zeros(3), [0, 2.0, 0], 0.05, 0.0)
    np.testing.assert_allclose(v, [0, 2, 0])


def test_yaw_quat():
    q = quaternion_xyzw_from_yaw(np.array([0.0, np.pi]))
    np.testing.assert_allclose(q, [[0, 0, 0, 1], [0, 0, 1, 0]], atol=1e-12)


# --------------------------------------------------------------------------- step API


def test_simulator_step_api_flies_the_laps():
    track = make_track(0.0, 0)
    sim = Simulator(track, SimConfig(laps=1), np.random.default_rng(0))
    passed = []
    while not sim.done:
        obs = sim.observe()
        assert obs.gate_id == sim.target and obs.position_m.shape == (3,)
        assert obs.quat_xyzw.shape == (4,)
        result = sim.step(nominal_policy(obs.position_m, obs.yaw_rad, 4.0, 1.0), "body")
        if result.passed_gate >= 0:
            passed.append(result.passed_gate)
    assert passed == list(range(N_GATES))
    assert sim.collisions == 0 and sim.gates_missed == 0
    assert result.done and 10.0 < sim.time_s < 20.0


def test_simulator_detects_collisions():
    # start in line with the left post of gate 0 and fly straight at it
    track = Track(
        np.array([[5.0, 0.0, 2.5]] * 8), np.zeros(8), np.array([2.0, (GATE_OUTER_M + GATE_OPENING_M) / 4, 2.5])
    )
    sim = Simulator(
        track,
        SimConfig(laps=1, start_distance_m=3.0, process_noise_mps=0.0, stop_on_collision=True),
        0,
    )
    collided = False
    for _ in range(100):
        result = sim.step([4.0, 0, 0], "world")
        collided |= result.collided
        if result.done:
            break
    assert collided and sim.collisions == 1 and sim.gates_missed == 1 and sim.done


def test_simulator_rejects_bad_commands():
    sim = Simulator(make_track(0.0, 0), SimConfig(), 0)
    with pytest.raises(InputError):
        sim.step([np.nan, 0, 0])
    with pytest.raises(InputError):
        sim.step([1, 0, 0], frame="camera")
    with pytest.raises(InputError):
        SimConfig(rate_hz=0.1)
    with pytest.raises(InputError):
        SimConfig(laps=0)


def test_closed_loop_is_deterministic_under_the_seed():
    def run(seed):
        track = make_track(1.5, seed)
        sim = Simulator(track, SimConfig(laps=1), seed)
        out = []
        while not sim.done:
            obs = sim.observe()
            sim.step(nominal_policy(obs.position_m, obs.yaw_rad, 4.0, 1.0))
            out.append(sim.state.position_m)
        return np.array(out)

    np.testing.assert_array_equal(run(4), run(4))
    assert not np.array_equal(run(4)[:50], run(5)[:50])


def test_fly_logs_the_command_flown_and_stops_when_asked(tmp_path):
    """fly(): a safe_command replaces the policy's command (logged as a world-frame safe
    command beside it) and after_step can end the flight early."""
    track = make_track(0.5, 1)
    sim = Simulator(track, SimConfig(laps=1, process_noise_mps=0.0), 1)
    flown, positions = [], []

    def safe_command(state, obs, u_world):
        flown.append(0.5 * u_world)
        return flown[-1]

    def after_step(result):
        positions.append(result.state.position_m)
        return len(positions) == 12

    with LogWriter(tmp_path / "f.mcap") as log:
        assert fly(sim, log, safe_command, after_step) == 12
    flight = read_log(tmp_path / "f.mcap")
    assert len(flight.cmd_time_ns) == 12 and len(flight.pose_time_ns) == 13 and flight.has_truth
    np.testing.assert_array_equal(flight.pose_position_m[1:], positions)
    # the drone flew the safe command: half the policy's, rotated to the world by the logged yaw
    yaw = 2 * np.arctan2(flight.pose_quat_xyzw[:-1, 2], flight.pose_quat_xyzw[:-1, 3])
    c, s = np.cos(yaw), np.sin(yaw)
    u = flight.cmd_velocity_mps
    world = np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]], axis=1)
    np.testing.assert_allclose(np.array(flown), 0.5 * world, atol=1e-12)
    from mcap.reader import make_reader

    with open(tmp_path / "f.mcap", "rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages()]
    assert topics.count("/sbc/safe_cmd") == 12


# --------------------------------------------------------------------------- simulate()


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_simulate_default_log(tmp_path):
    path = tmp_path / "log.mcap"
    summary = simulate(path)
    assert summary.size_bytes == path.stat().st_size < 1_000_000
    assert summary.gates_passed + summary.gates_missed == 3 * N_GATES
    assert summary.laps == 3 and summary.encoding == "json" and summary.seed == 0
    log = read_log(path)
    assert log.warnings == () and log.has_truth
    assert len(log.pose_time_ns) == summary.steps + 1 and len(log.cmd_time_ns) == summary.steps
    assert log.cmd_frame == "body" and log.gate_frame == "drone"
    np.testing.assert_array_equal(np.diff(log.pose_time_ns), 50_000_000)
    np.testing.assert_array_equal(log.gate_translation_bound_m, np.tile([0.25, 0.25, 0.15], (summary.steps, 1)))
    np.testing.assert_array_equal(log.gate_yaw_bound_deg, 8.0)
    track = make_track(1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(log.truth_position_m, track.positions_m)
    meta = inspect_log(path)["metadata"]["sbc.simulation"]
    assert meta["seed"] == "0" and "stand-in" in meta["policy"]


def test_logged_estimates_are_within_their_bounds(tmp_path):
    path = tmp_path / "log.mcap"
    simulate(path, laps=1, seed=3)
    log = read_log(path)
    # the estimate at step k is relative to the pose at step k
    pose_yaw = 2 * np.arctan2(log.pose_quat_xyzw[:-1, 2], log.pose_quat_xyzw[:-1, 3])
    c, s = np.cos(pose_yaw), np.sin(pose_yaw)
    rel = log.gate_position_m
    world = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    world += log.pose_position_m[:-1]
    true_pos = log.truth_position_m[log.gate_id]
    true_yaw = 2 * np.arctan2(log.truth_quat_xyzw[log.gate_id, 2], log.truth_quat_xyzw[log.gate_id, 3])
    err = to_gate_frame(world, true_pos, true_yaw)
    assert np.all(np.abs(err) <= log.gate_translation_bound_m + 1e-9)
    est_yaw = 2 * np.arctan2(log.gate_quat_xyzw[:, 2], log.gate_quat_xyzw[:, 3]) + pose_yaw
    yaw_err = np.rad2deg(np.abs((est_yaw - true_yaw + np.pi) % (2 * np.pi) - np.pi))
    assert np.all(yaw_err <= log.gate_yaw_bound_deg + 1e-9)
    assert np.abs(err).max() > 0.1  # the noise is really there


def test_simulate_is_deterministic(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    simulate(a, laps=1, seed=11)
    simulate(b, laps=1, seed=11)
    simulate(c, laps=1, seed=12)
    assert _digest(a) == _digest(b) != _digest(c)


def test_simulate_ros2(tmp_path):
    path = tmp_path / "log.mcap"
    summary = simulate(path, encoding="ros2", laps=1, seed=2, difficulty_m=1.5)
    log = read_log(path)
    assert log.encoding == "ros2" and summary.size_bytes < 1_000_000
    np.testing.assert_array_equal(log.gate_translation_bound_m[0], [0.25, 0.25, 0.15])
    json_path = tmp_path / "log_json.mcap"
    simulate(json_path, encoding="json", laps=1, seed=2, difficulty_m=1.5)
    same = read_log(json_path)
    np.testing.assert_array_equal(log.pose_position_m, same.pose_position_m)
    np.testing.assert_array_equal(log.cmd_velocity_mps, same.cmd_velocity_mps)
    np.testing.assert_array_equal(log.truth_position_m, same.truth_position_m)


def test_simulate_options_are_checked(tmp_path):
    path = tmp_path / "log.mcap"
    simulate(path, laps=1)
    with pytest.raises(OutputExistsError):
        simulate(path, laps=1)
    simulate(path, laps=1, force=True, rate_hz=10)
    assert len(read_log(path).cmd_time_ns) < 300
    for kwargs in (
        {"encoding": "csv"},
        {"seed": -1},
        {"laps": 0},
        {"difficulty_m": 3.0},
        {"rate_hz": 0},
    ):
        with pytest.raises(InputError):
            simulate(tmp_path / "x.mcap", **kwargs)
    assert not (tmp_path / "x.mcap").exists()
