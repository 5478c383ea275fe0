"""Track files: where the gates and other objects of a flight are, with their tolerances, for the whole log.

Two formats are read (docs/track-format.md):

* **sbc's own** (TOML or YAML): ``[[gates]]`` and ``[[objects]]`` with ``id``, ``position_m``,
  one of ``yaw_deg`` / ``rpy_rad`` / ``quat_xyzw``, an optional ``map`` (the name of the
  object's distance map; ``""``: the default map) and optional ``bounds`` (``translation_m``,
  ``yaw_deg``: error half-widths along the gate's own axes).
* **lsy_drone_racing's level files** as they are (``config/level*.toml``): ``[[env.track.gates]]``
  ``pos``/``rpy`` (gate ``i`` gets id ``i``, the default map), ``[[env.track.obstacles]]``
  ``pos`` (vertical poles from the ground to ``pos``'s height: obstacle ``i`` gets id
  ``100 + i`` and the map named ``pole``, centred at half the height), and the error bounds
  from ``[env.randomizations.gate_pos]``, ``[env.randomizations.gate_rpy]`` and
  ``[env.randomizations.obstacle_pos]``.

lsy's gate frame is sbc's: lsy_drone_racing (``envs/utils.py``, ``gate_passed``) counts a gate
passed when the drone crosses the plane x = 0 of the gate's frame from -x to +x inside the box
|y|, |z| < size/2, with the frame at the opening's centre (``pos``, "measured from the ground to
the center of the gate"), rotated by ``rpy`` as scipy's extrinsic ``"xyz"`` Euler angles
(``R = Rz(yaw) Ry(pitch) Rx(roll)``, as ``frames.matrix_from_rpy``). That is sbc's gate frame
(centred, opening normal +x), so poses are taken without conversion; the gate *map* must be in
that frame too (build it from lsy's gate model re-framed so that its opening normal is +x).

lsy randomizes a gate as ``pos + f(key)`` and ``rpy + f(key)`` with ``f`` a ``jax.random``
function times ``scale`` plus ``offset`` (``rng_spec2fn``): for ``fn = "uniform"`` the offset is
uniform in ``[minval, maxval]`` (jax's defaults 0 and 1) per world axis (per Euler angle). The
bound kept is the half-width ``max(|lo|, |hi|)`` (symmetric: sbc's bounds are half-widths about
the nominal pose), and the world-axis box is expressed along the gate's axes by its bounding box
``|R|^T h`` (conservative for a yawed gate). Another ``fn`` (``normal``: unbounded) gives unknown
(NaN) bounds and a warning; a level without the section does not move its gates (bounds 0).
``[env.track] randomize = true`` (a new random layout every episode: the file does not say where
the gates are) is refused.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import matrix_from_rpy, quaternion_wxyz_from_rpy, quaternion_wxyz_from_yaw, quaternion_xyzw_from_wxyz

__all__ = [
    "MAX_TRACK_BYTES",
    "MAX_TRACK_OBJECTS",
    "LSY_OBSTACLE_ID_BASE",
    "LSY_OBSTACLE_MAP",
    "TrackObject",
    "Track",
    "read_track",
    "check_map_name",
    "flight_with_track",
]

#: Largest track file read (bytes).
MAX_TRACK_BYTES = 1 << 20
#: Most gates plus objects in one track.
MAX_TRACK_OBJECTS = 1000
#: lsy obstacle ``i`` has the id ``LSY_OBSTACLE_ID_BASE + i`` (gates keep 0, 1, ...).
LSY_OBSTACLE_ID_BASE = 100
#: The map name of lsy's obstacles (vertical poles).
LSY_OBSTACLE_MAP = "pole"
_MAX_ID = 2**31 - 1
_MAX_COORD_M = 1e5
_MAP_NAME = re.compile(r"[A-Za-z0-9_-]{0,64}")


class TrackObject(NamedTuple):
    """One gate or object of a track, in the world frame (ENU).

    ``translation_bound_m`` (3,) and ``rpy_bound_deg`` (3,) are error half-widths along the
    object's own axes and about its roll, pitch, yaw (NaN: unknown).
    """

    id: int
    kind: str  # "gate" or "object"
    position_m: np.ndarray  # (3,)
    quat_xyzw: np.ndarray  # (4,) object-to-world rotation
    map: str  # "" the default map
    translation_bound_m: np.ndarray  # (3,)
    rpy_bound_deg: np.ndarray  # (3,)


class Track(NamedTuple):
    """A track file read: its objects (gates first, in file order) and what was not used."""

    path: Path
    source: str  # "sbc" or "lsy_drone_racing"
    objects: tuple[TrackObject, ...]
    warnings: tuple[str, ...] = ()

    @property
    def map_names(self) -> tuple[str, ...]:
        """The map names the objects use, sorted (``""``: the default map)."""
        return tuple(sorted({o.map for o in self.objects}))


def check_map_name(name, where: str = "map name", path=None) -> str:
    """``name`` as a str, or InputError: letters, digits, ``_ -``, at most 64 characters (``""``: the default)."""
    if not isinstance(name, str) or not _MAP_NAME.fullmatch(name):
        raise InputError(f"{where}: a map name is letters, digits, '_', '-' (at most 64), got {name!r}", path)
    return name


def read_track(path) -> Track:
    """Read a track file (``.toml``, ``.yaml`` / ``.yml``): sbc's format or an lsy_drone_racing level file.

    Raises InputError, one line naming the file and the key, on anything it cannot use.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", path, parameter="track") from None
    if not path.is_file():
        raise InputError("not a file", path, parameter="track")
    if size > MAX_TRACK_BYTES:
        raise InputError(f"{size:,} bytes: larger than the {MAX_TRACK_BYTES:,} a track file may have", path)
    raw = path.read_bytes()
    suffix = path.suffix.lower()
    if suffix == ".toml":
        import tomllib

        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise InputError(f"not valid TOML: {e}", path) from None
        except RecursionError:  # the parser recurses per nesting level
            raise InputError("nested too deeply to be a track file", path) from None
    elif suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(raw.decode("utf-8"))
        except (UnicodeDecodeError, yaml.YAMLError) as e:
            raise InputError(f"not valid YAML: {' '.join(str(e).split())}", path) from None
        except RecursionError:
            raise InputError("nested too deeply to be a track file", path) from None
    else:
        raise InputError(f"unknown file type {suffix!r}: a track file is .toml, .yaml or .yml", path)
    if not isinstance(data, dict):
        raise InputError("a track file is a table of keys (gates, objects, or env.track)", path)
    if isinstance(data.get("env"), dict) and "track" in data["env"]:
        return _read_lsy(data, path)
    if "gates" in data or "objects" in data:
        return _read_sbc(data, path)
    raise InputError("no '[[gates]]' / '[[objects]]' (sbc's format) and no '[env.track]' (lsy_drone_racing)", path)


# ------------------------------------------------------------------------------ sbc's format

_SBC_TOP = {"version", "name", "description", "gates", "objects"}
_SBC_KEYS = {"id", "position_m", "yaw_deg", "rpy_rad", "quat_xyzw", "map", "bounds", "name"}
_ORIENTATION_KEYS = ("yaw_deg", "rpy_rad", "quat_xyzw")


def _read_sbc(data: dict, path: Path) -> Track:
    for key in data:
        if key not in _SBC_TOP:
            raise InputError(f"'{key}': unknown key (expected one of {', '.join(sorted(_SBC_TOP))})", path)
    if "version" in data and (type(data["version"]) is not int or data["version"] != 1):
        raise InputError(f"'version': this sbc reads track format version 1, got {data['version']!r}", path)
    objects = []
    for section, kind in (("gates", "gate"), ("objects", "object")):
        entries = data.get(section, [])
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise InputError(f"'{section}': expected a list of tables ([[{section}]])", path)
        _check_count(len(objects) + len(entries), path)
        for i, entry in enumerate(entries):
            objects.append(_sbc_object(entry, f"{section}[{i}]", kind, path))
    _check_ids(objects, path)
    return Track(path, "sbc", tuple(objects))


def _sbc_object(entry: dict, where: str, kind: str, path: Path) -> TrackObject:
    for key in entry:
        if key not in _SBC_KEYS:
            raise InputError(f"'{where}.{key}': unknown key (expected {', '.join(sorted(_SBC_KEYS))})", path)
    if "id" not in entry:
        raise InputError(f"'{where}': no 'id'", path)
    gid = entry["id"]
    if type(gid) is not int or not 0 <= gid <= _MAX_ID:
        raise InputError(f"'{where}.id': expected an integer in [0, {_MAX_ID}], got {gid!r}", path)
    if "position_m" not in entry:
        raise InputError(f"'{where}.position_m': missing (3 numbers, m, world frame)", path)
    position = _vector(entry["position_m"], 3, f"{where}.position_m", path, limit=_MAX_COORD_M)
    given = [k for k in _ORIENTATION_KEYS if k in entry]
    if len(given) > 1 or (kind == "gate" and not given):
        raise InputError(
            f"'{where}': give exactly one of yaw_deg, rpy_rad, quat_xyzw (got {', '.join(given) or 'none'})", path
        )
    if not given:  # an object without orientation (a pole): the world's axes
        quat = np.array([0.0, 0.0, 0.0, 1.0])
    elif given[0] == "yaw_deg":
        yaw = _number(entry["yaw_deg"], f"{where}.yaw_deg", path, limit=1e6)
        quat = quaternion_xyzw_from_wxyz(quaternion_wxyz_from_yaw(math.radians(yaw)))
    elif given[0] == "rpy_rad":
        rpy = _vector(entry["rpy_rad"], 3, f"{where}.rpy_rad", path, limit=1e4)
        quat = quaternion_xyzw_from_wxyz(quaternion_wxyz_from_rpy(rpy))
    else:
        q = _vector(entry["quat_xyzw"], 4, f"{where}.quat_xyzw", path, limit=1e6)
        norm = float(np.linalg.norm(q))
        if not norm > 1e-12:
            raise InputError(f"'{where}.quat_xyzw': zero length, not a rotation", path)
        quat = q / norm
    name = entry.get("map", "")
    if kind == "object" and "map" not in entry:
        raise InputError(f"'{where}.map': an object names its map (e.g. map = \"pole\")", path)
    name = check_map_name(name, f"'{where}.map'", path)
    translation = np.full(3, np.nan)
    rpy_bound = np.full(3, np.nan)
    bounds = entry.get("bounds", {})
    if not isinstance(bounds, dict):
        raise InputError(f"'{where}.bounds': expected a table (translation_m, yaw_deg)", path)
    for key in bounds:
        if key not in ("translation_m", "yaw_deg"):
            raise InputError(f"'{where}.bounds.{key}': unknown key (expected translation_m, yaw_deg)", path)
    if "translation_m" in bounds:
        t = bounds["translation_m"]
        t = [t] * 3 if isinstance(t, (int, float)) and not isinstance(t, bool) else t
        translation = _vector(t, 3, f"{where}.bounds.translation_m", path, limit=1e3, nonnegative=True)
    if "yaw_deg" in bounds:
        rpy_bound[2] = _number(bounds["yaw_deg"], f"{where}.bounds.yaw_deg", path, limit=180.0, nonnegative=True)
    return TrackObject(gid, kind, position, quat, name, translation, rpy_bound)


# ------------------------------------------------------------------------ lsy_drone_racing


def _read_lsy(data: dict, path: Path) -> Track:
    env = data["env"]
    track = env["track"]
    if not isinstance(track, dict):
        raise InputError("'env.track': expected a table", path)
    if track.get("randomize", False) is True:
        raise InputError(
            "'env.track.randomize' is true: each episode draws a new layout, the file does not say where the gates are",
            path,
        )
    gates, obstacles = track.get("gates", []), track.get("obstacles", [])
    for key, entries in (("gates", gates), ("obstacles", obstacles)):
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise InputError(f"'env.track.{key}': expected a list of tables ([[env.track.{key}]])", path)
    if len(gates) > LSY_OBSTACLE_ID_BASE:
        raise InputError(f"'env.track.gates': {len(gates)} gates, more than the {LSY_OBSTACLE_ID_BASE} read", path)
    _check_count(len(gates) + len(obstacles), path)
    rand = env.get("randomizations", {})
    if not isinstance(rand, dict):
        raise InputError("'env.randomizations': expected a table", path)
    warnings: list[str] = []
    gate_pos = _lsy_half_widths(rand, "gate_pos", path, warnings)
    gate_rpy = _lsy_half_widths(rand, "gate_rpy", path, warnings)
    obstacle_pos = _lsy_half_widths(rand, "obstacle_pos", path, warnings)
    objects = []
    for i, g in enumerate(gates):
        where = f"env.track.gates[{i}]"
        pos = _vector(g.get("pos"), 3, f"{where}.pos", path, limit=_MAX_COORD_M)
        rpy = _vector(g.get("rpy", [0.0, 0.0, 0.0]), 3, f"{where}.rpy", path, limit=1e4)
        R = matrix_from_rpy(rpy)
        # the world-axis box of the position offsets, along the gate's axes: its bounding box |R|^T h
        translation = np.abs(R).T @ gate_pos if np.isfinite(gate_pos).all() else np.full(3, np.nan)
        quat = quaternion_xyzw_from_wxyz(quaternion_wxyz_from_rpy(rpy))
        objects.append(TrackObject(i, "gate", pos, quat, "", translation, np.degrees(gate_rpy)))
    tops = []
    for i, o in enumerate(obstacles):
        where = f"env.track.obstacles[{i}]"
        pos = _vector(o.get("pos"), 3, f"{where}.pos", path, limit=_MAX_COORD_M)
        if not pos[2] > 0:
            raise InputError(f"'{where}.pos': the pole's top must be above the ground (z > 0), got {pos[2]:g}", path)
        tops.append(pos[2])
        centre = np.array([pos[0], pos[1], 0.5 * pos[2]])  # the pole stands on the ground: its middle
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        objects.append(
            TrackObject(LSY_OBSTACLE_ID_BASE + i, "object", centre, quat, LSY_OBSTACLE_MAP, obstacle_pos, np.zeros(3))
        )
    if tops and max(tops) - min(tops) > 1e-6:
        warnings.append(
            f"obstacles of different heights ({min(tops):g} to {max(tops):g} m) share the map {LSY_OBSTACLE_MAP!r}, "
            f"centred at half their height: build it for the tallest"
        )
    if np.isfinite(gate_rpy).all() and (gate_rpy[:2] > 0).any():
        warnings.append(
            f"gate roll/pitch bounds ({np.degrees(gate_rpy[0]):.3g}, {np.degrees(gate_rpy[1]):.3g} deg) are not "
            "carried by the log: inflate the gate map with them (roll_deg, pitch_deg)"
        )
    return Track(path, "lsy_drone_racing", tuple(objects), tuple(warnings))


def _lsy_half_widths(rand: dict, key: str, path: Path, warnings: list) -> np.ndarray:
    """(3,) half-widths max(|lo|, |hi|) of lsy's randomization ``key`` (0 if absent, NaN if unbounded)."""
    spec = rand.get(key)
    where = f"env.randomizations.{key}"
    if spec is None:
        return np.zeros(3)
    if not isinstance(spec, dict):
        raise InputError(f"'{where}': expected a table (fn, kwargs)", path)
    fn = spec.get("fn")
    if fn != "uniform":
        warnings.append(f"'{where}': fn = {fn!r} is not bounded (only 'uniform' is): its error bounds are unknown")
        return np.full(3, np.nan)
    kwargs = spec.get("kwargs", {})
    if not isinstance(kwargs, dict):
        raise InputError(f"'{where}.kwargs': expected a table (minval, maxval)", path)
    lo = _broadcast3(kwargs.get("minval", 0.0), f"{where}.kwargs.minval", path)  # jax.random.uniform's defaults
    hi = _broadcast3(kwargs.get("maxval", 1.0), f"{where}.kwargs.maxval", path)
    scale = _broadcast3(spec.get("scale", 1.0), f"{where}.scale", path)
    offset = _broadcast3(spec.get("offset", 0.0), f"{where}.offset", path)
    if (lo > hi).any():
        raise InputError(f"'{where}.kwargs': minval > maxval", path)
    a, b = lo * scale + offset, hi * scale + offset
    return np.maximum(np.abs(a), np.abs(b))


def _broadcast3(value, where: str, path: Path) -> np.ndarray:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * 3
    return _vector(value, 3, where, path, limit=1e6)


# ---------------------------------------------------------------------------- common checks


def _number(value, where: str, path: Path, limit: float, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"'{where}': expected a number, got {value!r}", path)
    v = float(value)
    if not (math.isfinite(v) and abs(v) <= limit) or (nonnegative and v < 0):
        sign = ">= 0 and " if nonnegative else ""
        raise InputError(f"'{where}': expected a finite number {sign}within +-{limit:g}, got {value!r}", path)
    return v


def _vector(value, size: int, where: str, path: Path, limit: float, nonnegative: bool = False) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise InputError(f"'{where}': expected {size} numbers, got {value!r}", path)
    return np.array([_number(v, where, path, limit, nonnegative) for v in value])


def _check_count(n: int, path: Path) -> None:
    if n > MAX_TRACK_OBJECTS:
        raise InputError(f"{n} gates and objects: more than the {MAX_TRACK_OBJECTS} a track may have", path)


def _check_ids(objects, path: Path) -> None:
    seen = set()
    for o in objects:
        if o.id in seen:
            raise InputError(f"id {o.id} is given twice (gates and objects share one id space)", path)
        seen.add(o.id)


# ------------------------------------------------------------------------------- the replay


def flight_with_track(flight, track: Track):
    """``flight`` with the track's objects as fixed gates (and as the true gate poses if it has none).

    Every object becomes a fixed gate (world pose, bounds, map); a gate id the log also
    estimates keeps its estimate where fresh (see :mod:`.align`). Without true gate poses in the
    log, the gates of an sbc track (not its other objects) become the truth: the truth check
    places sbc's standard gate mesh at them, which is not lsy_drone_racing's smaller gate, so an
    lsy level gives no truth.
    """
    objs = track.objects
    ids = np.array([o.id for o in objs], dtype=np.int64)
    pos = np.array([o.position_m for o in objs], dtype=float).reshape(-1, 3)
    quat = np.array([o.quat_xyzw for o in objs], dtype=float).reshape(-1, 4)
    changes = dict(
        fixed_gate_id=ids,
        fixed_gate_position_m=pos,
        fixed_gate_quat_xyzw=quat,
        fixed_gate_translation_bound_m=np.array([o.translation_bound_m for o in objs], dtype=float).reshape(-1, 3),
        fixed_gate_yaw_bound_deg=np.array([o.rpy_bound_deg[2] for o in objs], dtype=float),
        gate_map={**flight.gate_map, **{o.id: o.map for o in objs}},
    )
    if not flight.has_truth and track.source == "sbc":
        gates = np.array([o.kind == "gate" for o in objs], dtype=bool)
        changes.update(truth_gate_id=ids[gates], truth_position_m=pos[gates], truth_quat_xyzw=quat[gates])
    return dataclasses.replace(flight, **changes)
