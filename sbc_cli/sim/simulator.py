"""A small drone-racing simulator that writes sample flight logs.

It follows the experiments of the paper (section V) in spirit, not AirSim's physics:

* **Track** (``sim/tracks.py``): by default 8 square gates on a closed loop about 50 m long,
  moved laterally and vertically by up to half the difficulty (the paper's levels 0, 0.5,
  1.0, 1.5 m); also the paper's hard cases (a sharp hairpin, a start facing a gate's side bar,
  dense gates). Gates face along the track.
* **Gates**: square frames, outer side :data:`~sbc_cli.gate.GATE_OUTER_M`, opening :data:`~sbc_cli.gate.GATE_OPENING_M`,
  depth :data:`~sbc_cli.gate.GATE_DEPTH_M`, centred on the gate pose.
* **Drone** (``sim/dynamics.py``): first-order velocity tracking ``dv/dt = (u - v) / tau`` with
  bounded process noise (the single integrator with a lag the filter assumes; heading follows
  the command), or a rotorpy multirotor (Hummingbird or Crazyflie) flown by rotorpy's own
  ``cmd_vel`` controller with rotor dynamics and drag, physics substepped at ``physics_hz``.
  The pass/miss bookkeeping uses a collision radius ``drone_radius_m``.
* **Perception** (``sim/noise.py``): the next gate's pose relative to the drone's heading frame,
  with errors: bounded uniform along the gate's axes (the bounds written in every estimate
  message, which the inflated map covers), optionally correlated in time, with outliers beyond
  the bounds, or the spherical (range / azimuth / elevation) model of the paper's VAE.
* **Policy** (``sim/policies.py``): a stand-in for the learned (behaviour-cloned) policy:
  ``pursuit`` (constant speed towards a point past the perceived centre) or ``corner`` (faster,
  cutting the opening's corner). Neither knows the gate's frame, so with perception errors
  and large offsets they sometimes hit a gate, which is what the safety filter is for.

:class:`Simulator` exposes the loop one step at a time (``observe()`` then ``step(u)``) so
an experiment can put a safety filter between the policy and the drone.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import (
    concatenate_quaternions,
    quaternion_wxyz_from_xyzw,
    quaternion_xyzw_from_wxyz,
    quaternion_xyzw_from_yaw,
    rotate_z,
    rotation_from_quaternion,
)
from ..gate import GATE_OPENING_M, GATE_OUTER_M, gate_distance_m
from .dynamics import DYNAMICS, VEHICLES, dynamics_step, make_dynamics
from .noise import NOISE_MODELS, PerceptionNoise
from .policies import POLICIES, policy_command, pursuit_policy
from .tracks import (
    BASE_HEIGHT_M,
    MAX_DIFFICULTY_M,
    N_GATES,
    NOMINAL_RADIUS_M,
    TRACK_LENGTH_M,
    Track,
    make_track,
)

__all__ = [
    "N_GATES",
    "TRACK_LENGTH_M",
    "NOMINAL_RADIUS_M",
    "BASE_HEIGHT_M",
    "MAX_DIFFICULTY_M",
    "START_TIME_NS",
    "Track",
    "make_track",
    "to_gate_frame",
    "sample_perception_noise",
    "perceive_gate",
    "nominal_policy",
    "body_to_world",
    "dynamics_step",
    "SimConfig",
    "DroneState",
    "GateObservation",
    "StepResult",
    "Simulator",
    "fly",
    "SimulationSummary",
    "simulate",
]

# logs start at a fixed instant (2023-11-14T22:13:20Z) so that a seed gives the same file
START_TIME_NS = 1_700_000_000 * 1_000_000_000

#: the pursuit policy under its old name
nominal_policy = pursuit_policy


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _wrap(angle_rad):
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def to_gate_frame(points_m, gate_position_m, gate_yaw_rad) -> np.ndarray:
    """Express world points (..., 3) in the frames of gates (..., 3) / (...) (broadcasting)."""
    return rotate_z(np.asarray(points_m, dtype=float) - gate_position_m, -np.asarray(gate_yaw_rad))


def sample_perception_noise(
    rng: np.random.Generator, translation_bound_m, yaw_bound_deg: float, size: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Draw bounded uniform gate-pose errors.

    Returns
    -------
    delta_m : (3,) or (size, 3)
        Position error along the gate's x, y, z axes, each in ``[-bound, bound]``.
    delta_yaw_rad : () or (size,)
        Yaw error in ``[-yaw_bound, yaw_bound]``.
    """
    bound = np.asarray(translation_bound_m, dtype=float)
    shape = (3,) if size is None else (size, 3)
    delta = rng.uniform(-1.0, 1.0, size=shape) * bound
    yaw = rng.uniform(-1.0, 1.0, size=size) * np.deg2rad(yaw_bound_deg)
    return delta, np.asarray(yaw)


def perceive_gate(
    gate_position_m, gate_yaw_rad, drone_position_m, drone_yaw_rad, delta_m=0.0, delta_yaw_rad=0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a gate relative to the drone's (yaw-only) heading frame, with errors applied.

    Parameters
    ----------
    gate_position_m : (..., 3) ; gate_yaw_rad : (...)
        True gate pose, world frame.
    drone_position_m : (..., 3) ; drone_yaw_rad : (...)
    delta_m : (..., 3)
        Position error along the gate's own axes (see :func:`sample_perception_noise`).
    delta_yaw_rad : (...)

    Returns
    -------
    position_m : (..., 3)
        Perceived gate centre in the drone frame (x forward, y left, z up).
    yaw_rad : (...)
        Perceived gate yaw relative to the drone, wrapped to [-pi, pi).
    """
    noisy = np.asarray(gate_position_m, dtype=float) + rotate_z(delta_m * np.ones(3), gate_yaw_rad)
    rel = rotate_z(noisy - drone_position_m, -np.asarray(drone_yaw_rad))
    return rel, _wrap(np.asarray(gate_yaw_rad) + delta_yaw_rad - drone_yaw_rad)


def body_to_world(v_body, yaw_rad) -> np.ndarray:
    """Rotate vectors (..., 3) from the yaw-only heading frame to the world frame."""
    return rotate_z(v_body, yaw_rad)


@dataclass(frozen=True)
class SimConfig:
    """Simulator parameters (units in the names). See the module docstring for the model."""

    rate_hz: float = 20.0
    speed_mps: float = 4.0
    tau_s: float = 0.2
    yaw_tau_s: float = 0.3
    process_noise_mps: float = 0.05
    translation_bound_m: tuple[float, float, float] = (0.25, 0.25, 0.15)
    yaw_bound_deg: float = 8.0
    lead_m: float = 1.0
    start_distance_m: float = 3.0
    drone_radius_m: float = 0.1
    laps: int = 3
    max_time_s: float | None = None  # default: 30 s per lap
    stop_on_collision: bool = False
    #: "first-order" or "rotorpy" (sim/dynamics.py); rotorpy's vehicle and physics rate
    dynamics: str = "first-order"
    vehicle: str = "crazyflie"
    physics_hz: float = 100.0
    accel_limit_mps2: float | None = 8.0
    #: perception errors (sim/noise.py): model, correlation time, outlier rate and size
    noise_model: str = "uniform"
    noise_corr_s: float = 0.0
    bound_violations: float = 0.0
    bound_excess: float = 0.5
    #: nominal policy (sim/policies.py)
    policy: str = "pursuit"

    def __post_init__(self):
        if not (1.0 <= self.rate_hz <= 1000.0):
            raise InputError(f"rate_hz must be between 1 and 1000 Hz, not {self.rate_hz}", parameter="rate_hz")
        if not (isinstance(self.laps, int) and 1 <= self.laps <= 100):
            raise InputError(f"laps must be a whole number from 1 to 100, not {self.laps}", parameter="laps")
        if self.speed_mps <= 0 or self.tau_s < 0 or self.yaw_tau_s < 0:
            raise InputError("speed must be positive and time constants non-negative")
        if min(self.translation_bound_m) < 0 or self.yaw_bound_deg < 0 or self.process_noise_mps < 0:
            raise InputError("noise bounds must be non-negative")
        for name, value, allowed in (
            ("dynamics", self.dynamics, DYNAMICS),
            ("vehicle", self.vehicle, VEHICLES),
            ("noise", self.noise_model, NOISE_MODELS),
            ("policy", self.policy, POLICIES),
        ):
            if value not in allowed:
                raise InputError(f"{name} must be one of {', '.join(allowed)}, not {value!r}", parameter=name)
        if self.dynamics == "rotorpy" and not (100.0 <= self.physics_hz <= 5000.0):
            raise InputError(f"physics_hz must be between 100 and 5000, not {self.physics_hz}", parameter="physics_hz")
        if self.accel_limit_mps2 is not None and not (0.5 <= self.accel_limit_mps2 <= 100.0):
            raise InputError(
                f"accel_limit_mps2 must be between 0.5 and 100, not {self.accel_limit_mps2}",
                parameter="accel_limit_mps2",
            )

    @property
    def dt_ns(self) -> int:
        """Step length in integer nanoseconds (the log's clock)."""
        return round(1e9 / self.rate_hz)

    @property
    def time_limit_s(self) -> float:
        """Time after which a run stops even if the laps are not done."""
        return self.max_time_s if self.max_time_s is not None else 30.0 * self.laps

    def perception_noise(self) -> PerceptionNoise:
        """A fresh error source of this configuration (one per estimator)."""
        return PerceptionNoise(
            self.noise_model,
            self.translation_bound_m,
            self.yaw_bound_deg,
            1.0 / self.rate_hz,
            self.noise_corr_s,
            self.bound_violations,
            self.bound_excess,
        )


class DroneState(NamedTuple):
    """The simulated drone: time, position (3,) m, velocity (3,) m/s, heading rad (world frame), attitude."""

    time_s: float
    position_m: np.ndarray
    velocity_mps: np.ndarray
    yaw_rad: float
    #: (4,) body-to-world rotation xyzw when it is more than the heading (rotorpy), else None
    attitude_xyzw: np.ndarray | None = None

    @property
    def quat_xyzw(self) -> np.ndarray:
        """(4,) body-to-world rotation."""
        return quaternion_xyzw_from_yaw(self.yaw_rad) if self.attitude_xyzw is None else self.attitude_xyzw


class GateObservation(NamedTuple):
    """A perception estimate of the next gate, relative to the drone's heading frame (x forward, z up)."""

    gate_id: int
    position_m: np.ndarray  # (3,)
    yaw_rad: float
    translation_bound_m: np.ndarray  # (3,), along the gate's axes
    yaw_bound_deg: float

    @property
    def quat_xyzw(self) -> np.ndarray:
        """(4,) gate-to-drone rotation."""
        return quaternion_xyzw_from_yaw(self.yaw_rad)


class StepResult(NamedTuple):
    """What one :meth:`Simulator.step` did."""

    state: DroneState
    passed_gate: int  # id of the gate flown through this step, -1 if none
    missed_gate: int  # id of the target gate crossed outside its opening, -1 if none
    collided: bool  # a new contact with a gate frame began this step
    done: bool
    #: (k, 3) positions and (k, 4) xyzw attitudes at every physics step of this control step
    path_m: np.ndarray | None = None
    path_quat_xyzw: np.ndarray | None = None


class Simulator:
    """Step-able racing simulator: ``obs = sim.observe(); sim.step(u)`` until ``sim.done``.

    Parameters
    ----------
    track : Track
    config : SimConfig
    rng : numpy Generator or int seed
        Draws the perception errors (in :meth:`observe`) and the process noise (in
        :meth:`step`), in call order, so a run is reproducible from the seed.
    """

    def __init__(
        self,
        track: Track,
        config: SimConfig | None = None,
        rng: np.random.Generator | int | None = None,
    ):
        self.track = track
        self.config = config or SimConfig()
        self.rng = _rng(rng)
        self.n_gates = len(track.positions_m)
        yaw0 = float(track.yaws_rad[0])
        normal0 = np.array([math.cos(yaw0), math.sin(yaw0), 0.0])
        start = (
            track.start_m
            if track.start_m is not None
            else track.positions_m[0] - self.config.start_distance_m * normal0
        )
        self.dynamics = make_dynamics(self.config, np.asarray(start, dtype=float), yaw0)
        self.noise = self.config.perception_noise()
        self._step = 0
        self.target = 0  # id of the next gate to fly through
        self.gates_passed = 0
        self.gates_missed = 0
        self.collisions = 0
        self.outside_bounds = 0  # estimates whose error exceeded the assumed bounds
        self.min_distance_m = math.inf
        self._in_contact = False

    @property
    def time_s(self) -> float:
        return self._step / self.config.rate_hz

    @property
    def step_index(self) -> int:
        return self._step

    @property
    def _position(self) -> np.ndarray:
        return self.dynamics.position_m

    @property
    def _yaw(self) -> float:
        return float(self.dynamics.yaw_rad)

    @property
    def state(self) -> DroneState:
        d = self.dynamics
        attitude = None if d.name == "first-order" else d.quat_xyzw.copy()
        return DroneState(self.time_s, d.position_m.copy(), d.velocity_mps.copy(), float(d.yaw_rad), attitude)

    @property
    def done(self) -> bool:
        cfg = self.config
        return (
            self.gates_passed + self.gates_missed >= cfg.laps * self.n_gates
            or self.time_s >= cfg.time_limit_s
            or (cfg.stop_on_collision and self.collisions > 0)
        )

    def true_gate_relative(self) -> tuple[np.ndarray, float]:
        """The target gate's exact pose relative to the drone: position (3,) m, yaw rad."""
        i = self.target
        pos, yaw = perceive_gate(self.track.positions_m[i], self.track.yaws_rad[i], self._position, self._yaw)
        return pos, float(yaw)

    def estimate(self, gate: int, noise: PerceptionNoise, rng: np.random.Generator) -> GateObservation:
        """An estimate of gate ``gate`` with errors from ``noise`` (draws from ``rng``)."""
        cfg = self.config
        gate_pos, gate_yaw = self.track.positions_m[gate], float(self.track.yaws_rad[gate])
        delta, dyaw = noise.sample(rng, int(gate), self._step, gate_pos, gate_yaw, self._position)
        pos, yaw = perceive_gate(gate_pos, gate_yaw, self._position, self._yaw, delta, dyaw)
        return GateObservation(
            int(gate), pos, float(yaw), np.asarray(cfg.translation_bound_m, dtype=float), float(cfg.yaw_bound_deg)
        )

    def observe(self) -> GateObservation:
        """Perceive the next gate, with the configured errors (draws from the rng)."""
        before = self.noise.outliers
        obs = self.estimate(self.target, self.noise, self.rng)
        if self.config.noise_model == "spherical" or self.noise.outliers > before:
            true_pos, true_yaw = self.true_gate_relative()
            gate_yaw = float(self.track.yaws_rad[self.target])
            delta = rotate_z(rotate_z(obs.position_m - true_pos, self._yaw), -gate_yaw)
            self.outside_bounds += self.noise.outside_bounds(delta, float(_wrap(obs.yaw_rad - true_yaw)))
        return obs

    def step(self, u_mps, frame: str = "body") -> StepResult:
        """Apply velocity command ``u_mps`` (3,) in ``frame`` ("body" or "world") for one step."""
        if frame not in ("body", "world"):
            raise InputError(f"command frame must be 'body' or 'world', not {frame!r}")
        cfg = self.config
        u = np.asarray(u_mps, dtype=float).reshape(3)
        if not np.all(np.isfinite(u)):
            raise InputError("velocity command is not finite")
        u_world = body_to_world(u, self._yaw) if frame == "body" else u
        dt = 1.0 / cfg.rate_hz
        old = self._position.copy()
        path, path_q = self.dynamics.step(u_world, dt, self.rng)
        self._step += 1

        passed = missed = -1
        hit = False
        i = self.target
        before, after = to_gate_frame(
            np.stack([old, self._position]), self.track.positions_m[i], self.track.yaws_rad[i]
        )
        if before[0] < 0.0 <= after[0]:
            # where the straight segment of this step meets the gate plane
            s = -before[0] / (after[0] - before[0])
            y, z = np.abs(before[1:] + s * (after[1:] - before[1:]))
            reach = max(y, z)
            if reach < GATE_OPENING_M / 2 - cfg.drone_radius_m:
                passed = i
                self.gates_passed += 1
            else:
                missed = i
                self.gates_missed += 1
                hit = reach <= GATE_OUTER_M / 2 + cfg.drone_radius_m
            self.target = (i + 1) % self.n_gates
        local = to_gate_frame(path, self.track.positions_m[:, None], self.track.yaws_rad[:, None])
        distance = float(gate_distance_m(local).min())
        self.min_distance_m = min(self.min_distance_m, distance)
        contact = hit or distance <= cfg.drone_radius_m
        collided = contact and not self._in_contact
        self._in_contact = contact
        if collided:
            self.collisions += 1
        return StepResult(self.state, passed, missed, collided, self.done, path, path_q)


def _in_body_frame(state: DroneState, vector_heading, quat_heading_xyzw=None):
    """A vector (3,) and a rotation given in the heading frame, expressed in the full body frame of ``state``.

    The identity for a yaw-only attitude (the first-order drone): the log stays bit for bit.
    """
    if state.attitude_xyzw is None:
        return vector_heading, quat_heading_xyzw
    q_att = quaternion_wxyz_from_xyzw(state.attitude_xyzw)
    q_yaw = quaternion_wxyz_from_xyzw(quaternion_xyzw_from_yaw(state.yaw_rad))
    # body <- world <- heading: the attitude's inverse (conjugate) after the heading rotation
    q_body_heading = concatenate_quaternions(q_att * np.array([1.0, -1.0, -1.0, -1.0]), q_yaw)
    v = rotation_from_quaternion(q_body_heading) @ np.asarray(vector_heading, dtype=float)
    if quat_heading_xyzw is None:
        return v, None
    q = concatenate_quaternions(q_body_heading, quaternion_wxyz_from_xyzw(quat_heading_xyzw))
    return v, quaternion_xyzw_from_wxyz(q)


def fly(sim: Simulator, log, safe_command=None, after_step=None) -> int:
    """Fly the stand-in policy in ``sim`` until it is done and log the flight into the open LogWriter ``log``.

    The loop of :func:`simulate` and of every trial of ``sbc experiment``. The true gate poses
    are logged first; then per step, at ``START_TIME_NS + step * dt``: the drone pose, the
    perceived next gate (relative to the drone, with its error bounds) and the policy's
    command (body frame); the last pose after the last step.

    Parameters
    ----------
    sim : Simulator
    log : LogWriter
    safe_command : callable, optional
        ``safe_command(state, observation, u_world (3,)) -> u_world (3,)``: the command flown
        instead of the policy's (a safety filter), logged as a world-frame safe command.
    after_step : callable, optional
        ``after_step(result: StepResult) -> bool``, called after each step; True ends the
        flight there (a collision in an experiment).

    Returns
    -------
    int
        The steps flown.
    """
    cfg = sim.config
    dt_ns = cfg.dt_ns
    track = sim.track
    log.write_gate_truth(START_TIME_NS, track.ids, track.positions_m, track.quats_xyzw)
    steps = 0
    while not sim.done:
        t_ns = START_TIME_NS + steps * dt_ns
        state = sim.state
        log.write_pose(t_ns, state.position_m, state.quat_xyzw)
        obs = sim.observe()
        # the log's "drone" frame is the logged pose's (the full attitude with rotorpy)
        est_pos, est_quat = _in_body_frame(state, obs.position_m, obs.quat_xyzw)
        log.write_gate_estimate(
            t_ns,
            obs.gate_id,
            est_pos,
            est_quat,
            "drone",
            translation_bound_m=obs.translation_bound_m,
            yaw_bound_deg=obs.yaw_bound_deg,
        )
        u_heading = policy_command(cfg.policy, obs.position_m, obs.yaw_rad, cfg.speed_mps, cfg.lead_m)
        log.write_command(t_ns, _in_body_frame(state, u_heading)[0], "body")
        u_world = body_to_world(u_heading, state.yaw_rad)
        if safe_command is not None:
            u_world = np.asarray(safe_command(state, obs, u_world), dtype=float).reshape(3)
            log.write_safe_command(t_ns, u_world, "world")
        result = sim.step(u_world, frame="world")
        steps += 1
        if after_step is not None and after_step(result):
            break
    state = sim.state
    log.write_pose(START_TIME_NS + steps * dt_ns, state.position_m, state.quat_xyzw)
    return steps


class SimulationSummary(NamedTuple):
    """What :func:`simulate` wrote."""

    path: Path
    encoding: str
    seed: int
    difficulty_m: float
    laps: int
    steps: int
    duration_s: float
    gates_passed: int
    gates_missed: int
    collisions: int
    min_distance_m: float
    track_length_m: float
    message_count: int
    size_bytes: int


def simulate(
    out_path: str | Path,
    difficulty_m: float = 1.0,
    laps: int = 3,
    seed: int = 0,
    encoding: str = "json",
    force: bool = False,
    rate_hz: float = 20.0,
    config: SimConfig | None = None,
) -> SimulationSummary:
    """Fly the stand-in policy around a generated track and write the flight log.

    The log (see ``docs/log-format.md``) has, per step, the drone pose, the perceived next
    gate (relative to the drone, with its error bounds) and the policy's command (body
    frame), plus the true gate poses once at the start and a ``sbc.simulation`` metadata
    record with the parameters. The same arguments always give the same file.

    Parameters
    ----------
    out_path : str or Path
    difficulty_m : float
        Track difficulty, 0 to :data:`MAX_DIFFICULTY_M` (see :func:`make_track`).
    laps : int
    seed : int
        Seeds the track and all noise.
    encoding : {"json", "ros2"}
    force : bool
        Overwrite ``out_path``.
    rate_hz : float
        Control, perception and logging rate.
    config : SimConfig, optional
        Other parameters; ``laps`` and ``rate_hz`` override its fields.

    Returns
    -------
    SimulationSummary
    """
    from dataclasses import replace

    from ..logs import LogWriter

    if encoding not in ("json", "ros2"):
        raise InputError(f"encoding must be 'json' or 'ros2', not {encoding!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative whole number, not {seed!r}")
    cfg = replace(config or SimConfig(), laps=laps, rate_hz=float(rate_hz))
    rng = np.random.default_rng(int(seed))
    track = make_track(difficulty_m, rng)
    sim = Simulator(track, cfg, rng)
    with LogWriter(out_path, encoding, force=force) as log:
        log.add_metadata(
            "sbc.simulation",
            {
                "seed": str(int(seed)),
                "difficulty_m": repr(float(difficulty_m)),
                "track_length_m": f"{track.length_m:.3f}",
                **{k: repr(v) for k, v in asdict(cfg).items()},
                "policy": f"stand-in {cfg.policy!r} (sim/policies.py; not a learned policy)",
            },
        )
        if encoding == "ros2":
            log.write_gate_error_bounds(cfg.translation_bound_m, cfg.yaw_bound_deg)
        steps = fly(sim, log)
        messages = log.message_count
    path = Path(out_path)
    return SimulationSummary(
        path=path,
        encoding=encoding,
        seed=int(seed),
        difficulty_m=float(difficulty_m),
        laps=laps,
        steps=steps,
        duration_s=steps / cfg.rate_hz,
        gates_passed=sim.gates_passed,
        gates_missed=sim.gates_missed,
        collisions=sim.collisions,
        min_distance_m=sim.min_distance_m,
        track_length_m=track.length_m,
        message_count=messages,
        size_bytes=path.stat().st_size,
    )
