"""Limits of what build-map accepts, checked before the work: mesh sizes from the file, coordinates, grids, time."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
import trimesh

from sbc_cli.errors import InputError, MeshError
from sbc_cli.gate import GateSpec
from sbc_cli.geometry import limits
from sbc_cli.geometry.distance import signed_distance, winding_number
from sbc_cli.geometry.grid import grid_from_bounds
from sbc_cli.geometry.mesh import MeshWarning, load_mesh, obstacle_from_parts
from sbc_cli.maps.build import build_map


def test_a_10m_triangle_stl_is_refused_from_its_header_before_loading(tmp_path):
    """Issue 17: 48.7 s and 7.6 GB, then MemoryError. A sparse file: 500 MB declared, nothing stored."""
    path = tmp_path / "huge.stl"
    count = 10_000_000
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", count))
        f.truncate(84 + 50 * count)
    with pytest.raises(MeshError, match=r"declared 10,000,000 triangles, more than the limit of 1,000,000.*decimate"):
        load_mesh(path)


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".off", ".glb"])
def test_declared_counts_of_every_mesh_type(tmp_path, monkeypatch, suffix):
    path = tmp_path / f"box{suffix}"
    box = trimesh.creation.box(extents=[1, 1, 1])  # 12 triangles
    if suffix == ".stl":
        path.write_text(trimesh.exchange.stl.export_stl_ascii(box))  # ASCII: the facets are counted
    else:
        box.export(path)
    monkeypatch.setattr(limits, "MAX_FACES", 11)
    with pytest.raises(MeshError, match="12 triangles, more than the limit of 11"):
        load_mesh(path)
    monkeypatch.setattr(limits, "MAX_FACES", 12)
    assert len(load_mesh(path).faces) == 12


def test_coordinates_beyond_the_limit_say_so(tmp_path):
    """Issue 17: 1e19 m coordinates were refused as 'only degenerate (zero-area) triangles'."""
    box = trimesh.creation.box(extents=[1, 1, 1])
    box.apply_scale(1e19)
    path = tmp_path / "far.stl"
    box.export(path)
    with pytest.raises(MeshError, match=r"coordinates reach 5e\+18 m, beyond the limit of 10000 m \(wrong units"):
        load_mesh(path)


@pytest.mark.parametrize(
    "bounds, res, words",
    [
        ([-1e19, 1e19, -1, 1, -1, 1], 0.05, "bounds_m too large: coordinates reach 1e+19 m"),
        ([-1, 1, -1, 1, -1, 1], 1e300, "its last node would be at 1e+300 m"),
        ([-2, 2, -2.5, 2.5, -2.5, 2.5], 0.0035, "more than 268,435,456 nodes"),  # 1.83e9 nodes (issue 14)
    ],
)
def test_grids_we_cannot_represent_are_refused(bounds, res, words):
    with pytest.raises(InputError, match=words.replace("+", r"\+").replace("(", r"\(")):
        grid_from_bounds(bounds, res)


def test_a_build_that_would_take_hours_is_refused_before_it_starts(tmp_path):
    sphere = trimesh.creation.icosphere(6)  # 82k triangles
    path = tmp_path / "dense.stl"
    sphere.export(path)
    with pytest.raises(InputError, match=r"would take about .* more than the limit of 60 min") as err:
        build_map(tmp_path / "m.h5", mesh=path, resolution_m=0.01)
    assert err.value.parameter == "resolution_m" and "decimate" in str(err.value)
    assert not (tmp_path / "m.h5").exists()
    assert limits.estimate_esdf_seconds(826_281, 62) < 5  # the standard gate on the standard grid


def test_the_millimetre_hint(tmp_path):
    with pytest.raises(InputError, match="if it is in millimetres, scale it by 0.001"):
        limits.check_esdf_time(10**8, 10**4, extent_m=2100.0)


def test_bounds_given_are_checked_before_the_mesh_is_loaded(tmp_path):
    path = tmp_path / "missing.stl"  # would be a MeshError if it were read first
    with pytest.raises(InputError, match="bounds_m too large"):
        build_map(tmp_path / "m.h5", mesh=path, bounds_m=[-1e19, 1e19, -1, 1, -1, 1])


def _folded_cube():
    """A closed, consistently oriented cube with one corner pulled through the opposite corner: it overlaps itself."""
    box = trimesh.creation.box(extents=[1, 1, 1])
    v = np.array(box.vertices)
    v[np.argmax(v.sum(axis=1))] = [-1.2, -1.2, -1.2]
    return trimesh.Trimesh(v, box.faces, process=False)


def test_a_self_intersecting_closed_mesh_is_signed_by_winding_number_with_a_warning():
    """Issue 14: built with no warning, signs wrong at thousands of nodes."""
    mesh = _folded_cube()
    assert mesh.is_watertight
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obstacle = obstacle_from_parts([mesh], "folded.stl")
    assert [str(w.message) for w in caught if issubclass(w.category, MeshWarning)] == [
        "folded.stl: the closed surface intersects itself; signs come from the generalised winding number "
        "and faces buried in the overlap count as surface"
    ]
    assert not obstacle.closed and "self-intersecting" in obstacle.notes
    points = grid_from_bounds([-1.5, 1, -1.5, 1, -1.5, 1], 0.1).points().reshape(-1, 3)
    d = signed_distance(points, obstacle, gradient=False)
    w = winding_number(points, obstacle)
    away = np.abs(d) > 1e-6
    np.testing.assert_array_equal(d[away] < 0, w[away] > 0.5)  # inside the overlapping volumes


def test_clean_closed_meshes_are_not_flagged():
    for mesh in (trimesh.creation.box(extents=[1, 2, 3]), trimesh.creation.icosphere(3), GateSpec().obstacle()):
        parts = [mesh] if isinstance(mesh, trimesh.Trimesh) else [mesh.to_trimesh()]
        with warnings.catch_warnings():
            warnings.simplefilter("error", MeshWarning)
            assert obstacle_from_parts(parts, "ok").closed
