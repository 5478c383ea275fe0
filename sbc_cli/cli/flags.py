"""Library parameter -> command-line flag: the one table, and the rewrite of error messages with it.

Library errors name Python parameters (``translation_m must be >= 0``,
``SbcError(..., parameter="translation_m")``); the CLI shows them as the flags the user typed
(``--translation-m must be >= 0``). The rule, per command, outside quoted values (``'...'``,
``"..."``, e.g. a repr of what the user passed):

* the error's ``parameter`` is replaced wherever it appears as a whole word;
* in an :class:`~sbc_cli.errors.InputError` (an error about the inputs), so is every other
  parameter of the command's table that has an underscore (``inner_m``, ``max_age_s``: a
  snake_case name is never an ordinary word). One-word parameters (``body``, ``jobs``) are
  replaced only as the error's ``parameter``, since elsewhere they are ordinary words; so are
  the names a command's messages also list as values (``--sweep radius_m=...``).

Names a command has no flag for are left as they are.
"""

from __future__ import annotations

import re

from ..errors import InputError, SbcError

__all__ = ["PARAMETER_FLAGS", "flag_for", "message_with_flags", "error_text"]

# the safety filter's options, in every command that filters (FilterConfig's field names)
_FILTER = {
    "gamma_per_s": "--gamma",
    "radius_m": "--radius-m",
    "alpha_mps": "--alpha-mps",
    "noise_box_mps": "--noise-box-mps",
    "noise_ball_mps": "--noise-ball-mps",
}

#: command -> {library parameter: flag}, for every parameter a command has a flag for.
PARAMETER_FLAGS: dict[str, dict[str, str]] = {
    "build-map": {
        "out": "--out",
        "resolution_m": "--resolution-m",
        "padding_m": "--padding-m",
        "bounds_m": "--bounds-m",
        "gate": "--gate",
        "outer_m": "--outer-m",
        "inner_m": "--inner-m",
        "depth_m": "--depth-m",
        "package_path": "--package-path",
        "package_paths": "--package-path",
        "asset_roots": "--asset-root",
        "model": "--model",
        "link": "--link",
        "scale": "--scale",
        "units": "--units",
        "normal_axis": "--normal-axis",
        "center": "--center",
        "pole": "--pole",
        "mesh_out": "--mesh-out",
        "xdmf": "--xdmf",
        "force": "--force",
    },
    "inflate": {
        "out": "--out",
        "translation_m": "--translation-m",
        "yaw_deg": "--yaw-deg",
        "pitch_deg": "--pitch-deg",
        "roll_deg": "--roll-deg",
        "spherical": "--spherical",
        "range_m": "--range-m",
        "tolerance_m": "--tolerance-m",
        "mesh": "--mesh",
        "mesh_out": "--mesh-out",
        "xdmf": "--xdmf",
        "force": "--force",
    },
    "plot-field": {
        "out": "--out",
        "plane": "--plane",
        "at_m": "--at-m",
        "step_m": "--step-m",
        "velocity_mps": "--velocity",
        "directions": "--directions",
        "sphere": "--sphere",
        "nominal_mps": "--nominal",
        "compare": "--compare",
        "dpi": "--dpi",
        "cmap": "--cmap",
        "force": "--force",
        **_FILTER,
    },
    "query": {
        "nominal_mps": "--nominal",
        "gate_pose": "--gate-pose",
        **_FILTER,
    },
    "replay": {
        "map_path": "--map",
        "out": "--out",
        "report_path": "--report",
        "plot_path": "--plot",
        "out_dir": "--out-dir",
        "cmd_frame": "--cmd-frame",
        # message types and times (s5-msgs)
        "cmd_field": "--cmd-field",
        # TF (issue 13, item 2)
        "pose_frame": "--pose-frame",
        "gate_frames": "--gate-frames",
        "world_frame": "--world-frame",
        "time_source": "--time",
        "max_age_s": "--max-age-s",
        "body": "--body",
        "closed_loop": "--closed-loop",
        "jobs": "--jobs",
        "dask_address": "--dask",
        "force": "--force",
        # no false all-clear (issue 13, item 0)
        "allow_unchecked": "--allow-unchecked",
        **_FILTER,
        # track files and several maps (s5-track)
        "track": "--track",
        "maps": "--map",
    },
    "simulate": {
        "out_path": "--out",
        "difficulty_m": "--difficulty",
        "laps": "--laps",
        "seed": "--seed",
        "encoding": "--encoding",
        "rate_hz": "--rate-hz",
        "force": "--force",
    },
    "experiment": {
        "out_dir": "-o",
        "tracks": "--tracks",
        "laps": "--laps",
        "levels_m": "--levels",
        "methods": "--methods",
        "seed": "--seed",
        "jobs": "--jobs",
        "dask_address": "--dask",
        "lookahead": "--lookahead",
        "sweep": "--sweep",
        "gamma_per_s": "--gamma",
        "radius_m": "--radius-m",
        "alpha_mps": "--alpha-mps",
        "noise_ball_mps": "--noise-ball-mps",
        "force": "--force",
        # issue 16: dynamics, tracks, policies, perception errors
        "dynamics": "--dynamics",
        "vehicle": "--vehicle",
        "physics_hz": "--physics-hz",
        "rate_hz": "--control-hz",
        "control_hz": "--control-hz",
        "accel_limit_mps2": "--accel-limit",
        "track": "--track",
        "policy": "--policy",
        "noise": "--noise",
        "noise_model": "--noise",
        "noise_corr_s": "--noise-corr-s",
        "bound_violations": "--bound-violations",
        "bound_excess": "--bound-excess",
        "body": "--body",
        "resume": "--resume",
    },
    "inspect": {},
    "warmup": {},
}

# snake_case parameters a command's messages also list as values the user types
# (``--sweep radius_m=0.2,0.3``): replaced only as the error's own parameter
_ALSO_VALUES = {
    "experiment": frozenset(
        {"radius_m", "alpha_mps", "noise_ball_mps", "noise_corr_s", "bound_violations", "bound_excess"}
    )
}

# a quoted value, not a word: 'x' after a space or bracket (an apostrophe, as in map's, follows a letter)
_QUOTED = re.compile(r"""((?<!\w)'[^']*'|(?<!\w)"[^"]*")""")


def flag_for(command: str, parameter: str) -> str | None:
    """The flag of ``parameter`` in ``command``, or None if the command has none for it."""
    return PARAMETER_FLAGS.get(command, {}).get(parameter)


def message_with_flags(message: str, command: str, parameter: str | None = None, *, anywhere: bool = True) -> str:
    """``message`` with ``parameter`` (and, if ``anywhere``, the command's snake_case parameters) as flags."""
    table = PARAMETER_FLAGS.get(command, {})
    names = set()
    if anywhere:
        names = {n for n in table if "_" in n} - _ALSO_VALUES.get(command, frozenset())
    if parameter in table:
        names.add(parameter)
    if not names:
        return message
    # a whole word: not part of a longer name, a flag (--x), an attribute (a.x) or a path (a/x)
    alternatives = "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True))
    word = re.compile(rf"(?<![\w./-])({alternatives})(?![\w-])")
    parts = _QUOTED.split(message)  # odd items are the quoted values
    return "".join(part if i % 2 else word.sub(lambda m: table[m[1]], part) for i, part in enumerate(parts))


def error_text(exc: SbcError, command: str) -> str:
    """The one line the CLI prints for ``exc`` (without ``error:``): its path, then its message with flags."""
    detail = getattr(exc, "detail", None)
    if detail is None:  # a subclass that did not go through SbcError.__init__
        return str(exc)
    text = message_with_flags(detail, command, getattr(exc, "parameter", None), anywhere=isinstance(exc, InputError))
    return f"{exc.path}: {text}" if exc.path is not None else text
