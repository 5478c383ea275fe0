"""Solids that touch (face to face, edge to edge) are one solid: no self-intersection warning, no wall left
between them, distances those of the union of the boxes (closed form), signed by pseudo-normals.

The boxes are hand-made with trimesh and placed exactly (shared vertices, exactly coplanar faces) or turned
and moved by a rotation (faces that touch only to within rounding, as a description's rotations leave them).
A surface that really intersects itself is still reported.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import closed_forms as cf  # noqa: E402

from sbc_cli.gate import GateSpec  # noqa: E402
from sbc_cli.geometry.distance import signed_distance, winding_number  # noqa: E402
from sbc_cli.geometry.manifold import GROW_MIN_COS, grown_vertices  # noqa: E402
from sbc_cli.geometry.mesh import TOUCH_MARGINS, MeshWarning, load_mesh, obstacle_from_parts  # noqa: E402

SAMPLE = Path(__file__).resolve().parent.parent / "samples" / "gate.stl"

#: name -> boxes ``(centre, size)`` and the area of the faces they share (each counted once)
CASES = {
    "face to face, the same face": ([((0, 0, 0), (0.3, 0.2, 0.1)), ((0.3, 0, 0), (0.3, 0.2, 0.1))], 0.02),
    "face to face, part of a face": ([((0, 0, 0), (0.3, 0.2, 0.1)), ((0.3, 0.03, 0.02), (0.3, 0.1, 0.05))], 0.005),
    "edge to edge": ([((0, 0, 0), (0.3, 0.2, 0.1)), ((0.3, 0.2, 0), (0.3, 0.2, 0.1))], 0.0),
    "edge on a face": ([((0, 0, 0), (0.3, 0.2, 0.1)), ((0.3, 0.2, 0.01), (0.3, 0.2, 0.05))], 0.0),
    # lsy_drone_racing's gate: 1 mm panels on each other and on the bars (here three, in an L)
    "1 mm panels": (
        [((0, 0, 0.25), (0.001, 0.6, 0.1)), ((0, -0.25, 0), (0.001, 0.1, 0.4)), ((0.001, 0, 0.25), (0.001, 0.6, 0.1))],
        0.0001 + 0.06,
    ),
    # one face to face with each of the others, which meet edge to edge
    "L of three": (
        [((0, 0, 0), (0.2, 0.2, 0.2)), ((0.2, 0, 0), (0.2, 0.2, 0.2)), ((0, 0.2, 0), (0.2, 0.2, 0.2))],
        0.08,
    ),
}
#: rotation vectors (rad) and translations (m) of the placements: exact, a quarter turn (MuJoCo's euler), generic
PLACEMENTS = [
    ((0, 0, 0), (0, 0, 0)),
    ((np.pi / 2, 0, 0), (0.1, 0.2, 0.3)),
    ((0.3, -1.1, 0.7), (0.05, -0.2, 0.4)),
    ((2.0, 0.4, -0.9), (-0.3, 0.1, 0.25)),
]
PLACEMENT_IDS = ["exact", "quarter turn", "turned 1", "turned 2"]


def _placed(boxes, rotvec, shift):
    angle = float(np.linalg.norm(rotvec))
    r = cf.rotation(np.asarray(rotvec) / angle, angle) if angle else np.eye(3)
    parts, sdfs = [], []
    for centre, size in boxes:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, r @ np.asarray(centre, float) + shift
        parts.append(trimesh.creation.box(extents=size, transform=m))
        sdfs.append(cf.posed(lambda p, s=size: cf.box_sdf(p, (0, 0, 0), s), r, m[:3, 3]))
    return parts, sdfs


def _quiet(parts, source="touching"):
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        return obstacle_from_parts(parts, source)


@pytest.mark.parametrize("placement", PLACEMENTS, ids=PLACEMENT_IDS)
@pytest.mark.parametrize("case", list(CASES))
def test_touching_boxes_are_one_solid(case, placement):
    boxes, shared_m2 = CASES[case]
    parts, sdfs = _placed(boxes, *placement)
    _check_one_solid(_quiet(parts), boxes, shared_m2, sdfs)


@pytest.mark.parametrize("placement", PLACEMENTS[:3], ids=PLACEMENT_IDS[:3])
@pytest.mark.parametrize("case", ["face to face, the same face", "edge to edge", "1 mm panels", "L of three"])
def test_touching_boxes_in_one_stl_are_one_solid(tmp_path, case, placement):
    """One STL (trimesh's writer) holding all the boxes: welded, they share vertices and edges of four faces."""
    boxes, shared_m2 = CASES[case]
    parts, sdfs = _placed(boxes, *placement)
    path = tmp_path / "soup.stl"
    trimesh.util.concatenate(parts).export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        obstacle = load_mesh(path)
    assert obstacle.notes[0] == f"{len(boxes)} closed parts unioned"
    # float32 coordinates: distances to their rounding (4e-8 m), grown by the second margin at most
    _check_one_solid(obstacle, boxes, shared_m2, sdfs, atol_m=1e-7, margin_m=TOUCH_MARGINS[1])


def _check_one_solid(obstacle, boxes, shared_m2, sdfs, atol_m=1e-12, margin_m=TOUCH_MARGINS[0]):
    assert obstacle.closed
    mesh = obstacle.to_trimesh()
    # no wall left between them: the union's area and volume (closed form; a fused union is each box grown
    # by the margin)
    area = sum(2 * (a * b + b * c + a * c) for _, (a, b, c) in boxes) - 2 * shared_m2
    grown_m = margin_m / GROW_MIN_COS
    # a box grown by m gains 8 m (a + b + c) of area
    np.testing.assert_allclose(mesh.area, area, rtol=1e-6, atol=sum(8 * grown_m * sum(s) for _, s in boxes))
    assert -area * atol_m <= mesh.volume - sum(np.prod(s) for _, s in boxes) <= area * (grown_m + atol_m)
    # distances: the union's outside (min of the boxes'), negative inside, to the grown margin at most
    rng = np.random.default_rng(7)
    lo, hi = mesh.bounds
    points = rng.uniform(lo - 0.05, hi + 0.05, size=(3000, 3))
    points = np.concatenate([points, mesh.vertices + rng.normal(scale=1e-3, size=mesh.vertices.shape)])
    d = np.min(np.stack([f(points)[0] for f in sdfs]), axis=0)
    d_mesh = signed_distance(points, obstacle, gradient=False)
    outside, inside = d > 1e-7, d < -1e-7
    gap = d_mesh[outside] - d[outside]
    assert gap.max() <= atol_m and gap.min() >= -(grown_m + atol_m)
    assert np.all(d_mesh[inside] < 0)
    # pseudo-normal signs are those of the winding number (which holds for any closed surface)
    w = winding_number(points, obstacle)
    away = np.abs(d) > 1e-7
    np.testing.assert_array_equal(d_mesh[away] < 0, w[away] > 0.5)


def test_only_a_union_that_keeps_a_wall_is_fused():
    """Growing is the fallback: the square gate and the sample gate are the union itself (their maps unchanged)."""
    assert GateSpec().obstacle().notes == ("4 closed parts unioned",)
    assert load_mesh(SAMPLE).notes == ("closed surface",)
    parts, _ = _placed(CASES["1 mm panels"][0], *PLACEMENTS[0])
    assert _quiet(parts).notes == ("3 closed parts unioned",)
    parts, _ = _placed(CASES["1 mm panels"][0], *PLACEMENTS[2])  # its plain union keeps walls
    notes = _quiet(parts).notes
    assert notes[0] == "3 closed parts unioned" and notes[1] == f"touching parts fused ({TOUCH_MARGINS[0]:.2g} m)"


def _folded_cube():
    """A closed, consistently oriented cube with one corner pulled through the opposite corner: it overlaps itself."""
    box = trimesh.creation.box(extents=[1, 1, 1])
    v = np.array(box.vertices)
    v[np.argmax(v.sum(axis=1))] = [-1.2, -1.2, -1.2]
    return trimesh.Trimesh(v, box.faces, process=False)


@pytest.mark.parametrize("shift", [(1.0, 0.0, 0.0), (1.0, 1.0, 0.0)], ids=["face to face", "edge to edge"])
def test_a_self_intersecting_part_touching_another_is_still_reported(shift):
    folded = _folded_cube()
    other = trimesh.creation.box(extents=[1, 1, 1], transform=trimesh.transformations.translation_matrix(shift))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obstacle = obstacle_from_parts([folded, other], "folded.stl")
    messages = [str(w.message) for w in caught if issubclass(w.category, MeshWarning)]
    assert len(messages) == 1 and "folded.stl: the closed surface intersects itself" in messages[0]
    assert not obstacle.closed and "self-intersecting" in obstacle.notes


def test_grown_box_is_the_box_widened_by_the_margin():
    r = cf.rotation(np.array([1.0, 2.0, -0.5]) / np.sqrt(5.25), 0.8)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, (0.1, -0.2, 0.3)
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.001), transform=m)
    grown = grown_vertices(box.vertices, box.faces, 1e-6)
    wider = trimesh.creation.box(extents=(0.3 + 2e-6, 0.2 + 2e-6, 0.001 + 2e-6), transform=m)
    np.testing.assert_allclose(grown, wider.vertices, rtol=0, atol=1e-15)


def test_grown_sphere_moves_every_face_out_by_at_least_the_margin():
    sphere = trimesh.creation.icosphere(2, radius=0.2)
    margin = 1e-6
    grown = grown_vertices(sphere.vertices, sphere.faces, margin)
    moved = grown - sphere.vertices
    assert np.linalg.norm(moved, axis=1).max() <= margin / GROW_MIN_COS
    # each face's plane moves out by at least the margin at each of its corners
    out = np.einsum("fij,fj->fi", moved[sphere.faces], sphere.face_normals)
    assert out.min() >= margin * (1 - 1e-9)
