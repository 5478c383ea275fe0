"""Hard tracks' geometry and both nominal policies flying an easy track without the filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sbc_cli.errors import InputError
from sbc_cli.gate import GATE_OPENING_M, GATE_OUTER_M
from sbc_cli.sim.policies import CORNER_MARGIN_M, corner_policy, pursuit_policy
from sbc_cli.sim.simulator import SimConfig, Simulator, body_to_world, to_gate_frame
from sbc_cli.sim.tracks import DENSE_SPACING_M, POLE_START_M, dense_track, pole_track, sharp_track, track_for


def _chords(track):
    return np.linalg.norm(np.roll(track.positions_m, -1, axis=0) - track.positions_m, axis=1)


def _turns_deg(track):
    seg = np.roll(track.positions_m, -1, axis=0) - track.positions_m
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    return np.degrees(np.abs((np.diff(np.concatenate([heading, heading[:1]])) + np.pi) % (2 * np.pi) - np.pi))


def test_sharp_track_turns_90_degrees_between_close_gates():
    t = sharp_track(0.0, 0)
    c = _chords(t)
    np.testing.assert_allclose(c[2:4], math.sqrt(8), rtol=1e-12)  # 9,0 -> 11,2 -> 9,4
    # the course turns by 90 degrees over the two short chords, each a 45-degree turn at a gate
    assert _turns_deg(t)[2] == pytest.approx(90.0) and _turns_deg(t)[1] == pytest.approx(45.0)
    assert t.kind == "sharp"
    # the start: on gate 0's normal, half-way back to the last gate (3 m back would be beside it)
    local = to_gate_frame(t.start_m, t.positions_m[0], t.yaws_rad[0])
    np.testing.assert_allclose(local, [-c[-1] / 2, 0.0, 0.0], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_dense_gates_are_1_5_to_3_m_apart(seed):
    t = dense_track(0.0, seed)
    lo, hi = DENSE_SPACING_M
    c = _chords(t)
    assert np.all((c >= lo - 1e-9) & (c <= hi + 1e-9))
    # the gate after next is closer than on the 50 m loop (about 12 m there)
    assert np.all(np.linalg.norm(np.roll(t.positions_m, -2, axis=0) - t.positions_m, axis=1) < 6.0)


def test_pole_start_faces_the_side_bar_of_gate_0():
    t = pole_track(0.0, 0)
    local = to_gate_frame(t.start_m, t.positions_m[0], t.yaws_rad[0])
    back, side = POLE_START_M
    np.testing.assert_allclose(local, [-back, side, 0.0], atol=1e-12)
    assert GATE_OPENING_M / 2 < local[1] < GATE_OUTER_M / 2  # in line with the bar, not the opening


def test_unknown_track_is_refused():
    with pytest.raises(InputError) as err:
        track_for("spiral", 0.0, 0)
    assert err.value.parameter == "track"


def test_corner_policy_aims_inside_the_opening_near_the_drone():
    # gate 5 m ahead, facing the drone's forward axis: straight ahead is the centre line
    u = corner_policy(np.array([5.0, 0.0, 0.0]), 0.0, 6.0)
    np.testing.assert_allclose(u / 6.0, [1.0, 0.0, 0.0], atol=1e-12)
    # drone 2 m left of the centre line: the aim is clipped to the opening's edge minus the margin
    u = corner_policy(np.array([5.0, -2.0, 0.0]), 0.0, 6.0, lead_m=0.0)
    half = GATE_OPENING_M / 2 - CORNER_MARGIN_M
    aim = np.array([5.0, -2.0 + half, 0.0])
    np.testing.assert_allclose(u, 6.0 * aim / np.linalg.norm(aim), atol=1e-12)
    assert np.linalg.norm(pursuit_policy(np.array([5.0, 1.0, 0.5]), 0.3, 4.0, 1.0)) == pytest.approx(4.0)


@pytest.mark.parametrize("policy", ["pursuit", "corner"])
@pytest.mark.parametrize("kind", ["loop", "dense"])
def test_both_policies_fly_an_easy_track_without_the_filter(policy, kind):
    """With exact perception and no process noise, each policy flies two laps through every gate."""
    cfg = SimConfig(
        laps=2, policy=policy, translation_bound_m=(0.0, 0.0, 0.0), yaw_bound_deg=0.0, process_noise_mps=0.0
    )
    sim = Simulator(track_for(kind, 0.0, 0), cfg, 0)
    from sbc_cli.sim.policies import policy_command

    while not sim.done:
        state, obs = sim.state, sim.observe()
        sim.step(body_to_world(policy_command(policy, obs.position_m, obs.yaw_rad, 4.0, 1.0), state.yaw_rad), "world")
    assert sim.gates_passed == 16 and sim.gates_missed == 0 and sim.collisions == 0
