"""What the CLI refuses before any work: numbers out of their sane range, an output that is an input.

Every numeric option has a documented range (``LIMITS``, listed in docs/reliability.md). Where
the library already checks a side of it (``--gamma > 0``, ``--yaw-deg < 180``) the library's
check and message stay; the CLI adds what the library has no natural check for: an upper bound
where a huge value means unbounded work or memory, or overflows (``--max-age-s 1e300``), and
finiteness where nothing checks it. Each refusal is an :class:`~sbc_cli.errors.InputError`
naming the flag, so the CLI prints one line and exits 2.

Outputs are compared with the inputs and with each other after symlinks
(:func:`sbc_cli.atomic.check_distinct_paths`), ``--force`` or not. Output folders are checked
(and, for ``sbc experiment``, created) here, so an OS error on them is one line too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from ..atomic import check_distinct_paths
from ..errors import InputError, SbcError

__all__ = [
    "Limit",
    "LIMITS",
    "MAX_ARROWS",
    "MAX_FIELD_SAMPLES",
    "check",
    "check_all",
    "check_field_size",
    "check_gate_pose",
    "check_sweep",
    "check_outputs",
    "check_output_folder",
    "make_output_folder",
    "remove_created_folder",
]

#: a position or a bound (m): 10 km around the gate; beyond it is a units mistake (mm for m?)
MAX_COORDINATE_M = 1e4
#: the size of an object or a distance (m): a gate, the drone's body, a radius, a pose error
MAX_SIZE_M = 1e3
#: a speed (m/s): commands, speed bounds, process noise
MAX_SPEED_MPS = 1e3


@dataclass(frozen=True)
class Limit:
    """The sane range of one option: ``lo <= value <= hi`` (``|value| <= hi`` with ``magnitude``).

    ``lo = None``: the library checks the lower side and NaN with its own message, and the CLI
    only refuses values above ``hi`` (and positive values below ``smallest``). ``library``
    describes what the library checks itself (alone, when ``hi`` is None); ``note`` says why
    the bound is where it is.
    """

    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    integer: bool = False
    magnitude: bool = False
    smallest: float | None = None
    library: str = ""
    note: str = ""

    def check(self, value, option: str) -> None:
        """Raise InputError naming ``option`` if ``value`` is outside the range."""
        if self.hi is None:
            return
        try:
            v = float(value)
        except OverflowError:  # an int beyond any float
            v = math.inf if value > 0 else -math.inf
        unit = f" {self.unit}" if self.unit else ""
        if self.magnitude:
            if not (math.isfinite(v) and abs(v) <= self.hi):
                raise InputError(f"{option} values must be finite and within ±{_num(self.hi)}{unit}, got {_num(value)}")
            return
        if self.lo is None:
            if v > self.hi:  # NaN and the lower side: the library's check
                raise InputError(f"{option} must be at most {_num(self.hi)}{unit}, got {_num(value)}")
            if self.smallest is not None and 0 < v < self.smallest:
                raise InputError(f"{option} must be at least {_num(self.smallest)}{unit}, got {_num(value)}")
            return
        if not (math.isfinite(v) and self.lo <= v <= self.hi):
            kind = "a whole number" if self.integer else "a finite number"
            raise InputError(
                f"{option} must be {kind} from {_num(self.lo)} to {_num(self.hi)}{unit}, got {_num(value)}"
            )


def _num(v) -> str:
    """1,000 / 0.0001 / 1e+300: whole numbers with thousands separators, the rest as %g."""
    if isinstance(v, int) and abs(v) >= 10**15:  # (an int may be beyond any float)
        digits = str(abs(v))
        return f"{'-' if v < 0 else ''}{digits[0]}.{digits[1:3]}e+{len(digits) - 1}"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e15):
        return f"{int(v):,}"
    return f"{v:g}"


_COORD = Limit(-MAX_COORDINATE_M, MAX_COORDINATE_M, "m", magnitude=True, note="10 km around the gate")
_SPEED = Limit(None, MAX_SPEED_MPS, "m/s", library="> 0", note="no drone flies faster")
_SEED = Limit(0, 2**32 - 1, integer=True, note="a 32-bit unsigned seed")

#: flag -> its range, for every numeric option of every command (the same flag means the same range)
LIMITS: dict[str, Limit] = {
    # build-map
    "--resolution-m": Limit(1e-4, MAX_SIZE_M, "m", note="finer than 0.1 mm overflows the grid arithmetic"),
    "--padding-m": Limit(None, MAX_COORDINATE_M, "m", library=">= 0"),
    "--bounds-m": _COORD,
    "--outer-m": Limit(None, MAX_SIZE_M, "m", smallest=1e-3, library="> 0, inner < outer"),
    "--inner-m": Limit(None, MAX_SIZE_M, "m", smallest=1e-3, library="> 0, inner < outer"),
    "--depth-m": Limit(None, MAX_SIZE_M, "m", smallest=1e-3, library="> 0"),
    "--scale": Limit(1e-6, 1e6, library="> 0", note="metres per unit of the file"),
    "--pole": Limit(None, MAX_SIZE_M, "m", smallest=1e-3, library="> 0", note="radius,height"),
    # inflate
    "--translation-m": Limit(None, MAX_SIZE_M, "m", library=">= 0"),
    "--yaw-deg": Limit(library="[0, 180) deg"),
    "--pitch-deg": Limit(library="[0, 180) deg"),
    "--roll-deg": Limit(library="[0, 180) deg"),
    "--spherical": Limit(None, MAX_SIZE_M, library=">= 0, angles < 180 deg", note="r_m in m, angles in deg"),
    "--range-m": Limit(None, MAX_COORDINATE_M, "m", library="> 0, covers the map"),
    "--tolerance-m": Limit(None, MAX_SIZE_M, "m", library="> 0; the rotation samples it needs are bounded"),
    # plot-field
    "--at-m": Limit(library="inside the map"),
    "--step-m": Limit(None, MAX_COORDINATE_M, "m", library="> 0", note="and at most MAX_ARROWS arrows a panel"),
    "--velocity": _SPEED,
    "--directions": Limit(1, 10_000, integer=True, note="and at most MAX_FIELD_SAMPLES samples a panel"),
    "--dpi": Limit(library="10 .. 1200"),
    "--nominal": Limit(-MAX_SPEED_MPS, MAX_SPEED_MPS, "m/s", magnitude=True),
    # the safety filter (plot-field, query, replay, experiment)
    "--gamma": Limit(None, 1e6, "1/s", library="> 0"),
    "--radius-m": Limit(None, MAX_SIZE_M, "m", library=">= 0"),
    "--alpha-mps": Limit(None, MAX_SPEED_MPS, "m/s", library=">= 0"),
    "--noise-box-mps": Limit(None, MAX_SPEED_MPS, "m/s", library=">= 0, not with --noise-ball-mps"),
    "--noise-ball-mps": Limit(None, MAX_SPEED_MPS, "m/s", library=">= 0"),
    # query
    "X Y Z": _COORD,
    "--gate-pose": Limit(
        -MAX_COORDINATE_M,
        MAX_COORDINATE_M,
        "m",
        magnitude=True,
        note="position within 10 km; yaw within ±360 deg; quaternion entries within ±1,000",
    ),
    # replay
    "--max-age-s": Limit(None, 1e6, "s", library="> 0", note="longer than any log: use it to turn staleness off"),
    "--body": Limit(None, MAX_SIZE_M, "m", library="positive sizes"),
    "--jobs": Limit(1, 256, integer=True),
    # simulate
    "--difficulty": Limit(library="0 .. 2 m"),
    "--laps": Limit(library="1 .. 100"),
    "--seed": _SEED,
    "--rate-hz": Limit(library="1 .. 1000 Hz"),
    # experiment
    "--tracks": Limit(library="1 .. 10,000"),
    "--levels": Limit(library="0 .. 2 m each"),
    "--lookahead": Limit(library="1 or 2"),
    "--sweep": Limit(note="each value in the range of the option it sweeps (--gamma, --radius-m, --alpha-mps)"),
    "--physics-hz": Limit(library="100 .. 5000 Hz"),
    "--control-hz": Limit(library="1 .. 1000 Hz"),
    "--accel-limit": Limit(library="0 (none) or 0.5 .. 100 m/s^2"),
    "--noise-corr-s": Limit(library="0 .. 10,000 s"),
    "--bound-violations": Limit(library="0 .. 1"),
    "--bound-excess": Limit(library="(0, 10], a fraction of the bound"),
}

#: arrows in one plot-field panel: beyond it matplotlib takes minutes and the figure is a solid smear
MAX_ARROWS = 250_000
#: arrows x directions in one panel: the margins are that many float64 (20 M: about 0.5 GB of work arrays)
MAX_FIELD_SAMPLES = 20_000_000


def check(option: str, value) -> None:
    """Check one value of ``option`` against :data:`LIMITS` (None passes)."""
    if value is not None:
        LIMITS[option].check(value, option)


def check_all(option: str, values: Iterable | None) -> None:
    """Check every value of a comma-separated ``option`` (None passes)."""
    for v in values or ():
        check(option, v)


def check_gate_pose(values: list[float] | None) -> None:
    """``px,py,pz,yaw_deg`` or ``px,py,pz,qw,qx,qy,qz``: finite, positions within 10 km, yaw within ±360 deg."""
    if not values:
        return
    check_all("--gate-pose", values[:3])
    rest, bound = values[3:], (360.0 if len(values) == 4 else 1e3)
    for v in rest:
        if not (math.isfinite(v) and abs(v) <= bound):
            what = "yaw_deg" if len(values) == 4 else "quaternion entries"
            raise InputError(f"--gate-pose {what} must be finite and within ±{bound:g}, got {v:g}")


def check_sweep(name: str, values: Iterable[float]) -> None:
    """``--sweep NAME=...``: each value within the range of the option NAME stands for."""
    option = {
        "gamma": "--gamma",
        "gamma_per_s": "--gamma",
        "radius_m": "--radius-m",
        "alpha_mps": "--alpha-mps",
        "noise_ball_mps": "--noise-ball-mps",
    }
    if name in option:
        for v in values:
            if not math.isfinite(v):
                raise InputError(f"--sweep {name} values must be finite numbers, got {v:g}")
            check(option[name], v)


def _plane_count(extent_a: float, extent_b: float, step_m: float) -> float:
    # the positions np.arange(lo, hi + 1e-9, step) gives on each axis, without making them (float: no overflow)
    return ((extent_a + 1e-9) // step_m + 1.0) * ((extent_b + 1e-9) // step_m + 1.0)


def check_field_size(grids: Mapping[str, object], planes: Iterable[str], step_m: float, directions: int) -> None:
    """Refuse a plot-field whose panels would hold more than MAX_ARROWS arrows or MAX_FIELD_SAMPLES samples.

    ``grids`` maps each map's path to its Grid; the message names the largest panel and the
    step at which every panel fits.
    """
    from ..filter.field import PLANES

    planes = list(planes)
    if not (math.isfinite(step_m) and step_m > 0) or directions < 1 or any(p not in PLANES for p in planes):
        return  # the library's own message
    cap = min(MAX_ARROWS, MAX_FIELD_SAMPLES // directions)
    worst, fits = None, step_m
    for path, grid in grids.items():
        extent = [float(e) for e in grid.bounds_m[:, 1] - grid.bounds_m[:, 0]]
        for plane in planes:
            (a, b), _ = PLANES[plane]
            n = _plane_count(extent[a], extent[b], step_m)
            if n <= cap:
                continue
            if worst is None or n > worst[0]:
                worst = (n, plane, path)
            step = math.sqrt(extent[a] * extent[b] / cap)
            while _plane_count(extent[a], extent[b], step) > cap:
                step *= 1.01
            fits = max(fits, step)
    if worst is None:
        return
    n, plane, path = worst
    if n > MAX_ARROWS:
        what = f"{_num(n) if math.isfinite(n) else 'more than 1e308'} arrows (at most {MAX_ARROWS:,})"
        advice = f"use --step-m {fits:.3g} or larger"
    else:
        what = f"{_num(n)} arrows x --directions {directions:,} (at most {MAX_FIELD_SAMPLES:,} samples)"
        advice = f"use --step-m {fits:.3g} or larger, or fewer --directions"
    raise InputError(f"--step-m {step_m:g} gives {what} in the {plane} plane of {path}; {advice}")


def check_outputs(command: str, outputs: Mapping[str, Path | None], inputs: Mapping[str, Path | None]) -> None:
    """Refuse an output that resolves to an input or to another output of ``command``, ``--force`` or not.

    Keys are library parameter names (``out``, ``mesh_out``, ``report_path``), shown as the
    command's flags (``flags.PARAMETER_FLAGS``); inputs without a flag (positional arguments)
    by a plain word (``mesh``). The message leads with the output's path and quotes the other
    one where it is spelled differently (a symlink, another relative path).
    """
    outs = [(name, Path(p)) for name, p in outputs.items() if p is not None]
    ins = [(name, Path(p)) for name, p in inputs.items() if p is not None]
    for i, (name, path) in enumerate(outs):
        for other, other_path in ins + outs[:i]:
            try:
                check_distinct_paths({name: path}, {other: other_path})
            except InputError:
                same = "" if str(other_path) == str(path) else f" '{other_path}'"
                raise InputError(
                    f"{_label(command, name)} is the same file as {_label(command, other)}{same}; "
                    "refusing to overwrite it, --force or not",
                    path,
                    parameter=name,
                ) from None


def _label(command: str, name: str) -> str:
    from .flags import flag_for

    flag = flag_for(command, name) or name
    return {"xdmf": f"the {flag} sidecar", "out_dir": f"the output in {flag}"}.get(name, flag)


def _os_error(exc: OSError, path: Path, what: str) -> SbcError:
    return SbcError(f"{what}: {exc.strerror or type(exc).__name__}", path)


def check_output_folder(path: Path | None) -> None:
    """An existing output folder (``--out-dir``): a folder we can look into, or one line naming it."""
    if path is None:
        return
    try:
        ok = Path(path).is_dir()
    except OSError as exc:  # a name too long, a folder we may not look into
        raise _os_error(exc, Path(path), "cannot use the output folder") from exc
    if not ok:
        raise InputError(f"{path}: --out-dir is not a folder")


def make_output_folder(path: Path) -> Path | None:
    """Create the output folder ``path`` (and missing parents); return the topmost folder created, or None.

    A path that exists is left to the command (a folder is used, a file refused). An OS error
    (a read-only parent, a name too long, a parent that is a file) is one line naming the folder.
    """
    path = Path(path)
    try:
        if path.exists():
            return None
        top = path
        while not top.parent.exists() and top.parent != top:
            top = top.parent
        if top.parent.exists() and not top.parent.is_dir():
            raise SbcError("cannot create the output folder: a parent is not a folder", path)
        path.mkdir(parents=True)
    except OSError as exc:
        raise _os_error(exc, path, "cannot create the output folder") from exc
    return top


def remove_created_folder(top: Path | None) -> None:
    """Remove a folder :func:`make_output_folder` created (after a failed or interrupted run); never raises."""
    import shutil

    if top is not None and os.path.isdir(top):
        shutil.rmtree(top, ignore_errors=True)
