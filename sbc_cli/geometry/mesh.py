"""Obstacles: loading a mesh or asset file (by :mod:`.formats`, the one dispatch by file type),
turning a soup of parts into one closed surface, and writing a surface.

Frame convention (the gate frame): the gate is centred at the origin, its opening's
normal is +x (a drone flies through it along x), y is horizontal across the gate and z
points up. Metres throughout.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, MeshError
from .formats import mesh_parts
from .limits import check_coordinates, check_face_count
from .manifold import grown_vertices, manifold_from_surface, surface_from_manifold, union_of

__all__ = [
    "MESH_SUFFIXES",
    "Obstacle",
    "MeshWarning",
    "TOUCH_MARGINS",
    "load_mesh",
    "obstacle_from_parts",
    "write_surface",
    "check_surface_path",
]

#: Mesh file types written by :func:`write_surface` (lower-case suffixes); :mod:`.formats` reads more.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")


class MeshWarning(UserWarning):
    """The mesh was accepted, but something about it is worth telling the user."""


@dataclass(frozen=True)
class Obstacle:
    """A triangle surface ready for distance queries.

    Attributes
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions in the gate frame (m), float64.
    faces : ndarray, shape (f, 3)
        Triangle vertex indices, int64.
    closed : bool
        True when the surface is watertight and consistently oriented outward (the
        union of closed parts); signs then follow from angle-weighted pseudo-normals.
        False for an open surface, whose sign comes from the generalised winding number.
    notes : tuple of str
        What was done to the input (e.g. "4 closed parts unioned").
    """

    vertices: np.ndarray
    faces: np.ndarray
    closed: bool
    notes: tuple[str, ...] = field(default=())

    @property
    def bounds_m(self) -> np.ndarray:
        """Axis-aligned bounds ``[[xmin, xmax], [ymin, ymax], [zmin, zmax]]``, shape (3, 2)."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)], axis=1)

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


# ----------------------------------------------------------------------------- soups


def _check_finite_nonempty(mesh, source: str):
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise MeshError("mesh has no triangles", source)
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError("mesh has NaN or infinite vertex coordinates", source)
    check_coordinates(float(np.abs(mesh.vertices).max()), source)


#: How far closed parts are grown (m, times their largest coordinate when that is over 1 m) to fuse parts
#: that touch to within rounding, tried in turn: float64 rounding (1000 times manifold3d's own tolerance),
#: then float32 rounding (STL, glTF and PLY coordinates: 1 ulp of 1 m is 6e-8 m).
TOUCH_MARGINS = (1e-9, 3e-7)

#: Point-triangle pairs the self-intersection test may spend (a sample of faces, both sides).
_SELF_INTERSECTION_PAIRS = 1 << 23


def _self_intersects(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True if a closed outward surface overlaps itself: winding numbers outside {0, 1} beside its faces.

    Just outside a face of a surface that does not intersect itself the winding number is 0,
    just inside 1; a face buried in another part of the volume has 1 and 2 there, a folded
    one -1 or 0. Tested beside a sample of faces (evenly spread, all of a small mesh) at
    ``1e-6`` of the mesh's size (1 % of a small face's size) from their centroids.
    """
    from .distance import winding_number

    n = len(faces)
    count = int(min(n, max(8, _SELF_INTERSECTION_PAIRS // (2 * n))))
    pick = np.unique(np.linspace(0, n - 1, count).astype(np.int64))
    tri = vertices[faces[pick]]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    # slivers (the union leaves some of ~1e-16 m^2) have no reliable normal: not tested
    ok = area2 > 1e-10 * diag * diag
    if not ok.any():
        return False
    normal = cross[ok] / area2[ok, None]
    centre = tri[ok].mean(axis=1)
    eps = np.minimum(1e-6 * diag, 1e-2 * np.sqrt(area2[ok] / 2))[:, None]
    points = np.concatenate([centre + eps * normal, centre - eps * normal])
    # numpy for a small mesh: no first-run compile of the kernel for a few thousand pairs
    w = winding_number(points, Obstacle(vertices, faces, True), compiled=len(points) * n > 1 << 18)
    outside, inside = w[: len(centre)], w[len(centre) :]
    return bool(np.any(np.abs(outside) > 0.25) or np.any(np.abs(inside - 1) > 0.25))


def _welded(mesh):
    """``mesh`` with coincident vertices merged and zero-area triangles dropped (in place)."""
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-12))
    mesh.remove_unreferenced_vertices()
    return mesh


def obstacle_from_parts(parts, source: str = "mesh") -> Obstacle:
    """Turn a list of trimesh parts into one :class:`Obstacle`.

    When every connected part is closed (watertight), the parts are unioned with the
    manifold engine so that faces buried inside other parts stop counting as surface;
    the result is closed and outward oriented. Parts that touch (face to face, edge to
    edge) are one solid: a part closed on its own stays one even if it shares vertices
    with another, and parts whose union keeps a wall between them are fused (see
    :func:`_closed_obstacle`). Otherwise the soup is kept as it is (its distances are to
    all its faces) with a :class:`MeshWarning`, and signs come from the generalised
    winding number.
    """
    import trimesh

    if not parts:
        raise MeshError("mesh has no triangles", source)
    check_face_count(sum(len(p.faces) for p in parts), source)
    for p in parts:
        _check_finite_nonempty(p, source)
    merged = _welded(trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0].copy())
    if len(merged.faces) == 0:
        raise MeshError("mesh has only degenerate (zero-area) triangles", source)
    ext = merged.extents
    if np.min(ext) <= 1e-9 * max(1.0, float(np.max(ext))):
        raise MeshError("mesh has zero volume (it is flat)", source)

    # repair=False: filling holes would quietly turn an open mesh into a closed one
    components = merged.split(only_watertight=False, repair=False)
    closed = [c for c in components if c.is_watertight]
    if len(closed) == len(components):
        return _closed_obstacle(closed, source)
    # solids that share vertices (touching face to face) meet at edges of four faces, which the split
    # cuts into open pieces; paired around each such edge, the faces make the solids again
    solids = _touching_solids(merged)
    if solids and all(c.is_watertight for c in solids):
        return _closed_obstacle(solids, source)
    # An open surface: its volume is undefined, so the convex hull has to do for the
    # zero-volume test.
    try:
        hull_volume = merged.convex_hull.volume
    except Exception:
        hull_volume = 0.0
    if hull_volume <= 1e-12:
        raise MeshError("mesh has zero volume", source)
    open_parts = len(components) - len(closed)
    warnings.warn(
        f"{source}: {open_parts} of {len(components)} parts are not watertight; "
        "signs come from the generalised winding number and buried faces count as surface",
        MeshWarning,
        stacklevel=2,
    )
    return Obstacle(
        np.asarray(merged.vertices, dtype=np.float64),
        np.asarray(merged.faces, dtype=np.int64),
        closed=False,
        notes=(f"{open_parts} open parts, not unioned",),
    )


#: Angles (rad) around an edge closer than this are one: coincident faces of solids that touch there
#: (float32 coordinates put them up to about 1e-6 apart on a 0.1 m face).
_TIE_RAD = 1e-5


def _touching_solids(mesh) -> list:
    """The connected parts of a welded mesh, the faces around an edge of more than two paired as solids.

    Around an edge ``lo -> hi`` (unit ``t``) a face using it as ``lo -> hi`` has its interior just
    before it in the turn about ``t``, one using it as ``hi -> lo`` just after. In the order of the
    turn, a face of the second kind is joined to the next face, when that is of the first kind: the
    solids that touch along the edge are kept apart, coincident faces (one angle, within
    :data:`_TIE_RAD`) closing one solid before the next opens. Returns trimesh parts, or [] when a
    face is left unjoined across one of its edges (a part is open).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    src, dst, third = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1), f[:, [2, 0, 1]].reshape(-1)
    face = np.repeat(np.arange(len(f)), 3)
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    forward = src < dst
    order = np.lexsort((hi, lo))
    key = lo[order] * len(v) + hi[order]
    first = np.r_[True, key[1:] != key[:-1]]
    edge = np.cumsum(first) - 1  # edge id of each sorted half-edge
    count = np.bincount(edge)[edge]
    pos = np.arange(len(order)) - np.flatnonzero(first)[edge]
    # manifold edges: the two half-edges of opposite directions
    two = (count == 2) & (pos == 0)
    a, b = order[two], order[np.flatnonzero(two) + 1]
    ok = forward[a] != forward[b]
    pairs = [np.stack([face[a[ok]], face[b[ok]]], axis=1)]
    many = np.flatnonzero((count > 2) | ((count == 2) & ~np.isin(edge, edge[two][ok])))
    if len(many):
        h = order[many]
        t = v[hi[h]] - v[lo[h]]
        t /= np.linalg.norm(t, axis=1)[:, None]
        w = v[third[h]] - v[lo[h]]
        w -= np.einsum("ij,ij->i", w, t)[:, None] * t
        start = np.flatnonzero(np.r_[True, edge[many][1:] != edge[many][:-1]])
        group = np.cumsum(np.r_[True, edge[many][1:] != edge[many][:-1]]) - 1
        e1 = w[start][group]
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        theta = np.arctan2(np.einsum("ij,ij->i", w, np.cross(t, e1)), np.einsum("ij,ij->i", w, e1))
        theta = np.where(theta > np.pi - _TIE_RAD, theta - 2 * np.pi, theta)  # -pi and pi are one angle
        by_angle = np.lexsort((theta, group))
        g, th = group[by_angle], theta[by_angle]
        tie = np.cumsum(np.r_[True, (g[1:] != g[:-1]) | (np.diff(th) > _TIE_RAD)])
        # in a tie, the faces that close a solid (lo -> hi) come before those that open one
        turn = by_angle[np.lexsort((~forward[h[by_angle]], tie))]
        gs = group[turn]
        begin = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]])
        size = np.diff(np.r_[begin, len(turn)])
        local = np.arange(len(turn)) - np.repeat(begin, size)
        following = turn[np.repeat(begin, size) + (local + 1) % np.repeat(size, size)]
        join = ~forward[h[turn]] & forward[h[following]]
        pairs.append(np.stack([face[h[turn[join]]], face[h[following[join]]]], axis=1))
    pairs = np.concatenate(pairs)
    n = len(f)
    if np.any(np.bincount(pairs.reshape(-1), minlength=n) != 3):
        return []  # a face not joined across each of its edges: some part is open
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count_parts, label = connected_components(graph, directed=False)
    groups = np.split(np.argsort(label, kind="stable"), np.cumsum(np.bincount(label))[:-1])
    return mesh.submesh(groups, append=False, repair=False) if count_parts else []


def _closed_obstacle(closed: list, source: str) -> Obstacle:
    """The union of closed trimesh parts as an :class:`Obstacle`; warns if it intersects itself.

    manifold3d's union of faces that touch only to within rounding (a rotated or decimal
    placement leaves them 1e-16 m apart or overlapping) can keep both, a wall of zero
    thickness inside the solid, which the self-intersection test sees. Then each part is
    grown by a margin of :data:`TOUCH_MARGINS` in turn (:func:`~.manifold.grown_vertices`):
    touching parts overlap and fuse, and distances shrink by at most ``margin / GROW_MIN_COS``
    (conservative). A surface that still intersects itself is kept as unioned, with the warning.
    """
    for c in closed:
        if c.volume < 0:
            c.invert()
    union = _union_closed(closed, source)
    notes = (f"{len(closed)} closed parts unioned",) if len(closed) > 1 else ("closed surface",)
    if not _self_intersects(*union):
        return Obstacle(union[0], union[1], closed=True, notes=notes)
    scale = max(1.0, max(float(np.abs(c.vertices).max()) for c in closed))
    for margin in [m * scale for m in TOUCH_MARGINS] if len(closed) > 1 else []:
        fused = _union_closed(closed, source, margin_m=margin)
        if not _self_intersects(*fused):
            return Obstacle(fused[0], fused[1], closed=True, notes=(*notes, f"touching parts fused ({margin:.2g} m)"))
    # pseudo-normal signs are wrong where a surface overlaps itself; the winding number
    # is > 1/2 in the whole union of the overlapping volumes, so it decides instead
    warnings.warn(
        f"{source}: the closed surface intersects itself; signs come from the generalised winding "
        "number and faces buried in the overlap count as surface",
        MeshWarning,
        stacklevel=3,
    )
    return Obstacle(union[0], union[1], closed=False, notes=(*notes, "self-intersecting"))


def _union_closed(parts, source: str, margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and faces (f, 3) of the union of closed parts (manifold3d, in double precision),
    each grown by ``margin_m`` first (:func:`~.manifold.grown_vertices`) if it is not 0."""
    solids = [
        manifold_from_surface(
            grown_vertices(p.vertices, p.faces, margin_m) if margin_m else p.vertices,
            p.faces,
            invalid="a closed part is not a valid manifold",
            source=source,
        )
        for p in parts
    ]
    union = union_of(solids)
    if union.is_empty() or abs(union.volume()) < 1e-12:
        raise MeshError("mesh has zero volume", source)
    return surface_from_manifold(union)


# ----------------------------------------------------------------------------- files


def load_mesh(path: str | Path, package_path: str | Path | None = None) -> Obstacle:
    """Load an obstacle from a mesh file or a URDF file.

    Parameters
    ----------
    path : str or Path
        STL, OBJ, PLY, OFF, GLB/GLTF, Collada (anything trimesh reads of these types), URDF,
        MJCF or SDFormat (see :mod:`.formats`; cylinders, spheres and capsules meshed within
        ``PRIMITIVE_TOLERANCE_M``).
    package_path : str or Path or list of them, optional
        Folders that ``package://name/...`` and ``model://name/...`` references resolve in
        (a package folder itself or a folder holding it); also asset roots.

    Raises
    ------
    MeshError
        Unreadable, empty, NaN-containing or zero-volume mesh; a reference to a URL or
        outside the allowed folders.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError("no such file", path)
    if not path.is_file():
        raise MeshError("not a file", path)
    parts = mesh_parts(path, package_path=package_path)  # the one dispatch by file type
    return obstacle_from_parts(parts, source=str(path))


def check_surface_path(path: str | Path, force: bool = False) -> Path:
    """Validate a surface output path (``mesh_out``) before any work: a writable file of a type we write."""
    from ..atomic import check_writable

    path = Path(path)
    kind = path.suffix.lower().lstrip(".")
    if "." + kind not in MESH_SUFFIXES or kind == "gltf":
        raise InputError(f"{path}: cannot write mesh type {path.suffix!r} (use .stl, .ply, .obj, .off or .glb)")
    return check_writable(path, force)


def write_surface(path: str | Path, vertices, faces, force: bool = False) -> Path:
    """Write a triangle surface to ``path`` (type from the suffix: .stl, .ply, .obj, .off, .glb), atomically."""
    import trimesh

    from ..atomic import atomic_path

    path = check_surface_path(path, force)
    kind = path.suffix.lower().lstrip(".")
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    with atomic_path(path, force=force) as tmp:
        data = mesh.export(file_type=kind)
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path
