"""``sbc replay``: a logged flight through the safety filter, offline.

The log is read and resampled at its command times (:mod:`.align`: which pose and gate
estimates each command is filtered with), the commands are filtered block by block, and
the safe command is written back in the frame (and message type) of the input
(:mod:`.output`), beside a report (:mod:`.report`), the true clearance where the log has
the true gate poses (:mod:`.truth`) and a figure (:mod:`.plot`).
"""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, UncheckedError
from ..frames import quaternion_wxyz_from_xyzw
from .align import Aligned, active_poses, align
from .report import ReplayReport, summarize
from .track import check_map_name, flight_with_track, read_track
from .truth import BodyShape, truth_clearance

__all__ = [
    "GateStats",
    "FilteredSteps",
    "check_cmd_frame",
    "filter_aligned",
    "replay_log",
    "replay_many",
    "map_paths_by_name",
    "check_maps_given",
    "load_maps",
    "describe_maps",
]


_ACCEPT = "allow_unchecked accepts a replay that checked nothing"


@dataclass(frozen=True)
class GateStats:
    """What the replay keeps of one gate: steps in view, modified steps where its row binds, the
    smallest distance in view (m, clipped at 0; inf if never in view), and the steps in view
    where the drone lies inside the gate's map grid."""

    steps_in_view: int
    modified_steps: int
    min_distance_m: float
    steps_in_map: int = 0


@dataclass(frozen=True)
class FilteredSteps:
    """The filter over a whole aligned log (k steps), as the replay keeps it.

    ``result`` is a FilterResult with the per-step fields (``u`` (k, 3), ``modified``,
    ``feasible``, ``status``, ``margin``); its ``d``, ``grad`` and ``h`` are None: per gate
    and step they would be most of the replay's memory. ``correction_mps`` (k,) is
    |u* - u~|; ``d_min`` and ``h_min`` (k,) are, per step, the smallest distance (clipped at 0)
    and the smallest finite h over the gates in view (NaN: none; h is -inf in collision,
    those steps are counted by their status instead); ``gates`` one GateStats per gate.

    ``binding_gate_id`` (k,) int64 is, per step, the id of the gate whose row binds: the least
    slack a.u* - b of its certificate row at the safe command among the gates in view (the row
    that sets ``margin``; a gate in collision binds first; ties: the first gate in id order),
    -1 where no gate is in view. ``in_view_steps`` counts the steps with at least one gate in
    view, ``checked_steps`` those with at least one gate in view whose map grid holds the
    drone (see :func:`filter_aligned`).
    """

    result: object
    correction_mps: np.ndarray
    d_min: np.ndarray
    h_min: np.ndarray
    gates: tuple[GateStats, ...]
    binding_gate_id: np.ndarray | None = None
    in_view_steps: int = 0
    checked_steps: int = 0


def filter_aligned(filt, al: Aligned) -> FilteredSteps:
    """The SafetyFilter ``filt`` over the aligned log ``al``, block by block, reduced to what the replay reports.

    A step is *checked* when at least one gate is in view (a fresh estimate, or a fixed gate)
    and the drone lies inside that gate's map grid (``BatchFilterResult.in_map``): its row then
    comes from the map's stored distances. A gate in view with the drone outside its grid
    still gives a row, from the map's outside-the-box lower bound (distance to the box plus
    the smallest distance on its boundary, see :mod:`sbc_cli.maps.sample`); it is sound, but
    it knows nothing of the gate's shape, and a replay whose drone never enters any gate's
    grid is most likely a frame or topic error: those steps are not counted as checked.
    """
    from ..filter.barrier import FilterResult

    k, G = al.gate_active.shape
    u, status, margin = np.empty((k, 3)), np.empty(k, np.int8), np.empty(k)
    modified, feasible = np.empty(k, bool), np.empty(k, bool)
    corr, d_min, h_min = np.empty(k), np.empty(k), np.empty(k)
    binding, ids = np.full(k, -1, np.int64), np.asarray(al.gate_ids, dtype=np.int64)
    in_map, viewed, checked = np.zeros(G, np.int64), 0, 0  # (the coverage of the report)
    in_view, bound, closest = np.zeros(G, np.int64), np.zeros(G, np.int64), np.full(G, np.inf)
    maps = al.gate_map if getattr(filt, "maps", None) is not None and al.gate_map else None
    blocks = filt.filter_blocks(al.position_m, al.u_nominal_world, active_poses(al), active=al.gate_active, maps=maps)
    for b, r in blocks:
        act = al.gate_active[b]
        u[b], status[b], margin[b] = r.u, r.status, r.margin
        modified[b], feasible[b] = r.modified, r.feasible
        corr[b] = np.linalg.norm(r.u - al.u_nominal_world[b], axis=1)
        with np.errstate(invalid="ignore"):
            d = np.where(act & ~np.isnan(r.d), np.maximum(r.d, 0.0), np.inf)  # (n, G): gates in view only
            h = np.where(act & np.isfinite(r.h), r.h, np.inf)
        d_min[b], h_min[b] = d.min(axis=1, initial=np.inf), h.min(axis=1, initial=np.inf)
        np.minimum(closest, d.min(axis=0, initial=np.inf), out=closest)
        in_view += act.sum(axis=0)
        mapped = act & r.in_map
        in_map += mapped.sum(axis=0)
        checked += int(mapped.any(axis=1).sum())
        if G:
            slack, tight = _row_slack(r, act, filt.config)
            bound += (r.modified[:, None] & tight).sum(axis=0)
            seen = act.any(axis=1)
            viewed += int(seen.sum())
            binding[b] = np.where(seen, ids[np.argmin(slack, axis=1)], -1)
    d_min[np.isinf(d_min)] = np.nan
    h_min[np.isinf(h_min)] = np.nan
    r = FilterResult(u=u, modified=modified, feasible=feasible, status=status, margin=margin, d=None, grad=None, h=None)
    gates = tuple(GateStats(int(n), int(m), float(c), int(s)) for n, m, c, s in zip(in_view, bound, closest, in_map))
    return FilteredSteps(r, corr, d_min, h_min, gates, binding, viewed, checked)


def _row_slack(r, active: np.ndarray, config) -> tuple[np.ndarray, np.ndarray]:
    """Per gate, the slack a.u* - b of its row at the safe command, (n, G): +inf for a gate not in
    view, -inf in collision; and (n, G) bool: the row is tight (or the gate in collision)."""
    from ..filter.barrier import sbc_rows

    slack = np.full(active.shape, np.inf)
    tight = np.zeros(active.shape, dtype=bool)
    step, gate = np.nonzero(active)  # the rows of gates in view only
    d = r.d[step, gate]
    A, b = sbc_rows(np.where(d >= 0, d, 0.0)[:, None], r.grad[step, gate][:, None], config)
    s = np.einsum("ni,ni->n", A[:, 0], r.u[step]) - b[:, 0]
    tol = 1e-7 * (1.0 + np.abs(b[:, 0]))
    collide = d < 0
    tight[step, gate] = (s <= tol) | collide
    s[collide] = -np.inf
    slack[step, gate] = s
    return slack, tight


def _closed_loop(filt, al: Aligned) -> np.ndarray:
    """Re-integrate x[k+1] = x[k] + dt u*[k] from the first pose, filtering the logged nominal at the new x."""
    from ..frames import GatePose

    k = len(al.time_ns)
    x = np.empty((k, 3))
    x[0] = al.position_m[0]
    dt = np.diff(al.time_ns) / 1e9
    gp, gq = al.gate_position_m, al.gate_quat_wxyz  # dense views, built once
    several = getattr(filt, "maps", None) is not None and al.gate_map
    for i in range(k - 1):  # sequential by nature: each state depends on the last command
        live = np.flatnonzero(al.gate_active[i])
        poses = [GatePose(gp[i, j], gq[i, j]) for j in live]
        if poses:
            maps = [al.gate_map[j] for j in live] if several else None
            r = filt.filter(x[i : i + 1], al.u_nominal_world[i : i + 1], poses, maps=maps)
            u = r.u[0]
        else:
            u = al.u_nominal_world[i]
        x[i + 1] = x[i] + dt[i] * u
    return x


def check_cmd_frame(cmd_frame: str | None) -> str | None:
    """``"world"`` or ``"body"`` (or None) for a command frame given as that or as a frame name
    (``map``, ``base_link``, ...); InputError for a frame that needs the TF tree."""
    if cmd_frame is None or cmd_frame in ("world", "body"):
        return cmd_frame
    from ..logs.schemas import command_frame

    try:
        return command_frame(cmd_frame, "cmd_frame")
    except ValueError:
        raise InputError(
            f"cmd_frame {cmd_frame!r} is not world, body or a frame name known to be one of them "
            "(map, odom, base_link, ...); other frames need the TF tree",
            parameter="cmd_frame",
        ) from None


def replay_log(
    log_path,
    map_path,
    out=None,
    report_path=None,
    plot_path=None,
    topics=None,
    config=None,
    max_age_s: float = 0.25,
    body: BodyShape | None = None,
    closed_loop: bool = False,
    allow_unchecked: bool = False,
    force: bool = False,
    cmd_frame: str | None = None,
    progress=None,
    track=None,
) -> ReplayReport:
    """Replay ``log_path`` through the filter with the map ``map_path`` (see the module docstring).

    Parameters
    ----------
    log_path : str or Path
        The flight log (.mcap).
    map_path : str or Path, or mapping of str to str or Path
        The distance map (.h5), usually the inflated one; or maps by name (``{"": gate.h5,
        "pole": pole.h5}``), the one named ``""`` serving every object that names no map. Only
        the maps the log's objects use are read; one they use but that is not given is an
        InputError naming it.
    out, report_path, plot_path : str or Path, optional
        The output log (input messages plus safe commands, diagnostics and arrows), the
        report JSON and the figure.
    topics : LogTopics, optional
    config : FilterConfig, optional
    max_age_s : float
        Staleness limit of poses and gate estimates (see :mod:`.align`), and of TF lookups
        (:mod:`sbc_cli.logs.tf`).
    body : BodyShape, optional
        The drone body for the ground-truth check (needs the true gate poses in the log).
    closed_loop : bool
        Also re-integrate the flight with the safe commands.
    allow_unchecked : bool
        Accept a replay in which no command was checked against a gate (:mod:`.report`; the
        report's ``commands`` = ``checked_steps`` + the sum of ``unchecked_steps``): the report
        says so in ``unchecked_error``. Without it such a replay raises
        :class:`~sbc_cli.errors.UncheckedError` before any output is written (a log in which
        no command has a fresh pose raises it in any case: nothing can be replayed).
    force : bool
        Overwrite existing outputs.
    cmd_frame : {"world", "body"}, optional
        The frame of the logged commands, over what their messages say (an unstamped
        ``Twist`` is in the body frame unless this says otherwise).
    progress : callable, optional
        ``progress(done, total)`` is called as the output log is written (steps).
    track : str or Path, optional
        A track file (:mod:`.track`): its gates and objects hold for the whole log, each with
        its map; without true gate poses in the log, its gates are the truth.
    """
    from ..atomic import atomic_path, check_writable
    from ..filter.barrier import FilterConfig, SafetyFilter
    from ..logs import DEFAULT_TOPICS, LogWarning, read_log
    from ..maps.sample import DistanceMap
    from .output import open_output, safe_command_like, write_results
    from .plot import check_plot_path, gate_drawings, gate_shape_from_map, plot_replay
    from .report import complete_report

    if plot_path is not None:
        check_plot_path(plot_path)
    for p in (out, report_path, plot_path):
        if p is not None:
            check_writable(p, force)
    cmd_frame = check_cmd_frame(cmd_frame)
    config = config or FilterConfig()
    topics = topics or DEFAULT_TOPICS
    map_paths = map_paths_by_name(map_path)
    track_read = read_track(track) if track is not None else None
    needed = {o.map: o.id for o in track_read.objects} if track_read is not None else {"": None}
    check_maps_given(map_paths, needed, track_read.path if track_read is not None else None)
    loaded: dict = {}  # the maps are read (and checked) before the log, as with one map
    load_maps(map_paths, needed, DistanceMap.load, loaded)
    if track_read is not None:
        flight = flight_with_track(_read_gates_optional(log_path, topics, read_log, cmd_frame, max_age_s), track_read)
    else:
        flight = read_log(
            log_path, topics, cmd_frame=cmd_frame, max_age_s=max_age_s
        )  # TF lookups go stale as align's poses do
    used = {flight.gate_map.get(int(g), "") for g in np.union1d(flight.gate_id, flight.fixed_gate_id)} or {""}
    check_maps_given(map_paths, {name: None for name in used})  # an estimated gate the track does not list
    dmap = load_maps(map_paths, used, DistanceMap.load, loaded)
    for problem in flight.warnings:
        warnings.warn(f"{log_path}: {problem}", LogWarning, stacklevel=2)
    track_problems = [f"{track_read.path}: {w}" for w in track_read.warnings] if track_read is not None else []
    for problem in track_problems:
        warnings.warn(problem, LogWarning, stacklevel=2)
    # the output's copy of the input runs in a thread while the filter works
    opened = (
        open_output(out, log_path, flight.encoding, flight.metadata, force)
        if out is not None
        else contextlib.nullcontext()
    )
    with opened as copied:
        al = align(flight, max_age_s)
        reasons = flight.skipped_reasons  # the skipped messages by reason, for the report
        t_s = (al.time_ns - flight.start_time_ns) / 1e9
        truth = truth_clearance(flight, body) if body is not None else {}
        cmd_frame, skipped, problems = flight.cmd_frame, flight.skipped, flight.warnings
        like, frame_id = safe_command_like(flight)
        world_frame = flight.world_frame
        if plot_path is not None:  # the gate outlines: true poses from the log, estimates from the alignment
            maps_by_name = dmap if isinstance(dmap, dict) else {name: dmap for name in used}
            truth_poses = (
                flight.truth_gate_id, flight.truth_position_m, quaternion_wxyz_from_xyzw(flight.truth_quat_xyzw),
                [flight.gate_map.get(int(g), "") for g in flight.truth_gate_id],
            )  # fmt: skip
            drawn = gate_drawings(al, truth_poses, {n: gate_shape_from_map(m) for n, m in maps_by_name.items()})
        # past alignment the per-message arrays are not needed: the filter reuses their memory
        del flight
        filt = SafetyFilter(dmap, config)
        filtered = filter_aligned(filt, al)
        rep = summarize(log_path, describe_maps(map_paths), al, t_s, filtered)
        rep.skipped_nonfinite, rep.warnings, rep.truth = dict(skipped), list(problems) + track_problems, truth
        loop = None
        complete_report(rep, reasons, topics)  # the skipped messages by reason; nothing checked: why
        if rep.unchecked_error is not None and not allow_unchecked:
            raise UncheckedError(f"{rep.unchecked_error}; {_ACCEPT}", log_path, parameter="allow_unchecked")
        if closed_loop:
            loop = _closed_loop(filt, al)
            rep.closed_loop = {
                "final_position_m": loop[-1].tolist(),
                "max_deviation_m": float(np.linalg.norm(loop - al.position_m, axis=1).max()),
            }
        if copied is not None:
            k = len(al.time_ns)
            if progress is not None:
                progress(0, k)
            write_results(
                copied(), cmd_frame, like, al, filtered.result, filtered.d_min, filtered.h_min,
                frame_id=frame_id, gate_id=filtered.binding_gate_id, world_frame=world_frame,
            )  # fmt: skip
            if progress is not None:
                progress(k, k)
            rep.output = str(out)
    if plot_path is not None:
        plot_replay(plot_path, al, t_s, filtered, loop, config, force, gates=drawn)
    if report_path is not None:
        with atomic_path(report_path, force=force) as tmp:
            tmp.write_text(json.dumps(asdict(rep), indent=2, default=float))
    return rep


def _read_gates_optional(log_path, topics, read_log, cmd_frame=None, max_age_s=0.25):
    """``read_log``, where the track says where the gates are: a log without the gate topic is read without it."""
    from ..errors import LogError

    try:
        return read_log(log_path, topics, cmd_frame=cmd_frame, max_age_s=max_age_s)
    except LogError as e:
        if topics.gate is None or not e.detail.startswith("no gate messages"):
            raise
    return read_log(log_path, topics._replace(gate=None), cmd_frame=cmd_frame, max_age_s=max_age_s)


def map_paths_by_name(map_path) -> dict[str, Path]:
    """``{name: path}`` of ``replay_log``'s ``map_path``: one path is the default map ``""``."""
    if isinstance(map_path, Mapping):
        if not map_path:
            raise InputError("map_path: no map given", parameter="map_path")
        return {check_map_name(k, "map_path"): Path(v) for k, v in map_path.items()}
    return {"": Path(map_path)}


def check_maps_given(map_paths: dict, used: dict, path=None) -> None:
    """InputError naming the first map name in ``used`` (name -> an object id or None) not in ``map_paths``."""
    for name in sorted(used):
        if name not in map_paths:
            gid = used[name]
            what = "the default map (objects that name none)" if name == "" else f"the map {name!r}"
            whose = f" (object {gid})" if gid is not None else ""
            given = ", ".join(repr(n) if n else "default" for n in map_paths)
            missing = "no default map" if name == "" else f"no {name!r}"
            raise InputError(
                f"{what} is used{whose} but not given: map_path has {missing} (given: {given})",
                path,
                parameter="map_path",
            )


def load_maps(map_paths: dict, used, load, loaded: dict | None = None):
    """The map (one name used) or ``{name: map}`` (several) for ``SafetyFilter``; each file read once
    (``loaded``: resolved path -> map, the files read so far)."""
    loaded = {} if loaded is None else loaded
    maps = {}
    for name in sorted(used):
        p = map_paths[name]
        key = p.resolve() if p.exists() else p
        if key not in loaded:
            loaded[key] = load(p)
        maps[name] = loaded[key]
    return next(iter(maps.values())) if set(maps) == {""} else maps


def describe_maps(map_paths: dict) -> str:
    """The report's ``map``: the path, or ``name=path`` items for several."""
    if set(map_paths) == {""}:
        return str(map_paths[""])
    return ", ".join(str(p) if not n else f"{n}={p}" for n, p in map_paths.items())


def _replay_job(task, _context=None):
    log, kwargs = task
    return replay_log(log, **kwargs)


def replay_many(
    logs,
    map_path,
    out=None,
    report_path=None,
    plot_path=None,
    out_dir=None,
    jobs: int = 1,
    dask_address: str | None = None,
    progress=None,
    allow_unchecked: bool = False,
    **kwargs,
) -> list[ReplayReport]:
    """Replay one log (explicit outputs) or several (outputs named after each log in ``out_dir``).

    Several logs run ``jobs`` at a time in local processes, or on the Dask cluster at
    ``dask_address`` (its workers must see the same paths), through the executor that
    ``sbc experiment`` uses. ``progress(done, total)`` counts steps of a single log, or
    logs of several. Other keyword arguments are those of :func:`replay_log`.

    With several logs every log is replayed and its outputs written; a log in which no
    command was checked says so in its report (``unchecked_error``), and unless
    ``allow_unchecked`` an :class:`~sbc_cli.errors.UncheckedError` naming those logs is raised
    at the end, with every report in its ``reports``.
    """
    from ..executor import run_tasks

    logs = [Path(p) for p in logs]
    if not logs:
        raise InputError("no log given")
    if jobs < 1:
        raise InputError(f"jobs must be >= 1, got {jobs}", parameter="jobs")
    if len(logs) == 1 and out_dir is None and dask_address is None:
        return [
            replay_log(
                logs[0],
                map_path,
                out=out,
                report_path=report_path,
                plot_path=plot_path,
                progress=progress,
                allow_unchecked=allow_unchecked,
                **kwargs,
            )
        ]
    if out is not None or report_path is not None or plot_path is not None:
        raise InputError(
            "with several logs (or on Dask) use out_dir instead of single output paths",
            parameter="out_dir",
        )
    from ..logs.bag import log_name  # a bag's outputs are named after its folder

    if len(set(map(log_name, logs))) != len(logs):
        raise InputError("several logs share a file name; their outputs would collide")
    tasks = []
    for log in logs:
        # every log runs to its end; the unchecked ones are reported together below
        kw = dict(kwargs, map_path=map_path, allow_unchecked=True)
        if out_dir is not None:
            out_dir = Path(out_dir)
            if not out_dir.is_dir():
                raise InputError("out_dir is not a folder", out_dir, parameter="out_dir")
            name = log_name(log)
            kw.update(out=out_dir / f"{name}-safe.mcap", report_path=out_dir / f"{name}-report.json")
        tasks.append((log, kw))
    done = [0]

    def advance():
        done[0] += 1
        if progress is not None:
            progress(done[0], len(tasks))

    reports = run_tasks(_replay_job, tasks, None, jobs=jobs, dask_address=dask_address, progress=advance)
    if jobs > 1 or dask_address:
        from ..logs import LogWarning

        # warnings raised in worker processes do not reach this one: repeat them here
        for rep in reports:
            for problem in rep.warnings:
                warnings.warn(f"{rep.log}: {problem}", LogWarning, stacklevel=2)
    unchecked = [rep for rep in reports if rep.unchecked_error is not None]
    if unchecked and not allow_unchecked:
        if len(unchecked) == 1:
            raise UncheckedError(
                unchecked[0].unchecked_error, unchecked[0].log, parameter="allow_unchecked", reports=reports
            )
        names = ", ".join(Path(rep.log).name for rep in unchecked[:5]) + (", ..." if len(unchecked) > 5 else "")
        raise UncheckedError(
            f"{len(unchecked)} of {len(reports)} logs had no command checked against a gate ({names}; "
            f"each report says why); {_ACCEPT}",
            parameter="allow_unchecked",
            reports=reports,
        )
    return reports
