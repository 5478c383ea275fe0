"""``sbc inflate``: the worst-case distance map under gate-pose uncertainty (paper eqs. 5-8).

``d*(x) = min over poses p in P of d(x, p)``: the distance to the union of every gate
copy allowed by the error bounds ("the inflated gate").

Pose model. A pose error moves the gate (frame: centred at the origin, opening normal
+x) by ``y -> Rz(yaw) Ry(pitch) Rx(roll) (y + t)``: translate by ``t`` in the gate
frame, with ``|t_i| <= translation_m[i]`` (plus a ball ``|s| <= ball_m`` from
spherical errors), then rotate about the gate centre by angles within their
half-widths. Inflating by translation and then, in a second run, by rotation gives the
same set as one run with both.

Method (exact in translation, sampled with a Lipschitz correction in rotation):

1. ``M = G (+) B``: the exact Minkowski sum of the obstacle surface with the
   translation box (manifold3d), coplanar pieces merged.
2. For roll, then pitch, then yaw: ``M = union_k R(theta_k) M`` over evenly spaced
   angles ``theta_k`` covering the half-width. Every angle is within ``Delta/2`` of a
   sample, so every point ``y`` of an exact copy is within
   ``rho 2 sin(Delta/4) <= delta_axis`` of a sampled copy (``rho`` = largest distance
   of ``M`` from the rotation axis) and distances are 1-Lipschitz in that displacement.
3. The ESDF of ``M`` on the input map's grid, minus ``delta = sum delta_axis + ball_m
   + eps_geom`` (``eps_geom`` covers the geometry kernel's rounding).

Guarantee at every node outside the inflated gate: ``d*_true - delta <= stored <=
d*_true`` (conservative, and tight within ``delta``, which is at most the requested
tolerance, by default one grid spacing). Every node inside any gate copy has
``stored <= 0``. The stored gradient is the exact gradient of the stored field (the
distance to ``M`` shifted by a constant).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import BoundsError, MapFormatError
from ..frames import matrix_from_axis_angle
from ..geometry.grid import Grid
from ..geometry.manifold import manifold_from_surface, surface_from_manifold, union_of
from ..geometry.mesh import Obstacle

__all__ = ["PoseBounds", "InflatedObstacle", "inflate_obstacle", "spherical_ball_m", "inflate_map", "InflateResult"]

#: Geometry kernel rounding allowance (m): manifold3d works in double precision with a
#: relative tolerance; this covers it at gate scale and the face merging below.
EPS_GEOM_M = 1e-6
_MAX_ANGLE_DEG = 180.0
_MAX_SAMPLES = 721


@dataclass(frozen=True)
class PoseBounds:
    """Half-widths of the gate-pose error.

    Attributes
    ----------
    translation_m : (3,) box half-widths of the position error in the gate frame (m)
    yaw_deg, pitch_deg, roll_deg : rotation half-widths about the gate centre (deg, < 180)
    spherical : (r_m, theta_deg, phi_deg) or None
        Error of a perception module reporting the gate in spherical coordinates
        relative to the drone (range, azimuth, elevation half-widths), valid up to
        ``range_m`` (see :func:`spherical_ball_m`).
    range_m : float or None
        Largest drone-to-gate range the spherical error applies at.
    """

    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    spherical: tuple[float, float, float] | None = None
    range_m: float | None = None

    def __post_init__(self):
        t = tuple(float(v) for v in self.translation_m)
        if len(t) != 3:
            raise BoundsError(f"translation_m needs 3 values dx,dy,dz, got {len(t)}", parameter="translation_m")
        if not all(math.isfinite(v) and v >= 0 for v in t):
            raise BoundsError(f"translation_m values must be finite and >= 0, got {t}", parameter="translation_m")
        object.__setattr__(self, "translation_m", t)
        for name in ("yaw_deg", "pitch_deg", "roll_deg"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and 0 <= v < _MAX_ANGLE_DEG):
                raise BoundsError(f"{name} must be in [0, 180), got {v}", parameter=name)
            object.__setattr__(self, name, v)
        if self.spherical is not None:
            s = tuple(float(v) for v in self.spherical)
            if len(s) != 3:
                raise BoundsError(
                    f"spherical needs 3 values r_m,theta_deg,phi_deg, got {len(s)}", parameter="spherical"
                )
            if not all(math.isfinite(v) and v >= 0 for v in s) or s[1] >= _MAX_ANGLE_DEG or s[2] >= _MAX_ANGLE_DEG:
                raise BoundsError(
                    f"spherical values must be finite, >= 0 and angles < 180 deg, got {s}", parameter="spherical"
                )
            if self.range_m is None:
                raise BoundsError("spherical needs range_m (the largest range it applies at)", parameter="spherical")
            object.__setattr__(self, "spherical", s)
        if self.range_m is not None:
            r = float(self.range_m)
            if not (math.isfinite(r) and r > 0):
                raise BoundsError(f"range_m must be a number > 0, got {self.range_m}", parameter="range_m")
            if self.spherical is None:
                # named by its partner: the message is about the pair (range_m without spherical)
                raise BoundsError("range_m is only used with spherical", parameter="spherical")
            object.__setattr__(self, "range_m", r)

    @property
    def is_zero(self) -> bool:
        return self.ball_m == 0 and max(self.translation_m) == 0 and self.angles_deg == (0.0, 0.0, 0.0)

    @property
    def ball_m(self) -> float:
        """Radius of the translation ball the spherical error covers (0 without one)."""
        if self.spherical is None:
            return 0.0
        return spherical_ball_m(*self.spherical, self.range_m)

    @property
    def angles_deg(self) -> tuple[float, float, float]:
        """Effective (roll, pitch, yaw) half-widths: the spherical angle errors add to pitch and yaw."""
        extra_pitch = extra_yaw = 0.0
        if self.spherical is not None:
            extra_yaw, extra_pitch = self.spherical[1], self.spherical[2]
        return (self.roll_deg, self.pitch_deg + extra_pitch, self.yaw_deg + extra_yaw)


def spherical_ball_m(r_m: float, theta_deg: float, phi_deg: float, range_m: float) -> float:
    """Radius of a ball holding every position error of a spherical estimate at ranges up to ``range_m``.

    A position at range ``rho <= range_m`` reported with range error ``<= r_m``,
    azimuth error ``<= theta`` and elevation error ``<= phi`` moves by at most ``r_m``
    along the line of sight and by chords ``2 (rho + r_m) sin(theta / 2)`` and
    ``2 (rho + r_m) sin(phi / 2)`` across it, so by at most
    ``sqrt(r^2 + (2 (R + r) sin(theta/2))^2 + (2 (R + r) sin(phi/2))^2)``.
    """
    far = range_m + r_m
    return math.sqrt(
        r_m**2
        + (2 * far * math.sin(math.radians(theta_deg) / 2)) ** 2
        + (2 * far * math.sin(math.radians(phi_deg) / 2)) ** 2
    )


@dataclass(frozen=True)
class InflatedObstacle:
    """The sampled union surface and the constant to subtract from its distance."""

    obstacle: Obstacle
    offset_m: float  # subtract from the distance to ``obstacle``
    samples: tuple[int, int, int]  # rotation samples (roll, pitch, yaw)
    rotation_bound_m: tuple[float, float, float]


def _rigid(R: np.ndarray) -> np.ndarray:
    """The (3, 4) affine matrix [R | 0] that manifold3d's ``transform`` takes."""
    return np.hstack([R, np.zeros((3, 1))])


def inflate_obstacle(obstacle: Obstacle, bounds: PoseBounds, tolerance_m: float) -> InflatedObstacle:
    """The union of all gate copies within ``bounds``, sampled so that the rotation error is <= ``tolerance_m``.

    Returns the sampled union surface and the offset (rotation bound + ball radius +
    ``EPS_GEOM_M``) to subtract from its distance for a conservative map.
    """
    import manifold3d as m3

    if not obstacle.closed:
        raise MapFormatError("inflation needs a closed obstacle surface; rebuild the map from a watertight mesh")
    if not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise BoundsError(f"tolerance_m must be > 0, got {tolerance_m}", parameter="tolerance_m")
    man = manifold_from_surface(
        obstacle.vertices,
        obstacle.faces,
        invalid="the map's obstacle surface is not a closed manifold",
        error=MapFormatError,
    )
    t = np.asarray(bounds.translation_m)
    if np.any(t > 0):
        # A zero half-width is given a 1 um thickness (the box must be a solid); that
        # only enlarges the set, which keeps the map conservative.
        box = m3.Manifold.cube(np.maximum(2 * t, 2 * EPS_GEOM_M).tolist(), center=True)
        man = man.minkowski_sum(box).simplify(EPS_GEOM_M / 10)
    angles = [math.radians(a) for a in bounds.angles_deg]
    active = sum(a > 0 for a in angles)
    samples = [1, 1, 1]
    rot_bound = [0.0, 0.0, 0.0]
    for axis in range(3):  # roll (x), then pitch (y), then yaw (z)
        half = angles[axis]
        if half == 0:
            continue
        v = np.asarray(man.to_mesh64().vert_properties[:, :3])
        rho = float(np.max(np.linalg.norm(np.delete(v, axis, axis=1), axis=1)))
        budget = tolerance_m / active
        # spacing so that rho * 2 sin(spacing / 4) <= budget
        spacing = 4 * math.asin(min(1.0, budget / (2 * rho))) if rho > 0 else 2 * half
        n = max(2, math.ceil(2 * half / spacing) + 1)
        if n > _MAX_SAMPLES:
            raise BoundsError(
                f"rotation bounds need {n} samples at this tolerance; pass a larger tolerance_m",
                parameter="tolerance_m",
            )
        thetas = np.linspace(-half, half, n)
        step = thetas[1] - thetas[0]
        rot_bound[axis] = rho * 2 * math.sin(step / 4)
        samples[axis] = n
        man = union_of([man.transform(_rigid(matrix_from_axis_angle(axis, a))) for a in thetas])
        man = man.simplify(EPS_GEOM_M / 10)
    offset = sum(rot_bound) + bounds.ball_m + EPS_GEOM_M
    vertices, faces = surface_from_manifold(man)
    surface = Obstacle(vertices, faces, closed=True, notes=("inflated",))
    return InflatedObstacle(surface, offset, tuple(samples), tuple(rot_bound))


@dataclass(frozen=True)
class InflateResult:
    path: Path
    grid: Grid
    error_bound_m: float
    samples: tuple[int, int, int]
    distance_min_m: float
    distance_max_m: float
    mesh_out: Path | None
    xdmf: Path | None


def default_output(map_path: str | Path) -> Path:
    """``maps/gate.h5`` -> ``maps/gate-inflated.h5``."""
    p = Path(map_path)
    return p.with_name(f"{p.stem}-inflated{p.suffix}")


def inflate_map(
    map_path: str | Path,
    bounds: PoseBounds,
    out: str | Path | None = None,
    mesh: str | Path | None = None,
    tolerance_m: float | None = None,
    force: bool = False,
    mesh_out: str | Path | None = None,
    xdmf: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> InflateResult:
    """Write the inflated map of ``map_path`` under ``bounds`` to ``out`` (default ``<name>-inflated.h5``).

    The obstacle is the surface stored in the map, or ``mesh`` (gate frame) when given.
    ``tolerance_m`` (default: the grid spacing) bounds how far below the true
    worst-case distance the stored value may be.
    """
    from ..geometry.distance import esdf_on_grid
    from ..geometry.limits import check_esdf_time
    from ..geometry.mesh import load_mesh
    from ..interrupts import call_in_child
    from .format import read_map, sha256_file
    from .output import check_map_outputs, write_map

    src = Path(map_path)
    data = read_map(src)
    grid = data.grid
    out = Path(out) if out is not None else default_output(src)
    if out.resolve() == src.resolve():
        raise BoundsError("the output would overwrite the input map", out)
    check_map_outputs(out, force, xdmf, mesh_out)
    tol = float(grid.resolution_m[0] if tolerance_m is None else tolerance_m)
    if bounds.range_m is not None:
        extent = float(np.max(np.linalg.norm(_corners(grid), axis=1)))
        if bounds.range_m < extent:
            raise BoundsError(
                f"range_m {bounds.range_m:g} is below the map's extent ({extent:.3f} m from the gate centre); "
                "the spherical error must cover every position in the map",
                parameter="range_m",
            )
    prior_offset = float(data.attrs.get("obstacle_offset_m", 0.0) or 0.0)
    prior_bound = float(data.attrs.get("inflation_error_bound_m", 0.0) or 0.0)
    if mesh is not None:
        obstacle = load_mesh(mesh)
    elif data.vertices is not None:
        obstacle = Obstacle(data.vertices, data.faces, closed=bool(data.attrs.get("mesh_closed", True)))
    else:
        raise MapFormatError(
            "map stores no obstacle surface; point at the gate's surface file with mesh", src, parameter="mesh"
        )

    record = {
        **{k: v for k, v in asdict(bounds).items()},
        "ball_m": bounds.ball_m,
        "effective_angles_deg": list(bounds.angles_deg),
        "pose_model": "y -> Rz(yaw) Ry(pitch) Rx(roll) (y + t), t in box (+ ball), about the gate centre",
        "source_map": src.name,
        "source_map_sha256": sha256_file(src),
    }
    attrs = {
        k: v
        for k, v in data.attrs.items()
        if k not in ("format", "format_version", "origin_m", "resolution_m", "shape", "frame", "units", "created_by")
    }
    if bounds.is_zero and mesh is None:
        # zero bounds: the map as it is, plus the record
        record.update(method="identity", error_bound_m=prior_bound, rotation_samples=[1, 1, 1])
        surface, samples, offset = obstacle, (1, 1, 1), 0.0

        def fill(consume):
            consume(slice(0, grid.shape[0]), data.distance, data.gradient)

        progress = None  # nothing is computed
    else:
        # in a child process: manifold3d's unions hold the GIL for seconds, out of reach of Ctrl-C
        inflated = call_in_child(inflate_obstacle, obstacle, bounds, tol)
        check_esdf_time(grid.size, len(inflated.obstacle.faces), closed=True)
        offset = inflated.offset_m + prior_offset
        bound = inflated.offset_m - bounds.ball_m  # the ball is exact; sampling and rounding are not
        record.update(
            method="minkowski-sum + rotation sampling with Lipschitz correction",
            error_bound_m=bound + prior_bound,
            tolerance_m=tol,
            rotation_samples=list(inflated.samples),
            rotation_bound_m=list(inflated.rotation_bound_m),
            offset_m=offset,
            surface_triangles=int(len(inflated.obstacle.faces)),
        )
        attrs["obstacle_offset_m"] = offset
        attrs["inflation_error_bound_m"] = record["error_bound_m"]
        attrs["mesh_closed"] = True
        surface, samples = inflated.obstacle, inflated.samples

        def fill(consume):
            esdf_on_grid(surface, grid, consume)

    written = write_map(
        out,
        grid,
        attrs,
        fill,
        (surface.vertices, surface.faces),
        offset_m=offset,
        groups={**_previous_groups(data.groups), "inflation": record},
        force=force,
        xdmf=xdmf,
        mesh_out=mesh_out,
        progress=progress,
    )
    return InflateResult(
        out,
        grid,
        record["error_bound_m"],
        samples,
        written.distance_min_m,
        written.distance_max_m,
        written.mesh_out,
        written.xdmf,
    )


def _previous_groups(groups: dict) -> dict:
    """Keep earlier provenance: the input's ``inflation`` becomes ``inflation_previous``,
    its ``inflation_previous`` becomes ``inflation_previous_2``, and so on."""
    import re

    kept = {}
    for name, attrs in groups.items():
        m = re.fullmatch(r"inflation(?:_previous(?:_(\d+))?)?", name)
        if m is None:
            kept[name] = attrs
            continue
        depth = 0 if name == "inflation" else int(m.group(1) or 1)
        kept["inflation_previous" if depth == 0 else f"inflation_previous_{depth + 1}"] = attrs
    return kept


def _corners(grid: Grid) -> np.ndarray:
    b = grid.bounds_m
    return np.array([[b[0, i], b[1, j], b[2, k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
