"""``sbc replay``: its options (topics, frames, maps, track) and the checks made before any work."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError, UncheckedError
from . import guards, render
from .app import _progress, command, console, err_console
from .options import (
    ALPHA_MPS,
    GAMMA,
    NOISE_BALL_MPS,
    NOISE_BOX_MPS,
    RADIUS_M,
    AlphaMps,
    Gamma,
    NoiseBallMps,
    NoiseBoxMps,
    RadiusM,
    filter_config,
)

# ----------------------------------------------------------------------------- replay


def _reports_before_unchecked(fn):
    """``sbc replay`` of several logs some of which checked nothing: their reports first, then the error line."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except UncheckedError as exc:
            if exc.reports:
                render.show_replay(exc.reports, console, kwargs.get("as_json", False))
            raise

    return wrapper


@command("replay")
@_reports_before_unchecked
def replay_cmd(
    logs: Annotated[
        list[Path], typer.Argument(help="Flight log(s): .mcap, .db3, a rosbag2 folder or its metadata.yaml.")
    ],
    map_specs: Annotated[
        list[str] | None,
        typer.Option(
            "--map",
            help="Map (.h5), usually the inflated one, for every object that names none (default "
            "maps/gate-inflated.h5); repeat as --map NAME=PATH for the maps a track names (e.g. pole=maps/pole.h5).",
        ),
    ] = None,
    track: Annotated[
        list[Path] | None,
        typer.Option(
            "--track", help="Track file (sbc TOML/YAML or an lsy_drone_racing level): gates for the whole log."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("-o", "--out", help="Output log with safe commands (one log only).")
    ] = None,
    report: Annotated[Path | None, typer.Option("--report", help="Summary JSON (one log only).")] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Trajectory figure (.png/.pdf/.svg, one log only).")
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out-dir", help="With several logs: write <name>-safe.mcap and <name>-report.json here."),
    ] = None,
    # -- message types (one value each unless said: given twice is an error, not the last one kept)
    pose_topic: Annotated[
        list[str] | None, typer.Option("--pose-topic", help="Drone pose topic. [default: /drone/pose]")
    ] = None,
    cmd_topic: Annotated[
        list[str] | None, typer.Option("--cmd-topic", help="Velocity command topic. [default: /policy/cmd]")
    ] = None,
    gate_topic: Annotated[
        list[str] | None,
        typer.Option(
            "--gate-topic",
            help="Gate pose topic; repeatable, globs ('/gates/*/pose': the id is the trailing integer of "
            "what * matched). [default: /perception/gate and /perception/gate/gate_*]",
        ),
    ] = None,
    # TF trees (issue 13, item 2): list options so that a second value is refused, not kept silently
    pose_frame: Annotated[
        list[str] | None,
        typer.Option("--pose-frame", help="The drone pose is the TF transform world -> this frame (e.g. base_link)."),
    ] = None,
    gate_frames: Annotated[
        list[str] | None,
        typer.Option(
            "--gate-frames", help="TF frames that are the gates, a glob (e.g. 'gate_*'; id: trailing integer)."
        ),
    ] = None,
    world_frame: Annotated[
        list[str] | None,
        typer.Option("--world-frame", help="TF world frame (default: world, else map, else the tree's root)."),
    ] = None,
    truth_topic: Annotated[
        list[str] | None, typer.Option("--truth-topic", help="True gate poses. [default: /truth/gates]")
    ] = None,
    cmd_frame: Annotated[
        list[str] | None,
        typer.Option("--cmd-frame", help="Command frame over the messages': world, body or a frame name."),
    ] = None,
    cmd_field: Annotated[
        list[str] | None,
        typer.Option("--cmd-field", help="Dotted path of the command's 3-vector in any message type, e.g. velocity."),
    ] = None,
    time_source: Annotated[
        list[str] | None,
        typer.Option("--time", help="Message times: log (MCAP log time) or stamp (header.stamp). [default: log]"),
    ] = None,
    max_age_s: Annotated[float, typer.Option("--max-age-s", help="Staleness limit of poses and estimates (s).")] = 0.25,
    body: Annotated[
        str | None, typer.Option("--body", help="Drone body for the ground-truth check: box:SX,SY,SZ or sphere:R.")
    ] = "sphere:0.25",
    closed_loop: Annotated[
        bool, typer.Option("--closed-loop", help="Re-integrate the flight with the safe commands.")
    ] = False,
    jobs: Annotated[int, typer.Option("--jobs", help="Logs replayed in parallel.")] = 1,
    dask: Annotated[
        str | None, typer.Option("--dask", help="Replay on this Dask scheduler (its workers must see the paths).")
    ] = None,
    gamma: Gamma = GAMMA,
    radius_m: RadiusM = RADIUS_M,
    alpha_mps: AlphaMps = ALPHA_MPS,
    noise_box_mps: NoiseBoxMps = NOISE_BOX_MPS,
    noise_ball_mps: NoiseBallMps = NOISE_BALL_MPS,
    force: Annotated[bool, typer.Option("--force", help="Overwrite outputs.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report(s) as JSON.")] = False,
    # no false all-clear (issue 13, item 0)
    allow_unchecked: Annotated[
        bool,
        typer.Option(
            "--allow-unchecked",
            help="Exit 0 even if no command was checked against a gate (the report still says so). Without it "
            "such a replay fails with exit code 3 (with several logs: after every log, if any was unchecked).",
        ),
    ] = False,
):
    """Replay logged flights through the safety filter: where it steps in, by how much, and how close each gate came.

    A command is checked when at least one gate is in view (a fresh estimate) with the drone inside that gate's
    map grid; the summary counts the others by reason (stale pose, no gate estimate, no fresh estimate, outside
    every map) and the skipped messages by topic and reason. A replay that checked no command is an error.
    """
    from ..logs import DEFAULT_TOPICS, LogTopics
    from ..replay import parse_body, replay_many

    guards.check("--max-age-s", max_age_s)
    guards.check("--jobs", jobs)
    pose_topic = _one("--pose-topic", pose_topic, "/drone/pose")
    cmd_topic = _one("--cmd-topic", cmd_topic, "/policy/cmd")
    truth_topic = _one("--truth-topic", truth_topic, "/truth/gates")
    cmd_frame = _one("--cmd-frame", cmd_frame, None)
    cmd_field = _one("--cmd-field", cmd_field, None)
    time_source = _one("--time", time_source, "log")
    gates = tuple(t for t in (gate_topic or DEFAULT_TOPICS.gate) if t)
    shape = parse_body(body) if body else None
    guards.check_all("--body", shape.size_m if shape else None)
    config = filter_config(gamma, radius_m, alpha_mps, noise_box_mps, noise_ball_mps)
    map_path, track_path = _replay_maps(map_specs), _one("--track", track, None)
    _check_replay_outputs(logs, map_path, out, report, plot, out_dir, dask, track_path)
    topics = LogTopics(
        pose=pose_topic,
        command=cmd_topic,
        gate=(gates[0] if len(gates) == 1 else gates) or None,
        truth=truth_topic or None,
        cmd_field=cmd_field,
        time_source=time_source,
        pose_frame=_one("--pose-frame", pose_frame, None),
        gate_frames=_one("--gate-frames", gate_frames, None),
        world_frame=_one("--world-frame", world_frame, None),
    )
    disable = as_json or not err_console.is_terminal
    with render.progress_bar("replaying", err_console, disable=disable, counts=True) as bar:
        task = bar.add_task("replay", total=None)
        reports = replay_many(
            logs, map_path, out=out, report_path=report, plot_path=plot, out_dir=out_dir, topics=topics,
            allow_unchecked=allow_unchecked,
            config=config, max_age_s=max_age_s, body=shape, closed_loop=closed_loop,
            force=force, cmd_frame=cmd_frame, jobs=jobs, dask_address=dask,
            progress=_progress(bar, task), track=track_path,
        )  # fmt: skip
    render.show_replay(reports, console, as_json)


# --map PATH (the default map) and --map NAME=PATH (a track's named maps), --track FILE
_DEFAULT_REPLAY_MAP = Path("maps/gate-inflated.h5")


def _replay_maps(specs: list[str] | None) -> dict[str, Path]:
    """``{name: path}`` of the ``--map`` values, the default map under ``""`` (maps/gate-inflated.h5 unless given)."""
    import re

    maps: dict[str, Path] = {}
    for spec in specs or []:
        name, eq, rest = spec.partition("=")
        # NAME=PATH when the part before '=' is a map name (no '/' or '.h5'): a path may hold '=' too
        if eq and re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name) and rest:
            key, path = name, rest
        else:
            key, path = "", spec
        if key in maps:
            which = "--map PATH (the default map)" if key == "" else f"--map {key}=..."
            raise InputError(f"{which} is given twice", parameter="map_path")
        maps[key] = Path(path)
    maps.setdefault("", _DEFAULT_REPLAY_MAP)
    return maps


def _one(flag: str, values: list[str] | None, default):
    """The one value of an option that takes one (typer would keep the last one silently)."""
    if not values:
        return default
    if len(values) > 1:
        raise InputError(
            f"{flag} was given {len(values)} times ({', '.join(repr(str(v)) for v in values)}); it takes one value"
        )
    return values[0]


def _check_replay_outputs(logs, map_path, out, report, plot, out_dir, dask, track=None) -> None:
    """Refuse outputs that are inputs (logs, the maps, the track) or each other, explicit or named in ``--out-dir``."""
    from ..logs.bag import log_files, log_name

    inputs = {"map_path" if not name else f"map {name}": p for name, p in map_path.items()}
    inputs["track"] = track
    if len(logs) == 1 and out_dir is None and dask is None:
        files = {f"log file {f.name}": f for f in log_files(logs[0])}  # the storage files of a bag
        guards.check_outputs(
            "replay", {"out": out, "report_path": report, "plot_path": plot}, {"log": logs[0], **files, **inputs}
        )
        return
    guards.check_output_folder(out_dir)
    if out_dir is None:
        return
    for i, log in enumerate(logs):
        inputs[f"log {i + 1}" if len(logs) > 1 else "log"] = log
        inputs.update({f"log file {f.name}": f for f in log_files(log)})
    derived = [out_dir / f"{log_name(log)}-{kind}" for log in logs for kind in ("safe.mcap", "report.json")]
    for path in derived:
        guards.check_outputs("replay", {"out_dir": path}, inputs)
