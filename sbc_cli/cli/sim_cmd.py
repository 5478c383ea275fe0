"""``sbc simulate`` and ``sbc experiment``."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Annotated

import typer

from .. import interrupts
from ..errors import InputError
from . import guards, render
from .app import command, console, err_console
from .options import (
    ALPHA_MPS,
    GAMMA,
    NOISE_BALL_MPS,
    RADIUS_M,
    AlphaMps,
    Gamma,
    NoiseBallMps,
    RadiusM,
    floats,
)

# ----------------------------------------------------------------------------- simulate


@command("simulate")
def simulate_cmd(
    out: Annotated[Path, typer.Option("-o", "--out", help="Output flight log (.mcap).")] = Path("samples/log.mcap"),
    difficulty: Annotated[
        float, typer.Option("--difficulty", help="Largest offset between consecutive gate centres (m).")
    ] = 1.0,
    laps: Annotated[int, typer.Option("--laps", help="Laps of the 8-gate track.")] = 3,
    seed: Annotated[int, typer.Option("--seed", help="Seeds the track and all noise.")] = 0,
    encoding: Annotated[
        str, typer.Option("--encoding", help="'json' (Foxglove JSON schemas) or 'ros2' (CDR).")
    ] = "json",
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="Control, perception and log rate (Hz).")] = 20.0,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
):
    """Fly a stand-in policy around a generated racing track and write the flight log (the sample log's source)."""
    from ..sim.simulator import simulate

    if laps < 1:
        raise InputError(f"--laps must be >= 1, got {laps}")
    guards.check("--seed", seed)
    s = simulate(out, difficulty_m=difficulty, laps=laps, seed=seed, encoding=encoding, force=force, rate_hz=rate_hz)
    render.show_simulation(out, s, console, as_json)


# ----------------------------------------------------------------------------- experiment


@command("experiment")
def experiment_cmd(
    out: Annotated[Path, typer.Option("-o", "--out", help="Output folder.")] = Path("results"),
    tracks: Annotated[int, typer.Option("--tracks", help="Tracks per difficulty level.")] = 10,
    laps: Annotated[int, typer.Option("--laps", help="Laps per trial.")] = 3,
    levels: Annotated[str, typer.Option("--levels", help="Difficulty levels (m), comma-separated.")] = "0,0.5,1,1.5",
    methods: Annotated[
        str, typer.Option("--methods", help="nominal, sbc, sbc-uncertainty (comma-separated).")
    ] = "nominal,sbc,sbc-uncertainty",
    seed: Annotated[int, typer.Option("--seed", help="Seeds every track and noise draw.")] = 0,
    jobs: Annotated[int, typer.Option("--jobs", help="Parallel processes.")] = 2,
    dask: Annotated[
        str | None, typer.Option("--dask", help="Run the trials on this Dask scheduler (tcp://host:port).")
    ] = None,
    lookahead: Annotated[
        int, typer.Option("--lookahead", help="2: also filter against the gate after next (a 4th method).")
    ] = 1,
    sweep: Annotated[
        str | None,
        typer.Option(
            "--sweep",
            help="NAME=v1,v2,...: a grid of filter settings (gamma, radius_m, alpha_mps, noise_ball_mps) "
            "or perception errors (noise_corr_s, bound_violations, bound_excess).",
        ),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="2 tracks, 1 lap, levels 0 and 1.5: well under a minute.")
    ] = False,
    gamma: Gamma = GAMMA,
    radius_m: RadiusM = RADIUS_M,
    alpha_mps: AlphaMps = ALPHA_MPS,
    noise_ball_mps: NoiseBallMps = NOISE_BALL_MPS,
    # --- issue 16: dynamics, tracks, policies, perception errors (one block) ---
    dynamics: Annotated[
        str, typer.Option("--dynamics", help="first-order (fast) or rotorpy (a quadrotor; needs the sim extra).")
    ] = "first-order",
    vehicle: Annotated[str, typer.Option("--vehicle", help="rotorpy vehicle: crazyflie or hummingbird.")] = "crazyflie",
    physics_hz: Annotated[float, typer.Option("--physics-hz", help="rotorpy physics rate (Hz, >= 100).")] = 100.0,
    control_hz: Annotated[float, typer.Option("--control-hz", help="Policy, perception and filter rate (Hz).")] = 20.0,
    accel_limit: Annotated[
        float,
        typer.Option("--accel-limit", help="rotorpy velocity loop's horizontal acceleration limit (m/s^2; 0: none)."),
    ] = 8.0,
    track: Annotated[str, typer.Option("--track", help="loop, sharp, pole or dense (docs/experiment.md).")] = "loop",
    policy: Annotated[str, typer.Option("--policy", help="Nominal policy: pursuit or corner.")] = "pursuit",
    noise: Annotated[str, typer.Option("--noise", help="Perception errors: uniform (gate axes) or spherical.")] = (
        "uniform"
    ),
    noise_corr_s: Annotated[
        float, typer.Option("--noise-corr-s", help="Correlation time of the errors (s; 0: independent draws).")
    ] = 0.0,
    bound_violations: Annotated[
        float, typer.Option("--bound-violations", help="Fraction of estimates beyond the assumed bounds.")
    ] = 0.0,
    bound_excess: Annotated[
        float, typer.Option("--bound-excess", help="How far beyond: up to this fraction of the bound.")
    ] = 0.5,
    body: Annotated[
        str | None, typer.Option("--body", help="Collision body: sphere:R or box:SX,SY,SZ (default sphere:0.25).")
    ] = None,
    # --- end of the issue 16 block ---
    force: Annotated[bool, typer.Option("--force", help="Overwrite results in the folder.")] = False,
    resume: Annotated[
        bool,
        typer.Option("--resume", help="Continue a stopped run in the folder: keep its finished trials, fly the rest."),
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the aggregate as JSON.")] = False,
):
    """Reproduce the paper's experiments: safety and success of the policy with and without the filter.

    Each trial is written as it finishes. A run stopped by Ctrl-C, SIGTERM or an error keeps its
    finished trials (whole files only) and says so; ``--resume`` then keeps those that verify and
    flies the rest. A folder this run created is removed again if no trial finished.
    """
    from ..sim.experiment import ExperimentConfig, run_experiment

    guards.check("--seed", seed)
    guards.check("--jobs", jobs)
    for flag, value in (
        ("--gamma", gamma),
        ("--radius-m", radius_m),
        ("--alpha-mps", alpha_mps),
        ("--noise-ball-mps", noise_ball_mps),
    ):
        guards.check(flag, value)
    sweep_spec = None
    if sweep is not None:
        name, eq, values = sweep.partition("=")
        if not eq:
            raise InputError(f"--sweep must be NAME=v1,v2,..., got {sweep!r}")
        sweep_spec = (name.strip(), tuple(floats(values, None, "--sweep")))
        guards.check_sweep(*sweep_spec)
    if quick:
        tracks, laps, levels = 2, 1, "0,1.5"
    # --- issue 16 block ---
    from ..replay.truth import parse_body

    if body is not None:
        guards.check_all("--body", parse_body(body).size_m)
    sim_options = dict(
        dynamics=dynamics, vehicle=vehicle, physics_hz=physics_hz, control_hz=control_hz,
        accel_limit_mps2=accel_limit if accel_limit > 0 else None, track=track, policy=policy, noise_model=noise,
        noise_corr_s=noise_corr_s, bound_violations=bound_violations, bound_excess=bound_excess, body=body or "",
    )  # fmt: skip
    # --- end of the issue 16 block ---
    cfg = ExperimentConfig(
        tracks=tracks, laps=laps, levels_m=tuple(floats(levels, None, "--levels")),
        methods=tuple(m.strip() for m in methods.split(",") if m.strip()), seed=seed, gamma_per_s=gamma,
        radius_m=radius_m, alpha_mps=alpha_mps, noise_ball_mps=noise_ball_mps, lookahead=lookahead,
        sweep=sweep_spec, **sim_options,
    )  # fmt: skip
    with render.progress_bar("trials", err_console, disable=as_json or not err_console.is_terminal, counts=True) as bar:
        task = None

        def factory(total):
            nonlocal task
            task = bar.add_task("trials", total=total)
            return lambda: (bar.advance(task), interrupts.check())

        # a stopped run keeps its finished trials (whole files) for --resume; a folder this run
        # created is removed again if none finished: nothing half-done is left
        created = guards.make_output_folder(out)
        try:
            summary = run_experiment(
                cfg, out, jobs=jobs, dask_address=dask, force=force, progress_factory=factory, resume=resume
            )
        except BaseException:
            finished = _finished_trials(out)
            if finished:
                warnings.warn(
                    f"{out}: kept {finished} finished trials (whole files); run the same command with --resume "
                    "to fly the rest",
                    stacklevel=1,
                )
            else:
                guards.remove_created_folder(created)
            raise
    render.show_experiment(summary, out, console, as_json)


def _finished_trials(out: Path) -> int:
    """How many trial records a stopped experiment left in ``out`` (see ``sim.resume``)."""
    from ..sim.resume import TRIALS_FOLDER

    try:
        return sum(1 for p in (out / TRIALS_FOLDER).iterdir() if p.suffix == ".json" and not p.name.startswith("."))
    except OSError:
        return 0
