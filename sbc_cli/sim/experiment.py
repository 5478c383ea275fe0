"""``sbc experiment``: the paper's experiments (section V) on the built-in simulator.

Trials: ``tracks`` racing tracks of 8 gates per difficulty level (the largest offset
between consecutive gate centres), ``laps`` laps each, for each method:

* ``nominal``: the stand-in policy alone;
* ``sbc``: the policy through the safety filter with the raw gate map;
* ``sbc-uncertainty``: the filter with the map inflated by the perception error bounds;
* ``lookahead`` (with ``lookahead=2``): like ``sbc-uncertainty``, with rows for the
  next two gates (the paper's future work).

The filter runs in the loop: every step the simulator's perception gives the next gate
relative to the drone (bounded uniform errors), the policy's command goes through the
filter, and the drone flies the result. Collisions are checked against the true gates
with python-fcl (a sphere of ``body_radius_m``); a collision ends the trial. Metrics per
trial: *safe* (no collision), *success* (percentage of the ``laps * 8`` gates flown
through) and the minimum distance from the drone to the next gate (0 on collision).

Every trial of the same track and level sees the same track and the same noise draws
(common random numbers, seeded from ``seed``, the level's value and the track index), so
methods are compared on equal terms, a track does not depend on which other levels run,
and a run is reproducible whatever the executor.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = [
    "METHODS",
    "SimSettings",
    "ExperimentConfig",
    "TrialSpec",
    "TrialResult",
    "trial_specs",
    "run_trial",
    "run_trials",
    "build_maps",
    "run_experiment",
    "aggregate",
    "wilson_interval",
]

METHODS = ("nominal", "sbc", "sbc-uncertainty", "lookahead")
SWEEPABLE = {
    "gamma": "gamma_per_s",
    "radius_m": "radius_m",
    "alpha_mps": "alpha_mps",
    "noise_ball_mps": "noise_ball_mps",
    "noise_corr_s": "noise_corr_s",
    "bound_violations": "bound_violations",
    "bound_excess": "bound_excess",
}
#: sweeps of the perception errors: every method (the policy alone too) runs at every value
NOISE_SWEEPS = ("noise_corr_s", "bound_violations", "bound_excess")


@dataclass(frozen=True, kw_only=True)
class SimSettings:
    """The simulator's settings, the same in an ExperimentConfig and each of its TrialSpecs."""

    #: the drone (sim/dynamics.py): "first-order" or "rotorpy", its vehicle, physics and control rates
    dynamics: str = "first-order"
    vehicle: str = "crazyflie"
    physics_hz: float = 100.0
    accel_limit_mps2: float | None = 8.0
    control_hz: float = 20.0
    #: the track kind (sim/tracks.py) and the nominal policy (sim/policies.py)
    track: str = "loop"
    policy: str = "pursuit"
    #: perception errors (sim/noise.py)
    noise_model: str = "uniform"
    noise_corr_s: float = 0.0
    bound_violations: float = 0.0
    bound_excess: float = 0.5
    #: the collision body ("sphere:R" or "box:SX,SY,SZ"); "" is a sphere of body_radius_m
    body: str = ""


#: the fields a TrialSpec copies from the ExperimentConfig as they are
_SIM_FIELDS = tuple(f.name for f in fields(SimSettings))


@dataclass(frozen=True)
class ExperimentConfig(SimSettings):
    """What ``sbc experiment`` runs (units in the names; the simulator's settings are keywords only)."""

    tracks: int = 10
    laps: int = 3
    levels_m: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5)
    methods: tuple[str, ...] = ("nominal", "sbc", "sbc-uncertainty")
    seed: int = 0
    gamma_per_s: float = 10.0
    radius_m: float = 0.3
    alpha_mps: float = 5.0
    #: the filter's disturbance bound |w| <= dw (FilterConfig.noise_ball_mps), m/s
    noise_ball_mps: float = 0.0
    body_radius_m: float = 0.25
    lookahead: int = 1
    sweep: tuple[str, tuple[float, ...]] | None = None

    def __post_init__(self):
        if not (isinstance(self.tracks, int) and 1 <= self.tracks <= 10000):
            raise InputError(f"tracks must be a whole number >= 1, got {self.tracks}", parameter="tracks")
        if not (isinstance(self.laps, int) and 1 <= self.laps <= 100):
            raise InputError(f"laps must be between 1 and 100, got {self.laps}", parameter="laps")
        if not self.levels_m or any(not (0 <= v <= 2.0) for v in self.levels_m):
            raise InputError(
                f"levels_m must be difficulties between 0 and 2 m, got {list(self.levels_m)}", parameter="levels_m"
            )
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise InputError(f"methods: unknown {bad} (choose from {', '.join(METHODS[:3])})", parameter="methods")
        if self.lookahead not in (1, 2):
            raise InputError(f"lookahead must be 1 or 2, got {self.lookahead}", parameter="lookahead")
        if not (self.body_radius_m > 0 and math.isfinite(self.body_radius_m)):
            raise InputError(f"body_radius_m must be > 0, got {self.body_radius_m}", parameter="body_radius_m")
        from ..filter.barrier import FilterConfig

        FilterConfig(self.gamma_per_s, self.radius_m, self.alpha_mps, noise_ball_mps=self.noise_ball_mps)
        if self.sweep is not None:
            name, values = self.sweep
            if name not in SWEEPABLE or not values:
                raise InputError(
                    f"sweep must be NAME=v1,v2,... with NAME one of {', '.join(SWEEPABLE)}", parameter="sweep"
                )
        from ..replay.truth import parse_body
        from .tracks import TRACK_KINDS

        if self.track not in TRACK_KINDS:
            raise InputError(f"track must be one of {', '.join(TRACK_KINDS)}, got {self.track!r}", parameter="track")
        if self.body:
            parse_body(self.body)
        # the simulator's own checks (dynamics, vehicle, noise, policy, rates) and the noise's
        sim = _sim_config(self, self.laps, self.body_radius_m)
        sim.perception_noise()
        if self.dynamics == "rotorpy":  # a missing rotorpy is refused before any work
            from .dynamics import vehicle_params

            vehicle_params(self.vehicle)
        if self.sweep is not None and self.sweep[0] not in NOISE_SWEEPS:
            for v in self.sweep[1]:  # each filter setting of the grid is one FilterConfig accepts
                c = replace(self, sweep=None, **{SWEEPABLE[self.sweep[0]]: v})
                FilterConfig(c.gamma_per_s, c.radius_m, c.alpha_mps, noise_ball_mps=c.noise_ball_mps)
        if self.sweep is not None and self.sweep[0] in NOISE_SWEEPS:
            for v in self.sweep[1]:
                _sim_config(replace(self, sweep=None, **{self.sweep[0]: v}), 1, 0.25).perception_noise()

    @property
    def all_methods(self) -> tuple[str, ...]:
        return self.methods + (("lookahead",) if self.lookahead == 2 and "lookahead" not in self.methods else ())


@dataclass(frozen=True)
class TrialSpec(SimSettings):
    """One trial: a track of a level, a method, the filter's settings and the simulator's."""

    level_m: float
    level_index: int
    track_index: int
    method: str
    seed: int
    laps: int
    gamma_per_s: float
    radius_m: float
    alpha_mps: float
    body_radius_m: float
    sweep_value: float | None = None
    noise_ball_mps: float = 0.0

    @property
    def name(self) -> str:
        extra = "" if self.sweep_value is None else f"-s{self.sweep_value:g}"
        return f"L{self.level_m:g}-T{self.track_index:02d}-{self.method}{extra}"


def _sim_config(src, laps: int, body_radius_m: float):
    """The SimConfig of an ExperimentConfig or a TrialSpec ``src``."""
    from .simulator import SimConfig

    return SimConfig(
        laps=laps,
        drone_radius_m=body_radius_m,
        rate_hz=src.control_hz,
        dynamics=src.dynamics,
        vehicle=src.vehicle,
        physics_hz=src.physics_hz,
        accel_limit_mps2=src.accel_limit_mps2,
        noise_model=src.noise_model,
        noise_corr_s=src.noise_corr_s,
        bound_violations=src.bound_violations,
        bound_excess=src.bound_excess,
        policy=src.policy,
    )


@dataclass
class TrialResult:
    spec: TrialSpec
    safe: bool
    collisions: int
    gates_passed: int
    gates_total: int
    success_percent: float
    min_distance_m: float
    steps: int
    modified_steps: int
    infeasible_steps: int
    duration_s: float
    trajectory_m: list = field(default_factory=list)  # decimated (x, y, z), for the figures
    gates_m: list = field(default_factory=list)
    gate_yaws_rad: list = field(default_factory=list)
    log_name: str = ""
    log_bytes: bytes = b""
    #: estimates whose error exceeded the assumed bounds (outliers, the spherical model), of all estimates
    outside_bounds_estimates: int = 0
    estimates: int = 0
    wall_s: float = 0.0  # the trial's wall time (not a result: it differs between runs)


def _trial_rngs(spec: TrialSpec):
    """Track, simulator and lookahead-perception generators: the same for every method of a track."""
    # seeded by the level's value (mm), not its position in --levels, so a track is the
    # same whichever other levels run
    ss = np.random.SeedSequence([spec.seed, int(round(spec.level_m * 1000)), spec.track_index])
    t, s, extra = ss.spawn(3)
    return np.random.default_rng(t), np.random.default_rng(s), np.random.default_rng(extra)


def run_trial(spec: TrialSpec, maps: dict) -> TrialResult:
    """Fly one trial; ``maps`` holds the DistanceMap objects ``raw`` and ``inflated``."""
    import time

    import fcl

    from ..filter.barrier import FilterConfig, FilterStatus, SafetyFilter
    from ..frames import GatePose, quaternion_wxyz_from_xyzw, quaternion_wxyz_from_yaw
    from ..gate import GATE_OUTER_M, gate_distance_m
    from ..logs import LogWriter
    from ..replay.truth import BodyShape, body_collision_object, gate_collision_objects, in_contact, parse_body
    from .simulator import Simulator, body_to_world, fly, to_gate_frame
    from .tracks import track_for

    wall0 = time.perf_counter()
    track_rng, sim_rng, extra_rng = _trial_rngs(spec)
    track = track_for(spec.track, spec.level_m, track_rng)
    n_gates = len(track.positions_m)
    cfg = _sim_config(spec, spec.laps, spec.body_radius_m)
    sim = Simulator(track, cfg, sim_rng)
    extra_noise = cfg.perception_noise()  # the second gate's estimator (lookahead)
    gates = gate_collision_objects(track.positions_m, quaternion_wxyz_from_yaw(track.yaws_rad))
    shape = parse_body(spec.body) if spec.body else BodyShape("sphere", (spec.body_radius_m,))
    body = body_collision_object(shape)
    # gates whose frame may touch the body: centre within the frame's half-diagonal plus the body's reach
    reach_m = GATE_OUTER_M / math.sqrt(2) + (
        shape.size_m[0] if shape.kind == "sphere" else 0.5 * float(np.linalg.norm(shape.size_m))
    )
    modified = infeasible = collisions = flown = 0
    min_d = math.inf
    traj = []
    filt = None
    if spec.method != "nominal":
        dmap = maps["raw" if spec.method == "sbc" else "inflated"]
        filt = SafetyFilter(
            dmap,
            FilterConfig(
                gamma_per_s=spec.gamma_per_s,
                radius_m=spec.radius_m,
                alpha_mps=spec.alpha_mps,
                noise_ball_mps=spec.noise_ball_mps,
            ),
        )

    def safe_command(state, obs, u_world):
        nonlocal modified, infeasible
        est = [(obs.position_m, obs.yaw_rad)]
        if spec.method == "lookahead":
            second = sim.estimate((obs.gate_id + 1) % n_gates, extra_noise, extra_rng)
            est.append((second.position_m, second.yaw_rad))
        poses = [
            GatePose.from_yaw(state.position_m + body_to_world(p, state.yaw_rad), state.yaw_rad + float(y))
            for p, y in est
        ]
        r = filt.step(state.position_m, u_world, poses)
        modified += bool(r.modified)
        infeasible += int(r.status) == FilterStatus.INFEASIBLE
        return r.u

    def after_step(res) -> bool:
        nonlocal min_d, collisions, flown
        flown += 1
        x = res.state.position_m
        # true distance to the next gate (the paper's metric, eq. 1)
        nxt = sim.target
        local = to_gate_frame(x, track.positions_m[nxt], track.yaws_rad[nxt])
        min_d = min(min_d, float(gate_distance_m(local)))
        if flown % 5 == 0:
            traj.append(x.round(3).tolist())
        # ground truth: the body at its real pose at every physics step against the true gates near it;
        # a collision ends the trial
        for p, q in zip(res.path_m, quaternion_wxyz_from_xyzw(res.path_quat_xyzw)):
            body.setTransform(fcl.Transform(q, p))
            near = np.flatnonzero(np.linalg.norm(track.positions_m - p, axis=1) <= reach_m)
            if any(in_contact(body, gates[g]) for g in near):
                collisions += 1
                return True
        return False

    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / f"{spec.name}.mcap"
        with LogWriter(log_path, "json") as log:
            log.add_metadata("sbc.experiment", {k: str(v) for k, v in asdict(spec).items()})
            steps = fly(sim, log, safe_command if filt is not None else None, after_step)
        log_bytes = log_path.read_bytes()
    total = spec.laps * n_gates
    return TrialResult(
        spec=spec,
        safe=collisions == 0,
        collisions=collisions,
        gates_passed=sim.gates_passed,
        gates_total=total,
        success_percent=100.0 * sim.gates_passed / total,
        min_distance_m=0.0 if collisions else min_d,
        steps=steps,
        modified_steps=modified,
        infeasible_steps=infeasible,
        duration_s=sim.time_s,
        trajectory_m=traj if spec.track_index == 0 else [],
        gates_m=track.positions_m.round(3).tolist(),
        gate_yaws_rad=track.yaws_rad.round(4).tolist(),
        log_name=f"{spec.name}.mcap",
        log_bytes=log_bytes,
        outside_bounds_estimates=sim.outside_bounds,
        estimates=sim.noise.estimates,
        wall_s=time.perf_counter() - wall0,
    )


def trial_specs(cfg: ExperimentConfig) -> list[TrialSpec]:
    """Every trial of the experiment, in a fixed order."""
    base = dict(
        seed=cfg.seed,
        laps=cfg.laps,
        gamma_per_s=cfg.gamma_per_s,
        radius_m=cfg.radius_m,
        alpha_mps=cfg.alpha_mps,
        noise_ball_mps=cfg.noise_ball_mps,
        body_radius_m=cfg.body_radius_m,
        **{k: getattr(cfg, k) for k in _SIM_FIELDS},
    )
    noise_sweep = cfg.sweep is not None and cfg.sweep[0] in NOISE_SWEEPS
    out = []
    for li, level in enumerate(cfg.levels_m):
        for t in range(cfg.tracks):
            for m in cfg.all_methods:
                if cfg.sweep is None or (m == "nominal" and not noise_sweep):
                    out.append(TrialSpec(level, li, t, m, **base))
                else:
                    name, values = cfg.sweep
                    for v in values:
                        out.append(TrialSpec(level, li, t, m, **{**base, SWEEPABLE[name]: v}, sweep_value=v))
    return out


# ----------------------------------------------------------------------------- executors


def run_trials(specs, maps, jobs: int = 1, dask_address: str | None = None, progress=None) -> list[TrialResult]:
    """Run the trials (serially, in processes or on Dask); results in the order of ``specs``."""
    from ..executor import run_tasks

    return run_tasks(run_trial, specs, maps, jobs=jobs, dask_address=dask_address, progress=progress)


# ----------------------------------------------------------------------------- results


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial rate: ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    z2 = z * z
    centre = p + z2 / (2 * trials)
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    den = 1 + z2 / trials
    # at 0 and n successes the formula's end is exactly 0 (1) in real arithmetic
    lo = 0.0 if successes == 0 else max(0.0, (centre - half) / den)
    hi = 1.0 if successes == trials else min(1.0, (centre + half) / den)
    return (lo, hi)


def aggregate(results: list[TrialResult]) -> list[dict]:
    """Per (level, method, sweep value): trials, safety rate, mean success, min-distance quartiles."""
    groups: dict = {}
    for r in results:
        key = (r.spec.level_m, r.spec.method, r.spec.sweep_value)
        groups.setdefault(key, []).append(r)
    rows = []
    for (level, method, sv), rs in sorted(
        groups.items(), key=lambda kv: (kv[0][0], METHODS.index(kv[0][1]), kv[0][2] or 0)
    ):
        md = np.array([r.min_distance_m for r in rs])
        safe = sum(r.safe for r in rs)
        rows.append(
            {
                "level_m": level,
                "method": method,
                "sweep_value": sv,
                "trials": len(rs),
                "safety_rate_percent": 100.0 * safe / len(rs),
                "safety_ci95_percent": [100.0 * v for v in wilson_interval(safe, len(rs))],
                "outside_bounds_percent": float(
                    100 * sum(r.outside_bounds_estimates for r in rs) / max(1, sum(r.estimates for r in rs))
                ),
                "success_percent": float(np.mean([r.success_percent for r in rs])),
                "min_distance_median_m": float(np.median(md)),
                "min_distance_quartiles_m": [float(np.quantile(md, 0.25)), float(np.quantile(md, 0.75))],
                "modified_percent": float(100 * sum(r.modified_steps for r in rs) / max(1, sum(r.steps for r in rs))),
            }
        )
    return rows


def build_maps(out_dir, force: bool = False) -> dict:
    """The raw and the inflated gate maps the filter uses, built into ``out_dir/maps``.

    The standard gate grid at 0.05 m, and that map inflated by the simulator's perception
    error bounds (translation along the gate axes, yaw). Returns the DistanceMaps as
    ``{"raw": ..., "inflated": ...}``.
    """
    from ..gate import STANDARD_BOUNDS_M
    from ..maps.build import build_map
    from ..maps.inflate import PoseBounds, inflate_map
    from ..maps.sample import DistanceMap
    from .simulator import SimConfig

    sim = SimConfig()
    raw, inflated = _map_paths(Path(out_dir))
    raw.parent.mkdir(parents=True, exist_ok=True)
    build_map(raw, bounds_m=STANDARD_BOUNDS_M, resolution_m=0.05, force=force)
    inflate_map(
        raw, PoseBounds(translation_m=sim.translation_bound_m, yaw_deg=sim.yaw_bound_deg), out=inflated, force=force
    )
    return {"raw": DistanceMap.load(raw), "inflated": DistanceMap.load(inflated)}


def _map_paths(out_dir: Path) -> tuple[Path, Path]:
    return out_dir / "maps" / "gate.h5", out_dir / "maps" / "gate-inflated.h5"


def run_experiment(
    cfg: ExperimentConfig,
    out_dir,
    jobs: int = 1,
    dask_address: str | None = None,
    force: bool = False,
    progress_factory=None,
    resume: bool = False,
) -> dict:
    """Run every trial, write ``results.json``, the maps, the per-trial logs and the figures into ``out_dir``.

    Without ``force``, an output that exists already is refused (OutputExistsError) before any work.
    Each trial is written as it finishes (its log and ``trials/<name>.json``, see :mod:`.resume`),
    so a stopped run leaves whole trials only; with ``resume`` those that verify are kept, the
    others flown, and the maps reused if they load. ``results.json`` and the figures are written last.
    """
    from ..atomic import atomic_path
    from ..errors import OutputExistsError
    from .figures import figure_names, write_figures
    from .resume import kept_trials, record_path

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("out_dir must be a folder", out_dir, parameter="out_dir")
    if jobs < 1:
        raise InputError(f"jobs must be >= 1, got {jobs}", parameter="jobs")
    specs = trial_specs(cfg)
    log_dir = out_dir / "logs"
    outputs = [out_dir / "results.json", *_map_paths(out_dir), *(log_dir / f"{s.name}.mcap" for s in specs)]
    outputs += [record_path(out_dir, s.name) for s in specs]
    outputs += [out_dir / name for name in figure_names(cfg)]
    if not (force or resume):
        for p in outputs:
            if p.exists():
                raise OutputExistsError(p)
    overwrite = force or resume
    out_dir.mkdir(parents=True, exist_ok=True)
    kept = kept_trials(out_dir, specs) if resume else {}
    maps = _existing_maps(out_dir) if resume else None
    if maps is None:
        maps = build_maps(out_dir, overwrite)
    todo = [i for i in range(len(specs)) if i not in kept]
    advance = progress_factory(len(todo)) if progress_factory else None
    ran = _fly_written(specs, todo, maps, jobs, dask_address, advance, out_dir, overwrite)
    results = [kept[i] if i in kept else ran[i] for i in range(len(specs))]
    rows = aggregate(results)
    figures = write_figures(out_dir, cfg, results, rows, force=overwrite)
    summary = {
        "config": {**asdict(cfg), "all_methods": list(cfg.all_methods)},
        "aggregate": rows,
        "trials": [
            {
                **{
                    k: v
                    for k, v in asdict(r).items()
                    if k not in ("spec", "log_bytes", "trajectory_m", "gates_m", "gate_yaws_rad")
                },
                **asdict(r.spec),
                "log": f"logs/{r.log_name}",
            }
            for r in results
        ],
        "figures": [str(p.name) for p in figures],
    }
    with atomic_path(out_dir / "results.json", force=overwrite) as tmp:
        tmp.write_text(json.dumps(summary, indent=2, default=float))
    return {**summary, "resumed": {"kept": len(kept), "flown": len(todo)}} if resume else summary


def _fly_written(specs, todo, maps, jobs, dask_address, progress, out_dir, force) -> dict:
    """Fly the trials ``todo`` (indexes into ``specs``), each written as it finishes: index -> result."""
    from ..executor import run_tasks
    from .resume import write_trial

    results = run_tasks(
        run_trial,
        [specs[i] for i in todo],
        maps,
        jobs=jobs,
        dask_address=dask_address,
        progress=progress,
        on_result=lambda _, r: write_trial(out_dir, r, force),
    )
    return dict(zip(todo, results))


def _existing_maps(out_dir: Path) -> dict | None:
    """The maps of an earlier run in ``out_dir``, if both load; else None (they are built again)."""
    from ..errors import SbcError
    from ..maps.sample import DistanceMap

    raw, inflated = _map_paths(out_dir)
    try:
        return {"raw": DistanceMap.load(raw), "inflated": DistanceMap.load(inflated)}
    except (SbcError, OSError):
        return None
