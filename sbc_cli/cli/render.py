"""What the commands print: JSON for scripts, rich lines and tables for people, progress bars on stderr.

Each ``show_*`` takes a command's result and either prints it as JSON on stdout (``as_json``)
or renders it on ``console``.
"""

from __future__ import annotations

import json
from pathlib import Path

from rich.markup import escape

__all__ = [
    "progress_bar",
    "show_build",
    "show_inflate",
    "show_plot",
    "show_query",
    "show_replay",
    "show_simulation",
    "show_experiment",
    "show_inspection",
    "show_warmup_step",
    "show_warmup",
    "render_query",
    "render_inspection",
]


def progress_bar(label: str, console, *, disable: bool, counts: bool = False):
    """A transient bar on ``console`` (stderr): ``label``, the bar, percent (or ``M/N`` with ``counts``), time left."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskProgressColumn,
        TextColumn,
        TimeRemainingColumn,
    )

    done = MofNCompleteColumn() if counts else TaskProgressColumn()
    return Progress(
        TextColumn(label), BarColumn(), done, TimeRemainingColumn(), console=console, transient=True, disable=disable
    )


def _print_json(info, **kwargs) -> None:
    print(json.dumps(info, indent=2, **kwargs))


# ----------------------------------------------------------------------------- build-map, inflate, plot-field


def show_build(result, mesh_out: Path | None, console, as_json: bool) -> None:
    """``sbc build-map``'s report of a :class:`~sbc_cli.maps.build.BuildResult`."""
    g = result.grid
    if as_json:
        _print_json(
            {
                "map": str(result.path),
                "source": result.source,
                "shape": list(g.shape),
                "nodes": g.size,
                "distance_range_m": [result.distance_min_m, result.distance_max_m],
                "notes": list(result.notes),
                "xdmf": None if result.xdmf is None else str(result.xdmf),
                "mesh_out": None if mesh_out is None else str(mesh_out),
            }
        )
        return
    console.print(
        f"wrote [bold]{result.path}[/]: {g.shape[0]}x{g.shape[1]}x{g.shape[2]} = {g.size:,} nodes at "
        f"{g.resolution_m[0]:g} m, distance {result.distance_min_m:.3f} .. {result.distance_max_m:.3f} m "
        f"({', '.join(result.notes)})",
        highlight=False,
    )
    if result.xdmf is not None:
        console.print(f"wrote [bold]{result.xdmf}[/] (open it in ParaView)", highlight=False)
    if mesh_out is not None:
        console.print(f"wrote [bold]{mesh_out}[/]", highlight=False)


def show_inflate(r, console, as_json: bool) -> None:
    """``sbc inflate``'s report of an :class:`~sbc_cli.maps.inflate.InflateResult`."""
    if as_json:
        _print_json(
            {
                "map": str(r.path),
                "error_bound_m": r.error_bound_m,
                "rotation_samples": list(r.samples),
                "distance_range_m": [r.distance_min_m, r.distance_max_m],
                "mesh_out": None if r.mesh_out is None else str(r.mesh_out),
            }
        )
        return
    console.print(
        f"wrote [bold]{r.path}[/]: worst-case distance {r.distance_min_m:.3f} .. {r.distance_max_m:.3f} m, "
        f"conservative, at most {r.error_bound_m:.4f} m below the exact worst case "
        f"(rotation samples roll/pitch/yaw {r.samples[0]}/{r.samples[1]}/{r.samples[2]})",
        highlight=False,
    )
    if r.mesh_out is not None:
        console.print(f"wrote [bold]{r.mesh_out}[/] (inflated gate surface)", highlight=False)


def show_plot(r, console) -> None:
    """``sbc plot-field``'s line about a :class:`~sbc_cli.filter.field.PlotResult`."""
    console.print(
        f"wrote [bold]{r.path}[/]: {r.panels} panels, {r.positions} positions, {r.crosses} unsafe in every direction",
        highlight=False,
    )


# ----------------------------------------------------------------------------- query


def show_query(info: dict, console, as_json: bool) -> None:
    """``sbc query``'s report of :func:`~sbc_cli.filter.query.query`'s dict."""
    if as_json:
        _print_json(info)
    else:
        render_query(info, console)


def _fmt_query(v) -> str:
    if isinstance(v, list):
        return ", ".join(f"{x:.4f}" for x in v)
    return f"{v:.4f}" if isinstance(v, float) else str(v)


def render_query(info: dict, console) -> None:
    """The query dict as a two-column table: position, d, grad, h, the certificate row, the commands."""
    from rich.table import Table

    t = Table(title=f"sbc query {escape(info['map'])}", show_header=False, title_justify="left")
    t.add_column("key", style="bold")
    t.add_column("value")
    for key in ("position_m", "position_gate_m", "in_map", "collision", "d_m", "d_estimate_m", "grad", "h_m2"):
        t.add_row(key, escape(_fmt_query(info[key])))
    t.add_row("certificate", escape(info["row"]["text"]) if info["row"] else "(in collision: escape along grad)")
    for key in ("nominal_mps", "safe_mps", "status", "margin"):
        t.add_row(key, escape(_fmt_query(info[key])))
    console.print(t)


# ----------------------------------------------------------------------------- replay, simulate, experiment


def show_replay(reports, console, as_json: bool) -> None:
    """``sbc replay``'s report of its :class:`~sbc_cli.replay.run.ReplayReport` list."""
    if as_json:
        from dataclasses import asdict

        _print_json([asdict(r) for r in reports], default=float)
    else:
        _replay_tables(reports, console)


def _replay_tables(reports, console) -> None:
    """What was not checked first (it changes what the rest means), then one rich table: a row per
    log (and the gate breakdown of a single log), then the skipped messages."""
    from rich.table import Table

    from ..replay.report import unchecked_summary

    for r in reports:
        name = escape(Path(r.log).name)
        if r.unchecked_error is not None:
            console.print(f"[bold red]NOT CHECKED[/] {name}: {escape(r.unchecked_error)}", highlight=False)
        elif r.checked_steps < r.commands:
            console.print(f"[bold yellow]PARTLY CHECKED[/] {name}: {escape(unchecked_summary(r))}", highlight=False)

    t = Table(title="sbc replay", title_justify="left")
    for col in (
        "log",
        "steps",
        "checked",
        "modified",
        "infeasible",
        "mean |u*-u~|",
        "max |u*-u~|",
        "min d (m)",
        "min h",
        "collisions",
    ):
        t.add_column(col)

    def fmt(v, f="{:.3f}"):
        return "-" if v is None else f.format(v)

    for r in reports:
        style = "bold red" if r.checked_steps == 0 else "bold yellow" if r.checked_steps < r.commands else ""
        checked = f"{r.checked_steps} of {r.commands} ({r.checked_percent:.1f}%)"
        t.add_row(
            escape(Path(r.log).name),
            str(r.steps),
            f"[{style}]{checked}[/]" if style else checked,
            f"{r.modified_steps} ({r.modified_percent:.1f}%)",
            str(r.infeasible_steps),
            fmt(r.mean_correction_mps),
            fmt(r.max_correction_mps),
            fmt(r.min_distance_m) + ("" if r.min_distance_time_s is None else f" @ {r.min_distance_time_s:.2f} s"),
            fmt(r.min_h),
            "-" if not r.truth else f"{r.truth['collisions']} (clearance {r.truth['min_clearance_m']:.3f} m)",
        )
    console.print(t)
    if len(reports) == 1 and reports[0].per_gate:
        g = Table(title="per gate", title_justify="left")
        for col in ("gate", "steps in view", "in its map", "modified", "min d (m)", "true clearance (m)"):
            g.add_column(col)
        truth = reports[0].truth.get("per_gate", {}) if reports[0].truth else {}
        for gid, v in reports[0].per_gate.items():
            tc = truth.get(gid, {}).get("min_clearance_m")
            g.add_row(
                gid,
                str(v["steps_in_view"]),
                str(v.get("steps_in_map", "-")),
                str(v["modified_steps"]),
                fmt(v["min_distance_m"]),
                fmt(tc),
            )
        console.print(g)
    for r in reports:
        prefix = f"{escape(Path(r.log).name)}: " if len(reports) > 1 else ""
        for topic, reasons in r.skipped_messages.items():
            counts = ", ".join(f"{n} {why}" for why, n in reasons.items())
            console.print(f"{prefix}skipped messages on {escape(topic)}: {counts}", highlight=False)
    for r in reports:  # (warnings reach the user through the warnings module, once)
        if r.output:
            console.print(f"wrote [bold]{escape(r.output)}[/]", highlight=False)


def show_simulation(out: Path, s, console, as_json: bool) -> None:
    """``sbc simulate``'s report of a :class:`~sbc_cli.sim.simulator.SimulationSummary`."""
    if as_json:
        _print_json({"log": str(out), **s._asdict()}, default=str)
        return
    console.print(
        f"wrote [bold]{out}[/]: {s.steps} steps, {s.gates_passed} gates passed, {s.gates_missed} missed, "
        f"{s.collisions} collisions, min gate distance {s.min_distance_m:.3f} m, "
        f"track {s.track_length_m:.1f} m, {s.size_bytes / 1024:.0f} KiB",
        highlight=False,
    )


def show_experiment(summary: dict, out: Path, console, as_json: bool) -> None:
    """``sbc experiment``'s aggregate: JSON, or one table row per difficulty, method and sweep value."""
    if as_json:
        _print_json(summary["aggregate"])
        return
    from rich.table import Table

    t = Table(title=f"sbc experiment ({len(summary['trials'])} trials) -> {out}", title_justify="left")
    for col in ("difficulty", "method", "sweep", "trials", "safe %", "success %", "min d median (m)", "modified %"):
        t.add_column(col)
    for r in summary["aggregate"]:
        t.add_row(
            f"{r['level_m']:g}",
            r["method"],
            "-" if r["sweep_value"] is None else f"{r['sweep_value']:g}",
            str(r["trials"]),
            f"{r['safety_rate_percent']:.0f}",
            f"{r['success_percent']:.1f}",
            f"{r['min_distance_median_m']:.3f}",
            f"{r['modified_percent']:.1f}",
        )
    console.print(t)
    if "resumed" in summary:
        r = summary["resumed"]
        console.print(f"resumed: kept {r['kept']} finished trials, flew {r['flown']}", highlight=False)
    console.print(f"wrote {out}/results.json, {', '.join(summary['figures'])} and logs/", highlight=False)


# ----------------------------------------------------------------------------- inspect


def show_inspection(info: dict, console, as_json: bool) -> None:
    """``sbc inspect``'s report of :func:`~sbc_cli.cli.inspect.inspect_path`'s dict."""
    if as_json:
        _print_json(info, default=str)
    else:
        render_inspection(info, console)


def render_inspection(info: dict, console) -> None:
    """An inspection dict as rich tables: one key/value table (nested keys dotted), then a table per list of
    dicts (a log's channels, its TF frames), then a log's suggested replay command and what it lacks."""
    from rich.table import Table

    table = Table(title=f"{info.get('kind', '')} {info.get('path', '')}", show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")

    def add(prefix: str, value):
        if isinstance(value, dict) and value and prefix not in ("provenance",):
            for k, v in value.items():
                add(f"{prefix}.{k}" if prefix else k, v)
        else:
            table.add_row(escape(prefix), escape(_fmt(value)))

    def rows_of(value) -> bool:
        return isinstance(value, list) and bool(value) and all(isinstance(r, dict) for r in value)

    tables = {key: value for key, value in info.items() if rows_of(value)}
    after = ("suggested_command", "missing")
    for key, value in info.items():
        if key in ("kind", "path") or key in tables or key in after:
            continue
        add(key, value)
    console.print(table)
    for key, rows in tables.items():
        sub = Table(title=key.replace("_", " "), title_justify="left")
        for col in rows[0]:
            sub.add_column(escape(str(col)))
        for row in rows:
            sub.add_row(*(escape(_fmt(row.get(col))) for col in rows[0]))
        console.print(sub)
    if info.get("suggested_command"):
        console.print("suggested replay:", style="bold")
        console.print(f"  {escape(info['suggested_command'])}", highlight=False, soft_wrap=True)
    for line in info.get("missing") or ():
        console.print(f"  {escape(line)}", highlight=False)


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(v)}" for k, v in value.items()) or "{}"
    return str(value)


def show_warmup_step(step, console) -> None:
    """One line per step of ``sbc warmup`` as it ends: its name, time and kernels compiled."""
    what = f"{step.compiled} kernels compiled" if step.compiled else "cached already"
    console.print(f"  {step.name:<24} {step.seconds:6.1f} s  {what}", highlight=False)


def show_warmup(steps, cache_dir, console, as_json: bool) -> None:
    """``sbc warmup``'s summary: total time and kernels compiled, and the cache folder."""
    total_s = sum(s.seconds for s in steps)
    compiled = sum(s.compiled for s in steps)
    if as_json:
        _print_json(
            {
                "cache_dir": str(cache_dir),
                "seconds": total_s,
                "compiled": compiled,
                "steps": [s._asdict() for s in steps],
            }
        )
        return
    what = f"compiled {compiled} kernels" if compiled else "every kernel was cached already"
    console.print(f"warmed up in {total_s:.1f} s: {what}, cache {cache_dir}", highlight=False)
