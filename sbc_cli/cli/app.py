"""The ``sbc`` command line: the typer app, one thin function per command, and the error handling.

A command parses its options (shared ones in ``options``), refuses what ``guards`` refuses
(numbers out of range, an output that is an input) before any work, calls one library function
and hands the result to ``render``. Library code raises :class:`sbc_cli.errors.SbcError`;
:func:`command` alone turns it into a one-line message on stderr, with the library's parameter
names shown as this command's flags (``flags``), and a non-zero exit code (a traceback only with
``--debug``). Usage errors (an unknown option, a value of the wrong type) are one line too, and
Ctrl-C or SIGTERM stop a command with exit code 130 or 143 (``sbc_cli.interrupts``).
"""

from __future__ import annotations

import functools
import os
import sys
import traceback
import warnings
from pathlib import Path
from typing import Annotated

import typer
import typer.core
from rich.console import Console
from rich.markup import escape

from .. import interrupts
from ..errors import InputError, SbcError
from . import guards, render
from .flags import error_text, message_with_flags
from .options import (
    ALPHA_MPS,
    DEPTH_M,
    GAMMA,
    INNER_M,
    NOISE_BALL_MPS,
    NOISE_BOX_MPS,
    OUTER_M,
    RADIUS_M,
    AlphaMps,
    Gamma,
    NoiseBallMps,
    NoiseBoxMps,
    RadiusM,
    filter_config,
    floats,
)


class _OneLineErrors(typer.core.TyperGroup):
    """The app's group: a usage error (an unknown option, a value of the wrong type) is one line as well."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        _state["interrupted"] = False
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except typer.Abort:
            err_console.print("[bold red]aborted[/]", highlight=False)
            sys.exit(1)
        except Exception as exc:
            if not _is_usage_error(exc):
                raise  # a --debug re-raise, or a bug outside any command: the traceback
            if type(exc).__name__ != "NoArgsIsHelpError":  # (that one has shown the help)
                _print_error(_usage_text(exc))
            sys.exit(exc.exit_code)
        if code == 130 and not _state["interrupted"]:
            # a signal outside a command (while the options were parsed): typer made it exit 130
            _print_interrupted()
            try:
                interrupts.check()
            except interrupts.Interrupted as exc:
                code = exc.exit_code  # SIGTERM: 143
        sys.exit(code if isinstance(code, int) else 0)


def _is_usage_error(exc: Exception) -> bool:
    # click's exceptions (typer vendors its own copy of click in recent versions): a message and an exit code
    return (
        not isinstance(exc, SbcError)
        and callable(getattr(exc, "format_message", None))
        and isinstance(getattr(exc, "exit_code", None), int)
    )


def _usage_text(exc: Exception) -> str:
    text = " ".join(exc.format_message().split())
    ctx = getattr(exc, "ctx", None)
    return f"{text} (see '{ctx.command_path} --help')" if ctx is not None else text


app = typer.Typer(
    cls=_OneLineErrors,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Safety barrier certificates around deep control policies: distance maps, inflation, filtering, replay.",
)
console = Console()
if not console.is_terminal:
    # piped or captured output: rich would assume 80 columns and cut the tables' cells
    console = Console(width=140)
err_console = Console(stderr=True)
_state = {"debug": False, "notice": False, "interrupted": False}

#: the status line shown (on a terminal) when a kernel is compiled rather than loaded from the cache
COMPILE_NOTICE = "compiling kernels, first run only (cached afterwards)"


def command(name: str):
    """Register a function as the command ``name``, run so that every failure is one line on stderr.

    SbcError -> ``error: <message with flags>`` and its exit code; Ctrl-C (KeyboardInterrupt) -> 130,
    SIGTERM (:class:`sbc_cli.interrupts.Interrupted`) -> 143, each with ``interrupted (no partial
    output was left)``; an OS error on a named file -> ``error: <file>: <reason>``, 1; any other
    exception (a bug) -> exit code 1; warnings -> one ``warning:`` line each. With ``--debug``
    tracebacks are shown.
    """

    def register(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            _announce_first_compile()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    result = fn(*args, **kwargs)
                except (typer.Exit, typer.Abort):
                    raise
                except BaseException as exc:
                    code = _failure(exc, caught, name)
                    if code is None:  # --debug: the traceback
                        raise
                    raise typer.Exit(code) from None
            _print_warnings(caught, name)
            return result

        return app.command(name)(wrapper)

    return register


def _failure(exc: BaseException, caught, command: str) -> int | None:
    """Print the one line for ``exc`` (and the warnings); its exit code, or None to re-raise (``--debug``).

    An exception after SIGINT or SIGTERM is the interrupt's doing, whatever its type: libraries that
    catch BaseException (trimesh does) turn the interrupt into an error of their own.
    """
    interrupted = exc if isinstance(exc, KeyboardInterrupt) else None
    if interrupted is None and interrupts.requested():
        try:
            interrupts.check()
        except interrupts.Interrupted as pending:
            interrupted = pending
    if interrupted is not None:
        _print_warnings(caught, command)
        if _state["debug"]:
            traceback.print_exception(exc)
        _print_interrupted()
        return getattr(interrupted, "exit_code", 130)
    if _state["debug"] or not isinstance(exc, Exception):
        return None
    if isinstance(exc, BrokenPipeError):
        # stdout's reader went away (``sbc ... --json | head``): nothing to say, and nobody to say it to
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the final flush does not fail again
        return 141  # 128 + SIGPIPE, what a shell reports for a command stopped by a closed pipe
    if isinstance(exc, SbcError):
        _print_warnings(caught, command)
        _print_error(error_text(exc, command))
        return exc.exit_code
    if isinstance(exc, OSError) and exc.filename is not None:
        # the machine's problem, not the input's nor a bug: a folder we may not read, a full disk
        _print_warnings(caught, command)
        _print_error(f"{exc.filename}: {exc.strerror or exc}")
        return 1
    # a bug, not bad input: still one line unless --debug
    _print_error(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
    return 1


def _progress(bar, task):
    """The progress callback of a long library call: moves the bar, and stops the work at a pending interrupt.

    The library calls it between pieces of work (slabs, steps); a Ctrl-C that Python had to drop
    meanwhile (one that arrived in a weakref callback) is raised here (``interrupts.check``).
    """

    def progress(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)
        interrupts.check()

    return progress


def _announce_first_compile() -> None:
    """On a terminal, say once why the first run is slow (stderr only: JSON on stdout stays clean)."""
    if _state["notice"] or not err_console.is_terminal:
        return
    _state["notice"] = True
    from .. import jit

    jit.on_first_compile(lambda: err_console.print(f"[dim]{COMPILE_NOTICE}[/]", highlight=False))


def _print_interrupted() -> None:
    _state["interrupted"] = True
    err_console.print("[bold red]interrupted[/] (no partial output was left)", highlight=False)


def _print_error(text: str) -> None:
    err_console.print(f"[bold red]error:[/] {escape(text)}", highlight=False, soft_wrap=True)


def _print_warnings(caught, command_name: str) -> None:
    for w in caught:
        if issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning)):
            continue
        text = str(w.message)
        # a warning that names the parameters that would fix it (AssetWarning) shows them as flags
        for parameter in getattr(w.message, "parameters", ()):
            text = message_with_flags(text, command_name, parameter, anywhere=False)
        err_console.print(f"[yellow]warning:[/] {escape(text)}", highlight=False, soft_wrap=True)


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks instead of one-line errors.")] = False,
):
    _state["debug"] = debug


# ----------------------------------------------------------------------------- build-map


@command("build-map")
def build_map_cmd(
    mesh: Annotated[
        Path | None,
        typer.Argument(
            help="Mesh (STL, OBJ, PLY, OFF, GLB/GLTF, DAE), URDF, MJCF (.xml) or SDFormat (.sdf, .world); "
            "default: the sample gate."
        ),
    ] = None,
    out: Annotated[Path, typer.Option("-o", "--out", help="Output map (.h5).")] = Path("maps/gate.h5"),
    resolution_m: Annotated[float, typer.Option("--resolution-m", help="Grid spacing (m).")] = 0.05,
    padding_m: Annotated[float, typer.Option("--padding-m", help="Margin around the mesh bounds (m).")] = 1.0,
    bounds_m: Annotated[
        str | None, typer.Option("--bounds-m", help="Explicit box xmin,xmax,ymin,ymax,zmin,zmax (m).")
    ] = None,
    gate: Annotated[
        str | None, typer.Option("--gate", help="Built-in parametric gate instead of a file: 'square'.")
    ] = None,
    outer_m: Annotated[float, typer.Option("--outer-m", help="Square gate: outer edge (m).")] = OUTER_M,
    inner_m: Annotated[float, typer.Option("--inner-m", help="Square gate: opening edge (m).")] = INNER_M,
    depth_m: Annotated[float, typer.Option("--depth-m", help="Square gate: depth along x (m).")] = DEPTH_M,
    pole: Annotated[
        str | None, typer.Option("--pole", help="Built-in vertical pole instead of a file: RADIUS,HEIGHT (m).")
    ] = None,
    package_path: Annotated[
        list[Path] | None,
        typer.Option(
            "--package-path",
            metavar="<path>",
            help="Folder that package:// and model:// references resolve in (repeatable; also an asset root; "
            "GZ_SIM_RESOURCE_PATH and GAZEBO_MODEL_PATH folders are added).",
        ),
    ] = None,
    asset_root: Annotated[
        list[Path] | None,
        typer.Option(
            "--asset-root", metavar="<path>", help="Folder the file's references may also be read in (repeatable)."
        ),
    ] = None,
    model: Annotated[str | None, typer.Option("--model", help="SDFormat: the model to map (a::b if nested).")] = None,
    link: Annotated[
        str | None, typer.Option("--link", help="The URDF link, MJCF body or SDFormat link to map, in its frame.")
    ] = None,
    scale: Annotated[float | None, typer.Option("--scale", help="Metres per unit of the file.")] = None,
    units: Annotated[str | None, typer.Option("--units", help="Units of the file: mm, cm, m or in.")] = None,
    normal_axis: Annotated[
        str, typer.Option("--normal-axis", help="The file's axis of the gate opening's normal (+x, -y, ...), made +x.")
    ] = "+x",
    center: Annotated[
        str, typer.Option("--center", help="origin (keep the file's origin) or bbox (centre its bounding box).")
    ] = "origin",
    mesh_out: Annotated[
        Path | None, typer.Option("--mesh-out", help="Also write the obstacle surface used (e.g. gate.stl).")
    ] = None,
    xdmf: Annotated[bool, typer.Option("--xdmf", help="Write a ParaView XDMF sidecar next to the map.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
):
    """Build the exact signed distance map (ESDF) of a gate mesh, with its gradient."""
    from ..gate import GateSpec
    from ..maps.build import SAMPLE_GATE, build_map
    from .options import asset_options

    guards.check("--resolution-m", resolution_m)
    guards.check("--padding-m", padding_m)
    bounds = floats(bounds_m, 6, "--bounds-m")
    guards.check_all("--bounds-m", bounds)
    spec = None
    if gate is not None:
        if gate != "square":
            raise InputError(f"--gate must be 'square', got {gate!r}")
        for flag, value in (("--outer-m", outer_m), ("--inner-m", inner_m), ("--depth-m", depth_m)):
            guards.check(flag, value)
        spec = GateSpec(outer_m, inner_m, depth_m)
    pole_m = floats(pole, 2, "--pole")
    guards.check_all("--pole", pole_m)
    guards.check("--scale", scale)
    reframed = scale is not None or units is not None or normal_axis != "+x" or center != "origin"
    if (spec is not None or pole_m is not None) and (reframed or model is not None or link is not None):
        raise InputError("--model, --link, --scale, --units, --normal-axis and --center apply to a MESH file")
    asset = asset_options(asset_root, package_path, model, link, scale, units, normal_axis, center)
    source = mesh if mesh is not None or gate is not None or pole_m is not None else SAMPLE_GATE
    guards.check_outputs(
        "build-map",
        {"out": out, "mesh_out": mesh_out, "xdmf": out.with_suffix(".xmf") if xdmf else None},
        {"mesh": source},
    )
    with render.progress_bar("building", err_console, disable=as_json or not err_console.is_terminal) as bar:
        task = bar.add_task("build", total=None)
        try:
            result = build_map(
                out, mesh=mesh, gate=spec, resolution_m=resolution_m, padding_m=padding_m, bounds_m=bounds,
                force=force, xdmf=xdmf, mesh_out=mesh_out, progress=_progress(bar, task),
                asset=asset, pole=None if pole_m is None else tuple(pole_m),
            )  # fmt: skip
        except InputError as exc:
            if exc.parameter != "resolution_m" or "too large" not in exc.detail:
                raise
            hint = "use a coarser --resolution-m, smaller --bounds-m, or --scale/--units if the file is not in metres"
            raise InputError(f"{exc.detail}; {hint}", exc.path, parameter=exc.parameter) from None
    render.show_build(result, mesh_out, console, as_json)


# ----------------------------------------------------------------------------- inflate


@command("inflate")
def inflate_cmd(
    map_path: Annotated[Path, typer.Argument(help="Input map (.h5) from build-map.")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Output map; default <name>-inflated.h5.")] = None,
    translation_m: Annotated[
        str | None, typer.Option("--translation-m", help="Box half-widths dx,dy,dz of the position error (m).")
    ] = None,
    yaw_deg: Annotated[float, typer.Option("--yaw-deg", help="Yaw error half-width (deg).")] = 0.0,
    pitch_deg: Annotated[float, typer.Option("--pitch-deg", help="Pitch error half-width (deg).")] = 0.0,
    roll_deg: Annotated[float, typer.Option("--roll-deg", help="Roll error half-width (deg).")] = 0.0,
    spherical: Annotated[
        str | None,
        typer.Option("--spherical", help="Spherical estimate error r_m,theta_deg,phi_deg (range, azimuth, elevation)."),
    ] = None,
    range_m: Annotated[
        float | None, typer.Option("--range-m", help="Largest range the spherical error applies at (m).")
    ] = None,
    tolerance_m: Annotated[
        float | None,
        typer.Option("--tolerance-m", help="Largest allowed under-estimate (m); default one grid spacing."),
    ] = None,
    mesh: Annotated[
        Path | None, typer.Option("--mesh", help="Gate mesh to inflate instead of the surface stored in the map.")
    ] = None,
    mesh_out: Annotated[
        Path | None, typer.Option("--mesh-out", help="Export the inflated gate surface (e.g. .stl).")
    ] = None,
    xdmf: Annotated[bool, typer.Option("--xdmf", help="Write a ParaView XDMF sidecar.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
):
    """Inflate a map for gate-pose uncertainty: the worst-case distance over all poses within the bounds."""
    from ..maps.inflate import PoseBounds, default_output, inflate_map

    translation = floats(translation_m, 3, "--translation-m")
    sphere = floats(spherical, 3, "--spherical")
    guards.check_all("--translation-m", translation)
    guards.check_all("--spherical", sphere)
    guards.check("--range-m", range_m)
    guards.check("--tolerance-m", tolerance_m)
    target = out if out is not None else default_output(map_path)
    guards.check_outputs(
        "inflate",
        {"out": target, "mesh_out": mesh_out, "xdmf": target.with_suffix(".xmf") if xdmf else None},
        {"map": map_path, "mesh": mesh},
    )
    bounds = PoseBounds(
        translation_m=tuple(translation or (0.0, 0.0, 0.0)),
        yaw_deg=yaw_deg,
        pitch_deg=pitch_deg,
        roll_deg=roll_deg,
        spherical=None if sphere is None else tuple(sphere),
        range_m=range_m,
    )
    r = inflate_map(
        map_path,
        bounds,
        out=out,
        mesh=mesh,
        tolerance_m=tolerance_m,
        force=force,
        mesh_out=mesh_out,
        xdmf=xdmf,
        progress=lambda done, total: interrupts.check(),
    )
    render.show_inflate(r, console, as_json)


# ----------------------------------------------------------------------------- plot-field


@command("plot-field")
def plot_field_cmd(
    map_path: Annotated[Path, typer.Argument(help="Map (.h5).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Figure (.png, .pdf or .svg).")] = Path("field.png"),
    plane: Annotated[str, typer.Option("--plane", help="xy, yz, xz or both (xy over yz).")] = "both",
    at_m: Annotated[float, typer.Option("--at-m", help="Offset of each plane along its normal (m).")] = 0.0,
    step_m: Annotated[float, typer.Option("--step-m", help="Arrow spacing (m).")] = 0.25,
    velocity: Annotated[float, typer.Option("--velocity", help="|u| of the sampled actions (m/s).")] = 1.0,
    directions: Annotated[int, typer.Option("--directions", help="Sampled directions per position.")] = 32,
    sphere: Annotated[
        bool, typer.Option("--sphere", help="Sample directions on the sphere, not in the plane.")
    ] = False,
    nominal: Annotated[
        str | None,
        typer.Option("--nominal", help="Nominal command ux,uy,uz: draw it (red) and the filter's output."),
    ] = None,
    compare: Annotated[
        Path | None, typer.Option("--compare", help="A second map drawn beside, same colour scale.")
    ] = None,
    gamma: Gamma = GAMMA,
    radius_m: RadiusM = RADIUS_M,
    alpha_mps: AlphaMps = ALPHA_MPS,
    noise_box_mps: NoiseBoxMps = NOISE_BOX_MPS,
    noise_ball_mps: NoiseBallMps = NOISE_BALL_MPS,
    dpi: Annotated[int, typer.Option("--dpi", help="Raster resolution.")] = 150,
    cmap: Annotated[
        str, typer.Option("--cmap", help="Matplotlib colour map of the distance (default: light greys).")
    ] = "Greys_r",
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output.")] = False,
):
    """Draw safe-action arrow fields over planes of a map, like the paper's Figs. 1 and 2."""
    from ..filter.field import plot_field
    from ..maps.format import read_attrs

    guards.check("--step-m", step_m)
    guards.check("--velocity", velocity)
    guards.check("--directions", directions)
    nominal_mps = floats(nominal, 3, "--nominal")
    guards.check_all("--nominal", nominal_mps)
    config = filter_config(gamma, radius_m, alpha_mps, noise_box_mps, noise_ball_mps)
    guards.check_outputs("plot-field", {"out": out}, {"map": map_path, "compare": compare})
    # the number of arrows, from the maps' headers (no arrays read)
    grids = {p: read_attrs(p)[0] for p in (map_path, compare) if p is not None}
    guards.check_field_size(grids, ["xy", "yz"] if plane == "both" else [plane], step_m, directions)
    r = plot_field(
        map_path, out, plane=plane, at_m=at_m, step_m=step_m, velocity_mps=velocity, directions=directions,
        sphere=sphere, config=config, nominal_mps=nominal_mps, compare=compare, dpi=dpi, force=force,
        cmap=cmap,
    )  # fmt: skip
    render.show_plot(r, console)


# ----------------------------------------------------------------------------- query


@command("query")
def query_cmd(
    map_path: Annotated[Path, typer.Argument(help="Map (.h5).")],
    x: Annotated[float, typer.Argument(help="Robot position x (m, world frame).")],
    y: Annotated[float, typer.Argument(help="y (m).")],
    z: Annotated[float, typer.Argument(help="z (m).")],
    nominal: Annotated[str | None, typer.Option("--nominal", help="Nominal command ux,uy,uz (m/s, world).")] = None,
    gate_pose: Annotated[
        str | None,
        typer.Option(
            "--gate-pose", help="Gate pose in the world: px,py,pz,yaw_deg or px,py,pz,qw,qx,qy,qz (default: identity)."
        ),
    ] = None,
    gamma: Gamma = GAMMA,
    radius_m: RadiusM = RADIUS_M,
    alpha_mps: AlphaMps = ALPHA_MPS,
    noise_box_mps: NoiseBoxMps = NOISE_BOX_MPS,
    noise_ball_mps: NoiseBallMps = NOISE_BALL_MPS,
    estimate: Annotated[
        bool, typer.Option("--estimate", help="Use the trilinear estimate, not the certified lower bound.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
):
    """Print d, grad, h, the certificate row and the filtered command at one position."""
    from ..filter.query import query

    guards.check_all("X Y Z", (x, y, z))
    nominal_mps = floats(nominal, 3, "--nominal")
    guards.check_all("--nominal", nominal_mps)
    pose = floats(gate_pose, None, "--gate-pose")
    guards.check_gate_pose(pose)
    config = filter_config(gamma, radius_m, alpha_mps, noise_box_mps, noise_ball_mps, certified=not estimate)
    info = query(map_path, (x, y, z), nominal_mps, pose, config)
    render.show_query(info, console, as_json)


# ----------------------------------------------------------------------------- replay, simulate, experiment
# defined beside this module; they register themselves on ``app`` here, in the help's order
from . import replay_cmd, sim_cmd  # noqa: E402, F401

# ----------------------------------------------------------------------------- inspect


@command("warmup")
def warmup_cmd(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
):
    """Compile every kernel into the cache once (after an install, in a Docker build step), so that
    no later run waits for a first compile. Prints each step, its time and the cache folder."""
    from .. import jit
    from ..warmup import warm_up

    steps = warm_up(progress=None if as_json else lambda step: render.show_warmup_step(step, err_console))
    render.show_warmup(steps, jit.cache_dir(), console, as_json)


@command("inspect")
def inspect_cmd(
    path: Annotated[
        Path, typer.Argument(help="A map (.h5), or a flight log: .mcap, .db3, a rosbag2 folder or its metadata.yaml.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", help="Also the full rosbag2 metadata of a bag.")] = False,
):
    """Print a map's metadata, grid, distance range and provenance, or a log's channels, TF frames and the
    suggested `sbc replay` command."""
    from .inspect import inspect_path

    render.show_inspection(inspect_path(path, verbose=verbose), console, as_json)


def _redeliver_dropped_interrupts(unraisable) -> None:
    """An interrupt Python dropped (raised in a ``__del__`` or a weakref callback) is delivered again.

    Instead of ``Exception ignored in ...`` and a run that goes on, the signal is sent again
    10 ms later, to be raised in the code then running, unless ``interrupts.check()`` has raised
    it meanwhile (where the library calls it).
    """
    exc = unraisable.exc_value
    if isinstance(exc, interrupts.Interrupted):
        interrupts.resend_later(exc.signum, 0.01)
        return
    sys.__unraisablehook__(unraisable)


def main():
    """Console-script entry point."""
    interrupts.install()  # SIGINT and SIGTERM raise Interrupted: outputs are cleaned up, exit 130 / 143
    sys.unraisablehook = _redeliver_dropped_interrupts
    try:
        app(prog_name="sbc")
    except SystemExit as exc:
        if _state["interrupted"]:
            _leave_now(exc.code)
        raise


def _leave_now(code) -> None:
    """Exit after an interrupt without the interpreter's teardown: with numba/LLVM loaded and a
    worker pool forked it takes seconds (1.7 s of 2 s of an interrupted experiment). Every cleanup
    of ours has run by now (``with`` / ``finally``); the atexit handlers are run here."""
    import atexit

    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is not None:
        run_exit_handlers()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code if isinstance(code, int) else 1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
