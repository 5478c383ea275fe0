"""``sbc build-map``: the exact ESDF of an obstacle on a grid, written as an ``sbc-esdf`` map."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..gate import GateSpec
from ..geometry.assets import AssetOptions, asset_attrs, exact_slabs, load_asset, options_with, pole_obstacle
from ..geometry.distance import esdf_on_grid
from ..geometry.grid import Grid, check_bounds, grid_from_bounds
from ..geometry.limits import check_esdf_time
from ..geometry.mesh import Obstacle
from .format import sha256_file
from .output import check_map_outputs, write_map

__all__ = ["SAMPLE_GATE", "BuildResult", "obstacle_for", "build_map"]

#: The packaged sample gate (the standard square gate, written by ``sbc build-map --gate square --mesh-out``).
SAMPLE_GATE = Path(__file__).resolve().parent.parent / "data" / "gate.stl"


@dataclass(frozen=True)
class BuildResult:
    """What a build produced."""

    path: Path
    grid: Grid
    distance_min_m: float
    distance_max_m: float
    source: str
    notes: tuple[str, ...]
    xdmf: Path | None


def obstacle_for(
    mesh: str | Path | None,
    gate: GateSpec | None,
    package_path=None,
    asset: AssetOptions | None = None,
    pole: tuple[float, float] | None = None,
) -> tuple[Obstacle, str, str | None]:
    """The obstacle to build from, its source label and the source file's SHA-256 (None for a parametric one).

    A file is read by :func:`~sbc_cli.geometry.assets.load_asset` with ``asset`` (and
    ``package_path``); ``pole`` (radius, height) is a vertical cylinder.
    """
    if mesh is not None and gate is not None:
        raise InputError("give either a MESH file or gate, not both", parameter="gate")
    if pole is not None:
        if mesh is not None or gate is not None:
            raise InputError("give either a MESH file, gate or pole, not several", parameter="pole")
        radius, height = pole
        return pole_obstacle(radius, height), f"pole radius={radius:g} height={height:g}", None
    if gate is not None:
        obstacle = gate.obstacle()
        label = f"square gate outer={gate.outer_m} inner={gate.inner_m} depth={gate.depth_m}"
        return obstacle, label, None
    if mesh is None and not SAMPLE_GATE.exists():
        # an installed package has no samples/ folder: the sample gate is this parametric
        # gate (samples/gate.stl was written from it), so build that
        return obstacle_for(None, GateSpec(), package_path)
    path = Path(mesh) if mesh is not None else SAMPLE_GATE
    return load_asset(path, options_with(asset, package_path)), path.name, sha256_file(path)


def build_map(
    out: str | Path,
    mesh: str | Path | None = None,
    gate: GateSpec | None = None,
    resolution_m: float = 0.05,
    padding_m: float = 1.0,
    bounds_m=None,
    package_path: str | Path | None = None,
    force: bool = False,
    xdmf: bool = False,
    mesh_out: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    asset: AssetOptions | None = None,
    pole: tuple[float, float] | None = None,
) -> BuildResult:
    """Build the exact ESDF of ``mesh`` (or the parametric ``gate``, or the sample gate) and write it to ``out``.

    The grid covers the mesh bounds plus ``padding_m`` on every side, or ``bounds_m``
    (xmin, xmax, ymin, ymax, zmin, zmax) when given, with node spacing ``resolution_m``.
    ``progress(done_nodes, total_nodes)`` is called after each slab. ``mesh_out``
    also writes the obstacle surface that was used (after the union of a soup). ``asset``
    says how a file is read and put in the gate frame; ``pole`` (radius, height, m) builds a
    vertical pole instead (see :func:`obstacle_for`).

    Refused before the ESDF (:mod:`sbc_cli.geometry.limits`): coordinates beyond the limit,
    grids of too many nodes (given ``bounds_m``, before the mesh is loaded) and builds whose
    estimated time exceeds the limit.
    """
    if not (np.isfinite(padding_m) and padding_m >= 0):
        raise InputError(f"padding_m must be a number >= 0, got {padding_m}", parameter="padding_m")
    if bounds_m is not None:
        box = check_bounds(bounds_m)
        grid_from_bounds(box.reshape(-1), resolution_m)  # its size and coordinates, before any work
    obstacle, source, digest = obstacle_for(mesh, gate, package_path, asset, pole)
    if bounds_m is None:
        box = check_bounds((obstacle.bounds_m + np.array([-padding_m, padding_m])).reshape(-1), "padding_m")
    grid = grid_from_bounds(box.reshape(-1), resolution_m)
    extent = float(np.max(obstacle.bounds_m[:, 1] - obstacle.bounds_m[:, 0]))
    check_esdf_time(grid.size, len(obstacle.faces), obstacle.closed, extent_m=extent)
    attrs = {
        "source": source,
        "source_sha256": digest,
        "sign_method": "pseudonormal" if obstacle.closed else "winding_number",
        "mesh_closed": bool(obstacle.closed),
        "mesh_notes": list(obstacle.notes),
        "build_resolution_m": float(resolution_m),
        "build_padding_m": None if bounds_m is not None else float(padding_m),
        "build_bounds_m": np.asarray(box, dtype=float).reshape(-1),
        "build_gate": None
        if gate is None
        else {"outer_m": gate.outer_m, "inner_m": gate.inner_m, "depth_m": gate.depth_m},
        **asset_attrs(obstacle),
    }
    check_map_outputs(out, force, xdmf, mesh_out)
    written = write_map(
        out,
        grid,
        attrs,
        exact_slabs(obstacle, grid) or (lambda consume: esdf_on_grid(obstacle, grid, consume)),
        (obstacle.vertices, obstacle.faces),
        force=force,
        xdmf=xdmf,
        mesh_out=mesh_out,
        progress=progress,
    )
    return BuildResult(
        written.path, grid, written.distance_min_m, written.distance_max_m, source, obstacle.notes, written.xdmf
    )
