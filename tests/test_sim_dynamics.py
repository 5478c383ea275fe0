"""The simulator's dynamics against closed forms: first-order lag, rotorpy hover and velocity tracking, frames."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from sbc_cli.errors import InputError
from sbc_cli.sim.dynamics import (
    FirstOrderDynamics,
    RotorpyDynamics,
    dynamics_step,
    hover_rotor_speed_rad_s,
    yaw_from_quaternion_xyzw,
)
from sbc_cli.sim.simulator import SimConfig, Simulator
from sbc_cli.sim.tracks import make_track

G = 9.81


def test_first_order_step_is_the_exact_solution_for_a_held_command():
    tau, dt = 0.2, 0.05
    u, v0 = np.array([4.0, -1.0, 0.5]), np.array([1.0, 2.0, 0.0])
    p1, v1 = dynamics_step(np.zeros(3), v0, u, dt, tau)
    np.testing.assert_allclose(v1, u + (v0 - u) * math.exp(-dt / tau), rtol=0, atol=1e-15)
    np.testing.assert_allclose(p1, 0.5 * (v0 + v1) * dt, rtol=0, atol=1e-15)
    d = FirstOrderDynamics(np.zeros(3), 0.0, tau, 0.3, 0.0)
    for _ in range(200):  # 10 s = 50 tau: converged to the command
        path, quats = d.step(u, dt, np.random.default_rng(0))
    np.testing.assert_allclose(d.velocity_mps, u, atol=1e-12)
    assert path.shape == (1, 3) and quats.shape == (1, 4)
    # the heading follows the command's bearing
    assert d.yaw_rad == pytest.approx(math.atan2(-1.0, 4.0), abs=1e-9)


def test_yaw_of_a_quaternion():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        q = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
        assert yaw_from_quaternion_xyzw(q) == pytest.approx(yaw, abs=1e-12)


rotorpy = pytest.importorskip("rotorpy")


@pytest.mark.parametrize("vehicle", ["crazyflie", "hummingbird"])
def test_hover_thrust_is_the_weight(vehicle):
    from sbc_cli.sim.dynamics import vehicle_params

    p = vehicle_params(vehicle)
    w = hover_rotor_speed_rad_s(p)
    assert p["num_rotors"] * p["k_eta"] * w**2 == pytest.approx(p["mass"] * G, rel=1e-12)
    # started at the hover speed with a zero command, it stays there: no drift, rotors at the hover speed
    for limit in (None, 8.0):
        d = RotorpyDynamics([1.0, 2.0, 3.0], 0.0, vehicle, 100.0, accel_limit_mps2=limit)
        for _ in range(20):  # 1 s
            d.step(np.zeros(3), 0.05)
        np.testing.assert_allclose(d.position_m, [1.0, 2.0, 3.0], atol=1e-6)
        np.testing.assert_allclose(d.velocity_mps, 0.0, atol=1e-6)
        np.testing.assert_allclose(d.rotor_speeds_rad_s, w, rtol=1e-6)


@pytest.mark.parametrize("limit", [None, 8.0])
def test_a_constant_world_velocity_command_is_reached(limit):
    """Steady state within 5 % of the command, in the world frame, from a start yawed by 1 rad.

    rotorpy's cmd_v is a world-frame velocity: a body-frame reading would turn it by the heading.
    The residue is drag against a proportional loop: k_v (u - v) m = drag.
    """
    u = np.array([2.0, -1.0, 0.5])
    d = RotorpyDynamics([0.0, 0.0, 2.5], 1.0, "crazyflie", 100.0, accel_limit_mps2=limit)
    for _ in range(60):  # 3 s = 15 time constants of the 5 /s loop
        path, quats = d.step(u, 0.05)
    assert np.linalg.norm(d.velocity_mps - u) <= 0.05 * np.linalg.norm(u)
    assert path.shape == (5, 3) and quats.shape == (5, 4)  # 100 Hz physics under a 20 Hz command
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)


def test_the_simulator_flies_rotorpy_and_logs_its_attitude():
    sim = Simulator(make_track(0.0, 0), SimConfig(dynamics="rotorpy", laps=1), 0)
    obs = sim.observe()
    r = sim.step([0.0, 3.0, 0.0], "world")
    assert r.path_m.shape == (5, 3) and r.state.attitude_xyzw is not None
    assert obs.gate_id == 0 and np.all(np.isfinite(r.state.position_m))


def test_physics_rate_is_checked():
    with pytest.raises(InputError) as err:
        RotorpyDynamics([0, 0, 0], physics_hz=20.0)
    assert err.value.parameter == "physics_hz"
    with pytest.raises(InputError):
        SimConfig(dynamics="rotorpy", physics_hz=50.0)


def test_missing_rotorpy_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rotorpy.vehicles.multirotor", None)  # import fails
    with pytest.raises(InputError) as err:
        RotorpyDynamics([0, 0, 0])
    assert "pip install 'sbc-cli[sim]'" in str(err.value) and "\n" not in str(err.value)
