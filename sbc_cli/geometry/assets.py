"""An obstacle from an asset file, in the gate frame: units, re-framing, exact primitives and sanity warnings.

``load_asset`` reads the parts of a file (:mod:`.formats`), puts them in the gate frame
(centred, opening normal +x, metres) by :class:`AssetOptions` (``x_gate = M x_asset`` with
``M = T(-c) R s``: the scale ``s`` or ``units``, the rotation ``R`` that takes
``normal_axis`` to +x, and with ``center="bbox"`` the translation that centres the bounding
box), and builds the obstacle:

* a closed primitive (box, sphere, cylinder, capsule) that stands apart from every other
  part (their bounding boxes, widened by ``PRIMITIVE_TOLERANCE_M``, do not meet) keeps its
  closed-form distance: the union of disjoint solids has ``d = min_i d_i`` exactly, inside
  and out;
* every other part is meshed (curved primitives circumscribed, within
  ``PRIMITIVE_TOLERANCE_M``; boxes exactly) and unioned as before (:mod:`.mesh`).

:func:`exact_slabs` computes such an obstacle's map; the surface stored with it (drawn,
inflated) is the meshed union plus the primitives' circumscribed meshes. Warnings (one line
each) flag an asset whose size, centre or thinnest axis does not look like a gate in the
gate frame: wrong units, not centred (its origin at the edge of its bounding box or outside
it, far from the box's centre), opening not along x.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError, MeshError
from ..frames import matrix_from_axis_angle
from .formats import asset_parts
from .mesh import MeshWarning, Obstacle, obstacle_from_parts
from .parts import PRIMITIVE_TOLERANCE_M, AssetRoots
from .primitives import Primitive, primitives_distance

__all__ = [
    "UNITS_M",
    "NORMAL_AXES",
    "CENTERS",
    "AssetOptions",
    "AssetObstacle",
    "AssetWarning",
    "options_with",
    "load_asset",
    "pole_obstacle",
    "solid_of_parts",
    "asset_attrs",
    "exact_slabs",
]

#: ``units`` -> metres per unit.
UNITS_M = {"mm": 0.001, "cm": 0.01, "m": 1.0, "in": 0.0254}
#: The asset axis that is the opening's normal (taken to +x).
NORMAL_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
#: ``origin``: the asset's own origin stays; ``bbox``: the bounding box is centred on the origin.
CENTERS = ("origin", "bbox")

# (rotation axis, angle) taking each normal axis to +x: about z for x and y (z stays up), about y for z
_TO_X = {"+x": (2, 0.0), "-x": (2, math.pi), "+y": (2, -math.pi / 2), "-y": (2, math.pi / 2)}
_TO_X.update({"+z": (1, math.pi / 2), "-z": (1, -math.pi / 2)})

# a gate is larger than this and smaller than that (m); beyond, the units are likely wrong
_GATE_MIN_M, _GATE_MAX_M = 0.05, 10.0


class AssetWarning(MeshWarning):
    """An asset that loaded but does not look like a gate in the gate frame; ``parameters`` can fix it."""

    def __init__(self, message: str, parameters: tuple[str, ...] = ()):
        super().__init__(message)
        self.parameters = parameters


def _folders(value, name: str) -> tuple[Path, ...]:
    if value is None:
        return ()
    items = (value,) if isinstance(value, (str, Path)) else tuple(value)
    out = []
    for item in items:
        p = Path(item).expanduser()
        if not p.is_dir():
            raise InputError(f"{name} {str(p)!r} is not a folder", parameter=name)
        out.append(p)
    return tuple(out)


@dataclass(frozen=True)
class AssetOptions:
    """How to read an asset file and put it in the gate frame; checked on creation.

    Attributes
    ----------
    asset_roots : tuple of Path
        Folders (besides the file's own) that its references may be read in.
    package_paths : tuple of Path
        Folders that ``package://NAME`` and ``model://NAME`` resolve in (also roots).
    model, link : str, optional
        The SDFormat model; the URDF link, MJCF body or SDFormat link (see :mod:`.formats`).
    scale : float, optional
        Metres per asset unit; or ``units`` (one of :data:`UNITS_M`), not both.
    normal_axis : str
        The asset axis (one of :data:`NORMAL_AXES`) that is the gate opening's normal.
    center : str
        ``origin`` (keep the asset's origin) or ``bbox`` (centre the bounding box).
    """

    asset_roots: tuple[Path, ...] = ()
    package_paths: tuple[Path, ...] = ()
    model: str | None = None
    link: str | None = None
    scale: float | None = None
    units: str | None = None
    normal_axis: str = "+x"
    center: str = "origin"

    def __post_init__(self):
        object.__setattr__(self, "asset_roots", _folders(self.asset_roots, "asset_roots"))
        object.__setattr__(self, "package_paths", _folders(self.package_paths, "package_path"))
        if self.scale is not None and self.units is not None:
            raise InputError("give scale or units, not both", parameter="scale")
        if self.scale is not None:
            s = float(self.scale)
            if not (math.isfinite(s) and s > 0):
                raise InputError(f"scale must be a number > 0, got {self.scale}", parameter="scale")
            object.__setattr__(self, "scale", s)
        if self.units is not None and self.units not in UNITS_M:
            raise InputError(f"units must be one of {', '.join(UNITS_M)}, got {self.units!r}", parameter="units")
        axis = self.normal_axis.strip().lower()
        axis = axis if axis[:1] in "+-" else "+" + axis
        if axis not in NORMAL_AXES:
            raise InputError(
                f"normal_axis must be one of {', '.join(NORMAL_AXES)}, got {self.normal_axis!r}",
                parameter="normal_axis",
            )
        object.__setattr__(self, "normal_axis", axis)
        if self.center not in CENTERS:
            raise InputError(f"center must be bbox or origin, got {self.center!r}", parameter="center")
        for name in ("model", "link"):
            value = getattr(self, name)
            if value is not None and not str(value).strip():
                raise InputError(f"{name} must be a name, got {value!r}", parameter=name)

    @property
    def scale_m(self) -> float:
        """Metres per asset unit."""
        return self.scale if self.scale is not None else UNITS_M[self.units or "m"]

    @property
    def rotation(self) -> np.ndarray:
        """R (3, 3) taking ``normal_axis`` to +x (a signed permutation, exact)."""
        axis, angle = _TO_X[self.normal_axis]
        return np.rint(matrix_from_axis_angle(axis, angle))


@dataclass(frozen=True)
class AssetObstacle(Obstacle):
    """An obstacle with exact closed-form parts.

    ``vertices``/``faces`` are the whole surface (stored in the map, drawn, inflated);
    distances are those of ``exact`` (pairwise disjoint primitives, apart from ``rest``)
    and of ``rest`` (the meshed union of every other part, or None). ``attrs`` are the
    map attributes that record how the asset was read (:func:`asset_attrs`).
    """

    exact: tuple[Primitive, ...] = ()
    rest: Obstacle | None = None
    attrs: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- building


def _bounds(part) -> np.ndarray:
    if isinstance(part, Primitive):
        return part.bounds_m
    v = np.asarray(part.vertices)
    return np.stack([v.min(axis=0), v.max(axis=0)], axis=1)


def solid_of_parts(parts, source: str) -> AssetObstacle:
    """The obstacle of ``parts`` (primitives and trimesh parts): primitives standing apart stay exact."""
    if not parts:
        raise MeshError("asset has no parts", source)
    boxes = np.stack([_bounds(p) for p in parts])  # (n, 3, 2)
    lo, hi = boxes[:, :, 0] - PRIMITIVE_TOLERANCE_M, boxes[:, :, 1] + PRIMITIVE_TOLERANCE_M
    exact, meshed, curved_meshed = [], [], 0
    for i, part in enumerate(parts):
        if not isinstance(part, Primitive):
            meshed.append(part)
            continue
        meets = np.all((lo[i] <= hi) & (lo <= hi[i]), axis=1)
        meets[i] = False
        if meets.any():
            meshed.extend(part.meshes())
            curved_meshed += part.kind != "box"
        else:
            exact.append(part)
    rest = obstacle_from_parts(meshed, source=source) if meshed else None
    notes = list(rest.notes) if rest is not None else []
    if exact:
        kinds = sorted({p.kind for p in exact})
        notes.append(f"{len(exact)} {'/'.join(kinds)} exact (closed form)")
    if curved_meshed:
        notes.append(f"{curved_meshed} curved primitives touch other parts: meshed within {PRIMITIVE_TOLERANCE_M:g} m")
    vertices = [] if rest is None else [rest.vertices]
    faces = [] if rest is None else [rest.faces]
    count = 0 if rest is None else len(rest.vertices)
    for prim in exact:
        # apart from everything (with the tolerance), so a concatenation is the union
        piece = obstacle_from_parts(prim.meshes(), source=source)
        vertices.append(piece.vertices)
        faces.append(piece.faces + count)
        count += len(piece.vertices)
    return AssetObstacle(
        np.concatenate(vertices).astype(np.float64),
        np.concatenate(faces).astype(np.int64),
        closed=True if rest is None else rest.closed,
        notes=tuple(notes),
        exact=tuple(exact),
        rest=rest,
    )


def _placed(parts, options: AssetOptions) -> tuple[list, np.ndarray]:
    """The parts in the gate frame and the transform ``M`` (4, 4) used (``x_gate = M x_asset``)."""
    s, r = options.scale_m, options.rotation
    m = np.eye(4)
    m[:3, :3] = r * s
    if options.center == "bbox":
        boxes = np.stack([_bounds_under(p, m[:3, :3], r, s) for p in parts])
        m[:3, 3] = -(boxes[:, :, 0].min(axis=0) + boxes[:, :, 1].max(axis=0)) / 2
    if np.array_equal(m, np.eye(4)):
        return list(parts), m  # untouched: the obstacle is bit-identical to load_mesh's
    return [_moved(p, m, r, s, m[:3, 3]) for p in parts], m


def _moved(part, m: np.ndarray, r: np.ndarray, s: float, shift: np.ndarray):
    if isinstance(part, Primitive):
        rigid = np.eye(4)
        rigid[:3, :3], rigid[:3, 3] = r, shift
        return part.moved(rigid, s)
    return part.copy().apply_transform(m)


def _bounds_under(part, linear: np.ndarray, r: np.ndarray, s: float) -> np.ndarray:
    """Bounds (3, 2) of ``part`` under ``x -> linear x`` (``linear = s r``), without moving it."""
    if isinstance(part, Primitive):
        rigid = np.eye(4)
        rigid[:3, :3] = r
        return part.moved(rigid, s).bounds_m
    v = np.asarray(part.vertices) @ linear.T
    return np.stack([v.min(axis=0), v.max(axis=0)], axis=1)


def _sanity(bounds: np.ndarray, name: str) -> None:
    """One warning per thing that does not look like a gate in the gate frame."""
    ext = bounds[:, 1] - bounds[:, 0]
    size = float(ext.max())
    if size > _GATE_MAX_M or size < _GATE_MIN_M:
        if size > _GATE_MAX_M:
            than = f"larger than a gate ({_GATE_MAX_M:g} m)"
        else:
            than = f"smaller than a gate ({_GATE_MIN_M * 100:g} cm)"
        message = f"{name}: the asset is {size:.4g} m across, {than}: is it in metres? (scale, units)"
        warnings.warn(AssetWarning(message, ("scale", "units")), stacklevel=3)
    centre = bounds.mean(axis=1)
    # an origin well inside the box was put there (a gate on a stand has it at the opening's centre, as
    # lsy_drone_racing's); one at the box's edge or outside is a model standing on the ground
    margin = 0.1 * ext
    origin_inside = bool(np.all((bounds[:, 0] + margin < 0) & (bounds[:, 1] - margin > 0)))
    if np.linalg.norm(centre) > 0.25 * size and not origin_inside:
        c = ", ".join(f"{v:.3g}" for v in centre)
        warnings.warn(
            AssetWarning(
                f"{name}: its bounding box is centred at ({c}) m, far from the origin (at its edge or outside it), "
                "but the gate frame is centred on the gate (center bbox)",
                ("center",),
            ),
            stacklevel=3,
        )
    k = int(np.argmin(ext))
    if k != 0 and ext[k] < 0.8 * ext[0]:
        axis = "xyz"[k]
        warnings.warn(
            AssetWarning(
                f"{name}: the asset is thinnest along {axis} ({ext[k]:.3g} m; {ext[0]:.3g} m along x), so its "
                f"opening's normal is probably along {axis}, but the gate frame's is +x "
                f"(normal_axis +{axis} or -{axis})",
                ("normal_axis",),
            ),
            stacklevel=3,
        )


def options_with(options: AssetOptions | None, package_path=None) -> AssetOptions:
    """``options`` (default ones if None) with the folder(s) ``package_path`` added to its package paths."""
    options = options if options is not None else AssetOptions()
    if package_path is None:
        return options
    extra = (package_path,) if isinstance(package_path, (str, Path)) else tuple(package_path)
    return replace(options, package_paths=options.package_paths + tuple(Path(p) for p in extra))


def load_asset(path: str | Path, options: AssetOptions | None = None) -> AssetObstacle:
    """The obstacle of the asset file ``path`` in the gate frame (see the module docstring).

    Raises MeshError for unreadable or refused files and InputError for bad options; warns
    (:class:`AssetWarning`) when the result does not look like a gate in the gate frame.
    """
    path = Path(path)
    options = options if options is not None else AssetOptions()
    if not path.exists():
        raise MeshError("no such file", path)
    if not path.is_file():
        raise MeshError("not a file", path)
    roots = AssetRoots.for_file(path, options.asset_roots, options.package_paths)
    found = asset_parts(path, roots, model=options.model, link=options.link)
    parts, m = _placed(found.parts, options)
    solid = solid_of_parts(parts, str(path))
    _sanity(solid.bounds_m, path.name)
    attrs = {
        "build_format": found.format,
        "build_model": options.model,
        "build_link": options.link,
        "build_scale": options.scale_m,
        "build_units": options.units,
        "build_normal_axis": options.normal_axis,
        "build_center": options.center,
        "build_asset_transform": m,
    }
    return AssetObstacle(
        solid.vertices,
        solid.faces,
        solid.closed,
        tuple(found.notes) + solid.notes,
        exact=solid.exact,
        rest=solid.rest,
        attrs=attrs,
    )


def pole_obstacle(radius_m: float, height_m: float) -> AssetObstacle:
    """A vertical pole: the cylinder of ``radius_m`` and ``height_m`` along z, centred on the origin (exact)."""
    for name, v in (("radius", radius_m), ("height", height_m)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"pole {name} must be a number > 0 m, got {v!r}", parameter="pole")
    solid = solid_of_parts([Primitive("cylinder", (radius_m, height_m), np.eye(4))], "pole")
    attrs = {"build_format": "pole", "build_pole": {"radius_m": float(radius_m), "height_m": float(height_m)}}
    return AssetObstacle(solid.vertices, solid.faces, True, solid.notes, exact=solid.exact, attrs=attrs)


def asset_attrs(obstacle: Obstacle) -> dict:
    """The map attributes that record how ``obstacle`` was read (None where it was not from an asset)."""
    attrs = dict.fromkeys(
        (
            "build_format",
            "build_model",
            "build_link",
            "build_scale",
            "build_units",
            "build_normal_axis",
            "build_center",
            "build_asset_transform",
            "build_pole",
        )
    )
    attrs["build_exact_primitives"] = 0
    if isinstance(obstacle, AssetObstacle):
        attrs.update(obstacle.attrs)
        attrs["build_exact_primitives"] = len(obstacle.exact)
        if obstacle.exact:
            kind = "pseudonormal" if obstacle.closed else "winding_number"
            attrs["sign_method"] = "closed_form" if obstacle.rest is None else f"closed_form+{kind}"
    return attrs


# ----------------------------------------------------------------------------- distances


def exact_slabs(obstacle: Obstacle, grid, slab_nodes: int = 1 << 20):
    """``fill(consume)`` computing the map of an obstacle with exact parts slab by slab; None for others.

    ``d = min(d_rest, min_i d_i)`` node by node (the parts are disjoint), in float64, stored
    as float32; the gradient is the winner's (the meshed part on a tie).
    """
    if not isinstance(obstacle, AssetObstacle) or not obstacle.exact:
        return None
    from ..interrupts import check
    from .distance import esdf_on_grid

    prims, rest = obstacle.exact, obstacle.rest
    _, ny, nz = grid.shape

    def combine(consume, sl: slice, d=None, g=None):
        points = grid.points(sl).reshape(-1, 3)
        dp, gp = primitives_distance(prims, points)
        if d is not None:
            dm = d.reshape(-1).astype(np.float64)
            mesh_wins = dm <= dp
            dp = np.where(mesh_wins, dm, dp)
            gp = np.where(mesh_wins[:, None], g.reshape(-1, 3), gp)
        shape = (sl.stop - sl.start, ny, nz)
        consume(sl, dp.reshape(shape).astype(np.float32), gp.reshape(*shape, 3).astype(np.float32))

    def fill(consume):
        if rest is not None:
            esdf_on_grid(rest, grid, lambda sl, d, g: combine(consume, sl, d, g), slab_nodes=slab_nodes)
            return
        nx = grid.shape[0]
        step = max(1, slab_nodes // (ny * nz))
        for x0 in range(0, nx, step):
            check()
            combine(consume, slice(x0, min(nx, x0 + step)))

    return fill
