"""The drone's dynamics in the simulator: a first-order velocity lag, or a rotorpy multirotor.

Both take a world-frame (ENU) velocity command held over one control step and report the
poses they passed through, so the ground-truth collision check sees every physics step.

* :class:`FirstOrderDynamics`: ``dv/dt = (u - v) / tau`` and ``dx/dt = v + w`` with bounded
  uniform process noise ``w``; the heading follows the command's bearing. The model the
  paper's filter assumes (a single integrator with a lag), exact for a held command.
* :class:`RotorpyDynamics`: ``rotorpy.vehicles.multirotor.Multirotor`` with
  ``control_abstraction='cmd_vel'`` (rotorpy's own velocity -> attitude -> motor-speed
  controller), rotor dynamics (motor lag ``tau_m``) and aerodynamic drag (parasitic and rotor
  drag) on, integrated by rotorpy (``solve_ivp``) in substeps of ``1 / physics_hz``. rotorpy's
  ``cmd_v`` is a *world*-frame velocity (its controller forms ``v - cmd_v`` with the inertial
  velocity) in a z-up frame, so the filter's ENU world command goes in unchanged. rotorpy
  evaluates its controller once per ``step`` call and holds the motor-speed command over it:
  that is why physics steps must be short (>= 100 Hz; at 20 Hz its attitude loop diverges).
  Its cmd_vel controller always aims the body x axis at world +x (``c1_des``): the heading
  stays near 0 whatever the flight direction. The simulator's perception has no field of
  view, so this changes the logged attitude and the rotated collision box, nothing else.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..frames import quaternion_xyzw_from_yaw

__all__ = [
    "DYNAMICS",
    "VEHICLES",
    "VELOCITY_GAIN_PER_S",
    "ACCEL_LIMIT_MPS2",
    "dynamics_step",
    "FirstOrderDynamics",
    "RotorpyDynamics",
    "vehicle_params",
    "hover_rotor_speed_rad_s",
    "yaw_from_quaternion_xyzw",
    "make_dynamics",
]

DYNAMICS = ("first-order", "rotorpy")
VEHICLES = ("crazyflie", "hummingbird")
_GRAVITY_MPS2 = 9.81  # rotorpy's value
#: rotorpy's velocity-loop gain the simulator uses (1 / the first-order tau of 0.2 s), see RotorpyDynamics
VELOCITY_GAIN_PER_S = 5.0
#: the horizontal acceleration limit of the velocity loop the simulator uses with rotorpy
ACCEL_LIMIT_MPS2 = 8.0


def _wrap(angle_rad):
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def dynamics_step(
    position_m, velocity_mps, u_world_mps, dt_s: float, tau_s: float, noise_mps=0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One step of first-order velocity tracking, ``dv/dt = (u - v)/tau``, ``dx/dt = v + w``.

    The velocity update is exact for a command held over the step; the position uses the
    mean velocity of the step plus the process noise ``noise_mps`` (..., 3).

    Returns
    -------
    position_m, velocity_mps : (..., 3)
    """
    u = np.asarray(u_world_mps, dtype=float)
    v0 = np.asarray(velocity_mps, dtype=float)
    keep = math.exp(-dt_s / tau_s) if tau_s > 0 else 0.0
    v1 = u + (v0 - u) * keep
    p1 = np.asarray(position_m, dtype=float) + (0.5 * (v0 + v1) + noise_mps) * dt_s
    return p1, v1


def yaw_from_quaternion_xyzw(q_xyzw) -> float:
    """Heading of a body-to-world rotation: ``atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))``."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class FirstOrderDynamics:
    """The point drone with a first-order velocity lag; heading follows the command's bearing.

    Parameters
    ----------
    position_m : (3,) start position ; yaw_rad : start heading
    tau_s, yaw_tau_s : velocity and heading time constants (0: instant)
    process_noise_mps : half-width of the uniform velocity noise added to ``dx/dt``
    """

    name = "first-order"

    def __init__(self, position_m, yaw_rad: float, tau_s: float, yaw_tau_s: float, process_noise_mps: float):
        self.position_m = np.asarray(position_m, dtype=float).copy()
        self.velocity_mps = np.zeros(3)
        self.yaw_rad = float(yaw_rad)
        self.tau_s, self.yaw_tau_s, self.noise_mps = float(tau_s), float(yaw_tau_s), float(process_noise_mps)

    @property
    def quat_xyzw(self) -> np.ndarray:
        """(4,) body-to-world rotation (yaw only)."""
        return quaternion_xyzw_from_yaw(self.yaw_rad)

    def step(self, u_world_mps, dt_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Fly the held command for ``dt_s``; returns the end pose as (1, 3) positions, (1, 4) quaternions."""
        noise = rng.uniform(-self.noise_mps, self.noise_mps, size=3)
        u = np.asarray(u_world_mps, dtype=float)
        self.position_m, self.velocity_mps = dynamics_step(
            self.position_m, self.velocity_mps, u, dt_s, self.tau_s, noise
        )
        # the camera looks where the drone is told to go
        if np.hypot(u[0], u[1]) > 1e-6:
            bearing = math.atan2(u[1], u[0])
            gain = 1.0 - math.exp(-dt_s / self.yaw_tau_s) if self.yaw_tau_s > 0 else 1.0
            self.yaw_rad = float(_wrap(self.yaw_rad + gain * _wrap(bearing - self.yaw_rad)))
        return self.position_m[None].copy(), self.quat_xyzw[None]


def _import_multirotor():
    try:
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        raise InputError(
            "dynamics 'rotorpy' needs the rotorpy package: pip install 'sbc-cli[sim]'", parameter="dynamics"
        ) from None
    return Multirotor


def vehicle_params(vehicle: str) -> dict:
    """rotorpy's parameters of ``vehicle`` ("crazyflie": Bitcraze Crazyflie 2, 30 g; "hummingbird": AscTec, 0.5 kg)."""
    _import_multirotor()
    if vehicle == "hummingbird":
        from rotorpy.vehicles.hummingbird_params import quad_params
    elif vehicle == "crazyflie":
        from rotorpy.vehicles.crazyflie_params import quad_params
    else:
        raise InputError(f"vehicle must be one of {', '.join(VEHICLES)}, not {vehicle!r}", parameter="vehicle")
    return dict(quad_params)


def hover_rotor_speed_rad_s(params: dict) -> float:
    """Rotor speed at which the rotors' thrust equals the weight: ``sqrt(m g / (n k_eta))``."""
    return math.sqrt(params["mass"] * _GRAVITY_MPS2 / (params["num_rotors"] * params["k_eta"]))


class RotorpyDynamics:
    """A rotorpy multirotor under rotorpy's velocity -> attitude -> motor-speed controller, starting in hover.

    Parameters
    ----------
    position_m : (3,) start position
    yaw_rad : start heading (rotorpy's controller turns it to 0)
    vehicle : "crazyflie" or "hummingbird"
    physics_hz : physics rate; a control step of ``dt`` runs ``round(dt * physics_hz)`` rotorpy steps
    velocity_gain_per_s : ``k_v`` of the velocity loop ``a = k_v (u - v)`` (None: the vehicle file's, 10 /s).
        The simulator sets ``1 / tau_s``, the first-order drone's rate.
    accel_limit_mps2 : None, or the largest horizontal acceleration the velocity loop asks for.
        None: rotorpy's ``cmd_vel`` abstraction as it is (``a = k_v (u - v)``, unlimited). A number:
        the same loop with its horizontal part clipped to this norm (as PX4's ``MPC_ACC_HOR``), its
        output (plus gravity) given to rotorpy's ``cmd_acc`` abstraction, which is the same SE(3)
        thrust and attitude controller ``cmd_vel`` calls. Why: under the filter's step commands the
        unlimited loop asks for 20-40 m/s^2, the attitude loop drives rotors to 0 rad/s, and the
        vehicle loses height (measured with 4 m/s random steps, 0.2 s each: the Crazyflie at
        k_v = 5 /s fell 28 m, with the 8 m/s^2 limit its vertical speed stayed under 0.5 m/s).
    """

    name = "rotorpy"

    def __init__(
        self,
        position_m,
        yaw_rad: float = 0.0,
        vehicle: str = "crazyflie",
        physics_hz: float = 100.0,
        velocity_gain_per_s: float | None = VELOCITY_GAIN_PER_S,
        accel_limit_mps2: float | None = ACCEL_LIMIT_MPS2,
    ):
        Multirotor = _import_multirotor()
        if not (100.0 <= physics_hz <= 5000.0):
            raise InputError(f"physics_hz must be between 100 and 5000, not {physics_hz}", parameter="physics_hz")
        if accel_limit_mps2 is not None and not (0.5 <= accel_limit_mps2 <= 100.0):
            raise InputError(
                f"accel_limit_mps2 must be between 0.5 and 100, not {accel_limit_mps2}", parameter="accel_limit_mps2"
            )
        self.params = vehicle_params(vehicle)
        if velocity_gain_per_s is not None:
            self.params["k_v"] = float(velocity_gain_per_s)
        self.gain_per_s = float(self.params.get("k_v", 10.0))
        self.accel_limit_mps2 = accel_limit_mps2
        self.physics_hz = float(physics_hz)
        hover = hover_rotor_speed_rad_s(self.params)
        self.state = {
            "x": np.asarray(position_m, dtype=float).copy(),
            "v": np.zeros(3),
            "q": quaternion_xyzw_from_yaw(yaw_rad),  # rotorpy's quaternions are [i, j, k, w]
            "w": np.zeros(3),
            "wind": np.zeros(3),
            "rotor_speeds": np.full(self.params["num_rotors"], hover),
        }
        abstraction = "cmd_vel" if accel_limit_mps2 is None else "cmd_acc"
        self.vehicle = Multirotor(
            self.params,
            initial_state=self.state,
            control_abstraction=abstraction,
            aero=True,
            enable_ground=False,
            # rotorpy's solve_ivp RK45 with rtol 1e-2 instead of 1e-3: 1.36x faster, positions within
            # 2e-9 m of the default's over 4 s of random 4 m/s step commands (measured)
            integrator_kwargs={"method": "RK45", "rtol": 1e-2},
        )

    @property
    def position_m(self) -> np.ndarray:
        return self.state["x"]

    @property
    def velocity_mps(self) -> np.ndarray:
        return self.state["v"]

    @property
    def quat_xyzw(self) -> np.ndarray:
        """(4,) body-to-world rotation (roll, pitch and yaw)."""
        return np.asarray(self.state["q"], dtype=float)

    @property
    def yaw_rad(self) -> float:
        return yaw_from_quaternion_xyzw(self.state["q"])

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        return self.state["rotor_speeds"]

    def _control(self, u: np.ndarray) -> dict:
        if self.accel_limit_mps2 is None:
            return {"cmd_v": u}
        # rotorpy's cmd_vel loop, a = -k_v (v - u), with the horizontal part limited
        a = -self.gain_per_s * (self.state["v"] - u)
        h = math.hypot(a[0], a[1])
        if h > self.accel_limit_mps2:
            a[:2] *= self.accel_limit_mps2 / h
        a[2] += _GRAVITY_MPS2  # cmd_acc is the mass-normalised thrust vector
        return {"cmd_acc": a}

    def step(self, u_world_mps, dt_s: float, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Fly the held world-frame command for ``dt_s``; returns every substep's pose, (k, 3) and (k, 4).

        ``rng`` is unused (rotorpy draws no noise here: the vehicles' ``motor_noise_std`` is 0).
        """
        n = max(1, round(dt_s * self.physics_hz))
        u = np.asarray(u_world_mps, dtype=float).reshape(3).copy()
        positions, quats = np.empty((n, 3)), np.empty((n, 4))
        for k in range(n):
            # the controller runs at the physics rate, as in rotorpy's own loop
            self.state = self.vehicle.step(self.state, self._control(u), dt_s / n)
            positions[k], quats[k] = self.state["x"], self.state["q"]
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(self.state["v"]))):
            raise InputError(f"rotorpy diverged at physics_hz {self.physics_hz:g}: raise it", parameter="physics_hz")
        return positions, quats


def make_dynamics(cfg, position_m, yaw_rad: float):
    """The dynamics a SimConfig names (``cfg.dynamics``), starting at rest at ``position_m``."""
    if cfg.dynamics == "first-order":
        return FirstOrderDynamics(position_m, yaw_rad, cfg.tau_s, cfg.yaw_tau_s, cfg.process_noise_mps)
    if cfg.dynamics == "rotorpy":
        # heading 0: rotorpy's cmd_vel controller holds it there, a start at another heading only adds a turn
        gain = 1.0 / cfg.tau_s if cfg.tau_s > 0 else None
        return RotorpyDynamics(position_m, 0.0, cfg.vehicle, cfg.physics_hz, gain, cfg.accel_limit_mps2)
    raise InputError(f"dynamics must be one of {', '.join(DYNAMICS)}, not {cfg.dynamics!r}", parameter="dynamics")
